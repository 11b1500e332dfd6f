"""Block normal equations: score many nested linear models on held-out blocks in one pass.

Every candidate model is the base model plus a few columns, so the costly part, XᵀX over a million
rows, is done once per block; each model is then a small solve on a sub-matrix. For the fold that
holds out block b, training is the sum over the other blocks; the held-out SSE of block b follows
from its own Gram matrix: SSE_b = yᵀy − 2θᵀXᵀy + θᵀXᵀXθ. Columns are scaled to unit RMS first so
the small solves stay well conditioned. This is the same least squares as
``firmware_py.model.fit`` (which gives standard errors and the final coefficients); here it is
only the engine for comparing structures quickly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

RIDGE = 1e-10  # relative: keeps a solve defined when a column has no excitation


@dataclass
class BlockGram:
    """Per-block XᵀX, Xᵀy and yᵀy for standardised columns."""

    gram: np.ndarray  # (B, P, P)
    xty: np.ndarray  # (B, P)
    yty: np.ndarray  # (B,)
    counts: np.ndarray  # (B,)
    scale: np.ndarray  # (P,) column RMS over all rows

    @classmethod
    def build(cls, x: np.ndarray, y: np.ndarray, bounds: Sequence[slice]) -> BlockGram:
        scale = np.sqrt(np.mean(x * x, axis=0)) if x.shape[1] else np.zeros(0)
        scale = np.where(scale > 0, scale, 1.0)
        xs = x / scale
        p = x.shape[1]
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
        return cls(gram, xty, yty, counts, scale)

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
            gram, xty, self.yty.copy(), self.counts.copy(), np.concatenate([self.scale, sc])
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

    def heldout_sse(self, cols: Sequence[int] | None = None) -> np.ndarray:
        """Held-out SSE of every block, each predicted by the fit on all the others."""
        out = np.empty(len(self.counts))
        for b in range(len(self.counts)):
            train = np.ones(len(self.counts), bool)
            train[b] = False
            theta = self.fit(cols, train)
            out[b] = self.sse(theta, cols, ~train)
        return out

    def heldout_thetas(self, cols: Sequence[int] | None = None) -> list[np.ndarray]:
        """Per-block coefficients (unscaled) of the fit that leaves that block out."""
        c = np.arange(self.n_cols) if cols is None else np.asarray(cols, int)
        out = []
        for b in range(len(self.counts)):
            train = np.ones(len(self.counts), bool)
            train[b] = False
            out.append(self.fit(c, train) / self.scale[c])
        return out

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
