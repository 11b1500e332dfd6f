"""Which samples a fit or a diagnosis uses, and which velocity: one module for every caller.

``fit``, ``diagnose``, ``compare`` and ``model add --data`` all select their rows here, so a model
is fitted, scored and compared on the same footing.

- **Rest.** A sample with |q̇| < ``rest_speed`` (0.005 rad/s, 0.3 °/s, by default) is at rest:
  static friction there takes any value up to breakaway, so no function of the state predicts
  the current. Such rows are left out of every fit and every score (they are counted and said).
  Above it the friction law is the sharp sign(q̇); nothing is smoothed.
- **Phases.** ``phases`` keeps the rows of named experiment phases (shell-style patterns), less
  ``phase_trim_s`` at both ends of each run, where the speed loop settles.
- **Velocity.** q̇ as the data reports it (``measured``), or re-estimated from q without the
  drive's lag (``from_q``). ``auto`` is decided by the caller on the richest model it will use
  (see ``firmware_py.diagnosis``), never on the base alone, so the choice cannot favour a
  candidate.

The state keeps *every* row of the joint, in time order, with a ``rows`` index of the selected
ones: friction with memory (pre-sliding) is integrated along the whole path of q, then sampled.

- **Arm.** Given the arm's regressor (``firmware_py.model.arm_regressor``) and data holding
  every joint of the arm at the same instants (joint numbers 1…n in the URDF's chain order),
  the state also carries the joint's row of the arm's rigid-body regressor, ``arm_inertia``
  and ``arm_gravity``, from every joint's q and the same velocity source.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from firmware_py.data.derivative import acceleration, velocity
from firmware_py.data.samples import DataError, Samples

if TYPE_CHECKING:
    from firmware_py.model.arm_regressor import ArmRegressor

REST_SPEED = 0.005  # rad/s: below ~0.3 °/s stick, breakaway and stick-slip, not sliding
PHASE_TRIM_S = 0.1  # s cut from both ends of each selected phase run
VELOCITY_SOURCES = ("auto", "measured", "from_q")
VELOCITY_WORDS = {
    "measured": "qd as measured",
    "from_q": "qd re-estimated from q (zero-phase, no drive lag)",
}


@dataclass
class Selection:
    """One joint's rows: the full state in time order, the measured current, and the rows in
    use (``state[k][rows]``, ``y[rows]``)."""

    joint: int
    state: dict[str, np.ndarray]  # t, q, qd, qdd and temp / i_cmd where present: every row
    y: np.ndarray  # measured current, every row [A]
    rows: np.ndarray  # indices of the rows in use
    velocity: str  # "measured" or "from_q"
    n_phase: int  # rows in the selected phases (all rows without phases)
    rest_speed: float
    notes: list[str] = field(default_factory=list)
    urdf: str = ""  # the arm description behind state["arm_inertia"], if any
    unit: str = "A"  # of y: "A", or "N·m" for data measured as torque

    @property
    def n(self) -> int:
        return len(self.rows)

    @property
    def n_rest(self) -> int:
        return self.n_phase - self.n


def pick_joint(samples: Samples, joint: int | None) -> int:
    nodes = [int(j) for j in np.unique(samples["joint"])]
    if joint is None:
        if len(nodes) != 1:
            raise DataError(
                f"{samples.source}: joints {nodes} in the data: choose one with --joint"
            )
        return nodes[0]
    if joint not in nodes:
        raise DataError(f"{samples.source}: no joint {joint} in the data (has {nodes})")
    return joint


def select(
    samples: Samples,
    joint: int | None = None,
    *,
    rest_speed: float = REST_SPEED,
    phases: Sequence[str] | None = None,
    velocity_source: str = "measured",
    phase_trim_s: float = PHASE_TRIM_S,
    arm: ArmRegressor | None = None,
) -> Selection:
    """The rows of ``joint`` in use, with q̇ from ``velocity_source`` ("measured" or
    "from_q") and q̈ estimated on the continuous record when the data has none; with ``arm``,
    the joint's row of the arm's regressor too."""
    if velocity_source not in ("measured", "from_q"):
        raise ValueError(f"velocity source {velocity_source!r}: choose measured or from_q")
    node = pick_joint(samples, joint)
    s = samples.joint(node)
    state = dict(s.state())
    if velocity_source == "from_q":
        state["qd"] = velocity(s["t"], s["q"])
    if not s.has("qdd"):  # a measured qdd is kept; otherwise from the velocity in use
        state["qdd"] = acceleration(s["t"], state["qd"])
    state["t"] = np.asarray(s["t"], float)
    if arm is not None:
        state["arm_inertia"], state["arm_gravity"] = arm_rows(samples, node, arm, velocity_source)
    y = np.asarray(s["i"], float)
    in_phase = np.ones(len(y), bool)
    if phases:
        if not s.has("phase"):
            raise DataError(f"{samples.source}: no phase column to select phases from")
        in_phase = trim_runs(s["t"], s["phase"], phase_mask(s["phase"], phases), phase_trim_s)
        if not in_phase.any():
            raise DataError(
                f"{samples.source}: no samples in phase(s) {', '.join(phases)} "
                f"(phases: {', '.join(sorted(set(s['phase'].tolist()))[:20])})"
            )
    keep = in_phase & (np.abs(state["qd"]) >= rest_speed)
    rows = np.flatnonzero(keep)
    sel = Selection(node, state, y, rows, velocity_source, int(in_phase.sum()), rest_speed)
    sel.urdf = str(arm.source) if arm is not None else ""
    sel.unit = samples.unit
    if sel.n_rest:
        sel.notes.append(
            f"{sel.n_rest} samples at rest (|qd| < {rest_speed:g} rad/s) left out: static "
            "friction there is indeterminate"
        )
    return sel


def arm_rows(
    samples: Samples, node: int, arm: ArmRegressor, velocity_source: str
) -> tuple[np.ndarray, np.ndarray]:
    """Joint ``node``'s row of the arm's regressor at its samples: (inertia part, gravity part).
    Every joint 1…n of the arm must be in the data, sampled at the same instants."""
    nodes = [int(j) for j in np.unique(samples["joint"])]
    want = list(range(1, arm.n + 1))
    if nodes != want:
        raise DataError(
            f"{samples.source}: {arm.path.name} has {arm.n} joints, so the data needs joints "
            f"{want} (joint k is the URDF's k-th moving joint); it has {nodes}"
        )
    t = samples.joint(node)["t"]
    q, qd, qdd = (np.empty((len(t), arm.n)) for _ in range(3))
    for j in want:
        s = samples.joint(j)
        if len(s) != len(t) or not np.allclose(s["t"], t, rtol=0.0, atol=1e-6):
            raise DataError(
                f"{samples.source}: joint {j} is not sampled at the instants of joint {node}: "
                "the arm's regressor needs every joint at the same times"
            )
        q[:, j - 1] = s["q"]
        qd[:, j - 1] = velocity(s["t"], s["q"]) if velocity_source == "from_q" else s["qd"]
        qdd[:, j - 1] = s["qdd"] if s.has("qdd") else acceleration(s["t"], qd[:, j - 1])
    return arm.rows(node - 1, q, qd, qdd)


def phase_mask(phase: np.ndarray, phases: Sequence[str]) -> np.ndarray:
    """Rows whose phase matches one of ``phases``, shell-style (``fnmatch``): ``slow-c*`` is a
    prefix, ``*-ccw`` and ``*-cw`` every constant-speed cruise of any plan."""
    names = phase.astype(str)
    keep = np.zeros(len(names), bool)
    for p in phases:
        if not any(c in p for c in "*?["):
            keep |= names == p
            continue
        hit = {u for u in np.unique(names).tolist() if fnmatch.fnmatchcase(u, p)}
        keep |= np.isin(names, list(hit))
    return keep


def trim_runs(t: np.ndarray, phase: np.ndarray, keep: np.ndarray, trim_s: float) -> np.ndarray:
    """``keep`` less the first and last ``trim_s`` of every run of one phase. Why: a
    constant-speed cruise begins with the speed loop settling from the ramp, and a zero-phase
    derivative smears the ramps' acceleration into its ends; trimmed, a cruise carries no
    inertia current, so friction is identified without an inertia term (seed 000 Fig. 8)."""
    if trim_s <= 0 or not keep.any():
        return keep
    t = np.asarray(t, float)
    change = np.flatnonzero((phase[1:] != phase[:-1]) | (keep[1:] != keep[:-1])) + 1
    starts = np.r_[0, change]
    stops = np.r_[change, len(t)]
    out = keep.copy()
    for a, b in zip(starts, stops, strict=True):
        if keep[a]:
            seg = t[a:b]
            out[a:b] = (seg - seg[0] >= trim_s) & (seg[-1] - seg >= trim_s)
    return out
