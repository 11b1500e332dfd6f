"""Model terms, modes, the model file and the least-squares fit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.estimation.fit import fit
from firmware_py.model import (
    TERM_TYPES,
    Coulomb,
    Gravity,
    JointModel,
    LookupTable,
    Mode,
    ModelFile,
    ModelFileError,
    Offset,
    Stribeck,
    Viscous,
    make_term,
)
from firmware_py.model.terms import Group

VOCABULARY = [
    "offset",
    "gravity",
    "coulomb",
    "viscous",
    "stribeck",
    "load_friction",
    "against_gravity",
    "cogging",
    "temperature",
    "inertia",
    "backemf",
    "viscous_nonlinear",
    "viscous_sublinear",
    "presliding",
]


def _state(n: int = 4000, seed: int = 0) -> dict[str, np.ndarray]:
    t = np.arange(n) / 500.0
    q = 0.9 * np.sin(0.4 * t) + 0.2 * np.sin(2.1 * t + 1)
    qd = np.gradient(q, t)
    rng = np.random.default_rng(seed)
    return {
        "q": q,
        "qd": qd,
        "qdd": np.gradient(qd, t),
        "temp": 25 + 10 * t / t[-1] + 0.1 * rng.standard_normal(n),
        "i_cmd": np.zeros(n),
    }


def test_vocabulary_is_complete() -> None:
    from firmware_py.diagnosis.candidates import VOCABULARY as DIAGNOSED

    assert set(VOCABULARY) <= set(TERM_TYPES)
    assert set(DIAGNOSED) == set(VOCABULARY)


@settings(max_examples=60, deadline=None)
@given(
    effect=st.sampled_from(VOCABULARY + ["coulomb_gravity_poly"]),
    q=st.floats(-3, 3),
    qd=st.floats(-2, 2),
    temp=st.floats(0, 80),
    coefs_seed=st.integers(0, 1000),
)
def test_scalar_value_equals_regressors_times_coefs(
    effect: str, q: float, qd: float, temp: float, coefs_seed: int
) -> None:
    """The loop's scalar path and the fit's vectorised path are the same function."""
    term = make_term(effect)
    term.coefs = np.random.default_rng(coefs_seed).normal(size=len(term.coef_names))
    if term.group is Group.INERTIA:
        return  # never commanded
    ig = 1.3 * math.sin(q)
    s = {k: np.array([v]) for k, v in dict(q=q, qd=qd, temp=temp, qdd=0.0, ig=ig).items()}
    if effect == "backemf":  # commanded (Kb·N/R·q̇), never seen in the measured current
        assert term.value(q, qd, temp, ig) == pytest.approx(term.coefs[0] * qd)
        assert float(term.predict(s)[0]) == 0.0
        return
    assert term.value(q, qd, temp, ig) == pytest.approx(float(term.predict(s)[0]), abs=1e-9)


def test_modes_combine_terms_as_the_papers_say() -> None:
    m = JointModel(
        [
            Gravity.from_ic(1.5),
            Coulomb(coefs=np.array([0.4])),
            Viscous(coefs=np.array([0.2])),
        ]
    )
    q, qd = 0.3, 0.5
    g = 1.5 * math.cos(q)
    f = 0.4 * math.tanh(qd / 0.01) + 0.2 * qd
    assert m.command(q, qd, 25, Mode.OFF) == 0.0
    assert m.command(q, qd, 25, Mode.GRAVITY) == pytest.approx(g)
    assert m.command(q, qd, 25, Mode.ZFZG) == pytest.approx(g + f)
    assert m.command(q, qd, 25, Mode.LFZG, 0.5) == pytest.approx(g + 0.5 * f)
    with pytest.raises(ValueError):
        m.command(q, qd, 25, Mode.LFZG, 1.5)


def test_gravity_conversions_agree() -> None:
    a = Gravity.from_ic(2.0, q0=0.3)
    assert a.ic == pytest.approx(2.0)
    b = Gravity.from_mass(4.446, 0.41, 0.0706, 160)
    assert b.value(math.pi / 2, 0, 25, 0) == pytest.approx(4.446 * 9.81 * 0.41 / (0.0706 * 160))


def test_fit_recovers_true_coefficients_and_nonlinear_velocity() -> None:
    s = _state()
    true = JointModel(
        [
            Offset(coefs=np.array([0.03])),
            Gravity.from_ic(1.4, 0.2),
            Coulomb(coefs=np.array([0.35])),
            Viscous(coefs=np.array([0.25])),
            Stribeck(coefs=np.array([0.2]), hyper={"vs_rad_s": 0.04}),
        ]
    )
    y = true.predict(s) + 0.005 * np.random.default_rng(1).standard_normal(len(s["q"]))
    m = JointModel.from_effects(["offset", "gravity", "coulomb", "viscous", "stribeck"])
    r = fit(m, s, y)
    got = dict(zip(r.names, r.coefs, strict=True))
    assert got["coulomb.coulomb_A"] == pytest.approx(0.35, rel=0.05)
    assert got["viscous.p1_A"] == pytest.approx(0.25, rel=0.05)
    assert got["gravity.cos_A"] == pytest.approx(1.4 * math.cos(0.2), rel=0.01)
    assert m.term("stribeck").hyper["vs_rad_s"] == pytest.approx(0.04, rel=0.2)
    assert r.r2 > 0.99 and r.rms < 0.01
    assert np.all(np.isfinite(r.stderr)) and np.all(r.stderr > 0)
    assert r.warnings == []  # rich data: every term is separable


def test_fit_warns_when_terms_cannot_be_separated() -> None:
    s = _state()
    s["qd"] = np.abs(s["qd"]) + 0.2  # always moving one way: offset and coulomb look alike
    y = 0.3 + 0.1 * s["qd"]
    r = fit(JointModel.from_effects(["offset", "coulomb", "viscous"]), s, y, search=False)
    assert any("offset" in w and "coulomb" in w for w in r.warnings)


def test_fit_warns_when_a_term_is_a_combination_of_others() -> None:
    """A position table's hat functions sum to one: together they are the offset column,
    though no single pair of columns looks alike."""
    s = _state()
    y = 0.05 + 1.2 * np.cos(s["q"]) + 0.3 * np.tanh(s["qd"] / 0.01)
    table = LookupTable(axis="q", breakpoints=(-1.2, -0.4, 0.4, 1.2), table_group="static")
    m = JointModel([Offset(), table, Coulomb()])
    r = fit(m, s, y, search=False)
    assert not any(" and " in w for w in r.warnings), r.warnings
    assert any(w.startswith("offset.offset_A is nearly a combination") for w in r.warnings), (
        r.warnings
    )


def test_model_file_round_trip_and_history(tmp_path) -> None:
    m = JointModel([Gravity.from_ic(1.2), Coulomb(directional=True, coefs=np.array([0.4, 0.5]))])
    mf = ModelFile({2: m})
    mf.record(2, "first", ["a.csv"], heldout_rms_A=0.05, fit_percent=90.0)
    m.terms.append(Viscous(coefs=np.array([0.1])))
    mf.record(2, "added viscous", ["a.csv"], heldout_rms_A=0.02)
    path = tmp_path / "m.toml"
    mf.save(path)
    back = ModelFile.load(path)
    assert back.joint().effects == ["gravity", "coulomb", "viscous"]
    assert [v.version for v in back.versions(2)] == [1, 2]
    assert back.history[0].model.effects == ["gravity", "coulomb"]
    assert back.joint(2).command(0.2, 0.1, 25, Mode.ZFZG) == pytest.approx(
        m.command(0.2, 0.1, 25, Mode.ZFZG)
    )


def test_model_file_errors_name_the_file(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = = not toml")
    with pytest.raises(ModelFileError, match="bad.toml"):
        ModelFile.load(bad)
    bad.write_text('format = "something else"')
    with pytest.raises(ModelFileError, match="not a firmware_py model"):
        ModelFile.load(bad)
    with pytest.raises(ModelFileError, match="no such"):
        ModelFile.load(tmp_path / "missing.toml")


def test_dahl_state_follows_the_path_with_memory() -> None:
    """Pre-sliding (Dahl): z relaxes towards the direction of travel with e^(−distance/x_p),
    keeps its value at rest and at a reversal, and depends on the path, not the speed."""
    from firmware_py.model.terms import dahl_state

    xp = 0.01
    q = np.r_[np.linspace(0, 0.05, 200), np.full(50, 0.05), np.linspace(0.05, 0.04, 100)]
    z = dahl_state(q, xp)
    # a reference: the sample-by-sample exact update of dz/dq = (1 − z·s)/x_p
    ref = np.zeros_like(q)
    for k in range(1, len(q)):
        dq = q[k] - q[k - 1]
        s = np.sign(dq)
        ref[k] = ref[k - 1] if s == 0 else s - (s - ref[k - 1]) * math.exp(-abs(dq) / xp)
    np.testing.assert_allclose(z, ref, atol=1e-12)
    assert z[199] == pytest.approx(1 - math.exp(-0.05 / xp), rel=1e-9)
    assert np.all(z[200:250] == z[199])  # at rest it holds
    assert z[-1] < z[249]  # after the reversal it falls
    # the same path at half the speed (twice the samples) gives the same state
    q2 = np.interp(np.linspace(0, len(q) - 1, 2 * len(q)), np.arange(len(q)), q)
    assert dahl_state(q2, xp)[-1] == pytest.approx(z[-1], abs=1e-9)


def test_presliding_scalar_path_is_the_regressor_along_a_path() -> None:
    t = make_term("presliding", hyper={"distance_rad": 0.004})
    t.coefs = np.array([0.3])
    q = 0.02 * np.sin(np.linspace(0, 6 * math.pi, 600))
    qd = np.gradient(q)
    want = t.predict({"q": q, "qd": qd})
    got = [t.value(float(a), float(b), 25.0, 0.0) for a, b in zip(q, qd, strict=True)]
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_inertia_q_ddot_bandwidth_is_a_shape_parameter() -> None:
    """qdd_cutoff_hz > 0: q̈ from q̇ low-passed there; 0: the state's q̈. A slow motion under
    fast noise: the narrow estimate is closer to the true q̈ than the wide one."""
    from firmware_py.model.terms import make_term

    rng = np.random.default_rng(3)
    t = np.arange(0, 20, 0.01)
    true_qdd = -((2 * np.pi * 0.3) ** 2) * np.sin(2 * np.pi * 0.3 * t)
    qd = np.cos(2 * np.pi * 0.3 * t) * 2 * np.pi * 0.3 + rng.normal(0, 0.02, len(t))
    state = {"t": t, "qd": qd, "qdd": np.zeros_like(t)}
    plain = make_term("inertia")
    assert np.all(plain.regressors(state) == 0.0)  # the state's q̈, as it is
    err = {}
    for cut in (3.0, 20.0):
        term = make_term("inertia", hyper={"qdd_cutoff_hz": cut})
        err[cut] = float(np.sqrt(np.mean((term.regressors(state)[:, 0] - true_qdd) ** 2)))
    assert err[3.0] < 0.5 * err[20.0]
    assert make_term("inertia").copy().hyper == {"qdd_cutoff_hz": 0.0}
