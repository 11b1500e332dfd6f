"""Where the model fails: residual RMS by operating regime, worst first, in plain words.

Each regime axis is cut into bins (speed log-spaced near zero, where friction changes fastest;
position, temperature and acceleration in equal-count bins; direction; lifting or lowering against
gravity). Speed and acceleration are also cut into tails (|qd| above or below each edge), since
a failure usually owns a whole end of the range. Regimes are ranked as a regression tree picks a
split of the squared error: (RMS² − RMS_elsewhere²)·n_in·n_out / n, the split that best
separates large errors from small, so neither a tiny bin nor "almost everything" wins.
Axes are ranked first, by how much of the squared error's variance equal-count bins of that axis
explain (the correlation ratio η²): on an identification trajectory position and speed are
correlated, and the axis that truly carries the failure explains more of it than one that only
goes along. A bin with too few samples is not reported.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

SPEED_EDGES = (0.0, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 1e9)
QUANTILE_BINS = 6
STRENGTH_BINS = 8
MIN_SHARE = 0.01
MIN_COUNT = 30
REST_SPEED = 1e-3  # rad/s: "at rest" for direction and gravity regimes


@dataclass
class Regime:
    axis: str  # "|qd|", "q", "direction", "gravity", "temp", "|qdd|"
    range: str  # plain words, with units
    lo: float
    hi: float
    rms: float
    rms_elsewhere: float
    count: int
    total: int

    @property
    def excess(self) -> float:
        return (
            (self.rms**2 - self.rms_elsewhere**2)
            * self.count
            * (self.total - self.count)
            / self.total
        )

    def sentence(self, unit: str = "A") -> str:
        return (
            f"fails most for {self.range}: RMS {self.rms:.3g} {unit} vs "
            f"{self.rms_elsewhere:.3g} {unit} "
            f"elsewhere ({self.count} samples)"
        )

    def as_json(self) -> dict[str, object]:
        return {
            "axis": self.axis,
            "range": self.range,
            "rms": self.rms,
            "rms_elsewhere": self.rms_elsewhere,
            "count": self.count,
            "excess_A2": self.excess,
        }


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def _bins_from_edges(x: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)


def _rms(r2: np.ndarray, mask: np.ndarray) -> float:
    n = int(mask.sum())
    return math.sqrt(float(r2[mask].sum()) / n) if n else float("nan")


def _speed_label(lo: float, hi: float) -> str:
    if lo <= 0:
        return f"|qd| < {_fmt(hi)} rad/s"
    if hi >= 1e8:
        return f"|qd| > {_fmt(lo)} rad/s"
    return f"{_fmt(lo)} ≤ |qd| < {_fmt(hi)} rad/s"


def regimes(
    state: Mapping[str, np.ndarray], residual: np.ndarray, ig: np.ndarray | None = None
) -> list[Regime]:
    """Every reportable regime of every axis, the most excess error first."""
    r2 = np.asarray(residual, float) ** 2
    n = len(r2)
    need = max(MIN_COUNT, int(MIN_SHARE * n))
    out: list[Regime] = []

    def add(axis: str, label: str, lo: float, hi: float, mask: np.ndarray) -> None:
        c = int(mask.sum())
        if c >= need and n - c >= need:
            out.append(Regime(axis, label, lo, hi, _rms(r2, mask), _rms(r2, ~mask), c, n))

    qd = np.asarray(state["qd"], float)
    speed = np.abs(qd)
    edges = np.array(SPEED_EDGES)
    b = _bins_from_edges(speed, edges)
    for k in range(len(edges) - 1):
        add("|qd|", _speed_label(edges[k], edges[k + 1]), edges[k], edges[k + 1], b == k)
    for e in edges[1:-1]:
        add("|qd|", _speed_label(0.0, e), 0.0, e, speed < e)
        add("|qd|", _speed_label(e, 1e9), e, math.inf, speed >= e)

    def quantile_axis(axis: str, x: np.ndarray, unit: str, fmt: str) -> None:
        if np.ptp(x) <= 0:
            return
        e = np.unique(np.quantile(x, np.linspace(0, 1, QUANTILE_BINS + 1)))
        if len(e) < 3:
            return
        bb = _bins_from_edges(x, e)
        for k in range(len(e) - 1):
            label = fmt.format(lo=_fmt(e[k]), hi=_fmt(e[k + 1]), unit=unit)
            add(axis, label, float(e[k]), float(e[k + 1]), bb == k)

    quantile_axis("q", np.asarray(state["q"], float), "rad", "{lo} ≤ q < {hi} {unit}")
    moving = speed > REST_SPEED
    add("direction", "moving forward (qd > 0)", REST_SPEED, math.inf, qd > REST_SPEED)
    add("direction", "moving backward (qd < 0)", -math.inf, -REST_SPEED, qd < -REST_SPEED)
    add("direction", "at rest", -REST_SPEED, REST_SPEED, ~moving)
    if ig is not None and np.any(ig):
        lifting = moving & (qd * ig > 0)
        lowering = moving & (qd * ig < 0)
        add("gravity", "moving against gravity (lifting)", 1.0, 1.0, lifting)
        add("gravity", "moving with gravity (lowering)", -1.0, -1.0, lowering)
    if "temp" in state and np.ptp(state["temp"]) >= 0.5:
        quantile_axis("temp", np.asarray(state["temp"], float), "°C", "{lo} ≤ temp < {hi} {unit}")
    if "qdd" in state:
        quantile_axis(
            "|qdd|", np.abs(np.asarray(state["qdd"], float)), "rad/s²", "{lo} ≤ |qdd| < {hi} {unit}"
        )
    strength = axis_strength(state, r2, ig)
    out.sort(key=lambda g: (-strength.get(g.axis, 0.0), -g.excess))
    return out


def _eta2(groups: np.ndarray, r2: np.ndarray) -> float:
    """Share of the variance of r2 explained by the group means (the correlation ratio η²);
    ``groups`` are small integers (bin numbers, signs)."""
    total = float(np.sum((r2 - r2.mean()) ** 2))
    if total <= 0:
        return 0.0
    g = np.asarray(groups, np.int64)
    g = g - g.min()
    counts = np.bincount(g)
    sums = np.bincount(g, weights=r2)
    used = counts > 0
    means = sums[used] / counts[used]
    return float(np.sum(counts[used] * (means - r2.mean()) ** 2)) / total


def axis_strength(
    state: Mapping[str, np.ndarray], r2: np.ndarray, ig: np.ndarray | None = None
) -> dict[str, float]:
    """η² of the squared residual on each regime axis, with the same equal-count bins for all."""
    qd = np.asarray(state["qd"], float)
    axes: dict[str, np.ndarray] = {"|qd|": np.abs(qd), "q": np.asarray(state["q"], float)}
    if "temp" in state and np.ptp(state["temp"]) >= 0.5:
        axes["temp"] = np.asarray(state["temp"], float)
    if "qdd" in state:
        axes["|qdd|"] = np.abs(np.asarray(state["qdd"], float))
    out = {}
    for name, x in axes.items():
        e = np.unique(np.quantile(x, np.linspace(0, 1, STRENGTH_BINS + 1)))
        out[name] = _eta2(_bins_from_edges(x, e), r2) if len(e) > 2 else 0.0
    out["direction"] = _eta2(np.sign(np.where(np.abs(qd) > REST_SPEED, qd, 0.0)).astype(int), r2)
    if ig is not None and np.any(ig):
        out["gravity"] = _eta2(np.sign(qd * ig).astype(int), r2)
    return out


def worst_per_axis(found: list[Regime]) -> list[Regime]:
    """The worst bin of each axis, worst first: the short list for a person to read."""
    seen: dict[str, Regime] = {}
    for g in found:
        seen.setdefault(g.axis, g)
    return list(seen.values())
