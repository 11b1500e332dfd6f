"""Co-simulation: the emulator and the daemon on one python-can ``virtual`` bus.

``run_lockstep`` advances them alternately in simulated time (``emulator.step(1/rate)``, then
``loop.cycle(t)``): nothing depends on the wall clock, so a run is deterministic and reaction
times are exact in cycles. ``run_threaded`` runs the same pair in real time, each in its own
thread, as the demo does. Both return a ``SimResult`` with one sample per daemon cycle.
"""

from __future__ import annotations

import contextlib
import copy
import os
import sys
import threading
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from firmware_py.control import (
    CommandSource,
    ControlLoop,
    FrameRecorder,
    RobotConfig,
    make_config,
)
from firmware_py.control.runner import Runner, RunOptions
from firmware_py.emulator import EmulatorNode, HandScript, Scenario

# per joint, per cycle: what the physics did and what the daemon saw and sent
TRACE_FIELDS = (
    "q",  # true link angle [rad]
    "qd",  # true link velocity [rad/s]
    "q_fb",  # the daemon's view: encoder position [rad]
    "qd_fb",  # the daemon's view: drive-estimated velocity [rad/s]
    "i_meas",  # Hall current as reported on the bus [A]
    "i_true",  # true winding current [A]
    "i_cmd",  # the setpoint the daemon sent this cycle [A]
    "temp",  # winding temperature [°C]
    "hand_torque",  # the person's torque at the link [N·m]
    "state",  # drive state (DriveState value)
)

SWITCH_INTERVAL_S = 0.0002  # GIL hand-over in run_threaded (Python's default is 5 ms)


def _deepcopy_bytearray(x: bytearray, memo: dict[int, object]) -> bytearray:
    y = bytearray(x)
    memo[id(x)] = y
    return y


# python-can's virtual bus deep-copies every frame it delivers, and a Message's payload is a
# bytearray, which the standard library copies generically (__reduce_ex__, _reconstruct): a
# third of the bus' cost, ~10% of an arm's lock-step cycle (18 frames per cycle). A plain
# bytearray holds only bytes, so copying it directly gives the same object the generic path
# gives (exact type only: subclasses keep the generic path).
copy._deepcopy_dispatch.setdefault(bytearray, _deepcopy_bytearray)  # type: ignore[attr-defined]

_ATOMIC_CHANNEL = (str, int, type(None))
_new_object = object.__new__


def _deepcopy_message(m: can.Message, memo: dict[int, object]) -> can.Message:
    """``Message.__deepcopy__`` without its two nested deep copies and keyword constructor:
    the same slots, the payload a fresh bytearray (what the constructor keeps of one). Frames
    the constructor would change (remote, no dlc, a payload not a bytearray, a channel that
    is a sequence) take python-can's own path."""
    data = m.data
    if (
        type(data) is not bytearray
        or m.is_remote_frame
        or m.dlc is None
        or type(m.channel) not in _ATOMIC_CHANNEL
    ):
        return m.__deepcopy__(memo)
    y = _new_object(can.Message)
    y.timestamp = m.timestamp
    y.arbitration_id = m.arbitration_id
    y.is_extended_id = m.is_extended_id
    y.is_remote_frame = False
    y.is_error_frame = m.is_error_frame
    y.channel = m.channel
    y.is_fd = m.is_fd
    y.is_rx = m.is_rx
    y.bitrate_switch = m.bitrate_switch
    y.error_state_indicator = m.error_state_indicator
    y.data = bytearray(data)
    y.dlc = m.dlc
    return y


# the virtual bus' deep copy of each frame it delivers, ~5 µs of python-can's generic path per
# frame (two nested deepcopy calls with their memo, then the keyword constructor); 1.5 µs here.
# Exact type only: a subclass of Message keeps its own __deepcopy__.
copy._deepcopy_dispatch.setdefault(can.Message, _deepcopy_message)  # type: ignore[attr-defined]

OnCycle = Callable[[int, float, ControlLoop, EmulatorNode], bool | None]
Hand = HandScript | Mapping[int, HandScript] | None


