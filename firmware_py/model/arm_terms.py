"""The diagnosis' ``gravity`` candidate on an arm: joint k's row of the arm's gravity regressor.

Why: on multi-joint data the gravity current of joint k depends on every joint's angle, so the
single-link a·cos q + b·sin q cannot explain it once the other joints have been anywhere else.
With the arm's URDF, the selection puts joint k's row of the gravity regressor into the state
(``arm_gravity``: Y(q, 0, 0) of ``firmware_py.model.arm_regressor``, every joint's q);
``ArmGravity`` is the term over it, reduced to the combinations the data excites.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from firmware_py.model.terms import Group, Signature, State, Term

ARM_COLUMN = "arm_gravity"  # state column: joint k's row of the gravity regressor, (N, p)
DIRECTION_TOL = 1e-3  # singular values below this share of the largest are not excited


@dataclass
class ArmGravity(Term):
    """Joint k's gravity current on an arm: row k of the gravity regressor times the link
    parameters (over Kt·N, which the coefficients carry), with q every joint's angle (the
    state's ``arm_gravity``, filled in from multi-joint data). Its coefficients are the
    parameters along ``directions``: the combinations this joint's data excites, from an SVD
    of its rows (a base-parameter reduction on the data; one held pose excites two, a·cos +
    b·sin of the joint's own angle); the others do not show in its current.
    Commanding it is the arm controller's g(q), not a per-joint term (``value`` refuses)."""

    directions: tuple[tuple[float, ...], ...] = ()  # (r, p): each a unit vector in β space
    effect: ClassVar[str] = "gravity"
    group: ClassVar[Group] = Group.GRAVITY
    signature: ClassVar[Signature] = Signature("q")
    needs: ClassVar[tuple[str, ...]] = ("q", ARM_COLUMN)

    @classmethod
    def from_data(cls, columns: np.ndarray) -> ArmGravity:
        """The directions excited in ``columns`` (the rows in use of ``arm_gravity``)."""
        c = np.asarray(columns, float)
        if c.ndim != 2 or not np.any(c):
            raise ValueError("arm gravity: no excitation in the data")
        _, s, vt = np.linalg.svd(c, full_matrices=False)
        r = int(np.sum(s > DIRECTION_TOL * s[0]))
        return cls(directions=tuple(tuple(float(x) for x in v) for v in vt[:r]))

    @property
    def coef_names(self) -> tuple[str, ...]:
        return tuple(f"beta_dir{j + 1}" for j in range(len(self.directions)))

    def options(self) -> dict[str, Any]:
        return {"directions": self.directions}

    def regressors(self, s: State) -> np.ndarray:
        if ARM_COLUMN not in s:
            raise ValueError("arm gravity needs every joint's angle: diagnose with the arm given")
        return np.asarray(s[ARM_COLUMN], float) @ np.asarray(self.directions, float).T

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        raise NotImplementedError("an arm's gravity is commanded by the arm controller's g(q)")
