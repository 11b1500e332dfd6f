"""Fit a compensation model to recorded data by linear least squares over the terms' regressors.

DATA is one or more sample CSVs (t, joint, q, qd, i; optional qdd, temp, i_cmd, phase), as
`firmware-py identify` writes them, or candump captures (.log, .asc, .blf) decoded with the DBC.
The terms come from --terms (comma-separated effect names; `coulomb_directional` fits c+ and c−
apart) or from an existing model file (--model). When a term needs qdd and the data has none,
it is estimated with the zero-phase filter. Nonlinear shape parameters (a Stribeck velocity) are
found by a bounded search.

The report gives every parameter with its standard error, SSE, R², RMS residual, the condition
number of the regressor, the held-out RMS exactly as `diagnose` and `compare` score it (the
diagnosis' held-out folds of time chunks, one code path, so the history and the ladder agree), and a
plain-words warning when the data cannot separate two terms. --out writes a versioned TOML
model file that records the data it was fitted on; if the file exists, the joint is replaced
and a version is appended to its history.

Examples:
  firmware-py fit runs/oscillate.csv --terms gravity,offset,coulomb_directional --out model.toml
  firmware-py fit runs/excite.csv runs/excite2.log --terms offset,gravity,coulomb,viscous \\
      --joint 1 --out model.toml --json fit.json
  firmware-py fit runs/excite.csv --model model.toml --out model.toml   # refit the same terms
  firmware-py fit tests/data/staubli_tx40/tx40_arm.csv --joint 1 --terms offset,coulomb,viscous,\\
      inertia --urdf tests/data/staubli_tx40/tx40.urdf --out tx40.toml   # an arm's joint
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from firmware_py.cli.conventions import add_json_argument, write_json
from firmware_py.data import DataError, Samples
from firmware_py.data.samples import naming
from firmware_py.estimation.blocks import DEFAULT_BLOCKS
from firmware_py.estimation.fit import fit
from firmware_py.model import JointModel, ModelFile, ModelFileError, make_term
from firmware_py.model.terms import TERM_TYPES, Coulomb, Term

ALIASES = {"coulomb_directional": lambda: Coulomb(directional=True)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", nargs="+", type=Path, help="sample CSV or capture (.log/.asc/.blf)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--terms", help="comma-separated effects, e.g. offset,gravity,coulomb,viscous")
    g.add_argument("--model", type=Path, help="take the terms (and shapes) from this model file")
    p.add_argument("--joint", type=int, help="joint (node); needed if the data has several")
    p.add_argument(
        "--out", type=Path, required=True, metavar="FILE", help="model file to write (TOML)"
    )
    add_json_argument(p, "the fit report")
    p.add_argument("--note", default="", help="a note for the version history")
    p.add_argument(
        "--urdf",
        help="the arm's description, for one data file holding every joint (as diagnose "
        "--urdf): inertia is fitted as the joint's row of the arm's rigid-body dynamics; the "
        "model file records the URDF",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="write even if --out's joint has terms this fit would drop (they stay in history)",
    )


def parse_terms(text: str) -> list[Term]:
    """Effect names to fresh terms; an unknown name raises with the known ones."""
    out: list[Term] = []
    for name in (n.strip() for n in text.split(",")):
        if not name:
            continue
        if name in ALIASES:
            out.append(ALIASES[name]())
        elif name in TERM_TYPES:
            out.append(make_term(name))
        else:
            known = ", ".join(sorted([*TERM_TYPES, *ALIASES]))
            raise ValueError(f"unknown term {name!r}; known: {known}")
    if not out:
        raise ValueError("--terms is empty")
    return out


def load_data(
    paths: list[Path], joint: int | None, every_joint: bool = False
) -> tuple[Samples, int]:
    """The samples of ``joint`` from every file; with ``every_joint`` (an arm fit), one file
    with all its joints kept."""
    from firmware_py.data.capture import read_samples

    parts = [read_samples(p) for p in paths]
    if every_joint:
        if len(parts) != 1:
            raise DataError("an arm fit (--urdf) takes one data file holding every joint")
        if joint is None:
            raise DataError("an arm fit (--urdf) needs --joint: the data holds every joint")
        if joint not in parts[0].joints:
            raise DataError(f"no samples of joint {joint} in {paths[0]}")
        return parts[0], joint
    joints = sorted({j for s in parts for j in s.joints})
    if joint is None:
        if len(joints) != 1:
            raise DataError(f"the data has joints {joints}: say which with --joint")
        joint = joints[0]
    parts = [s.joint(joint) for s in parts if joint in s.joints]
    if not parts:
        raise DataError(f"no samples of joint {joint} in {', '.join(map(str, paths))}")
    names = set.intersection(*(set(s.columns) for s in parts))
    cols = {k: np.concatenate([s[k] for s in parts]) for k in names}
    notes = [n for s in parts for n in s.notes]
    return Samples(cols, ", ".join(map(str, paths)), notes), joint


def state_for(model: JointModel, s: Samples) -> dict[str, np.ndarray]:
    """The model's input from the data, estimating qdd per file segment when it is missing."""
    st = s.state()
    needs = {n for t in model.terms for n in t.needs}
    if "qdd" in needs and "qdd" not in st:
        from firmware_py.data.derivative import acceleration

        st["qdd"] = acceleration(s["t"], s["qd"])
    if "temp" in needs and "temp" not in st:
        raise DataError("a temperature term needs the temp column, which the data lacks")
    return st


