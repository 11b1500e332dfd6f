"""Diagnosis on hand-made data with one hidden effect in its own physical form (not the model's
term), plus a negative control and coloured noise: the statistics must name the effect, and
must not "find" one in noise.

A dataset's first diagnosis is computed once per worker (``_diagnosed``) and shared by the
tests that ask different questions of it; those tests are one xdist group, so they run on the
same worker (``--dist loadgroup``, the project's default) and it is computed once in all."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from firmware_py.data.samples import Samples
from firmware_py.diagnosis.diagnose import analysis_selection, diagnose
from firmware_py.diagnosis.result import Diagnosis
from firmware_py.estimation.fit import fit
from firmware_py.estimation.gate import MIN_HELDOUT_GAIN
from firmware_py.model.model import JointModel

pytestmark = pytest.mark.slow  # synthetic datasets diagnosed with every candidate: ~4 min of CPU

BASE = ["offset", "gravity", "coulomb", "viscous"]
FS = 1000.0


def trajectory(seconds: float = 50.0, seed: int = 3) -> tuple[np.ndarray, ...]:
    """A multi-sine over ±1 rad reaching ~1.5 rad/s, as an excite experiment would."""
    t = np.arange(int(seconds * FS)) / FS
    rng = np.random.default_rng(seed)
    q = np.zeros_like(t)
    qd = np.zeros_like(t)
    qdd = np.zeros_like(t)
    for k, a in zip((1, 2, 3, 5), (0.6, 0.25, 0.12, 0.05), strict=True):
        w, ph = 2 * math.pi * 0.1 * k, rng.uniform(0, 2 * math.pi)
        q += a * np.sin(w * t + ph)
        qd += a * w * np.cos(w * t + ph)
        qdd -= a * w * w * np.sin(w * t + ph)
    return t, q, qd, qdd


def make(hidden: str | None, noise: float = 0.01, seed: int = 1, ar: float = 0.0) -> Samples:
    """Current of a joint with gravity, Coulomb and viscous friction, plus ``hidden``."""
    t, q, qd, qdd = trajectory()
    rng = np.random.default_rng(seed)
    temp = 25.0 + 20.0 * (1 - np.exp(-t / 20.0))  # winding warming
    g = 0.9 * np.sin(q + 0.3)
    fc, fv = 0.4, 0.3
    if hidden == "temperature":  # grease thins: F(T) = F0·(1 − k·(T − T0))
        fc = fc * (1 - 0.012 * (temp - 25.0))
        fv = fv * (1 - 0.02 * (temp - 25.0))
    i = 0.03 + g + fc * np.sign(qd) + fv * qd
    if hidden == "stribeck":  # Fs > Fc near rest, Gaussian decay (α = 2)
        i += 0.25 * np.exp(-((qd / 0.04) ** 2)) * np.sign(qd)
    elif hidden == "load_friction":  # tooth friction ∝ transmitted torque
        i += 0.12 * np.abs(g) * np.sign(qd)
    elif hidden == "cogging":  # two harmonics of the motor angle, N = 50
        i += 0.05 * np.sin(50 * 6 * q + 0.4) + 0.02 * np.sin(50 * 12 * q + 1.1)
    elif hidden == "inertia":
        i += 0.06 * qdd
    elif hidden == "viscous_nonlinear":  # churning past a knee, odd in v
        knee = 0.5
        i += 0.6 * np.sign(qd) * np.clip((np.abs(qd) - knee) / knee, 0, None) ** 2
    e = rng.standard_normal(len(t)) * noise
    if ar:
        for k in range(1, len(e)):
            e[k] += ar * e[k - 1]
        e *= math.sqrt(1 - ar * ar)
    n = len(t)
    return Samples(
        {
            "t": t,
            "joint": np.full(n, 3),
            "q": q + 1e-5 * rng.standard_normal(n),
            "qd": qd + 2e-4 * rng.standard_normal(n),
            "i": np.round((i + e) / 0.001) * 0.001,  # the bus carries 1 mA steps
            "temp": np.round(temp, 2),
        },
        f"synthetic:{hidden}",
    )


HIDDEN = ["stribeck", "load_friction", "cogging", "temperature", "inertia", "viscous_nonlinear"]
SHARED = ("stribeck", "cogging", "inertia", "viscous_nonlinear")  # asked about twice


def _group(hidden: str) -> pytest.MarkDecorator:
    """The xdist group of the tests that read ``_diagnosed(hidden)``."""
    return pytest.mark.xdist_group(f"synthetic-{hidden}")


@functools.cache
def _diagnosed(hidden: str) -> Diagnosis:
    """``diagnose(make(hidden), BASE)``, once per worker; the tests only read it."""
    return diagnose(make(hidden), BASE)


@pytest.mark.parametrize(
    "hidden", [pytest.param(h, marks=_group(h)) if h in SHARED else h for h in HIDDEN]
)
def test_hidden_effect_is_named_and_adding_it_reaches_the_floor(hidden: str) -> None:
    s = make(hidden)
    d = _diagnosed(hidden)
    assert d.verdict == hidden, d.summary()
    top = d.candidates[0]
    assert top.significant and top.heldout_gain >= MIN_HELDOUT_GAIN
    # add it (with the shape diagnose found) and refit with the project's fit
    model = JointModel.from_effects(BASE)
    model.terms.append(top.term.copy())
    sel = analysis_selection(s, model)
    fit(model, sel.state, sel.y[sel.rows], rows=sel.rows)
    after = diagnose(s, model)
    assert after.base.heldout_rms <= 0.5 * d.base.heldout_rms, after.summary()
    assert after.base.heldout_rms <= 1.5 * after.noise_floor, after.summary()
    assert after.verdict == "none", after.summary()


def test_negative_control_finds_nothing() -> None:
    d = diagnose(make(None), BASE)
    assert d.verdict == "none", d.summary()
    assert not any(c.significant for c in d.candidates)


def test_coloured_noise_does_not_find_an_effect() -> None:
    """AR(1) noise at ρ = 0.9: thousands of rows but few independent errors."""
    d = diagnose(make(None, noise=0.02, ar=0.9), BASE)
    assert d.verdict == "none", d.summary()
    assert d.n_eff < 0.5 * d.samples


def test_noise_floor_tracks_the_sensor_noise() -> None:
    for sigma in (0.005, 0.02):
        d = diagnose(make(None, noise=sigma), BASE)
        assert d.noise_floor == pytest.approx(sigma, rel=0.25)


@_group("viscous_nonlinear")
def test_where_names_high_speed_for_nonlinear_viscous() -> None:
    d = _diagnosed("viscous_nonlinear")
    worst = d.where[0]
    assert worst.axis == "|qd|" and worst.lo >= 0.3, [w.sentence() for w in d.where[:3]]
    assert worst.rms > 2 * worst.rms_elsewhere


@_group("stribeck")
def test_stribeck_vs_is_found_near_the_truth() -> None:
    d = _diagnosed("stribeck")
    vs = d.candidates[0].params["vs_rad_s"]
    assert 0.02 < vs < 0.08


@_group("cogging")
def test_cogging_period_in_cycles_per_revolution() -> None:
    d = _diagnosed("cogging")
    c = d.candidates[0].params["cycles_per_rev"]
    assert c == pytest.approx(300.0, rel=0.002)


@_group("inertia")
def test_json_shape_and_units() -> None:
    d = _diagnosed("inertia")
    j = d.as_json()
    assert j["joint"] == 3 and j["samples"] == d.samples
    assert set(j["base"]) >= {"terms", "rms", "heldout_rms", "fit_percent"}
    for c in j["candidates"]:
        assert set(c) >= {
            "effect",
            "heldout_rms",
            "heldout_gain",
            "delta_bic",
            "significant",
            "params",
            "evidence",
        }
    assert [c["heldout_rms"] for c in j["candidates"]] == sorted(
        c["heldout_rms"] for c in j["candidates"]
    )
    assert all({"axis", "range", "rms"} <= set(w) for w in j["where"])
    assert j["verdict"] == "inertia"


def test_confusable_offset_and_coulomb_on_always_moving_data() -> None:
    """A joint that only ever moves one way: offset and Coulomb are the same column."""
    t = np.arange(20000) / FS
    qd = 0.3 + 0.1 * np.sin(2 * math.pi * 0.3 * t)
    q = np.cumsum(qd) / FS
    rng = np.random.default_rng(0)
    i = 0.5 * np.sin(q) + 0.2 * np.sign(qd) + 0.1 * qd + 0.01 * rng.standard_normal(len(t))
    s = Samples({"t": t, "joint": np.ones(len(t), int), "q": q, "qd": qd, "i": i})
    d = diagnose(s, BASE)
    assert any("offset and coulomb" in w and "at rest" in w for w in d.warnings), d.warnings
