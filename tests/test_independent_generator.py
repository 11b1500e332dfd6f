"""The independent generator itself: its physics, sensors and noise are what it says they are."""

from __future__ import annotations

import json
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from independent.corpus import build_corpus
from independent.generator import (
    CURRENT_LSB,
    EFFECTS,
    ENC_STEP,
    GEAR,
    K_LINK,
    Generated,
    dahl_along,
    generate,
    joint_parameters,
    law,
    make_dataset,
    write_csv,
    write_csv_rows,
)

from firmware_py.data.samples import read_csv


@cache
def gen(effect: str | None, rate: int = 100, seed: int = 0) -> Generated:
    return generate(effect, rate, seed)


def _friction(
    p: dict[str, float], hidden: str | None, v: np.ndarray, **kw: np.ndarray
) -> np.ndarray:
    n = len(v)
    phi = kw.get("phi", np.full(n, 1.0))
    a = kw.get("a", np.zeros(n))
    temp = kw.get("temp", np.full(n, p["T_amb"]))
    _, f = law(p, hidden, phi, v, a, temp, kw.get("dahl"))
    return f


def test_coulomb_is_a_true_step_and_sticks_at_rest() -> None:
    p = joint_parameters(None, 0)
    f = _friction(p, None, np.array([-1e-9, 1e-9, 1e-6]))
    assert f[1] - f[0] == pytest.approx(2 * p["Fc"], rel=1e-6)  # no tanh, no ramp
    assert f[2] == pytest.approx(p["Fc"] + p["Fv"] * 1e-6)
    # at rest the friction holds its value for the last direction: the controller's current
    held = _friction(p, None, np.array([0.0, -0.01, 0.0, 0.0]))
    assert held[0] == 0.0 and held[2] == held[3] == pytest.approx(-p["Fc"])


def test_sharp_step_in_the_generated_current() -> None:
    """At a move's start the noise-free current jumps by the full friction within one sample."""
    g = gen(None, 1000)
    p = g.params
    start = np.flatnonzero((g.v[:-1] == 0) & (g.v[1:] != 0)) + 1
    moving = np.flatnonzero(g.v != 0)
    jumps = []
    for k in start:
        before = moving[moving < k]
        if len(before) == 0 or np.sign(g.v[before[-1]]) == np.sign(g.v[k]):
            continue  # not a reversal
        # friction part of the clean current: remove gravity, inertia and the offset
        rest = (p["M_grav"] * np.sin(g.phi[k - 1 : k + 1]) + p["J"] * g.a[k - 1 : k + 1]) / K_LINK
        fr = g.clean[k - 1 : k + 1] - rest - p["offset_A"]
        jumps.append(abs(fr[1] - fr[0]))
    assert len(jumps) > 20
    # every reversal through rest: the full 2·Fc in one 1 ms step (viscous adds < 1 mA)
    assert np.median(jumps) == pytest.approx(2 * p["Fc"] / K_LINK, abs=0.002)


def test_encoder_is_18_bit_and_current_1_mA() -> None:
    g = gen(None, 250)
    counts = g.columns["q"] / ENC_STEP
    assert np.max(np.abs(counts - np.round(counts))) < 1e-6
    steps = np.unique(np.abs(np.diff(np.round(counts)))[g.phase[1:] == "cruise_p0.002"])
    assert set(steps.astype(int)) <= {0, 1}  # the slowest cruise moves one count at a time
    for c in ("i", "i_cmd"):
        x = g.columns[c] / CURRENT_LSB
        assert np.max(np.abs(x - np.round(x))) < 1e-6
    assert len(np.unique(g.columns["i"])) > 500


