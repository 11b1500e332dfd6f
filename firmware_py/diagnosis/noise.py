"""How much of the residual is noise: the noise floor and the effective sample size.

Noise floor: the residual power above the mechanical bandwidth. Every effect in the vocabulary
lives below ~25 Hz in time (the joint cannot move faster), while sensor noise and the current
loop's jitter spread over the whole band, and are often coloured by the drive's filters, so a
plain first difference would understate them. The residual of the richest model is high-passed
at ``NOISE_CUTOFF_HZ`` (zero phase) and its power scaled up by the share of a white spectrum the
filter removed. ``difference_sigma`` (first differences, MAD) is kept as the white-noise view.

Effective sample size: residuals at 1 kHz are autocorrelated, so n rows hold far fewer independent
errors. n_eff = n / τ with τ the integrated autocorrelation time of the residual (summed until
the autocorrelation first falls below zero): the decimation to the residual's own bandwidth.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
from scipy.signal import butter, sosfiltfilt

from firmware_py.data.derivative import segments

MAD_TO_SIGMA = 1.482602218505602
NOISE_CUTOFF_HZ = 25.0
MAX_ACF_SAMPLES = 1 << 20


def noise_floor(
    residual: np.ndarray, t: np.ndarray, bounds: Sequence[slice] | None = None
) -> float:
    """RMS [A] of the residual above the mechanical bandwidth, scaled to the whole band."""
    r = np.asarray(residual, float)
    t = np.asarray(t, float)
    parts = []
    for b in bounds or [slice(0, len(r))]:
        off = b.start or 0
        parts += [slice(off + s.start, off + s.stop) for s in segments(t[b])]
    power, count = 0.0, 0
    for sl in parts:
        rr, tt = r[sl], t[sl]
        if len(rr) < 64:
            continue
        fs = float(np.round(1.0 / float(np.median(np.diff(tt))), 3))
        fc = min(NOISE_CUTOFF_HZ, 0.25 * fs)
        sos = _highpass(fc / (fs / 2))
        hf = sosfiltfilt(sos, rr)
        keep = 1.0 - fc / (fs / 2)
        power += float(hf @ hf) / keep
        count += len(hf)
    if count == 0:
        return difference_sigma(r)
    return math.sqrt(power / count)


@functools.lru_cache(maxsize=16)
def _highpass(wn: float) -> np.ndarray:
    return butter(4, wn, btype="highpass", output="sos")


def difference_sigma(residual: np.ndarray, bounds: Sequence[slice] | None = None) -> float:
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
