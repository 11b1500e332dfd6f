"""The ladder: every version of a model scored on the same data, and a plot of the error falling.

Each version in the model file's history is refitted on training folds and scored on held-out
folds of time chunks, as diagnose scores (held-out RMS, fit %), compared with the version
before it by ΔBIC on the effective sample size, and also scored as stored, without refitting.
The plot, ladder.png, goes into --out DIR (default runs/compare-<time>/); --no-plot skips it.

examples:
  firmware-py compare excite.csv --model model.toml
  firmware-py compare excite.csv --model model.toml --joint 2 --out ladder/ --json ladder.json
"""

from __future__ import annotations

import argparse
import sys

from firmware_py.cli.conventions import (
    add_json_argument,
    add_out_argument,
    add_plot_argument,
    out_dir,
    write_json,
)
from firmware_py.data.capture import read_samples
from firmware_py.data.samples import DataError, naming
from firmware_py.diagnosis.ladder import ladder, ladder_table, plot_ladder
from firmware_py.estimation.blocks import CHUNKS_PER_FOLD
from firmware_py.estimation.selection import REST_SPEED
from firmware_py.model.file import ModelFile, ModelFileError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", help="sample CSV, or a .log/.asc/.blf capture")
    p.add_argument("--model", required=True, help="the model file whose history to score")
    p.add_argument("--joint", type=int, help="joint (node) number")
    add_out_argument(p, "compare", "the plot")
    add_plot_argument(
        p, "the error falling, version by version (ladder.png)", default=True, old_path=True
    )
    add_json_argument(p, "the ladder")
    p.add_argument("--rest-speed", type=float, default=REST_SPEED, help="as for diagnose")
    p.add_argument(
        "--chunks-per-fold",
        type=int,
        default=CHUNKS_PER_FOLD,
        metavar="N",
        help=f"as for diagnose (default {CHUNKS_PER_FOLD}; 1: one contiguous block per fold)",
    )


def run(args: argparse.Namespace) -> int:
    try:
        samples = read_samples(args.data)
        mf = ModelFile.load(args.model)
        if args.chunks_per_fold < 1:
            raise ValueError(f"--chunks-per-fold {args.chunks_per_fold}: at least 1")
        node, rungs, floor = ladder(
            samples, mf, args.joint, args.rest_speed, chunks_per_fold=args.chunks_per_fold
        )
    except (DataError, ModelFileError, ValueError) as e:
        print(f"firmware-py compare: {naming(e, args.data, args.model)}", file=sys.stderr)
        return 1
    print(f"joint {node}: {len(rungs)} versions scored on {args.data}")
    print(ladder_table(rungs, floor, samples.unit))
    if args.plot:
        plot = args.plot_file or out_dir(args, "compare") / "ladder.png"
        plot.parent.mkdir(parents=True, exist_ok=True)
        plot_ladder(rungs, floor, str(plot))
        print(f"plot: {plot}")
    if args.json:
        doc = {"joint": node, "noise_floor": floor, "versions": [r.as_json() for r in rungs]}
        write_json(args.json, doc)
    return 0
