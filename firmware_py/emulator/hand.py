"""The person's hand: a scripted external torque at the link.

A script is a list of segments whose torques add up. Times are relative to the script's start
(the emulator time when it is set). ``Push`` is a short constant torque; ``SpringDrag`` pulls the
link through a virtual spring-damper whose anchor follows a minimum-jerk path, holds it at the
end, then lets go: that is how a person drags a joint and releases it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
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


class HandScript:
    """The sum of its segments; zero outside all of them."""

    def __init__(self, segments: Iterable[Segment]) -> None:
        self.segments: tuple[Segment, ...] = tuple(segments)

    def torque(self, t: float, q: float, qd: float) -> float:
        total = 0.0
        for s in self.segments:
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
