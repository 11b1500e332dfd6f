"""Whether a fitted spatial line is a ripple periodic in position: where the data could see one.

A ripple periodic in the joint angle at c cycles per revolution (``cogging``, ``gear_ripple``)
is, at speed |q̇|, a tone of c·|q̇|/2π hertz in time. Two consequences decide whether a line
found in the residual's spatial spectrum (``spectrum``) is such a ripple:

- **Sampling.** The samples of one pass show the tone, amplitude and phase, only well below the
  Nyquist rate: here at most a quarter of the sample rate (4 samples per period). Above that a
  line is "seen" only by folding many passes together in q, and any pattern fixed in q does that
  as well, periodic or not.
- **Transients.** The ripple is the same function of q at any acceleration. An error of the q̈
  estimate where the acceleration steps (a corner with a jerk the sampling cannot follow)
  recurs at the same angles on every pass, and a high spatial line fits it (issue 8: 5408
  cycles/rev at 200 Hz, +22% held out, on a negative control); where q̇ is steady it is absent.

So the rows that can witness the ripple are the moving rows where its line is resolved and the
acceleration is calm (|q̈| at most its median over those rows). There the fitted ripple p must
explain the base residual r: its least-squares scale on those rows, β = Σr·p / Σp², must be at
least ½, which is the same as the ripple lowering the squared error there:
Σr² − Σ(r − p)² = (2β − 1)·Σp² > 0. A real ripple gives β ≈ 1; a fit of transients gives β ≈ 0
(where they are absent it only adds its own energy). With too few such rows to tell β = 1 from
β = 0 (a standard error of β above ¼), the line is not confirmed either: slower moves would show
it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from firmware_py.model.terms import Term

SPATIAL_EFFECTS = ("cogging", "gear_ripple")
RESOLVED_FRACTION_OF_RATE = 0.25  # a line is resolved up to fs/4: 4 samples per period
MIN_SCALE = 0.5  # β: the witness rows must confirm at least half of the fitted ripple...
MAX_SCALE_ERROR = 0.25  # ...and tell β = 1 from β = 0 (2 standard errors each side of ½)
SEARCHED_SHARE = 0.25  # a searched line is resolved on at least this share of the moving rows


def sample_rate_hz(t: np.ndarray) -> float:
    """The data's sample rate (the median step: gaps and pauses do not count)."""
    dt = np.diff(np.asarray(t, float))
    dt = dt[dt > 0]
    return 1.0 / float(np.median(dt)) if len(dt) else math.inf


def resolved_speed(cycles_per_rev: float, rate_hz: float) -> float:
    """The fastest |q̇| [rad/s] at which a line at ``cycles_per_rev`` is resolved."""
    return 2 * math.pi * RESOLVED_FRACTION_OF_RATE * rate_hz / max(cycles_per_rev, 1e-300)


def highest_searched_line(qd: np.ndarray, rate_hz: float) -> float:
    """The highest line [cycles/rev] resolved on at least ``SEARCHED_SHARE`` of the rows: the
    top of the cogging and gear-ripple search (a line above it could not be confirmed)."""
    v = float(np.quantile(np.abs(np.asarray(qd, float)), SEARCHED_SHARE)) if len(qd) else 0.0
    return 2 * math.pi * RESOLVED_FRACTION_OF_RATE * rate_hz / v if v > 0 else math.inf


def witness_rows(cycles_per_rev: float, state: Mapping[str, np.ndarray]) -> np.ndarray:
    """The rows that can show a ripple at ``cycles_per_rev``: its line resolved, q̈ calm."""
    qd = np.abs(np.asarray(state["qd"], float))
    resolved = qd <= resolved_speed(cycles_per_rev, sample_rate_hz(state["t"]))
    if "qdd" not in state:
        return resolved
    qdd = np.abs(np.asarray(state["qdd"], float))
    return resolved & (qdd <= float(np.median(qdd)))


def unconfirmed(
    term: Term,
    ripple: np.ndarray,
    residual: np.ndarray,
    state: Mapping[str, np.ndarray],
) -> str | None:
    """Why the fitted spatial ``term`` is not a ripple periodic in position (None if it is, or
    if the term is not spatial). ``ripple``: its fitted current on the analysed rows;
    ``residual``: the base model's residual there; ``state``: those rows' t, qd, qdd."""
    if term.effect not in SPATIAL_EFFECTS:
        return None
    c = float(term.hyper["cycles_per_rev"])
    v_max = resolved_speed(c, sample_rate_hz(state["t"]))
    w = witness_rows(c, state)
    p, r = np.asarray(ripple, float)[w], np.asarray(residual, float)[w]
    energy = float(p @ p)
    slower = f"moves slower than {v_max:.3g} rad/s would show it"
    if energy <= 0:
        return f"the line at {c:.5g} cycles/rev is resolved on no row of steady speed; {slower}"
    beta = float(r @ p) / energy
    scatter = float(np.sum((r - beta * p) ** 2)) / max(len(p) - 1, 1)
    if beta < MIN_SCALE:
        return (
            f"on the {len(p)} rows of steady speed where its line is resolved (|qd| up to "
            f"{v_max:.3g} rad/s, |qdd| at most its median) the data bear out {100 * beta:.0f}% "
            "of the fitted ripple: a pattern of the acceleration transients, not periodic in "
            "position"
        )
    if math.sqrt(scatter / energy) > MAX_SCALE_ERROR:
        return f"too few rows of steady speed resolve the line to confirm it; {slower}"
    return None
