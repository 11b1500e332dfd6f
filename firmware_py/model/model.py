"""A joint's compensation model: a list of terms, and how the controller modes combine them.

I_cmd = static + I_g(q) + ξ·I_f(q, q̇, T) + I_bemf(q̇)   (seed 000 eq. 21, seed 001 eq. 16)
Gravity-dependent friction terms see the model's own gravity current ``ig``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from firmware_py.model.terms import Group, Term, make_term, term_from_dict


class Mode(StrEnum):
    OFF = "off"  # no current at all
    GRAVITY = "gravity"  # gravity (and static terms) only
    LFZG = "lfzg"  # Low-Friction Zero-Gravity: g + ξ·τf, 0 < ξ < 1 (seed 001 eq. 16)
    ZFZG = "zfzg"  # Zero-Friction Zero-Gravity: g + τf (seed 001 eq. 17)


def friction_scale(mode: Mode, xi: float) -> float:
    """ξ for the mode: how much of the friction compensation is applied."""
    if mode is Mode.LFZG:
        if not 0.0 < xi < 1.0:
            raise ValueError(f"lfzg needs 0 < xi < 1, got {xi}")
        return xi
    return 1.0 if mode is Mode.ZFZG else 0.0


@dataclass
class JointModel:
    """The terms of one joint. ``predict`` explains measured current (all groups); ``command``
    is what the loop sends (inertia never, friction scaled by ξ)."""

    terms: list[Term] = field(default_factory=list)
    _plan_key: tuple[int, ...] | None = field(default=None, init=False, repr=False, compare=False)
    _plan: tuple[tuple[Term, ...], ...] = field(default=(), init=False, repr=False, compare=False)

    @classmethod
    def from_effects(cls, effects: Iterable[str]) -> JointModel:
        return cls([make_term(e) for e in effects])

    @property
    def effects(self) -> list[str]:
        return [t.effect for t in self.terms]

    def term(self, effect: str) -> Term | None:
        return next((t for t in self.terms if t.effect == effect), None)

    @property
    def urdf(self) -> str:
        """The arm description the model's rigid-body terms were fitted for ("" if none)."""
        return next((str(getattr(t, "urdf", "")) for t in self.terms if getattr(t, "urdf", "")), "")

    def copy(self) -> JointModel:
        return JointModel([t.copy() for t in self.terms])

    # --- vectorised (fit, diagnosis) ----------------------------------------------------
    def gravity_current(
        self, q: np.ndarray, state: Mapping[str, np.ndarray] | None = None
    ) -> np.ndarray:
        """The gravity terms' current at q; ``state`` for a term that needs more than q (an
        arm's gravity needs every joint's angle)."""
        q = np.asarray(q, float)
        out = np.zeros_like(q)
        for t in self.terms:
            if t.group is Group.GRAVITY:
                out += t.predict({"q": q} if state is None else state)
        return out

    def with_ig(self, s: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The state with ``ig`` (this model's gravity current) filled in. A model with no
        gravity term of its own keeps an ``ig`` the data brings (seed 000's eq. 19 is fitted
        against the measured gravity current)."""
        d = dict(s)
        if "ig" in d and not any(t.group is Group.GRAVITY for t in self.terms):
            return d
        d["ig"] = self.gravity_current(d["q"], d)
        return d

    def regressor_matrix(self, s: Mapping[str, np.ndarray]) -> tuple[np.ndarray, list[slice]]:
        """All terms' regressors side by side, and each term's column slice."""
        s = self.with_ig(s) if "ig" not in s else s
        blocks, slices, col = [], [], 0
        for t in self.terms:
            r = t.regressors(s)
            blocks.append(r)
            slices.append(slice(col, col + r.shape[1]))
            col += r.shape[1]
        n = len(s["q"])
        return (np.hstack(blocks) if blocks else np.zeros((n, 0))), slices

    def predict(self, s: Mapping[str, np.ndarray]) -> np.ndarray:
        s = self.with_ig(s)
        out = np.zeros(len(s["q"]))
        for t in self.terms:
            out += t.predict(s)
        return out

    # --- scalar (the control loop) ------------------------------------------------------
    def _groups(self) -> tuple[tuple[Term, ...], ...]:
        """Terms split by group, cached until the term list changes (the loop's hot path)."""
        key = tuple(map(id, self.terms))
        if self._plan_key != key:
            by = {g: tuple(t for t in self.terms if t.group is g) for g in Group}
            self._plan = (
                by[Group.GRAVITY],
                by[Group.STATIC],
                by[Group.FRICTION],
                by[Group.ELECTRICAL],
            )
            self._plan_key = key
        return self._plan

    def command(
        self, q: float, qd: float, temp: float, mode: Mode, xi: float = 1.0, shaping: float = 1.0
    ) -> float:
        """Compensation current [A] for one joint, one cycle. ``shaping`` (0..1) multiplies the
        friction current: the controller's anti-chatter weight near q̇ = 0 (the model itself is
        the physical law, a sharp sign)."""
        if mode is Mode.OFF:
            return 0.0
        gravity, static, friction, electrical = self._groups()
        ig = 0.0
        for t in gravity:
            ig += t.value(q, qd, temp, 0.0)
        total = ig
        for t in static:
            total += t.value(q, qd, temp, ig)
        scale = friction_scale(mode, xi) * shaping
        if scale:
            f = 0.0
            for t in friction:
                f += t.value(q, qd, temp, ig)
            total += scale * f
            for t in electrical:
                total += t.value(q, qd, temp, ig)
        return total

    # --- serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"terms": [t.to_dict() for t in self.terms]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> JointModel:
        return cls([term_from_dict(t) for t in d.get("terms", [])])
