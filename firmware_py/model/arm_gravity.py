"""The gravity of a serial arm as a linear regressor: g(q) = Y(q)·π, and its base parameters.

Why: g(q) is linear in each body's mass m_i and first moment m_i·c_i (the potential energy is
U = g0·Σ (m_i·p_i + R_i·m_i·c_i)_z), so a fit of measured currents against Y(q) identifies the
link masses' moments and the payload from data. Not every column is independent (a body's mass
acts as a first moment of the body before it; joint 1 about the vertical carries no gravity),
so the regressor is reduced to the **base parameters** β = π_b + K·π_d, the combinations the
data can determine: ``BaseGravity`` selects them by QR of Y stacked over random poses, in an
order that prefers first moments (see docs/arm-identification.md).

Parameters per body i (the chain's bodies, fixed children merged), in its joint frame:
``mx, my, mz`` [kg·m] then ``m`` [kg]. The payload is a point mass on the last body.
Kinematics is our own (the URDF chain of ``urdf.load_chain``); the tests compare
Y(q)·π with our Newton–Euler and with Pinocchio.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware_py.model.arm import GRAVITY_M_S2
from firmware_py.model.urdf import Chain

PARAMS_PER_BODY = ("mx", "my", "mz", "m")
RANK_TOL = 1e-8  # relative |R_jj| below which a column depends on the ones before it
ZERO_TOL = 1e-9  # |K| entries below this are exact zeros (round-off of the QR)
N_POSES = 400  # random poses the column selection is made on


def _rotations(axes: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rodrigues for a batch: (N, 3, 3) rotations by q (N,) about the unit ``axes`` (3,)."""
    x, y, z = axes
    c, s = np.cos(q), np.sin(q)
    C = 1.0 - c
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = c + x * x * C
    R[:, 0, 1] = x * y * C - z * s
    R[:, 0, 2] = x * z * C + y * s
    R[:, 1, 0] = y * x * C + z * s
    R[:, 1, 1] = c + y * y * C
    R[:, 1, 2] = y * z * C - x * s
    R[:, 2, 0] = z * x * C - y * s
    R[:, 2, 1] = z * y * C + x * s
    R[:, 2, 2] = c + z * z * C
    return R


class GravityRegressor:
    """Y(q) of a chain: ``matrix(q)`` is (N, n, 4n) for N poses (rows: joints, columns:
    ``names``), so that g(q) = Y(q) @ π with π = ``standard(payload)``."""

    def __init__(self, chain: Chain, gravity_m_s2: float = GRAVITY_M_S2) -> None:
        self.chain = chain
        self.n = chain.n
        self.g = float(gravity_m_s2)
        self.bodies = [j.child for j in chain.joints]
        self.names = [f"{p}.{b}" for b in self.bodies for p in PARAMS_PER_BODY]

    def standard(
        self, payload_kg: float = 0.0, payload_com_m: Sequence[float] = (0.0, 0.0, 0.0)
    ) -> np.ndarray:
        """π of the chain's bodies with a point payload at ``payload_com_m`` in the tool frame."""
        pi = np.zeros(4 * self.n)
        for i, b in enumerate(self.chain.bodies):
            pi[4 * i : 4 * i + 3] = b.mass * b.com
            pi[4 * i + 3] = b.mass
        m = float(payload_kg)
        if m:
            ch = self.chain
            c = ch.tip_p + ch.tip_R @ np.asarray(payload_com_m, float)
            pi[4 * (self.n - 1) : 4 * self.n - 1] += m * c
            pi[4 * self.n - 1] += m
        return pi

    def matrix(self, q: np.ndarray) -> np.ndarray:
        """(N, n, 4n) for q of shape (N, n) (or (n,): then (1, n, 4n))."""
        Q = np.atleast_2d(np.asarray(q, float))
        N, n = Q.shape
        if n != self.n:
            raise ValueError(f"expected {self.n} joint angles per pose, got {n}")
        R = np.broadcast_to(np.eye(3), (N, 3, 3)).copy()
        p = np.zeros((N, 3))
        Rs, ps, zs = [], [], []
        for i, j in enumerate(self.chain.joints):
            p = p + R @ j.p0
            Rj = R @ j.R0
            zs.append(Rj @ j.axis)  # the axis in the world, before its own rotation
            R = Rj @ _rotations(j.axis, Q[:, i])
            Rs.append(R)
            ps.append(p)
        Y = np.zeros((N, n, 4 * n))
        for k in range(n):
            zx, zy = zs[k][:, 0], zs[k][:, 1]
            for i in range(k, n):
                d = ps[i] - ps[k]
                col = 4 * i
                # (z_k × R_i e_a)_z for the first moments, (z_k × (p_i − p_k))_z for the mass
                Y[:, k, col : col + 3] = zx[:, None] * Rs[i][:, 1, :] - zy[:, None] * Rs[i][:, 0, :]
                Y[:, k, col + 3] = zx * d[:, 1] - zy * d[:, 0]
        return Y * self.g

    def gravity(self, q: np.ndarray, pi: np.ndarray) -> np.ndarray:
        """g(q) [N·m], (N, n)."""
        return self.matrix(q) @ pi


