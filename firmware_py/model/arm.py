"""Rigid-body terms of a serial arm: gravity g(q) and inverse dynamics M(q)q̈ + C(q,q̇)q̇ + g(q),
with a payload at the tool that can change at run time.

Two implementations of one interface. ``ChainDynamics`` is our own recursive Newton–Euler over
the chain ``urdf.load_chain`` reads (numpy, the reference for ``firmware-py gravity``);
``PinocchioDynamics`` calls Pinocchio (``pin``), which the benchmark shows is faster in the
daemon's cycle. The tests hold them to 1e-9 N·m of each other. ``make_dynamics`` picks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from firmware_py.model.urdf import Body, Chain, axis_rotation, load_chain

GRAVITY_M_S2 = 9.81  # downwards along the base frame's −z (Pinocchio's default too)


class ArmDynamics(Protocol):
    """What the daemon needs from an arm model (N·m, per joint in chain order)."""

    n: int

    def gravity(self, q: Sequence[float]) -> np.ndarray: ...

    def rnea(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]) -> np.ndarray: ...

    def set_payload(self, mass_kg: float, com_m: Sequence[float]) -> None: ...

    def mass_diagonal(self, q: Sequence[float]) -> np.ndarray: ...

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray: ...


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (numpy's cross is general and ~10x slower on 3 elements)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


class ChainDynamics:
    """Our own recursive Newton–Euler over the URDF chain (body frames, gravity as a base
    acceleration). The payload is a point mass at ``com`` in the tip link's frame."""

    def __init__(self, chain: Chain, gravity_m_s2: float = GRAVITY_M_S2) -> None:
        self.chain = chain
        self.n = chain.n
        self.g = float(gravity_m_s2)
        self._base = [Body(b.mass, b.com.copy(), b.inertia.copy()) for b in chain.bodies]
        self.payload_kg = 0.0
        self.payload_com = np.zeros(3)
        self._bodies = self._base
        self._axes = [j.axis for j in chain.joints]
        self._R0 = [j.R0 for j in chain.joints]
        self._p0 = [j.p0 for j in chain.joints]

    def set_payload(self, mass_kg: float, com_m: Sequence[float]) -> None:
        m = float(mass_kg)
        c = np.asarray(com_m, float)
        if not (math.isfinite(m) and m >= 0.0) or c.shape != (3,) or not np.isfinite(c).all():
            raise ValueError(f"payload: mass {mass_kg} kg at {list(com_m)} m is not valid")
        self.payload_kg, self.payload_com = m, c
        bodies = [Body(b.mass, b.com.copy(), b.inertia.copy()) for b in self._base]
        if m > 0.0:
            ch = self.chain
            bodies[-1].add(Body(m, c, np.zeros((3, 3))), ch.tip_R, ch.tip_p)
        self._bodies = bodies

    def rnea(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]) -> np.ndarray:
        n = self.n
        if not len(q) == len(qd) == len(qdd) == n:
            raise ValueError(f"expected {n} joint values, got {len(q)}, {len(qd)}, {len(qdd)}")
        Rs: list[np.ndarray] = []
        w = np.zeros(3)
        dw = np.zeros(3)
        a = np.array([0.0, 0.0, self.g])  # the base accelerates up: gravity on every body
        F: list[np.ndarray] = []
        N: list[np.ndarray] = []
        for i in range(n):
            R = self._R0[i] @ axis_rotation(self._axes[i], float(q[i]))
            Rt = R.T
            p = self._p0[i]
            z = self._axes[i]
            a = Rt @ (a + _cross(dw, p) + _cross(w, _cross(w, p)))
            w_in = Rt @ w
            dw = Rt @ dw + _cross(w_in, z * qd[i]) + z * qdd[i]
            w = w_in + z * qd[i]
            b = self._bodies[i]
            ac = a + _cross(dw, b.com) + _cross(w, _cross(w, b.com))
            F.append(b.mass * ac)
            Iw = b.inertia @ w
            N.append(b.inertia @ dw + _cross(w, Iw))
            Rs.append(R)
        tau = np.zeros(n)
        f = np.zeros(3)
        m = np.zeros(3)
        for i in range(n - 1, -1, -1):
            b = self._bodies[i]
            if i + 1 < n:
                fc = Rs[i + 1] @ f
                m = N[i] + Rs[i + 1] @ m + _cross(b.com, F[i]) + _cross(self._p0[i + 1], fc)
                f = F[i] + fc
            else:
                m = N[i] + _cross(b.com, F[i])
                f = F[i]
            tau[i] = float(self._axes[i] @ m)
        return tau

    def gravity(self, q: Sequence[float]) -> np.ndarray:
        z = [0.0] * self.n
        return self.rnea(q, z, z)

    def mass_diagonal(self, q: Sequence[float]) -> np.ndarray:
        """M(q)_kk: the inertia each joint sees, from rnea with unit accelerations."""
        z = [0.0] * self.n
        g = self.rnea(q, z, z)
        out = np.empty(self.n)
        for k in range(self.n):
            e = [0.0] * self.n
            e[k] = 1.0
            out[k] = self.rnea(q, z, e)[k] - g[k]
        return out

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray:
        """M(q), column by column from rnea with unit accelerations."""
        z = [0.0] * self.n
        g = self.rnea(q, z, z)
        return np.stack([self.rnea(q, z, np.eye(self.n)[k]) - g for k in range(self.n)], axis=1)