def test_true_noise_is_reported_coloured_and_of_the_stated_size() -> None:
    for rate in (100, 1000):
        g = gen(None, rate)
        n = g.columns["i"] - g.clean
        assert g.true_noise_rms_A == pytest.approx(float(np.sqrt(np.mean(n**2))), rel=1e-9)
        p = g.params
        expect = np.sqrt(p["noise_ou_A"] ** 2 + p["noise_white_A"] ** 2 + CURRENT_LSB**2 / 12)
        assert g.true_noise_rms_A == pytest.approx(expect, rel=0.1)
        x = n - n.mean()
        lag1 = float(np.dot(x[1:], x[:-1]) / np.dot(x, x))
        assert lag1 > 0.3, f"{rate} Hz: noise lag-1 autocorrelation {lag1:.2f}: white"
        assert 0.005 <= g.true_noise_rms_A <= 0.03
    # an offset that a fit must find: the noise has zero mean, the clean current does not
    assert abs(n.mean()) < 0.003 and abs(p["offset_A"]) >= 0.015


def test_qd_has_the_right_sign_on_the_slowest_cruises() -> None:
    for rate in (100, 1000):
        g = gen(None, rate)
        qd = g.columns["qd"]
        for name, sign in (("cruise_p0.002", 1), ("cruise_n0.002", -1)):
            m = (g.phase == name) & (np.abs(g.v) > 0.0019)  # the cruise proper, not the ramps
            assert m.sum() > 100
            assert np.all(np.sign(qd[m]) == sign)
            assert np.median(qd[m]) == pytest.approx(sign * 0.002, rel=0.05)


def test_design_is_the_same_for_every_dataset() -> None:
    ref = gen(None)
    for e in ("stribeck", "presliding", "cogging", "inertia"):
        g = gen(e)
        assert np.array_equal(g.phase, ref.phase)
        assert np.array_equal(g.columns["t"], ref.columns["t"])
    t = ref.columns["t"]
    assert t[-1] < 250  # keeps the corpus diagnosable
    speeds = [float(s[8:]) for s in set(ref.phase) if s.startswith("cruise_")]
    assert min(speeds) == pytest.approx(0.002) and 1.5 <= max(speeds) <= 2.0
    assert np.max(np.abs(ref.a)) > 8  # real accelerations
    assert np.ptp(ref.columns["temp"]) > 3  # the session warms the joint


def test_negative_seeds_differ_and_are_deterministic() -> None:
    a, b = gen(None, 100, 100), gen(None, 100, 101)
    assert a.params != b.params
    assert not np.array_equal(a.columns["i"], b.columns["i"])
    again = generate(None, 100, 100)
    assert np.array_equal(again.columns["i"], a.columns["i"])


@pytest.mark.parametrize("effect", EFFECTS)
def test_oracle_reaches_the_true_noise(effect: str) -> None:
    """The true law on the reported columns alone ends within 1.1× the true noise, so a 1.3×
    target for the tool is fair."""
    g = gen(effect, 100)
    assert g.oracle_ratio < 1.1


def test_oracle_at_1_kHz() -> None:
    assert gen(None, 1000).oracle_ratio < 1.1
    assert gen("stribeck", 1000).oracle_ratio < 1.1


def test_stribeck_bump_is_same_signed_and_dies_within_a_few_vs() -> None:
    p = joint_parameters("stribeck", 0)
    v = np.array([0.002, -0.002, 6 * p["vs"], -6 * p["vs"]])
    d = _friction(p, "stribeck", v) - _friction(p, None, v)
    fs_fc = (p["Fs_ratio"] - 1) * p["Fc"]
    assert d[0] > 0.6 * fs_fc and d[1] == pytest.approx(-d[0])
    assert abs(d[2]) < 0.01 * fs_fc


def test_load_friction_is_odd_in_v_and_even_in_gravity() -> None:
    p = joint_parameters("load_friction", 0)
    phi = np.array([0.1, 1.5, 1.5, -0.1])
    v = np.array([0.3, 0.3, -0.3, 0.3])
    d = _friction(p, "load_friction", v, phi=phi) - _friction(p, None, v, phi=phi)
    assert d[1] > 5 * d[0] > 0  # grows with |gravity|
    assert d[2] == pytest.approx(-d[1]) and d[3] == pytest.approx(d[0])


