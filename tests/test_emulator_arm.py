"""The emulated arm: coupled rigid-body dynamics under six drives, checked against an independent
integration of Pinocchio's forward dynamics, plus brake, obstacle and payload scripting."""

from __future__ import annotations

import ast
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from firmware_py.emulator import Rig
from firmware_py.emulator.arm import ARM_EFFECTS, Obstacle, PayloadChange, load_arm
from firmware_py.emulator.hand import HandScript, Push
from firmware_py.emulator.scenario import EFFECT_DEFAULTS

pin = pytest.importorskip("pinocchio")
NODES = [1, 2, 3, 4, 5, 6]


def _quiet(arm):  # noqa: ANN001, ANN202 - no friction, no sensor noise
    arm = arm.only_effects()
    return arm


def _reference_fall(arm, q0: np.ndarray, t_end: float) -> np.ndarray:  # noqa: ANN001
    """q(t_end) from scipy integrating Pinocchio's ABA with the rotor inertia as armature."""
    model = pin.buildModelFromUrdf(str(arm.urdf))
    data = model.createData()
    model.armature = np.array(
        [j.joint.gear_ratio**2 * j.joint.rotor_inertia_kgm2 for j in arm.joints]
    )
    tip = model.frames[len(model.frames) - 1]
    k = tip.parentJoint
    model.inertias[k] = model.inertias[k] + pin.Inertia(
        arm.payload_kg, tip.placement.act(np.array(arm.payload_com_m)), np.zeros((3, 3))
    )
    n = model.nv

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        q, v = x[:n], x[n:]
        return np.concatenate([v, pin.aba(model, data, q, v, np.zeros(n))])

    sol = solve_ivp(f, (0, t_end), np.concatenate([q0, np.zeros(n)]), rtol=1e-10, atol=1e-12)
    return sol.y[:n, -1]


def test_unpowered_arm_falls_as_pinocchio_forward_dynamics_says() -> None:
    q0 = np.array([0.3, 0.4, -0.5, 0.6, 0.2, -0.3])
    arm = _quiet(load_arm("jitri5")).with_q_init(q0).replace_drive(brake_when_disabled=False)
    arm = arm.with_effects()  # none
    with Rig(arm, nodes=NODES) as rig:
        rig.run(0.3)  # no setpoints: bridge off, brake released, no friction
        q = rig.node.arm.q.copy()
    ref = _reference_fall(arm, q0, 0.3)
    moved = np.abs(ref - q0)
    assert moved.max() > 0.05  # it really fell
    # semi-implicit Euler at 10 kHz with M and h held over 1 ms: close to the reference
    assert np.abs(q - ref).max() < 1e-3 * max(1.0, moved.max())


def test_the_brake_holds_a_disabled_arm() -> None:
    arm = load_arm("jitri5").with_q_init([0.0, 1.2, 0.3, 0.0, 0.0, 0.0])
    with Rig(arm, nodes=NODES) as rig:
        rig.run(0.5)
        assert np.abs(rig.node.arm.q - np.array([0.0, 1.2, 0.3, 0.0, 0.0, 0.0])).max() == 0.0


def _loaded_model(arm, payload_kg: float):  # noqa: ANN001, ANN202
    """Pinocchio's model of the arm's URDF with the payload on the tool."""
    model = pin.buildModelFromUrdf(str(arm.urdf))
    tip = model.frames[len(model.frames) - 1]
    k = tip.parentJoint
    model.inertias[k] = model.inertias[k] + pin.Inertia(
        payload_kg, tip.placement.act(np.array(arm.payload_com_m)), np.zeros((3, 3))
    )
    return model


def _gravity(arm, q: np.ndarray, payload_kg: float) -> np.ndarray:  # noqa: ANN001
    model = _loaded_model(arm, payload_kg)
    return pin.computeGeneralizedGravity(model, model.createData(), q)


def _gravity_currents(arm, q: np.ndarray, payload_kg: float) -> dict[int, float]:  # noqa: ANN001
    g = _gravity(arm, q, payload_kg)
    return {n: float(g[n - 1] / j.joint.kt_link) for n, j in zip(NODES, arm.joints, strict=True)}


