"""``firmware-py demo --arm jitri5``: the whole arm in lock-step simulated time (issue 10).

The hand drags link 2 from vertical to horizontal and back, twice, with every other joint held
(seed 000, Fig. 14), without compensation and with it; the plot shows joint 2's current for
both, and the table every joint's peak hand torque. Then the arm's acceptance figures: hold
drift after release from 5 random poses, the collision stop, false alarms over a hand-guiding
run, and a payload that arrives unannounced (flagged) or announced (held).
"""

from __future__ import annotations

import argparse
import sys
import time

from firmware_py.cli.conventions import out_dir, write_json
from firmware_py.emulator.arm import arm_names
from firmware_py.model import Mode
from firmware_py.sim.arm import arm_figures, arm_scenario, fig14, peak_hand, plot_fig14

ARM_CRITERIA = {
    "hold_drift_deg": ("<", 0.5, "worst joint drift 2 s after release, 5 random poses [°]"),
    "collision_detect_cycles": ("<=", 2, "daemon cycles from first contact to the stop"),
    "collision_mode": ("==", "gravity", "the mode after a collision"),
    "false_alarms": ("==", 0, "collision reports while hand-guiding"),
    "payload_unannounced_flagged": ("==", True, "an unannounced 1.937 kg payload is flagged"),
    "payload_announced_hold_drift_deg": ("<", 0.5, "drift after an announced payload [°]"),
}


def _ok(op: str, v: object, lim: object) -> bool:
    if op == "<":
        return v < lim  # type: ignore[operator]
    if op == "<=":
        return v <= lim  # type: ignore[operator]
    return v == lim


def figures_table(fig: dict[str, object]) -> str:
    lines = [f"{'figure':<34} {'value':>10}  {'target':>10}  ok   meaning"]
    for k, (op, lim, what) in ARM_CRITERIA.items():
        v = fig[k]
        shown = f"{v:10.4f}" if isinstance(v, float) else f"{v!s:>10}"
        ok = "yes" if _ok(op, v, lim) else "NO "
        lines.append(f"{k:<34} {shown}  {op + ' ' + str(lim):>10}  {ok:<4} {what}")
    return "\n".join(lines)


def run_arm_demo(args: argparse.Namespace) -> int:
    if args.arm not in arm_names():
        print(f"firmware-py demo: no arm {args.arm!r}; shipped: {arm_names()}", file=sys.stderr)
        return 2
    if not args.guide_s > 0:
        print("firmware-py demo: --guide-s must be positive", file=sys.stderr)
        return 2
    arm = arm_scenario(args.arm)
    if args.json:
        print(f"{arm.name}: acceptance figures in lock-step simulated time", file=sys.stderr)
        write_json(args.json, arm_figures(args.guide_s, arm), indent=None)
        return 0
    mode = Mode(args.mode)
    print(
        f"demo: {arm.name}, {arm.n} joints, payload {arm.payload_kg} kg, lock-step simulated time"
    )
    print("session: link 2 dragged vertical → horizontal → vertical twice (seed 000, Fig. 14)")
    t0 = time.process_time()
    runs = fig14(mode, arm)
    print(f"  ran 2 × {runs['on'].result.t[-1]:.1f} s in {time.process_time() - t0:.1f} s CPU")
    off, on = peak_hand(runs["off"]), peak_hand(runs["on"])
    print(f"\npeak hand torque per joint [N·m], without / with compensation ({mode.value}):")
    print(f"{'joint':>6} {'without':>10} {'with':>10} {'ratio':>8}")
    for n in sorted(off):
        ratio = on[n] / off[n] if off[n] > 0 else float("nan")
        print(f"{n:>6} {off[n]:10.3f} {on[n]:10.3f} {ratio:8.3f}")
    if args.plot:
        path = (
            getattr(args, "plot_file", None) or out_dir(args, "demo") / f"demo_{arm.name}_fig14.png"
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        plot_fig14(runs, path, f"{arm.name}: joint 2 current in teaching (seed 000, Fig. 14)")
        print(f"plot: {path.resolve()}")
    if not args.no_figures:
        print(f"\nacceptance figures (lock-step, true model, {args.guide_s:g} s of guiding):")
        print(figures_table(arm_figures(args.guide_s, arm)))
    return 0
