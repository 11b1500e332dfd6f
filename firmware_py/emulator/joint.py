"""One emulated drive and its joint: physics, firmware, feedback schedule and an event log.

The joint owns its outgoing frames (sampled at their own sub-step into ``outbox``); the node
that holds it on a bus decides when they are sent.
"""

from __future__ import annotations

import math

import can

from firmware_py.emulator.arm import ArmJointView
from firmware_py.emulator.drive import DriveFirmware
from firmware_py.emulator.hand import HandScript
from firmware_py.emulator.packer import FramePacker
from firmware_py.emulator.physics import JointPhysics
from firmware_py.emulator.scenario import Scenario
from firmware_py.protocol import Codec, DriveState, FrameKind

_U16 = 65535
STATUS_SIGNALS = (
    "state",
    "timeout_action",
    "fault_code",
    "crc_errors",
    "counter_errors",
    "frame_errors",
)


_new_message = object.__new__


def frame(aid: int, data: bytes, timestamp: float, fd: bool = False) -> can.Message:
    """``can.Message(arbitration_id=aid, is_extended_id=False, is_fd=fd, bitrate_switch=fd,
    data=data, timestamp=timestamp)``: the same slots set directly (a test compares them), as
    the keyword constructor costs more than packing the frame, 12 of them per arm cycle."""
    m = _new_message(can.Message)
    m.timestamp = timestamp
    m.arbitration_id = aid
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.is_fd = fd
    m.is_rx = True
    m.bitrate_switch = fd
    m.error_state_indicator = False
    m.data = bytearray(data)
    m.dlc = len(m.data)
    return m


