"""The diagnosis pipeline: compare, where it fails, the missing effect, the verdict.

1. Compare: the base model is fitted and scored on held-out contiguous time blocks.
2. Where: the held-out residual by regime, worst first.
3. Missing effect: every vocabulary term not in the base is added in turn; each is ranked by its
   held-out RMS. It is significant only if the held-out RMS falls by at least
   ``MIN_HELDOUT_GAIN`` AND ΔBIC, computed on the effective sample size, is below
   ``BIC_THRESHOLD``: the first guards against an effect that only fits the training blocks, the
   second against the thousands of autocorrelated rows that make any extra term look real.
4. Verdict: the best significant candidate, or ``none``.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_py.data.derivative import acceleration, velocity
from firmware_py.data.samples import DataError, Samples
from firmware_py.diagnosis.blocks import DEFAULT_BLOCKS, block_bounds
from firmware_py.diagnosis.candidates import (
    CONFUSABLE,
    VOCABULARY,
    Prepared,
    Searcher,
    prepare,
    separating_experiment,
    skip_reason,
)
from firmware_py.diagnosis.gram import BlockGram, heldout_predictions
from firmware_py.diagnosis.noise import effective_samples, noise_floor
from firmware_py.diagnosis.regimes import Regime, regimes, worst_per_axis
from firmware_py.diagnosis.shortfall import Shortfall, VoltageLimit, fit_shortfall
from firmware_py.diagnosis.spectrum import SpatialSpectrum, spatial_spectrum
from firmware_py.model.model import JointModel
from firmware_py.model.terms import Term

MIN_HELDOUT_GAIN = 0.03  # fractional drop of held-out RMS
BIC_THRESHOLD = -10.0  # "very strong" evidence on the Kass–Raftery scale
CONFUSED_GAIN_RATIO = 0.7  # runner-up gain at least this share of the winner's...
CONFUSED_OVERLAP = 0.5  # ...and at most this share of its gain left once the winner is in
SEPARATION_COSINE = 0.995
IG_PASSES = 2
REST_SPEED = 0.005  # rad/s: below ~0.3 °/s, stick, breakaway and stick-slip, not sliding friction
FLOOR_GATE = 1.25  # a base within this factor of the noise floor has nothing left to find
PHASE_TRIM_S = 0.1  # s cut from both ends of each selected phase run (see ``phase_mask``)


@dataclass
class Candidate:
    effect: str
    heldout_rms: float
    heldout_gain: float
    delta_bic: float
    significant: bool
    params: dict[str, float]
    evidence: str
    err: float  # share of the base residual variance this term explains (in-sample)
    blocks_better: int
    term: Term

    def as_json(self) -> dict[str, Any]:
        return {
            "effect": self.effect,
            "heldout_rms": self.heldout_rms,
            "heldout_gain": self.heldout_gain,
            "delta_bic": self.delta_bic,
            "significant": self.significant,
            "params": self.params,
            "err": self.err,
            "blocks_better": self.blocks_better,
            "evidence": self.evidence,
        }


@dataclass
class BaseScore:
    terms: list[str]
    rms: float  # in-sample, fitted on every block
    heldout_rms: float
    fit_percent: float  # held-out (1 − NRMSE)·100
    params: dict[str, float]

    def as_json(self) -> dict[str, Any]:
        return {
            "terms": self.terms,
            "rms": self.rms,
            "heldout_rms": self.heldout_rms,
            "fit_percent": self.fit_percent,
            "params": self.params,
        }


@dataclass
class Diagnosis:
    joint: int
    samples: int
    base: BaseScore
    noise_floor: float
    n_eff: float
    where: list[Regime]
    candidates: list[Candidate]
    verdict: str
    warnings: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    as_stands: dict[str, float] | None = None
    then: list[str] = field(default_factory=list)
    cogging_peak: dict[str, float] = field(default_factory=dict)
    shortfall: Shortfall | None = None  # i_cmd − i against a voltage limit, when i_cmd is there
    # arrays for the report (not serialised)
    t: np.ndarray | None = None
    measured: np.ndarray | None = None
    predicted: np.ndarray | None = None
    state: dict[str, np.ndarray] = field(default_factory=dict)
    ig: np.ndarray | None = None
    spectrum: SpatialSpectrum | None = None
    fitted_base: JointModel | None = None

    @property
    def residual(self) -> np.ndarray:
        assert self.measured is not None and self.predicted is not None
        return self.measured - self.predicted

    def as_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "joint": self.joint,
            "samples": self.samples,
            "base": self.base.as_json(),
            "noise_floor": self.noise_floor,
            "n_eff": self.n_eff,
            "where": [w.as_json() for w in self.where],
            "candidates": [c.as_json() for c in self.candidates],
            "verdict": self.verdict,
            "then": self.then,
            "warnings": self.warnings,
            "skipped": self.skipped,
        }
        if self.as_stands is not None:
            d["as_stands"] = self.as_stands
        if self.cogging_peak:
            d["spatial_peak"] = self.cogging_peak
        if self.shortfall is not None:
            d["drive_shortfall"] = self.shortfall.as_json()
        return d

    def summary(self) -> str:
        """The printout: plain words, worst first."""
        b = self.base
        lines = [
            f"joint {self.joint}: {self.samples} samples, base model {', '.join(b.terms)}",
            f"  RMS {b.rms:.4g} A (in-sample), held-out RMS {b.heldout_rms:.4g} A, "
            f"fit {b.fit_percent:.1f}% (held-out); noise floor {self.noise_floor:.4g} A",
        ]
        if self.as_stands is not None:
            lines.append(
                f"  the model as it stands (no refit): RMS {self.as_stands['rms']:.4g} A, "
                f"fit {self.as_stands['fit_percent']:.1f}%"
            )
        lines.append("where it fails (held-out residual, worst regime per axis):")
        for g in worst_per_axis(self.where)[:6]:
            lines.append(f"  {g.axis:<9} {g.sentence()}")
        lines.append("candidates (ranked by held-out RMS):")
        for c in self.candidates:
            mark = "*" if c.significant else " "
            lines.append(f" {mark} {c.evidence}")
        for e, why in self.skipped.items():
            lines.append(f"   {e}: not tried ({why})")
        if self.shortfall is not None:
            lines.append(f"drive: {self.shortfall.sentence()}")
        lines += [f"warning: {w}" for w in self.warnings]
        if self.verdict == "none":
            lines.append(
                "verdict: none — no candidate passes the gate (held-out gain ≥ "
                f"{100 * MIN_HELDOUT_GAIN:.0f}% and ΔBIC < {BIC_THRESHOLD:g}); nothing to add"
            )
        else:
            top = self.candidates[0]
            lines.append(
                f"verdict: {self.verdict} — add it: held-out RMS {b.heldout_rms:.4g} → "
                f"{top.heldout_rms:.4g} A ({100 * top.heldout_gain:.0f}% lower)"
            )
            if self.then:
                lines.append(f"  still significant once it is in: {', '.join(self.then)}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------
def joint_state(
    samples: Samples,
    joint: int | None,
    rest_speed: float = 0.0,
    velocity_from_q: bool = False,
    phases: Sequence[str] | None = None,
    phase_trim_s: float = PHASE_TRIM_S,
) -> tuple[int, dict[str, np.ndarray], np.ndarray]:
    """One joint's model input (qdd estimated when missing) and measured current; samples with
    |qd| < ``rest_speed`` are dropped (after qdd is estimated on the continuous record). With
    ``velocity_from_q``, qd is re-estimated from q without phase lag (and qdd from that). With
    ``phases``, only those phases are kept, less ``phase_trim_s`` at both ends of each run."""
    nodes = [int(j) for j in np.unique(samples["joint"])]
    if joint is None:
        if len(nodes) != 1:
            raise DataError(
                f"{samples.source}: joints {nodes} in the data: choose one with --joint"
            )
        joint = nodes[0]
    elif joint not in nodes:
        raise DataError(f"{samples.source}: no joint {joint} in the data (has {nodes})")
    s = samples.joint(joint)
    state = dict(s.state())
    if velocity_from_q:
        state["qd"] = velocity(s["t"], s["q"])
    if not s.has("qdd"):  # a measured qdd is kept; otherwise from the velocity in use
        state["qdd"] = acceleration(s["t"], state["qd"])
    state["t"] = s["t"]
    y = np.asarray(s["i"], float)
    keep = np.abs(state["qd"]) >= rest_speed
    if phases:
        if not s.has("phase"):
            raise DataError(f"{samples.source}: no phase column to select phases from")
        keep &= trim_runs(s["t"], s["phase"], phase_mask(s["phase"], phases), phase_trim_s)
        if not keep.any():
            raise DataError(
                f"{samples.source}: no samples in phase(s) {', '.join(phases)} "
                f"(phases: {', '.join(sorted(set(s['phase'].tolist()))[:20])})"
            )
    if not keep.all():
        state = {k: v[keep] for k, v in state.items()}
        y = y[keep]
    return joint, state, y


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


VELOCITY_SOURCES = ("auto", "measured", "from_q")


def _choose_velocity(
    samples: Samples,
    joint: int | None,
    model: JointModel,
    rest_speed: float,
    source: str,
    n_blocks: int,
    phases: Sequence[str] | None = None,
) -> tuple[int, dict[str, np.ndarray], np.ndarray, str]:
    """The data's own qd, or qd re-estimated from q without lag: with "auto", whichever the
    base model's structure explains better on held-out blocks."""
    if source not in VELOCITY_SOURCES:
        raise ValueError(f"velocity source {source!r}: choose from {', '.join(VELOCITY_SOURCES)}")
    options = ("measured", "from_q") if source == "auto" else (source,)
    best: tuple[float, str, int, dict[str, np.ndarray], np.ndarray] | None = None
    for opt in options:
        node, state, y = joint_state(samples, joint, rest_speed, opt == "from_q", phases)
        score = math.inf
        if len(options) > 1:
            m = model.copy()
            bounds = block_bounds(len(y), n_blocks)
            _, gram, _ = _fit_base(m, state, y, bounds)
            score = float(gram.heldout_sse().sum())
        if best is None or score < best[0]:
            best = (score, opt, node, state, y)
    assert best is not None
    _, opt, node, state, y = best
    how = {
        "measured": "qd as measured",
        "from_q": "qd re-estimated from q (zero-phase, no drive lag)",
    }[opt]
    why = " (explains the data better than the other)" if len(options) > 1 else ""
    return node, state, y, f"velocity: {how}{why}"


