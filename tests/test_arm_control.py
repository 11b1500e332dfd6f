"""The arm daemon (issue 10): g(q) of the chain, the payload through the control socket, and
seed 000's collision stop, against the emulated JITRI5-like arm in lock-step simulated time."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from firmware_py.control import ConfigError, config_from_dict, load_config  # noqa: E402
from firmware_py.control.arm import CollisionConfig  # noqa: E402
from firmware_py.control.ctlsock import ControlSocket  # noqa: E402
from firmware_py.model import Mode  # noqa: E402
from firmware_py.sim import arm as A  # noqa: E402


@pytest.mark.slow
def test_collision_stops_the_arm_in_gravity_mode_within_two_cycles_and_reports_it() -> None:
    out = A.collision()
    ev = out["event"]
    assert ev is not None and ev.node == 1 and ev.channel == "impact"
    assert out["detect_cycles"] <= 2
    assert out["mode"] == "gravity"
    msgs = out["run"].result.loop.messages
    assert any("COLLISION" in m and "joint 1" in m for m in msgs)
    # the stop: joint 1, gliding in zfzg, is at rest within 0.5 s
    res = out["run"].result
    i = int(np.searchsorted(res.t, ev.t + 0.5))
    assert abs(res.joint(1).qd[i]) < 0.01
    assert abs(res.joint(1).qd[int(np.searchsorted(res.t, ev.t)) - 5]) > 0.2


@pytest.mark.slow
def test_without_the_monitor_the_arm_keeps_pushing_into_the_wall() -> None:
    """Negative control: the same run with the monitor off reports nothing and stays zfzg."""
    out = A.collision(collision_config=CollisionConfig(enabled=False))
    assert out["event"] is None
    assert out["mode"] == "zfzg"
    assert out["run"].result.emulator.arm.contact_first_substep is not None


@pytest.mark.slow
def test_an_unannounced_payload_is_flagged_an_announced_one_is_held() -> None:
    un = A.payload(False)
    assert un["flagged"] and not un["false_before"]
    assert un["delay_s"] < 0.5
    an = A.payload(True)
    assert not an["flagged"] and not an["false_before"]
    assert an["drift_deg"] < 0.5
    assert un["drift_deg"] > 5.0  # unannounced, gravity mode cannot hold the extra 1.937 kg


def test_payload_request_through_the_control_socket(tmp_path: Path) -> None:
    a = A.arm_scenario().with_q_init(np.zeros(6))
    ctl = A.arm_controller(a, Mode.GRAVITY, payload_known=False)
    from firmware_py.sim.lockstep import LockStep

    with LockStep(a, ctl, nodes=range(1, 7), config=A.arm_config(a)) as sim:  # type: ignore[arg-type]
        sock = ControlSocket(sim.loop, tmp_path / "arm.sock")
        try:
            q = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
            g0 = ctl.dyn.gravity(q).copy()
            assert sock.handle("payload 1.937 0 0 0.03").startswith("ok payload 1.937")
            assert ctl.payload_kg == 1.937
            assert abs(ctl.dyn.gravity(q)[1] - g0[1]) > 10.0
            assert sock.handle("payload -1 0 0 0").startswith("error")
            assert sock.handle("payload 1 0 0").startswith("error")
        finally:
            sock.close()


def test_the_shipped_arm_config_loads_and_bad_arm_tables_are_refused() -> None:
    cfg = load_config("jitri5")
    assert cfg.arm is not None and cfg.arm.payload_kg == pytest.approx(1.937)
    assert [j.kt_link for j in cfg.joints] == pytest.approx([11.0] * 3 + [5.0] * 3)
    base = {"joints": [{"node": 1, "kt_Nm_A": 0.1, "gear_ratio": 100}], "arm": {"urdf": "x"}}
    assert config_from_dict(base).arm is not None
    told = {**base, "arm": {"urdf": "x", "collision": {"compliant_gears": True}}}
    assert config_from_dict(told).arm.collision.compliant_gears  # type: ignore[union-attr]
    for bad in (
        {"joints": [{"node": 1}], "arm": {"urdf": "x"}},  # no Kt, N
        {**base, "arm": {"urdf": "x", "dynamics": "fast"}},
        {**base, "arm": {"urdf": "x", "payload_kg": -1.0}},
        {**base, "arm": {"urdf": "x", "collision": {"n_sigma": 3.0}}},
        {**base, "arm": {"urdf": "x", "collision": {"compliant_gears": 1.0}}},
        {**base, "arm": {}},
    ):
        with pytest.raises(ConfigError):
            config_from_dict(bad)


@pytest.mark.parametrize("args", [["-1"], ["nan"], ["1", "--com", "0", "inf", "0"]])
def test_payload_command_bad_input_is_one_line_and_exit_2(args: list[str]) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "firmware_py.cli.main", "payload", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "args", [["--runs", "5:x"], ["--runs", "0.5"], ["--gears", "soft"], ["--observer-hz", "0"]]
)
def test_arm_margin_bad_input_is_one_line_and_exit_2(args: list[str]) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "firmware_py.cli.arm_margin", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert r.stdout == ""


def test_arm_margin_help_has_examples() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "firmware_py.cli.arm_margin", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0
    assert "Examples:" in r.stdout and "--runs 120:11" in r.stdout


@pytest.mark.slow
def test_hold_drift_after_release_from_five_random_poses() -> None:
    worst, drifts = A.hold()
    assert len(drifts) == 5
    assert worst < 0.5


@pytest.mark.slow
def test_no_false_alarms_over_ten_minutes_of_hand_guiding() -> None:
    out = A.guiding(600.0)
    assert out["false_alarms"] == 0, out["events"][:3]
    # it was guiding: the hand moved every joint with real effort
    q = out["run"].q()
    assert (np.ptp(q, axis=0) > 1.0).all()
    assert out["peak_hand_Nm"][2] > 1.0


def _compliant() -> A.ArmScenario:
    """The arm with every gear compliant at the single-joint defaults (k = 4e4 N·m/rad,
    0.3 mrad backlash): what a harmonic-drive arm has."""
    return A.arm_scenario().with_effects(gear_compliance=True)


@pytest.mark.slow
def test_compliant_gears_no_false_alarms_over_ten_minutes_of_hand_guiding() -> None:
    """The monitor told the gears are compliant: their wind-up and flank changes are no
    collisions. (Told nothing, the same arm gave 23 false alarms in 60 s; the control below.)"""
    arm = _compliant()
    out = A.guiding(600.0, arm)
    assert out["run"].controller.monitor.config.compliant_gears
    assert out["false_alarms"] == 0, out["events"][:3]
    q = out["run"].q()
    assert (np.ptp(q, axis=0) > 1.0).all()
    assert out["peak_hand_Nm"][2] > 1.0


@pytest.mark.slow
def test_compliant_gears_unannounced_are_false_alarms() -> None:
    """Negative control: the rigid-gear monitor on the compliant arm calls the gear's lost
    motion collisions within 20 s of guiding."""
    out = A.guiding(20.0, _compliant(), CollisionConfig(compliant_gears=False))
    assert out["false_alarms"] > 0


@pytest.mark.slow
def test_compliant_gears_wall_contact_is_still_stopped() -> None:
    """A rigid wall met through compliant gears: the motor side feels the contact once the
    gear winds up, so the budget is the rigid arm's 2 cycles plus a quarter period of joint
    1's gear mode at the pose (two-mass: ω² = k·(1/M₁₁ + 1/N²Jm))."""
    arm = _compliant()
    out = A.collision(arm)
    ev = out["event"]
    assert ev is not None and ev.node == 1 and ev.channel == "impact"
    assert out["mode"] == "gravity"
    q0 = np.array([0.0, 1.2, 0.4, 0.3, 0.0, 0.0])
    m11 = float(out["run"].controller.dyn.mass_diagonal(q0)[0])
    j = arm.joints[0].joint
    k = arm.joints[0].effects["gear_compliance"]["stiffness_Nm_rad"]
    w = math.sqrt(k * (1.0 / m11 + 1.0 / (j.gear_ratio**2 * j.rotor_inertia_kgm2)))
    budget = 2 + math.ceil(math.pi / (2.0 * w) * 1000.0)
    assert out["detect_cycles"] <= budget, (out["detect_cycles"], budget)
    res = out["run"].result
    i = int(np.searchsorted(res.t, ev.t + 0.5))
    assert abs(res.joint(1).qd[i]) < 0.01
    assert abs(res.joint(1).qd[int(np.searchsorted(res.t, ev.t)) - 5]) > 0.2