def test_cogging_is_periodic_in_the_motor_angle() -> None:
    g = gen("cogging", 1000)
    p = g.params
    phi = np.linspace(0.5, 0.5 + 2 * np.pi / GEAR, 400)
    i0, _ = law(p, "cogging", phi, np.full(400, 0.01), np.zeros(400), np.full(400, 25.0), None)
    i1, _ = law(p, None, phi, np.full(400, 0.01), np.zeros(400), np.full(400, 25.0), None)
    r = i0 - i1
    assert r[0] == pytest.approx(r[-1], abs=1e-9)  # one motor turn = 2π/N at the link
    assert np.ptp(r) > 0.05
    # and it is in the data: the clean current minus the effect-free law
    clean_free, _ = law(p, None, g.phi, g.v, g.a, np.full(len(g.v), 25.0), None)
    resid = g.clean - p["offset_A"] - clean_free
    assert np.std(resid) > 0.02


def test_temperature_lowers_friction_as_the_grease_warms() -> None:
    g = gen("temperature", 100)
    p = g.params
    v = np.array([0.5, 0.5])
    warm = np.array([p["T_amb"], p["T_amb"] + 8])
    f = _friction(p, "temperature", v, temp=warm)
    assert f[0] == pytest.approx(_friction(p, None, v)[0])
    assert 0.8 * f[0] < f[1] < 0.95 * f[0]
    temp = g.columns["temp"]
    assert temp[-1] - temp[0] > 3 and np.all(np.diff(temp) > -0.25)


def test_viscous_nonlinear_is_odd_and_grows_past_a_speed() -> None:
    p = joint_parameters("viscous_nonlinear", 0)
    v = np.array([0.1, 1.75, -1.75])
    d = (_friction(p, "viscous_nonlinear", v) - _friction(p, None, v)) / K_LINK
    assert abs(d[0]) < 0.01 and 0.1 < d[1] < 0.25 and d[2] == pytest.approx(-d[1])


def test_gear_ripple_grows_with_the_transmitted_torque_at_twice_the_motor_rate() -> None:
    p = joint_parameters("gear_ripple", 0)
    phi = np.linspace(0.2, 0.2 + 2 * np.pi / GEAR, 400, endpoint=False)  # one motor turn
    v = np.full(len(phi), 0.1)
    on, _ = law(p, "gear_ripple", phi, v, np.zeros(len(phi)), np.full(len(phi), p["T_amb"]), None)
    off, _ = law(p, None, phi, v, np.zeros(len(phi)), np.full(len(phi), p["T_amb"]), None)
    ripple = (on - off) * K_LINK / (p["M_grav"] * np.sin(phi))
    spectrum = np.abs(np.fft.rfft(ripple))
    assert int(np.argmax(spectrum[1:])) + 1 == 2  # twice per motor turn
    assert np.max(np.abs(ripple)) == pytest.approx(p["hd_ripple"], rel=0.05)


def test_against_gravity_adds_friction_only_while_lifting() -> None:
    p = joint_parameters("against_gravity", 0)
    v = np.array([0.5, -0.5, 0.5, -0.5])
    phi = np.array([1.0, 1.0, -0.3, -0.3])  # above / below hanging: gravity pulls either way
    d = (_friction(p, "against_gravity", v, phi=phi) - _friction(p, None, v, phi=phi)) / K_LINK
    lift = (p["lift_c"] + 0.5 * p["lift_b"]) / K_LINK
    assert d[0] == pytest.approx(lift) and d[1] == 0.0  # up at phi = 1 lifts, down lowers
    assert d[2] == 0.0 and d[3] == pytest.approx(-lift)


def test_viscous_sublinear_is_odd_and_rises_less_than_linearly() -> None:
    p = joint_parameters("viscous_sublinear", 0)
    v = np.array([0.01, 0.1, 1.0, -1.0])
    d = (_friction(p, "viscous_sublinear", v) - _friction(p, None, v)) / K_LINK
    assert 0.1 <= d[2] <= 0.16 and d[3] == pytest.approx(-d[2])
    # concave: a tenth of the speed keeps far more than a tenth of the drag
    assert d[1] > 0.15 * d[2] and d[0] > 0.15 * d[1]