def run(args: argparse.Namespace) -> int:
    try:
        if args.terms:
            model = JointModel(parse_terms(args.terms))
        else:
            model = ModelFile.load(args.model).joint(args.joint).copy()
        urdf = args.urdf or model.urdf or None
        samples, joint = load_data(args.data, args.joint, every_joint=urdf is not None)
        state_for(model, samples)  # checks the columns the terms need
        # diagnose's footing: rows at rest / in stick-slip out, lag-free qd when it fits better
        from firmware_py.diagnosis.diagnose import (
            analysis_selection,
            heldout_score,
            use_arm_rows,
        )

        sel = analysis_selection(samples, model, joint, urdf=urdf)
        use_arm_rows(model, sel)
        y = sel.y[sel.rows]
        result = fit(model, sel.state, y, rows=sel.rows)
        heldout = heldout_score(
            samples, model, joint, velocity_source=sel.velocity, urdf=urdf
        ).heldout_rms
    except (DataError, ModelFileError, ValueError, OSError, RuntimeError) as e:
        print(f"firmware-py fit: {naming(e, *args.data)}", file=sys.stderr)
        return 1
    print(f"joint {joint}: {len(y)} samples from {samples.source}")
    for n in samples.notes:
        print(f"data: {n}")
    print(result.table())
    print(
        f"held-out RMS ({DEFAULT_BLOCKS} folds of time chunks, as diagnose) = {heldout:.4g} "
        f"{samples.unit}"
    )
    try:
        mf = ModelFile.load(args.out) if args.out.exists() else ModelFile()
    except ModelFileError as e:
        print(f"firmware-py fit: {e}", file=sys.stderr)
        return 1
    bad = [
        f"{t.effect}.{n} = {c}"
        for t in model.terms
        for n, c in zip(t.coef_names, t.coefs, strict=True)
        if not math.isfinite(float(c))
    ]
    if bad:  # a failed fit never touches the old model
        print(
            f"firmware-py fit: the fit gave {', '.join(bad)}; {args.out} left as it was",
            file=sys.stderr,
        )
        return 1
    if (old := mf.joints.get(joint)) is not None:
        dropped = [e for e in old.effects if e not in model.effects]
        last = mf.versions(joint)[-1] if mf.versions(joint) else None
        was = f" (version {last.version}: {last.note})" if last else ""
        if dropped and not args.force:
            print(
                f"firmware-py fit: {args.out} joint {joint} has {', '.join(dropped)}{was}, which "
                f"this fit of {', '.join(model.effects)} would drop; write to another file, fit "
                "with --model to keep them, or --force",
                file=sys.stderr,
            )
            return 1
        print(f"replaces joint {joint}'s {', '.join(old.effects)}{was}; history keeps it")
    mf.joints[joint] = model
    note = args.note or f"fit {', '.join(model.effects)} by least squares"
    ho = heldout if math.isfinite(heldout) else None
    v = mf.record(joint, note, data=[str(p) for p in args.data], heldout_rms_A=ho)
    try:
        mf.save(args.out)  # a temporary file, fsynced, renamed: the old model or the new
    except OSError as e:
        print(
            f"firmware-py fit: cannot write {args.out} ({e}); it is left as it was", file=sys.stderr
        )
        return 1
    print(f"model: {args.out} (version {v.version})")
    if args.json:
        doc = {"joint": joint, **result.as_json(), "heldout_rms_A": ho, "version": v.version}
        write_json(args.json, doc)
    return 0
