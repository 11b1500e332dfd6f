"""The one significance gate: is an added term real?

A term is kept only if BOTH hold:
- its held-out RMS (folds of time chunks, each predicted by the fit on the other folds:
  ``firmware_py.estimation.blocks``) falls by at least ``MIN_HELDOUT_GAIN``, or by at least
  ``SMALL_HELDOUT_GAIN`` on nearly every chunk (``CONSISTENT_BLOCKS``: a small gain must hold
  across the session; a sign test at p < 0.001 for 40 chunks): an effect that only fits the
  training folds fails here;
- ΔBIC, computed on the *effective* sample size n_eff (the residual's autocorrelation time
  divides n), is below ``BIC_THRESHOLD``: thousands of autocorrelated 1 kHz rows would make any
  extra column look real on the raw n.
The noise floor never overrides this gate: a candidate that passes both is reported as found.
"""

from __future__ import annotations

import math

MIN_HELDOUT_GAIN = 0.03  # fractional drop of held-out RMS
SMALL_HELDOUT_GAIN = 0.01  # a smaller drop counts only when it is consistent:
CONSISTENT_BLOCKS = 0.8  # better on at least this share of the held-out blocks
BIC_THRESHOLD = -10.0  # "very strong" evidence on the Kass–Raftery scale


def delta_bic(sse0: float, sse1: float, k: int, n_eff: float) -> float:
    """BIC(with) − BIC(without) for ``k`` extra parameters, on ``n_eff`` effective samples."""
    return n_eff * math.log(max(sse1, 1e-300) / max(sse0, 1e-300)) + k * math.log(n_eff)


def heldout_gain(before_rms: float, after_rms: float) -> float:
    return 1.0 - after_rms / before_rms if before_rms > 0 else 0.0


def passes(gain: float, dbic: float, blocks_better: int = 0, blocks: int = 1) -> bool:
    consistent = gain >= SMALL_HELDOUT_GAIN and blocks_better >= CONSISTENT_BLOCKS * blocks
    return (gain >= MIN_HELDOUT_GAIN or consistent) and dbic < BIC_THRESHOLD
