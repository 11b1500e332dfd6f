"""The five procedures by name: how to build each one's plan and how to analyse its data.

One table for the command line and the tests, so both run exactly the same experiment.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from firmware_py.data import Samples
from firmware_py.identification import plans
from firmware_py.identification.analysis import (
    analyse_angle_sweep,
    analyse_oscillate,
    analyse_speed_sweep,
)
from firmware_py.identification.results import ProcedureResult, format_table
from firmware_py.identification.segments import Segment
from firmware_py.identification.source import Range
from firmware_py.identification.torque_analysis import analyse_torque_steps
from firmware_py.model import JointModel

PROCEDURES = ("oscillate", "speed-sweep", "angle-sweep", "torque-steps", "excite")
DEG = math.pi / 180


@dataclass
class Options:
    """Every procedure's settings, with the papers' defaults (angles in rad, speeds rad/s)."""

    poses: Sequence[float] | None = None  # oscillate: default 6 poses across the range
    swing: plans.Swing = field(default_factory=plans.Swing)
    angle_from: float = 0.0  # angle-sweep (Table 1): 0° to 90° every 4.5°
    angle_to: float = 90 * DEG
    angle_step: float = 4.5 * DEG
    speeds: Sequence[float] = tuple(v * plans.RPM for v in range(1, 42, 4))  # 1…41 r/min
    sweep_pose: float | None = None  # speed-sweep: default the middle of the range
    speed_unit: float = 20 * plans.RPM  # eq. 18's x = v / speed_unit
    sweep_accel: float = 20.0
    currents: Sequence[float] = tuple(float(c) for c in np.linspace(-1.0, 1.0, 14))
    push_seconds: float = 3.0
    excite_seconds: float = 30.0
    excite_max_speed: float = 1.5
    seed: int = 0


@dataclass
class Procedure:
    name: str
    segments: list[Segment]
    analyse: Callable[[Samples], ProcedureResult]
    max_speed: float  # rad/s the plan can reach (for the loop's velocity limit)


def build(
    name: str, r: Range, opt: Options | None = None, gravity: JointModel | None = None
) -> Procedure:
    """The plan and the analysis of procedure ``name`` on a joint with range ``r``."""
    o = opt or Options()
    if name == "oscillate":
        poses = o.poses or list(np.linspace(r.lo + o.swing.amplitude, r.hi - o.swing.amplitude, 6))
        return Procedure(name, plans.oscillate(poses, r, o.swing), analyse_oscillate, 0.5)
    if name == "angle-sweep":
        segs = plans.angle_sweep(o.angle_from, o.angle_to, o.angle_step, r, o.swing)
        return Procedure(name, segs, analyse_angle_sweep, 0.5)
    if name == "speed-sweep":
        pose = 0.5 * (r.lo + r.hi) if o.sweep_pose is None else o.sweep_pose
        segs = plans.speed_sweep(o.speeds, pose, r, accel=o.sweep_accel)
        return Procedure(
            name, segs, lambda s: analyse_speed_sweep(s, o.speed_unit), max(o.speeds) * 1.25
        )
    if name == "torque-steps":
        segs = plans.torque_steps(o.currents, r, seconds=o.push_seconds)
        return Procedure(name, segs, lambda s: analyse_torque_steps(s, gravity), 4.0)
    if name == "excite":
        segs = plans.excite(r, seconds=o.excite_seconds, max_speed=o.excite_max_speed, seed=o.seed)
        return Procedure(name, segs, analyse_excite, o.excite_max_speed * 1.5)
    raise ValueError(f"unknown procedure {name!r}; known: {', '.join(PROCEDURES)}")


def analyse_excite(s: Samples) -> ProcedureResult:
    """What the excitation covered: the ranges a fit or the diagnosis can rely on."""
    m = s["phase"] == "excite" if s.has("phase") else np.ones(len(s), bool)
    if not m.any():
        raise ValueError("excite: no 'excite' phase in the data")
    q, qd, i = s["q"][m], s["qd"][m], s["i"][m]
    rows = [
        ["q [°]", float(np.min(q) / DEG), float(np.max(q) / DEG)],
        ["q̇ [°/s]", float(np.min(qd) / DEG), float(np.max(qd) / DEG)],
        ["i [A]", float(np.min(i)), float(np.max(i))],
    ]
    res = ProcedureResult("excite", tables=[format_table(["signal", "min", "max"], rows)])
    res.extra = {
        "samples": int(m.sum()),
        "q_range_rad": [float(np.min(q)), float(np.max(q))],
        "qd_range_rad_s": [float(np.min(qd)), float(np.max(qd))],
    }
    res.notes.append(
        "general-purpose data: fit it with `firmware-py fit` or check a model with "
        "`firmware-py diagnose`"
    )
    return res