def _set_coefs(model: JointModel, theta: np.ndarray) -> None:
    col = 0
    for t in model.terms:
        k = len(t.coef_names)
        t.coefs = np.asarray(theta[col : col + k], float).copy()
        col += k


def _fit_base(
    model: JointModel, state: Mapping[str, np.ndarray], y: np.ndarray, bounds: list[slice]
) -> tuple[np.ndarray, BlockGram, dict[str, np.ndarray]]:
    """The base columns with ``ig`` from the base's own fitted gravity (a few passes)."""
    s = dict(state)
    s["ig"] = np.zeros(len(y))
    needs_ig = any(
        t.effect in ("load_friction", "coulomb_gravity_poly", "against_gravity")
        for t in model.terms
    )
    for _ in range(IG_PASSES if needs_ig else 1):
        x, _ = model.regressor_matrix(s)
        gram = BlockGram.build(x, y, bounds)
        _set_coefs(model, gram.unscale(gram.fit()))
        s["ig"] = model.gravity_current(s["q"])
    x, _ = model.regressor_matrix(s)
    gram = BlockGram.build(x, y, bounds)
    _set_coefs(model, gram.unscale(gram.fit()))
    s["ig"] = model.gravity_current(s["q"])
    return x, gram, s


def _tune_base(
    model: JointModel, state: Mapping[str, np.ndarray], y: np.ndarray, bounds: list[slice]
) -> None:
    """Shape parameters of base terms that have not been fitted yet (zero coefficients)."""
    for k, t in enumerate(model.terms):
        if t.effect not in ("stribeck", "cogging") or np.any(t.coefs):
            continue
        others = JointModel([u for j, u in enumerate(model.terms) if j != k])
        x, _, s = _fit_base(others, state, y, bounds)
        resid = y - x @ np.concatenate([u.coefs for u in others.terms] or [np.zeros(0)])
        prep = prepare(
            t.effect, Searcher(x, y, s), s, lambda r=resid, q=s["q"]: spatial_spectrum(q, r)
        )
        model.terms[k] = prep.term


