"""The one least-squares solver: block normal equations, for fitting and held-out scoring.

Every candidate model is the base model plus a few columns, so the costly part, XᵀX over a million
rows, is done once per block (a chunk of time, ``firmware_py.estimation.blocks``); each model is
then a small solve on a sub-matrix. For the fold that holds out blocks F, training is the sum over
the blocks of the other folds; the held-out SSE of each block b in F follows from its own Gram
matrix: SSE_b = yᵀy − 2θᵀXᵀy + θᵀXᵀXθ. Columns are scaled to unit RMS first so
the small solves stay well conditioned. ``fit`` (one block: the final coefficients and their
standard errors), ``diagnose`` and ``compare`` all solve through it; ``fit_structure`` handles
the terms that see the model's own gravity current (``Term.uses_ig``) by refitting in passes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from firmware_py.estimation.blocks import folds_of
from firmware_py.model.model import JointModel
from firmware_py.model.terms import Gravity, Group

IG_PASSES = 3  # gravity-dependent friction sees the fitted gravity current: passes to settle it

RIDGE = 1e-10  # relative: keeps a solve defined when a column has no excitation


@dataclass
class BlockGram:
    """Per-block XᵀX, Xᵀy and yᵀy for standardised columns."""

    gram: np.ndarray  # (B, P, P)
    xty: np.ndarray  # (B, P)
    yty: np.ndarray  # (B,)
    counts: np.ndarray  # (B,)
    scale: np.ndarray  # (P,) column RMS over all rows
    fold: np.ndarray  # (B,) the fold of every block: held out together

    @classmethod
    def build(cls, x: np.ndarray, y: np.ndarray, bounds: Sequence[slice]) -> BlockGram:
        scale = np.sqrt(np.mean(x * x, axis=0)) if x.shape[1] else np.zeros(0)
        scale = np.where(scale > 0, scale, 1.0)
        return cls.from_scaled(x / scale, y, bounds, scale)

    @classmethod
    def from_scaled(
        cls, xs: np.ndarray, y: np.ndarray, bounds: Sequence[slice], scale: np.ndarray
    ) -> BlockGram:
        """``build``'s blocks from the columns already divided by their RMS ``scale``."""
        p = xs.shape[1]
        gram = np.empty((len(bounds), p, p))
        xty = np.empty((len(bounds), p))
        yty = np.empty(len(bounds))
        counts = np.empty(len(bounds))
        for b, sl in enumerate(bounds):
            xb, yb = xs[sl], y[sl]
            gram[b] = xb.T @ xb
            xty[b] = xb.T @ yb
            yty[b] = yb @ yb
            counts[b] = len(yb)
        return cls(gram, xty, yty, counts, scale, folds_of(bounds))

    def extend(
        self, x: np.ndarray, extras: Sequence[np.ndarray], y: np.ndarray, bounds: Sequence[slice]
    ) -> BlockGram:
        """This Gram with the column groups ``extras`` appended (``x``: the matrix it was built
        from). Works block by block, so no n × P matrix of every column is ever made."""
        sc = np.concatenate([np.sqrt(np.mean(e * e, axis=0)) for e in extras])
        sc = np.where(sc > 0, sc, 1.0)
        p, k = x.shape[1], len(sc)
        offsets = np.cumsum([0] + [e.shape[1] for e in extras])
        B = len(bounds)
        gram = np.zeros((B, p + k, p + k))
        gram[:, :p, :p] = self.gram
        xty = np.zeros((B, p + k))
        xty[:, :p] = self.xty
        for b, sl in enumerate(bounds):
            eb = np.empty((sl.stop - sl.start, k))
            for e, a, b_ in zip(extras, offsets[:-1], offsets[1:], strict=True):
                eb[:, a:b_] = e[sl]
            eb /= sc
            cross = (x[sl] / self.scale).T @ eb
            gram[b, :p, p:] = cross
            gram[b, p:, :p] = cross.T
            gram[b, p:, p:] = eb.T @ eb
            xty[b, p:] = eb.T @ y[sl]
        return BlockGram(
            gram,
            xty,
            self.yty.copy(),
            self.counts.copy(),
            np.concatenate([self.scale, sc]),
            self.fold,
        )

    @property
    def n_cols(self) -> int:
        return self.gram.shape[1]

    # --- solves ---------------------------------------------------------------------------
    @staticmethod
    def _solve(g: np.ndarray, h: np.ndarray) -> np.ndarray:
        if g.shape[0] == 0:
            return np.zeros(0)
        ridge = RIDGE * max(float(np.trace(g)) / g.shape[0], 1e-300)
        theta, *_ = np.linalg.lstsq(g + ridge * np.eye(g.shape[0]), h, rcond=None)
        return theta

    def fit(
        self, cols: Sequence[int] | None = None, blocks: np.ndarray | None = None
    ) -> np.ndarray:
        """Scaled coefficients on ``cols`` trained on ``blocks`` (a boolean mask; all if None)."""
        c = np.arange(self.n_cols) if cols is None else np.asarray(cols, int)
        m = np.ones(len(self.counts), bool) if blocks is None else blocks
        g = self.gram[m].sum(axis=0)[np.ix_(c, c)]
        h = self.xty[m].sum(axis=0)[c]
        return self._solve(g, h)

    def sse(self, theta: np.ndarray, cols: Sequence[int] | None, blocks: np.ndarray) -> float:
        c = np.arange(self.n_cols) if cols is None else np.asarray(cols, int)
        g = self.gram[blocks].sum(axis=0)[np.ix_(c, c)]
        h = self.xty[blocks].sum(axis=0)[c]
        return max(float(self.yty[blocks].sum() - 2 * theta @ h + theta @ g @ theta), 0.0)

    def insample_sse(self, cols: Sequence[int] | None = None) -> float:
        every = np.ones(len(self.counts), bool)
        return self.sse(self.fit(cols), cols, every)

    def _fold_fits(self, cols: Sequence[int] | None) -> list[np.ndarray]:
        """Per block, the scaled coefficients of the fit on every other fold."""
        out: list[np.ndarray] = [np.zeros(0)] * len(self.counts)
        for f in np.unique(self.fold):
            held = self.fold == f
            theta = self.fit(cols, ~held)
            for b in np.flatnonzero(held):
                out[b] = theta
        return out

    def heldout_sse(self, cols: Sequence[int] | None = None) -> np.ndarray:
        """Held-out SSE of every block, each predicted by the fit on the other folds."""
        out = np.empty(len(self.counts))
        for b, theta in enumerate(self._fold_fits(cols)):
            one = np.zeros(len(self.counts), bool)
            one[b] = True
            out[b] = self.sse(theta, cols, one)
        return out

    def heldout_thetas(self, cols: Sequence[int] | None = None) -> list[np.ndarray]:
        """Per-block coefficients (unscaled) of the fit that leaves that block's fold out."""
        c = np.arange(self.n_cols) if cols is None else np.asarray(cols, int)
        return [theta / self.scale[c] for theta in self._fold_fits(c)]

    def unscale(self, theta: np.ndarray, cols: Sequence[int] | None = None) -> np.ndarray:
        c = np.arange(self.n_cols) if cols is None else np.asarray(cols, int)
        return theta / self.scale[c]


