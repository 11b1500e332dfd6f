"""The seed papers' identification procedures, run over the bus against the emulator in
lock-step simulated time, checked against the scenario's physical truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.emulator import load_scenario
from firmware_py.identification.analysis import gravity_model
from firmware_py.identification.identified import identified_model
from firmware_py.identification.plans import RPM, Swing
from firmware_py.identification.procedures import Options, build
from firmware_py.identification.runner import default_config, experiment_limits, run_sim
from firmware_py.identification.source import ExperimentSource, Range
from firmware_py.model import Mode
from firmware_py.sim.experiments import acceptance_figures, acceptance_setup

pytestmark = pytest.mark.slow  # the papers' experiments in lock-step: ~3.5 min of CPU

DEG = math.pi / 180
TEO_RANGE = Range(-10 * DEG, 120 * DEG)
JITRI_RANGE = Range(-95 * DEG, 95 * DEG)
EQ18 = np.array([0.1276, -0.248, 0.06986, 1.581])  # seed 000's p1..p4
# the tests that read the teo_shoulder oscillate run (directly or through torque-steps) run on one
# worker (--dist loadgroup), so the two lock-step experiments are run once, not once per worker
TEO_RUNS = pytest.mark.xdist_group("ident-papers-teo")


def _run(scenario, name, r, opt, *, start, gravity=None, velocity=3.0):
    proc = build(name, r, opt, gravity)
    ff = None
    if gravity is not None:
        ff = lambda q, qd: gravity.command(q, qd, 25.0, Mode.GRAVITY)  # noqa: E731
    src = ExperimentSource(1, proc.segments, r, feedforward=ff, current_limit=5.0)
    cfg = default_config(1, 1000.0, experiment_limits(src, velocity=velocity, current=5.5))
    out = run_sim(scenario, src, cfg, q_start_guess=start)
    assert out.aborted is None, out.aborted
    return proc.analyse(out.samples), out


@pytest.fixture(scope="module")
def teo_oscillate():
    sc = load_scenario("teo_shoulder")
    opt = Options(poses=[a * DEG for a in (0, 35, 70, 105)], swing=Swing(cycles=1))
    res, _ = _run(sc, "oscillate", TEO_RANGE, opt, start=0.0)
    return sc, res


@TEO_RUNS
def test_oscillate_recovers_ic_and_separates_friction_from_gravity(teo_oscillate):
    sc, res = teo_oscillate
    truth = sc.truth()
    ic, ic_se = res.extra["Ic_A"]["value"], res.extra["Ic_A"]["stderr"]
    assert ic == pytest.approx(truth["gravity_current_A"], rel=0.03)
    assert ic_se < 0.01 * ic
    # teo hangs at q = 0: Ig = Ic·sin(q) = Ic·cos(q − 90°)
    assert math.degrees(res.extra["q0_rad"]["value"]) == pytest.approx(90.0, abs=1.0)
    # friction: the mean of the two directions' true friction at the swing speed
    v = np.mean([p["speed_rad_s"] for p in res.extra["poses"]])
    f_ccw = truth["coulomb_pos_A"] + truth["viscous_pos_A_per_rad_s"] * v
    f_cw = truth["coulomb_neg_A"] + truth["viscous_neg_A_per_rad_s"] * v
    assert res.extra["friction_A"]["mean"] == pytest.approx(0.5 * (f_ccw + f_cw), rel=0.03)
    # and the direction asymmetry is named, not folded into gravity
    assert res.fit("gravity").params["offset_A"][0] == pytest.approx(
        0.5 * (f_ccw - f_cw), abs=0.005
    )
    assert "cannot tell them apart" in res.report()


def test_speed_sweep_reproduces_seed000_eq18():
    # jitri_link's friction curve is eq. 18 in x = v / 20 r/min; its ccw and cw sit at
    # 1.7 A and 1.4 A (Fig. 8) around it, so (I_ccw − I_cw)/2 follows eq. 18 itself
    sc = load_scenario("jitri_link")
    opt = Options(speeds=[v * RPM for v in range(1, 42, 4)], speed_unit=20 * RPM)
    res, out = _run(sc, "speed-sweep", JITRI_RANGE, opt, start=-90 * DEG, velocity=6.0)
    cf = res.fit("eq18")
    p = np.array([cf.params[k][0] for k in ("p1_A", "p2_A", "p3_A", "p4_A")])
    np.testing.assert_allclose(p, EQ18, rtol=0.05)
    assert cf.r2 >= 0.98
    points = res.extra["points"]
    assert points[0]["speed_rpm"] == pytest.approx(1.0, rel=0.05)
    assert points[-1]["speed_rpm"] == pytest.approx(41.0, rel=0.05)
    # Fig. 8's level: the friction current stays within about 1.5–1.8 A over 1–41 r/min
    friction = [pt["if_A"] for pt in points]
    assert min(friction) > 1.5 and max(friction) < 1.8
    # the inertia taken from the ramps is the emulator's
    truth = sc.truth()
    j_true = truth["inertia"] / truth["kt_link"]
    assert res.extra["inertia_A_s2_per_rad"]["value"] == pytest.approx(j_true, rel=0.05)


@pytest.fixture(scope="module")
def teo_torque_steps(teo_oscillate):
    sc, osc = teo_oscillate
    gm = gravity_model(osc)  # the identified gravity, fed forward as in seed 001
    res, _ = _run(sc, "torque-steps", TEO_RANGE, Options(), start=0.0, gravity=gm, velocity=4.0)
    return sc, osc, res


@TEO_RUNS
def test_torque_steps_reproduce_seed001_eq20(teo_torque_steps):
    sc, _, res = teo_torque_steps
    truth = sc.truth()
    pos, neg = res.fit("eq20_pos").params, res.fit("eq20_neg").params
    assert pos["alpha_A_per_rad_s"][0] == pytest.approx(truth["viscous_pos_A_per_rad_s"], rel=0.1)
    assert pos["beta_A"][0] == pytest.approx(truth["coulomb_pos_A"], rel=0.1)
    assert neg["alpha_A_per_rad_s"][0] == pytest.approx(truth["viscous_neg_A_per_rad_s"], rel=0.1)
    assert neg["beta_A"][0] == pytest.approx(truth["coulomb_neg_A"], rel=0.1)
    # eq. 22 is the lowering branch, τ_fg (eq. 23) what lifting adds to it
    sym = res.fit("eq22_23").params
    assert sym["alpha_A_per_rad_s"][0] == pytest.approx(neg["alpha_A_per_rad_s"][0], rel=0.02)
    assert sym["beta_A"][0] == pytest.approx(neg["beta_A"][0], rel=0.02)
    lift_extra = pos["beta_A"][0] - neg["beta_A"][0]
    assert sym["fg_c0_A"][0] + sym["fg_cq_A_per_rad"][0] * 0.8 == pytest.approx(
        lift_extra, abs=0.02
    )
    steps = res.extra["steps"]
    assert len(steps) == 14
    assert {s["taken"] for s in steps} >= {"stabilised", "did not move"}


@TEO_RUNS
def test_hand_guiding_acceptance_passes_with_the_identified_model(teo_torque_steps):
    """Issue 2's hold, glide and effort criteria, with the identified model instead of the
    true one (teo_shoulder: gravity, directional Coulomb, directional viscous). The true
    model's figures are tests/test_acceptance.py's; `firmware-py demo --json` prints them."""
    sc, osc, steps = teo_torque_steps
    truth_sc, _ = acceptance_setup()
    assert set(truth_sc.effects) == set(sc.effects)
    got = acceptance_figures(setup=(truth_sc, identified_model(osc, steps)))
    assert got["hold_drift_deg"] < 0.5
    assert got["off_fall_deg"] > 30.0
    assert got["glide_variation"] < 0.15
    assert got["lfzg_final_speed_dps"] < 0.2
    assert got["effort_ratio"] < 0.1
