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
COMBINATION_UNEXPLAINED = 1e-4  # a column 99.99% explained by the others (VIF > 10⁴)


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
    """Plain-words warnings for terms whose regressors this data cannot tell apart: pairs whose
    columns point the same way (uncentred cosine, the geometry least squares sees: no implicit
    intercept), and columns that are nearly a combination of all the other terms' columns."""
    out: list[str] = []
    n, p = x.shape
    if n < 3 or p < 2:
        return out
    owner = np.empty(p, int)
    for k, sl in enumerate(slices):
        owner[sl] = k
    norms = np.sqrt(np.sum(x**2, axis=0))
    live = norms > 0
    u = np.zeros_like(x)
    u[:, live] = x[:, live] / norms[live]
    cos = np.abs(u.T @ u)
    flagged: set[int] = set()
    for i in range(p):
        for j in range(i + 1, p):
            if owner[i] != owner[j] and live[i] and live[j] and cos[i, j] > SEPARATION_CORR:
                flagged |= {i, j}
                out.append(
                    f"{names[i]} and {names[j]} cannot be separated by this data "
                    f"(regressors {100 * cos[i, j]:.1f}% alike): their split is arbitrary"
                )
    for i in np.flatnonzero(live):
        others = live & (owner != owner[i])
        if i in flagged or not others.any():
            continue
        coef, *_ = np.linalg.lstsq(u[:, others], u[:, i], rcond=None)
        unexplained = float(np.sum((u[:, i] - u[:, others] @ coef) ** 2))
        if unexplained < COMBINATION_UNEXPLAINED:
            out.append(
                f"{names[i]} is nearly a combination of the other terms on this data "
                f"({100 * (1 - unexplained):.1f}% explained by them): its value is unreliable"
            )
    return out