def _fit_percent(y: np.ndarray, pred: np.ndarray) -> float:
    den = float(np.linalg.norm(y - y.mean()))
    return 100.0 * (1.0 - float(np.linalg.norm(y - pred)) / den) if den > 0 else float("nan")


def _params(term: Term, coefs: np.ndarray) -> dict[str, float]:
    d = {n: float(c) for n, c in zip(term.coef_names, coefs, strict=True)}
    d.update({k: float(v) for k, v in term.hyper.items() if k != "smooth_rad_s"})
    return d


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
) -> Diagnosis:
    """Diagnose one joint's data against the base model (a fitted model, or effect names).
    Samples at rest (|qd| < ``rest_speed``) are left out: static friction there can take any
    value up to breakaway, so no function of the state predicts the current."""
    given = base if isinstance(base, JointModel) else JointModel.from_effects(base)
    joint, state, y, vel_note = _choose_velocity(
        samples, joint, given, rest_speed, velocity_source, n_blocks, phases
    )
    n_all = len(samples.joint(joint))
    if phases:
        sj = samples.joint(joint)
        n_all = int(
            trim_runs(sj["t"], sj["phase"], phase_mask(sj["phase"], phases), PHASE_TRIM_S).sum()
        )
    at_rest = n_all - len(y)
    n = len(y)
    bounds = block_bounds(n, n_blocks)
    as_stands = None
    if score_as_is and isinstance(base, JointModel):
        pred = given.predict(state)
        as_stands = {
            "rms": float(np.sqrt(np.mean((y - pred) ** 2))),
            "fit_percent": _fit_percent(y, pred),
        }
    model = given.copy()
    unknown = [e for e in model.effects if e not in VOCABULARY]
    _tune_base(model, state, y, bounds)
    x0, g0, s = _fit_base(model, state, y, bounds)
    p0 = x0.shape[1]
    base_cols = list(range(p0))
    base_ho = g0.heldout_sse()
    pred_cv = heldout_predictions(x0, g0.heldout_thetas(), bounds)
    theta0 = np.concatenate([t.coefs for t in model.terms]) if p0 else np.zeros(0)
    r0 = y - x0 @ theta0
    sse0 = float(r0 @ r0)
    base_score = BaseScore(
        terms=model.effects,
        rms=math.sqrt(sse0 / n),
        heldout_rms=math.sqrt(base_ho.sum() / n),
        fit_percent=_fit_percent(y, pred_cv),
        params={f"{t.effect}.{k}": v for t in model.terms for k, v in _params(t, t.coefs).items()},
    )
    spectrum_cache: list[SpatialSpectrum] = []

    def spectrum() -> SpatialSpectrum:
        if not spectrum_cache:
            spectrum_cache.append(spatial_spectrum(s["q"], r0))
        return spectrum_cache[0]

    # --- candidates: shapes, then one Gram with every candidate's columns -------------------
    skipped: dict[str, str] = {}
    prepared: list[Prepared] = []
    searcher = Searcher(x0, y, s)
    shortfall = fit_shortfall(s["i_cmd"], y, s["qd"]) if "i_cmd" in s else None
    for effect in candidates:
        if effect in model.effects:
            continue
        why = skip_reason(effect, s, model.effects, shortfall)
        if why:
            skipped[effect] = why
            continue
        prepared.append(prepare(effect, searcher, s, spectrum, shortfall))
    extras = [p.term.regressors(s) for p in prepared]
    cols_of: list[list[int]] = []
    col = p0
    for e in extras:
        cols_of.append(list(range(col, col + e.shape[1])))
        col += e.shape[1]
    big = g0.extend(x0, extras, y, bounds) if extras else g0
    theta_all = big.unscale(big.fit())
    r_rich = y - x0 @ theta_all[:p0]
    for e, cols in zip(extras, cols_of, strict=True):
        r_rich -= e @ theta_all[cols]
    n_eff = min(effective_samples(r_rich), float(n))
    floor = noise_floor(r_rich, s["t"], bounds)
    at_floor = base_score.heldout_rms <= FLOOR_GATE * floor

    found: list[Candidate] = []
    for prep, cols in zip(prepared, cols_of, strict=True):
        sel = base_cols + cols
        ho = big.heldout_sse(sel)
        sse1 = big.insample_sse(sel)
        theta = big.unscale(big.fit(sel), sel)
        k = len(cols) + prep.n_searched
        ho_rms = math.sqrt(ho.sum() / n)
        gain = 1.0 - ho_rms / base_score.heldout_rms if base_score.heldout_rms > 0 else 0.0
        dbic = n_eff * math.log(max(sse1, 1e-300) / max(sse0, 1e-300)) + k * math.log(n_eff)
        err = (sse0 - sse1) / sse0 if sse0 > 0 else 0.0
        better = int(np.sum(ho < base_ho))
        sig = gain >= MIN_HELDOUT_GAIN and dbic < BIC_THRESHOLD and not at_floor
        params = _params(prep.term, theta[p0:])
        prep.term.coefs = theta[p0:].copy()
        if isinstance(prep.term, VoltageLimit) and not prep.term.unit_loss():
            sig = False  # a shortfall column with any other gain is a speed knee, not back-EMF
            prep.note += (
                f"; lost {-float(prep.term.coefs[0]):.2g} A per A of shortfall, not one for "
                "one: the measured current is consistent with the motion"
            )
        shape = f"; {prep.note}" if prep.note else ""
        evidence = (
            f"{prep.term.effect}: held-out RMS {base_score.heldout_rms:.4g} → {ho_rms:.4g} A "
            f"({100 * gain:+.1f}%), ΔBIC {dbic:.1f} (n_eff {n_eff:.0f}), explains "
            f"{100 * err:.1f}% of the residual variance, better on {better}/{len(ho)} blocks"
            f"{shape}{'' if sig else ' — not significant'}"
        )
        found.append(
            Candidate(
                prep.term.effect, ho_rms, gain, dbic, sig, params, evidence, err, better, prep.term
            )
        )
    order = sorted(range(len(found)), key=lambda j: found[j].heldout_rms)
    found = [found[j] for j in order]
    cols_of = [cols_of[j] for j in order]
    verdict = next((c.effect for c in found if c.significant), "none")

    warnings = [f"{e} is not in the effect vocabulary; it is kept in the base" for e in unknown]
    warnings.append(vel_note)
    if at_rest:
        warnings.append(
            f"{at_rest} samples at rest (|qd| < {rest_speed:g} rad/s) left out: static friction "
            "there is indeterminate"
        )
    if at_floor:
        warnings.append(
            f"the base model's held-out RMS is within {FLOOR_GATE:g}× the noise floor: "
            "nothing left for a candidate to explain"
        )
    warnings += _base_separation(model, g0)
    then: list[str] = []
    if verdict != "none":
        vi = next(j for j, c in enumerate(found) if c.effect == verdict)
        with_v = base_cols + cols_of[vi]
        sse_v = big.insample_sse(with_v)
        ho_v = math.sqrt(big.heldout_sse(with_v).sum() / n)
        top = found[vi]
        for j, c in enumerate(found):
            if j == vi or not c.significant:
                continue
            sel = with_v + cols_of[j]
            sse2 = big.insample_sse(sel)
            ho2 = math.sqrt(big.heldout_sse(sel).sum() / n)
            k = len(cols_of[j])
            dbic2 = n_eff * math.log(max(sse2, 1e-300) / max(sse_v, 1e-300)) + k * math.log(n_eff)
            gain2 = 1.0 - ho2 / ho_v if ho_v > 0 else 0.0
            if gain2 >= MIN_HELDOUT_GAIN and dbic2 < BIC_THRESHOLD:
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
    spec = spectrum_cache[0] if spectrum_cache else None
    peak = {}
    if spec is not None and len(spec.power) > 3:
        c_pk, ratio = spec.peak()
        peak = {
            "cycles_per_rev": c_pk,
            "ratio": ratio,
            "resolution": spec.resolution,
            "max_cycles_per_rev": spec.max_cycles,
        }
    return Diagnosis(
        joint=joint,
        samples=n,
        base=base_score,
        noise_floor=floor,
        n_eff=n_eff,
        where=regimes(s, y - pred_cv, s["ig"] if "gravity" in model.effects else None),
        candidates=found,
        verdict=verdict,
        warnings=warnings,
        skipped=skipped,
        as_stands=as_stands,
        then=then,
        cogging_peak=peak,
        shortfall=shortfall,
        t=s["t"],
        measured=y,
        predicted=pred_cv,
        state={k: v for k, v in s.items() if k != "t"},
        ig=s["ig"],
        spectrum=spec,
        fitted_base=model,
    )


