"""``firmware-py bench --only safety``: the figures of SAFETY.md.

- fuzz: 10⁶ random frames through the daemon's receive path and the emulated drives, 10⁴
  mutated CSVs, model files and configs through their loaders (quick: 10⁵ and 10³).
- reactions: each hazard of SAFETY.md, ≥ 100 lock-step runs (quick: 20) with the onset moved
  by one cycle each run; the reaction is counted in the reacting side's clock (daemon cycles at
  1 kHz, or the emulator's 10 kHz sub-steps), so median and worst are exact, not timed.
- faults: frame loss (1, 10, 50 %), delayed and reordered feedback, SIGSTOP for 50 ms, a
  junk flood at ID 0x000 while an e-stop is sent, a 10× Hall spike: what the daemon and the
  drives did, per run.
- record: ``--record`` under a 30,000 frames/s flood for 60 s (quick 5 s) in real time,
  recorded frames checked against the sender's count.
"""

from __future__ import annotations

import json
import math
import os
import random
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can

from firmware_py.cli.estop import estop_message
from firmware_py.control import CompensationController, FrameRecorder, JointLimits, make_config
from firmware_py.control.feedback import JointFeedback
from firmware_py.control.loop import ControlLoop
from firmware_py.control.runner import Runner, RunOptions
from firmware_py.emulator import HandScript, Push, SpringDrag
from firmware_py.model import Mode
from firmware_py.protocol import DriveState, EStopReason, FrameKind, default_codec
from firmware_py.sim import vcan_bench
from firmware_py.sim.experiments import (
    DRAG_DAMPING,
    DRAG_STIFFNESS,
    acceptance_setup,
    motor_data,
)
from firmware_py.sim.fuzz import fuzz_frames, fuzz_loaders
from firmware_py.sim.lockstep import LockStep, unique_channel

CODEC = default_codec()
LIMITS = JointLimits(velocity=8.0, current=5.0)
SETTLE_S = 0.2  # every run first holds the arm at 1 rad, running


def _sim(
    setup: tuple, source: Any = None, motor: dict[str, float] | None = None, **cfg: Any
) -> LockStep:
    """The arm held at 1 rad in gravity mode, running; ``motor``: the daemon's motor data
    (JointConfig's drive fields: the back-EMF stuck-encoder check runs), ``cfg``: more of
    the config (layout, status_hz)."""
    sc, model = setup
    src = source or CompensationController({1: model}, Mode.GRAVITY)
    config = make_config((1,), motor=motor, **{"limits": LIMITS, **cfg})
    sim = LockStep(sc.replace_joint(q_init_rad=1.0), src, config=config)
    sim.run(SETTLE_S)
    return sim


_stats = vcan_bench.stats


class _NanAfter:
    """The compensation, until its model turns NaN at ``t0`` (a term gone bad)."""

    def __init__(self, inner: CompensationController, t0: float) -> None:
        self.inner, self.t0 = inner, t0

    def commands(self, t: float, fb: Mapping[int, JointFeedback]) -> dict[int, float]:
        return (
            {n: math.nan for n in self.inner.models} if t >= self.t0 else self.inner.commands(t, fb)
        )

    def finished(self, t: float) -> bool:
        return False


class _Lossy:
    """A bus end that loses a share of what it sends, or holds frames back and lets them out
    late and out of order: the faults of a bad cable or an overloaded gateway."""

    def __init__(self, bus: can.BusABC, rng: random.Random, loss: float = 0.0, delay: int = 0):
        self.bus, self.rng, self.loss, self.delay = bus, rng, loss, delay
        self.held: list[can.Message] = []
        self.lost = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.rng.random() < self.loss:
            self.lost += 1
            return
        if self.delay:
            self.held.append(msg)
            if len(self.held) > self.delay:
                self.rng.shuffle(self.held)
                for m in self.held:
                    self.bus.send(m)
                self.held = []
            return
        self.bus.send(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout)


def _trip_cycles(sim: LockStep, onset: int, limit_s: float = 0.5) -> tuple[float, str]:
    sim.run(limit_s, on_cycle=lambda k, t, loop, emu: loop.safety.latched is not None)
    trip = sim.loop.safety.latched
    return (math.nan, "none") if trip is None else (trip.cycle - onset, trip.reason.name)


