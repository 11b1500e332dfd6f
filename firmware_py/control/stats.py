"""Fixed-bin timing histograms: one list increment per sample, so the loop can afford them at
1 kHz for hours, and percentiles come out exact to the bin (1 µs up to 20 ms)."""

from __future__ import annotations

from dataclasses import dataclass, field

BINS = 20_000  # 1 µs bins; the last bin holds everything at or above 20 ms


@dataclass
class Histogram:
    """Microsecond histogram of non-negative durations given in nanoseconds."""

    name: str
    counts: list[int] = field(default_factory=lambda: [0] * BINS)
    n: int = 0
    max_us: float = 0.0
    total_us: float = 0.0

    def add_ns(self, ns: int) -> None:
        us = ns / 1000.0 if ns > 0 else 0.0
        b = int(us)
        self.counts[b if b < BINS else BINS - 1] += 1
        self.n += 1
        self.total_us += us
        if us > self.max_us:
            self.max_us = us

    def percentile(self, p: float) -> float:
        """The upper edge of the bin holding the p-th percentile [µs]; nan when empty."""
        if self.n == 0:
            return float("nan")
        target = p / 100.0 * self.n
        acc = 0
        for b, c in enumerate(self.counts):
            acc += c
            if acc >= target and c:
                return self.max_us if b == BINS - 1 else min(float(b + 1), self.max_us)
        return self.max_us

    @property
    def mean_us(self) -> float:
        return self.total_us / self.n if self.n else float("nan")

    def summary(self) -> dict[str, float]:
        return {
            "n": float(self.n),
            "p50_us": self.percentile(50),
            "p99_us": self.percentile(99),
            "p999_us": self.percentile(99.9),
            "max_us": self.max_us,
            "mean_us": self.mean_us,
        }

    def line(self) -> str:
        s = self.summary()
        return (
            f"{self.name:<10} n={self.n:<8d} p50={s['p50_us']:7.0f} µs  p99={s['p99_us']:7.0f} µs"
            f"  p99.9={s['p999_us']:7.0f} µs  max={s['max_us']:9.1f} µs"
        )

    def reset(self) -> None:
        self.counts = [0] * BINS
        self.n = 0
        self.max_us = 0.0
        self.total_us = 0.0
