"""The collision monitor's margin over hand-guiding runs: for each run (duration, seed of the
random drags — the trajectory depends on both) the false alarms and the largest |channel| /
threshold per joint on the impact and the load channel. A bench, not a test: each second of
guiding costs about half a CPU second in lock-step (issue 10's figures are in its notes).

Examples:
  python -m firmware_py.cli.arm_margin --gears compliant --runs 120:11 600:11 90:7
  python -m firmware_py.cli.arm_margin --gears rigid --runs 120:11 --json
  python -m firmware_py.cli.arm_margin --gears compliant --observer-hz 300 --runs 45:11
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

from firmware_py.cli.conventions import CommandParser, add_json_argument, write_json


def _run_spec(text: str) -> tuple[float, int]:
    try:
        s, seed = text.split(":") if ":" in text else (text, "11")
        out = float(s), int(seed)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: want SECONDS[:SEED], e.g. 120:11") from None
    if not 1.0 <= out[0] <= 3600.0:
        raise argparse.ArgumentTypeError(f"{text!r}: seconds must be within 1..3600")
    return out


def main(argv: list[str] | None = None) -> int:
    p = CommandParser(
        prog="python -m firmware_py.cli.arm_margin",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--gears", choices=("rigid", "compliant"), default="compliant")
    p.add_argument("--runs", type=_run_spec, nargs="+", default=[(120.0, 11)], metavar="S[:SEED]")
    p.add_argument(
        "--observer-hz", type=float, default=None, help="compliant gears: another observer gain"
    )
    add_json_argument(p, "the runs")
    a = p.parse_args(argv)
    if a.observer_hz is not None and not 0.1 <= a.observer_hz <= 450.0:
        p.error("--observer-hz must be within 0.1..450")
    from firmware_py.control.arm import CollisionConfig
    from firmware_py.sim import arm as A

    arm = A.arm_scenario()
    if a.gears == "compliant":
        arm = arm.with_effects(gear_compliance=True)
    cfg = A.with_gears(arm, CollisionConfig())
    if a.observer_hz is not None:
        cfg = replace(cfg, observer_hz=a.observer_hz)
    rows = []
    for seconds, seed in a.runs:
        t0 = time.process_time()
        out = A.guiding(seconds, arm, cfg, seed=seed)
        row = {
            "seconds": seconds,
            "seed": seed,
            "false_alarms": out["false_alarms"],
            "first_alarms": [f"t={e.t:.3f} s: {e.text()}" for e in out["events"][:3]],
            "impact_ratio": [round(x, 3) for x in out["impact_ratio"]],
            "load_ratio": [round(x, 3) for x in out["load_ratio"]],
            "worst_ratio": round(max(out["impact_ratio"] + out["load_ratio"]), 3),
            "peak_hand_Nm": [round(v, 2) for _, v in sorted(out["peak_hand_Nm"].items())],
            "cpu_s": round(time.process_time() - t0, 1),
        }
        rows.append(row)
        if a.json is None:
            print(
                f"{a.gears} {seconds:g} s seed {seed}: {row['false_alarms']} false alarms; "
                f"impact/threshold {row['impact_ratio']}, load/threshold {row['load_ratio']}; "
                f"{row['cpu_s']} CPU s",
                flush=True,
            )
            for line in row["first_alarms"]:
                print("  " + line)
    if a.json is not None:
        write_json(a.json, {"gears": a.gears, "observer_hz": cfg.observer_hz, "runs": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
