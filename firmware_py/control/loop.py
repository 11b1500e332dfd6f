"""One daemon cycle, and nothing about time: the runner (real time) or the lock-step simulator
calls ``cycle(now)`` at the rate, so the same code runs in both and lock-step tests are exact.

A cycle is: drain the feedback, check freshness and limits, compute, limit, send one setpoint
per joint. Until every joint has shown fresh feedback, and while the e-stop latch is closed,
setpoints say ``disable`` with 0 A.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Mapping
from typing import Protocol

import can

from firmware_py.control.config import RobotConfig
from firmware_py.control.feedback import FeedbackTable
from firmware_py.control.overload import DrainGuard
from firmware_py.control.rawcan import (
    RawCanPath,
    grow_rcvbuf,
    raw_socket,
    socket_drops,
)
from firmware_py.control.safety import Safety, Trip
from firmware_py.control.setpoint_pack import GroupPacker, SetpointPacker
from firmware_py.control.source import CommandSource
from firmware_py.control.stats import Histogram
from firmware_py.model import Mode
from firmware_py.protocol import (
    Codec,
    DriveCommand,
    DriveState,
    EStopAction,
    EStopReason,
    FrameKind,
    SetpointMode,
    default_codec,
)
from firmware_py.protocol.enums import ESTOP_SOURCE_CONTROLLER

ESTOP_REPEAT_S = 0.1  # while latched, the e-stop is re-broadcast this often (drives that reboot)
CLEAR_FAULT_EVERY_S = 0.05  # while waiting, latched drives are asked to clear this often
DISABLE_CYCLES = 3  # disable setpoints sent at the end of a ramp-down
# a recording daemon drains up to this many frames a second's worth per cycle (60 a cycle at
# 1 kHz), or the drain's budget if larger (control.overload: every drain is bounded): a flood
# beyond what the drain can take must not stop the cycle; the socket's buffer keeps the rest,
# and what it cannot hold the kernel counts (said on the error log)
RECORD_DRAIN_FPS = 60_000
# python-can buses whose ``send`` copies (virtual: a deep copy per receiver) or serialises
# (UDP multicast, SocketCAN) the frame before it returns and keep nothing: the packed layouts
# refill the same Message objects every cycle on these (exact types; anything else, or a
# recorder, which keeps the objects it is given, gets new ones)
COPYING_BUSES = frozenset(
    (
        "can.interfaces.virtual.VirtualBus",
        "can.interfaces.udp_multicast.bus.UdpMulticastBus",
        "can.interfaces.socketcan.socketcan.SocketcanBus",
    )
)


class Recorder(Protocol):
    def add(self, msg: can.Message, *, rx: bool) -> None: ...


class Phase(enum.StrEnum):
    WAITING = "waiting"  # not every joint has fresh feedback yet: drives stay disabled
    RUNNING = "running"
    ESTOP = "estop"  # latched until an operator clear
    RAMPING = "ramping"  # SIGTERM: the current ramps to 0
    DONE = "done"  # ramped down and disabled


# the members as module constants: an Enum member looked up on its class costs ~0.3 µs in
# Python 3.11, and the cycle asks about a dozen times
_WAITING, _RUNNING, _ESTOP, _RAMPING, _DONE = (
    Phase.WAITING,
    Phase.RUNNING,
    Phase.ESTOP,
    Phase.RAMPING,
    Phase.DONE,
)
_MODE_CURRENT, _MODE_DISABLE = SetpointMode.CURRENT, SetpointMode.DISABLE
_ENABLED = DriveState.ENABLED


class ControlLoop:
    """The daemon's cycle. ``now`` is seconds since the loop started (the caller's clock)."""

    def __init__(
        self,
        bus: can.BusABC,
        config: RobotConfig,
        source: CommandSource,
        codec: Codec | None = None,
        recorder: Recorder | None = None,
        log: Callable[[str], None] | None = None,
        raw: bool = True,
        log_error: Callable[[str], None] | None = None,
    ) -> None:
        self.bus = bus
        # on SocketCAN feedback is drained and setpoints are sent as bytes on python-can's own
        # socket (a recorder then gets the raw frames with their kernel timestamps, if it takes
        # them: FrameRecorder does); raw=False keeps the Message API
        add_raw = getattr(recorder, "add_raw", None)
        sock = raw_socket(bus) if raw and (recorder is None or add_raw is not None) else None
        self.raw = RawCanPath(sock) if sock is not None else None
        self._rec_raw: Callable[..., None] | None = add_raw if self.raw is not None else None
        # a recording daemon must hold every frame: a receive buffer for seconds of a flood,
        # and whatever the kernel still drops at the socket is counted and said, never silent
        rsock = raw_socket(bus) if recorder is not None else None
        self.rcvbuf = grow_rcvbuf(rsock) if rsock is not None else None
        self._drop_sock = rsock if rsock is not None and socket_drops(rsock) is not None else None
        self.kernel_drops = 0
        self._drops_every = max(1, round(config.rate_hz))  # looked at once a second
        # every drain stops at its budget (control.overload); a recording daemon's budget
        # holds a flood's worth more, the recording must keep up with it
        self.drain_guard = DrainGuard.for_config(config)
        if recorder is not None:
            g = self.drain_guard
            g.budget = max(g.budget, round(RECORD_DRAIN_FPS / config.rate_hz))
        self._budget = self.drain_guard.budget
        self.config = config
        self.source = source
        self.codec = codec or default_codec()
        self.recorder = recorder
        self._seen: Callable[[can.Message], None] | None = (
            None if recorder is None else lambda msg: recorder.add(msg, rx=True)
        )
        self.nodes = config.nodes
        self.table = FeedbackTable(
            self.nodes, self.codec, config.feedback_hz or config.rate_hz, config.rate_hz
        )
        self._pack = SetpointPacker(self.codec, self.nodes)
        self._joint_list = [self.table.joints[n] for n in self.nodes]
        # packed layouts: setpoints are collected per cycle, then sent a group per frame
        self._group = (
            GroupPacker(self.codec, self.nodes, config.layout)
            if config.layout != "separate"
            else None
        )
        self._pending: dict[int, float] = {}
        kind = f"{type(bus).__module__}.{type(bus).__qualname__}"
        self._refill = recorder is None and kind in COPYING_BUSES
        self.safety = Safety(config)
        self.cycle_index = 0
        self.phase = _WAITING
        self.counters: dict[int, int] = dict.fromkeys(self.nodes, 0)
        self._counter_mask = {n: self.codec.counter_mask(FrameKind.SETPOINT, n) for n in self.nodes}
        self.last_cmd: dict[int, float] = dict.fromkeys(self.nodes, 0.0)
        self.last_mode = _MODE_DISABLE
        self.work = Histogram("work")
        self.lateness = Histogram("lateness")
        self.overruns = 0
        self.send_errors = 0
        self.sent = 0  # frames sent (setpoints, e-stops, drive commands)
        self.estops_sent = 0
        self.messages: list[str] = []  # operator-facing events, in order
        self._estop_counter = 0
        self._estop_repeat = max(1, round(ESTOP_REPEAT_S * config.rate_hz))
        self._ramp_start: int | None = None
        self._ramp_cycles = max(1, round(config.ramp_down_s * config.rate_hz))
        self._disable_left = DISABLE_CYCLES
        self._log = log
        self._err = log_error or log
        self.bus_fault: str | None = None  # the first bus fault since the operator's clear
        self.bus_down = False  # a send or receive is failing now
        self.ignored_clears = 0  # EStop clear frames heard on the bus (they never release us)
        self._clear_told = False
        self._waiting_since = 0
        self._told: set[int] = set()  # joints whose latched drive state was reported
        self._clear_every = max(1, round(CLEAR_FAULT_EVERY_S * config.rate_hz))
        # a source with its own events (the arm controller's collision stop) reports them here
        self._source_messages: Callable[[], list[str]] | None = getattr(
            source, "take_messages", None
        )

    # --- the cycle ------------------------------------------------------------------------
    def cycle(self, now: float) -> None:
        t0 = time.perf_counter_ns()
        self.cycle_index += 1
        n = self.cycle_index
        self._drain(n)
        if self.table.bus_errors:
            self._bus_fault(self.table.bus_errors[-1])
            self.table.bus_errors.clear()
        if self.table.estops:  # the common case: none heard, no call
            self._handle_estops(n)
        trip = self.safety.check(self.table.joints, n, self.phase is _RUNNING)
        if trip is None and self.phase is _WAITING:
            trip = self.safety.check_startup(self.table.joints, n)
        if trip is not None:
            self._on_trip(trip)
        elif (latched := self.safety.latched) is not None and (
            (n - latched.cycle) % self._estop_repeat == 0
            and latched.source == ESTOP_SOURCE_CONTROLLER
        ):
            self._broadcast(EStopAction.ASSERT, latched.reason)
        self._update_phase()
        if self.phase in (_RUNNING, _RAMPING):
            self._send_commands(now)
        else:
            self._send_disabled()
        self.work.add_ns(time.perf_counter_ns() - t0)

    def _drain(self, n: int) -> None:
        if self._drop_sock is not None and n % self._drops_every == 0:
            self.check_drops()
        budget = self._budget
        if self.raw is not None:
            if self._rec_raw is not None:
                got = self.raw.drain_stamped(self.table.ingest_raw, self._seen_raw, n, budget)
            else:
                got = self.raw.drain(self.table.ingest_raw, n, budget)
            if self.raw.recv_error is not None:  # interface down, socket gone
                self._bus_fault(f"receive failed: {self.raw.recv_error}")
                self.raw.recv_error = None
        else:
            err = self.table.drain(self.bus.recv, n, self._seen, budget)
            got = self.table.drained
            if err is not None:  # interface down, socket gone
                self._bus_fault(f"receive failed: {err}")
        g = self.drain_guard
        if (got >= budget or g.run) and g.note(got):
            self._overload()

    def _overload(self) -> None:
        """The drain stopped at its budget for the whole window: a bus fault (the bus is not
        down: sends work), one line per episode; while the flood lasts an operator's clear
        trips it again in the next cycle, before any current."""
        g = self.drain_guard
        if g.run != g.window and self.safety.latched is not None:
            return  # this episode's line is out and the latch holds
        drops = self.receive_drops()
        self._bus_fault(
            f"receive overload: the drain stopped at its budget of {g.budget} frames in each "
            f"of the last {g.run} cycles (a fault at stale_cycles + 1 = {g.window}): more "
            "frames than the bus can carry, the feedback read may be older than the stale "
            f"limit ({g.over} cycles left frames over"
            + ("" if drops is None else f", the kernel dropped {drops} at the socket")
            + ")",
            down=False,
        )

    def receive_drops(self) -> int | None:
        """Frames the kernel dropped at the daemon's SocketCAN socket (its receive buffer was
        full), or None on other interfaces."""
        sock = raw_socket(self.bus)
        return None if sock is None else socket_drops(sock)

    def drain_rest(self) -> int:
        """At exit: what a recording daemon's bus still holds (the per-cycle budget left it
        there under a flood) goes to the recording; returns how many frames."""
        if self.recorder is None:
            return 0
        total = 0
        if self.raw is None or self._rec_raw is None:
            while True:
                self.table.drain(self.bus.recv, self.cycle_index, self._seen, 1 << 20)
                total += self.table.drained
                if self.table.drained < 1 << 20:
                    return total
        while got := self.raw.drain_stamped(
            self.table.ingest_raw, self._seen_raw, self.cycle_index, 1 << 20
        ):
            total += got
        return total

    def _seen_raw(self, can_id: int, data: bytes, ts: float, fd: bool) -> None:
        self._rec_raw(can_id, data, ts, fd, rx=True)  # type: ignore[misc]

    def check_drops(self) -> None:
        """One line on the error log for every second in which the kernel dropped frames at
        the recording socket (its receive buffer was full): the recording misses them."""
        if self._drop_sock is None:
            return
        drops = socket_drops(self._drop_sock)
        if drops is None or drops <= self.kernel_drops:
            return
        text = (
            f"cycle {self.cycle_index}: RECORD: the kernel dropped {drops - self.kernel_drops} "
            f"frames at the socket (receive buffer full; {drops} in all): the recording "
            "misses them"
        )
        self.kernel_drops = drops
        self.messages.append(text)
        if self._err is not None:
            self._err(text)

    def _handle_estops(self, n: int) -> None:
        if not self.table.estops:  # the common case: no list swapped every cycle
            return
        for ev in self.table.take_estops():
            if ev.action is EStopAction.ASSERT:
                if self.safety.trip(n, ev.reason, f"e-stop from source {ev.source}", ev.source):
                    self._say(f"cycle {n}: e-stop heard from source {ev.source} ({ev.reason.name})")
            elif ev.action is EStopAction.CLEAR:
                # ISO 13850: only the operator's deliberate reset opens the latch; a frame
                # anyone can send (any source it claims) never does
                self.ignored_clears += 1
                if self.safety.estopped and not self._clear_told:
                    self._clear_told = True
                    self._say(
                        f"cycle {n}: e-stop clear frame from source {ev.source} ignored: only "
                        "`firmware-py estop --clear` through this daemon's socket clears it"
                    )

    def _on_trip(self, trip: Trip) -> None:
        self._say(f"cycle {trip.cycle}: E-STOP {trip.reason.name}: {trip.detail}")
        if trip.source == ESTOP_SOURCE_CONTROLLER:
            self._broadcast(EStopAction.ASSERT, trip.reason)

    def _update_phase(self) -> None:
        if self.phase is _DONE:
            return
        if self._ramp_start is not None:
            self.phase = _RAMPING if self.safety.ready(self.table.joints) else _DONE
            if self.cycle_index - self._ramp_start >= self._ramp_cycles:
                self.phase = _DONE
            return
        if self.safety.latched is not None:  # (Safety.estopped, without the property call)
            self.phase = _ESTOP
        elif self.safety.ready(self.table.joints):
            if self.phase is not _RUNNING:
                self._told.clear()
                self._say(f"cycle {self.cycle_index}: all joints fresh, running")
            self.phase = _RUNNING
        else:
            if self.phase is not _WAITING:
                self._waiting_since = self.cycle_index
            self.phase = _WAITING
            self._recover_drives()

    def _recover_drives(self) -> None:
        """While waiting, ask drives latched in timeout (a previous controller died) or an
        over-temperature fault to return to disabled; an e-stop needs the operator's clear."""
        n = self.cycle_index
        if (n - self._waiting_since) % self._clear_every:
            return
        for node, j in self.table.joints.items():
            if j.drive_state in (DriveState.TIMEOUT, DriveState.FAULT):
                if node not in self._told:
                    self._told.add(node)
                    self._say(f"cycle {n}: joint {node}: drive in {j.drive_state.name}, clearing")
                msg = self.codec.message(
                    FrameKind.COMMAND, node, command=DriveCommand.CLEAR_FAULT, value=0
                )
                self._send(msg)
            elif j.drive_state is DriveState.ESTOP and node not in self._told:
                self._told.add(node)
                self._say(f"cycle {n}: joint {node}: drive in e-stop; clear it (estop --clear)")

    def _send_commands(self, now: float) -> None:
        try:
            cmds: Mapping[int, float] = self.source.commands(now, self.table.joints)
        except Exception as e:  # a broken source must not leave the drives running
            self.safety.trip(
                self.cycle_index, EStopReason.COMMAND_INVALID, f"command source: {e!r}"
            )
            self._on_trip(self.safety.latched)  # type: ignore[arg-type]
            self._send_disabled()
            return
        if self._source_messages is not None:
            for text in self._source_messages():
                self._say(f"cycle {self.cycle_index}: {text}")
        before = self.safety.latched
        if self.safety.check_commands(self.cycle_index, cmds):  # NaN or absurd: a fault
            if before is None:
                self._on_trip(self.safety.latched)  # type: ignore[arg-type]
            self._send_disabled()
            return
        if self._ramp_start is None and self._stuck_check():
            self._send_disabled()
            return
        scale = 1.0
        if self._ramp_start is not None:
            scale = max(0.0, 1.0 - (self.cycle_index - self._ramp_start) / self._ramp_cycles)
        if self._group is not None:  # packed layouts: the cycle's currents, then its frames
            self.safety.limit_into(self.nodes, cmds, scale, self._pending, self.last_cmd)
            self.last_mode = _MODE_CURRENT
        else:
            limit = self.safety.limit
            for node in self.nodes:
                i = limit(node, scale * cmds.get(node, 0.0))
                self._send_setpoint(node, i, _MODE_CURRENT)
        self._flush_setpoints(_MODE_CURRENT)

    def _stuck_check(self) -> bool:
        """The stuck-encoder check on the current sent last cycle (what the drive's latest
        measurement answers); True when it tripped now."""
        joints = self.table.joints
        if self.safety.emf_plan:  # the back-EMF check, at each joint's new Bridge frame
            trip = self.safety.check_emf(self.cycle_index, joints)
            if trip is not None:
                self._on_trip(trip)
                return True
        for j in self._joint_list:
            if j.frozen:
                break
        else:  # nothing frozen: check_stuck would only reset the counts, unless one counts
            if not any(self.safety.stuck.values()):
                return False
        sent = {
            n: self.last_cmd[n]
            for n in self.nodes
            if joints[n].frozen and joints[n].drive_state is _ENABLED
        }
        if not sent and not any(self.safety.stuck.values()):
            return False  # nothing frozen, nothing counting: check_stuck would only reset zeros
        trip = self.safety.check_stuck(self.cycle_index, joints, sent)
        if trip is not None:
            self._on_trip(trip)
        return trip is not None

    def _send_disabled(self) -> None:
        if self.phase is _DONE:
            if self._disable_left <= 0:
                return
            self._disable_left -= 1
        for node in self.nodes:
            self.safety.zero(node)
            self._send_setpoint(node, 0.0, _MODE_DISABLE)
        self._flush_setpoints(_MODE_DISABLE)

    def _send_setpoint(self, node: int, current: float, mode: SetpointMode) -> None:
        if self._group is not None:
            self._pending[node] = current
            self.last_cmd[node] = current
            self.last_mode = mode
            return
        c = self.counters[node] = (self.counters[node] + 1) & self._counter_mask[node]
        self.last_cmd[node] = current
        self.last_mode = mode
        if self.raw is not None:
            self._send_raw(*self._pack.payload(node, current, mode, c))
            return
        self._send(self._pack.message(node, current, mode, c))

    def _flush_setpoints(self, mode: SetpointMode) -> None:
        """Packed layouts: the cycle's setpoints, a group (or every joint) per frame."""
        if self._group is None or not self._pending:
            return
        if self.raw is not None:
            for fid, fd, data in self._group.payloads(self._pending, mode):
                self._send_raw(fid, data, fd)
        else:
            group = self._group
            msgs = (group.refill if self._refill else group.messages)(self._pending, mode)
            for msg in msgs:
                self._send(msg)
        self._pending.clear()

    def _send_raw(self, frame_id: int, data: bytes, fd: bool = False) -> None:
        if self.raw is not None and self.raw.send(frame_id, data, fd):
            self.sent += 1
            if self._rec_raw is not None:
                self._rec_raw(frame_id, data, time.time(), fd, rx=False)
            if self.bus_down:
                self._bus_back()
        else:
            self.send_errors += 1
            err = self.raw.send_error if self.raw is not None else None
            self._bus_fault(f"send failed: {err}")

    def _broadcast(self, action: EStopAction, reason: EStopReason) -> None:
        self._estop_counter = (self._estop_counter + 1) & self.codec.counter_mask(FrameKind.ESTOP)
        msg = self.codec.message(
            FrameKind.ESTOP,
            action=action,
            reason=reason,
            source=ESTOP_SOURCE_CONTROLLER,
            counter=self._estop_counter,
        )
        self.estops_sent += 1
        self._send(msg)

    def _send(self, msg: can.Message) -> None:
        msg.timestamp = time.time()
        try:
            self.bus.send(msg, timeout=0.0)
        except (can.CanError, OSError) as e:  # ENOBUFS, ENETDOWN, bus-off: a fault
            self.send_errors += 1
            self._bus_fault(f"send failed: {e}")
            return
        if self.bus_down:
            self._bus_back()
        self.sent += 1
        if self.recorder is not None:
            self.recorder.add(msg, rx=False)

    def _bus_back(self) -> None:
        self.bus_down = False
        self._say(
            f"cycle {self.cycle_index}: the bus is back; the e-stop stays latched until "
            "`firmware-py estop --clear`"
        )

    def _bus_fault(self, detail: str, down: bool = True) -> None:
        """A bus fault latches like any trip (the e-stop and disable frames keep being sent,
        and fail, until the bus is back); one line per episode on the error log. ``down``:
        sends or receives fail (not so for a receive overload)."""
        if self.bus_down:
            return
        self.bus_down = down
        n = self.cycle_index
        first = self.bus_fault is None
        if first:
            self.bus_fault = detail
        text = (
            f"cycle {n}: BUS FAULT: {detail}; current off, drives told to stop until "
            + ("the bus is back and " if down else "")
            + "the operator clears (`firmware-py estop --clear`)"
        )
        self.messages.append(text)
        if self._err is not None:
            self._err(text)
        if self.safety.trip(n, EStopReason.BUS_FAULT, f"bus: {detail}"):
            self._on_trip(self.safety.latched)  # type: ignore[arg-type]

    # --- operator actions -----------------------------------------------------------------
    def set_mode(self, mode: Mode | str, xi: float | None = None) -> None:
        """Switch the controller's mode while running (if the source has modes)."""
        setter = getattr(self.source, "set_mode", None)
        if setter is None:
            raise ValueError(f"the command source {type(self.source).__name__} has no modes")
        setter(mode, xi)
        self._say(
            f"cycle {self.cycle_index}: mode {Mode(mode).value}" + (f" xi={xi}" if xi else "")
        )

    def estop(self, reason: EStopReason = EStopReason.OPERATOR, detail: str = "operator") -> None:
        """Trip from inside the process (e.g. the mode socket); broadcasts at once."""
        if self.safety.trip(self.cycle_index, reason, detail):
            self._on_trip(self.safety.latched)  # type: ignore[arg-type]

    def operator_clear(self) -> str:
        """The operator's reset (the control socket's ``clear``): open the latch, broadcast
        the clear to the drives; current flows again only once every joint is fresh."""
        n = self.cycle_index
        was = self.safety.latched
        self.safety.clear(n)
        self.bus_fault = None
        self._clear_told = False
        self._broadcast(EStopAction.CLEAR, EStopReason.OPERATOR)
        text = (
            f"e-stop cleared (was {was.reason.name}: {was.detail})" if was else "nothing latched"
        ) + "; clear broadcast to the drives"
        self._say(f"cycle {n}: {text}, by the operator")
        return text

    def ramp_down(self) -> None:
        """Begin the shutdown: ramp every current to 0 over ``ramp_down_s``, then disable."""
        if self._ramp_start is None:
            self._ramp_start = self.cycle_index
            self._say(f"cycle {self.cycle_index}: ramping down over {self.config.ramp_down_s} s")

    @property
    def finished(self) -> bool:
        """Ramped down and the disable setpoints are out."""
        return self.phase is _DONE and self._disable_left <= 0

    # --- reporting ------------------------------------------------------------------------
    def _say(self, text: str) -> None:
        self.messages.append(text)
        if self._log is not None:
            self._log(text)

    def report(self) -> str:
        """The exit / SIGUSR1 report: timing, counters, safety."""
        lines = [
            f"cycles {self.cycle_index}, phase {self.phase.value}, overruns {self.overruns}, "
            f"send errors {self.send_errors}, e-stops sent {self.estops_sent}, "
            f"bus clears ignored {self.ignored_clears}",
            self.work.line(),
            self.lateness.line(),
        ]
        c = self.table.counters()
        lines.append("frames: " + ", ".join(f"{k}={v}" for k, v in c.items()))
        if self.table.unknown_ids:
            top = ", ".join(f"0x{i:03X}×{k}" for i, k in self.table.unknown_ids.most_common(5))
            lines.append(f"unknown ids: {top}")
        s = self.safety
        for name, ctr in (("clamped", s.clamped), ("slewed", s.slewed), ("nonfinite", s.nonfinite)):
            if ctr:
                lines.append(f"{name}: " + ", ".join(f"j{k}={v}" for k, v in sorted(ctr.items())))
        if s.latched is not None:
            lines.append(f"LATCHED since cycle {s.latched.cycle}: {s.latched.detail}")
        if self.bus_fault is not None:
            lines.append(
                f"bus fault: {self.bus_fault}" + (" (still down)" if self.bus_down else "")
            )
        g = self.drain_guard
        if g.over:
            drops = self.receive_drops() if self._drop_sock is None else None
            lines.append(
                f"receive drain: budget {g.budget} frames a cycle, stopped at it in {g.over} "
                f"cycles (frames left for the next), longest run {g.worst} (a fault at "
                f"{g.window})" + ("" if drops is None else f", kernel drops {drops}")
            )
        if self._drop_sock is not None:
            self.check_drops()
            lines.append(
                f"recording socket: receive buffer {self.rcvbuf} bytes, kernel drops "
                f"{self.kernel_drops}"
            )
        return "\n".join(lines)
