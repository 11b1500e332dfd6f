"""The emulated arm: coupled rigid-body dynamics under six drives, checked against an independent
integration of Pinocchio's forward dynamics, plus brake, obstacle and payload scripting."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from firmware_py.emulator import Rig
from firmware_py.emulator.arm import Obstacle, PayloadChange, load_arm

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


def _gravity_currents(arm, q: np.ndarray, payload_kg: float) -> dict[int, float]:  # noqa: ANN001
    model = pin.buildModelFromUrdf(str(arm.urdf))
    tip = model.frames[len(model.frames) - 1]
    k = tip.parentJoint
    model.inertias[k] = model.inertias[k] + pin.Inertia(
        payload_kg, tip.placement.act(np.array(arm.payload_com_m)), np.zeros((3, 3))
    )
    g = pin.computeGeneralizedGravity(model, model.createData(), q)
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
    with pytest.raises(ValueError, match="not simulated on arms"):
        ArmPhysics(arm.with_effects(gear_compliance=True), 10_000.0)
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