@pytest.mark.slow
def test_gravity_currents_hold_the_arm_and_an_unannounced_payload_makes_it_sag() -> None:
    q0 = np.array([0.0, 1.0, 0.5, 0.3, 0.0, 0.0])
    arm = _quiet(load_arm("jitri5")).with_q_init(q0).with_payload(0.0)
    arm = arm.with_payload_changes(PayloadChange(0.6, 1.937, (0.0, 0.0, 0.03)))
    i_hold = _gravity_currents(arm, q0, 0.0)
    with Rig(arm, nodes=NODES) as rig:
        rig.run(0.5, current=i_hold)
        drift = np.abs(rig.node.arm.q - q0).max()
        assert drift < 2e-3  # the exact gravity currents hold it (a current-loop transient only)
        rig.run(0.3, current=i_hold)
        assert rig.node.arm.payload_kg == 1.937
        sag = np.abs(rig.node.arm.q - q0).max()
    assert sag > 0.02  # the extra 1.937 kg pulls it down


@pytest.mark.slow
def test_an_obstacle_stops_the_link_at_its_surface_and_pushes_back() -> None:
    """Joint 2 falls forward (the arm unpowered above it); a floor 0.5 m up under the tool
    catches it: the tool stops at the floor's surface within the spring's compression."""
    q0 = np.array([0.0, 0.6, 0.0, 0.0, 0.0, 0.0])
    floor = Obstacle("tool0", (0.0, 0.0, 0.0), (0.0, 0.0, 0.5), (0.0, 0.0, 1.0), 2.0e4, 300.0)
    arm = _quiet(load_arm("jitri5")).with_q_init(q0).replace_drive(brake_when_disabled=False)
    arm = arm.with_obstacles(floor)
    model = pin.buildModelFromUrdf(str(arm.urdf))
    data = model.createData()
    fid = model.getFrameId("tool0")
    with Rig(arm, nodes=NODES) as rig:
        rig.run(1.5)
        a = rig.node.arm
        assert a.contact_first_substep is not None
        pin.framesForwardKinematics(model, data, a.q)
        z = data.oMf[fid].translation[2]
        assert a.contact_force_N > 10.0  # resting on it
    assert 0.5 - 0.01 < z < 0.5  # at the surface, pressed in by weight / stiffness


def test_same_seed_same_arm_trajectory() -> None:
    def trace(seed: int) -> np.ndarray:
        arm = load_arm("jitri5").with_q_init([0.0, 0.8, 0.0, 0.0, 0.0, 0.0])
        with Rig(arm, nodes=NODES, seed=seed) as rig:
            rig.run(0.2, current={n: 0.3 for n in NODES})
            return np.concatenate([rig.node.arm.q, rig.node.arm.i_meas])

    a, b, c = trace(1), trace(1), trace(2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.slow
def test_friction_of_each_joint_group_resists_like_its_coulomb_level() -> None:
    """A current just under a joint's Coulomb level (+ the gravity current) does not move it."""
    q0 = np.zeros(6)
    arm = load_arm("jitri5").with_q_init(q0).with_payload(0.0)
    arm = arm.only_effects("coulomb").with_effects(stribeck={"fs_Nm": 2.4})
    # on the large joints (Coulomb 2.4 N·m, Kt·N 11): 0.9 × 2.4 / 11 A; stiction holds it
    cur = {n: (0.9 * 2.4 / 11.0 if n <= 3 else 0.0) for n in NODES}
    with Rig(arm, nodes=NODES) as rig:
        rig.run(0.3, current=cur)
        still = np.abs(rig.node.arm.q[:3]).max()
    cur = {n: (1.5 * 2.4 / 11.0 if n <= 3 else 0.0) for n in NODES}
    with Rig(arm, nodes=NODES) as rig:
        rig.run(0.3, current=cur)
        moved = np.abs(rig.node.arm.q[:3]).max()
    assert still < 1e-6
    assert moved > 1e-3


def test_the_emulator_never_imports_the_model() -> None:
    """The emulator shares only the protocol with the rest of firmware_py."""
    root = Path(__file__).resolve().parent.parent / "firmware_py" / "emulator"
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                if name.startswith("firmware_py."):
                    assert name.startswith(("firmware_py.emulator", "firmware_py.protocol")), (
                        f"{path.name} imports {name}"
                    )


def test_arm_scenarios_refuse_what_they_cannot_simulate(tmp_path: Path) -> None:
    from firmware_py.emulator.arm import ArmPhysics

    arm = load_arm("jitri5")
    assert math.isfinite(arm.payload_kg) and arm.payload_kg == pytest.approx(1.937)
    stiff = arm.with_effects(gear_compliance={"stiffness_Nm_rad": 1.0e6})
    with pytest.raises(ValueError, match=r"gear_compliance on joint \d: its gear mode"):
        ArmPhysics(stiff, 10_000.0)  # an explicit spring that fast would not be stable
    ArmPhysics(stiff.replace_drive(substep_hz=40_000.0), 40_000.0)  # a finer sub-step is
    text = Path(arm.source).read_text().replace('joints = ["large"', 'joints = ["huge"')
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('urdf = "../../robots/jitri5.urdf"', f'urdf = "{arm.urdf}"'))
    with pytest.raises(ValueError, match="huge"):
        load_arm(bad)