class EmulatedJoint:
    """One drive and its joint: physics, firmware, feedback schedule and an event log."""

    def __init__(
        self,
        node: int,
        scenario: Scenario,
        codec: Codec,
        seed: int,
        physics: JointPhysics | ArmJointView | None = None,
        layout: str = "separate",
    ) -> None:
        self.node = node
        self.layout = layout  # separate: Encoder + Current frames; packed / fd: one Feedback
        self.scenario = scenario
        self.codec = codec
        f = scenario.drive.substep_hz
        self.substep_hz = f
        # a joint of an arm shares the arm's physics (``physics`` is its view), else its own
        self.physics = physics or JointPhysics(scenario.joint, scenario.effects, f, seed=seed)
        self.events: list[tuple[int, float, str]] = []
        self._now = 0
        self.at = 0  # the sub-step this joint's physics has reached (the node advances it)
        self.drive = DriveFirmware(
            scenario.drive,
            scenario.joint.current_limit_A,
            f,
            on_event=self._event,
            counter_mask=codec.counter_mask(FrameKind.SETPOINT, node),
        )
        self.encoder_counter = 0
        self.current_counter = 0
        self.bridge_counter = 0
        self.status_hz = scenario.drive.status_hz
        self._fb_cfg: tuple[float, bool] = (-1.0, False)
        self._fb_k = 0
        self.next_feedback: int | None = None
        self.next_status: int | None = 0
        self._sched_feedback(0)
        self.hand_script: HandScript | None = None
        self.outbox: list[tuple[int, int, can.Message]] = []  # (substep, id, frame)
        self._enc_counter_mask = codec.counter_mask(FrameKind.ENCODER, node)
        self._fb_counter_mask = codec.counter_mask(FrameKind.FEEDBACK, node)
        self._cur_counter_mask = codec.counter_mask(FrameKind.CURRENT, node)
        self._enc = FramePacker(codec, FrameKind.ENCODER, node)
        self._cur = FramePacker(codec, FrameKind.CURRENT, node)
        self._sta = FramePacker(codec, FrameKind.STATUS, node)
        self._br = FramePacker(codec, FrameKind.BRIDGE, node)
        self._br_counter_mask = codec.counter_mask(FrameKind.BRIDGE, node)
        self._fb = FramePacker(codec, FrameKind.FEEDBACK, node)
        self._fd = layout == "fd"  # feedback as CAN FD frames with bit-rate switch
        for p, names in (
            (self._fb, ("position", "velocity", "current", "counter")),
            (self._enc, ("position", "velocity", "counter")),
            (self._cur, ("current", "bus_voltage", "temperature", "counter")),
            (self._sta, STATUS_SIGNALS),
            (self._br, ("voltage", "current", "counter")),
        ):
            if p.names != names:  # the packers are positional: the DBC must not have moved
                raise ValueError(f"DBC frame 0x{p.frame_id:03X} has signals {p.names}")

    # --- public state --------------------------------------------------------------------
    @property
    def q(self) -> float:
        return self.physics.q

    @property
    def qd(self) -> float:
        return self.physics.qd

    @property
    def current(self) -> float:
        """True winding current [A]."""
        return self.physics.i

    @property
    def current_measured(self) -> float:
        """Last Hall sample [A] (offset, gain error, noise and 1 mA steps included)."""
        return self.physics.i_meas

    @property
    def temperature(self) -> float:
        return self.physics.temperature

    @property
    def hand_torque(self) -> float:
        return self.physics.hand_torque

    @property
    def hand_peak(self) -> float:
        return self.physics.hand_peak

    @property
    def velocity_estimate(self) -> float:
        return self.physics.vel_est

    @property
    def brake_engaged(self) -> bool:
        return self.drive.brake

    def event_substeps(self, name: str) -> list[int]:
        return [s for s, _, n in self.events if n == name]

    # --- internals ---------------------------------------------------------------------
    def _event(self, name: str) -> None:
        self.events.append((self._now, self._now / self.substep_hz, name))

    def _sched_feedback(self, now: int) -> None:
        hz = self.drive.feedback_hz
        self._fb_cfg = (hz, self.drive.sync_mode)
        if hz <= 0 or self.drive.sync_mode:
            self.next_feedback = None
            return
        # frame k falls due at round(k·f/hz): exact on average for any rate, e.g. 300 Hz
        self._fb_k = math.floor(now * hz / self.substep_hz) + 1
        self.next_feedback = max(now + 1, round(self._fb_k * self.substep_hz / hz))

    def set_hand(self, script: HandScript | None, t0: float) -> None:
        self.hand_script = script
        self.physics.set_hand(script.torque if script else None, t0)

    def _queue(self, now: int, packer: FramePacker, *values: float, fd: bool = False) -> None:
        aid = packer.frame_id
        msg = frame(aid, packer.pack(*values), now / self.substep_hz, fd)
        self.outbox.append((now, aid, msg))

    def queue_feedback(self, now: int) -> None:
        ph = self.physics
        if self.layout != "separate":
            self.encoder_counter = (self.encoder_counter + 1) & self._fb_counter_mask
            i = ph.take_mean_current()
            self._queue(
                now,
                self._fb,
                ph.position_measured,
                ph.vel_est,
                i,
                self.encoder_counter,
                fd=self._fd,
            )
            return
        self.encoder_counter = (self.encoder_counter + 1) & self._enc_counter_mask
        self.current_counter = (self.current_counter + 1) & self._cur_counter_mask
        # (position, velocity, counter) and (current, bus_voltage, temperature, counter)
        self._queue(now, self._enc, ph.position_measured, ph.vel_est, self.encoder_counter)
        self._queue(
            now,
            self._cur,
            ph.take_mean_current(),
            ph.p.bus_voltage_V,
            ph.temperature,
            self.current_counter,
        )

    def queue_status(self, now: int) -> None:
        d = self.drive
        c = d.counters
        self._queue(
            now,
            self._sta,
            int(d.state),
            int(d.timeout_action),
            int(d.status_fault),
            min(c["crc_errors"], _U16),
            min(c["counter_errors"], _U16),
            min(c["frame_errors"], _U16),
        )
        d.changed = False

    def queue_bridge(self, now: int) -> None:
        """The mean bridge voltage and Hall current since the last Bridge frame: what the
        drive applied and measured, from which V − R·i gives the back-EMF."""
        self.bridge_counter = (self.bridge_counter + 1) & self._br_counter_mask
        u, i = self.physics.take_bridge_means()
        self._queue(now, self._br, u, i, self.bridge_counter)

    def after_input(self, now: int) -> None:
        """After a frame: a state change is announced at once, and the schedule follows."""
        self._now = now
        if (self.drive.feedback_hz, self.drive.sync_mode) != self._fb_cfg:
            self._sched_feedback(now)
        if self.drive.changed:
            self.queue_status(now)

    def next_stop(self, now: int, end: int) -> int:
        """The first sub-step in (now, end] at which this joint has something to do."""
        d = self.drive
        stop = end
        wd = d.watchdog_deadline()
        if wd is not None and wd < stop:
            stop = max(wd, now)
        if self.next_feedback is not None and self.next_feedback < stop:
            stop = self.next_feedback
        if self.next_status is not None and self.next_status < stop:
            stop = self.next_status
        return stop

    def at_stop(self, now: int) -> None:
        """The physics has reached sub-step ``now``: faults, watchdog, frames that fell due."""
        ph = self.physics
        d = self.drive
        f = self.substep_hz
        self._now = now
        if ph.temperature > ph.p.max_temperature_C and d.state is not DriveState.ESTOP:
            d.on_overtemperature()
        d.check_watchdog(now)
        if self.next_feedback is not None and now >= self.next_feedback:
            self.queue_feedback(now)
            self._fb_k += 1
            self.next_feedback = max(now + 1, round(self._fb_k * f / d.feedback_hz))
        if self.next_status is not None and now >= self.next_status:
            self.queue_status(now)
            self.queue_bridge(now)
            sp = max(1, round(f / self.status_hz)) if self.status_hz > 0 else 0
            self.next_status = now + sp if sp else None
        elif d.changed:
            self.queue_status(now)

    def advance_to(self, now: int, end: int) -> None:
        """Run the physics from sub-step ``now`` to ``end``, handling events on the way."""
        ph = self.physics
        d = self.drive
        f = self.substep_hz
        while now < end:
            stop = self.next_stop(now, end)
            if stop > now:
                ph.advance(stop - now, d.bridge, d.i_cmd, d.brake, now / f)
                now = stop
            self.at_stop(now)
        self._now = end
