"""Compare a model with measurements, see where it fails, and name the missing effect.

The base model is fitted on training folds and scored on held-out folds (each fold four chunks of
time spread over the record, so no fold is extrapolated along the experiment's schedule); the
held-out residual is broken down by regime (speed, position, direction, gravity, temperature,
acceleration); every vocabulary effect not in the base is tried, ranked by held-out RMS and gated
on ΔBIC (effective sample size) and a minimum held-out gain. The verdict is the effect to add.

DATA is a sample CSV (t, joint, q, qd, i; optional qdd, temp, i_cmd, phase) or a candump
.log / .asc / .blf capture, decoded with the project's DBC.

examples:
  firmware-py diagnose excite.csv --terms offset,gravity,coulomb,viscous
  firmware-py diagnose excite.csv --model model.toml --joint 1 --json diag.json --out out/
  firmware-py diagnose excite.csv --terms offset,gravity,coulomb,viscous --plot  # runs/diagnose-*/
  firmware-py diagnose capture.blf --joint 2 --terms offset,gravity,coulomb,viscous
  firmware-py diagnose sweep.csv --terms offset,gravity,coulomb,viscous --phase '*-ccw' \\
      --phase '*-cw'        # friction on the cruises alone: no inertia term needed
  firmware-py diagnose tests/data/staubli_tx40/tx40_arm.csv --joint 1 \\
      --urdf tests/data/staubli_tx40/tx40.urdf --terms offset,coulomb,viscous
                            # every axis of an arm: inertia is the arm's rigid-body row

With i_cmd in the data the drive's shortfall (i_cmd − i against a voltage limit: Kb·N/R and
V/R) is reported too; back-EMF shows there, never in the measured current itself.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware_py.cli.conventions import add_json_argument, add_plot_argument, out_dir, write_json
from firmware_py.data.capture import read_samples
from firmware_py.data.samples import DataError, naming
from firmware_py.diagnosis.candidates import VOCABULARY
from firmware_py.diagnosis.diagnose import diagnose
from firmware_py.estimation.blocks import CHUNKS_PER_FOLD, DEFAULT_BLOCKS
from firmware_py.estimation.selection import REST_SPEED
from firmware_py.model.file import ModelFile, ModelFileError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", help="sample CSV, or a .log/.asc/.blf capture")
    p.add_argument("--joint", type=int, help="joint (node) number; needed if the data has several")
    base = p.add_mutually_exclusive_group(required=True)
    base.add_argument(
        "--terms", help=f"base model effects, comma-separated ({', '.join(VOCABULARY)})"
    )
    base.add_argument("--model", help="a model file: its terms are the base; also scored as is")
    add_json_argument(p, "the result (currents in A)")
    add_plot_argument(p, "the report (its plots and an index.html)", default=False)
    p.add_argument(
        "--out",
        "--report",
        type=Path,
        default=None,
        metavar="DIR",
        help="directory for the report (default runs/diagnose-<time>/); --out alone implies "
        "--plot, the report being all diagnose writes (--report DIR is the same)",
    )
    p.add_argument(
        "--blocks",
        type=int,
        default=DEFAULT_BLOCKS,
        help=f"held-out folds (default {DEFAULT_BLOCKS})",
    )
    p.add_argument(
        "--chunks-per-fold",
        type=int,
        default=CHUNKS_PER_FOLD,
        metavar="N",
        help=f"contiguous chunks of time in each fold, dealt round the folds so every fold "
        f"spans the record (default {CHUNKS_PER_FOLD}); 1 is one contiguous block per fold, "
        "which extrapolates along an experiment run in order (a speed sweep's last block "
        "holds its fastest speeds)",
    )
    p.add_argument(
        "--phase",
        action="append",
        metavar="NAME",
        help="only rows of this experiment phase, shell-style (repeatable): '*-ccw' and "
        "'*-cw' keep every constant-speed cruise of a sweep; each run is trimmed 0.1 s at both "
        "ends, so friction is analysed where inertia current is negligible",
    )
    p.add_argument(
        "--velocity",
        choices=("auto", "measured", "from_q"),
        default="auto",
        help="qd as measured, or re-estimated from q without the drive's lag (default: auto, "
        "whichever the richest model, base and every candidate, explains better on the same "
        "rows; a verdict the other would change is reported)",
    )
    p.add_argument(
        "--rest-speed",
        type=float,
        default=REST_SPEED,
        help=f"leave out samples with |qd| below this [rad/s] (default {REST_SPEED}; 0 keeps all)",
    )

    p.add_argument(
        "--urdf",
        metavar="URDF",
        help="the arm's description, for data holding every joint at the same instants (joint "
        "k = the URDF's k-th moving joint): inertia becomes the joint's row of the arm's "
        "rigid-body dynamics (every link's inertia, Coriolis, centrifugal), so the other "
        "joints' coupling is expressed; needs Pinocchio (the arm extra)",
    )


def run(args: argparse.Namespace) -> int:
    if args.blocks < 2 or args.chunks_per_fold < 1:
        print(
            f"firmware-py diagnose: --blocks {args.blocks} --chunks-per-fold "
            f"{args.chunks_per_fold}: need at least 2 folds of at least 1 chunk",
            file=sys.stderr,
        )
        return 2
    try:
        samples = read_samples(args.data)
        if args.model:
            mf = ModelFile.load(args.model)
            joint = args.joint if args.joint is not None else None
            if joint is None and len(mf.joints) == 1:
                joint = next(iter(mf.joints))
            base = mf.joint(joint)
            result = diagnose(
                samples,
                base,
                joint,
                args.blocks,
                score_as_is=True,
                rest_speed=args.rest_speed,
                velocity_source=args.velocity,
                phases=args.phase,
                urdf=args.urdf,
                chunks_per_fold=args.chunks_per_fold,
            )
        else:
            terms = [t.strip() for t in args.terms.split(",") if t.strip()]
            unknown = [t for t in terms if t not in VOCABULARY]
            if unknown:
                print(
                    f"firmware-py diagnose: unknown effect(s) {', '.join(unknown)}; "
                    f"known: {', '.join(VOCABULARY)}",
                    file=sys.stderr,
                )
                return 2
            result = diagnose(
                samples,
                terms,
                args.joint,
                args.blocks,
                rest_speed=args.rest_speed,
                velocity_source=args.velocity,
                phases=args.phase,
                urdf=args.urdf,
                chunks_per_fold=args.chunks_per_fold,
            )
    except (DataError, ModelFileError, ValueError, OSError, RuntimeError) as e:
        print(f"firmware-py diagnose: {naming(e, args.data)}", file=sys.stderr)
        return 1
    for note in samples.notes:
        print(f"data: {note}")
    print(result.summary())
    if args.json and (written := write_json(args.json, result.as_json())) is not None:
        print(f"JSON written to {written}")
    if args.plot or args.out is not None:
        from firmware_py.diagnosis.report import write_report

        index = write_report(result, out_dir(args, "diagnose"))
        print(f"report: {index}")
    return 0