def heldout_predictions(
    x: np.ndarray, thetas: Sequence[np.ndarray], bounds: Sequence[slice]
) -> np.ndarray:
    """Each block's prediction from the fit that did not see it."""
    out = np.empty(x.shape[0])
    for th, sl in zip(thetas, bounds, strict=True):
        out[sl] = x[sl] @ th
    return out


def design(
    model: JointModel, state: Mapping[str, np.ndarray], rows: np.ndarray | None = None
) -> np.ndarray:
    """The model's regressor matrix on ``rows`` of ``state`` (every row when None). Regressors
    are computed on the whole record first: path-dependent terms integrate along all of q."""
    x, _ = model.regressor_matrix(state)
    return x if rows is None else x[rows]


def set_coefs(model: JointModel, theta: np.ndarray) -> None:
    col = 0
    for t in model.terms:
        k = len(t.coef_names)
        t.coefs = np.asarray(theta[col : col + k], float).copy()
        col += k


def _keep_unexcited(model: JointModel, x: np.ndarray, before: list[np.ndarray]) -> None:
    """A term whose columns are all zero on this data (no excitation, or one that never shows
    in the measured current, such as back-EMF) keeps the coefficients it had."""
    col = 0
    for t, old in zip(model.terms, before, strict=True):
        k = len(t.coef_names)
        if k and not np.any(x[:, col : col + k]):
            t.coefs = old.copy()
        col += k


class _Trials:
    """``BlockGram.build(x, y, bounds)`` again and again for one matrix ``x`` of which only the
    columns ``changing`` are rewritten between builds: their squares and scaled values are
    redone, the rest kept, so each build equals a fresh one bit for bit (the same elementwise
    operations, the column means over the same array; a column whose RMS came out otherwise
    than last time, which cannot happen, would rescale every column)."""

    def __init__(
        self, x: np.ndarray, y: np.ndarray, bounds: Sequence[slice], changing: list[slice]
    ) -> None:
        self.x, self.y, self.bounds, self.changing = x, y, bounds, changing
        self.sq = x * x
        self.kept = np.ones(x.shape[1], bool)
        for sl in changing:
            self.kept[sl] = False
        self.scale: np.ndarray | None = None
        self.xs: np.ndarray | None = None

    def build(self) -> BlockGram:
        x, sq = self.x, self.sq
        if not x.shape[1]:
            return BlockGram.build(x, self.y, self.bounds)
        for sl in self.changing:
            sq[:, sl] = x[:, sl] * x[:, sl]
        scale = np.sqrt(np.mean(sq, axis=0))
        scale = np.where(scale > 0, scale, 1.0)
        k = self.kept
        if self.xs is None or not np.array_equal(scale[k], self.scale[k]):  # type: ignore[index]
            self.xs = x / scale
        else:
            for sl in self.changing:
                self.xs[:, sl] = x[:, sl] / scale[sl]
        self.scale = scale
        return BlockGram.from_scaled(self.xs, self.y, self.bounds, scale)


