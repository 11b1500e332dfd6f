"""Each friction effect behaves as its physics says: constant torque in, steady velocity out.

The expected speeds are solved here from the effect's physical law with scipy, independently of
the emulator's sub-step loop, and each test also checks that switching the effect off changes
the outcome (so the test can fail).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from firmware_py.emulator import HandScript, Push, Rig, Scenario, SpringDrag, load_scenario
from firmware_py.protocol import DriveState

TEO = load_scenario("teo_shoulder")


def steady_velocity(sc: Scenario, current: float, seconds: float = 3.0) -> tuple[float, Rig]:
    """Constant current for ``seconds``; setpoints every 5 ms and 200 Hz feedback keep it fast."""
    rig = Rig(sc.replace_drive(feedback_hz=200.0))
    rig.run(seconds, current=current, dt=0.005)
    v = rig.node.joints[0].qd
    rig.close()
    return v, rig


def _cv(sc: Scenario, v: float) -> float:
    """Coulomb + viscous friction of the scenario at speed v (steady state, the sign law)."""
    t = sc.truth()
    fc = t["coulomb_pos_Nm"] if v >= 0 else t["coulomb_neg_Nm"]
    b = t["viscous_pos_Nms"] if v >= 0 else t["viscous_neg_Nms"]
    return fc * math.copysign(1.0, v) + b * v


@pytest.mark.parametrize("current", [0.8, -0.8, 0.4])
def test_coulomb_and_viscous_steady_velocity(current: float) -> None:
    sc = TEO.only_effects("coulomb", "viscous")
    tau = current * sc.truth()["kt_link"]
    v, rig = steady_velocity(sc, current)
    if current == 0.4:
        assert abs(tau) < sc.truth()["coulomb_pos_Nm"]
        assert v == 0.0  # below breakaway the sign law sticks: no creep (a tanh law would)
        return
    expected = brentq(lambda v: _cv(sc, v) - tau, -5, 5)
    assert v == pytest.approx(expected, rel=0.01)
    assert rig.latest[("Encoder", 1)]["velocity"] == pytest.approx(expected, rel=0.02)
    # the direction-dependent levels matter: with the other direction's values it differs
    swapped = TEO.with_effects(
        coulomb={"pos_Nm": 6.62, "neg_Nm": 5.535}, viscous={"pos_Nms": 3.236, "neg_Nms": 5.825}
    ).only_effects("coulomb", "viscous")
    v2, _ = steady_velocity(swapped, current)
    assert abs(v2 - v) > 0.05 * abs(v)


@pytest.mark.slow
def test_stribeck_sticks_below_breakaway_and_slides_above_with_hysteresis() -> None:
    sc = TEO.only_effects("coulomb", "viscous", "stribeck")
    fs = sc.truth()["stribeck.fs_Nm"]
    ktn = sc.truth()["kt_link"]
    with Rig(sc) as rig:
        j = rig.node.joints[0]
        rig.run(1.0, current=0.95 * fs / ktn)  # 95% of the stiction: stays put
        assert j.qd == 0.0 and j.q == 0.0
        rig.run(2.0, current=1.1 * fs / ktn)  # 110%: breaks away and slides
        fc, b = sc.truth()["coulomb_pos_Nm"], sc.truth()["viscous_pos_Nms"]
        vs, a = sc.truth()["stribeck.vs_rad_s"], sc.truth()["stribeck.exponent"]

        def law(v: float, tau: float) -> float:
            return fc + (fs - fc) * math.exp(-((v / vs) ** a)) + b * v - tau

        assert j.qd == pytest.approx(brentq(law, 1e-6, 5, args=(1.1 * fs,)), rel=0.01)
        # back to 95%: the same torque that could not start it now keeps it sliding
        rig.run(2.0, current=0.95 * fs / ktn)
        # (the sliding root: above the Stribeck dip)
        assert j.qd == pytest.approx(brentq(law, 3 * vs, 5, args=(0.95 * fs,)), rel=0.01)
        assert j.qd > 0.2
    # without Stribeck the same 95% torque moves the joint from rest
    v, _ = steady_velocity(TEO.only_effects("coulomb", "viscous"), 0.95 * fs / ktn, 1.0)
    assert v > 0.2


@pytest.mark.slow
def test_load_dependent_friction_grows_with_the_transmitted_torque() -> None:
    """A hand torque carried by the gear (motor at 0 A) raises friction by mu·|torque|."""
    base = TEO.only_effects("coulomb", "viscous")
    sc = base.with_effects(load_friction={"mu": 0.1})
    fc, b = base.truth()["coulomb_pos_Nm"], base.truth()["viscous_pos_Nms"]
    speeds = {}
    for name, s in (("with", sc), ("without", base)):
        with Rig(s) as rig:
            rig.node.set_hand(1, HandScript([Push(0.0, 10.0, 12.0)]))
            rig.run(3.0, current=0.0)
            speeds[name] = rig.node.joints[0].qd
            assert rig.node.joints[0].hand_peak == pytest.approx(12.0)
    assert speeds["with"] == pytest.approx((12.0 * 0.9 - fc) / b, rel=0.01)
    assert speeds["without"] == pytest.approx((12.0 - fc) / b, rel=0.01)


def test_load_friction_follows_gravity_load_even_in_g_odd_in_v() -> None:
    """Lowering and lifting through the horizontal at equal drive: the extra friction is the
    same size either side of the hanging pose (even in g) and opposes motion (odd in v)."""
    sc = TEO.only_effects("gravity", "load_friction")
    mgl, ktn = sc.truth()["mgl"], sc.truth()["kt_link"]
    mu = sc.truth()["load_friction.mu"]
    for q0 in (math.pi / 2, -math.pi / 2):
        with Rig(sc.replace_joint(q_init_rad=q0)) as rig:
            hold = mgl * math.sin(q0) / ktn
            # hold current plus 1.2× the expected load friction: it lifts slowly
            push = math.copysign(1.2 * mu * mgl / ktn, q0)
            rig.run(0.5, current=hold + push)
            j = rig.node.joints[0]
            assert math.copysign(1, j.qd) == math.copysign(1, q0)
            # with 0.8× it stays (true friction is larger than the push)
            rig2 = Rig(sc.replace_joint(q_init_rad=q0).with_effects(stribeck={"fs_Nm": 0.0}))
            rig2.run(0.5, current=hold + 0.8 * push)
            assert abs(rig2.node.joints[0].q - q0) < 1e-3
            rig2.close()


def test_cogging_is_periodic_in_motor_angle_with_n_times_the_motor_amplitude() -> None:
    sc = TEO.only_effects("cogging").replace_drive(brake_when_disabled=False)
    p = sc.truth()
    N = p["ratio"]
    amps, harms, phases = (
        p["cogging.amplitudes_Nm"],
        p["cogging.harmonics"],
        p["cogging.phases_rad"],
    )
    period = 2 * math.pi / (N * harms[0])  # link angle of one cogging period
    torques = []
    for q0 in (0.1, 0.1 + period, 0.1 + period / 4, 0.1 + 7 * period):
        with Rig(sc.replace_joint(q_init_rad=q0)) as rig:
            # a very stiff hand holds the link: at rest it carries minus the cogging torque
            rig.node.set_hand(1, HandScript([SpringDrag(0.0, 1e-3, q0, q0, 1e6, 2e3)]))
            rig.run(0.3, current=0.0, mode=0)  # bridge off: no current noise
            j = rig.node.joints[0]
            expected = sum(
                N * a * math.sin(h * N * j.q + ph)
                for a, h, ph in zip(amps, harms, phases, strict=True)
            )
            assert -j.hand_torque == pytest.approx(expected, abs=1e-3)
            torques.append(-j.hand_torque)
    assert torques[0] == pytest.approx(torques[1], abs=1e-3)
    assert torques[0] == pytest.approx(torques[3], abs=1e-3)
    assert abs(torques[2] - torques[0]) > 0.1  # a quarter period away it differs
    assert max(abs(t) for t in torques) < N * sum(amps) + 1e-3


@pytest.mark.slow
def test_warm_grease_lowers_friction_as_f0_times_1_minus_k_dT() -> None:
    base = TEO.only_effects("coulomb", "viscous").with_effects(temperature=True)
    t = base.truth()
    kc, kv, t0 = t["temperature.k_coulomb_per_K"], t["temperature.k_viscous_per_K"], 25.0
    tau = 0.8 * t["kt_link"]
    # a big heat capacity keeps the temperature where it starts over the run
    speeds = {}
    for temp in (25.0, 60.0):
        sc = base.replace_joint(temperature_init_C=temp, heat_capacity_J_K=1e7)
        v, _ = steady_velocity(sc, 0.8)
        d = temp - t0
        expect = (tau - t["coulomb_pos_Nm"] * (1 - kc * d)) / (t["viscous_pos_Nms"] * (1 - kv * d))
        assert v == pytest.approx(expect, rel=0.01)
        speeds[temp] = v
    assert speeds[60.0] > 1.3 * speeds[25.0]
    # switched off, temperature does not matter
    cold, _ = steady_velocity(TEO.only_effects("coulomb", "viscous"), 0.8)
    warm, _ = steady_velocity(
        TEO.only_effects("coulomb", "viscous").replace_joint(temperature_init_C=60.0), 0.8
    )
    assert warm == pytest.approx(cold, rel=1e-3)


@pytest.mark.slow
def test_high_speed_friction_rises_faster_than_linear_past_the_knee() -> None:
    base = TEO.only_effects("coulomb", "viscous").replace_joint(bus_voltage_V=48.0)
    sc = base.with_effects(high_speed=True)
    t = sc.truth()
    knee, gain, ex = t["high_speed.knee_rad_s"], t["high_speed.gain_Nm"], t["high_speed.exponent"]
    fc, b, ktn = t["coulomb_pos_Nm"], t["viscous_pos_Nms"], t["kt_link"]

    def law(v: float, tau: float) -> float:
        extra = gain * ((v - knee) / knee) ** ex if v > knee else 0.0
        return fc + b * v + extra - tau

    for current in (0.6, 1.6):  # 12 °/s (below the knee) and well above it
        v_on, _ = steady_velocity(sc, current)
        v_off, _ = steady_velocity(base, current)
        assert v_on == pytest.approx(brentq(law, 1e-4, 10, args=(current * ktn,)), rel=0.01)
        if current < 1:
            assert v_on == pytest.approx(v_off, rel=1e-3)
        else:
            assert v_on < 0.85 * v_off
            assert math.degrees(v_on) > 35


@pytest.mark.slow
@pytest.mark.parametrize("direction", [1, -1])
def test_jitri_friction_curve_reproduces_seed_000_fig_8(direction: int) -> None:
    """At steady speed the Hall current equals the friction current of eq. 18, which is what
    seed 000 measured in Fig. 8: 1.4-1.7 A over 1-41 r/min."""
    sc = load_scenario("jitri_link").without_effects("gravity")
    t = sc.truth()
    p1, p2, p3, p4 = t["friction_curve.coefs_A"]
    unit = t["friction_curve.speed_unit_rpm"]
    scale = t["friction_curve.scale_pos" if direction > 0 else "friction_curve.scale_neg"]
    i_drive = 1.7 * scale * direction
    with Rig(sc) as rig:
        rig.run(5.0, current=i_drive)  # the curve is flat near 1.7 A: slow to settle
        j = rig.node.joints[0]
        rpm = abs(j.qd) * 60 / (2 * math.pi)
        x = rpm / unit
        assert scale * (((p1 * x + p2) * x + p3) * x + p4) == pytest.approx(abs(i_drive), rel=0.01)
        assert 20 < rpm < 41  # above the dip of the curve, inside Fig. 8's range
        assert rig.latest[("Current", 1)]["current"] == pytest.approx(i_drive, abs=0.02)
    xs = np.linspace(1 / unit, 41 / unit, 50)
    curve = ((p1 * xs + p2) * xs + p3) * xs + p4
    assert curve.min() > 1.5 and curve.max() < 1.8


def test_jitri_hangs_at_its_zero_angle_and_gravity_is_cosine_about_horizontal() -> None:
    sc = load_scenario("jitri_link")
    t = sc.truth()
    assert t["zero_angle"] == pytest.approx(-math.pi / 2)
    assert t["mass"] == pytest.approx(0.8 + 0.562)
    with Rig(sc) as rig:
        rig.run(0.5, current=0.0)
        assert rig.node.joints[0].q == pytest.approx(-math.pi / 2, abs=1e-6)


def test_basic_is_gravity_plus_sharp_coulomb_plus_viscous_only() -> None:
    sc = load_scenario("basic")
    assert sc.truth()["effects"] == ["coulomb", "gravity", "viscous"]
    t = sc.truth()
    assert t["coulomb_pos_Nm"] == t["coulomb_neg_Nm"]
    hold = sc.replace_joint(q_init_rad=math.pi / 2)
    # the sign law with true stiction: held level, half the Coulomb torque extra does not move it
    extra = 0.5 * t["coulomb_pos_Nm"]
    with Rig(hold) as rig:
        j = rig.node.joints[0]
        rig.run(1.0, current=lambda _t: (t["mgl"] * math.sin(j.q) + extra) / t["kt_link"])
        assert j.qd == 0.0 and j.q == pytest.approx(math.pi / 2, abs=1e-6)
    # 1.2× the Coulomb torque slides at the speed where Fc + B·v = extra, exactly
    extra = 1.2 * t["coulomb_pos_Nm"]
    with Rig(hold) as rig:
        j = rig.node.joints[0]
        rig.run(3.0, current=lambda _t: (t["mgl"] * math.sin(j.q) + extra) / t["kt_link"])
        v_exp = brentq(lambda v: _cv(sc, v) - extra, 1e-9, 10)
        assert j.qd == pytest.approx(v_exp, rel=0.02)


def test_lifting_friction_acts_only_against_gravity_in_all_four_quadrants() -> None:
    """Gravity exactly compensated, a constant extra torque: the joint is slower when the
    motion lifts the link (v·g > 0) than when it lowers it, on either side of hanging."""
    sc = TEO.only_effects("gravity", "coulomb", "viscous", "lifting_friction")
    sc = sc.with_effects(coulomb={"neg_Nm": 5.535}, viscous={"neg_Nms": 5.825})  # symmetric
    t = sc.truth()
    mgl, ktn = t["mgl"], t["kt_link"]
    fc, b = t["coulomb_pos_Nm"], t["viscous_pos_Nms"]
    lc, lb = t["lifting_friction.coulomb_Nm"], t["lifting_friction.viscous_Nms"]
    extra = 9.0
    for q0, direction in ((1.2, 1), (1.2, -1), (-1.2, 1), (-1.2, -1)):
        lifting = q0 * direction > 0
        with Rig(sc.replace_joint(q_init_rad=q0)) as rig:
            j = rig.node.joints[0]

            def drive(_t: float, j=j, d=direction) -> float:  # noqa: ANN001
                return (mgl * math.sin(j.q) + d * extra) / ktn

            rig.run(1.0, current=drive)
            assert q0 * j.q > 0  # still on the same side of hanging
            v = abs(j.qd)
            expected = (extra - fc - (lc if lifting else 0.0)) / (b + (lb if lifting else 0.0))
            assert v == pytest.approx(expected, rel=0.02), (q0, direction)


def test_gear_ripple_grows_with_the_transmitted_torque() -> None:
    """Held still by a stiff hand while the motor carries gravity: the hand feels the ripple,
    which vanishes where gravity does (hanging) and scales with the load."""
    sc = TEO.only_effects("gravity", "gear_ripple").replace_drive(brake_when_disabled=False)
    t = sc.truth()
    mgl, ktn, N = t["mgl"], t["kt_link"], t["ratio"]
    a, c, k = t["gear_ripple.cos"], t["gear_ripple.sin"], t["gear_ripple.order"]
    felt = {}
    for q0 in (0.0, 0.4, 1.2):
        with Rig(sc.replace_joint(q_init_rad=q0)) as rig:
            j = rig.node.joints[0]
            rig.node.set_hand(1, HandScript([SpringDrag(0.0, 1e-3, q0, q0, 1e6, 2e3)]))
            rig.run(0.2, current=mgl * math.sin(q0) / ktn)
            held: list[float] = []  # average out the Hall noise the current loop passes on
            rig.run(
                0.1,
                current=mgl * math.sin(q0) / ktn,
                each=lambda r, held=held: held.append(r.node.joints[0].hand_torque),
            )
            r = a * math.cos(k * N * j.q) + c * math.sin(k * N * j.q)
            tau_g = mgl * math.sin(j.q)
            # at rest: Kt·N·i − g + h + (g − h)·r = 0 with Kt·N·i = g(q0)
            expected = (tau_g - mgl * math.sin(q0) - tau_g * r) / (1 - r)
            mean = sum(held) / len(held)
            assert mean == pytest.approx(expected, abs=0.01)
            felt[q0] = abs(mean)
    assert felt[0.0] < 0.005
    assert felt[1.2] > 0.2


def test_gear_compliance_lost_motion_is_backlash_plus_torque_over_stiffness() -> None:
    """The motor held on its brake, the hand twists the link one way then the other: the
    link turns through the backlash plus torque / stiffness each way (a lost-motion test)."""
    sc = TEO.only_effects("gear_compliance")
    t = sc.truth()
    k, b = t["gear_compliance.stiffness_Nm_rad"], t["gear_compliance.backlash_rad"]
    tau = 20.0
    ends = []
    for sign in (1, -1):
        with Rig(sc) as rig:  # disabled: the brake holds the motor side
            j = rig.node.joints[0]
            rig.node.set_hand(1, HandScript([Push(0.0, 10.0, sign * tau)]))
            rig.run(1.0)
            assert j.drive.state is DriveState.DISABLED and j.physics.vm == 0.0
            ends.append(j.q)
            assert rig.latest[("Encoder", 1)]["position"] == pytest.approx(0.0, abs=1e-6)
    assert ends[0] - ends[1] == pytest.approx(b + 2 * tau / k, rel=0.02)
    # a rigid gear has no lost motion at all
    with Rig(TEO.only_effects()) as rig:
        rig.node.set_hand(1, HandScript([Push(0.0, 10.0, tau)]))
        rig.run(0.5)
        assert rig.node.joints[0].q == 0.0


def test_gear_compliance_winds_up_under_gravity_and_the_motor_encoder_cannot_see_it() -> None:
    sc = TEO.only_effects("gravity", "gear_compliance").replace_joint(q_init_rad=math.pi / 2)
    t = sc.truth()
    k, b = t["gear_compliance.stiffness_Nm_rad"], t["gear_compliance.backlash_rad"]
    with Rig(sc) as rig:
        j = rig.node.joints[0]
        rig.run(1.0, current=t["mgl"] / t["kt_link"])
        assert j.q == pytest.approx(math.pi / 2, abs=math.radians(0.5))  # it holds
        wind_up = j.physics.qm - j.q
        assert wind_up == pytest.approx(t["mgl"] * math.sin(j.q) / k + b / 2, rel=0.02)
        enc = rig.latest[("Encoder", 1)]["position"]
        assert enc == pytest.approx(j.physics.qm, abs=1e-5)
        assert abs(enc - j.q) > 4e-4  # the encoder reads the motor, not the sagging link


@pytest.mark.parametrize("current", [1.0, -1.0])
def test_nonlinear_viscous_adds_odd_powers_of_speed(current: float) -> None:
    base = TEO.only_effects("coulomb", "viscous")
    sc = base.with_effects(nonlinear_viscous={"quadratic_Nms2_rad2": 2.0, "cubic_Nms3_rad3": 1.0})
    tau = current * sc.truth()["kt_link"]

    def law(v: float) -> float:
        return _cv(sc, v) + 2.0 * abs(v) * v + 1.0 * v**3 - tau

    v_on, _ = steady_velocity(sc, current)
    v_off, _ = steady_velocity(base, current)
    assert v_on == pytest.approx(brentq(law, -5, 5), rel=0.01)
    assert abs(v_on) < 0.9 * abs(v_off)


@pytest.mark.parametrize("current", [0.9, -0.9])
def test_lubricant_film_drag_grows_as_speed_to_one_minus_the_thickness_exponent(
    current: float,
) -> None:
    base = TEO.only_effects("coulomb", "viscous")
    film = {"drag_Nm": 3.0, "reference_rad_s": 1.0, "thickness_exponent": 0.6}
    sc = base.with_effects(lubricant_film=film)
    tau = current * sc.truth()["kt_link"]

    def law(v: float) -> float:  # shear ∝ speed / thickness, thickness ∝ speed^0.6
        return _cv(sc, v) + 3.0 * abs(v) ** 0.4 * math.copysign(1.0, v) - tau

    v_on, _ = steady_velocity(sc, current)
    v_off, _ = steady_velocity(base, current)
    assert v_on == pytest.approx(brentq(law, -5, 5), rel=0.01)
    assert abs(v_on) < 0.9 * abs(v_off)
