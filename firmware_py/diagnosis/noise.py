"""How much of the residual is noise: the noise floor and the effective sample size.

Noise floor: a model-free estimate from first differences. Every effect in the vocabulary is
smooth at the sample rate (or steps rarely, at velocity reversals), while sensor noise changes
from one sample to the next, so var(Δr) ≈ 2σ². The median absolute deviation keeps the rare steps
out. It is computed on the residual of the richest model, so little signal is left to leak in.

Effective sample size: residuals at 1 kHz are autocorrelated, so n rows hold far fewer independent
errors. n_eff = n / τ with τ the integrated autocorrelation time of the residual (summed until
the autocorrelation first falls below zero): the decimation to the residual's own bandwidth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

MAD_TO_SIGMA = 1.482602218505602
MAX_ACF_SAMPLES = 1 << 20


def noise_floor(residual: np.ndarray, bounds: Sequence[slice] | None = None) -> float:
    """Robust σ of the white part of ``residual`` [A], from first differences within blocks."""
    r = np.asarray(residual, float)
    parts = [np.diff(r[sl]) for sl in bounds] if bounds else [np.diff(r)]
    d = np.concatenate(parts) if parts else np.zeros(0)
    if len(d) < 2:
        return float("nan")
    mad = float(np.median(np.abs(d - np.median(d))))
    return MAD_TO_SIGMA * mad / math.sqrt(2.0)


def autocorrelation(residual: np.ndarray, max_lag: int) -> np.ndarray:
    """Sample autocorrelation ρ_0..ρ_max_lag (FFT; long inputs use their first 2^20 rows)."""
    r = np.asarray(residual, float)[:MAX_ACF_SAMPLES]
    r = r - r.mean()
    n = len(r)
    if n < 2 or not np.any(r):
        return np.concatenate([[1.0], np.zeros(max_lag)])
    size = 1 << int(math.ceil(math.log2(2 * n)))
    f = np.fft.rfft(r, size)
    acf = np.fft.irfft(f * np.conj(f), size)[: max_lag + 1]
    return acf / acf[0]


def correlation_time(residual: np.ndarray, max_lag: int = 5000) -> float:
    """Integrated autocorrelation time τ ≥ 1 [samples]."""
    rho = autocorrelation(residual, min(max_lag, max(len(residual) // 4, 1)))
    neg = np.flatnonzero(rho[1:] <= 0)
    k = int(neg[0]) if len(neg) else len(rho) - 1
    return max(1.0, 1.0 + 2.0 * float(np.sum(rho[1 : k + 1])))


def effective_samples(residual: np.ndarray) -> float:
    return max(len(residual) / correlation_time(residual), 2.0)
