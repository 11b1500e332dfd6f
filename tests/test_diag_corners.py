"""Corners with infinite jerk at 200 Hz must not be named ``cogging``; a real ripple still is.

A triangle sweep between two fixed angles whose corners are a 50 ms moving average of the
piecewise-linear position: a rectangular acceleration pulse, so the current steps by J·q̈ at
each corner. At 200 Hz the q̈ estimate cannot follow the steps; what it leaves recurs at the
same angles on every pass, and a high spatial line fitted it (issue 8: the outside generator's
negative control was named ``cogging``, 5408 cycles/rev, +22% held out). The guard
(``firmware_py.diagnosis.position_periodic``): a ripple periodic in position must hold on the
rows of steady speed where its line is resolved.

The data come from a generator written here, apart from the project (nothing from
``firmware_py.model`` or ``firmware_py.emulator``), with conventions of its own:
- the link angle ``x`` [rad], torques in N·m at the link; the motor turns the other way,
  ``theta = −RATIO·x + theta0``; the drive reports amps of motor current, K_LINK N·m per amp;
- a 2 kHz drive tick: the current and a 17-bit link encoder are read there; the log is the
  tick's instantaneous values every 10th tick (200 Hz); its q̇ is the logger's offline
  Savitzky–Golay derivative of the encoder (quadratic over 20.5 ms of ticks);
- current noise: an Ornstein–Uhlenbeck part (8 mA, 12 ms) plus a white ADC part (3 mA), a
  sensor offset, 1 mA steps;
- the joint follows the plan exactly (prescribed position): current = (J·a + gravity + sharp
  Coulomb + viscous [+ the hidden ripple])/K_LINK.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import pytest
from scipy.signal import lfilter, savgol_filter

from firmware_py.data.samples import Samples
from firmware_py.diagnosis.diagnose import diagnose
from firmware_py.diagnosis.position_periodic import highest_searched_line, unconfirmed
from firmware_py.diagnosis.result import Diagnosis
from firmware_py.model.model import JointModel
from firmware_py.model.terms import make_term

TICK_HZ = 2000
LOG_EVERY = 10  # 200 Hz
ENC_STEP = 2 * np.pi / 2**17  # rad per count at the link
CURRENT_STEP = 1e-3  # A
K_LINK = 3.9  # N·m of link torque per amp (Kt 0.078 N·m/A × ratio 50)
RATIO = 50
LOW, HIGH = -0.7, 0.8  # the sweep's corners [rad]
CORNER_S = 0.05  # the moving average that rounds each corner
SPEEDS = (0.75, 0.25) * 5  # one sweep up and one down at each [rad/s]
JOINT = {"J": 0.5, "J_link": 0.35, "mgl": 7.0, "fc": 1.9, "fv": 1.4, "offset": 0.025}
COG_PER_MOTOR_TURN = 8  # a ripple 8 times per motor turn: 400 periods per link revolution
COG_A = 0.05  # its amplitude in amps of motor current (~2 % of a 2.5 A rating)
RIPPLE_FRACTION = 0.05  # the flexspline: 5 % of the torque it transmits, twice per motor turn
BASE = ["offset", "gravity", "coulomb", "viscous", "inertia"]


@dataclass
class Joint:
    samples: Samples
    true_noise_A: float  # RMS of the logged current less the noise-free one


def _plan() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, x, v, a) on the tick grid: piecewise-linear sweeps, corners a moving average."""
    knots_t, knots_x = [0.0, 0.5], [LOW, LOW]
    for v in SPEEDS:
        for end in (HIGH, LOW):
            knots_t.append(knots_t[-1] + (HIGH - LOW) / v)
            knots_x.append(end)
    knots_t.append(knots_t[-1] + 0.5)
    knots_x.append(LOW)
    t = np.arange(int(knots_t[-1] * TICK_HZ)) / TICK_HZ
    piecewise = np.interp(t, knots_t, knots_x)
    k = int(CORNER_S * TICK_HZ)
    padded = np.concatenate([np.full(k, piecewise[0]), piecewise, np.full(k, piecewise[-1])])
    x = np.convolve(padded, np.ones(k) / k, mode="same")[k:-k]
    v = np.gradient(x, t)
    return t, x, v, np.gradient(v, t)


@cache
def joint(hidden: str | None, seed: int = 0) -> Joint:
    """The logged joint with ``hidden`` (None, "cogging" or "gear_ripple") in its current."""
    rng = np.random.default_rng(seed)
    t, x, v, a = _plan()
    p = JOINT
    load = p["mgl"] * np.sin(x - 0.05)  # gravity on the link: level at x = 0.05, mid-sweep
    torque = p["J"] * a + load + p["fc"] * np.sign(v) + p["fv"] * v
    theta = -RATIO * x + rng.uniform(0, 2 * np.pi)
    amps = torque / K_LINK + p["offset"]
    if hidden == "cogging":
        amps += COG_A * np.sin(COG_PER_MOTOR_TURN * theta + 0.9)
    elif hidden == "gear_ripple":
        carried = load + p["J_link"] * a
        amps += RIPPLE_FRACTION * carried * np.sin(2 * theta + 2.1) / K_LINK
    noise_rng = np.random.default_rng(1000 + seed)  # the same noise with and without a ripple
    n = len(t)
    keep = np.exp(-1.0 / (TICK_HZ * 0.012))
    kicks = noise_rng.standard_normal(n) * 0.008 * np.sqrt(1 - keep**2)
    ou = lfilter([1.0], [1.0, -keep], kicks)  # exact OU steps at the tick
    read = np.round((amps + ou + 0.003 * noise_rng.standard_normal(n)) / CURRENT_STEP)
    current = read * CURRENT_STEP
    counts = np.floor((x + noise_rng.uniform(-1.0, 1.0)) / ENC_STEP)
    enc = counts * ENC_STEP
    qd = savgol_filter(enc, 41, 2, deriv=1, delta=1.0 / TICK_HZ)
    log = slice(0, n, LOG_EVERY)
    m = len(t[log])
    samples = Samples(
        {
            "t": t[log],
            "joint": np.full(m, 2),
            "q": enc[log],
            "qd": qd[log],
            "i": current[log],
        },
        f"corners:{hidden}",
    )
    true_noise = float(np.sqrt(np.mean((current - amps)[log] ** 2)))
    return Joint(samples, true_noise)


