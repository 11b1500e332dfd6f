"""Spatial spectrum of the residual: ripple periodic in position, whatever the speed.

Cogging repeats per motor revolution times the pole or slot count, so its period in joint angle is
unknown and must be found, not guessed. The residual is averaged in fine bins of q (empty bins are
interpolated), so time and speed drop out, then Fourier-transformed over the travelled range L.
Frequencies are in cycles per joint revolution: c = 2π·k / L. The resolution is 2π/L; the
highest frequency the data can show is set by the bin width, which is limited by how finely the
samples cover q (at least ~2 samples per bin on average).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MIN_CYCLES_PER_REV = 4.0  # below this, gravity and trajectory shape dominate the residual
MAX_BINS = 1 << 17
PEAK_RATIO = 25.0  # a spectral line stands this far above the median power


@dataclass
class SpatialSpectrum:
    cycles_per_rev: np.ndarray
    power: np.ndarray  # A² (periodogram of the binned residual, Hann window)
    resolution: float  # cycles per rev between lines
    max_cycles: float  # the highest frequency the bins can show
    span_rad: float

    def search_band(self, lo: float = MIN_CYCLES_PER_REV, hi: float = math.inf) -> np.ndarray:
        c = self.cycles_per_rev
        return np.flatnonzero((c >= max(lo, 3 * self.resolution)) & (c <= hi))

    def peak(self, lo: float = MIN_CYCLES_PER_REV, hi: float = math.inf) -> tuple[float, float]:
        """(cycles per rev, peak/median power ratio) of the strongest line in the band (up to
        ``hi``: the highest line the data's speeds and rate resolve, ``position_periodic``)."""
        band = self.search_band(lo, hi)
        if len(band) < 3:
            return float("nan"), 0.0
        p = self.power[band]
        k = int(np.argmax(p))
        med = float(np.median(p)) or 1e-300
        c = float(self.cycles_per_rev[band[k]])
        if 0 < k < len(band) - 1:  # parabolic interpolation between lines
            a, b, g = np.log(p[k - 1 : k + 2] + 1e-300)
            den = a - 2 * b + g
            if den < 0:
                c += 0.5 * (a - g) / den * self.resolution
        return c, float(p[k]) / med

    def line_ratio(self, c: float, width_lines: int = 2) -> float:
        """Peak/median power ratio near frequency c (for harmonics)."""
        band = self.search_band()
        if len(band) < 3 or not math.isfinite(c):
            return 0.0
        med = float(np.median(self.power[band])) or 1e-300
        near = np.flatnonzero(np.abs(self.cycles_per_rev - c) <= width_lines * self.resolution)
        return float(self.power[near].max()) / med if len(near) else 0.0


def spatial_spectrum(q: np.ndarray, residual: np.ndarray) -> SpatialSpectrum:
    """The spatial spectrum of ``residual`` against joint angle ``q``."""
    q = np.asarray(q, float)
    r = np.asarray(residual, float)
    lo, hi = float(q.min()), float(q.max())
    span = hi - lo
    if span <= 0 or len(q) < 16:
        z = np.zeros(1)
        return SpatialSpectrum(z, z, math.inf, 0.0, span)
    m = int(min(MAX_BINS, max(16, len(q) // 2)))
    idx = np.minimum(((q - lo) / span * m).astype(np.int64), m - 1)
    counts = np.bincount(idx, minlength=m)
    sums = np.bincount(idx, weights=r, minlength=m)
    full = counts > 0
    centres = lo + (np.arange(m) + 0.5) * span / m
    mean = np.zeros(m)
    mean[full] = sums[full] / counts[full]
    if not full.all():
        mean = np.interp(centres, centres[full], mean[full])
    mean -= mean.mean()
    w = np.hanning(m)
    power = np.abs(np.fft.rfft(mean * w)) ** 2 / (np.sum(w**2) * m)
    k = np.arange(len(power))
    cycles = 2 * math.pi * k / span
    return SpatialSpectrum(cycles, power, 2 * math.pi / span, math.pi * m / span, span)
