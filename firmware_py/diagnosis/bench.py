"""How long diagnose takes, and how much memory, as the data grows from 10⁵ to 10⁷ samples.

The data is synthetic (a multi-sine joint with gravity, Coulomb and viscous friction, a hidden
Stribeck bump and sensor noise) so the benchmark needs no files; every candidate is tried. Peak
memory is the process's maximum resident set size (``resource.getrusage``), which only grows, so
sizes run smallest first and each figure is the peak so far.
"""

from __future__ import annotations

import math
import resource
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from firmware_py.data.samples import Samples
from firmware_py.diagnosis.diagnose import diagnose

BASE = ("offset", "gravity", "coulomb", "viscous")
DEFAULT_SIZES = (100_000, 1_000_000, 10_000_000)


def synthetic_samples(n: int, fs: float = 1000.0, seed: int = 0) -> Samples:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    q = 0.8 * np.sin(2 * math.pi * 0.1 * t) + 0.2 * np.sin(2 * math.pi * 0.37 * t + 1.0)
    qd = 0.8 * 2 * math.pi * 0.1 * np.cos(
        2 * math.pi * 0.1 * t
    ) + 0.2 * 2 * math.pi * 0.37 * np.cos(2 * math.pi * 0.37 * t + 1.0)
    temp = 25.0 + 10.0 * (1 - np.exp(-t / 600.0))
    i = 0.02 + 0.9 * np.sin(q) + 0.3 * np.tanh(qd / 0.01) + 0.2 * qd
    i += 0.2 * np.exp(-((qd / 0.05) ** 2)) * np.tanh(qd / 0.01)
    i += 0.01 * rng.standard_normal(n)
    cols = {"t": t, "joint": np.ones(n, dtype=np.int64), "q": q, "qd": qd, "i": i, "temp": temp}
    return Samples(cols, "bench")


def _peak_rss_mb() -> float:
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0 if sys.platform != "darwin" else kb / 1024.0 / 1024.0


def bench_diagnosis(sizes: Sequence[int] = DEFAULT_SIZES) -> dict[str, Any]:
    """Time ``diagnose`` (all candidates) at each size: the figures for ``firmware-py bench``."""
    diagnose(synthetic_samples(20_000), list(BASE))  # warm-up: imports and first-call costs
    rows = []
    for n in sorted(sizes):
        s = synthetic_samples(n)
        t0 = time.perf_counter()
        d = diagnose(s, list(BASE))
        dt = time.perf_counter() - t0
        rows.append(
            {
                "samples": n,
                "seconds": dt,
                "peak_rss_MB": _peak_rss_mb(),
                "verdict": d.verdict,
                "candidates": len(d.candidates),
            }
        )
        del s, d
    growth = None
    if len(rows) >= 2 and rows[0]["seconds"] > 0:
        a, b = rows[0], rows[-1]
        growth = math.log(b["seconds"] / a["seconds"]) / math.log(b["samples"] / a["samples"])
    return {
        "name": "diagnosis",
        "what": "diagnose with base offset,gravity,coulomb,viscous and every candidate",
        "rows": rows,
        "time_exponent": growth,  # seconds ∝ samples^exponent
        "target": "under 10 s and 2 GB at 1,000,000 samples",
    }


def bench_section(quick: bool = False) -> dict[str, float]:
    """Flat figures for ``firmware-py bench``: seconds and peak MB at each size, and the growth
    exponent. ``quick`` stops at 10⁶ samples (the target size)."""
    sizes = DEFAULT_SIZES[:2] if quick else DEFAULT_SIZES
    res = bench_diagnosis(sizes)
    out: dict[str, float] = {}
    for row in res["rows"]:
        tag = f"1e{round(math.log10(row['samples']))}"
        out[f"diagnose_{tag}_s"] = float(row["seconds"])
        out[f"diagnose_{tag}_peak_MB"] = float(row["peak_rss_MB"])
    if res["time_exponent"] is not None:
        out["diagnose_time_exponent"] = float(res["time_exponent"])
    return out


if __name__ == "__main__":
    import json

    sizes = [int(float(x)) for x in sys.argv[1:]] or list(DEFAULT_SIZES)
    print(json.dumps(bench_diagnosis(sizes), indent=2))