def test_compliant_gear_allowance_is_the_rotor_alone_amplification() -> None:
    """|M̄|·B⁻¹ as currents; rigid gears (the default) leave the thresholds alone."""
    arm = _compliant()
    ctl = A.arm_controller(arm, Mode.ZFZG)
    assert ctl.monitor is not None and ctl.monitor.config.compliant_gears
    q = np.array([0.0, 1.2, 0.4, 0.3, 0.0, 0.0])
    m = ctl.dyn.mass_matrix(q)
    ctl.monitor.amplification(m, ctl.rotor, ctl.ktn)
    amp = ctl.monitor.amplify
    assert amp is not None
    b = ctl.rotor
    assert amp[0, 0] == pytest.approx((m[0, 0] + b[0]) / b[0])
    assert amp[2, 1] == pytest.approx(abs(m[2, 1]) / b[1] * ctl.ktn[1] / ctl.ktn[2])
    assert (np.diag(amp) > 1.0).all()
    rigid = A.arm_controller(A.arm_scenario(), Mode.ZFZG)
    assert rigid.monitor is not None and not rigid.monitor.config.compliant_gears
    assert rigid.monitor.amplify is None


@pytest.mark.slow
def test_demo_arm_json_has_the_acceptance_keys_and_meets_them() -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "firmware_py.cli.main",
            "demo",
            "--arm",
            "jitri5",
            "--json",
            "--guide-s",
            "30",
        ],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert r.returncode == 0, r.stderr
    fig = json.loads(r.stdout)
    assert fig["hold_drift_deg"] < 0.5
    assert fig["collision_detect_cycles"] <= 2
    assert fig["collision_mode"] == "gravity"
    assert fig["false_alarms"] == 0
    assert fig["payload_unannounced_flagged"] is True
    assert fig["payload_announced_hold_drift_deg"] < 0.5


