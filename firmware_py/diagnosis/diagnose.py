"""The diagnosis pipeline: compare, where it fails, the missing effect, the verdict.

Stages (each a function below):
1. ``_selections``: the rows in use and the velocity (``firmware_py.estimation.selection``).
2. ``_score_base``: the base model's structure fitted and scored on held-out folds (chunks of
   time spread over the session, ``firmware_py.estimation.blocks``).
3. ``_shape_candidates``: every vocabulary term not in the base, its shape found from the data.
4. ``_score_candidates``: each candidate added in turn, ranked by held-out RMS and passed or
   not by the one gate (``firmware_py.estimation.gate``): held-out gain and ΔBIC on n_eff.
5. ``_decide``: the verdict, what is still significant once it is in, and which runners-up
   cannot be told apart from it (with the experiment that would separate them).
With ``velocity_source="auto"`` stages 2–4 run for the measured q̇ and for q̇ from q on the
same rows; the one whose *richest* model (base and every candidate that lowers the held-out
error on its own) is better on held-out folds is used, so the choice cannot favour one
candidate, and a verdict that the other velocity would change is reported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_py.data.samples import Samples
from firmware_py.diagnosis.candidates import (
    CONFUSABLE,
    VOCABULARY,
    Prepared,
    arm_gravity,
    arm_inertia,
    physical,
    prepare,
    separating_experiment,
    skip_reason,
)
from firmware_py.diagnosis.position_periodic import (
    highest_searched_line,
    sample_rate_hz,
    unconfirmed,
)
from firmware_py.diagnosis.regimes import regimes
from firmware_py.diagnosis.result import BaseScore, Candidate, Diagnosis
from firmware_py.diagnosis.shortfall import UNIT_LOSS_TOLERANCE, Shortfall, fit_shortfall
from firmware_py.diagnosis.spectrum import SpatialSpectrum, spatial_spectrum
from firmware_py.estimation.blocks import CHUNKS_PER_FOLD, DEFAULT_BLOCKS, Blocks, held_out_blocks
from firmware_py.estimation.gate import BIC_THRESHOLD, delta_bic, heldout_gain, passes
from firmware_py.estimation.noise import effective_samples, noise_floor
from firmware_py.estimation.search import Searcher
from firmware_py.estimation.selection import (
    REST_SPEED,
    VELOCITY_SOURCES,
    VELOCITY_WORDS,
    Selection,
    select,
)
from firmware_py.estimation.solver import BlockGram, fit_structure, heldout_predictions
from firmware_py.model.arm_regressor import ArmRegressor
from firmware_py.model.arm_terms import ARM_COLUMN
from firmware_py.model.model import JointModel
from firmware_py.model.terms import BackEMF, Gravity, Inertia, Term

CONFUSED_GAIN_RATIO = 0.7  # runner-up gain at least this share of the winner's...
CONFUSED_OVERLAP = 0.5  # ...and at most this share of its gain left once the winner is in
SEPARATION_COSINE = 0.995
# shapes searched in a base. Not inertia's q̈ bandwidth: on cruise-only data (friction sweeps)
# inertia carries almost nothing, and a low-passed q̈ would be tuned to whatever ripple the speed
# loop leaves in q̇ (a cogging case on the emulator lost its verdict that way); it is searched
# when inertia is a candidate, and kept once it is in a model.
SHAPED_IN_BASE = ("stribeck", "cogging", "presliding")


@dataclass
class _Analysis:
    """Stages 2–4 on one selection."""

    sel: Selection
    model: JointModel
    base: BaseScore
    x0: np.ndarray
    big: BlockGram
    state: dict[str, np.ndarray]  # every row, with ig
    kept: dict[str, np.ndarray]  # the rows in use
    y: np.ndarray
    bounds: Blocks
    pred_cv: np.ndarray
    sse0: float
    base_ho: np.ndarray
    prepared: list[Prepared]
    cols_of: list[list[int]]
    found: list[Candidate]
    n_eff: float
    floor: float
    skipped: dict[str, str]
    shortfall: Shortfall | None
    spectrum: SpatialSpectrum | None

    @property
    def richest_heldout(self) -> float:
        """Held-out SSE of the base with every candidate that lowers the held-out error on its
        own: one that raises it (a column this data cannot support, e.g. nearly collinear with
        the base in some fold's training rows) would blow up the joint fit and decide the
        velocity source by that alone."""
        helps = [
            k
            for c, cols in zip(self.found, self.cols_of, strict=True)
            if c.heldout_rms < self.base.heldout_rms
            for k in cols
        ]
        return float(self.big.heldout_sse(list(range(self.x0.shape[1])) + helps).sum())

    @property
    def verdict(self) -> str:
        return next((c.effect for c in self.found if c.significant), "none")


# --- stage 1 ---------------------------------------------------------------------------------
def _selections(
    samples: Samples,
    joint: int | None,
    rest_speed: float,
    source: str,
    phases: Sequence[str] | None,
    arm: ArmRegressor | None = None,
) -> list[Selection]:
    """One selection per velocity source to try; with two, on the same rows."""
    if source not in VELOCITY_SOURCES:
        raise ValueError(f"velocity source {source!r}: choose from {', '.join(VELOCITY_SOURCES)}")
    options = ("measured", "from_q") if source == "auto" else (source,)
    sels = [
        select(samples, joint, rest_speed=rest_speed, phases=phases, velocity_source=o, arm=arm)
        for o in options
    ]
    if len(sels) == 2:
        rows = np.intersect1d(sels[0].rows, sels[1].rows)
        for s in sels:
            s.rows = rows
            s.notes = [
                f"{s.n_rest} samples at rest (|qd| < {rest_speed:g} rad/s by either velocity) "
                "left out: static friction there is indeterminate"
            ]
    return sels


# --- stage 2 ---------------------------------------------------------------------------------
def _tune_base(model: JointModel, sel: Selection, y: np.ndarray, bounds: Blocks) -> None:
    """Shape parameters of base terms that have not been fitted yet (zero coefficients); on
    arm data a fresh ``inertia`` becomes the arm's rigid-body row, a fresh ``gravity`` the
    arm's gravity row (in the diagnosis only: a model file keeps single-link gravity)."""
    use_arm_rows(model, sel)
    arm_g = sel.state.get(ARM_COLUMN)
    fresh = [not np.any(t.coefs) for t in model.terms]  # before any fit below sets coefs
    for k, t in enumerate(model.terms):
        if isinstance(t, Gravity) and fresh[k] and arm_g is not None and np.any(arm_g[sel.rows]):
            model.terms[k] = arm_gravity(arm_g[sel.rows]).term
    for k, t in enumerate(model.terms):
        if t.effect not in SHAPED_IN_BASE or not fresh[k] or isinstance(t, Gravity):
            continue
        # copies: fitting the others must not set their coefficients (it would make a fresh
        # term look fitted, and its shape would never be searched)
        others = JointModel([u.copy() for j, u in enumerate(model.terms) if j != k])
        x, _, s = fit_structure(others, sel.state, y, sel.rows, bounds)
        resid = y - x @ np.concatenate([u.coefs for u in others.terms] or [np.zeros(0)])
        q = s["q"][sel.rows]
        prep = prepare(
            t.effect, Searcher(x, y, s, sel.rows), s, lambda r=resid, q=q: spatial_spectrum(q, r)
        )
        model.terms[k] = prep.term


def use_arm_rows(model: JointModel, sel: Selection) -> None:
    """On arm data (the selection has the arm's regressor), a fresh single-joint ``inertia``
    of ``model`` becomes the joint's row of the arm's rigid-body dynamics, in place."""
    if "arm_inertia" not in sel.state:
        return
    for k, t in enumerate(model.terms):
        if isinstance(t, Inertia) and not t.arm_columns and not np.any(t.coefs):
            model.terms[k] = arm_inertia(sel.state, sel.rows, sel.urdf).term


def _fit_percent(y: np.ndarray, pred: np.ndarray) -> float:
    den = float(np.linalg.norm(y - y.mean()))
    return 100.0 * (1.0 - float(np.linalg.norm(y - pred)) / den) if den > 0 else float("nan")


def _params(term: Term, coefs: np.ndarray) -> dict[str, float]:
    d = {n: float(c) for n, c in zip(term.coef_names, coefs, strict=True)}
    d.update({k: float(v) for k, v in term.hyper.items()})
    return d


@dataclass
class _Base:
    """Stage 2's result: the fitted base, its design and Gram, and its held-out figures."""

    model: JointModel
    score: BaseScore
    x0: np.ndarray
    gram: BlockGram
    state: dict[str, np.ndarray]  # every row, with ig
    bounds: Blocks
    y: np.ndarray  # the rows in use
    sse0: float
    heldout_blocks: np.ndarray
    pred_cv: np.ndarray


Split = tuple[int, int]  # (folds, chunks per fold)


def _score_base(given: JointModel, sel: Selection, split: Split) -> _Base:
    y = sel.y[sel.rows]
    bounds = held_out_blocks(len(y), *split)
    model = given.copy()
    _tune_base(model, sel, y, bounds)
    x0, g0, s = fit_structure(model, sel.state, y, sel.rows, bounds)
    theta0 = np.concatenate([t.coefs for t in model.terms]) if x0.shape[1] else np.zeros(0)
    r0 = y - x0 @ theta0
    ho = g0.heldout_sse()
    pred_cv = heldout_predictions(x0, g0.heldout_thetas(), bounds)
    n = len(y)
    sse0 = float(r0 @ r0)
    base = BaseScore(
        terms=model.effects,
        rms=math.sqrt(sse0 / n),
        heldout_rms=math.sqrt(ho.sum() / n),
        fit_percent=_fit_percent(y, pred_cv),
        params={f"{t.effect}.{k}": v for t in model.terms for k, v in _params(t, t.coefs).items()},
    )
    return _Base(model, base, x0, g0, s, bounds, y, sse0, ho, pred_cv)


# --- stages 3 and 4 --------------------------------------------------------------------------
def _analyse(
    given: JointModel,
    sel: Selection,
    split: Split,
    candidates: Sequence[str],
    shapes: Sequence[Prepared] | None = None,
) -> _Analysis:
    """Stages 2–4. With ``shapes`` (another analysis' candidates), their shape parameters are
    reused instead of searched: the cheap way to score the other velocity source."""
    b = _score_base(given, sel, split)
    model, base, x0, g0, s, bounds, y = b.model, b.score, b.x0, b.gram, b.state, b.bounds, b.y
    kept = {k: v[sel.rows] for k, v in s.items()}
    n = len(y)
    p0 = x0.shape[1]
    sse0, base_ho = b.sse0, b.heldout_blocks
    r0 = y - x0 @ (np.concatenate([t.coefs for t in model.terms]) if p0 else np.zeros(0))
    spectrum_cache: list[SpatialSpectrum] = []

    def spectrum() -> SpatialSpectrum:
        if not spectrum_cache:
            spectrum_cache.append(spatial_spectrum(kept["q"], r0))
        return spectrum_cache[0]

    # stage 3: shapes
    skipped: dict[str, str] = {}
    prepared: list[Prepared] = []
    searcher = Searcher(x0, y, s, sel.rows)
    shortfall = fit_shortfall(kept["i_cmd"], y, kept["qd"]) if "i_cmd" in kept else None
    reuse = {p.term.effect: p for p in shapes or ()}
    for effect in candidates:
        if effect in model.effects:
            continue
        why = skip_reason(effect, kept, model.effects, shortfall)
        if why:
            skipped[effect] = why
            continue
        if effect == "backemf":
            continue  # from the drive's shortfall, below: never a column of the measured current
        if effect in reuse:
            p = reuse[effect]
            prepared.append(Prepared(p.term.copy(), p.n_searched, p.note))
        else:
            inertia = model.term("inertia")
            j = float(abs(inertia.coefs[0])) if inertia is not None else 0.0
            prepared.append(prepare(effect, searcher, s, spectrum, shortfall, j, sel.urdf))
    if "gravity" in model.effects:
        for p in prepared:
            if p.term.uses_ig:  # its columns on the gravity current fitted with it, in passes
                trial = JointModel([*(t.copy() for t in model.terms), p.term.copy()])
                _, _, s_c = fit_structure(trial, s, y, sel.rows, bounds)
                p.state = {k: v[sel.rows] for k, v in s_c.items()}
    extras = [
        (
            p.term.regressors(s)[sel.rows]
            if p.term.path_dependent
            else p.term.regressors(kept if p.state is None else p.state)
        )
        for p in prepared
    ]
    cols_of: list[list[int]] = []
    col = p0
    for e in extras:
        cols_of.append(list(range(col, col + e.shape[1])))
        col += e.shape[1]
    big = g0.extend(x0, extras, y, bounds) if extras else g0
    base_cols = list(range(p0))
    # each candidate fitted with the base, once: the gate and the rich residual both use it
    thetas = [big.unscale(big.fit(base_cols + c), base_cols + c) for c in cols_of]
    why_nots = [  # a spatial line must also hold where the data can show it (steady, resolved)
        physical(p.term.effect, t[p0:]) or unconfirmed(p.term, e @ t[p0:], r0, kept)
        for p, t, e in zip(prepared, thetas, extras, strict=True)
    ]
    # the residual's whiteness and floor: of the base with every candidate that fits as the
    # effect it is named after (a refused fit would whiten it for the others' gates)
    rich_cols = base_cols + [
        k for c, w in zip(cols_of, why_nots, strict=True) if w is None for k in c
    ]
    x_all = np.column_stack([x0, *extras]) if extras else x0
    r_rich = y - x_all[:, rich_cols] @ big.unscale(big.fit(rich_cols), rich_cols)
    n_eff = min(effective_samples(r_rich), float(n))
    floor = noise_floor(r_rich, kept["t"], bounds.time_blocks(), speed=kept["qd"])

    # stage 4: each candidate through the gate
    found: list[Candidate] = []
    for prep, cols, theta, why_not in zip(prepared, cols_of, thetas, why_nots, strict=True):
        sel_cols = base_cols + cols
        ho = big.heldout_sse(sel_cols)
        sse1 = big.insample_sse(sel_cols)
        ho_rms = math.sqrt(ho.sum() / n)
        gain = heldout_gain(base.heldout_rms, ho_rms)
        dbic = delta_bic(sse0, sse1, len(cols) + prep.n_searched, n_eff)
        err = (sse0 - sse1) / sse0 if sse0 > 0 else 0.0
        better = int(np.sum(ho < base_ho))
        sig = passes(gain, dbic, better, len(ho))
        prep.term.coefs = theta[p0:].copy()
        unphysical = why_not if (why_not and sig) else ""
        if why_not:
            sig = False
            prep.note += f"; {why_not}"
        shape = f"; {prep.note}" if prep.note else ""
        evidence = (
            f"{prep.term.effect}: held-out RMS {base.heldout_rms:.4g} → {ho_rms:.4g} {sel.unit} "
            f"({100 * gain:+.1f}%), ΔBIC {dbic:.1f} (n_eff {n_eff:.0f}), explains "
            f"{100 * err:.1f}% of the residual variance, better on {better}/{len(ho)} chunks"
            f"{shape}{'' if sig else ' — not significant'}"
        )
        found.append(
            Candidate(
                prep.term.effect,
                ho_rms,
                gain,
                dbic,
                sig,
                _params(prep.term, theta[p0:]),
                evidence,
                err,
                better,
                prep.term,
                unphysical,
            )
        )
    wanted = "backemf" in candidates and "backemf" not in skipped
    if wanted and "backemf" not in model.effects and shortfall is not None and shortfall.found:
        prep, cand = _backemf_candidate(shortfall, base, n_eff)
        prepared.append(prep)
        cols_of.append([])
        found.append(cand)
    order = sorted(range(len(found)), key=lambda j: found[j].heldout_rms)
    return _Analysis(
        sel=sel,
        model=model,
        base=base,
        x0=x0,
        big=big,
        state=s,
        kept=kept,
        y=y,
        bounds=bounds,
        pred_cv=b.pred_cv,
        sse0=sse0,
        base_ho=base_ho,
        prepared=[prepared[j] for j in order],
        cols_of=[cols_of[j] for j in order],
        found=[found[j] for j in order],
        n_eff=n_eff,
        floor=floor,
        skipped=skipped,
        shortfall=shortfall,
        spectrum=spectrum_cache[0] if spectrum_cache else None,
    )


def _backemf_candidate(sf: Shortfall, base: BaseScore, n_eff: float) -> tuple[Prepared, Candidate]:
    """Back-EMF, found where physics puts it: the measured current always matches the motion
    (J·q̈ = Kt·N·i − friction − gravity, saturated or not), so the evidence is the drive's
    shortfall i_cmd − i past a voltage knee, explained one for one by Kb·N/R and V/R. Its
    held-out RMS on the measured current is the base's: it is named only when nothing in the
    measured current is missing."""
    explained = 1.0 - (sf.rms_after_A / sf.rms_A) ** 2 if sf.rms_A > 0 else 0.0
    dbic = delta_bic(sf.rms_A**2, sf.rms_after_A**2, 2, n_eff)
    sig = abs(sf.gain - 1.0) <= UNIT_LOSS_TOLERANCE and dbic < BIC_THRESHOLD
    term = BackEMF(coefs=np.array([sf.rho_A_s_per_rad]))
    note = (
        f"the drive falls short of its command past a voltage knee: Kb·N/R "
        f"{sf.rho_A_s_per_rad:.3g} A·s/rad, V/R {sf.limit_A:.3g} A, one-for-one gain "
        f"{sf.gain:.2f}; the measured current is consistent with the motion"
    )
    evidence = (
        f"backemf: i_cmd − i RMS {sf.rms_A:.4g} → {sf.rms_after_A:.4g} A "
        f"({100 * explained:.0f}% of the shortfall explained), ΔBIC {dbic:.1f}; {note}"
        f"{'' if sig else ' — not significant'}"
    )
    params = {
        "kb_n_over_r_A_s_per_rad": sf.rho_A_s_per_rad,
        "bus_over_r_A": sf.limit_A,
        "gain": sf.gain,
    }
    cand = Candidate(
        "backemf", base.heldout_rms, 0.0, dbic, sig, params, evidence, explained, 0, term
    )
    return Prepared(term, 2, note), cand


# --- stage 5 ---------------------------------------------------------------------------------
def _decide(a: _Analysis) -> tuple[list[str], list[str]]:
    """(still significant once the verdict is in, warnings about confusable runners-up)."""
    verdict = a.verdict
    then: list[str] = []
    warnings: list[str] = []
    if verdict == "none":
        return then, warnings
    n = len(a.y)
    p0 = a.x0.shape[1]
    vi = next(j for j, c in enumerate(a.found) if c.effect == verdict)
    with_v = list(range(p0)) + a.cols_of[vi]
    sse_v = a.big.insample_sse(with_v)
    ho_v = math.sqrt(a.big.heldout_sse(with_v).sum() / n)
    top = a.found[vi]
    for j, c in enumerate(a.found):
        if j == vi or not c.significant:
            continue
        cols = with_v + a.cols_of[j]
        sse2 = a.big.insample_sse(cols)
        ho_blocks = a.big.heldout_sse(cols)
        ho2 = math.sqrt(ho_blocks.sum() / n)
        dbic2 = delta_bic(sse_v, sse2, len(a.cols_of[j]), a.n_eff)
        gain2 = heldout_gain(ho_v, ho2)
        better2 = int(np.sum(ho_blocks < a.big.heldout_sse(with_v)))
        if passes(gain2, dbic2, better2, len(ho_blocks)):
            then.append(c.effect)
        elif (
            c.heldout_gain >= CONFUSED_GAIN_RATIO * top.heldout_gain
            and gain2 <= CONFUSED_OVERLAP * c.heldout_gain
        ):
            warnings.append(
                f"{verdict} and {c.effect} cannot be told apart on this data (held-out gain "
                f"{100 * top.heldout_gain:.0f}% vs {100 * c.heldout_gain:.0f}%, and little "
                f"of {c.effect} is left once {verdict} is in): "
                f"{separating_experiment(verdict, c.effect)}"
            )
    if verdict == "cogging":
        warnings.append(
            "cogging vs harmonic-drive ripple: check whether the ripple amplitude scales with "
            "load, and whether its period is a multiple of 2×the gear ratio"
        )
    return then, warnings


def _base_separation(model: JointModel, x0: np.ndarray) -> list[str]:
    """Base terms whose columns this data cannot tell apart (uncentred cosine of the columns)."""
    g = x0.T @ x0
    d = np.sqrt(np.clip(np.diag(g), 1e-300, None))
    cos = np.abs(g / np.outer(d, d))
    owner = [t.effect for t in model.terms for _ in t.coef_names]
    out, seen = [], set()
    for i in range(len(owner)):
        for j in range(i + 1, len(owner)):
            pair = frozenset({owner[i], owner[j]})
            if owner[i] != owner[j] and cos[i, j] > SEPARATION_COSINE and pair not in seen:
                seen.add(pair)
                exp = CONFUSABLE.get(pair) or separating_experiment(owner[i], owner[j])
                out.append(
                    f"{owner[i]} and {owner[j]} cannot be told apart on this data "
                    f"({100 * cos[i, j]:.1f}% alike): {exp}"
                )
    return out


def diagnose(
    samples: Samples,
    base: JointModel | Sequence[str],
    joint: int | None = None,
    n_blocks: int = DEFAULT_BLOCKS,
    candidates: Sequence[str] = VOCABULARY,
    score_as_is: bool = False,
    rest_speed: float = REST_SPEED,
    velocity_source: str = "auto",
    phases: Sequence[str] | None = None,
    urdf: str | Path | None = None,
    chunks_per_fold: int = CHUNKS_PER_FOLD,
) -> Diagnosis:
    """Diagnose one joint's data against the base model (a fitted model, or effect names).
    Held-out scoring uses ``n_blocks`` folds of ``chunks_per_fold`` chunks of time each (1:
    one contiguous block per fold, the classic blocked cross-validation, which extrapolates
    along an experiment run in order; kept to compare with).
    With ``urdf`` (the arm's description; the data holding every joint), ``inertia`` is the
    joint's row of the arm's rigid-body dynamics (``firmware_py.model.arm_regressor``) and
    ``gravity`` its gravity row (``firmware_py.model.arm_terms.ArmGravity``); a model fitted
    that way names its URDF, which is then used without being given."""
    given = base if isinstance(base, JointModel) else JointModel.from_effects(base)
    urdf = urdf or given.urdf or None
    arm = ArmRegressor(urdf) if urdf is not None else None
    sels = _selections(samples, joint, rest_speed, velocity_source, phases, arm)
    runs = _choose(given, sels, (n_blocks, chunks_per_fold), candidates)
    a = runs[0]
    sel = a.sel
    warnings = [
        f"{e} is not in the effect vocabulary; it is kept in the base"
        for e in given.effects
        if e not in VOCABULARY
    ]
    why = " (its richest model explains the data better than the other's)" if len(runs) > 1 else ""
    warnings.append(f"velocity: {VELOCITY_WORDS[sel.velocity]}{why}")
    other = next((r for r in runs if r is not a), None)
    if other is not None and other.verdict != a.verdict:
        warnings.append(
            f"with {VELOCITY_WORDS[other.sel.velocity]} the verdict would be {other.verdict} "
            f"instead of {a.verdict}: the velocity estimate matters on this data"
        )
    warnings += sel.notes
    then, confusions = _decide(a)
    warnings += confusions
    warnings += _base_separation(a.model, a.x0)
    as_stands = None
    if score_as_is and isinstance(base, JointModel):
        pred = given.predict(sel.state)[sel.rows]
        as_stands = {
            "rms": float(np.sqrt(np.mean((a.y - pred) ** 2))),
            "fit_percent": _fit_percent(a.y, pred),
        }
    spec = a.spectrum
    peak = {}
    if spec is not None and len(spec.power) > 3:
        # the strongest line the cogging search could take: one the data's speeds and rate
        # resolve (``position_periodic``), not an unresolved fold of transients
        top = highest_searched_line(a.kept["qd"], sample_rate_hz(a.state["t"]))
        c_pk, ratio = spec.peak(hi=top)
        peak = {
            "cycles_per_rev": c_pk,
            "ratio": ratio,
            "resolution": spec.resolution,
            "max_cycles_per_rev": min(spec.max_cycles, top),
        }
    k = a.kept
    return Diagnosis(
        joint=sel.joint,
        samples=len(a.y),
        base=a.base,
        noise_floor=a.floor,
        n_eff=a.n_eff,
        where=regimes(k, a.y - a.pred_cv, k["ig"] if "gravity" in a.model.effects else None),
        candidates=a.found,
        verdict=a.verdict,
        warnings=warnings,
        skipped=a.skipped,
        as_stands=as_stands,
        then=then,
        cogging_peak=peak,
        shortfall=a.shortfall,
        t=k["t"],
        measured=a.y,
        predicted=a.pred_cv,
        state={key: v for key, v in k.items() if key != "t"},
        ig=k["ig"],
        spectrum=spec,
        fitted_base=a.model,
        unit=sel.unit,
    )


def heldout_score(
    samples: Samples,
    model: JointModel,
    joint: int | None = None,
    rest_speed: float = REST_SPEED,
    velocity_source: str = "auto",
    urdf: str | Path | None = None,
) -> BaseScore:
    """Held-out RMS and fit % of ``model``'s structure on ``samples`` (its shape parameters
    kept, its linear coefficients refitted per held-out block): what ``fit`` records in each
    model-file version and what ``compare`` ranks (both with the velocity ``fit`` chose)."""
    return diagnose(
        samples,
        model,
        joint,
        candidates=(),
        rest_speed=rest_speed,
        velocity_source=velocity_source,
        urdf=urdf,
    ).base


def analysis_selection(
    samples: Samples,
    model: JointModel | Sequence[str],
    joint: int | None = None,
    rest_speed: float = REST_SPEED,
    velocity_source: str = "auto",
    phases: Sequence[str] | None = None,
    urdf: str | Path | None = None,
) -> Selection:
    """The rows and velocity exactly as ``diagnose`` chooses them (the richest model: the base
    and every candidate), so a model is refitted on the same footing."""
    m = model if isinstance(model, JointModel) else JointModel.from_effects(model)
    urdf = urdf or m.urdf or None
    arm = ArmRegressor(urdf) if urdf is not None else None
    sels = _selections(samples, joint, rest_speed, velocity_source, phases, arm)
    if len(sels) == 1:
        return sels[0]
    return _choose(m, sels, (DEFAULT_BLOCKS, CHUNKS_PER_FOLD), VOCABULARY)[0].sel


def _choose(
    given: JointModel, sels: list[Selection], split: Split, candidates: Sequence[str]
) -> list[_Analysis]:
    """The analysis to use first, then the other velocity's (if any). The second source is
    scored with the first one's candidate shapes; only if its richest model wins is it
    analysed in full."""
    first = _analyse(given, sels[0], split, candidates)
    if len(sels) == 1:
        return [first]
    second = _analyse(given, sels[1], split, candidates, shapes=first.prepared)
    if second.richest_heldout < first.richest_heldout:
        return [_analyse(given, sels[1], split, candidates), first]
    return [first, second]