def _base_separation(model: JointModel, gram: BlockGram) -> list[str]:
    """Base terms whose columns this data cannot tell apart (uncentred cosine of the columns)."""
    g = gram.gram.sum(axis=0)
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


def heldout_score(
    samples: Samples,
    model: JointModel,
    joint: int | None = None,
    rest_speed: float = REST_SPEED,
) -> BaseScore:
    """Held-out RMS and fit % of ``model``'s structure on ``samples`` (its shape parameters
    kept, its linear coefficients refitted per held-out block): what ``fit`` records in each
    model-file version and what ``compare`` ranks."""
    return diagnose(samples, model, joint, candidates=(), rest_speed=rest_speed).base


def analysis_state(
    samples: Samples,
    model: JointModel | Sequence[str],
    joint: int | None = None,
    rest_speed: float = REST_SPEED,
    velocity_source: str = "auto",
    phases: Sequence[str] | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The state and measured current exactly as ``diagnose`` sees them (rest samples out, the
    better velocity chosen), for refitting a model on the same footing."""
    m = model if isinstance(model, JointModel) else JointModel.from_effects(model)
    _, state, y, _ = _choose_velocity(
        samples, joint, m, rest_speed, velocity_source, DEFAULT_BLOCKS, phases
    )
    state.pop("t", None)
    state.pop("ig", None)
    return state, y
