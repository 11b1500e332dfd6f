"""Held-out scoring must not extrapolate along the experiment's schedule.

A friction experiment as real labs run it (Stribeck-curve measurements): constant-speed cruises
over one fixed travel, slowest first, each speed both ways. Slow cruises take long and fast ones
are short, so the fastest speeds all sit in the last few per cent of the record. Scored on one
contiguous block of time per fold, the last fold is predicted by a fit that never saw those
speeds: a true cubic drag, which lives at those speeds, is extrapolated there (on this data,
once added, its model stayed at 1.43× the true noise with one block per fold; on another
project-external sweep the drag scored −269% held-out and the verdict was ``none``).

The data is made here, with its own code and conventions (nothing from ``firmware_py`` shapes
it): a prescribed-position joint whose current is what its physics demands; the textbook
sign(q̇) Coulomb law; cycloidal (finite-jerk) speed changes; an 18-bit encoder; the drive's
velocity a 5-point least-squares slope of encoder counts; AR(1) plus white current noise and
1 mA steps; 250 Hz. It is diagnosed as a user would: from a CSV file, default options.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from firmware_py.data.samples import read_csv
from firmware_py.diagnosis.diagnose import diagnose
from firmware_py.model.model import JointModel

pytestmark = pytest.mark.slow

RATE_HZ = 250.0
TRAVEL_RAD = 1.5
SPEEDS = np.geomspace(0.02, 0.8, 10)  # rad/s, ascending
PEAK_ACCEL = 3.0  # rad/s², of the cycloidal blends
COUNTS_PER_REV = 2**18
BASE = ["offset", "gravity", "coulomb", "viscous", "inertia"]
TRUE_NOISE_FACTOR = 1.3


def _speed_schedule() -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration at RATE_HZ: for each speed a cruise out and a cruise back over
    TRAVEL_RAD, joined by cycloidal blends v(τ) = v0 + Δv(τ − sin 2πτ / 2π)."""
    dt = 1.0 / RATE_HZ
    v_parts, a_parts = [], []
    v_now = 0.0

    def blend(v_to: float) -> None:
        nonlocal v_now
        dv = v_to - v_now
        dur = max(2.0 * abs(dv) / PEAK_ACCEL, 0.1)
        tau = np.arange(0.0, dur, dt) / dur
        v_parts.append(v_now + dv * (tau - np.sin(2 * np.pi * tau) / (2 * np.pi)))
        a_parts.append(dv / dur * (1.0 - np.cos(2 * np.pi * tau)))
        v_now = v_to

    def cruise(v: float) -> None:
        k = int(round(TRAVEL_RAD / abs(v) / dt))
        v_parts.append(np.full(k, v))
        a_parts.append(np.zeros(k))

    for v in SPEEDS:
        blend(v)
        cruise(v)
        blend(-v)
        cruise(-v)
    blend(0.0)
    cruise_rest = int(RATE_HZ)  # a second at rest at the end
    v_parts.append(np.zeros(cruise_rest))
    a_parts.append(np.zeros(cruise_rest))
    return np.concatenate(v_parts), np.concatenate(a_parts)


def _write_sweep(path: Path, cubic_drag: float, seed: int) -> float:
    """The sweep's CSV at ``path``; returns the true RMS of the current noise [A]."""
    rng = np.random.default_rng(seed)
    v, a = _speed_schedule()
    n = len(v)
    t = np.arange(n) / RATE_HZ
    q = -0.75 + np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2.0) / RATE_HZ])
    # the joint's own physics, in amperes at the motor: load torque / (torque constant · ratio)
    lever = 0.62 * np.cos(q + 0.3)  # link weight
    rubbing = 0.21 * np.sign(v) + 0.35 * v + cubic_drag * v**3
    rotor = 0.04 * a
    bias = 0.013
    true_current = bias + lever + rubbing + rotor
    ar = np.zeros(n)
    e = rng.normal(0.0, 0.004, n)
    for k in range(1, n):
        ar[k] = 0.8 * ar[k - 1] + e[k]
    noise = ar + rng.normal(0.0, 0.003, n)
    measured = np.round((true_current + noise) * 1000.0) / 1000.0
    counts = np.round(q / (2 * np.pi) * COUNTS_PER_REV)
    q_enc = counts * 2 * np.pi / COUNTS_PER_REV
    # the drive's velocity: least-squares slope of the last five encoder readings
    w = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) / 10.0 * RATE_HZ
    slope = np.convolve(q_enc, w[::-1], mode="full")[:n]
    slope[:4] = 0.0
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["t", "joint", "q", "qd", "i"])
        for row in zip(t, q_enc, slope, measured, strict=True):
            out.writerow([f"{row[0]:.6f}", 1, f"{row[1]:.9f}", f"{row[2]:.7f}", f"{row[3]:.3f}"])
    quantisation = measured - (true_current + noise)
    return float(np.sqrt(np.mean((noise + quantisation) ** 2)))


def test_a_cubic_drag_seen_only_at_the_last_speeds_is_named_and_its_error_falls(
    tmp_path: Path,
) -> None:
    path = tmp_path / "sweep_cubic.csv"
    true_noise = _write_sweep(path, cubic_drag=0.3, seed=7)
    samples = read_csv(path)
    d = diagnose(samples, BASE)
    assert d.verdict == "viscous_nonlinear", d.summary()
    model = JointModel.from_effects(BASE)
    model.terms.append(next(c for c in d.candidates if c.effect == d.verdict).term.copy())
    after = diagnose(samples, model)
    ratio = after.base.heldout_rms / true_noise
    print(f"cubic drag: {d.base.heldout_rms / true_noise:.2f}× → {ratio:.2f}× the true noise")
    assert ratio <= TRUE_NOISE_FACTOR, after.summary()
    assert after.verdict == "none", after.summary()
    # the data does what it is here for: one contiguous block per fold extrapolates on it
    blocked = diagnose(samples, model, chunks_per_fold=1).base.heldout_rms / true_noise
    print(f"one block per fold: {blocked:.2f}× the true noise")
    assert blocked > TRUE_NOISE_FACTOR


def test_the_same_sweep_with_nothing_hidden_finds_nothing(tmp_path: Path) -> None:
    path = tmp_path / "sweep_none.csv"
    true_noise = _write_sweep(path, cubic_drag=0.0, seed=8)
    d = diagnose(read_csv(path), BASE)
    assert d.verdict == "none", d.summary()
    assert d.base.heldout_rms <= TRUE_NOISE_FACTOR * true_noise, d.summary()