def test_hall_noise_in_blocks_is_the_joints_own_stream() -> None:
    """The noise drawn in blocks is, number for number, what one draw per chunk gave."""
    from firmware_py.emulator.arm import NOISE_BLOCK, ArmPhysics

    ph = ArmPhysics(load_arm("jitri5"), 10000.0, seed=3)
    sizes = [10, 7, 1, NOISE_BLOCK, 10, 3 * NOISE_BLOCK + 5, 10]
    got = np.concatenate([ph._standard_normal(2, n) for n in sizes])
    ref = np.random.default_rng(3 * 1000 + 2 + 1).standard_normal(sum(sizes))
    assert np.array_equal(got, ref)
    other = ph._standard_normal(4, 10)  # another joint: its own stream, from its start
    assert np.array_equal(other, np.random.default_rng(3 * 1000 + 4 + 1).standard_normal(10))


def test_hall_noise_of_all_joints_is_each_joints_stream_times_its_sigma() -> None:
    """The (sub-steps, joints) noise block of every chunk: joint k's own stream, cut where it
    is cut, times its σ, bit for bit; a joint with σ = 0 gets zeros and draws nothing."""
    from firmware_py.emulator.arm import NOISE_BLOCK, ArmPhysics

    ph = ArmPhysics(load_arm("jitri5"), 10000.0, seed=3)
    ph.hall_sigma[3] = 0.0
    sizes = [10, 7, 1, NOISE_BLOCK, 10, 3 * NOISE_BLOCK + 5, 10]
    got = np.concatenate([ph._hall_noise(n).copy() for n in sizes])
    for k in range(6):
        s = ph.hall_sigma[k]
        ref = np.random.default_rng(3 * 1000 + k + 1).standard_normal(sum(sizes)) * s
        assert np.array_equal(got[:, k], ref if s > 0 else np.zeros(sum(sizes)))
    assert len(ph._noise_buf[3]) == 0


def test_lockstep_copies_frame_payloads_as_the_generic_deepcopy_does() -> None:
    """The direct bytearray copy sim.lockstep registers: equal bytes, a new object, shared
    references kept shared, subclasses (with their attributes) on the generic path."""
    import copy

    import can

    import firmware_py.sim.lockstep  # noqa: F401 - registers the copy

    m = can.Message(arbitration_id=0x101, data=[1, 2, 3, 250], is_extended_id=False)
    c = copy.deepcopy(m)
    assert c.data == m.data and c.data is not m.data and type(c.data) is bytearray
    b = bytearray(b"xy")
    pair = copy.deepcopy([b, b])
    assert pair[0] is pair[1] and pair[0] == b and pair[0] is not b

    class Tagged(bytearray):
        pass

    t = Tagged(b"z")
    t.tag = 7  # type: ignore[attr-defined]
    assert copy.deepcopy(t).tag == 7


