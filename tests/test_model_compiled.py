"""The compiled all-joints model (issue 11) against the term-by-term model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.model import TERM_TYPES, JointModel, Mode, ModelFile, make_term
from firmware_py.model.compiled import TEMPLATES, NumpyModels, compile_models
from firmware_py.model.compiled import lit as comp_lit
from firmware_py.model.terms import Group

# structural options worth exercising per term kind
OPTIONS: dict[str, list[dict]] = {
    "coulomb": [{"directional": False}, {"directional": True}],
    "speed_poly": [{"powers": (0, 1, 2, 3), "v_scale": 1.7}, {"powers": (1,)}],
    "viscous_nonlinear": [{"powers": (2, 3)}],
    "table": [
        {"axis": "qd", "breakpoints": (-2.0, -0.1, 0.0, 0.3, 2.0)},
        {"axis": "q", "breakpoints": (-1.0, 1.0), "table_group": "static"},
        {"axis": "q", "breakpoints": (-1.0, 0.0, 1.0), "table_group": "gravity"},
    ],
    "cogging": [{"harmonics": 2}],
    "against_gravity": [{"position": True}, {"position": False}],
}
KINDS = sorted(TERM_TYPES)
finite = st.floats(-5.0, 5.0, allow_nan=False)


@st.composite
def terms(draw: st.DrawFn):
    effect = draw(st.sampled_from(KINDS))
    opts = draw(st.sampled_from(OPTIONS.get(effect, [{}])))
    t = make_term(effect, **opts)
    t.coefs = np.array([draw(finite) for _ in t.coef_names])
    for name in list(t.hyper):
        lo, hi = t.hyper_bounds.get(name, (0.005, 2.0))
        if name == "t0_C":
            lo, hi = 0.0, 50.0
        if name == "knee_rad_s":
            lo, hi = 0.0, 1.0
        t.hyper[name] = draw(st.floats(lo, min(hi, 50.0)))
    return t


models = st.lists(st.lists(terms(), min_size=1, max_size=6), min_size=1, max_size=4)
states = st.tuples(
    st.floats(-3.2, 3.2),
    st.one_of(st.floats(-4.0, 4.0), st.sampled_from([0.0, -0.0, 1e-12, -3e-3])),
    st.floats(-20.0, 90.0),
)


@settings(max_examples=150, deadline=None)
@given(models, st.data(), st.sampled_from(list(Mode)), st.floats(0.05, 0.95))
def test_compiled_equals_term_by_term(term_lists, data, mode, xi) -> None:
    ms = {n + 1: JointModel(ts) for n, ts in enumerate(term_lists)}
    cm = compile_models(ms)
    xs = [data.draw(states) for _ in ms]
    w = [data.draw(st.floats(0.0, 1.0)) for _ in ms]  # the controller's friction weight
    got = cm.command([s[0] for s in xs], [s[1] for s in xs], [s[2] for s in xs], mode, xi, w)
    for (node, m), (q, qd, temp), wk, g in zip(ms.items(), xs, w, got, strict=True):
        want = m.command(q, qd, temp, mode, xi, wk)
        assert math.isclose(g, want, rel_tol=1e-12, abs_tol=1e-12), (node, g, want, cm.source)


def test_every_shipped_term_kind_compiles_to_straight_line_code() -> None:
    """A term whose code template no longer matches its ``value`` falls back to a bound call
    (still correct, slower): this says which template to update in model/compiled.py."""
    generic = []
    for effect in KINDS:
        if TERM_TYPES[effect].group is Group.INERTIA or TERM_TYPES[effect].path_dependent:
            continue  # path-dependent terms keep their state in the term: a bound call
        for opts in OPTIONS.get(effect, [{}]):
            t = make_term(effect, **opts)
            t.coefs = np.linspace(0.3, 1.1, len(t.coef_names))
            cm = compile_models({1: JointModel([t])})
            generic += cm.generic_terms
    assert generic == [], f"update the code templates for {generic}"
    straight = {
        k
        for k in KINDS
        if TERM_TYPES[k].group is not Group.INERTIA and not TERM_TYPES[k].path_dependent
    }
    assert set(TEMPLATES) >= straight


def test_a_wrong_template_is_caught_and_the_term_is_called_instead(monkeypatch) -> None:
    import firmware_py.model.compiled as comp

    monkeypatch.setitem(comp.TEMPLATES, "gravity", lambda t, x: "(1.0 + _cos(q))")
    g = make_term("gravity")
    g.coefs = np.array([0.4, 1.2])
    cm = compile_models({1: JointModel([g])})
    assert cm.generic_terms == ["1:gravity"]
    assert cm.command([0.7], [0.0], [25.0], Mode.GRAVITY, 0.5) == [
        JointModel([g]).command(0.7, 0.0, 25.0, Mode.GRAVITY)
    ]


def test_numpy_path_agrees_on_the_shipped_six_joints() -> None:
    from firmware_py.control.config import load_config

    cfg = load_config("six_joints")
    mf = ModelFile.load(cfg.model)  # type: ignore[arg-type]
    ms = {n: mf.joint(n) for n in cfg.nodes}
    rng = np.random.default_rng(4)
    q, qd, temp = rng.uniform(-2, 2, 6), rng.uniform(-1, 1, 6), rng.uniform(20, 60, 6)
    for mode in Mode:
        want = [ms[n].command(q[k], qd[k], temp[k], mode, 0.5) for k, n in enumerate(ms)]
        np.testing.assert_allclose(NumpyModels(ms).command(q, qd, temp, mode, 0.5), want)
        assert compile_models(ms).command(q, qd, temp, mode, 0.5) == pytest.approx(want)


# the templates as full products (no zero coefficient left out, no branch for the directional
# Coulomb): the simplified ones must give the very same floats, sign of zero included
def _full_gravity(t, x) -> str:
    return f"({comp_lit(t.coefs[0])} * _cos(q) + {comp_lit(t.coefs[1])} * _sin(q))"


def _full_coulomb(t, x) -> str:
    sg = x.sign()
    if getattr(t, "directional", False):
        c0, c1 = comp_lit(t.coefs[0]), comp_lit(t.coefs[1])
        return f"({c0} * _max({sg}, 0.0) + {c1} * _min({sg}, 0.0))"
    return f"({comp_lit(t.coefs[0])} * {sg})"


def _full_table(t, x) -> str:
    bp, c, v = t.breakpoints, t.coefs, ("q" if t.axis == "q" else "qd")
    segs = []
    for k in range(len(bp) - 1):
        w = f"(({v} - {comp_lit(bp[k])}) / {comp_lit(bp[k + 1] - bp[k])})"
        seg = f"(1.0 - {w}) * {comp_lit(c[k])} + {w} * {comp_lit(c[k + 1])}"
        segs.append(seg if k == len(bp) - 2 else f"{seg} if {v} < {comp_lit(bp[k + 1])} else")
    return (
        f"({comp_lit(c[0])} if {v} <= {comp_lit(bp[0])} else {comp_lit(c[-1])} if {v} >= "
        f"{comp_lit(bp[-1])} else " + " ".join(segs) + ")"
    )


zeroish = st.one_of(st.sampled_from([0.0, -0.0, 0.0, 1.5, -0.7]), finite)
sparse_terms = st.one_of(
    st.builds(lambda a, b: ("gravity", {}, (a, b)), zeroish, zeroish),
    st.builds(lambda a, b: ("coulomb", {"directional": True}, (a, b)), zeroish, zeroish),
    st.builds(
        lambda cs, g: (
            "table",
            {"axis": "qd", "breakpoints": (-2.0, -0.1, 0.0, 0.3, 2.0), "table_group": g},
            cs,
        ),
        st.tuples(*[zeroish] * 5),
        st.sampled_from(["friction", "static", "gravity"]),
    ),
)
sparse_states = st.tuples(
    st.one_of(st.floats(-3.2, 3.2), st.sampled_from([0.0, -0.0, math.nan])),
    st.one_of(st.floats(-4.0, 4.0), st.sampled_from([0.0, -0.0, -0.1, 0.3, math.nan, math.inf])),
)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.lists(sparse_terms, min_size=1, max_size=4), min_size=1, max_size=3),
    st.data(),
    st.sampled_from(list(Mode)),
)
def test_simplified_templates_equal_the_full_products_bit_for_bit(joint_terms, data, mode) -> None:
    import firmware_py.model.compiled as comp

    ms = {}
    for n, spec in enumerate(joint_terms):
        ts = []
        for effect, opts, coefs in spec:
            t = make_term(effect, **opts)
            t.coefs = np.array(coefs, dtype=float)
            ts.append(t)
        ms[n + 1] = JointModel(ts)
    xs = [data.draw(sparse_states) for _ in ms]
    w = [data.draw(st.sampled_from([0.0, 0.4, 1.0])) for _ in ms]
    args = ([s[0] for s in xs], [s[1] for s in xs], [25.0] * len(ms), mode, 0.5, w)
    saved = dict(comp.TEMPLATES)
    try:
        simplified = compile_models(ms)
        comp.TEMPLATES.update(gravity=_full_gravity, coulomb=_full_coulomb, table=_full_table)
        full = compile_models(ms)
    finally:
        comp.TEMPLATES.clear()
        comp.TEMPLATES.update(saved)
    assert simplified.generic_terms == full.generic_terms == []
    try:
        want = full.command(*args)
    except ValueError:  # cos/sin of ±inf: the simplified code must raise as well
        with pytest.raises(ValueError):
            simplified.command(*args)
        return
    got = simplified.command(*args)
    for g, f in zip(got, want, strict=True):
        assert (math.isnan(g) and math.isnan(f)) or (
            g == f and math.copysign(1.0, g) == math.copysign(1.0, f)
        ), (g, f, simplified.source)