@pytest.mark.slow
def test_fig14_session_compensation_takes_the_weight_off_the_hand(tmp_path: Path) -> None:
    runs = A.fig14()
    off, on = A.peak_hand(runs["off"]), A.peak_hand(runs["on"])
    assert off[2] > 30.0  # without compensation the hand holds link 2 and all above it
    assert on[2] < 0.1 * off[2]
    q2 = runs["on"].result.joint(2).q
    assert np.degrees(q2.max()) > 85.0  # dragged to horizontal (and back: it ends vertical)
    assert abs(np.degrees(q2[-1])) < 5.0
    i2 = runs["on"].result.joint(2).i_meas
    assert np.abs(i2).max() > 5.0  # the compensation current carries link 2 at horizontal
    path = A.plot_fig14(runs, tmp_path / "fig14.png", "test")
    assert path.stat().st_size > 10_000


def test_the_impact_channel_is_the_sampled_momentum_observer() -> None:
    """The monitor's filtered residual equals the generalized-momentum observer written as the
    field writes it, r = K_O·(p − p(0) − Σ(τ + Cᵀq̇ − g + r)·Δt), p = (M(q) + N²Jm)·q̇ (Pinocchio's
    Coriolis matrix, no q̈ anywhere), on a moving arm with an external torque step; both find it."""
    import pinocchio as pin

    from firmware_py.control.arm import CollisionMonitor
    from firmware_py.model.arm import make_dynamics

    arm = A.arm_scenario()
    dyn = make_dynamics(arm.urdf, "pinocchio")
    b = np.array([j.joint.gear_ratio**2 * j.joint.rotor_inertia_kgm2 for j in arm.joints])
    rate, n = 1000.0, arm.n
    dt = 1.0 / rate
    cfg = CollisionConfig(compliant_gears=True, noise_A=(1e9,))
    mon = CollisionMonitor(cfg, tuple(range(1, n + 1)), rate)
    assert mon.a_fast == pytest.approx(1.0 - math.exp(-2.0 * math.pi * cfg.observer_hz * dt))
    k_o = mon.a_fast / dt  # the observer gain of the sampled filter
    t = np.arange(0.0, 1.2, dt)
    w = 2.0 * math.pi * np.array([0.3, 0.4, 0.5, 0.35, 0.45, 0.3])
    q = 0.5 * np.sin(np.outer(t, w))
    qd = 0.5 * w * np.cos(np.outer(t, w))
    qdd = -0.5 * w**2 * np.sin(np.outer(t, w))
    ext = np.zeros(n)
    ext[1], ext[3] = 5.0, -1.0  # N·m on joints 2 and 4 from t = 0.6 s
    p0 = integral = None
    r_mo = np.zeros(n)
    worst = 0.0
    for k in range(1, len(t)):
        tau_ext = ext if t[k] >= 0.6 else np.zeros(n)
        # the motor torque that makes the arm move so under that external torque
        tau_m = dyn.rnea(q[k], qd[k], qdd[k]) + b * qdd[k] - tau_ext
        # the monitor: model torque of the observed motion (velocity step) minus the motor's
        qdd_seen = (qd[k] - qd[k - 1]) * rate
        tau_model = dyn.rnea(q[k], qd[k], qdd_seen) + b * qdd_seen
        mon.update(t[k], k, tau_model - tau_m, qd[k], np.zeros(n))
        # the observer in its momentum form
        m = dyn.mass_matrix(q[k]) + np.diag(b)
        c = pin.computeCoriolisMatrix(dyn.model, dyn.data, q[k], qd[k])
        p = m @ qd[k]
        beta = dyn.gravity(q[k]) - c.T @ qd[k]
        if p0 is None:
            p0, integral = p.copy(), np.zeros(n)
            r_mo = mon.r_fast.copy()  # both start from the first residual
            continue
        integral += (tau_m - beta + r_mo) * dt
        r_mo = k_o * (p - p0 - integral)
        if k > 100:  # past the start, where each begins from its own first sample
            worst = max(worst, float(np.abs(r_mo - mon.r_fast).max()))
    assert worst < 0.02 * abs(ext[1]), worst  # the same signal, to the discretisation
    assert mon.r_fast[1] == pytest.approx(5.0, abs=0.05)
    assert mon.r_fast[3] == pytest.approx(-1.0, abs=0.05)
    assert np.abs(mon.r_fast[[0, 2, 4, 5]]).max() < 0.05


# a short guiding run (~25 CPU s): its trajectory differs from the 10-minute one's (it depends
# on the duration); the 300 Hz monitor that the 30 Hz observer replaced reached 0.87 of its
# threshold on it (joint 1's impact channel), the observer 0.60
SHORT_S, SHORT_SEED, SHORT_MARGIN = 45.0, 11, 0.75


@pytest.mark.slow
def test_compliant_gears_short_guiding_run_keeps_its_margin() -> None:
    """Compliant gears, a short run of random guiding: no false alarm, and no channel of any
    joint beyond SHORT_MARGIN of its threshold (the margin the observer bought)."""
    out = A.guiding(SHORT_S, _compliant(), seed=SHORT_SEED)
    assert out["run"].controller.monitor.config.compliant_gears
    assert out["false_alarms"] == 0, out["events"][:3]
    worst = max(out["impact_ratio"] + out["load_ratio"])
    assert worst < SHORT_MARGIN, (out["impact_ratio"], out["load_ratio"])
    assert out["peak_hand_Nm"][2] > 1.0
