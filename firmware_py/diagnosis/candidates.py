"""The candidate effects: which apply to this data, and each one's shape found from the data.

A candidate is one vocabulary term added to the base model. Linear coefficients are fitted later,
all at once, through the block normal equations; here each candidate gets its nonlinear shape
through the project's one search (``firmware_py.estimation.search``): a Stribeck velocity and
exponent, a pre-sliding distance, a nonlinear-viscous knee by the fit's SSE, a cogging period
from the residual's spatial spectrum (up to the highest line the data's speeds and rate
resolve: ``position_periodic``) refined by the SSE, a temperature reference from the data.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from firmware_py.diagnosis.position_periodic import highest_searched_line, sample_rate_hz
from firmware_py.diagnosis.shortfall import Shortfall
from firmware_py.diagnosis.spectrum import PEAK_RATIO, SpatialSpectrum
from firmware_py.estimation.search import Searcher
from firmware_py.model.arm_regressor import base_columns
from firmware_py.model.arm_terms import ARM_COLUMN, ArmGravity
from firmware_py.model.terms import TERM_TYPES, Term, make_term

VOCABULARY = (
    "offset",
    "gravity",
    "coulomb",
    "viscous",
    "stribeck",
    "load_friction",
    "against_gravity",
    "cogging",
    "gear_ripple",
    "temperature",
    "inertia",
    "backemf",
    "viscous_nonlinear",
    "viscous_sublinear",
    "presliding",
)
NEEDS_GRAVITY = ("load_friction", "against_gravity", "gear_ripple")
MIN_REVERSALS = 3  # pre-sliding shows only at velocity reversals
MIN_TEMP_RANGE_C = 0.5
MAX_HARMONICS = 4
STRIBECK_ALPHAS = (1.0, 2.0)
STRIBECK_ALPHA_RANGE = (0.5, 3.0)
NONLINEAR_POWERS = ((2,), (3,))

# effects.md: the pairs that one kind of data cannot separate, and the experiment that does
CONFUSABLE: dict[frozenset[str], str] = {
    frozenset({"offset", "coulomb"}): "take data at rest, or read the current while PWM is off",
    frozenset({"viscous", "backemf"}): (
        "change the bus voltage, or use measured instead of commanded current"
    ),
    frozenset({"coulomb", "viscous"}): "sweep over a wide range of constant speeds",
    frozenset({"stribeck", "viscous_nonlinear"}): "sweep log-spaced low speeds (0.005–0.5 rad/s)",
    frozenset({"stribeck", "coulomb"}): "sweep log-spaced low speeds (0.005–0.5 rad/s)",
    frozenset({"load_friction", "gravity"}): (
        "compare parity in the gravity load: move both ways at several angles"
    ),
    frozenset({"load_friction", "coulomb"}): (
        "move at the same speed at angles with small and large gravity load"
    ),
    frozenset({"against_gravity", "load_friction"}): (
        "move both ways at the same angles: friction of lifting alone differs by the sign of "
        "q̇·g, tooth-load friction by |g| alone"
    ),
    frozenset({"against_gravity", "coulomb"}): (
        "move both ways through the angle where gravity changes sign"
    ),
    frozenset({"against_gravity", "gravity"}): (
        "move both ways through the angle where gravity changes sign"
    ),
    frozenset({"temperature", "viscous"}): "repeat the same experiment cold and warm",
    frozenset({"temperature", "coulomb"}): "repeat the same experiment cold and warm",
    frozenset(
        {"inertia", "viscous"}
    ): "excite at several frequencies with the same speed amplitude",
    frozenset({"viscous_nonlinear", "viscous"}): "sweep constant speeds up to the fastest in use",
    frozenset({"viscous_sublinear", "stribeck"}): "sweep log-spaced low speeds (0.005–0.5 rad/s)",
    frozenset({"viscous_sublinear", "coulomb"}): "sweep log-spaced constant speeds (0.005–1 rad/s)",
    frozenset({"viscous_sublinear", "viscous"}): "sweep log-spaced constant speeds (0.005–1 rad/s)",
    frozenset({"viscous_sublinear", "presliding"}): (
        "small-amplitude reversals, then log-spaced slow constant speeds (the film's friction is "
        "a function of speed alone, pre-sliding of the distance since the reversal)"
    ),
    frozenset({"cogging", "gear_ripple"}): (
        "move slowly at angles of small and of large gravity load: harmonic-drive ripple grows "
        "with the load, cogging does not"
    ),
    frozenset({"cogging", "gravity"}): "move slowly over a full revolution of the motor",
    frozenset({"presliding", "stribeck"}): (
        "small-amplitude reversals (pre-sliding builds up with the distance since the reversal, "
        "the same at every speed), then log-spaced slow constant speeds (Stribeck is a "
        "function of speed alone)"
    ),
    frozenset({"presliding", "inertia"}): (
        "slow reversals with small accelerations: pre-sliding depends on the distance since "
        "the reversal, inertia on q̈"
    ),
}

AXIS_EXPERIMENT = {
    "qd": "a sweep of constant speeds",
    "q": "slow moves over the whole position range",
    "temp": "the same experiment repeated cold and warm",
    "qdd": "excitation at several frequencies",
    "i_cmd": "a change of bus voltage",
    "none": "data at rest",
}


def separating_experiment(a: str, b: str) -> str:
    """What to measure so that effects ``a`` and ``b`` separate."""
    known = CONFUSABLE.get(frozenset({a, b}))
    if known:
        return known
    sa, sb = TERM_TYPES[a].signature, TERM_TYPES[b].signature
    return f"{AXIS_EXPERIMENT.get(sa.axis, sa.axis)} and {AXIS_EXPERIMENT.get(sb.axis, sb.axis)}"


def skip_reason(
    effect: str,
    state: Mapping[str, np.ndarray],
    base: list[str],
    shortfall: Shortfall | None = None,
) -> str | None:
    """Why ``effect`` cannot be a candidate on this data (None when it can)."""
    if effect == "temperature":
        if "temp" not in state:
            return "no temp column"
        if float(np.ptp(state["temp"])) < MIN_TEMP_RANGE_C:
            return f"temperature varies by less than {MIN_TEMP_RANGE_C} °C"
    if effect == "backemf" and "i_cmd" not in state:
        return "no i_cmd column: back-EMF shows only as commanded vs measured current"
    if effect == "backemf" and shortfall is not None and not shortfall.found:
        return shortfall.sentence()
    if effect == "gravity" and ARM_COLUMN in state and not np.any(state[ARM_COLUMN]):
        return "the arm's gravity has no torque on this joint (its axis is along gravity)"
    if effect in NEEDS_GRAVITY and "gravity" not in base:
        return "needs gravity in the model"
    if effect == "presliding":
        sg = np.sign(np.asarray(state["qd"]))
        sg = sg[sg != 0]
        if int(np.sum(sg[1:] != sg[:-1])) < MIN_REVERSALS:
            return f"fewer than {MIN_REVERSALS} velocity reversals in the data"
    return None


@dataclass
class Prepared:
    term: Term
    n_searched: int  # nonlinear parameters chosen from the data (count in the BIC)
    note: str
    # the analysed rows' state the term's columns are computed on, when not the base's: a term
    # that sees the gravity current sees the one fitted with it (see ``diagnose``)
    state: Mapping[str, np.ndarray] | None = None


def _stribeck(searcher: Searcher) -> Prepared:
    lo, hi = make_term("stribeck").hyper_bounds["vs_rad_s"]
    best: tuple[float, Term] | None = None
    for alpha in STRIBECK_ALPHAS:
        t = make_term("stribeck", hyper={"alpha": alpha})
        sse = searcher.search(t, "vs_rad_s", lo, hi, 17)
        if best is None or sse < best[0]:
            best = (sse, t)
    assert best is not None
    t = best[1]
    searcher.search(t, "alpha", *STRIBECK_ALPHA_RANGE, 11, log=False)
    vs = t.hyper["vs_rad_s"]
    searcher.search(t, "vs_rad_s", max(lo, vs / 2), min(hi, vs * 2), 9)
    return Prepared(t, 2, f"vs {t.hyper['vs_rad_s']:.3g} rad/s, α {t.hyper['alpha']:.2g}")


def _viscous_nonlinear(searcher: Searcher) -> Prepared:
    """One odd power beyond linear, |qd|·qd or qd³, past a knee speed that is searched: friction
    that rises faster than linear at speed (seed 001's failure above 30–35 °/s). One
    coefficient, so it cannot make a bump near rest (that is Stribeck's shape); a fit that
    makes friction *fall* with speed is refused in the gate (see ``physical``)."""
    top = float(np.quantile(np.abs(searcher.state["qd"]), 0.95))
    fits = []
    for powers in NONLINEAR_POWERS:
        t = make_term("viscous_nonlinear", powers=powers)
        plain = searcher.sse(searcher.columns(t))
        kneed = make_term("viscous_nonlinear", powers=powers)
        sse = searcher.search(kneed, "knee_rad_s", 0.0, 0.8 * top, 9, log=False)
        fits.append((plain, 0, t) if plain <= sse else (sse, 1, kneed))
    sse, n_hyper, t = min(fits, key=lambda f: f[0])
    knee = t.hyper["knee_rad_s"]
    past = f" past a knee at {knee:.3g} rad/s" if knee > 0 else ""
    note = f"power {t.powers[0]} of |qd|{past} (odd in qd)"
    return Prepared(t, n_hyper + 1, note)


def _viscous_sublinear(searcher: Searcher) -> Prepared:
    """|qd|^p·sign(qd), p < 1 searched: friction rising less than linearly with speed (a
    lubricant film). One coefficient; a fit with a negative one (friction whose rise steepens)
    is refused in the gate (``physical``)."""
    t = make_term("viscous_sublinear")
    lo, hi = t.hyper_bounds["power"]
    searcher.search(t, "power", lo, hi, 8, log=False)
    return Prepared(t, 1, f"power {t.hyper['power']:.2g} of |qd| (odd in qd)")


def physical(effect: str, coefs: np.ndarray) -> str | None:
    """Why a fitted candidate is not the physical effect it is named after (None if it is)."""
    if effect == "viscous_nonlinear" and coefs.size and float(coefs[0]) < 0:
        return "friction falling with speed: that is not churning (Stribeck's shape, or another)"
    if effect == "viscous_sublinear" and coefs.size and float(coefs[0]) < 0:
        return "a friction rise that steepens with speed: not a lubricant film"
    if effect == "against_gravity" and coefs.size and float(coefs[-1]) < 0:
        return "less friction while lifting than while lowering: not the tooth load of lifting"
    if effect == "load_friction" and coefs.size and float(coefs[0]) < 0:
        return "friction falling with the load: not tooth friction"
    if effect == "stribeck" and coefs.size and float(coefs[0]) < 0:
        return "breakaway below the Coulomb level (Fs < Fc): not Stribeck"
    if effect == "presliding" and coefs.size and float(coefs[0]) < 0:
        return "more friction right after a reversal than in sliding: not pre-sliding"
    return None


def _inertia(searcher: Searcher) -> Prepared:
    """J·q̈ with q̈'s bandwidth found from the data (``Inertia.qdd_cutoff_hz``), or the state's
    q̈ as it is when that explains the current as well."""
    plain = make_term("inertia")
    sse0 = searcher.sse(searcher.columns(plain))
    t = make_term("inertia")
    lo, hi = t.hyper_bounds["qdd_cutoff_hz"]
    sse = searcher.search(t, "qdd_cutoff_hz", lo, hi, 9)
    if sse >= sse0:
        return Prepared(plain, 0, "")
    return Prepared(t, 1, f"q̈ low-passed at {t.hyper['qdd_cutoff_hz']:.3g} Hz")


def _resolved_top(searcher: Searcher) -> float:
    """The highest spatial line worth searching: resolved at the data's speeds and rate."""
    rate = sample_rate_hz(np.asarray(searcher.full["t"]))
    return highest_searched_line(np.asarray(searcher.state["qd"]), rate)


def _cogging(searcher: Searcher, spectrum: SpatialSpectrum) -> Prepared:
    c0, ratio = spectrum.peak(hi=_resolved_top(searcher))
    if not math.isfinite(c0):
        c0 = 2 * spectrum.resolution if math.isfinite(spectrum.resolution) else 10.0
    harmonics = 1
    for k in range(2, MAX_HARMONICS + 1):
        if spectrum.line_ratio(k * c0) < PEAK_RATIO:
            break
        harmonics = k
    t = make_term("cogging", harmonics=harmonics)
    res = spectrum.resolution if math.isfinite(spectrum.resolution) else 0.01 * c0
    lo, hi = max(c0 - 1.5 * res, 1.0), c0 + 1.5 * res
    searcher.search(t, "cycles_per_rev", lo, hi, 13, log=False)
    c = t.hyper["cycles_per_rev"]
    note = (
        f"period {c:.5g} cycles/rev ({2 * math.pi / c * 1e3:.4g} mrad), spectral line "
        f"{ratio:.0f}× the median, {harmonics} harmonic(s), resolution {res:.3g} cycles/rev"
    )
    return Prepared(t, 1, note)


def _gear_ripple(searcher: Searcher, spectrum: SpatialSpectrum) -> Prepared:
    """The load-modulated line: the residual's strongest resolved spatial line, refined by the
    SSE."""
    c0, ratio = spectrum.peak(hi=_resolved_top(searcher))
    if not math.isfinite(c0):
        c0 = 2 * spectrum.resolution if math.isfinite(spectrum.resolution) else 10.0
    t = make_term("gear_ripple")
    res = spectrum.resolution if math.isfinite(spectrum.resolution) else 0.01 * c0
    searcher.search(t, "cycles_per_rev", max(c0 - 1.5 * res, 1.0), c0 + 1.5 * res, 13, log=False)
    c = t.hyper["cycles_per_rev"]
    note = f"period {c:.5g} cycles/rev, amplitude ∝ the gravity load, line {ratio:.0f}× the median"
    return Prepared(t, 1, note)


def _presliding(searcher: Searcher) -> Prepared:
    t = make_term("presliding")
    lo, hi = t.hyper_bounds["distance_rad"]
    searcher.search(t, "distance_rad", lo, hi, 17)
    x = t.hyper["distance_rad"]
    return Prepared(t, 1, f"pre-sliding distance {x:.3g} rad ({math.degrees(x):.3g}°)")


def arm_inertia(state: Mapping[str, np.ndarray], rows: np.ndarray, urdf: str) -> Prepared:
    """``inertia`` on multi-joint data with the arm's URDF: the joint's row of the rigid-body
    regressor (the columns identifiable on these rows) beside the rotor's J·q̈."""
    cols = base_columns(np.asarray(state["arm_inertia"])[rows], first=state["qdd"][rows])
    note = f"the arm's rigid-body row: {len(cols)} identifiable link parameters and the rotor"
    return Prepared(make_term("inertia", arm_columns=cols, urdf=urdf), 0, note)


def arm_gravity(columns: np.ndarray) -> Prepared:
    """``gravity`` on multi-joint data with the arm's URDF: the joint's row of the arm's gravity
    regressor, along the combinations of link parameters these rows excite."""
    t = ArmGravity.from_data(columns)
    note = f"the arm's gravity row: {len(t.directions)} combinations of link parameters excited"
    return Prepared(t, 0, note)


def prepare(
    effect: str,
    searcher: Searcher,
    state: Mapping[str, np.ndarray],
    spectrum: Callable[[], SpatialSpectrum],
    shortfall: Shortfall | None = None,
    inertia_A: float = 0.0,
    urdf: str = "",
) -> Prepared:
    """The candidate term for ``effect`` with its shape parameters chosen from the data.
    ``inertia_A``: the base's fitted inertia [A·s²/rad], the bound of the link's share of it
    that load friction may see."""
    if effect == "load_friction" and inertia_A > 0:
        t = make_term("load_friction")
        searcher.search(t, "link_inertia_A_s2_per_rad", 0.0, inertia_A, 9, log=False)
        j = t.hyper["link_inertia_A_s2_per_rad"]
        return Prepared(t, 1, f"transmitted load = gravity + {j:.3g} A·s²/rad × q̈")
    if effect == "inertia" and "arm_inertia" in state:
        return arm_inertia(state, searcher.rows, urdf)
    if effect == "gravity" and ARM_COLUMN in state:
        return arm_gravity(searcher.state[ARM_COLUMN])
    if effect == "inertia":
        return _inertia(searcher)
    if effect == "stribeck":
        return _stribeck(searcher)
    if effect == "cogging":
        return _cogging(searcher, spectrum())
    if effect == "gear_ripple":
        return _gear_ripple(searcher, spectrum())
    if effect == "viscous_nonlinear":
        return _viscous_nonlinear(searcher)
    if effect == "viscous_sublinear":
        return _viscous_sublinear(searcher)
    if effect == "presliding":
        return _presliding(searcher)
    if effect == "against_gravity":  # the tooth load of lifting, without seed 001's c_q·q
        return Prepared(make_term("against_gravity", position=False), 0, "")
    if effect == "temperature":
        temp = np.asarray(state["temp"], float)
        t0 = float(np.mean(temp[: max(1, len(temp) // 100)]))
        return Prepared(make_term("temperature", hyper={"t0_C": t0}), 0, f"T0 {t0:.3g} °C")
    return Prepared(make_term(effect), 0, "")