IG_START_ANGLES = 12  # where the link may be vertical: starts of the gravity-current passes


def _best_ig_start(
    model: JointModel,
    s: Mapping[str, np.ndarray],
    y: np.ndarray,
    rows: np.ndarray | None,
    bounds: Sequence[slice],
) -> np.ndarray:
    """The gravity current to start the passes from. Friction that switches with the sign of
    q̇·g (lifting only) is absorbed in part by a fit of gravity without it, which moves the
    angle where gravity changes sign, and passes started there keep that angle. So for a
    single link's a·cos q + b·sin q, starts with the sign change at angles across the data's
    range are tried, each oriented as the gravity fitted without that friction (lifting-only
    friction and lowering-only friction of the opposite sign fit alike, beside Coulomb and
    viscous: the orientation keeps "lifting" lifting), and the one whose first pass fits best
    is kept; that gravity itself is one of them."""
    zero = np.zeros(len(s["q"]))
    grav = [t for t in model.terms if t.group is Group.GRAVITY]
    if len(grav) != 1 or not isinstance(grav[0], Gravity):
        return zero

    # Each trial changes only ig: the matrix ``design`` gives, bit for bit, with the columns
    # of the terms that do not see ig written once and only the others rewritten per trial.
    x_all, slices = model.regressor_matrix(s)
    x = x_all if rows is None else x_all[rows]
    redo = [(t, sl) for t, sl in zip(model.terms, slices, strict=True) if t.uses_ig]
    trials = _Trials(x, y, bounds, [sl for _, sl in redo])

    def first_pass(ig: np.ndarray) -> tuple[float, np.ndarray]:
        si = {**s, "ig": ig}
        for t, sl in redo:
            r = t.regressors(si)
            x[:, sl] = r if rows is None else r[rows]
        gram = trials.build()
        theta = gram.unscale(gram.fit())
        return gram.insample_sse(), theta

    trial = JointModel([t.copy() for t in model.terms])
    best_sse, theta = first_pass(zero)
    set_coefs(trial, theta)
    q = np.asarray(s["q"], float)
    best = trial.gravity_current(q, s)
    qr = q if rows is None else q[rows]
    lo, hi = np.quantile(qr, [0.02, 0.98])
    oriented = best.copy()

    def start(q0: float) -> np.ndarray:
        ig = np.sin(q - q0)
        return ig if float(np.dot(ig, oriented)) >= 0 else -ig

    grid = np.linspace(lo, hi, IG_START_ANGLES)
    costs = [first_pass(start(q0))[0] for q0 in grid]
    k = int(np.argmin(costs))
    if costs[k] < best_sse:  # a switch that sharp needs the angle finer than the grid
        step = grid[1] - grid[0]
        res = minimize_scalar(
            lambda u: first_pass(start(u))[0],
            bounds=(grid[k] - step, grid[k] + step),
            method="bounded",
            options={"xatol": 1e-4},
        )
        q0 = float(res.x) if res.fun < costs[k] else float(grid[k])
        best = start(q0)
    return best


def fit_structure(
    model: JointModel,
    state: Mapping[str, np.ndarray],
    y: np.ndarray,
    rows: np.ndarray | None,
    bounds: Sequence[slice],
) -> tuple[np.ndarray, BlockGram, dict[str, np.ndarray]]:
    """Fit ``model``'s linear coefficients in place on ``rows`` (y is on those rows); returns
    the design on those rows, its block Gram and the full state with ``ig`` (the fitted
    gravity current). Terms that use ``ig`` are refitted until it settles."""
    s = dict(state)
    own_gravity = any(t.group is Group.GRAVITY for t in model.terms)
    if own_gravity or "ig" not in s:  # else: an ig the data brings (seed 000's eq. 19)
        s["ig"] = np.zeros(len(s["q"]))
    passes = IG_PASSES if own_gravity and any(t.uses_ig for t in model.terms) else 1
    kept = [t.coefs.copy() for t in model.terms]
    if passes > 1:
        s["ig"] = _best_ig_start(model, s, y, rows, bounds)
    best: tuple[float, np.ndarray, BlockGram, list[np.ndarray], np.ndarray] | None = None
    for _ in range(passes):
        ig_in = s["ig"]
        x = design(model, s, rows)
        gram = BlockGram.build(x, y, bounds)
        set_coefs(model, gram.unscale(gram.fit()))
        _keep_unexcited(model, x, kept)
        sse = gram.insample_sse() if passes > 1 else 0.0
        if best is not None and sse >= best[0]:
            # a switch as sharp as lifting-only friction can make the passes run away from
            # where the gravity current and the friction agree: keep the best pass
            _, x, gram, coefs, s["ig"] = best
            for t, c in zip(model.terms, coefs, strict=True):
                t.coefs = c
            return x, gram, s
        best = (sse, x, gram, [t.coefs.copy() for t in model.terms], ig_in)
        if own_gravity:
            s["ig"] = model.gravity_current(s["q"], s)
    return x, gram, s
