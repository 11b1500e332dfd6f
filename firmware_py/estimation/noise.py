"""How much of the residual is noise: the noise floor and the effective sample size.

Noise floor: the RMS of the part of the residual no function of the state could explain. It is
estimated where structure is slowest: on the contiguous stretches at the lowest speeds (and at
rest), where every mechanical effect (friction, ripple, cogging: functions of q and q̇) changes
slowly in time, so the upper part of the residual's spectrum there is noise alone. Three steps:
1. the residual's power spectrum (Welch) on those stretches;
2. spectral lines removed (bins far above the running median: ripple at a constant speed);
3. a first-order autoregressive spectrum σ²/|1 − ρ·e^(−iω)|² fitted to the band above
   ``BAND_START`` of Nyquist, and integrated over the whole band: coloured (low-pass) sensor
   noise is then counted in full instead of being taken for white, and the estimate does not
   depend on the sample rate (100 Hz to 10 kHz alike). White noise gives ρ ≈ 0.
``difference_sigma`` (first differences, MAD) is kept as the white-noise view.

Effective sample size: residuals at 1 kHz are autocorrelated, so n rows hold far fewer independent
errors. n_eff = n / τ with τ the integrated autocorrelation time of the residual (summed until
the autocorrelation first falls below zero): the decimation to the residual's own bandwidth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import welch

from firmware_py.data.derivative import segments

MAD_TO_SIGMA = 1.482602218505602
MAX_ACF_SAMPLES = 1 << 20
SEGMENT = 256  # samples per Welch segment
SLOW_QUANTILE = 0.3  # the slowest 30% of the rows carry the estimate
MIN_SLOW_ROWS = 4 * SEGMENT
BAND_START = 0.2  # the fit uses the spectrum above 20% of Nyquist
LINE_WINDOW = 15  # bins of the running median that spectral lines are judged against
LINE_FACTOR = 4.0  # a bin this far above the running median is a line, not noise
RHO_GRID = np.linspace(-0.9, 0.98, 95)
EULER_GAMMA_WELCH = 0.0  # Welch averages many segments: the log bias is negligible


def noise_floor(
    residual: np.ndarray,
    t: np.ndarray,
    bounds: Sequence[slice] | None = None,
    speed: np.ndarray | None = None,
) -> float:
    """RMS [A] of the residual's noise: an AR(1) spectrum fitted above ``BAND_START`` of
    Nyquist on the slowest stretches (``speed`` = |q̇| per row; all rows when None), lines
    removed, integrated over the whole band. Never above the residual's own RMS: noise is a
    part of the residual (the spectrum of the slow stretches, extrapolated, can say more)."""
    r = np.asarray(residual, float)
    rms = float(np.sqrt(np.mean((r - r.mean()) ** 2))) if len(r) else 0.0
    t = np.asarray(t, float)
    parts = []
    for b in bounds or [slice(0, len(r))]:
        off = b.start or 0
        parts += [slice(off + s.start, off + s.stop) for s in segments(t[b])]
    if speed is not None:
        parts = _slow_stretches(parts, np.abs(np.asarray(speed, float)))
    psd, fs = _mean_psd(r, t, parts)
    if psd is None:
        return min(difference_sigma(r), rms)
    return min(_ar1_rms(psd, fs), rms)


def _slow_stretches(parts: list[slice], speed: np.ndarray) -> list[slice]:
    """The runs (within ``parts``) where |q̇| is in its lowest ``SLOW_QUANTILE``, if they hold
    enough rows for a spectrum; otherwise ``parts`` unchanged."""
    idx = np.concatenate([np.arange(p.start, p.stop) for p in parts]) if parts else np.zeros(0)
    if len(idx) == 0:
        return parts
    limit = float(np.quantile(speed[idx], SLOW_QUANTILE))
    out: list[slice] = []
    for p in parts:
        slow = speed[p] <= limit
        edges = np.flatnonzero(np.diff(np.r_[0, slow.astype(np.int8), 0]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if b - a >= SEGMENT:
                out.append(slice(p.start + int(a), p.start + int(b)))
    return out if sum(s.stop - s.start for s in out) >= MIN_SLOW_ROWS else parts


def _mean_psd(r: np.ndarray, t: np.ndarray, parts: list[slice]) -> tuple[np.ndarray | None, float]:
    """Welch PSD averaged over ``parts`` (each detrended), at the median sample rate."""
    total, weight, fs_all = None, 0, []
    for sl in parts:
        rr, tt = r[sl], t[sl]
        if len(rr) < SEGMENT:
            continue
        fs = 1.0 / float(np.median(np.diff(tt)))
        fs_all.append(fs)
        _, p = welch(rr, fs=1.0, nperseg=SEGMENT, detrend="constant")
        total = p * len(rr) if total is None else total + p * len(rr)
        weight += len(rr)
    if total is None:
        return None, math.nan
    return total / weight, float(np.median(fs_all))


def _ar1_rms(psd: np.ndarray, fs: float) -> float:
    """Fit σ_e²/|1 − ρe^(−iω)|² to ``psd`` (one-sided, per unit of normalised frequency)
    above ``BAND_START`` of Nyquist with lines removed; the RMS it integrates to."""
    f = np.linspace(0.0, 0.5, len(psd))
    band = f >= BAND_START * 0.5
    p, fb = psd[band], f[band]
    med = median_filter(p, size=LINE_WINDOW, mode="nearest")
    ok = p <= LINE_FACTOR * med
    p, fb = p[ok], fb[ok]
    if len(p) < 4 or not np.all(np.isfinite(p)) or np.max(p) <= 0:
        return math.sqrt(max(float(np.sum(psd)) / len(psd) * 0.5, 0.0) * 2.0)
    best = (math.inf, 0.0, 0.0)
    logp = np.log(np.maximum(p, 1e-300))
    for rho in RHO_GRID:
        shape = 1.0 / (1.0 - 2.0 * rho * np.cos(2 * np.pi * fb) + rho * rho)
        c = float(np.mean(logp - np.log(shape)))  # log σ² in the log domain (robust to scale)
        err = float(np.mean((logp - np.log(shape) - c) ** 2))
        if err < best[0]:
            best = (err, rho, c)
    _, rho, c = best
    # one-sided Welch density at fs = 1: S(f) = 2σ_e²/|1 − ρe^(−i2πf)|²; the log-domain mean
    # of a χ²₂-like periodogram sits below the mean by Euler's γ
    sigma_e2 = math.exp(c + EULER_GAMMA_WELCH) / 2.0
    return math.sqrt(sigma_e2 / (1.0 - rho * rho))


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
