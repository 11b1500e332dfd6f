"""Least-squares fit of a JointModel's coefficients, with the statistics a user needs to trust it.

The model is linear in its coefficients, so the fit is one ``lstsq`` over the stacked
regressors. Two things make it more than that:
- Terms that depend on the gravity current (load friction, eq. 19, τ_fg) see ``ig`` from the
  previous pass; three passes settle it.
- Nonlinear shape parameters (``Term.hyper_bounds``, e.g. a Stribeck velocity) are found by a
  bounded scalar search (scipy) of the linear fit's SSE, on a log scale.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from firmware_py.model.model import JointModel
from firmware_py.model.terms import Term

State = Mapping[str, np.ndarray]
GRAVITY_PASSES = 3
SEPARATION_CORR = 0.995


@dataclass
class FitResult:
    names: list[str]  # "effect.coef"
    coefs: np.ndarray
    stderr: np.ndarray
    sse: float
    r2: float
    rms: float
    cond: float
    n: int
    warnings: list[str] = field(default_factory=list)

    def table(self) -> str:
        lines = [f"{'parameter':<40} {'value':>12} {'std err':>10}"]
        for n, c, s in zip(self.names, self.coefs, self.stderr, strict=True):
            lines.append(f"{n:<40} {c:12.6g} {s:10.3g}")
        lines.append(
            f"n = {self.n}, SSE = {self.sse:.5g} A², R² = {self.r2:.4f}, "
            f"RMS residual = {self.rms:.4g} A, condition number = {self.cond:.3g}"
        )
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def as_json(self) -> dict[str, object]:
        return {
            "params": {
                n: {"value": float(c), "stderr": float(s)}
                for n, c, s in zip(self.names, self.coefs, self.stderr, strict=True)
            },
            "sse": self.sse,
            "r2": self.r2,
            "rms": self.rms,
            "cond": self.cond,
            "n": self.n,
            "warnings": self.warnings,
        }


def _solve(model: JointModel, s: State, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """One linear solve with ``ig`` from the current gravity coefficients; sets the coefs."""
    x, slices = model.regressor_matrix(model.with_ig(s))
    if x.shape[1] == 0:
        return x, np.zeros(0), float(np.sum(y**2))
    scale = np.sqrt(np.mean(x**2, axis=0))
    scale[scale == 0] = 1.0
    theta, *_ = np.linalg.lstsq(x / scale, y, rcond=None)
    theta = theta / scale
    for t, sl in zip(model.terms, slices, strict=True):
        t.coefs = theta[sl].copy()
    r = y - x @ theta
    return x, theta, float(r @ r)


def solve_linear(model: JointModel, s: State, y: np.ndarray) -> float:
    """Fit the linear coefficients (gravity passes included); returns the SSE."""
    needs_ig = any("ig" in _needs(t) for t in model.terms)
    sse = 0.0
    for _ in range(GRAVITY_PASSES if needs_ig else 1):
        _, _, sse = _solve(model, s, y)
    return sse


def _needs(t: Term) -> set[str]:
    return (
        {"ig"}
        if t.effect in ("load_friction", "coulomb_gravity_poly", "against_gravity")
        else set()
    )


def search_bounds(t: Term) -> dict[str, tuple[float, float]]:
    """Where to search each nonlinear parameter. A cogging period is refined locally around its
    spectral estimate (the SSE is far too spiky in the period for a global search)."""
    if t.effect == "cogging":
        c = t.hyper["cycles_per_rev"]
        return {"cycles_per_rev": (0.995 * c, 1.005 * c)}
    return dict(t.hyper_bounds)


def _search_hyper(model: JointModel, s: State, y: np.ndarray) -> None:
    for t in model.terms:
        for name, (lo, hi) in search_bounds(t).items():
            log = lo > 0 and hi / lo > 10

            def sse_at(u: float, t: Term = t, name: str = name, log: bool = log) -> float:
                t.hyper[name] = math.exp(u) if log else u
                return solve_linear(model, s, y)

            a, b = (math.log(lo), math.log(hi)) if log else (lo, hi)
            grid = np.linspace(a, b, 13)
            costs = [sse_at(u) for u in grid]
            k = int(np.argmin(costs))
            lo_u, hi_u = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
            res = minimize_scalar(sse_at, bounds=(lo_u, hi_u), method="bounded")
            best = res.x if res.fun <= costs[k] else grid[k]
            t.hyper[name] = math.exp(best) if log else best


def fit(model: JointModel, s: State, y: np.ndarray, search: bool = True) -> FitResult:
    """Fit ``model`` in place to measured current ``y`` on state ``s`` and report."""
    y = np.asarray(y, float)
    if search:
        _search_hyper(model, s, y)
    solve_linear(model, s, y)
    x, slices = model.regressor_matrix(model.with_ig(s))
    theta = np.concatenate([t.coefs for t in model.terms]) if model.terms else np.zeros(0)
    r = y - x @ theta
    n, p = x.shape
    sse = float(r @ r)
    sst = float(np.sum((y - y.mean()) ** 2))
    names = [f"{t.effect}.{c}" for t in model.terms for c in t.coef_names]
    warnings: list[str] = []
    stderr = np.full(p, np.nan)
    cond = math.inf
    if p:
        col_scale = np.sqrt(np.mean(x**2, axis=0))
        dead = col_scale == 0
        for k in np.flatnonzero(dead):
            warnings.append(f"{names[k]} has no excitation in this data: it stays at 0")
        xs = x[:, ~dead] / col_scale[~dead]
        sv = np.linalg.svd(xs, compute_uv=False)
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
        sigma2 = sse / max(n - p, 1)
        try:
            cov = np.linalg.pinv(xs.T @ xs) * sigma2
            stderr[~dead] = np.sqrt(np.clip(np.diag(cov), 0, None)) / col_scale[~dead]
        except np.linalg.LinAlgError:
            pass
        warnings += separation_warnings(model, x, slices, names)
    return FitResult(
        names=names,
        coefs=theta,
        stderr=stderr,
        sse=sse,
        r2=1.0 - sse / sst if sst > 0 else float("nan"),
        rms=math.sqrt(sse / n) if n else float("nan"),
        cond=cond,
        n=n,
        warnings=warnings,
    )


def separation_warnings(
    model: JointModel, x: np.ndarray, slices: list[slice], names: list[str]
) -> list[str]:
    """Plain-words warnings for pairs of terms whose regressors this data cannot tell apart."""
    out = []
    if x.shape[0] < 3:
        return out
    xc = x - x.mean(axis=0)
    raw = np.sqrt(np.sum(x**2, axis=0))
    norms = np.sqrt(np.sum(xc**2, axis=0))
    for i in range(x.shape[1]):
        for j in range(i + 1, x.shape[1]):
            ti = next(k for k, sl in enumerate(slices) if sl.start <= i < sl.stop)
            tj = next(k for k, sl in enumerate(slices) if sl.start <= j < sl.stop)
            if ti == tj or raw[i] == 0 or raw[j] == 0:
                continue
            # uncentred cosine: a constant column is not "uncorrelated" with a near-constant one
            c = abs(float(x[:, i] @ x[:, j]) / (raw[i] * raw[j]))
            if norms[i] > 0 and norms[j] > 0:
                c = max(c, abs(float(xc[:, i] @ xc[:, j]) / (norms[i] * norms[j])))
            if c > SEPARATION_CORR:
                out.append(
                    f"{names[i]} and {names[j]} cannot be separated by this data "
                    f"(regressors {100 * c:.1f}% alike): their split is arbitrary"
                )
    return out