@cache
def _diagnosed(hidden: str | None) -> Diagnosis:
    """The first diagnosis, once per worker (the tests that share one are one xdist group)."""
    return diagnose(joint(hidden).samples, BASE)


def _steady_rms(d: Diagnosis) -> float:
    """Held-out RMS on the rows of steady speed (|q̈| at most its median)."""
    qdd = np.abs(d.state["qdd"])
    steady = qdd <= np.median(qdd)
    return float(np.sqrt(np.mean((d.measured - d.predicted)[steady] ** 2)))


SHARED = pytest.mark.xdist_group("corners")  # the negative control's diagnosis is read twice


@SHARED
def test_corners_alone_are_not_a_ripple() -> None:
    """The negative control: nothing hidden, the corners' q̈ residual left, which the
    where-report puts at large |q̈|; no spatial candidate may take it."""
    d = _diagnosed(None)
    assert d.where[0].axis == "|qdd|", [w.sentence() for w in d.where[:3]]
    spatial = [c for c in d.candidates if c.effect in ("cogging", "gear_ripple")]
    assert spatial and not any(c.significant for c in spatial), d.summary()
    assert d.verdict == "none", d.summary()


def _add_verdict(hidden: str) -> tuple[Diagnosis, Diagnosis]:
    d = _diagnosed(hidden)
    verdict = next(c for c in d.candidates if c.effect == d.verdict)
    model = JointModel([*d.fitted_base.terms, verdict.term.copy()])
    return d, diagnose(joint(hidden).samples, model)


@SHARED
def test_a_real_cogging_on_the_same_corners_is_named_and_the_error_falls() -> None:
    d, after = _add_verdict("cogging")
    assert d.verdict == "cogging", d.summary()
    cycles = d.candidates[0].params["cycles_per_rev"]
    assert cycles == pytest.approx(COG_PER_MOTOR_TURN * RATIO, rel=0.002)
    assert after.verdict == "none", after.summary()
    # what is left is the negative control's: the corners, and the noise where speed is steady
    control = _diagnosed(None).base.heldout_rms
    assert after.base.heldout_rms <= 1.02 * control, (after.base.heldout_rms, control)
    assert _steady_rms(after) <= 1.3 * joint("cogging").true_noise_A, after.summary()


def test_a_real_gear_ripple_on_the_same_corners_is_named_and_the_error_falls() -> None:
    """The flexspline's ripple of the load it carries, twice per motor turn: 2·RATIO cycles
    per link revolution, growing with the gravity load (level mid-sweep), so not cogging."""
    d, after = _add_verdict("gear_ripple")
    assert d.verdict == "gear_ripple", d.summary()
    cycles = d.candidates[0].params["cycles_per_rev"]
    assert cycles == pytest.approx(2 * RATIO, rel=0.002)
    assert after.verdict == "none", after.summary()
    assert _steady_rms(after) <= 1.3 * joint("gear_ripple").true_noise_A, after.summary()


def _rows(rate_hz: float, speed: float, seconds: float) -> dict[str, np.ndarray]:
    """Back-and-forth at ``speed`` with a corner every second (|q̈| large for 40 ms there)."""
    t = np.arange(int(seconds * rate_hz)) / rate_hz
    qd = speed * np.sign(np.sin(np.pi * t + 0.1))
    q = np.cumsum(qd) / rate_hz
    near = np.abs(((t + 0.5 - 0.1 / np.pi) % 1.0) - 0.5) < 0.02
    qdd = np.where(near, 30.0, 0.01 * np.cos(7 * t))
    return {"t": t, "q": q, "qd": qd, "qdd": qdd}


def test_the_rule_keeps_a_ripple_seen_everywhere_and_refuses_one_seen_only_at_corners() -> None:
    """``unconfirmed`` on hand-made rows: a ripple in the residual on every row is kept; the
    same fitted ripple when the residual has it only where |q̈| is large is refused, and so
    is a line faster than a quarter of the sample rate at every speed of the data."""
    rng = np.random.default_rng(5)
    s = _rows(200.0, 0.3, 60.0)
    term = make_term("cogging", hyper={"cycles_per_rev": 400.0})  # 19 Hz at 0.3 rad/s
    ripple = 0.05 * np.sin(400.0 * s["q"])
    noise = 0.01 * rng.standard_normal(len(ripple))
    assert unconfirmed(term, ripple, ripple + noise, s) is None
    at_corners = np.where(np.abs(s["qdd"]) > 1.0, ripple, 0.0)
    why = unconfirmed(term, ripple, at_corners + noise, s)
    assert why is not None and "acceleration transients" in why, why
    fast = make_term("cogging", hyper={"cycles_per_rev": 5000.0})  # 239 Hz at 0.3 rad/s
    ripple = 0.05 * np.sin(5000.0 * s["q"])
    why = unconfirmed(fast, ripple, ripple + noise, s)
    assert why is not None and "resolved on no row" in why, why
    # the search stops where a quarter of the rows still resolve a line: fs/4 at 0.3 rad/s
    top = highest_searched_line(s["qd"], 200.0)
    assert top == pytest.approx(2 * np.pi * 50.0 / 0.3)
