"""What the daemon knows about each joint: the latest decoded feedback, stamped with the daemon
cycle in which it arrived, so freshness is judged on the daemon's own clock.

The table never raises on a bad frame: every frame is either used or counted by reason, because
a daemon that crashes on garbage on the bus is worse than one that ignores it.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import can

from firmware_py.control.ingest import COMPILED, COUNTER_MODULO, IngestFn, compile_ingest
from firmware_py.protocol import (
    Codec,
    DriveState,
    EStopAction,
    EStopReason,
    FaultCode,
    FrameError,
    FrameKind,
    default_codec,
)

NEVER = -(10**9)  # the cycle of a frame never received
# SocketCAN error frames (linux/can/error.h): the class is in the ID, controller state in data[1]
CAN_ERR_FLAG = 0x20000000
CAN_ERR_MASK = 0x1FFFFFFF
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20


def bus_error(error_class: int, data: bytes | bytearray) -> str | None:
    """What an error frame says that is a fault (bus-off, error-passive), or None."""
    if error_class & CAN_ERR_BUSOFF:
        return "bus-off (the controller stopped sending)"
    if error_class & CAN_ERR_CRTL and len(data) > 1:
        ctrl = data[1]
        if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            side = "tx" if ctrl & CAN_ERR_CRTL_TX_PASSIVE else "rx"
            return f"error-passive ({side}: the controller sees many errors)"
    return None


@dataclass(slots=True)
class JointFeedback:
    """The latest feedback of one joint. ``*_cycle`` is the daemon cycle it was received in."""

    node: int
    q: float = math.nan  # rad
    qd: float = math.nan  # rad/s
    current: float = math.nan  # A, measured (Hall)
    temp: float = math.nan  # °C
    bus_voltage: float = math.nan  # V
    encoder_cycle: int = NEVER
    current_cycle: int = NEVER
    status_cycle: int = NEVER
    encoder_counter: int = -1
    current_counter: int = -1
    drive_state: DriveState | None = None
    fault: FaultCode = FaultCode.NONE
    drive_crc_errors: int = 0
    drive_counter_errors: int = 0
    drive_frame_errors: int = 0
    skipped: int = 0  # feedback frames lost in between (counter jumped)
    repeated: int = 0  # stale frames (counter did not advance), ignored
    # the largest |Δq|/Δt [rad/s] and |Δq̇|/Δt [rad/s²] between consecutive encoder frames
    # since the safety checks last looked (Δt from the alive counter: the drive's clock)
    q_rate: float = 0.0
    qd_rate: float = 0.0
    # consecutive encoder frames (counter steps) whose position was the very same as the one
    # before: a joint at rest, or a stuck encoder (the safety checks tell them apart)
    frozen: int = 0
    encoder_steps: int = 0  # encoder frames (counter steps) since the start
    # the latest Bridge frame: mean bridge voltage and Hall current over the drive's heartbeat
    # period; ``bridge_still``: every encoder frame of that period repeated the position
    # before it (the encoder shows no motion at all while the drive measured V and i)
    bridge_voltage: float = math.nan  # V
    bridge_current: float = math.nan  # A
    bridge_counter: int = -1
    bridge_cycle: int = NEVER
    bridge_new: bool = False  # set by a Bridge frame, cleared by the safety check
    bridge_still: bool = False
    bridge_window: int = 0  # encoder frames in the Bridge frame's period
    bridge_steps_at: int = -1  # encoder_steps at the previous Bridge frame

    @property
    def seen(self) -> bool:
        return self.encoder_cycle != NEVER and self.current_cycle != NEVER

    def age(self, cycle: int) -> int:
        """Cycles since the older of the encoder and current frames arrived."""
        return cycle - min(self.encoder_cycle, self.current_cycle)


@dataclass(frozen=True, slots=True)
class EStopEvent:
    """An EStop broadcast heard on the bus (from an operator tool, a drive, another daemon)."""

    cycle: int
    action: EStopAction
    reason: EStopReason
    source: int


@dataclass
class FeedbackTable:
    """Ingests frames for a set of nodes; counts everything it does not use."""

    nodes: Iterable[int]
    codec: Codec = field(default_factory=default_codec)
    feedback_hz: float = 1000.0  # the drives' feedback rate: one counter step is 1/feedback_hz
    cycle_hz: float = 1000.0  # the daemon's rate: a gap is at least its cycles long
    joints: dict[int, JointFeedback] = field(init=False)
    bad_frames: Counter[str] = field(default_factory=Counter)  # reason -> count
    unknown_ids: Counter[int] = field(default_factory=Counter)  # arbitration id -> count
    other_nodes: int = 0  # valid frames for nodes we do not control
    ignored_kinds: int = 0  # valid frames not meant for a controller (setpoints, commands)
    frames: int = 0
    estops: list[EStopEvent] = field(default_factory=list)  # unread; the loop drains it
    bus_errors: list[str] = field(default_factory=list)  # unread faults from error frames
    compiled: bool = True  # the compiled ingest for good feedback frames (False: generic only)
    drained: int = 0  # frames the last ``drain`` took

    def __post_init__(self) -> None:
        self.joints = {n: JointFeedback(n) for n in self.nodes}
        # per feedback ID of our joints: straight-line code for a good frame (issue 11)
        self._fast: dict[int, IngestFn] = {}
        if self.compiled:
            for lay in self.codec.by_id.values():
                j = self.joints.get(lay.node)
                if j is not None and lay.kind in COMPILED:
                    fn = compile_ingest(self, lay, j, NEVER)
                    if fn is not None:
                        self._fast[lay.frame_id] = fn

    def ingest(self, msg: can.Message, cycle: int) -> None:
        """Use or count one frame. Never raises."""
        self.frames += 1
        if msg.is_error_frame:
            self._error_frame(msg.arbitration_id, msg.data)
            return
        if msg.is_remote_frame or msg.is_extended_id:
            self.bad_frames["not_classic_data"] += 1  # (CAN FD data frames are used)
            return
        fid = msg.arbitration_id
        fast = self._fast.get(fid)
        if fast is not None and fast(msg.data, cycle):
            return
        self._use(fid, msg.data, cycle)

    def drain(
        self,
        recv: Callable[[float], can.Message | None],
        cycle: int,
        seen: Callable[[can.Message], None] | None = None,
        limit: int = 1 << 62,
    ) -> Exception | None:
        """``ingest`` every frame ``recv(0.0)`` gives until it gives None or ``limit`` frames
        are taken, in one loop (the cycle's drain: one call per frame fewer); ``seen`` gets
        each frame first (a recorder); ``drained`` says how many. Returns the receive error
        that ended it (interface down, socket gone), else None."""
        fast, generic = self._fast.get, self.ingest
        taken = frames = 0
        try:
            while frames < limit:
                msg = recv(0.0)
                if msg is None:
                    return None
                frames += 1
                if seen is not None:
                    seen(msg)
                fn = fast(msg.arbitration_id)
                if (
                    fn is not None
                    and not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id)
                    and fn(msg.data, cycle)
                ):
                    taken += 1
                else:
                    generic(msg, cycle)
            return None
        except (can.CanError, OSError) as e:
            return e
        finally:
            self.frames += taken
            self.drained = frames

    def ingest_raw(self, can_id: int, data: bytes, cycle: int) -> None:
        """The same for a frame read raw from SocketCAN: ``can_id`` with its flag bits."""
        self.frames += 1
        if can_id & CAN_ERR_FLAG:
            self._error_frame(can_id & CAN_ERR_MASK, data)
            return
        if can_id & 0xE0000000:  # extended or remote frame
            self.bad_frames["not_classic_data"] += 1
            return
        fast = self._fast.get(can_id)
        if fast is not None and fast(data, cycle):
            return
        self._use(can_id, data, cycle)

    def _error_frame(self, error_class: int, data: bytes | bytearray) -> None:
        self.bad_frames["error_frame"] += 1
        if (what := bus_error(error_class, data)) is not None:
            self.bus_errors.append(what)

    def _use(self, arbitration_id: int, data: bytes | bytearray, cycle: int) -> None:
        try:
            kind, node, v = self.codec.decode(arbitration_id, data)
        except FrameError as e:
            self.bad_frames[e.reason] += 1
            if e.reason == "unknown_id":
                self.unknown_ids[arbitration_id] += 1
            return
        except Exception:  # a codec bug must not stop the loop either
            self.bad_frames["decode_error"] += 1
            return
        if kind is FrameKind.ESTOP:
            self._estop(v, cycle)
            return
        j = self.joints.get(node)
        if j is None:
            if kind in (FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.STATUS, FrameKind.BRIDGE):
                self.other_nodes += 1
            else:
                self.ignored_kinds += 1
            return
        if kind is FrameKind.FEEDBACK:  # the packed layouts: q, q̇ and I in one frame
            step = self._advance(j, "encoder_counter", int(v["counter"]), COUNTER_MODULO[kind])
            if not step:
                return
            self._position(j, v["position"], v["velocity"], step, cycle)
            j.current = v["current"]
            j.encoder_cycle = j.current_cycle = cycle
        elif kind is FrameKind.ENCODER:
            step = self._advance(j, "encoder_counter", int(v["counter"]), COUNTER_MODULO[kind])
            if not step:
                return
            self._position(j, v["position"], v["velocity"], step, cycle)
            j.encoder_cycle = cycle
        elif kind is FrameKind.CURRENT:
            if not self._advance(j, "current_counter", int(v["counter"]), COUNTER_MODULO[kind]):
                return
            j.current = v["current"]
            j.bus_voltage = v["bus_voltage"]
            j.temp = v["temperature"]
            j.current_cycle = cycle
        elif kind is FrameKind.STATUS:
            self._status(j, v, cycle)
        elif kind is FrameKind.BRIDGE:
            self._bridge(j, v, cycle)
        else:
            self.ignored_kinds += 1

    def _position(self, j: JointFeedback, q: float, qd: float, step: int, cycle: int) -> None:
        """Take q and q̇, keeping the fastest change since the last check for the plausibility
        check (Δt: the counter steps at the feedback rate, at least the cycles between)."""
        if j.encoder_cycle != NEVER:
            dt = max(step / self.feedback_hz, (cycle - j.encoder_cycle) / self.cycle_hz)
            if (r := abs(q - j.q) / dt) > j.q_rate:
                j.q_rate = r
            if (r := abs(qd - j.qd) / dt) > j.qd_rate:
                j.qd_rate = r
            j.frozen = j.frozen + step if q == j.q else 0
        j.encoder_steps += step
        j.q = q
        j.qd = qd

    def _advance(self, j: JointFeedback, attr: str, counter: int, modulo: int) -> int:
        """Accept a counter that moved on (returns the step, 1 for the first frame); count a
        repeat as stale (and drop it: 0), a jump as lost."""
        last = getattr(j, attr)
        step = 1
        if last >= 0:
            step = (counter - last) % modulo
            if step == 0:
                j.repeated += 1
                self.bad_frames["stale_counter"] += 1
                return 0
            if step > modulo // 2:  # went backwards: an old frame, replayed or reordered
                j.repeated += 1
                self.bad_frames["stale_counter"] += 1
                return 0
            j.skipped += step - 1
        setattr(j, attr, counter)
        return step

    def _bridge(self, j: JointFeedback, v: dict[str, float], cycle: int) -> None:
        """A Bridge frame: its means, and whether the encoder stood still through its period
        (the encoder frames since the previous Bridge frame all repeated their position)."""
        if not self._advance(
            j, "bridge_counter", int(v["counter"]), COUNTER_MODULO[FrameKind.BRIDGE]
        ):
            return
        j.bridge_voltage = v["voltage"]
        j.bridge_current = v["current"]
        window = j.encoder_steps - j.bridge_steps_at if j.bridge_steps_at >= 0 else 0
        j.bridge_window = window
        j.bridge_still = window > 0 and j.frozen >= window
        j.bridge_steps_at = j.encoder_steps
        j.bridge_cycle = cycle
        j.bridge_new = True

    def _status(self, j: JointFeedback, v: dict[str, float], cycle: int) -> None:
        try:
            j.drive_state = DriveState(int(v["state"]))
            j.fault = FaultCode(int(v["fault_code"]))
        except ValueError:
            self.bad_frames["enum"] += 1
            return
        j.drive_crc_errors = int(v["crc_errors"])
        j.drive_counter_errors = int(v["counter_errors"])
        j.drive_frame_errors = int(v["frame_errors"])
        j.status_cycle = cycle

    def _estop(self, v: dict[str, float], cycle: int) -> None:
        try:
            ev = EStopEvent(
                cycle,
                EStopAction(int(v["action"])),
                EStopReason(int(v["reason"])),
                int(v["source"]),
            )
        except ValueError:
            self.bad_frames["enum"] += 1
            return
        self.estops.append(ev)

    def take_estops(self) -> list[EStopEvent]:
        out, self.estops = self.estops, []
        return out

    def counters(self) -> dict[str, int]:
        """Flat counters for the exit report."""
        d: dict[str, int] = {"frames": self.frames, "other_nodes": self.other_nodes}
        d.update({f"bad_{k}": n for k, n in sorted(self.bad_frames.items())})
        for n, j in sorted(self.joints.items()):
            d[f"j{n}_skipped"] = j.skipped
            d[f"j{n}_repeated"] = j.repeated
        return d
