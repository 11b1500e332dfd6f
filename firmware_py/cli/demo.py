"""Hand-guiding demo on the teo_shoulder joint: emulator and daemon, no hardware needed.

A scripted hand drags the joint from hanging to horizontal and back, once with compensation
off and once with it on (zfzg by default); a results table and a plot in the manner of seed
000's Fig. 14 (current with and without compensation, and position, against time) follow. It
then runs the acceptance experiments in lock-step simulated time (exact and repeatable) and
prints their figures. The plot goes into --out DIR (default runs/demo-<time>/); --no-plot skips it.

With no arguments both sides run in this process, in threads, on python-can's virtual bus, in
real time at 500 Hz (two threads share one interpreter lock; if the emulator thread still falls
behind and the daemon trips on stale feedback, that run is repeated in lock-step and labelled).
With --interface socketcan --channel vcan0 the emulator runs as its own process
(`firmware-py emulate`) and the daemon in this one, at 100 Hz by default.

Examples:
  firmware-py demo
  firmware-py demo --json                 # the acceptance figures only, as one JSON object
  firmware-py demo --mode lfzg --xi 0.5 --out /tmp/demo   # /tmp/demo/demo_teo_shoulder.png
  firmware-py demo --interface socketcan --channel vcan0     # inside with-vcan
  firmware-py demo --arm jitri5           # six joints, 1937 g payload, Fig. 14, collision stop
  firmware-py demo --arm jitri5 --json --guide-s 60   # its figures; 10 min of guiding default
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

from firmware_py.cli.conventions import (
    DEFAULT_INTERFACE,
    add_json_argument,
    add_out_argument,
    add_plot_argument,
    interface_help,
    out_dir,
    write_json,
)
from firmware_py.control import CompensationController, ControlLoop, JointLimits, make_config
from firmware_py.control.bus import BusOpenError, open_bus
from firmware_py.control.runner import Runner, RunOptions
from firmware_py.model import Mode
from firmware_py.protocol import EStopReason
from firmware_py.sim import run_lockstep, run_threaded
from firmware_py.sim.experiments import acceptance_figures, acceptance_setup
from firmware_py.sim.session import RunTrace, plot_session, session_hand, session_to_dicts

TWO_PROCESS_RATE_HZ = 100.0  # the vcan guest: system calls ~100x slower than native
TWO_PROCESS_WATCHDOG_MS = 100.0
TWO_PROCESS_STALE = 10
THREADED_RATE_HZ = 500.0  # two Python threads share one GIL: 1 kHz is marginal on a busy machine
CRITERIA = {
    "hold_drift_deg": ("<", 0.5, "drift over 2 s after release, gravity and lfzg [°]"),
    "off_fall_deg": (">", 30.0, "fall after release in off mode [°]"),
    "glide_variation": ("<", 0.15, "zfzg speed change over 2 s after a 20 °/s push"),
    "lfzg_final_speed_dps": ("<", 0.5, "lfzg ξ=0.5 speed 2 s after the push [°/s]"),
    "effort_ratio": ("<", 0.10, "peak hand torque while sliding, zfzg / off, 10 °/s drag"),
    "breakaway_ratio": ("<", 1.1, "zfzg breakaway torque / the joint's static friction"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_json_argument(p, "only the acceptance figures")
    p.add_argument("--mode", default="zfzg", choices=[m.value for m in Mode if m is not Mode.OFF])
    p.add_argument("--xi", type=float, default=0.5, help="friction share in lfzg (0.5)")
    p.add_argument(
        "-i",
        "--interface",
        default=DEFAULT_INTERFACE,
        help=interface_help(DEFAULT_INTERFACE, python_can=False)
        + "; socketcan runs the emulator as a process",
    )
    p.add_argument("-c", "--channel", default=None, help="bus channel (vcan0 for socketcan)")
    p.add_argument("--rate", type=float, default=None, help="loop rate [Hz] (500; 100 on vcan)")
    add_out_argument(p, "demo", "the plot")
    add_plot_argument(p, "the session's plot (seed 000's Fig. 14)", default=True, old_path=True)
    p.add_argument(
        "--lockstep",
        "--sim",
        dest="lockstep",
        action="store_true",
        help="run the session in simulated time (--sim as for identify)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the acceptance experiments")
    p.add_argument("--no-rt", action="store_true", help="do not ask for SCHED_FIFO and mlockall")
    p.add_argument("--arm", default=None, help="a whole arm instead of one joint: jitri5")
    p.add_argument(
        "--guide-s", type=float, default=600.0, help="--arm: hand-guiding run for false alarms [s]"
    )


def _figures_table(fig: dict[str, float]) -> str:
    lines = [f"{'figure':<22} {'value':>9}  {'target':>8}  ok   meaning"]
    for k, v in fig.items():
        op, lim, what = CRITERIA[k]
        ok = v < lim if op == "<" else v > lim
        lines.append(f"{k:<22} {v:9.4f}  {op} {lim:<6g}  {'yes' if ok else 'NO ':<4} {what}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.arm is not None:
        from firmware_py.cli.demo_arm import run_arm_demo

        return run_arm_demo(args)
    if args.json:
        print("acceptance figures in lock-step simulated time", file=sys.stderr)
        write_json(args.json, acceptance_figures())
        return 0
    sc, model = acceptance_setup()
    kt_link = sc.joint.kt_Nm_A * sc.joint.gear_ratio
    hand = session_hand()
    seconds = hand.end + 0.5
    mode = Mode(args.mode)
    print(f"demo: {sc.name} with effects {', '.join(sc.effects)}, the true model")
    print(
        f"session: drag 0° → 90° → 0° by a virtual hand, {seconds:.1f} s per run; off, then {mode}"
    )
    try:
        if args.interface == "virtual":
            runs, clock = _in_process(sc, model, hand, seconds, mode, args)
        else:
            runs, clock = _two_process(sc, model, hand, seconds, mode, args)
    except (BusOpenError, RuntimeError) as e:
        print(f"firmware-py demo: {e}", file=sys.stderr)
        return 1
    print(f"\nsession results ({clock}):")
    keys = [
        "peak_hand_Nm",
        "breakaway_hand_Nm",
        "rms_hand_Nm",
        "peak_current_A",
        "max_angle_deg",
        "final_angle_deg",
    ]
    print(f"{'run':<18}" + "".join(f"{k:>19}" for k in keys))
    for r in runs.values():
        st = r.stats(kt_link)
        print(f"{r.label:<18}" + "".join(f"{st.get(k, float('nan')):17.3f}" for k in keys))
    if args.plot:
        title = f"{sc.name}: hand-guiding with and without compensation ({clock})"
        png = args.plot_file or out_dir(args, "demo") / f"demo_{sc.name}.png"
        path = plot_session(runs, png, kt_link, title)
        print(f"plot: {path.resolve()}")
    if not args.no_figures:
        print("\nacceptance figures (lock-step simulated time, true model):")
        print(_figures_table(acceptance_figures((sc, model))))
    return 0


def _in_process(sc, model, hand, seconds, mode, args) -> tuple[dict[str, RunTrace], str]:  # noqa: ANN001
    rate = args.rate or THREADED_RATE_HZ
    sc = sc.replace_drive(feedback_hz=rate)
    cfg = make_config((1,), rate_hz=rate, limits=JointLimits(velocity=3.0))
    runs: dict[str, RunTrace] = {}
    clocks = set()
    for key, m in (("off", Mode.OFF), ("on", mode)):
        ctl = CompensationController({1: model}, m, args.xi, rate_hz=rate)
        res = None
        if not args.lockstep:
            res = run_threaded(sc, ctl, seconds=seconds, config=cfg, hand=hand, rt=not args.no_rt)
            lat = res.loop.lateness.summary()
            print(
                f"  {m.value}: real time at {rate:g} Hz, lateness p50 {lat['p50_us']:.0f} µs, "
                f"p99 {lat['p99_us']:.0f} µs, overruns {res.loop.overruns}; {res.extra['rt']}"
            )
            trip = res.loop.safety.latched
            if trip is not None:
                print(f"  {m.value}: {trip.reason.name} at cycle {trip.cycle}: {trip.detail}")
                if trip.reason is EStopReason.FEEDBACK_LOSS:
                    print(
                        "  the emulator thread fell behind (one GIL, a loaded machine): "
                        "this run is repeated in lock-step simulated time"
                    )
                    res = None
        if res is None:
            ctl = CompensationController({1: model}, m, args.xi, rate_hz=rate)
            res = run_lockstep(sc, ctl, seconds=seconds, config=cfg, hand=hand)
        clocks.add(res.clock)
        j = res.joint(1)
        label = (
            "off" if m is Mode.OFF else (f"{m.value} ξ={args.xi}" if m is Mode.LFZG else m.value)
        )
        runs[key] = RunTrace(f"{label} ({res.clock})", res.t, j.q, j.i_meas, j.hand_torque)
    return runs, " and ".join(sorted(clocks)) + ", one process, virtual bus"


def _two_process(sc, model, hand, seconds, mode, args) -> tuple[dict[str, RunTrace], str]:  # noqa: ANN001
    rate = args.rate or TWO_PROCESS_RATE_HZ
    channel = args.channel or "vcan0"
    print(
        f"  two processes at {rate:g} Hz: drive watchdog {TWO_PROCESS_WATCHDOG_MS:g} ms and "
        f"stale limit {TWO_PROCESS_STALE} cycles, so the slow vcan guest's stalls do not stop it"
    )
    data = tomllib.loads(Path(sc.source).read_text())
    for name, spec in data.get("effects", {}).items():
        spec["enabled"] = name in sc.effects
    data["hand"] = session_to_dicts(hand)
    data.setdefault("drive", {})["feedback_hz"] = rate
    data["drive"]["watchdog_ms"] = TWO_PROCESS_WATCHDOG_MS
    runs: dict[str, RunTrace] = {}
    with tempfile.TemporaryDirectory(prefix="fwpy-demo-") as tmp:
        scen = Path(tmp) / "demo_scenario.toml"
        scen.write_text(tomli_w.dumps(data))
        for key, m in (("off", Mode.OFF), ("on", mode)):
            runs[key] = _one_two_process_run(
                scen, model, m, args.xi, rate, args.interface, channel, seconds
            )
    return runs, f"real time, two processes on {args.interface}:{channel} at {rate:g} Hz"


def _one_two_process_run(scen, model, mode, xi, rate, interface, channel, seconds) -> RunTrace:  # noqa: ANN001
    cmd = [sys.executable, "-m", "firmware_py.cli.main", "emulate", "--interface", interface]
    cmd += ["--channel", channel, "--scenario", str(scen), "--seconds", f"{seconds + 2:g}"]
    emu = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    try:
        assert emu.stderr is not None
        for line in emu.stderr:  # wait until it is on the bus
            if line.startswith("emulating"):
                break
        else:
            raise RuntimeError(f"the emulator did not start (exit {emu.wait()})")
        bus = open_bus(interface, channel)
        cfg = make_config(
            (1,), rate_hz=rate, limits=JointLimits(velocity=3.0), stale_cycles=TWO_PROCESS_STALE
        )
        loop = ControlLoop(bus, cfg, CompensationController({1: model}, mode, xi, rate_hz=rate))
        runner = Runner(loop, RunOptions(rate_hz=rate, duration_s=seconds, rt=True), say=print)
        t, q, cur = [], [], []
        t0 = time.monotonic()

        def sample() -> None:
            fb = loop.table.joints[1]
            t.append(time.monotonic() - t0)
            q.append(fb.q)
            cur.append(fb.current)

        runner.between_cycles.append(sample)
        try:
            runner.run()
        finally:
            bus.shutdown()
        for msg in loop.messages:
            if "E-STOP" in msg:
                print(f"  {mode.value}: {msg}")
    finally:
        emu.terminate()
        emu.wait(timeout=10)
    label = "off" if mode is Mode.OFF else mode.value
    qa = np.nan_to_num(np.asarray(q, float))
    return RunTrace(label, np.asarray(t), qa, np.nan_to_num(np.asarray(cur, float)), None)
