"""The experiments of both seed papers, as lists of segments.

- ``oscillate`` / ``angle_sweep`` (seed 000, eqs. 12–17, Table 1): at each pose, slow
  constant-speed swings through a small angle; ccw and cw currents give Ig and If.
- ``speed_sweep`` (seed 000, Fig. 8): the same swing at each speed of a range, both ways.
- ``torque_steps`` (seed 001, Figs. 3–4): constant currents from rest, each pushing away from
  the end it starts at, until the joint nears the far end.
- ``excite``: a band-limited multi-sine over the joint's range, for general-purpose data.

Every plan is checked against the joint's range before it runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware_py.identification.segments import Hold, Move, Push, Segment, Trajectory
from firmware_py.identification.source import Range

RPM = 2 * math.pi / 60  # rad/s per r/min


@dataclass(frozen=True)
class Swing:
    """One pose's swing: half-angle [rad], speed [rad/s], acceleration [rad/s²], cycles."""

    amplitude: float = math.radians(3.0)
    speed: float = 0.1
    accel: float = 4.0
    cycles: int = 2
    settle_s: float = 0.3


def _swings(name: str, pose: float, sw: Swing, r: Range) -> list[Segment]:
    lo, hi = pose - sw.amplitude, pose + sw.amplitude
    r.check(lo, f"{name} swing end")
    r.check(hi, f"{name} swing end")
    segs: list[Segment] = [
        Move(f"{name}-approach", lo, max(sw.speed, 0.2), sw.accel),
        Hold(f"{name}-settle", sw.settle_s),
    ]
    for _ in range(sw.cycles):
        segs += [Move(name, hi, sw.speed, sw.accel), Move(name, lo, sw.speed, sw.accel)]
    return segs


def oscillate(poses: Sequence[float], r: Range, swing: Swing | None = None) -> list[Segment]:
    """Seed 000 eqs. 12–17 at each pose [rad]; phases ``poseNN-ccw`` / ``poseNN-cw``."""
    sw = swing or Swing()
    if not poses:
        raise ValueError("oscillate needs at least one pose")
    segs: list[Segment] = []
    for k, p in enumerate(poses):
        segs += _swings(f"pose{k:02d}", p, sw, r)
    return segs


def angle_sweep(
    start: float, stop: float, step: float, r: Range, swing: Swing | None = None
) -> list[Segment]:
    """Seed 000 Table 1: poses from ``start`` to ``stop`` [rad] every ``step``."""
    return oscillate(sweep_values(start, stop, step), r, swing)


def sweep_values(start: float, stop: float, step: float) -> list[float]:
    if step <= 0 or stop < start:
        raise ValueError("a sweep needs step > 0 and stop >= start")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    return [start + k * step for k in range(n)]


def speed_sweep(
    speeds: Sequence[float],
    pose: float,
    r: Range,
    *,
    cruise_s: float = 0.4,
    min_amplitude: float = math.radians(4.0),
    accel: float = 40.0,
    cycles: int = 2,
) -> list[Segment]:
    """Seed 000 Fig. 8: at each speed [rad/s], swing about ``pose`` long enough for a
    ``cruise_s`` constant-speed stretch, limited by the range; phases ``speedNN-ccw/cw``."""
    if not speeds:
        raise ValueError("speed-sweep needs at least one speed")
    segs: list[Segment] = []
    room = min(pose - r.lo, r.hi - pose)
    for k, v in enumerate(speeds):
        if v <= 0:
            raise ValueError(f"speed-sweep speeds must be > 0, got {v}")
        half = max(min_amplitude, 0.5 * (v * cruise_s + v * v / accel))
        if half > room:
            half = room
            cruise = 2 * half / v - v / accel
            if cruise < 0.05:
                raise ValueError(
                    f"{v / RPM:.1f} r/min needs more range than the joint has about "
                    f"{math.degrees(pose):.1f}° (raise the acceleration or lower the speed)"
                )
        sw = Swing(amplitude=half, speed=v, accel=accel, cycles=cycles, settle_s=0.2)
        segs += _swings(f"speed{k:02d}", pose, sw, r)
    return segs


