"""The arm's rigid-body dynamics as a regressor, linear in the links' inertial parameters.

τ = Y(q, q̇, q̈)·π with π the ten standard parameters of every link (m, m·c, the inertia at the
joint frame). A joint's measured torque is one row of Y times π: on multi-joint data this is
what the diagnosis fits where a single link has ``gravity`` and ``inertia`` alone, so the
coupling of the other joints (their poses, accelerations, Coriolis and centrifugal terms) is
expressed rather than left as "structure". The row is split in two parts,

- gravity: Y(q, 0, 0), the weight of every link above the joint;
- inertia: Y(q, q̇, q̈) − Y(q, 0, 0), inertia, Coriolis and centrifugal terms,

so each vocabulary effect keeps its meaning. Many columns of a row are zero or combinations of
others on a given data set; ``base_columns`` keeps an identifiable subset (QR with column
pivoting), the usual base-parameter reduction, done on the data in use.
Pinocchio (``pin``, the field's standard rigid-body library) computes Y.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

PARAMETERS = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")  # Pinocchio order
RANK_TOLERANCE = 1e-3  # of the largest pivot (unit columns): less excited is not identifiable


class ArmRegressor:
    """Rows of the joint-torque regressor of a serial arm described by a URDF."""

    def __init__(self, urdf: str | Path) -> None:
        try:
            import pinocchio as pin
        except ImportError as e:  # pragma: no cover - pin is in the dev and arm extras
            raise RuntimeError(
                "the arm's regressor needs Pinocchio: pip install 'firmware-py[arm]'"
            ) from e
        from firmware_py.model.arm import _urdf_path, pin_configuration

        self._pin = pin
        self._config = pin_configuration
        self.source = str(urdf)  # as given: what a model file records
        self.path = _urdf_path(urdf)
        if not self.path.is_file():
            raise FileNotFoundError(f"{urdf}: no such URDF")
        self.model = pin.buildModelFromUrdf(str(self.path))
        self.data = self.model.createData()
        self.n = int(self.model.nv)
        self.joint_names = [str(self.model.names[k]) for k in range(1, self.model.njoints)]
        self.column_names = [
            f"{name}.{p}" for name in self.joint_names for p in PARAMETERS
        ]  # each joint's moving link, in Pinocchio's order

    def rows(
        self, joint_index: int, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(inertia part, gravity part) of row ``joint_index`` over samples: two (n, 10·dof)
        arrays from (n, dof) arrays of every joint's q, q̇, q̈ [rad, rad/s, rad/s²]."""
        pin, m, d = self._pin, self.model, self.data
        if q.ndim != 2 or q.shape[1] != self.n:
            raise ValueError(f"{self.path.name}: {self.n} joints, data has {q.shape[1:]}")
        zero = np.zeros(self.n)
        dyn = np.empty((len(q), 10 * self.n))
        grav = np.empty_like(dyn)
        unbounded = m.nq != m.nv
        for k in range(len(q)):
            qk = self._config(m, q[k]) if unbounded else q[k]
            full = pin.computeJointTorqueRegressor(m, d, qk, qd[k], qdd[k])[joint_index]
            grav[k] = pin.computeJointTorqueRegressor(m, d, qk, zero, zero)[joint_index]
            dyn[k] = full - grav[k]
        return dyn, grav


def base_columns(x: np.ndarray, first: np.ndarray | None = None) -> list[int]:
    """Indices of an identifiable subset of the columns of ``x`` (QR with column pivoting,
    columns scaled to unit norm first). With ``first`` (a column always kept, e.g. the
    joint's own q̈ for the rotor inertia), columns that it already spans are dropped too."""
    import scipy.linalg as sl

    cols = np.asarray(x, float)
    if first is not None:
        cols = np.column_stack([np.asarray(first, float), cols])
    norms = np.linalg.norm(cols, axis=0)
    live = np.flatnonzero(norms > 1e-12 * max(float(norms.max(initial=0.0)), 1e-300))
    if first is not None and 0 not in live:
        live = np.r_[0, live]
    scaled = cols[:, live] / np.where(norms[live] > 0, norms[live], 1.0)
    if first is not None:  # keep the forced column first: project it out of the others
        f = scaled[:, :1]
        rest = scaled[:, 1:] - f @ (f.T @ scaled[:, 1:])
        _, r, piv = sl.qr(rest, mode="economic", pivoting=True)
        offset, idx = 1, live[1:]
    else:
        _, r, piv = sl.qr(scaled, mode="economic", pivoting=True)
        offset, idx = 0, live
    diag = np.abs(np.diag(r))
    if diag.size == 0 or diag[0] <= 0:
        return []
    rank = int(np.sum(diag > RANK_TOLERANCE * diag[0]))
    return sorted(int(idx[p]) - offset for p in piv[:rank])
