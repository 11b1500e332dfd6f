"""Contiguous chunks of time, dealt round the folds of held-out scoring.

At 1 kHz neighbouring residuals are nearly equal, so a random-row split scores the model on
samples it has all but seen: held-out figures here come from blocked cross-validation. But one
contiguous block per fold extrapolates wherever the experiment runs in order: a sweep that climbs
to its fastest cruise spends its last tenth of time on it, and the fold holding that tenth out is
scored by a fit that never saw that speed (a true cubic drag scored −269% held-out that way). So
the data is cut into ``per_fold`` × ``n_folds`` contiguous chunks, and chunk c goes to fold
c mod ``n_folds``: each fold holds out chunks spread over the whole session (it interpolates),
each chunk is still long enough that its neighbours' errors are not its own. Each fold is
predicted by the model trained on all the other folds; the held-out RMS pools every prediction,
and consistency is counted over the chunks (apart in time).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np

DEFAULT_BLOCKS = 10  # folds
CHUNKS_PER_FOLD = 4
MIN_BLOCK_SAMPLES = 20


def block_bounds(n: int, n_blocks: int = DEFAULT_BLOCKS) -> list[slice]:
    """``n_blocks`` contiguous slices of nearly equal length covering 0..n (fewer when short)."""
    k = max(2, min(n_blocks, n // MIN_BLOCK_SAMPLES))
    if n < 2 * MIN_BLOCK_SAMPLES:
        raise ValueError(
            f"{n} samples is too few for held-out blocks (need {2 * MIN_BLOCK_SAMPLES})"
        )
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def block_index(n: int, bounds: Sequence[slice]) -> np.ndarray:
    """The block number of every sample."""
    out = np.empty(n, dtype=np.int32)
    for b, sl in enumerate(bounds):
        out[sl] = b
    return out


@dataclass(frozen=True)
class Blocks(Sequence[slice]):
    """The chunks (contiguous, in time order) and the fold each belongs to. A sequence of its
    chunks, so it goes wherever a list of block slices does."""

    chunks: tuple[slice, ...]
    fold: np.ndarray  # (len(chunks),) fold number of every chunk
    n: int

    @property
    def n_folds(self) -> int:
        return int(self.fold.max()) + 1

    def __len__(self) -> int:
        return len(self.chunks)

    @overload
    def __getitem__(self, i: int) -> slice: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[slice]: ...
    def __getitem__(self, i: int | slice) -> slice | Sequence[slice]:
        return self.chunks[i]

    def time_blocks(self) -> list[slice]:
        """One contiguous stretch per fold, as plain blocks cut the record: for what needs
        long stretches of time (the noise floor's spectrum), not for scoring."""
        return block_bounds(self.n, self.n_folds)


def held_out_blocks(
    n: int, n_folds: int = DEFAULT_BLOCKS, per_fold: int = CHUNKS_PER_FOLD
) -> Blocks:
    """``n`` rows cut into about ``per_fold`` × ``n_folds`` chunks dealt round the folds
    (fewer chunks per fold when the record is short; never a chunk under
    ``MIN_BLOCK_SAMPLES``)."""
    folds = len(block_bounds(n, n_folds))  # the same fold count plain blocks would give
    per = max(1, min(per_fold, n // (MIN_BLOCK_SAMPLES * folds)))
    chunks = block_bounds(n, folds * per)
    fold = np.arange(len(chunks)) % folds
    return Blocks(tuple(chunks), fold, n)


def folds_of(bounds: Sequence[slice]) -> np.ndarray:
    """The fold of every block: a ``Blocks``' own, or one fold per plain block."""
    return bounds.fold if isinstance(bounds, Blocks) else np.arange(len(bounds))
