"""Virtual DC-servo joints answering on a CAN bus, in real time, until SIGINT or SIGTERM.

Each joint is a copy of the scenario's joint on nodes 1..N: it answers setpoints, SYNC,
DriveCommand and EStop frames as a drive would, and sends Encoder and Current feedback and a
Status heartbeat. Effects can be switched and tuned from the command line. With --arm, a whole
emulated arm (its URDF's coupled dynamics, one drive per joint on nodes 1..n) answers instead,
so the daemon or `identify --arm` can run against it from another process.

examples:
  firmware-py emulate                                   # teo_shoulder, 1 joint, virtual bus
  firmware-py emulate --interface socketcan --channel vcan0 --joints 6
  firmware-py emulate --scenario jitri_link --effect stribeck=on --set stribeck.fs_Nm=9
  firmware-py emulate --effect viscous=off --timeout-action damp --watchdog-ms 50
  firmware-py emulate --arm jitri5 -i socketcan -c vcan0   # the 6-joint arm, nodes 1..6
  firmware-py emulate --list                            # scenarios and their effects
  with-netns firmware-py emulate --interface udp_multicast --channel 239.74.163.2
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can

from firmware_py.cli.conventions import (
    DEFAULT_INTERFACE,
    add_bus_arguments,
    add_json_argument,
    write_json,
)
from firmware_py.emulator import EFFECT_DEFAULTS, EmulatorNode, Scenario, load_scenario
from firmware_py.emulator.arm import ArmScenario, load_arm
from firmware_py.emulator.scenario import scenario_names
from firmware_py.protocol import (
    BusOverloadError,
    FrameKind,
    FrameRate,
    check_load,
    default_codec,
    plan_load,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p, interface=DEFAULT_INTERFACE, channel="vcan0", python_can=False)
    p.add_argument("--scenario", default="teo_shoulder", help="name or TOML path (teo_shoulder)")
    p.add_argument(
        "--arm",
        help="a whole emulated arm instead: jitri5 or its TOML (nodes 1..n; --effect and"
        " --set apply to every joint)",
    )
    p.add_argument("--joints", type=int, default=1, help="number of joints, nodes 1..N (1)")
    p.add_argument("--nodes", default=None, help="explicit node ids, e.g. 1,2,5")
    p.add_argument("--feedback-hz", type=float, default=None, help="feedback rate (1000)")
    p.add_argument("--status-hz", type=float, default=None, help="heartbeat rate (50)")
    p.add_argument("--watchdog-ms", type=float, default=None, help="setpoint timeout (20)")
    p.add_argument("--timeout-action", choices=["brake", "damp", "coast"], default=None)
    p.add_argument("--sync", action="store_true", help="answer feedback on SYNC only")
    p.add_argument("--seconds", type=float, default=None, help="stop after S seconds")
    p.add_argument("--seed", type=int, default=0, help="noise seed (0)")
    p.add_argument(
        "--effect",
        action="append",
        default=[],
        metavar="NAME=on|off",
        help=f"switch an effect: {', '.join(EFFECT_DEFAULTS)}",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="EFFECT.PARAM=VALUE",
        help="set an effect parameter (also switches the effect on)",
    )
    p.add_argument(
        "--latency",
        action="store_true",
        help="measure feedback-out to next-setpoint-in per joint, on this process's clock",
    )
    p.add_argument(
        "--rt", action="store_true", help="SCHED_FIFO (priority 50) and no GC while running"
    )
    p.add_argument("--list", action="store_true", help="list scenarios and effects, then exit")
    add_json_argument(p, "the final summary")


def _parse_on_off(s: str) -> tuple[str, bool]:
    name, sep, val = s.partition("=")
    if not sep or val.lower() not in ("on", "off", "1", "0", "true", "false"):
        raise ValueError(f"--effect {s!r}: expected NAME=on or NAME=off")
    return name, val.lower() in ("on", "1", "true")


def build_scenario(
    scenario: str | Path,
    effects: Sequence[str] = (),
    sets: Sequence[str] = (),
    *,
    feedback_hz: float | None = None,
    status_hz: float | None = None,
    watchdog_ms: float | None = None,
    timeout_action: str | None = None,
    sync: bool = False,
) -> Scenario:
    """A scenario with the command line's ``--effect NAME=on|off`` and ``--set
    EFFECT.PARAM=VALUE`` switches and drive settings applied (shared with ``identify --sim``)."""
    sc = load_scenario(scenario)
    return _apply(sc, effects, sets, feedback_hz, status_hz, watchdog_ms, timeout_action, sync)


def build_arm(
    arm: str | Path,
    effects: Sequence[str] = (),
    sets: Sequence[str] = (),
    *,
    feedback_hz: float | None = None,
    status_hz: float | None = None,
    watchdog_ms: float | None = None,
    timeout_action: str | None = None,
    sync: bool = False,
) -> ArmScenario:
    """An emulated arm with the same switches as ``build_scenario``, on every joint."""
    a = load_arm(arm)
    return _apply(a, effects, sets, feedback_hz, status_hz, watchdog_ms, timeout_action, sync)


def _apply(
    sc: Any,
    effects: Sequence[str],
    sets: Sequence[str],
    feedback_hz: float | None,
    status_hz: float | None,
    watchdog_ms: float | None,
    timeout_action: str | None,
    sync: bool,
) -> Any:
    switches: dict[str, Any] = {}
    for e in effects:
        name, on = _parse_on_off(e)
        switches[name] = on
    params: dict[str, dict[str, Any]] = {}
    for s in sets:
        key, sep, val = s.partition("=")
        effect, dot, param = key.partition(".")
        if not sep or not dot:
            raise ValueError(f"--set {s!r}: expected EFFECT.PARAM=VALUE")
        v: Any = [float(x) for x in val.split(",")] if "," in val else float(val)
        params.setdefault(effect, {})[param] = v
    for effect, p in params.items():
        if switches.get(effect) is False:
            raise ValueError(f"--set {effect}.*: but --effect {effect}=off")
        switches[effect] = p
    if switches:
        sc = sc.with_effects(**switches)
    drive: dict[str, Any] = {}
    if feedback_hz is not None:
        drive["feedback_hz"] = feedback_hz
    if status_hz is not None:
        drive["status_hz"] = status_hz
    if watchdog_ms is not None:
        drive["watchdog_ms"] = watchdog_ms
    if timeout_action is not None:
        drive["timeout_action"] = timeout_action
    if sync:
        drive["sync_mode"] = True
    return sc.replace_drive(**drive) if drive else sc


def _load_rates(sc: Scenario | ArmScenario, nodes: list[int]) -> list[FrameRate]:
    codec = default_codec()
    rates = []
    fb = 0.0 if sc.drive.sync_mode else sc.drive.feedback_hz
    for n in nodes:
        for kind, hz in (
            (FrameKind.ENCODER, fb),
            (FrameKind.CURRENT, fb),
            (FrameKind.STATUS, sc.drive.status_hz),
            (FrameKind.BRIDGE, sc.drive.status_hz),  # with every periodic Status
        ):
            lay = codec.layout(kind, n)
            rates.append(FrameRate(lay.name, lay.frame_id, lay.dlc, hz))
    return rates


def _only_loopback() -> bool:
    """True inside a network namespace with nothing but ``lo`` (with-netns)."""
    net = Path("/sys/class/net")
    try:
        return {p.name for p in net.iterdir()} <= {"lo"}
    except OSError:
        return False


def _list() -> None:
    for name in scenario_names():
        sc = load_scenario(name)
        off = [e for e in EFFECT_DEFAULTS if e not in sc.effects]
        print(f"{name}: {sc.description}")
        print(f"  on:  {', '.join(sc.effects) or '-'}")
        print(f"  off: {', '.join(off)}")


def latency_summary(lat_s: list[float]) -> dict[str, float]:
    """p50/p99/max in µs of feedback-out -> next-setpoint-in (the loop's end-to-end latency)."""
    if not lat_s:
        return {"n": 0}
    xs = sorted(lat_s)

    def pct(p: float) -> float:
        return 1e6 * xs[min(len(xs) - 1, int(p / 100 * len(xs)))]

    return {"n": len(xs), "p50_us": pct(50), "p99_us": pct(99), "max_us": 1e6 * xs[-1]}


def request_realtime(priority: int = 50) -> list[str]:
    """SCHED_FIFO and the GC off; returns what could not be had (said, never silent)."""
    missing = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        missing.append(f"SCHED_FIFO ({e})")
    gc.disable()
    return missing


def run(args: argparse.Namespace) -> int:
    if args.list:
        _list()
        return 0
    sc: Scenario | ArmScenario
    try:
        build = build_arm if args.arm else build_scenario
        sc = build(
            args.arm or args.scenario,
            args.effect,
            args.set,
            feedback_hz=args.feedback_hz,
            status_hz=args.status_hz,
            watchdog_ms=args.watchdog_ms,
            timeout_action=args.timeout_action,
            sync=args.sync,
        )
    except (ValueError, FileNotFoundError, TypeError) as e:
        print(f"firmware-py emulate: {e}", file=sys.stderr)
        return 2
    try:
        joints = sc.n if isinstance(sc, ArmScenario) else args.joints
        nodes = (
            [int(x) for x in args.nodes.split(",")] if args.nodes else list(range(1, joints + 1))
        )
        if isinstance(sc, ArmScenario) and (len(nodes) != sc.n or args.joints not in (1, sc.n)):
            raise ValueError(f"arm {sc.name} has {sc.n} joints, one node each")
        bad = [n for n in nodes if n not in default_codec().nodes]
        if bad or not nodes:
            raise ValueError(f"nodes {bad or nodes} are not in the DBC (1..16)")
    except ValueError as e:
        print(f"firmware-py emulate: --nodes/--joints: {e}", file=sys.stderr)
        return 2
    if args.interface == "udp_multicast" and not _only_loopback():
        print(
            "firmware-py emulate: udp_multicast would reach the local network; run it in an "
            "isolated network namespace with only lo (`unshare -n`, `ip netns exec`)",
            file=sys.stderr,
        )
        return 2
    report = plan_load(_load_rates(sc, nodes), args.bitrate)
    try:
        warnings = check_load(report)
    except BusOverloadError as e:
        print(f"firmware-py emulate: {e}", file=sys.stderr)
        return 2
    for w in warnings or [report.summary()]:
        print(w, file=sys.stderr)
    kwargs: dict[str, Any] = {"interface": args.interface, "channel": args.channel}
    if args.bitrate:
        kwargs["bitrate"] = args.bitrate
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError) as e:
        print(
            f"firmware-py emulate: cannot open {args.interface} {args.channel}: {e}",
            file=sys.stderr,
        )
        return 1
    stop = threading.Event()
    if args.rt:
        for m in request_realtime():
            print(f"warning: --rt could not get {m}", file=sys.stderr)

    def _stop(_sig: int, _frm: object) -> None:
        stop.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        node = EmulatorNode(bus, sc, nodes=nodes, seed=args.seed, trace=args.latency)
        effects = (
            sorted({e for j in sc.joints for e in j.effects})
            if isinstance(sc, ArmScenario)
            else list(sc.effects)
        )
        print(
            f"emulating {sc.name} on nodes {nodes} over {args.interface} {args.channel}; "
            f"effects: {', '.join(effects)}; Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        timing = node.run_realtime(stop, duration=args.seconds)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        bus.shutdown()
        gc.enable()
    summary = {"scenario": sc.name, "sim_time_s": node.time, **timing, "joints": node.summary()}
    summary["bus"] = node.counters
    if args.latency:
        summary["latency"] = latency_summary(node.latencies_s)
    if args.json:
        write_json(args.json, summary)
    else:
        print(
            f"stopped after {node.time:.2f} s simulated ({timing['skipped_s']:.3f} s skipped); "
            f"frames sent {node.counters['sent']}, received {node.counters['received']}",
            file=sys.stderr,
        )
        if "feedback_late_p99_us" in timing:
            print(
                "  feedback lateness p50 {feedback_late_p50_us:.0f} µs, p99 "
                "{feedback_late_p99_us:.0f} µs, max {feedback_late_max_us:.0f} µs".format(**timing),
                file=sys.stderr,
            )
        for j in summary["joints"]:
            print(
                f"  node {j['node']}: {j['state']:<8} q={j['q']:+.4f} rad "
                f"accepted={j['accepted']} refused={j['refused']} crc={j['crc_errors']} "
                f"counter={j['counter_errors']} frame={j['frame_errors']}",
                file=sys.stderr,
            )
    return 0