@dataclass
class JointTrace:
    node: int
    arrays: dict[str, np.ndarray]

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.__dict__["arrays"][name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass
class SimResult:
    """One row per daemon cycle. ``joints[node].q`` etc. are numpy arrays (TRACE_FIELDS)."""

    rate_hz: float
    t: np.ndarray
    joints: dict[int, JointTrace]
    loop: ControlLoop
    emulator: EmulatorNode
    clock: str = "lock-step"  # or "real time"
    extra: dict[str, Any] = field(default_factory=dict)

    def joint(self, node: int = 1) -> JointTrace:
        return self.joints[node]

    @property
    def cycles(self) -> int:
        return len(self.t)


class _Sampler:
    """One row per cycle and joint, a tuple in TRACE_FIELDS order (one append per joint per
    cycle: the arm's lock-step samples 6 joints every millisecond), split into one array per
    field at the end."""

    def __init__(self, nodes: Sequence[int]) -> None:
        self.t: list[float] = []
        self.rows: dict[int, list[tuple[float, ...]]] = {n: [] for n in nodes}

    def sample(self, t: float, loop: ControlLoop, emu: EmulatorNode) -> None:
        if emu.arm is not None:
            self._sample_arm(t, loop, emu)
            return
        self.t.append(t)
        fb = loop.table.joints
        cmd = loop.last_cmd
        joint = emu.joint
        for n, r in self.rows.items():
            j = joint(n)
            f = fb[n]
            r.append(
                (
                    j.q,
                    j.qd,
                    f.q,
                    f.qd,
                    f.current,
                    j.current,
                    cmd[n],
                    j.temperature,
                    j.hand_torque,
                    float(j.drive.state),
                )
            )

    def _sample_arm(self, t: float, loop: ControlLoop, emu: EmulatorNode) -> None:
        """The same row from an arm's state arrays, read once per cycle for all joints (the
        values its joints' properties give: ``ArmPhysics.trace_lists``)."""
        self.t.append(t)
        fb = loop.table.joints
        cmd = loop.last_cmd
        q, qd, cur, temp, hand = emu.arm.trace_lists()  # type: ignore[union-attr]
        joint = emu.joint
        for n, r in self.rows.items():
            j = joint(n)
            k = j.physics.k  # type: ignore[union-attr]
            f = fb[n]
            r.append(
                (
                    q[k],
                    qd[k],
                    f.q,
                    f.qd,
                    f.current,
                    cur[k],
                    cmd[n],
                    temp[k],
                    hand[k],
                    float(j.drive.state),
                )
            )

    def result(self, rate_hz: float, loop: ControlLoop, emu: EmulatorNode, clock: str) -> SimResult:
        joints = {}
        for n, r in self.rows.items():
            a = np.asarray(r, float).reshape(len(r), len(TRACE_FIELDS)).T.copy()
            joints[n] = JointTrace(n, dict(zip(TRACE_FIELDS, a, strict=True)))
        return SimResult(rate_hz, np.asarray(self.t), joints, loop, emu, clock)


def unique_channel(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex}"


def _virtual_pair(channel: str) -> tuple[can.BusABC, can.BusABC]:
    return (
        can.Bus(interface="virtual", channel=channel),
        can.Bus(interface="virtual", channel=channel),
    )


def _apply_hand(emu: EmulatorNode, nodes: Sequence[int], hand: Hand) -> None:
    if hand is None:
        return
    if isinstance(hand, HandScript):
        for n in nodes:
            emu.set_hand(n, hand)
    else:
        for n, h in hand.items():
            emu.set_hand(n, h)


class LockStep:
    """The lock-step pair, stepped one daemon cycle at a time. Setting ``emulator_alive`` or
    ``daemon_alive`` to False stands in for killing that side: it stops stepping (and sending)
    while the other side's clock goes on. Use as a context manager (closes the buses)."""

    def __init__(
        self,
        scenario: Scenario,
        source: CommandSource,
        *,
        nodes: Sequence[int] = (1,),
        rate_hz: float = 1000.0,
        config: RobotConfig | None = None,
        record: str | Path | None = None,
        hand: Hand = None,
        seed: int = 0,
    ) -> None:
        self.nodes = tuple(nodes)
        self.config = config or make_config(self.nodes, rate_hz=rate_hz)
        if self.config.nodes != self.nodes:
            raise ValueError(f"config joints {self.config.nodes} differ from nodes {self.nodes}")
        self.source = source
        self.channel = unique_channel("lockstep")
        self.bus_emu, self.bus_ctl = _virtual_pair(self.channel)
        self.emulator = EmulatorNode(
            self.bus_emu, scenario, nodes=list(self.nodes), seed=seed, layout=self.config.layout
        )
        # stamped in simulated time: the capture and the CSV of one run share one clock
        self.recorder = (
            FrameRecorder(record, channel="vcan0", clock=lambda: self.k * self.dt)
            if record
            else None
        )
        _apply_hand(self.emulator, self.nodes, hand)
        self.loop = ControlLoop(self.bus_ctl, self.config, source, recorder=self.recorder)
        self.sampler = _Sampler(self.nodes)
        self.dt = 1.0 / self.config.rate_hz
        self.k = 0  # cycles stepped
        self.emulator_alive = True
        self.daemon_alive = True

    @property
    def t(self) -> float:
        """Simulated seconds (the cycle clock; equals the emulator's time while it runs)."""
        return self.k * self.dt

    def step(self) -> float:
        """One cycle: the emulator advances 1/rate and sends, then the daemon cycles."""
        self.k += 1
        if self.emulator_alive:
            self.emulator.step(self.dt)
        t = self.t
        if self.daemon_alive:
            self.loop.cycle(t)
        self.sampler.sample(t, self.loop, self.emulator)
        return t

    def run(self, seconds: float, on_cycle: OnCycle | None = None) -> None:
        """Step for ``seconds``; ``on_cycle`` returning True, or the source finishing, stops."""
        for _ in range(round(seconds * self.config.rate_hz)):
            t = self.step()
            if on_cycle is not None and on_cycle(self.k - 1, t, self.loop, self.emulator):
                break
            if self.source.finished(t):
                break

    def result(self) -> SimResult:
        return self.sampler.result(self.config.rate_hz, self.loop, self.emulator, "lock-step")

    def close(self) -> None:
        if self.emulator_alive:
            self.emulator.step(self.dt)  # deliver the last setpoints
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        self.bus_emu.shutdown()
        self.bus_ctl.shutdown()

    def __enter__(self) -> LockStep:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_lockstep(
    scenario: Scenario,
    source: CommandSource,
    *,
    nodes: Sequence[int] = (1,),
    rate_hz: float = 1000.0,
    seconds: float,
    config: RobotConfig | None = None,
    record: str | Path | None = None,
    on_cycle: OnCycle | None = None,
    hand: Hand = None,
    seed: int = 0,
) -> SimResult:
    """Emulator and daemon alternately for ``seconds`` of simulated time.

    ``on_cycle(k, t, loop, emulator)`` runs after every daemon cycle (k from 0) and may switch
    modes, set hands or change effects; returning True stops the run. The run also stops when
    ``source.finished(t)``. ``hand``: one script for every joint, or one per node.
    """
    with LockStep(
        scenario,
        source,
        nodes=nodes,
        rate_hz=rate_hz,
        config=config,
        record=record,
        hand=hand,
        seed=seed,
    ) as sim:
        sim.run(seconds, on_cycle)
    return sim.result()


def run_threaded(
    scenario: Scenario,
    source: CommandSource,
    *,
    nodes: Sequence[int] = (1,),
    rate_hz: float = 1000.0,
    seconds: float,
    config: RobotConfig | None = None,
    record: str | Path | None = None,
    on_cycle: OnCycle | None = None,
    hand: Hand = None,
    seed: int = 0,
    rt: bool = False,
) -> SimResult:
    """The same pair in real time: the emulator in a thread, the daemon's runner in this one.
    Samples are taken after each daemon cycle (reading the emulator from the other thread)."""
    nodes = tuple(nodes)
    cfg = config or make_config(nodes, rate_hz=rate_hz)
    bus_emu, bus_ctl = _virtual_pair(unique_channel("threaded"))
    rec = FrameRecorder(record, channel="vcan0") if record else None
    stop = threading.Event()
    emu = EmulatorNode(bus_emu, scenario, nodes=list(nodes), seed=seed, layout=cfg.layout)
    _apply_hand(emu, nodes, hand)

    def emulate() -> None:
        if rt:  # the emulator stands in for hardware: it must not starve either
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
        emu.run_realtime(stop)

    thread = threading.Thread(target=emulate, name="emulator", daemon=True)
    loop = ControlLoop(bus_ctl, cfg, source, recorder=rec)
    sampler = _Sampler(nodes)
    runner = Runner(
        loop, RunOptions(rate_hz=cfg.rate_hz, duration_s=seconds, rt=rt), say=lambda s: None
    )
    k = 0

    def after_cycle() -> None:
        nonlocal k
        t = emu.time
        sampler.sample(t, loop, emu)
        if on_cycle is not None and on_cycle(k, t, loop, emu):
            runner.stop.set()
        if source.finished(t):
            runner.stop.set()
        k += 1

    runner.between_cycles.append(after_cycle)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # two busy threads: hand the GIL over often
    thread.start()
    try:
        runner.run()
    finally:
        sys.setswitchinterval(switch)
        stop.set()
        thread.join(timeout=5)
        if rec is not None:
            rec.close()
        bus_emu.shutdown()
        bus_ctl.shutdown()
    res = sampler.result(cfg.rate_hz, loop, emu, "real time")
    res.extra["rt"] = runner.rt_report.text() if runner.rt_report else "not requested"
    return res