def torque_steps(
    currents: Sequence[float],
    r: Range,
    *,
    seconds: float = 3.0,
    rest_s: float = 0.3,
    approach_speed: float = 1.0,
    accel: float = 4.0,
    brake_margin: float = math.radians(8.0),
) -> list[Segment]:
    """Seed 001 Figs. 3–4: each current [A] pushes from rest at the end it points away from,
    for ``seconds`` or until the joint comes within ``brake_margin`` of the other end (room
    to brake before the limit)."""
    if not currents:
        raise ValueError("torque-steps needs at least one current")
    if r.hi - r.lo <= 2 * brake_margin:
        raise ValueError("torque-steps: the range is too small for the brake margin")
    segs: list[Segment] = []
    for k, c in enumerate(currents):
        start = r.lo if c > 0 else r.hi
        name = f"step{k:02d}"
        segs += [
            Move(f"{name}-approach", start, approach_speed, accel),
            Hold(f"{name}-rest", rest_s),
            Push(push_label(k, c), float(c), seconds, r.lo + brake_margin, r.hi - brake_margin),
            Hold(f"{name}-brake", rest_s),
        ]
    return segs


def push_label(k: int, current: float) -> str:
    """The phase of torque step k: it carries the step current, so the CSV alone suffices."""
    return f"step{k:02d}-push@{current:+.4f}A"


@dataclass(frozen=True)
class Multisine:
    """q(t) = centre + Σ a_k·sin(2π·k·f0·t + φ_k), windowed to start and end at rest."""

    centre: float
    amplitudes: tuple[float, ...]
    phases: tuple[float, ...]
    f0: float
    seconds: float
    ramp_s: float

    def __call__(self, t: float) -> tuple[float, float]:
        w, dw = _window(t, self.seconds, self.ramp_s)
        s = ds = 0.0
        for k, (a, ph) in enumerate(zip(self.amplitudes, self.phases, strict=True), start=1):
            om = 2 * math.pi * k * self.f0
            s += a * math.sin(om * t + ph)
            ds += a * om * math.cos(om * t + ph)
        return self.centre + w * s, dw * s + w * ds


def _window(t: float, total: float, ramp: float) -> tuple[float, float]:
    """A raised-cosine fade in and out, and its derivative."""
    if ramp <= 0:
        return 1.0, 0.0
    for x, sign in ((t, 1.0), (total - t, -1.0)):
        if x < ramp:
            x = max(x, 0.0)
            return 0.5 - 0.5 * math.cos(math.pi * x / ramp), sign * 0.5 * math.pi / ramp * math.sin(
                math.pi * x / ramp
            )
    return 1.0, 0.0


def excite(
    r: Range,
    *,
    seconds: float = 30.0,
    f0: float = 0.1,
    harmonics: int = 5,
    fill: float = 0.8,
    max_speed: float = 1.5,
    seed: int = 0,
) -> list[Segment]:
    """A band-limited multi-sine (f0 … harmonics·f0 Hz) over ``fill`` of the range, with
    Schroeder-like random phases, scaled down until its peak speed is under ``max_speed``."""
    rng = np.random.default_rng(seed)
    centre = 0.5 * (r.lo + r.hi)
    half = 0.5 * (r.hi - r.lo) * fill
    amps = np.array([1.0 / k for k in range(1, harmonics + 1)])
    phases = tuple(float(p) for p in rng.uniform(0, 2 * math.pi, harmonics))
    ramp = min(2.0, seconds / 4)
    t = np.linspace(0.0, seconds, int(seconds * 200) + 1)
    shape = Multisine(0.0, tuple(amps), phases, f0, seconds, ramp)
    qv = np.array([shape(x) for x in t])
    scale = min(half / np.max(np.abs(qv[:, 0])), max_speed / np.max(np.abs(qv[:, 1])))
    ms = Multisine(centre, tuple(float(a) for a in amps * scale), phases, f0, seconds, ramp)
    return [
        Move("excite-approach", centre, 0.3, 2.0),
        Hold("excite-settle", 0.3),
        Trajectory("excite", seconds, ms),
    ]
