"""The compensation model the experiments identified, as model terms the daemon runs.

- oscillate → ``Gravity`` (Ic, q0);
- torque-steps (eq. 20 per direction) → ``Coulomb(directional)`` (β1, β2) and the two viscous
  slopes α1, α2 as a three-point table over q̇ (piecewise linear, exact for a slope per
  direction), or, with ``symmetric``, eq. 22 + τ_fg (eq. 23) as ``Coulomb``, ``Viscous`` and
  ``AgainstGravity``;
- speed-sweep → eq. 18 as ``SpeedPolynomial(powers=(0, 1, 2, 3))``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from firmware_py.identification.results import ProcedureResult
from firmware_py.model import (
    AgainstGravity,
    Coulomb,
    CoulombGravityPoly,
    Gravity,
    JointModel,
    LookupTable,
    ModelFile,
    SpeedPolynomial,
    Term,
    Viscous,
)

TABLE_SPEED = 80.0  # rad/s: the table's end points (the DBC's velocity range)


def gravity_terms(osc: ProcedureResult) -> list[Term]:
    p = osc.fit("gravity").params
    return [Gravity(coefs=np.array([p["cos_A"][0], p["sin_A"][0]]))]


def friction_terms(steps: ProcedureResult, symmetric: bool = False) -> list[Term]:
    if symmetric:
        p = steps.fit("eq22_23").params
        return [
            Coulomb(coefs=np.array([p["beta_A"][0]])),
            Viscous(coefs=np.array([p["alpha_A_per_rad_s"][0]])),
            AgainstGravity(
                coefs=np.array(
                    [p["fg_cv_A_per_rad_s"][0], p["fg_cq_A_per_rad"][0], p["fg_c0_A"][0]]
                )
            ),
        ]
    pos, neg = steps.fit("eq20_pos").params, steps.fit("eq20_neg").params
    vm = TABLE_SPEED
    return [
        Coulomb(directional=True, coefs=np.array([pos["beta_A"][0], neg["beta_A"][0]])),
        LookupTable(
            axis="qd",
            breakpoints=(-vm, 0.0, vm),
            coefs=np.array(
                [-vm * neg["alpha_A_per_rad_s"][0], 0.0, vm * pos["alpha_A_per_rad_s"][0]]
            ),
        ),
    ]


def speed_curve_terms(sweep: ProcedureResult) -> list[Term]:
    p = sweep.fit("eq18").params
    return [
        SpeedPolynomial(
            powers=(0, 1, 2, 3),
            v_scale=float(sweep.extra["v_scale_rad_s"]),
            coefs=np.array([p["p4_A"][0], p["p3_A"][0], p["p2_A"][0], p["p1_A"][0]]),
        )
    ]


def identified_model(
    osc: ProcedureResult, steps: ProcedureResult | None = None, symmetric: bool = False
) -> JointModel:
    """Gravity from oscillate, friction from torque-steps (per direction, or eqs. 22–23)."""
    terms = gravity_terms(osc)
    if steps is not None:
        terms += friction_terms(steps, symmetric)
    return JointModel(terms)


def terms_from(res: ProcedureResult) -> list[Term]:
    """The model terms one procedure's result gives (none for excite)."""
    if res.procedure == "oscillate":
        return gravity_terms(res)
    if res.procedure == "torque-steps":
        return friction_terms(res)
    if res.procedure == "speed-sweep":
        return speed_curve_terms(res)
    if res.procedure == "angle-sweep":
        p = res.fit("eq19").params
        coefs = np.array([p["a_per_A"][0], p["b"][0], p["c_A"][0]])
        return [CoulombGravityPoly(coefs=coefs)]
    return []


def update_model_file(path: Path, joint: int, res: ProcedureResult, data: list[str]) -> int:
    """Put the result's terms into the joint's model (replacing terms of the same effect),
    append a version recording the data, save; returns the version number."""
    terms = terms_from(res)
    if not terms:
        raise ValueError(f"{res.procedure} identifies no model terms (fit its data instead)")
    mf = ModelFile.load(path) if path.exists() else ModelFile()
    model = mf.joints.get(joint, JointModel())
    new = {t.effect for t in terms}
    replaced = (
        {"coulomb", "table", "viscous", "speed_poly"} if res.procedure != "oscillate" else set()
    )
    keep = [t for t in model.terms if t.effect not in new and t.effect not in replaced]
    mf.joints[joint] = JointModel(keep + terms)
    v = mf.record(joint, f"identify {res.procedure}: {', '.join(sorted(new))}", data=data)
    mf.save(path)
    return v.version