def test_presliding_builds_up_over_the_presliding_distance() -> None:
    p = joint_parameters("presliding", 0)
    x_ps = p["x_ps"]
    x = np.concatenate([np.linspace(0, 0.05, 500), np.linspace(0.05, 0.05 - 20 * x_ps, 2000)])
    f = dahl_along(x, p["Fc"], x_ps)
    k0 = 500
    assert f[k0 - 1] == pytest.approx(p["Fc"], rel=1e-3)  # sliding forward
    back = np.abs(x[k0:] - x[k0 - 1])
    at = np.searchsorted(back, x_ps)
    assert f[k0 + at] == pytest.approx(p["Fc"] * (2 * np.exp(-1) - 1), abs=0.02 * p["Fc"])
    assert f[-1] == pytest.approx(-p["Fc"], rel=1e-3)
    deg = np.rad2deg(3 * x_ps)
    assert 0.1 <= deg <= 1.0
    # in the data, the current at reversals lags the sharp law
    g = gen("presliding", 1000)
    sharp, _ = law(g.params, None, g.phi, g.v, g.a, np.full(len(g.v), 25.0), None)
    d = g.clean - g.params["offset_A"] - sharp
    rev = g.phase == "reversal"
    assert np.sqrt(np.mean(d[rev] ** 2)) > 0.1
    fast = np.abs(g.v) > 0.5
    assert np.sqrt(np.mean(d[fast] ** 2)) < 0.02


def test_backemf_current_falls_short_only_at_speed() -> None:
    g = gen("backemf", 250)
    short = g.columns["i_cmd"] - g.columns["i"] + g.params["offset_A"]
    assert short.max() > 0.5
    big = short > 0.1
    assert big.sum() > 50 and np.all(np.abs(g.v[big]) > 0.6)
    ref = gen(None, 250)
    ref_short = ref.columns["i_cmd"] - ref.clean
    assert np.max(np.abs(ref_short)) < 0.06  # a drive with headroom delivers its command


def test_inertia_is_in_every_dataset() -> None:
    g = gen(None, 1000)
    p = g.params
    no_j, _ = law({**p, "J": 0.0}, None, g.phi, g.v, g.a, np.full(len(g.v), 25.0), None)
    d = g.clean - p["offset_A"] - no_j
    assert np.max(np.abs(d)) > 0.4
    assert p["J"] / K_LINK == pytest.approx(g.truth.get("inertia_A_per_rad_s2", p["J"] / K_LINK))


def test_csv_reads_in_the_tool_and_index(tmp_path: Path) -> None:
    d = make_dataset("stribeck", 100, 0, tmp_path)
    s = read_csv(d.csv_path)
    assert len(s) == d.rows and s.joints == [3]
    for c in ("q", "qd", "i", "i_cmd", "temp", "phase"):
        assert s.has(c)
    assert d.truth["vs_rad_s"] == pytest.approx(d.joint_params["vs"])
    build_corpus(tmp_path / "c", rates=[100], effects=["offset"], negatives=1)
    doc = json.loads((tmp_path / "c" / "corpus.json").read_text())
    assert [x["hidden"] for x in doc["datasets"]] == ["offset", None]
    assert doc["datasets"][0]["base_terms"] == ["gravity", "coulomb", "viscous", "inertia"]


@pytest.mark.parametrize(("effect", "rate"), [("stribeck", 100), (None, 250)])
def test_csv_in_one_pass_has_the_row_writers_bytes(
    effect: str | None, rate: int, tmp_path: Path
) -> None:
    """``write_csv`` formats every row at once; ``csv.writer`` row by row gives the same file,
    also with phase names it must quote."""
    g = gen(effect, rate)
    n = len(g.phase)
    odd = replace(g, phase=np.array((["a,b", 'say "hi"', "x"] * n)[:n]))
    for k, data in enumerate((g, odd)):
        write_csv(data, tmp_path / f"fast{k}.csv")
        write_csv_rows(data, tmp_path / f"rows{k}.csv")
        fast = (tmp_path / f"fast{k}.csv").read_bytes()
        assert fast == (tmp_path / f"rows{k}.csv").read_bytes()
        assert fast.count(b"\r\n") == n + 1