def test_lockstep_copies_messages_as_python_can_does() -> None:
    """The direct Message copy sim.lockstep registers gives every slot python-can's own
    ``__deepcopy__`` gives, on frames of each kind (and the ones it leaves to python-can)."""
    import copy

    import can

    import firmware_py.sim.lockstep  # noqa: F401 - registers the copy

    slots = [s for s in can.Message.__slots__ if s != "__weakref__"]
    frames = [
        can.Message(arbitration_id=0x181, data=[1, 2, 3], is_extended_id=False, channel="x"),
        can.Message(timestamp=2.5, arbitration_id=0x1ABCDEF, data=bytes(8), channel=3),
        can.Message(arbitration_id=0x10, data=bytes(range(64)), is_fd=True, bitrate_switch=True),
        can.Message(arbitration_id=0x20, is_remote_frame=True, dlc=4),
        can.Message(is_error_frame=True, error_state_indicator=True, is_rx=False),
        can.Message(arbitration_id=0x30, data=[7], channel=[1, 2]),
    ]
    odd = can.Message(arbitration_id=0x40, data=[1, 2])
    odd.data = b"\x05\x06"  # type: ignore[assignment]  # assigned after construction
    dlc_none = can.Message(arbitration_id=0x41, data=[9])
    dlc_none.dlc = None  # type: ignore[assignment]
    for m in [*frames, odd, dlc_none]:
        got, want = copy.deepcopy(m), m.__deepcopy__({})
        assert got is not m and got.data is not m.data
        for name in slots:
            a, b = getattr(got, name), getattr(want, name)
            assert a == b and type(a) is type(b), (m, name, a, b)
    c = copy.deepcopy(frames[5])
    assert c.channel == [1, 2] and c.channel is not frames[5].channel


def test_every_single_joint_effect_is_simulated_on_arms() -> None:
    """The arm keeps every per-joint drive, motor, friction and sensor effect (issue 10 §2)."""
    assert set(ARM_EFFECTS) == set(EFFECT_DEFAULTS)


def _one_compliant(arm, k: int, **params: float):  # noqa: ANN001, ANN202
    """``arm`` with joint k's gear (0-based) compliant, every other effect off."""
    joints = [j.only_effects() for j in arm.joints]
    joints[k] = joints[k].with_effects(gear_compliance=dict(params))
    return replace(arm.only_effects(), joints=tuple(joints))


def _step_response(sc, nodes: list[int]) -> np.ndarray:  # noqa: ANN001
    """Node 1's encoder velocity (its frames, 1 kHz) over current steps 0 → +0.5 → −0.5 A;
    every other node gets no setpoint, so its drive stays disabled on its brake."""
    out = []
    with Rig(sc, nodes=nodes) as rig:
        for k in range(250):
            rig.setpoint(1, 0.0 if k < 50 else (0.5 if k < 150 else -0.5))
            rig.node.step(0.001)
            rig.collect()
            out.append(rig.latest[("Encoder", 1)]["velocity"])
    return np.array(out)


