"""Position and velocity PI loops that run in the controller and produce a current command.

The drive runs only a current loop, so an experiment that needs a constant speed or a held pose
closes those loops here, on the encoder feedback: a position PI gives a velocity correction on
top of the trajectory's own velocity, and a velocity PI turns the velocity error into current
on top of any feed-forward. The integrators are clamped so a joint pressed against a limit does
not wind them up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Gains:
    """Cascade gains. Velocity loop in A per rad/s (and per rad), position loop in 1/s."""

    kp_vel: float = 8.0  # A / (rad/s): ~100 rad/s velocity bandwidth on a 0.08 A·s²/rad joint
    ki_vel: float = 160.0  # A / rad: integral corner at 20 rad/s
    kp_pos: float = 10.0  # (rad/s) / rad: well inside the velocity loop's bandwidth
    ki_pos: float = 2.0  # (rad/s) / (rad·s)
    i_int_max: float = 3.0  # A: the most the velocity integrator may hold
    v_int_max: float = 0.5  # rad/s: the most the position integrator may hold

    @classmethod
    def for_rate(cls, rate_hz: float, **overrides: float) -> Gains:
        """Defaults scaled for a loop slower than 1 kHz: each cycle of delay costs phase, so the
        velocity bandwidth is kept near rate/60 (at 250 Hz, half the 1 kHz gains)."""
        k = min(1.0, max(rate_hz, 50.0) / 500.0)
        g = cls()
        base = {
            "kp_vel": g.kp_vel * k,
            "ki_vel": g.ki_vel * k**1.5,
            "kp_pos": g.kp_pos * k,
            "ki_pos": g.ki_pos * k,
        }
        base.update(overrides)
        return cls(**base)

    def __post_init__(self) -> None:
        for name in ("kp_vel", "ki_vel", "kp_pos", "ki_pos", "i_int_max", "v_int_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"gain {name} must be finite and >= 0, got {v}")


@dataclass
class PI:
    """A discrete PI with a clamped integrator (anti-windup by clamping)."""

    kp: float
    ki: float
    limit: float
    integral: float = 0.0

    def step(self, error: float, dt: float) -> float:
        self.integral = min(max(self.integral + self.ki * error * dt, -self.limit), self.limit)
        return self.kp * error + self.integral

    def reset(self, integral: float = 0.0) -> None:
        self.integral = integral


class Cascade:
    """Position PI → velocity PI → current. ``step`` takes the reference (q_ref, v_ref), the
    measurement and a current feed-forward, and returns the current command [A]."""

    def __init__(self, gains: Gains) -> None:
        self.gains = gains
        self.pos = PI(gains.kp_pos, gains.ki_pos, gains.v_int_max)
        self.vel = PI(gains.kp_vel, gains.ki_vel, gains.i_int_max)

    def step(
        self,
        q_ref: float,
        v_ref: float,
        q: float,
        qd: float,
        dt: float,
        feedforward: float = 0.0,
        track_position: bool = True,
    ) -> float:
        """One cycle. With ``track_position`` False only the velocity loop acts (the position
        integrator is held), which is what a constant-speed segment wants."""
        v_cmd = v_ref + (self.pos.step(q_ref - q, dt) if track_position else 0.0)
        return feedforward + self.vel.step(v_cmd - qd, dt)

    def reset(self) -> None:
        self.pos.reset()
        self.vel.reset()
