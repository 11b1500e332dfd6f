"""The steps an experiment is made of: holds, constant-speed moves and constant-current pushes.

Each segment is started with the joint's state at that moment, so a move starts where the
previous step really ended (a torque step ends wherever the joint got to). Each sample is
labelled with the segment's phase, and constant-speed cruises are labelled ``<name>-ccw`` or
``<name>-cw`` so the analysis can find them again in the CSV alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

CCW = "ccw"  # q increasing
CW = "cw"  # q decreasing


@dataclass
class Reference:
    """What a segment asks for at one instant: a tracked (q, v) or an open-loop current."""

    phase: str
    q: float = math.nan
    v: float = 0.0
    current: float | None = None  # set: open-loop current on top of the feed-forward
    track_position: bool = True


class Segment:
    """Base: ``start`` binds the segment to the state it begins in; ``at`` gives the reference
    ``tau`` seconds in; ``done`` says when it is over (duration, or a condition)."""

    name: str

    def start(self, q: float) -> None:
        raise NotImplementedError

    def duration(self) -> float:
        raise NotImplementedError

    def at(self, tau: float) -> Reference:
        raise NotImplementedError

    def done(self, tau: float, q: float, qd: float) -> bool:
        return tau >= self.duration()

    def end_position(self, q_start: float) -> float:
        """Where the segment leaves the joint (its reference), for planning ahead."""
        raise NotImplementedError


@dataclass
class Hold(Segment):
    """Hold a pose (or, with q None, wherever the joint is when it starts)."""

    name: str
    seconds: float
    q: float | None = None
    _q: float = field(default=math.nan, init=False)

    def start(self, q: float) -> None:
        self._q = q if self.q is None else self.q

    def duration(self) -> float:
        return self.seconds

    def at(self, tau: float) -> Reference:
        return Reference(self.name, self._q, 0.0)

    def end_position(self, q_start: float) -> float:
        return q_start if self.q is None else self.q


@dataclass
class Move(Segment):
    """A trapezoidal-velocity move to ``target`` at ``speed`` with ``accel``. The cruise is
    labelled ``<name>-ccw``/``<name>-cw`` and runs on the velocity loop alone; acceleration and
    deceleration, ``<name>-ramp``, track the position too."""

    name: str
    target: float
    speed: float
    accel: float
    _q0: float = field(default=math.nan, init=False)
    _sign: float = field(default=1.0, init=False)
    _v: float = field(default=0.0, init=False)
    _ta: float = field(default=0.0, init=False)
    _tc: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        if not (self.speed > 0 and self.accel > 0):
            raise ValueError(f"move {self.name}: speed and acceleration must be > 0")

    def start(self, q: float) -> None:
        self._q0 = q
        dist = abs(self.target - q)
        self._sign = 1.0 if self.target >= q else -1.0
        # triangular profile if the distance is too short to reach the cruise speed
        self._v = min(self.speed, math.sqrt(dist * self.accel))
        self._ta = self._v / self.accel
        self._tc = (dist - self._v * self._ta) / self._v if self._v > 0 else 0.0

    def duration(self) -> float:
        return 2 * self._ta + self._tc

    @property
    def direction(self) -> str:
        return CCW if self._sign > 0 else CW

    def at(self, tau: float) -> Reference:
        s, a, v, ta, tc = self._sign, self.accel, self._v, self._ta, self._tc
        if tau < ta:
            d, vel, phase = 0.5 * a * tau * tau, a * tau, f"{self.name}-ramp"
        elif tau < ta + tc:
            d, vel, phase = 0.5 * v * ta + v * (tau - ta), v, f"{self.name}-{self.direction}"
        else:
            r = min(max(2 * ta + tc - tau, 0.0), ta)
            d, vel, phase = (
                0.5 * v * ta + v * tc + (0.5 * v * ta - 0.5 * a * r * r),
                a * r,
                (f"{self.name}-ramp"),
            )
        # the cruise holds speed on the velocity loop alone: a position correction there would
        # make the speed drift, and the drift's inertia current would bias If
        return Reference(
            phase, self._q0 + s * d, s * vel, track_position=not phase.endswith(("-ccw", "-cw"))
        )

    def end_position(self, q_start: float) -> float:
        return self.target

    def planned_duration(self, q_start: float) -> float:
        dist = abs(self.target - q_start)
        v = min(self.speed, math.sqrt(dist * self.accel))
        return 2 * v / self.accel + ((dist - v * v / self.accel) / v if v > 0 else 0.0)


@dataclass
class Push(Segment):
    """A constant current (on top of the feed-forward) until ``seconds`` pass or the joint
    leaves [q_stop_lo, q_stop_hi]: seed 001's constant-torque step."""

    name: str
    current: float
    seconds: float
    q_stop_lo: float
    q_stop_hi: float
    stopped_by_limit: bool = field(default=False, init=False)

    def start(self, q: float) -> None:
        self.stopped_by_limit = False

    def duration(self) -> float:
        return self.seconds

    def at(self, tau: float) -> Reference:
        return Reference(self.name, math.nan, 0.0, current=self.current)

    def done(self, tau: float, q: float, qd: float) -> bool:
        if (self.current > 0 and q >= self.q_stop_hi) or (self.current < 0 and q <= self.q_stop_lo):
            self.stopped_by_limit = True
            return True
        return tau >= self.seconds

    def end_position(self, q_start: float) -> float:
        return self.q_stop_hi if self.current > 0 else self.q_stop_lo


@dataclass
class Trajectory(Segment):
    """A smooth reference q(t), v(t) given as callables of local time (``excite``)."""

    name: str
    seconds: float
    q_of_t: Callable[[float], tuple[float, float]]
    _q0: float = field(default=math.nan, init=False)

    def start(self, q: float) -> None:
        self._q0 = q

    def duration(self) -> float:
        return self.seconds

    def at(self, tau: float) -> Reference:
        q, v = self.q_of_t(min(tau, self.seconds))
        return Reference(self.name, q, v)

    def end_position(self, q_start: float) -> float:
        return float(self.q_of_t(self.seconds)[0])


def planned_seconds(segments: list[Segment], q_start: float) -> float:
    """The experiment's length if every step runs to its plan (a push to its full time)."""
    total, q = 0.0, q_start
    for s in segments:
        if isinstance(s, Move):
            total += s.planned_duration(q)
        else:
            total += s.duration()
        q = s.end_position(q)
    return total
