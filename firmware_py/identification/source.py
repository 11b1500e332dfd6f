"""An experiment as a command source for the daemon's own loop.

The loop (``firmware_py.control``) owns timing, limits and the e-stop; this source walks
through the experiment's segments, closes the position and velocity PI loops on the feedback,
and records one sample per cycle with the phase it belongs to. It stops itself, commanding
zero, when the drive reports an e-stop or fault, when feedback is missing, or when the joint
leaves its allowed range; ``aborted`` then says why.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from firmware_py.control.feedback import JointFeedback
from firmware_py.data import Samples
from firmware_py.identification.pi import Cascade, Gains
from firmware_py.identification.segments import CCW, CW, Move, Push, Segment, planned_seconds
from firmware_py.protocol import DriveState

Feedforward = Callable[[float, float], float]  # (q, qd) -> current [A]
PAUSE_CYCLES = 5  # a gap this long between calls (and at least PAUSE_MIN_S) means the loop
PAUSE_MIN_S = 1.0  # was stopped; not checked in the first WARMUP_CALLS calls (start-up
WARMUP_CALLS = 100  # stalls of a real-time loop: imports, page faults)


@dataclass(frozen=True)
class Range:
    """The joint's allowed range [rad]. Planned targets must keep ``margin`` from the ends."""

    q_min: float
    q_max: float
    margin: float = math.radians(2.0)

    def __post_init__(self) -> None:
        if not self.q_max - self.q_min > 2 * self.margin:
            raise ValueError(f"joint range [{self.q_min}, {self.q_max}] rad is empty")

    @property
    def lo(self) -> float:
        return self.q_min + self.margin

    @property
    def hi(self) -> float:
        return self.q_max - self.margin

    def check(self, q: float, what: str) -> None:
        if not self.lo - 1e-9 <= q <= self.hi + 1e-9:
            raise ValueError(
                f"{what} {math.degrees(q):.1f}° is outside the joint's range "
                f"[{math.degrees(self.lo):.1f}°, {math.degrees(self.hi):.1f}°] (limits less margin)"
            )