class PinocchioDynamics:
    """The same interface through Pinocchio's C++ (``pin``): computeGeneralizedGravity and rnea.
    The payload is added to the inertia of the joint that carries the tip link."""

    def __init__(self, urdf: str | Path, gravity_m_s2: float = GRAVITY_M_S2) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = pin.buildModelFromUrdf(str(_urdf_path(urdf)))
        self.model.gravity.linear = np.array([0.0, 0.0, -float(gravity_m_s2)])
        self.data = self.model.createData()
        self.n = self.model.nv
        self._base = [pin.Inertia(x) for x in self.model.inertias]
        self._joint = self.model.nv  # the tip's joint: the last in a serial chain
        chain = load_chain(urdf)
        fid = self.model.getFrameId(chain.tip_link)
        frame = self.model.frames[fid]
        self._joint = frame.parentJoint
        self._tip = frame.placement
        self.payload_kg = 0.0
        self.payload_com = np.zeros(3)
        self._unbounded = None if self.model.nq == self.model.nv else True

    def set_payload(self, mass_kg: float, com_m: Sequence[float]) -> None:
        pin = self._pin
        m = float(mass_kg)
        c = np.asarray(com_m, float)
        if not (math.isfinite(m) and m >= 0.0) or c.shape != (3,) or not np.isfinite(c).all():
            raise ValueError(f"payload: mass {mass_kg} kg at {list(com_m)} m is not valid")
        self.payload_kg, self.payload_com = m, c
        k = self._joint
        base = pin.Inertia(self._base[k])
        if m > 0.0:
            point = pin.Inertia(m, self._tip.act(c), np.zeros((3, 3)))
            base = base + point
        self.model.inertias[k] = base

    def gravity(self, q: Sequence[float]) -> np.ndarray:
        return self._pin.computeGeneralizedGravity(self.model, self.data, self._config(q))

    def rnea(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]) -> np.ndarray:
        return self._pin.rnea(
            self.model,
            self.data,
            self._config(q),
            np.asarray(qd, float),
            np.asarray(qdd, float),
        )

    def mass_diagonal(self, q: Sequence[float]) -> np.ndarray:
        return np.diag(self._pin.crba(self.model, self.data, self._config(q))).copy()

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray:
        """M(q) (crba fills its upper triangle)."""
        m = np.triu(self._pin.crba(self.model, self.data, self._config(q)))
        return m + np.triu(m, 1).T

    def _config(self, q: Sequence[float]) -> np.ndarray:
        qa = np.asarray(q, float)
        return qa if self._unbounded is None else pin_configuration(self.model, qa)


def pin_configuration(model: object, q: np.ndarray) -> np.ndarray:
    """Pinocchio's configuration vector for joint angles: a continuous joint is (cos q, sin q)."""
    out = []
    for k, jm in enumerate(model.joints[1:]):  # type: ignore[attr-defined]
        if jm.nq == 2:
            out += [math.cos(q[k]), math.sin(q[k])]
        else:
            out.append(q[k])
    return np.array(out)


def _urdf_path(urdf: str | Path) -> Path:
    from firmware_py.model.urdf import ROBOT_DIR

    p = Path(urdf)
    if not p.exists() and p.suffix == "" and (ROBOT_DIR / f"{p}.urdf").exists():
        return ROBOT_DIR / f"{p}.urdf"
    return p


def pinocchio_available() -> bool:
    try:
        import pinocchio  # noqa: F401
    except ImportError:
        return False
    return True


def make_dynamics(urdf: str | Path, backend: str = "auto") -> ArmDynamics:
    """``own`` (ours), ``pinocchio``, or ``auto``: Pinocchio when installed (faster, see bench)."""
    if backend == "auto":
        backend = "pinocchio" if pinocchio_available() else "own"
    if backend == "own":
        return ChainDynamics(load_chain(urdf))
    if backend == "pinocchio":
        return PinocchioDynamics(urdf)
    raise ValueError(f"dynamics backend {backend!r}: use own, pinocchio or auto")
