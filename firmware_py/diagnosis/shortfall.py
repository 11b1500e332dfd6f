"""Back-EMF as the data shows it: the measured current falling short of the command at speed.

A current loop drives the winding with u = R·i + Kb·N·q̇ (plus L·di/dt), and the bridge cannot
give more than the bus voltage V. Once R·i_cmd + Kb·N·q̇ passes V the loop saturates and the
current is stuck at (±V − Kb·N·q̇)/R. Divided by R, the demand is w = i_cmd + ρ·q̇ with
ρ = Kb·N/R [A per rad/s of the link] and the limit is I_lim = V/R, so the shortfall is

    d = i_cmd − i = c·(max(w − I_lim, 0) − max(−w − I_lim, 0)),   c ≈ 1 for an ideal loop,

linear in c once the knee (ρ, I_lim) is searched; ``fit_shortfall`` finds it from i_cmd − i
(c comes out below 1 where the loop's integrator and inductance soften the corner). A current
sensor's offset b shifts every i, so i_cmd − i carries −b everywhere; it is taken out first as
the median of i_cmd − i (saturation touches a minority of the rows) and reported.

Why this is not a residual of the measured current: the voltage limit changes which motion
happens, not the relation between the motion and the current that produced it (J·q̈ = Kt·N·i
− friction − gravity holds at every instant, saturated or not). So a model of ``i`` from the
state never sees back-EMF; only ``i_cmd`` does. The diagnosis therefore names ``backemf`` from
this fit (``firmware_py.diagnosis.diagnose``): when the shortfall is explained one for one
(c within ``UNIT_LOSS_TOLERANCE`` of 1) and nothing is missing in the measured current; the
term it adds is the controller's ``BackEMF`` (seed 000 eq. 21, Kb·N/R·q̇ added to the command),
with Kb·N/R from this fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

SEARCH_ROWS = 20_000  # rows for the knee search (a 2-parameter shape needs few)
RHO_RANGE = (0.01, 1000.0)  # A per rad/s: Kb·N/R from a small servo to a big geared one
RHO_POINTS = 49
LIMIT_POINTS = 400  # candidate limits: every (n/400)-th value of |w|, sorted
MIN_SATURATED_SHARE = 0.002  # at least this share of the rows past the knee
MIN_EXPLAINED = 0.5  # the voltage-limit model explains at least half of (i_cmd − i)²
MIN_SHORTFALL_SIGMA = 5.0  # and the shortfall stands well above the loop's own scatter
UNIT_LOSS_TOLERANCE = 0.5  # |c − 1| at most this for the shortfall to be back-EMF


def deficit(i_cmd: np.ndarray, qd: np.ndarray, rho: float, limit: float) -> np.ndarray:
    """The demand beyond the bus voltage, in A (see the module docstring)."""
    w = np.asarray(i_cmd, float) + rho * np.asarray(qd, float)
    return np.maximum(w - limit, 0.0) - np.maximum(-w - limit, 0.0)


@dataclass
class Shortfall:
    """The voltage-limit fit of i_cmd − i: its knee, gain and how much of it it explains."""

    rho_A_s_per_rad: float  # Kb·N/R
    limit_A: float  # V/R
    gain: float  # c: 1 for an ideal current loop
    rms_A: float  # RMS of i_cmd − i
    rms_after_A: float  # RMS left once the voltage-limit model is subtracted
    saturated_share: float
    found: bool
    offset_A: float = 0.0  # median of i_cmd − i: minus the current sensor's offset

    @property
    def knee_rad_s(self) -> float:
        """Speed at which the loop saturates with no current commanded: V/(Kb·N)."""
        return self.limit_A / self.rho_A_s_per_rad

    def sentence(self) -> str:
        if not self.found:
            return (
                f"the drive delivers its command (i_cmd − i RMS {self.rms_A:.3g} A): "
                "no voltage saturation in this data"
            )
        return (
            f"the drive falls short of its command at speed: i_cmd − i RMS {self.rms_A:.3g} A, "
            f"{self.rms_after_A:.3g} A once a voltage limit is modelled (Kb·N/R "
            f"{self.rho_A_s_per_rad:.3g} A·s/rad, V/R {self.limit_A:.3g} A, knee "
            f"{self.knee_rad_s:.3g} rad/s at zero current, "
            f"{100 * self.saturated_share:.1f}% of samples saturated)"
        )

    def as_json(self) -> dict[str, Any]:
        return {
            "kb_n_over_r_A_s_per_rad": self.rho_A_s_per_rad,
            "bus_over_r_A": self.limit_A,
            "gain": self.gain,
            "rms_A": self.rms_A,
            "rms_after_A": self.rms_after_A,
            "saturated_share": self.saturated_share,
            "knee_rad_s": self.knee_rad_s,
            "found": self.found,
            "offset_A": self.offset_A,
        }


def _best_limit(
    d: np.ndarray, i_cmd: np.ndarray, qd: np.ndarray, rho: float
) -> tuple[float, float, float]:
    """For one ρ, the limit (among the values of |w|) with the least SSE of d − e, all at once:
    sorted by |w|, e·d and e·e for every limit are cumulative sums; c is the least-squares
    gain for each."""
    w = i_cmd + rho * qd
    a = np.abs(w)
    order = np.argsort(-a)
    a = a[order]
    sd = (np.sign(w) * d)[order]
    n = len(a)
    k = np.arange(1, n, max(1, n // LIMIT_POINTS))
    lim = a[k]  # rows 0..k-1 lie above the limit
    s1, s0 = np.cumsum(a * sd)[k - 1], np.cumsum(sd)[k - 1]
    a2, a1 = np.cumsum(a * a)[k - 1], np.cumsum(a)[k - 1]
    ed = s1 - lim * s0
    ee = a2 - 2 * lim * a1 + lim * lim * k
    ok = ee > 1e-12
    if not ok.any():
        return math.inf, math.nan, 0.0
    sse = np.where(ok, float(d @ d) - ed * ed / np.where(ok, ee, 1.0), np.inf)  # free c
    j = int(np.argmin(sse))
    return float(sse[j]), float(lim[j]), float(ed[j] / ee[j])


def fit_shortfall(i_cmd: np.ndarray, i: np.ndarray, qd: np.ndarray) -> Shortfall:
    """Search ρ (log grid, then a finer one) and I_lim (values of |w|) on i_cmd − i."""
    i_cmd, i, qd = (np.asarray(a, float) for a in (i_cmd, i, qd))
    d_all = i_cmd - i
    offset = float(np.median(d_all)) if len(d_all) else 0.0
    d_all = d_all - offset
    k = max(1, len(d_all) // SEARCH_ROWS)
    d, ic, v = d_all[::k], i_cmd[::k], qd[::k]
    best = (math.inf, math.nan, math.nan, 0.0)
    grid = np.geomspace(*RHO_RANGE, RHO_POINTS)
    for _ in range(2):
        for rho in grid:
            sse, lim, c = _best_limit(d, ic, v, float(rho))
            if sse < best[0]:
                best = (sse, float(rho), lim, c)
        if not math.isfinite(best[1]):
            break
        step = grid[1] / grid[0]
        grid = np.geomspace(best[1] / step, best[1] * step, 15)
    rms = math.sqrt(float(np.mean(d_all**2))) if len(d_all) else 0.0
    _, rho, lim, _ = best
    if not math.isfinite(rho):
        return Shortfall(math.nan, math.nan, 0.0, rms, rms, 0.0, False, offset)
    e = deficit(i_cmd, qd, rho, lim)
    ee = float(e @ e)
    c = float(e @ d_all) / ee if ee > 0 else 0.0
    r = d_all - c * e
    sat = e != 0
    after = math.sqrt(float(np.mean(r**2)))
    scatter = math.sqrt(float(np.mean(r[~sat] ** 2))) if (~sat).any() else after
    shortfall = math.sqrt(float(np.mean(d_all[sat] ** 2))) if sat.any() else 0.0
    found = (
        float(np.mean(sat)) >= MIN_SATURATED_SHARE
        and 1.0 - (after / rms) ** 2 >= MIN_EXPLAINED
        and shortfall >= MIN_SHORTFALL_SIGMA * max(scatter, 1e-12)
    )
    return Shortfall(rho, lim, c, rms, after, float(np.mean(sat)), found, offset)