@dataclass
class BaseGravity:
    """The base parameters of a chain's gravity: columns ``base`` of Y are independent,
    the others (``dependent``) are ``Y_d = Y_b @ K``, so Y @ π = Y_b @ (π_b + K @ π_d)."""

    regressor: GravityRegressor
    base: np.ndarray  # column indices into Y (the standard parameters kept)
    dependent: np.ndarray
    K: np.ndarray  # (len(base), len(dependent))

    @classmethod
    def of(cls, chain: Chain, seed: int = 0, poses: int = N_POSES) -> BaseGravity:
        """Select the base columns by QR of Y over random poses (within the joints' limits,
        else ±π), taking the columns in the order first moments of every body, then masses."""
        reg = GravityRegressor(chain)
        rng = np.random.default_rng(seed)
        lo = np.array([max(j.lower, -math.pi) for j in chain.joints])
        hi = np.array([min(j.upper, math.pi) for j in chain.joints])
        W = reg.matrix(rng.uniform(lo, hi, (poses, chain.n))).reshape(-1, 4 * chain.n)
        n = chain.n
        order = [4 * i + a for i in range(n) for a in range(3)] + [4 * i + 3 for i in range(n)]
        Wo = W[:, order]
        scale = np.linalg.norm(Wo, axis=0)
        top = float(scale.max())
        _, Rm = np.linalg.qr(Wo / np.where(scale > 0, scale, 1.0))
        diag = np.abs(np.diag(Rm))
        keep = (diag > RANK_TOL) & (scale > RANK_TOL * top)
        base = np.array([order[j] for j in range(len(order)) if keep[j]], int)
        dep = np.array([order[j] for j in range(len(order)) if not keep[j]], int)
        K = np.linalg.lstsq(W[:, base], W[:, dep], rcond=None)[0] if len(dep) else np.zeros((0, 0))
        K[np.abs(K) < ZERO_TOL] = 0.0
        return cls(reg, base, dep, K)

    @property
    def names(self) -> list[str]:
        """Each base parameter as the standard parameter it is named after."""
        return [self.regressor.names[c] for c in self.base]

    def expressions(self) -> list[str]:
        """Each base parameter written out: ``mx.link2 + 0.42·m.link3 + …``."""
        out = []
        for r, c in enumerate(self.base):
            parts = [self.regressor.names[c]]
            for d, v in zip(self.dependent, self.K[r], strict=True):
                if v:
                    parts.append(f"{v:+.6g}·{self.regressor.names[d]}")
            out.append(" ".join(parts))
        return out

    def of_standard(self, pi: np.ndarray) -> np.ndarray:
        """β = π_b + K·π_d."""
        return pi[self.base] + self.K @ pi[self.dependent]

    def matrix(self, q: np.ndarray) -> np.ndarray:
        """(N, n, p) base regressor Y_b(q)."""
        return self.regressor.matrix(q)[:, :, self.base]

    def standard_from(self, beta: np.ndarray, prior: np.ndarray) -> np.ndarray:
        """A standard π with base parameters ``beta``: the dependent ones kept from ``prior``
        (what the URDF says), the base ones solved, π_b = β − K·π_d."""
        pi = np.asarray(prior, float).copy()
        pi[self.base] = np.asarray(beta, float) - self.K @ pi[self.dependent]
        return pi
