"""g(q) and inverse dynamics of our own Newton–Euler code against Pinocchio (the field's
standard rigid-body library), on the shipped arms and on random valid URDFs."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_py.model.arm import ChainDynamics, PinocchioDynamics, pin_configuration
from firmware_py.model.urdf import URDFError, chain_from_string, load_chain

pin = pytest.importorskip("pinocchio")

TOL = 1e-9  # N·m


def _pin_model(text: str):  # noqa: ANN202
    model = pin.buildModelFromXML(text)
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    return model, model.createData()


@pytest.mark.parametrize("robot", ["jitri5", "ur5"])
def test_shipped_arms_match_pinocchio_over_random_poses(robot: str) -> None:
    own = ChainDynamics(load_chain(robot))
    ref = PinocchioDynamics(robot)
    assert own.n == ref.n == 6
    rng = np.random.default_rng(7)
    worst_g = worst_id = 0.0
    for _ in range(200):
        q = rng.uniform(-math.pi, math.pi, 6)
        qd = rng.uniform(-3, 3, 6)
        qdd = rng.uniform(-10, 10, 6)
        g = own.gravity(q)
        assert np.abs(g).max() > 0.1  # not trivially zero
        worst_g = max(worst_g, float(np.abs(g - ref.gravity(q)).max()))
        worst_id = max(worst_id, float(np.abs(own.rnea(q, qd, qdd) - ref.rnea(q, qd, qdd)).max()))
    assert worst_g < TOL
    assert worst_id < TOL


@pytest.mark.parametrize("robot", ["jitri5", "ur5"])
def test_mass_matrix_is_pinocchios_whole_and_symmetric(robot: str) -> None:
    """The collision monitor's compliant-gear allowance needs all of M(q), not its diagonal."""
    own = ChainDynamics(load_chain(robot))
    ref = PinocchioDynamics(robot)
    own.set_payload(1.937, (0.0, 0.0, 0.03))
    ref.set_payload(1.937, (0.0, 0.0, 0.03))
    model, data = ref.model, ref.data
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(-math.pi, math.pi, 6)
        m_ref = pin.crba(model, data, pin_configuration(model, q))
        m_ref = np.triu(m_ref) + np.triu(m_ref, 1).T
        for dyn in (own, ref):
            m = dyn.mass_matrix(q)
            assert np.abs(m - m.T).max() < TOL
            assert np.abs(m - m_ref).max() < TOL
            assert np.abs(np.diag(m) - dyn.mass_diagonal(q)).max() < TOL
        assert np.abs(m_ref - np.diag(np.diag(m_ref))).max() > 0.01  # coupled, not diagonal


@pytest.mark.parametrize("robot", ["jitri5", "ur5"])
def test_payload_changes_at_run_time_as_pinocchio_says(robot: str) -> None:
    own = ChainDynamics(load_chain(robot))
    ref = PinocchioDynamics(robot)
    rng = np.random.default_rng(3)
    q = rng.uniform(-2, 2, 6)
    g0 = own.gravity(q)
    for m, com in ((1.937, (0.0, 0.0, 0.05)), (5.0, (0.03, -0.02, 0.1)), (0.0, (0, 0, 0))):
        own.set_payload(m, com)
        ref.set_payload(m, com)
        for _ in range(20):
            qq = rng.uniform(-math.pi, math.pi, 6)
            assert np.abs(own.gravity(qq) - ref.gravity(qq)).max() < TOL
        if m > 0:
            assert np.abs(own.gravity(q) - g0).max() > 0.5 * m  # the payload is felt
    assert np.abs(own.gravity(q) - g0).max() < TOL  # and removed again


def test_payload_on_a_straight_arm_is_its_weight_times_its_lever() -> None:
    """Physics, independent of any library: jitri5 straight up, joint 2 at 90° lays the arm
    horizontal along +x; a point mass m on the tool adds m·g·x to joint 2's torque."""
    own = ChainDynamics(load_chain("jitri5"))
    q = [0.0, math.pi / 2, 0.0, 0.0, 0.0, 0.0]
    g0 = own.gravity(q)
    own.set_payload(2.0, (0.0, 0.0, 0.0))
    dg = own.gravity(q) - g0
    ch = own.chain
    assert ch.tip_link == "tool0"
    # the tool's height above joint 2 with the arm upright, from the chain's own placements
    R = np.eye(3)
    p = np.zeros(3)
    for j in ch.joints[2:]:
        p = p + R @ j.p0
        R = R @ j.R0
    p = p + R @ ch.tip_p
    lever = float(p[2])
    assert lever > 0.8
    assert dg[1] == pytest.approx(-2.0 * 9.81 * lever, rel=1e-12)


