"""Constant-speed stretches found again in a recorded CSV, by their phase labels.

An oscillation's ccw and cw cruises (``<group>-ccw`` / ``<group>-cw``) are cut to their settled
part (the start of each cruise, where the PI loop is still catching up, is dropped) and to the
angle window both directions cover, so gravity enters the two means equally and cancels in
(I_ccw − I_cw)/2 (seed 000, eqs. 16–17).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from firmware_py.data import Samples

SETTLE_FRACTION = 0.3  # of each cruise, dropped at its start
END_FRACTION = 0.1  # of each cruise, dropped at its end (a filtered q̈ smears the next ramp)
BINS = 16  # angle bins over the common window
_CRUISE = re.compile(r"^(?P<group>.+)-(?P<dir>ccw|cw)$")


@dataclass(frozen=True)
class SwingCurrents:
    """One group's (a pose's or a speed's) mean currents over its settled cruises."""

    group: str
    q: float  # mean angle [rad]
    speed_ccw: float  # mean |qd| [rad/s]
    speed_cw: float
    i_ccw: float  # mean measured current [A]
    i_cw: float
    std_ccw: float
    std_cw: float
    n_ccw: int
    n_cw: int

    @property
    def speed(self) -> float:
        return 0.5 * (self.speed_ccw + self.speed_cw)

    @property
    def gravity(self) -> float:
        """Ig = (I_ccw + I_cw)/2, eq. 16."""
        return 0.5 * (self.i_ccw + self.i_cw)

    @property
    def friction(self) -> float:
        """If = (I_ccw − I_cw)/2, eq. 17."""
        return 0.5 * (self.i_ccw - self.i_cw)

    @property
    def coulomb(self) -> float:
        """Table 1's fifth column: ccw − cw."""
        return self.i_ccw - self.i_cw


def phase_runs(phase: np.ndarray) -> list[tuple[str, int, int]]:
    """Contiguous runs of one phase label: (label, start, stop)."""
    if len(phase) == 0:
        return []
    cuts = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    starts = np.concatenate([[0], cuts])
    stops = np.concatenate([cuts, [len(phase)]])
    return [(str(phase[a]), int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def settled_rows(s: Samples, settle_fraction: float = SETTLE_FRACTION) -> dict[str, dict]:
    """group -> {"ccw": row indices, "cw": row indices}, settled part of every cruise."""
    if not s.has("phase"):
        raise ValueError(f"{s.source or 'data'}: no phase column, cannot find the cruises")
    out: dict[str, dict[str, list[np.ndarray]]] = {}
    for label, a, b in phase_runs(s["phase"]):
        m = _CRUISE.match(label)
        if not m:
            continue
        skip = int(math.ceil((b - a) * settle_fraction))
        tail = int(math.ceil((b - a) * END_FRACTION))
        if b - tail - (a + skip) < 2:
            continue
        group = out.setdefault(m["group"], {"ccw": [], "cw": []})
        group[m["dir"]].append(np.arange(a + skip, b - tail))
    return {
        g: {d: (np.concatenate(v) if v else np.zeros(0, int)) for d, v in dirs.items()}
        for g, dirs in out.items()
    }


def _binned(q: np.ndarray, i: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of i in each q bin (nan where a bin is empty)."""
    k = np.clip(np.searchsorted(edges, q, side="right") - 1, 0, len(edges) - 2)
    sums = np.bincount(k, weights=i, minlength=len(edges) - 1)
    counts = np.bincount(k, minlength=len(edges) - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def swing_currents(
    s: Samples, settle_fraction: float = SETTLE_FRACTION, bins: int = BINS
) -> list[SwingCurrents]:
    """Per group, in the order recorded, the settled ccw and cw currents in their common angle
    window. The currents are averaged per angle bin first, so a direction that spends more
    samples at one end of the window does not see a different mean gravity."""
    q, qd, i = s["q"], s["qd"], s["i"]
    out = []
    for group, rows in settled_rows(s, settle_fraction).items():
        ccw, cw = rows["ccw"], rows["cw"]
        if len(ccw) < 2 or len(cw) < 2:
            continue
        lo = max(q[ccw].min(), q[cw].min())
        hi = min(q[ccw].max(), q[cw].max())
        ccw = ccw[(q[ccw] >= lo) & (q[ccw] <= hi)]
        cw = cw[(q[cw] >= lo) & (q[cw] <= hi)]
        if len(ccw) < 2 or len(cw) < 2 or hi <= lo:
            continue
        nb = max(1, min(bins, len(ccw) // 4, len(cw) // 4))
        edges = np.linspace(lo, hi, nb + 1)
        b_ccw, b_cw = _binned(q[ccw], i[ccw], edges), _binned(q[cw], i[cw], edges)
        both = np.isfinite(b_ccw) & np.isfinite(b_cw)
        if not both.any():
            continue
        out.append(
            SwingCurrents(
                group=group,
                q=float(np.mean(0.5 * (edges[:-1] + edges[1:])[both])),
                speed_ccw=float(np.mean(np.abs(qd[ccw]))),
                speed_cw=float(np.mean(np.abs(qd[cw]))),
                i_ccw=float(np.mean(b_ccw[both])),
                i_cw=float(np.mean(b_cw[both])),
                std_ccw=float(np.std(i[ccw])),
                std_cw=float(np.std(i[cw])),
                n_ccw=len(ccw),
                n_cw=len(cw),
            )
        )
    return out