@pytest.mark.parametrize("backlash_rad", [0.0, 3e-4])
def test_a_compliant_arm_gear_rings_as_the_single_joint_emulator_does(backlash_rad: float) -> None:
    """Joint 1 with the other joints on their brakes is a rotor and a link of inertia M₁₁(q)
    joined by the gear: its encoder velocity after a current step rings at the gear mode
    (lowered by the current loop's reaction to the back-EMF), as the single-joint emulator's
    two-mass gear with that link inertia does, frame for frame; a rigid gear does not ring."""
    q0 = np.array([0.0, 0.8, 0.5, 0.0, 0.0, 0.0])
    arm = load_arm("jitri5").with_q_init(q0)
    model = _loaded_model(arm, arm.payload_kg)
    m11 = pin.crba(model, model.createData(), q0)[0, 0]
    compliant = _one_compliant(arm, 0, backlash_rad=backlash_rad)
    single = compliant.joints[0].replace_joint(
        link_mass_kg=0.0, link_com_m=0.0, link_inertia_com_kgm2=m11, payload_kg=0.0, q_init_rad=0.0
    )
    v_arm = _step_response(compliant, NODES)
    v_one = _step_response(single, [1])
    v_rigid = _step_response(_one_compliant(arm, 0).only_effects(), NODES)

    def ringing(v: np.ndarray) -> float:  # what a line through the accelerating part leaves
        t = np.arange(60, 150)
        return float(np.abs(v[t] - np.polyval(np.polyfit(t, v[t], 1), t)).max())

    assert ringing(v_rigid) < 2e-3  # encoder steps and the current loop's first millisecond
    assert ringing(v_arm) > 5 * ringing(v_rigid)
    assert np.abs(v_arm - v_one).max() < 0.1 * ringing(v_one)
    assert np.abs(v_rigid - v_one).max() > 0.5 * ringing(v_one)  # the comparison can tell


def test_arm_gears_wind_up_under_gravity_and_the_motor_encoders_cannot_see_it() -> None:
    q0 = np.array([0.0, 1.0, 0.5, 0.3, 0.4, 0.2])
    arm = load_arm("jitri5").only_effects("gear_compliance").with_q_init(q0)
    p = arm.joints[0].params["gear_compliance"]
    k, b = p["stiffness_Nm_rad"], p["backlash_rad"]
    with Rig(arm, nodes=NODES) as rig:
        rig.run(0.5, current=_gravity_currents(arm, q0, arm.payload_kg))
        a = rig.node.arm
        assert np.abs(a.q - q0).max() < math.radians(1.0)  # it holds
        g = _gravity(arm, a.q, arm.payload_kg)
        loaded = np.abs(g) > 1.0  # N·m: joints 2-5 here
        assert loaded.sum() >= 3
        wind_up = a.qm - a.q
        expected = g / k + np.sign(g) * b / 2
        assert np.allclose(wind_up[loaded], expected[loaded], rtol=0.02)
        enc = np.array([rig.latest[("Encoder", n)]["position"] for n in NODES])
    assert np.allclose(enc, a.qm, atol=1e-5)
    assert abs(enc[1] - a.q[1]) > 1e-3  # joint 2's link sags 1.7 mrad below its encoder


@pytest.mark.parametrize("node", [1, 6])
def test_lost_motion_of_an_arm_gear_is_backlash_plus_torque_over_stiffness(node: int) -> None:
    """Every drive disabled (its brake holds the motor side), the hand twists one link each
    way: the link turns through the backlash plus 2·torque/stiffness; the encoder sees none."""
    arm = load_arm("jitri5").only_effects("gear_compliance")
    p = arm.joints[node - 1].params["gear_compliance"]
    k, b = p["stiffness_Nm_rad"], p["backlash_rad"]
    tau = 20.0
    ends = []
    for sign in (1, -1):
        with Rig(arm, nodes=NODES) as rig:
            rig.node.set_hand(node, HandScript([Push(0.0, 10.0, sign * tau)]))
            rig.run(0.5)
            a = rig.node.arm
            assert a.vm[node - 1] == 0.0
            ends.append(a.q[node - 1])
            assert rig.latest[("Encoder", node)]["position"] == pytest.approx(0.0, abs=1e-6)
    assert ends[0] - ends[1] == pytest.approx(b + 2 * tau / k, rel=0.02)
    with Rig(arm.only_effects(), nodes=NODES) as rig:  # a rigid gear has no lost motion
        rig.node.set_hand(node, HandScript([Push(0.0, 10.0, tau)]))
        rig.run(0.3)
        assert rig.node.arm.q[node - 1] == 0.0


