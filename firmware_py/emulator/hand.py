"""The person's hand: a scripted external torque at the link.

A script is a list of segments whose torques add up. Times are relative to the script's start
(the emulator time when it is set). ``Push`` is a short constant torque; ``SpringDrag`` pulls the
link through a virtual spring-damper whose anchor follows a minimum-jerk path, holds it at the
end, then lets go: that is how a person drags a joint and releases it.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Push:
    """A constant torque ``torque_Nm`` over [t0, t0 + duration]: an impulse of torque·duration."""

    t0: float
    duration: float
    torque_Nm: float

    def torque(self, t: float, q: float, qd: float) -> float:
        return self.torque_Nm if self.t0 <= t < self.t0 + self.duration else 0.0

    @property
    def end(self) -> float:
        return self.t0 + self.duration


@dataclass(frozen=True)
class SpringDrag:
    """A spring (stiffness, damping) whose anchor moves q_from → q_to on a minimum-jerk path over
    [t0, t1], is held there until ``release_t`` (None: held for ever), then released."""

    t0: float
    t1: float
    q_from: float
    q_to: float
    stiffness_Nm_rad: float
    damping_Nms_rad: float
    release_t: float | None = None

    def __post_init__(self) -> None:
        if self.t1 <= self.t0:
            raise ValueError(f"SpringDrag: t1 {self.t1} must be after t0 {self.t0}")
        if self.release_t is not None and self.release_t < self.t1:
            raise ValueError(f"SpringDrag: release_t {self.release_t} before t1 {self.t1}")

    def anchor(self, t: float) -> tuple[float, float]:
        """Anchor position and velocity at time t (minimum jerk: 10s³ − 15s⁴ + 6s⁵)."""
        if t <= self.t0:
            return self.q_from, 0.0
        if t >= self.t1:
            return self.q_to, 0.0
        T = self.t1 - self.t0
        s = (t - self.t0) / T
        d = self.q_to - self.q_from
        p = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        dp = s * s * (30.0 + s * (-60.0 + 30.0 * s)) / T
        return self.q_from + d * p, d * dp

    def torque(self, t: float, q: float, qd: float) -> float:
        if t < self.t0 or (self.release_t is not None and t >= self.release_t):
            return 0.0
        qa, va = self.anchor(t)
        return self.stiffness_Nm_rad * (qa - q) + self.damping_Nms_rad * (va - qd)

    @property
    def end(self) -> float:
        return float("inf") if self.release_t is None else self.release_t


Segment = Push | SpringDrag


def _window(s: Segment) -> tuple[float, float] | None:
    """[start, end) outside which the segment's torque is exactly 0.0; None: not known."""
    if type(s) is SpringDrag:
        w = (s.t0, math.inf if s.release_t is None else s.release_t)
    elif type(s) is Push:
        w = (s.t0, s.t0 + s.duration)
    else:
        return None
    return None if math.isnan(w[0]) or math.isnan(w[1]) else w


def _active_index(
    segments: Sequence[Segment],
) -> tuple[list[float], list[tuple[Segment, ...]]]:
    """The segments' window bounds, sorted, and per interval between them the segments that
    can act there, in script order: a guiding script of 600 s has ~130 segments per joint, of
    which one acts at a time, and the arm asks every joint's torque every cycle."""
    windows = [_window(s) for s in segments]
    bounds = sorted({b for w in windows if w is not None for b in w if math.isfinite(b)})
    active: list[tuple[Segment, ...]] = []
    for i in range(len(bounds) + 1):
        # the interval bisect_right gives i for: [bounds[i-1], bounds[i]); below bounds[0]
        lo = bounds[i - 1] if i else -math.inf
        active.append(
            tuple(
                s for s, w in zip(segments, windows, strict=True) if w is None or w[0] <= lo < w[1]
            )
        )
    return bounds, active


class HandScript:
    """The sum of its segments; zero outside all of them."""

    def __init__(self, segments: Iterable[Segment]) -> None:
        self._segments: tuple[Segment, ...] = tuple(segments)
        self._bounds, self._active = _active_index(self._segments)

    @property
    def segments(self) -> tuple[Segment, ...]:
        return self._segments

    def torque(self, t: float, q: float, qd: float) -> float:
        """The segments that act at t summed in script order: the others give exactly 0.0, and
        adding 0.0 to a sum that starts at 0.0 changes nothing, so the sum is the full one."""
        segs = self._active[bisect_right(self._bounds, t)] if t == t else self._segments
        total = 0.0
        for s in segs:
            total += s.torque(t, q, qd)
        return total

    @property
    def end(self) -> float:
        """When the last segment stops acting (inf if one holds for ever)."""
        return max((s.end for s in self.segments), default=0.0)

    def __repr__(self) -> str:
        return f"HandScript({list(self.segments)!r})"


def hand_from_dicts(items: Iterable[Mapping[str, Any]]) -> HandScript:
    """Segments from TOML ``[[hand]]`` tables: ``type = "push"`` or ``type = "spring_drag"``."""
    segs: list[Segment] = []
    for it in items:
        d = dict(it)
        kind = d.pop("type", None)
        if kind == "push":
            segs.append(Push(**{k: float(v) for k, v in d.items()}))
        elif kind == "spring_drag":
            segs.append(SpringDrag(**{k: float(v) for k, v in d.items()}))
        else:
            raise ValueError(f"[[hand]] type {kind!r}: use 'push' or 'spring_drag'")
    return HandScript(segs)