class ExperimentSource:
    """Runs ``segments`` on joint ``node``. ``feedforward`` (e.g. a gravity model) is added to
    every command; ``current_limit`` clamps what the source asks for."""

    def __init__(
        self,
        node: int,
        segments: Sequence[Segment],
        joint_range: Range,
        *,
        gains: Gains | None = None,
        feedforward: Feedforward | None = None,
        current_limit: float = 5.0,
        rate_hz: float = 1000.0,
        name: str = "experiment",
    ) -> None:
        self.node = node
        self.segments = list(segments)
        self.range = joint_range
        self.cascade = Cascade(gains or Gains())
        self.feedforward = feedforward
        self.current_limit = float(current_limit)
        self.dt_default = 1.0 / rate_hz
        self.name = name
        self.aborted: str | None = None
        self.pushes_stopped_by_limit: dict[str, bool] = {}
        self._index = -1
        self._seg_t0 = 0.0
        self._t_last: float | None = None
        self._t0: float | None = None
        self._done = False
        self._memory: dict[str, float] = {}  # velocity integrator per direction
        self._rows: dict[str, list[float]] = {k: [] for k in ("t", "q", "qd", "i", "i_cmd", "temp")}
        self._phases: list[str] = []
        for s in self.segments:
            if isinstance(s, Move):
                joint_range.check(s.target, f"{name}: step {s.name} target")

    # --- progress -------------------------------------------------------------------------
    def planned_seconds(self, q_start: float) -> float:
        return planned_seconds(self.segments, q_start)

    @property
    def elapsed(self) -> float:
        return 0.0 if self._t0 is None or self._t_last is None else self._t_last - self._t0

    @property
    def last_phase(self) -> str:
        """The phase of the latest recorded sample ("" before the first)."""
        return self._phases[-1] if self._phases else ""

    @property
    def step(self) -> int:
        """Index of the segment running now (for progress)."""
        return max(self._index, 0)

    # --- CommandSource --------------------------------------------------------------------
    def finished(self, t: float) -> bool:
        return self._done

    def commands(self, t: float, fb: Mapping[int, JointFeedback]) -> dict[int, float]:
        j = fb.get(self.node)
        if self._done:
            return {self.node: 0.0}
        if j is None or not j.seen:
            if self._t0 is not None:
                return self._abort(f"feedback from joint {self.node} lost")
            return {self.node: 0.0}
        if j.drive_state in (DriveState.ESTOP, DriveState.FAULT, DriveState.TIMEOUT):
            return self._abort(f"drive {self.node} reports {j.drive_state.name} ({j.fault.name})")
        if not (self.range.q_min <= j.q <= self.range.q_max):
            return self._abort(
                f"joint {self.node} at {math.degrees(j.q):.1f}° left its range "
                f"[{math.degrees(self.range.q_min):.1f}°, {math.degrees(self.range.q_max):.1f}°]"
            )
        pause = max(PAUSE_CYCLES * self.dt_default, PAUSE_MIN_S)
        if (
            self._t_last is not None
            and len(self._phases) > WARMUP_CALLS
            and t - self._t_last > pause
        ):
            # the loop stopped calling (an e-stop, a fault): the PI state and the plan are stale
            return self._abort(f"the loop paused for {t - self._t_last:.3f} s (e-stop or fault)")
        if self._t0 is None:
            self._t0 = t
            self._advance(t, j.q, j.q)
        # a late cycle must not kick the integrators with all the time it lost
        dt = self.dt_default if self._t_last is None else min(t - self._t_last, 2 * self.dt_default)
        dt = max(dt, 1e-6)
        self._t_last = t
        seg = self.segments[self._index]
        while seg.done(t - self._seg_t0, j.q, j.qd):
            self._finish(seg)
            if self._index + 1 >= len(self.segments):
                self._done = True
                return {self.node: 0.0}
            ref_end = seg.at(seg.duration()).q
            self._advance(t, j.q, ref_end)
            seg = self.segments[self._index]
        ref = seg.at(t - self._seg_t0)
        ff = self.feedforward(j.q, j.qd) if self.feedforward else 0.0
        if ref.current is not None:
            i_cmd = ff + ref.current
        else:
            i_cmd = self.cascade.step(ref.q, ref.v, j.q, j.qd, dt, ff, ref.track_position)
        i_cmd = min(max(i_cmd, -self.current_limit), self.current_limit)
        self._record(t, j, i_cmd, ref.phase)
        return {self.node: i_cmd}

    # --- internals ------------------------------------------------------------------------
    def _advance(self, t: float, q: float, ref_end: float) -> None:
        self._index += 1
        self._seg_t0 = t
        seg = self.segments[self._index]
        prev = self.segments[self._index - 1] if self._index > 0 else None
        # a move starts from the previous reference (no jump), a push's end from where it is
        start = q if prev is None or isinstance(prev, Push) or math.isnan(ref_end) else ref_end
        seg.start(start)
        if isinstance(prev, Push):
            self.cascade.reset()
        if isinstance(seg, Move) and seg.direction in self._memory:
            self.cascade.vel.reset(self._memory[seg.direction])  # bumpless reversal

    def _finish(self, seg: Segment) -> None:
        if isinstance(seg, Move) and seg.duration() > 0:
            self._memory[seg.direction] = self.cascade.vel.integral
        if isinstance(seg, Push):
            self.pushes_stopped_by_limit[seg.name] = seg.stopped_by_limit

    def _record(self, t: float, j: JointFeedback, i_cmd: float, phase: str) -> None:
        r = self._rows
        r["t"].append(t - (self._t0 or 0.0))
        r["q"].append(j.q)
        r["qd"].append(j.qd)
        r["i"].append(j.current)
        r["i_cmd"].append(i_cmd)
        r["temp"].append(j.temp if math.isfinite(j.temp) else math.nan)
        self._phases.append(phase)

    def abort(self, why: str) -> None:
        """Stop for good (the runner calls this when the loop latches an e-stop)."""
        if not self._done:
            self.aborted = why
            self._done = True

    def _abort(self, why: str) -> dict[int, float]:
        self.abort(why)
        return {self.node: 0.0}

    def samples(self) -> Samples:
        """Everything recorded so far, as the standard sample table."""
        cols = {k: np.asarray(v, float) for k, v in self._rows.items()}
        cols["joint"] = np.full(len(cols["t"]), self.node, dtype=int)
        cols["phase"] = np.asarray(self._phases, dtype=str)
        if np.all(np.isnan(cols["temp"])):
            del cols["temp"]
        s = Samples(cols, source=self.name)
        if self.aborted:
            s.notes.append(f"aborted: {self.aborted}")
        return s


__all__ = ["CCW", "CW", "ExperimentSource", "Feedforward", "Range"]