def test_a_stuck_encoder_on_an_arm_joint_keeps_its_reading_while_the_joint_moves() -> None:
    q0 = np.array([0.0, 0.6, 0.3, 0.0, 0.0, 0.0])
    arm = load_arm("jitri5").with_q_init(q0)
    hold = _gravity_currents(arm, q0, arm.payload_kg)
    push = {**hold, 2: hold[2] + 0.5}  # above joint 2's Coulomb level: it turns
    with Rig(arm, nodes=NODES) as rig:
        rig.run(0.1, current=hold)
        rig.node.stick_encoder(2)
        stuck = rig.node.arm.position_measured(1)
        seen: list[float] = []
        rig.run(0.3, current=push, each=lambda r: seen.append(r.latest[("Encoder", 2)]["position"]))
        a = rig.node.arm
        assert abs(a.q[1] - stuck) > 0.01 and abs(a.qd[1]) > 0.05  # it moves
        assert max(seen) - min(seen) == 0.0 and seen[0] == pytest.approx(stuck, abs=1e-5)
        assert abs(rig.latest[("Encoder", 2)]["velocity"]) < 1e-3  # the tracking loop settles
        rig.node.stick_encoder(2, stuck=False)
        rig.run(0.01, current=push)
        assert rig.latest[("Encoder", 2)]["position"] == pytest.approx(a.q[1], abs=1e-3)


def test_an_arm_joints_lubricant_film_drags_as_the_single_joint_emulators_does() -> None:
    """Joint 1 with a lubricant film (others on their brakes) follows a current step as the
    single-joint emulator with that film and link inertia M₁₁(q) does, frame for frame; without
    the film the same step runs faster (the comparison can tell)."""
    q0 = np.array([0.0, 0.8, 0.5, 0.0, 0.0, 0.0])
    arm = load_arm("jitri5").with_q_init(q0)
    model = _loaded_model(arm, arm.payload_kg)
    m11 = pin.crba(model, model.createData(), q0)[0, 0]
    film = {"drag_Nm": 3.0, "reference_rad_s": 1.0, "thickness_exponent": 0.6}
    joints = [j.only_effects() for j in arm.joints]
    joints[0] = joints[0].with_effects(lubricant_film=film)
    filmed = replace(arm.only_effects(), joints=tuple(joints))
    single = filmed.joints[0].replace_joint(
        link_mass_kg=0.0, link_com_m=0.0, link_inertia_com_kgm2=m11, payload_kg=0.0, q_init_rad=0.0
    )
    v_arm = _step_response(filmed, NODES)
    v_one = _step_response(single, [1])
    v_free = _step_response(arm.only_effects(), NODES)
    assert np.abs(v_arm - v_one).max() < 0.02 * np.abs(v_one).max()
    assert np.abs(v_free - v_arm).max() > 0.2 * np.abs(v_one).max()  # the film's drag shows


def test_emulate_serves_a_whole_arm_and_refuses_a_node_count_it_does_not_have(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``firmware-py emulate --arm``: six drives on nodes 1..6 from the first millisecond (the
    kernel is loaded before real time starts), every one on its brake without setpoints."""
    import json

    from firmware_py.cli.main import main

    out = tmp_path / "emu.json"
    chan = f"emu-arm-{tmp_path.name}"
    args = ["emulate", "--arm", "jitri5", "-i", "virtual", "-c", chan, "--seconds", "0.3"]
    assert main([*args, "--effect", "gear_compliance=on", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [j["node"] for j in doc["joints"]] == NODES
    assert {j["state"] for j in doc["joints"]} == {"disabled"}
    assert all(j["q"] == 0.0 for j in doc["joints"])  # held on the brakes, straight up
    # it served and accounted for its time (how closely it keeps real time is the bench's
    # figure, not a test's: these machines are shared)
    assert doc["sim_time_s"] > 0.0 and doc["skipped_s"] >= 0.0
    assert "gear_compliance" in capsys.readouterr().err
    assert main([*args, "--joints", "3"]) == 2
    assert "6 joints" in capsys.readouterr().err
    assert main(["emulate", "--arm", "nope", "--seconds", "0.1"]) == 2
    assert "no arm 'nope'" in capsys.readouterr().err