def _urdf_text(spec: list[dict]) -> str:
    parts = ['<robot name="rand">', '<link name="l0"/>']
    for k, s in enumerate(spec, start=1):
        x, y, z = s["com"]
        mx, my, mz = s["moments"]
        ir = " ".join(f"{v:.17g}" for v in s["inertial_rpy"])
        inertial = (
            f'<inertial><origin xyz="{x:.17g} {y:.17g} {z:.17g}" rpy="{ir}"/>'
            f'<mass value="{s["mass"]:.17g}"/>'
            f'<inertia ixx="{my + mz:.17g}" ixy="0" ixz="0" iyy="{mx + mz:.17g}" iyz="0" '
            f'izz="{mx + my:.17g}"/></inertial>'
        )
        parts.append(f'<link name="l{k}">{inertial}</link>')
        xyz = " ".join(f"{v:.17g}" for v in s["xyz"])
        rpy = " ".join(f"{v:.17g}" for v in s["rpy"])
        ax = " ".join(f"{v:.17g}" for v in s["axis"])
        kind = s["type"]
        axis = "" if kind == "fixed" else f'<axis xyz="{ax}"/>'
        lim = '<limit lower="-3" upper="3" effort="10" velocity="1"/>' if kind == "revolute" else ""
        parts.append(
            f'<joint name="j{k}" type="{kind}"><parent link="l{k - 1}"/><child link="l{k}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/>{axis}{lim}</joint>'
        )
    parts.append("</robot>")
    return "".join(parts)


_f = st.floats(-0.6, 0.6, allow_nan=False)
_ang = st.floats(-math.pi, math.pi, allow_nan=False)
_axis = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(
    lambda a: math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2) > 0.2
)
_link = st.fixed_dictionaries(
    {
        "type": st.sampled_from(["revolute", "continuous", "revolute", "fixed"]),
        "xyz": st.tuples(_f, _f, _f),
        "rpy": st.tuples(_ang, _ang, _ang),
        "axis": _axis,
        "mass": st.floats(0.0, 8.0, allow_nan=False),
        "com": st.tuples(_f, _f, _f),
        "moments": st.tuples(*[st.floats(1e-4, 0.2, allow_nan=False)] * 3),
        "inertial_rpy": st.tuples(_ang, _ang, _ang),
    }
)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    spec=st.lists(_link, min_size=1, max_size=8).filter(
        lambda s: any(x["type"] != "fixed" for x in s)
    ),
    seed=st.integers(0, 2**31),
    payload=st.floats(0.0, 6.0, allow_nan=False),
)
def test_random_valid_urdfs_match_pinocchio(spec: list[dict], seed: int, payload: float) -> None:
    text = _urdf_text(spec)
    chain = chain_from_string(text, "random")
    own = ChainDynamics(chain)
    model, data = _pin_model(text)
    assert model.nv == chain.n
    rng = np.random.default_rng(seed)
    com = rng.uniform(-0.2, 0.2, 3)
    own.set_payload(payload, com)
    fid = model.getFrameId(chain.tip_link)
    frame = model.frames[fid]
    model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + pin.Inertia(
        payload, frame.placement.act(com), np.zeros((3, 3))
    )
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, chain.n)
        qd = rng.uniform(-2, 2, chain.n)
        qdd = rng.uniform(-5, 5, chain.n)
        qp = pin_configuration(model, q)
        g_ref = pin.computeGeneralizedGravity(model, data, qp)
        assert np.abs(own.gravity(q) - g_ref).max() < TOL
        tau_ref = pin.rnea(model, data, qp, qd, qdd)
        assert np.abs(own.rnea(q, qd, qdd) - tau_ref).max() < TOL


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "firmware_py.cli.main", "gravity", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_gravity_command_prints_pinocchio_torques_as_json() -> None:
    q = ["0.3", "1.2", "-0.7", "0.4", "-1.1", "2.0"]
    r = _cli(
        "ur5", "--q", *q, "--payload-kg", "1.937", "--payload-com", "0", "0.01", "0.05", "--json"
    )
    assert r.returncode == 0, r.stderr
    tau = json.loads(r.stdout)["tau_Nm"]
    ref = PinocchioDynamics("ur5")
    ref.set_payload(1.937, (0.0, 0.01, 0.05))
    assert np.abs(np.array(tau) - ref.gravity([float(x) for x in q])).max() < TOL


@pytest.mark.parametrize(
    "args",
    [
        ["jitri5", "--q", "0", "1"],  # wrong count
        ["nosuchrobot", "--q", "0"],
        ["jitri5", "--q", "0", "0", "0", "0", "0", "0", "--payload-kg", "-1"],
        ["jitri5", "--q", "0", "0", "0", "0", "0", "nan"],
    ],
)
def test_gravity_command_bad_input_is_one_line_and_exit_2(args: list[str]) -> None:
    r = _cli(*args)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "text",
    [
        "<robot><link name='a'/></robot>",  # no joints
        "<robot><link name='a'/><link name='b'/><link name='c'/>"
        "<joint name='j' type='revolute'><parent link='a'/><child link='b'/></joint>"
        "<joint name='k' type='revolute'><parent link='a'/><child link='c'/></joint></robot>",
        "<robot><link name='a'/><link name='b'/>"
        "<joint name='j' type='prismatic'><parent link='a'/><child link='b'/></joint></robot>",
        "<notrobot/>",
        "<robot",
    ],
)
def test_unusable_urdfs_are_refused_with_a_reason(text: str) -> None:
    with pytest.raises(URDFError):
        chain_from_string(text, "t")