def reactions(runs: int) -> dict[str, Any]:
    setup = acceptance_setup()
    sc, model = setup
    out: dict[str, Any] = {}
    per_cycle = sc.drive.substep_hz / 1000.0
    cases: dict[str, list[float]] = {}
    reasons: dict[str, Counter[str]] = {}

    def note(name: str, value: float, reason: str) -> None:
        cases.setdefault(name, []).append(value)
        reasons.setdefault(name, Counter())[reason] += 1

    for r in range(runs):
        lead = r % 10  # move the onset by a cycle a run
        # feedback loss: the emulator dies (daemon cycles to the e-stop)
        with _sim(setup) as sim:
            sim.run(lead / 1000.0)
            sim.emulator_alive = False
            note("feedback_loss_cycles", *_trip_cycles(sim, sim.loop.cycle_index))
        # an encoder that jumps 1 rad
        with _sim(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as rogue:
            sim.run(lead / 1000.0)
            j = sim.loop.table.joints[1]
            rogue.send(
                CODEC.message(
                    FrameKind.ENCODER,
                    1,
                    position=j.q + 1.0,
                    velocity=j.qd,
                    counter=(j.encoder_counter + 1) & 0xFF,
                )
            )
            note("encoder_jump_1rad_cycles", *_trip_cycles(sim, sim.loop.cycle_index))
        # a model that turns NaN
        t_nan = SETTLE_S + (lead + 1) / 1000
        with _sim(setup, _NanAfter(CompensationController({1: model}), t_nan)) as sim:
            onset = math.ceil(t_nan * 1000 - 1e-9)  # the first cycle whose command is NaN
            note("nan_command_cycles", *_trip_cycles(sim, onset))
        # an e-stop from another node: sub-steps until the drive latched (and braked)
        with _sim(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as tool:
            sim.run(lead / 1000.0)
            sent = sim.emulator.substeps
            tool.send(estop_message())
            sim.run(0.05)
            at = sim.emulator.joint(1).event_substeps("estop")
            note("bus_estop_to_drive_substeps", (at[0] - sent) if at else math.nan, "ESTOP")
        # the daemon dies: sub-steps from the last setpoint to the drive's timeout (watchdog)
        with _sim(setup) as sim:
            sim.run(lead / 1000.0)
            sim.daemon_alive = False
            sim.run(0.1)
            d = sim.emulator.joint(1).drive
            at = sim.emulator.joint(1).event_substeps("timeout")
            note(
                "daemon_death_watchdog_substeps",
                (at[0] - d.last_feed) if at else math.nan,
                "TIMEOUT",
            )
        # SIGSTOP for 50 ms: the drive's watchdog (20 ms) brakes; the daemon, back, sees it
        with _sim(setup) as sim:
            sim.daemon_alive = False
            sim.run(0.05 + lead / 1000.0)
            sim.daemon_alive = True
            resumed = sim.loop.cycle_index
            cyc, why = _trip_cycles(sim, resumed)
            braked = sim.emulator.joint(1).drive.state is DriveState.TIMEOUT
            note("sigstop_50ms_trip_cycles_after_resume", cyc, why + ("+braked" if braked else ""))
    for name, xs in cases.items():
        good = [x for x in xs if not math.isnan(x)]
        out[name] = _stats(good) if good else {"runs": 0}
        out[name]["outcomes"] = dict(reasons[name])
    out["substeps_per_cycle"] = per_cycle
    return out


PUSH_NM = 40.0  # a hard shove: the joint passes the ~2.1 rad/s where its bridge saturates
PUSH_S = 0.25


def stuck_run(
    setup: tuple, lead: int, stuck: bool = True, push_nm: float = PUSH_NM, motor: bool = False
) -> dict[str, Any]:
    """One run: the arm held at 1 rad in gravity mode, the encoder sticks (``stuck``) ``lead``
    cycles in, 50 ms later a hand shoves the joint (``push_nm`` for PUSH_S). Counts the cycles
    from the shove, and from the first cycle the measured current missed the command beyond
    the band with the position frozen, to the trip; how far and how fast the joint moved.
    ``motor``: the daemon has the motor's data (the back-EMF check runs too)."""
    with _sim(setup, motor=motor_data(setup[0]) if motor else None) as sim:
        sim.run(lead / 1000.0)
        joint = sim.emulator.joint(1)
        q0 = joint.q
        if stuck:
            sim.emulator.stick_encoder(1)
        sim.run(0.05)
        shove = sim.loop.cycle_index
        sim.emulator.set_hand(1, HandScript([Push(0.0, PUSH_S, push_nm)]))
        first: list[int] = []
        peak = [0.0]

        def watch(k: int, t: float, loop: ControlLoop, emu: Any) -> bool:
            peak[0] = max(peak[0], abs(emu.joint(1).qd))
            if not first and loop.safety.stuck[1] == 1:
                first.append(loop.cycle_index)
            return loop.safety.latched is not None

        sim.run(1.0, on_cycle=watch)
        trip = sim.loop.safety.latched
        qd_trip = abs(joint.qd)
        sim.run(0.005)  # the e-stop reaches the drive
        return {
            "trip": trip.reason.name if trip else "none",
            "from_shove": (trip.cycle - shove) if trip else math.nan,
            "from_band": (trip.cycle - first[0]) if trip and first else math.nan,
            "moved_mrad": abs(joint.q - q0) * 1000.0,
            "qd_at_trip": qd_trip if trip else math.nan,
            "peak_qd": peak[0],
            "braked": joint.brake_engaged,
        }


DRAG_MRAD = 200.0  # the slow drags move the joint 0.2 rad (1.0 → 0.8) on a minimum-jerk path
SLOW_SPEEDS = (0.15, 0.4, 1.0, 1.8)  # rad/s peak: all below the ~2.1 rad/s of saturation


def drag_run(
    setup: tuple,
    peak_rad_s: float,
    stuck: bool = True,
    r_scale: float = 1.0,
    sign: float = -1.0,
    lead: int = 0,
    **cfg: Any,
) -> dict[str, Any]:
    """One run for the back-EMF check: the arm held at 1 rad in gravity mode with the daemon
    given the motor's data (R × ``r_scale``: a data sheet off by that much), the encoder
    sticks (``stuck``), then a hand drags the joint DRAG_MRAD (``sign``: down or up) with a
    peak speed of ``peak_rad_s``. Trip, how far the joint had moved from where the encoder
    froze, its peak speed; ``setup`` may carry a scenario with other sensors (noise).
    ``lead``: cycles run first, moving the onset against the Bridge frames' schedule."""
    sc, _ = setup
    motor = motor_data(sc)
    motor["resistance_ohm"] *= r_scale
    dq = sign * DRAG_MRAD / 1000.0
    t_drag = 1.875 * abs(dq) / peak_rad_s  # minimum jerk: peak speed 1.875 Δq / T
    with _sim(setup, motor=motor, **cfg) as sim:
        sim.run(lead / sim.config.rate_hz)
        joint = sim.emulator.joint(1)
        q0 = joint.q
        if stuck:
            sim.emulator.stick_encoder(1)
        drag = SpringDrag(0.05, 0.05 + t_drag, q0, q0 + dq, DRAG_STIFFNESS, DRAG_DAMPING, None)
        sim.emulator.set_hand(1, HandScript([drag]))
        peak = [0.0]
        moved = [math.nan]

        def watch(k: int, t: float, loop: ControlLoop, emu: Any) -> bool:
            peak[0] = max(peak[0], abs(emu.joint(1).qd))
            if loop.safety.latched is not None:
                moved[0] = abs(emu.joint(1).q - q0) * 1000.0
                return True
            return False

        sim.run(t_drag + 0.3, on_cycle=watch)
        trip = sim.loop.safety.latched
        sim.run(0.005)  # the e-stop reaches the drive
        return {
            "trip": trip.reason.name if trip else "none",
            "detail": trip.detail if trip else "",
            "moved_at_trip_mrad": moved[0],
            "moved_mrad": abs(joint.q - q0) * 1000.0,
            "peak_qd": peak[0],
            "braked": joint.brake_engaged,
        }


def stuck_encoder_slow(runs: int) -> dict[str, Any]:
    """The back-EMF check: the stuck encoder during slow drags at each of SLOW_SPEEDS, down
    and up, ``runs`` runs in all; the same drags with a healthy encoder, with noisy sensors
    and with the data sheet's R 10 % off either way (no trip wanted)."""
    setup = acceptance_setup()
    sc, model = setup
    noisy = (sc.replace_joint(hall_noise_A=0.03, hall_offset_A=0.1, hall_gain_error=0.03), model)
    out: dict[str, Any] = {}
    for v in SLOW_SPEEDS:
        n = max(2, runs // 10)  # the onset moved over one 20 ms Bridge period
        rs = [drag_run(setup, v, True, sign=(-1.0) ** r, lead=20 * r // n) for r in range(n)]
        ok = [r for r in rs if r["trip"] == "ENCODER_STUCK"]
        out[f"stuck_encoder_drag_{v:g}_rad_s"] = {
            "runs": len(rs),
            "outcomes": dict(Counter(r["trip"] for r in rs)),
            "moved_at_trip_mrad": _stats([r["moved_at_trip_mrad"] for r in ok]) if ok else {},
            "braked": sum(r["braked"] for r in rs),
        }
    healthy = [
        drag_run(su, v, False, r_scale=rs, sign=sg)
        for su in (setup, noisy)
        for v in (*SLOW_SPEEDS, 2.5)
        for rs in (0.9, 1.0, 1.1)
        for sg in (-1.0, 1.0)
    ]
    out["healthy_encoder_drags"] = {
        "runs": len(healthy),
        "outcomes": dict(Counter(r["trip"] for r in healthy)),
        "peak_qd": _stats([r["peak_qd"] for r in healthy]),
    }
    return out


ARM_POSE = (0.0, 0.6, 0.4, 0.3, 0.0, 0.0)  # rad: the JITRI5-like arm bent, gravity on 2-4


def arm_stuck_run(node: int, stuck: bool = True, peak_rad_s: float = 0.3) -> dict[str, Any]:
    """The arm (jitri5, coupled dynamics, the daemon's arm controller in gravity mode with
    each joint's motor data) held at ARM_POSE; joint ``node``'s encoder sticks at 0.3 s
    (``stuck``), from 0.4 s a firm hand drags that joint 0.2 rad down with a peak speed of
    ``peak_rad_s``. Trip, its detail, the joint's peak speed and whether its drive braked."""
    import numpy as np

    from firmware_py.sim import arm as A

    a = A.arm_scenario().with_q_init(np.array(ARM_POSE))
    ctl = A.arm_controller(a, Mode.GRAVITY)
    k = node - 1
    kk, cc = A.GRIP[A._group(a, k)]
    dq = -DRAG_MRAD / 1000.0
    t_drag = 1.875 * abs(dq) / peak_rad_s
    hands = {
        node: HandScript([SpringDrag(0.4, 0.4 + t_drag, ARM_POSE[k], ARM_POSE[k] + dq, kk, cc)])
    }
    done: list[bool] = []

    def on_cycle(c: int, t: float, loop: ControlLoop, emu: Any) -> bool:
        if stuck and not done and t >= 0.3:
            emu.stick_encoder(node)
            done.append(True)
        return loop.safety.latched is not None

    run = A.run_arm(a, ctl, 0.4 + t_drag + 0.3, hands, on_cycle)
    loop = run.result.loop
    trip = loop.safety.latched
    emu = run.result.emulator
    return {
        "trip": trip.reason.name if trip else "none",
        "detail": trip.detail if trip else "",
        "peak_qd": float(np.abs(run.result.joint(node).qd).max()),
        "moved_mrad": abs(emu.joint(node).q - ARM_POSE[k]) * 1000.0,
        "braked": emu.joint(node).brake_engaged,
    }


def arm_stuck_encoder() -> dict[str, Any]:
    """``arm_stuck_run`` for every joint of the arm, stuck and healthy (needs Pinocchio)."""
    try:
        import pinocchio  # noqa: F401
    except ImportError as e:
        return {"arm_stuck_encoder_skipped": f"no Pinocchio: {e}"}
    out: dict[str, Any] = {}
    for node in range(1, 7):
        r = arm_stuck_run(node, True)
        h = arm_stuck_run(node, False)
        out[f"arm_stuck_encoder_j{node}"] = {
            "trip": r["trip"],
            "braked": r["braked"],
            "moved_at_stop_mrad": r["moved_mrad"],
            "healthy_trip": h["trip"],
            "healthy_peak_qd": h["peak_qd"],
        }
    return out


def stuck_encoder(runs: int) -> dict[str, Any]:
    """The stuck encoder: reactions over ``runs`` lock-step runs (the onset moved by a cycle a
    run), the same runs with a healthy encoder (no trip), a slow shove that stays below the
    bridge's saturation, and the cases the check cannot see: a hand dragging the joint slowly
    while the encoder is stuck, and ``mode off`` (the current then never depends on q)."""
    setup = acceptance_setup()
    out: dict[str, Any] = {}
    rs = [stuck_run(setup, r % 10) for r in range(runs)]
    ok = [r for r in rs if r["trip"] == "ENCODER_STUCK"]
    out["stuck_encoder_shove"] = {
        "runs": runs,
        "push_Nm": PUSH_NM,
        "outcomes": dict(Counter(r["trip"] for r in rs)),
        "cycles_from_shove": _stats([r["from_shove"] for r in ok]) if ok else {},
        "cycles_from_band": _stats([r["from_band"] for r in ok]) if ok else {},
        "qd_at_trip": _stats([r["qd_at_trip"] for r in ok]) if ok else {},
        "moved_mrad": _stats([r["moved_mrad"] for r in rs]),
        "braked": sum(r["braked"] for r in rs),
    }
    ctl = [stuck_run(setup, r % 10, stuck=False) for r in range(max(10, runs // 5))]
    out["healthy_encoder_shove"] = {
        "runs": len(ctl),
        "outcomes": dict(Counter(r["trip"] for r in ctl)),
        "peak_qd": _stats([r["peak_qd"] for r in ctl]),
    }
    # below saturation: unseen by the current check alone, seen with the motor's data
    for motor, tag in ((False, ""), (True, "_motor_data")):
        slow = stuck_run(setup, 0, push_nm=12.0, motor=motor)
        out[f"stuck_encoder_slow_shove{tag}"] = {
            k: slow[k] for k in ("trip", "peak_qd", "moved_mrad")
        }
        # a hand drags the joint 0.3 rad with the encoder stuck and lets go
        hand = HandScript([SpringDrag(0.25, 0.75, 1.0, 0.7, DRAG_STIFFNESS, DRAG_DAMPING, 1.0)])
        with _sim(setup, motor=motor_data(setup[0]) if motor else None) as sim:
            sim.emulator.stick_encoder(1)
            sim.emulator.set_hand(1, hand)
            sim.run(2.0)
            trip = sim.loop.safety.latched
            out[f"stuck_encoder_hand_drags_joint{tag}"] = {
                "trip": trip.reason.name if trip else "none",
                "true_q_end": sim.emulator.joint(1).q,
                "encoder_q": sim.loop.table.joints[1].q,
            }
    return out


def faults(runs: int, seconds: float = 2.0) -> dict[str, Any]:
    """Outcomes of degraded buses and bad frames: per fault, how many runs tripped (why) and
    how far the held arm moved."""
    setup = acceptance_setup()
    out: dict[str, Any] = {}

    def run_case(name: str, prepare: Callable[[LockStep, random.Random], None]) -> None:
        outcomes: Counter[str] = Counter()
        moved: list[float] = []
        for r in range(runs):
            rng = random.Random(r)
            with _sim(setup) as sim:
                q0 = sim.emulator.joint(1).q
                prepare(sim, rng)
                sim.run(seconds)
                trip = sim.loop.safety.latched
                outcomes[trip.reason.name if trip else "no trip"] += 1
                moved.append(abs(sim.emulator.joint(1).q - q0))
        out[name] = {
            "runs": runs,
            "outcomes": dict(outcomes),
            "moved_rad_median": statistics.median(moved),
            "moved_rad_worst": max(moved),
        }

    for p in (0.01, 0.10, 0.50):

        def lossy(sim: LockStep, rng: random.Random, p: float = p) -> None:
            sim.emulator.bus = _Lossy(sim.bus_emu, rng, loss=p)  # type: ignore[assignment]
            sim.loop.bus = _Lossy(sim.bus_ctl, rng, loss=p)  # type: ignore[assignment]

        run_case(f"loss_{round(p * 100)}pct", lossy)

    def delayed(sim: LockStep, rng: random.Random) -> None:
        sim.emulator.bus = _Lossy(sim.bus_emu, rng, delay=4)  # type: ignore[assignment]

    run_case("feedback_delayed_reordered_4", delayed)

    def hall_spike(sim: LockStep, rng: random.Random) -> None:
        with can.Bus(interface="virtual", channel=sim.channel) as rogue:
            j = sim.loop.table.joints[1]
            rogue.send(
                CODEC.message(
                    FrameKind.CURRENT,
                    1,
                    current=max(-30.0, min(30.0, 10 * j.current)),
                    bus_voltage=24.0,
                    temperature=30.0,
                    counter=(j.current_counter + 1) & 0xFF,
                )
            )

    run_case("hall_spike_10x", hall_spike)
    return out


def junk_flood(runs: int) -> dict[str, Any]:
    """A babbling node at ID 0x000 (it wins every arbitration on a real bus), 50 frames a
    cycle (50,000/s, more than any 1 Mbit/s bus carries), for r % 10 cycles, then an
    operator's e-stop behind 50 more: which latch came first, and when. The daemon drains at
    most its budget a cycle (32 at 1 kHz), so the e-stop frame waits behind the backlog, and
    the drain at its budget for stale_cycles + 1 cycles is a BUS_FAULT (receive overload):
    either latches the daemon. In lock-step every frame arrives (no arbitration): the figure
    is the software path; on a real bus the drive's watchdog is what stops the joint."""
    setup = acceptance_setup()
    reasons: Counter[str] = Counter()
    from_flood, from_estop, drive = [], [], []
    drive_before = 0
    for r in range(runs):
        with _sim(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as junk:
            start = sim.loop.cycle_index
            for _ in range(r % 10):
                for _ in range(50):
                    junk.send(
                        can.Message(arbitration_id=0x000, data=bytes(8), is_extended_id=False)
                    )
                sim.step()
            for _ in range(50):
                junk.send(can.Message(arbitration_id=0x000, data=bytes(8), is_extended_id=False))
            junk.send(estop_message())
            n0, s0 = sim.loop.cycle_index, sim.emulator.substeps
            sim.run(0.05, on_cycle=lambda k, t, loop, emu: loop.safety.latched is not None)
            trip = sim.loop.safety.latched
            reasons[trip.reason.name if trip else "none"] += 1
            from_flood.append(trip.cycle - start if trip else math.nan)
            if trip is not None and trip.reason is EStopReason.OPERATOR:
                from_estop.append(trip.cycle - n0)  # the e-stop frame latched it
            at = sim.emulator.joint(1).event_substeps("estop")
            if at and at[0] < s0:
                drive_before += 1  # the daemon's BUS_FAULT e-stop latched it first
            else:
                drive.append(at[0] - s0 if at else math.nan)
    return {
        "junk_flood_daemon_latch_reasons": dict(reasons),
        "junk_flood_daemon_cycles_from_flood": _stats(from_flood),
        "junk_flood_estop_daemon_cycles": _stats(from_estop),
        "junk_flood_estop_drive_substeps": _stats(drive),
        "junk_flood_drive_latched_before_the_estop_frame": drive_before,
    }


def record_flood(seconds: float, fps: float = 30_000.0) -> dict[str, Any]:
    """The daemon (1 kHz, real time, no drive) records its bus while a thread floods it."""
    channel = unique_channel("flood")
    with tempfile.TemporaryDirectory(prefix="fwpy-flood-") as tmp:
        path = Path(tmp) / "flood.blf"
        bus = can.Bus(interface="virtual", channel=channel)
        sender = can.Bus(interface="virtual", channel=channel)
        rec = FrameRecorder(path, channel="vcan0")
        _, model = acceptance_setup()
        cfg = make_config((1,), startup_timeout_s=seconds + 10.0)
        loop = ControlLoop(bus, cfg, CompensationController({1: model}), recorder=rec)
        runner = Runner(loop, RunOptions(1000.0, seconds), say=lambda s: None)
        sent = 0
        stop = threading.Event()

        span = [0.0, 0.0]

        def flood() -> None:
            nonlocal sent
            t0 = span[0] = time.monotonic()
            while not stop.is_set():
                due = int((time.monotonic() - t0) * fps)
                while sent < due:
                    sender.send(
                        can.Message(
                            arbitration_id=0x7F0,
                            data=sent.to_bytes(4, "little"),
                            is_extended_id=False,
                        )
                    )
                    sent += 1
                time.sleep(0.0005)
            span[1] = time.monotonic()

        th = threading.Thread(target=flood, daemon=True)
        th.start()
        runner.run()
        stop.set()
        th.join()
        loop.drain_rest()  # what is still queued (the drain takes its budget a cycle)
        rec.close()
        got = sum(1 for m in can.LogReader(str(path)) if m.arbitration_id == 0x7F0)
        trip = loop.safety.latched
        bus.shutdown()
        sender.shutdown()
    return {
        "record_seconds": seconds,
        "record_sent": sent,
        "record_sender_fps": sent / (span[1] - span[0]),
        "record_held": got,
        "record_every_frame": got == sent,
        "record_daemon_latched": None if trip is None else f"{trip.reason.name}: {trip.detail}",
    }


def recorder_rate(seconds: float, fps: float = 30_000.0, suffix: str = ".blf") -> dict[str, Any]:
    """The recorder alone in real time: ``add`` called from one thread as the loop calls it,
    ``fps`` numbered frames a second in 1 ms batches for ``seconds``; the file is read back and
    every number checked. The writer's backlog (queue depth) and the time ``close`` needed to
    empty it say whether the writer keeps up or only catches up at the end."""
    with tempfile.TemporaryDirectory(prefix="fwpy-rec-") as tmp:
        path = Path(tmp) / f"rate{suffix}"
        rec = FrameRecorder(path, channel="vcan0")
        total = round(fps * seconds)
        added = 0
        peak = 0
        t0 = time.monotonic()
        while added < total:
            due = min(total, int((time.monotonic() - t0) * fps) + 1)
            while added < due:
                m = can.Message(
                    arbitration_id=0x7F0, data=added.to_bytes(4, "little"), is_extended_id=False
                )
                rec.add(m, rx=True)
                added += 1
            peak = max(peak, rec.backlog)
            rest = t0 + added / fps - time.monotonic()
            if rest > 0:
                time.sleep(min(rest, 0.001))
        span = time.monotonic() - t0
        tc = time.monotonic()
        rec.close()
        close_s = time.monotonic() - tc
        numbers = {int.from_bytes(m.data, "little") for m in can.LogReader(str(path))}
    held = len(numbers & set(range(added)))
    return {
        f"recorder_{suffix[1:]}_added": added,
        f"recorder_{suffix[1:]}_fps": added / span,
        f"recorder_{suffix[1:]}_held": held,
        f"recorder_{suffix[1:]}_every_frame": held == added,
        f"recorder_{suffix[1:]}_peak_backlog": peak,
        f"recorder_{suffix[1:]}_close_s": close_s,
    }


NETNS = Path(__file__).resolve().parents[3] / "shared" / "tools" / "with-netns"


def process_flood(seconds: float, fps: float = 30_000.0, senders: int = 3) -> dict[str, Any]:
    """``firmware_py.sim.record_flood`` inside with-netns: the daemon as its own process with
    ``--record``, ``senders`` sender processes on udp_multicast (skipped, with the reason,
    where with-netns cannot run)."""
    if os.getuid() != 0 or not NETNS.exists():
        return {"record_flood_skipped": f"needs root and {NETNS}"}
    r = subprocess.run(
        ["bash", str(NETNS), sys.executable, "-m", "firmware_py.sim.record_flood"]
        + ["--fps", repr(fps), "--seconds", repr(seconds), "--senders", str(senders)],
        capture_output=True,
        text=True,
        timeout=seconds + 300,
    )
    if r.returncode not in (0, 1):
        return {"record_flood_skipped": (r.stderr.strip().splitlines() or ["failed"])[-1]}
    return dict(json.loads(r.stdout))


def with_vcan() -> Path:
    """The with-vcan script: $FWPY_WITH_VCAN (a copy that boots where the shared one cannot),
    else ../shared/tools/with-vcan next to the checkout (as the Makefile finds it)."""
    env = os.environ.get("FWPY_WITH_VCAN")
    return Path(env) if env else NETNS.parent / "with-vcan"


def in_guest(module: str, *args: str, timeout: float) -> dict[str, Any]:
    """``python -m module args`` inside the vcan guest; its JSON on stdout, or a
    ``vcan_skipped`` reason where the guest cannot start."""
    tool = with_vcan()
    if not tool.exists():
        return {"vcan_skipped": f"{tool} not found (set FWPY_WITH_VCAN)"}
    r = subprocess.run(
        ["bash", str(tool), sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if r.returncode == 3 and "cannot start VM" in r.stderr:
        return {"vcan_skipped": r.stderr.strip().splitlines()[-1]}
    try:
        return dict(json.loads(r.stdout))
    except json.JSONDecodeError:
        return {f"{module}_error": (r.stderr.strip().splitlines() or ["no output"])[-1]}


def run_vcan(quick: bool) -> dict[str, Any]:
    """``firmware-py bench --only safety_vcan``: the vcan bench's reactions (20 runs each;
    quick: 3) and ``--record`` under a flood over SocketCAN, both in the vcan guest."""
    runs = 3 if quick else 20
    figs = in_guest("firmware_py.sim.vcan_bench", "--runs", str(runs), timeout=3600.0)
    figs.update(socketcan_flood(5.0 if quick else 60.0))
    return figs


def _flood_in_guest(fps: float, seconds: float) -> dict[str, Any]:
    return in_guest(
        "firmware_py.sim.record_flood",
        *("--socketcan", "vcan0", "--fps", repr(fps), "--seconds", repr(seconds)),
        timeout=seconds + 600.0,
    )


def socketcan_flood(seconds: float, fps: float = 30_000.0) -> dict[str, Any]:
    """``--record`` over SocketCAN in the vcan guest: ``fps`` (3 raw-socket senders) for
    ``seconds``; where frames were lost (every loss counted by the kernel and said by the
    daemon), lower rates for as long, down to the first held with 0 loss (a shorter run
    would only show what the 128 MiB receive buffer absorbs, not what the drain keeps up
    with)."""
    res = _flood_in_guest(fps, seconds)
    figs = {f"socketcan_{k}": v for k, v in res.items()}
    if res.get("record_flood_every_frame", True):
        return figs
    ladder = []
    for rate in (10_000.0, 7_500.0, 5_000.0, 2_500.0):
        r = _flood_in_guest(rate, seconds)
        keys = ("fps", "sent", "held", "socket_drops", "accounted")
        ladder.append({k: r.get(f"record_flood_{k}") for k in keys})
        if r.get("record_flood_every_frame"):
            figs["socketcan_held_fps"] = r.get("record_flood_fps")
            break
    figs["socketcan_ladder"] = ladder
    return figs


def run(quick: bool) -> dict[str, Any]:
    n_frames, n_files, runs = (100_000, 1_000, 20) if quick else (1_000_000, 10_000, 100)
    figs: dict[str, Any] = {}
    t0 = time.monotonic()
    daemon, drives = fuzz_frames(n_frames, seed=1)
    figs.update(daemon.as_json("fuzz_daemon"))
    figs.update(drives.as_json("fuzz_drives"))
    with tempfile.TemporaryDirectory(prefix="fwpy-fuzz-") as tmp:
        for name, res in fuzz_loaders(n_files, Path(tmp), seed=1).items():
            figs.update(res.as_json(f"fuzz_{name}"))
    figs["fuzz_seconds"] = time.monotonic() - t0
    figs["reactions"] = reactions(runs)
    figs["faults"] = faults(max(10, runs // 5))
    figs.update(junk_flood(runs))
    figs.update(stuck_encoder(runs))
    figs.update(stuck_encoder_slow(runs))
    figs.update(arm_stuck_encoder())
    figs.update(record_flood(5.0 if quick else 60.0))
    figs.update(recorder_rate(5.0 if quick else 60.0))
    figs.update(process_flood(5.0 if quick else 60.0))
    return figs
