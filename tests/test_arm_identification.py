"""Identification on an arm (issue 10, §1 last bullet): the gravity regressor and its base
parameters, the fit from every joint's data, the identified URDF, joint-by-joint runs with the
others held, and the diagnosis' gravity candidate as the arm's regressor.

Fast tests use data from Pinocchio's inverse dynamics (an independent implementation of the
whole rigid-body model, coupling and inertia included); the slow ones run the emulated arm in
lock-step through ``firmware-py identify``.
"""

from __future__ import annotations

import math
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from firmware_py.cli.main import main
from firmware_py.control import load_config
from firmware_py.data import Samples, read_csv
from firmware_py.data.samples import concatenate
from firmware_py.diagnosis.diagnose import diagnose
from firmware_py.identification.arm_gravity import (
    fit_gravity,
    link_parameters,
    run_data,
    true_base,
    write_urdf,
)
from firmware_py.model.arm import ChainDynamics, PinocchioDynamics
from firmware_py.model.arm_gravity import BaseGravity, GravityRegressor
from firmware_py.model.urdf import ROBOT_DIR, load_chain
from firmware_py.protocol import FrameKind, default_codec

pytest.importorskip("pinocchio")

KTN = np.array([11.0, 11.0, 11.0, 5.0, 5.0, 5.0])
NODES = (1, 2, 3, 4, 5, 6)
POSE_A = (0.0, 0.6, 0.5, 0.4, 0.6, 0.0)
POSE_B = (0.0, -0.4, 0.9, -0.5, 0.6, 0.0)  # differs from A in q2..q4 only: M_55 the same
COM = (0.0, 0.0, 0.03)


def perturbed_urdf(path: Path) -> Path:
    """The arm as it really is: link 3 and link 5 heavier, link 2 and link 4's centres of
    mass elsewhere than the shipped URDF says."""
    root = ET.fromstring((ROBOT_DIR / "jitri5.urdf").read_text())
    links = {el.get("name"): el for el in root.findall("link")}
    links["link3"].find("inertial/mass").set("value", "3.8")  # type: ignore[union-attr]
    links["link5"].find("inertial/mass").set("value", "1.5")  # type: ignore[union-attr]
    links["link2"].find("inertial/origin").set("xyz", "0.01 0.004 0.21")  # type: ignore[union-attr]
    links["link4"].find("inertial/origin").set("xyz", "0.005 0.012 0.05")  # type: ignore[union-attr]
    path.write_text(ET.tostring(root, encoding="unicode"))
    return path


# --- the regressor ------------------------------------------------------------------------
@pytest.mark.parametrize("robot", ["jitri5", "ur5"])
def test_regressor_is_the_gravity_of_pinocchio_and_of_our_newton_euler(robot: str) -> None:
    chain = load_chain(robot)
    reg = GravityRegressor(chain)
    rng = np.random.default_rng(3)
    Q = rng.uniform(-math.pi, math.pi, (100, chain.n))
    pin_dyn = PinocchioDynamics(robot)
    own = ChainDynamics(chain)
    for m, com in ((0.0, (0.0, 0.0, 0.0)), (1.937, (0.01, -0.02, 0.03))):
        pin_dyn.set_payload(m, com)
        own.set_payload(m, com)
        G = reg.gravity(Q, reg.standard(m, com))
        for k in range(0, 100, 10):
            assert np.abs(G[k] - pin_dyn.gravity(Q[k])).max() < 1e-9
            assert np.abs(G[k] - own.gravity(Q[k])).max() < 1e-9
        worst = max(np.abs(G[k] - pin_dyn.gravity(Q[k])).max() for k in range(100))
        assert worst < 1e-9


def test_base_parameters_reproduce_gravity_for_any_standard_parameters() -> None:
    chain = load_chain("jitri5")
    b = BaseGravity.of(chain)
    assert len(b.base) == 10  # 6 bodies × 4, less joint 1 (vertical) and the dependent ones
    assert all(n.startswith(("mx.", "my.", "mz.")) for n in b.names)  # masses are dependent
    rng = np.random.default_rng(8)
    Q = rng.uniform(-3, 3, (200, 6))  # other poses than the selection's
    Y = b.regressor.matrix(Q)
    for _ in range(5):
        pi = rng.normal(size=24)
        assert np.abs(Y @ pi - b.matrix(Q) @ b.of_standard(pi)).max() < 1e-9
    assert np.abs(Y[:, 0, :]).max() < 1e-12  # joint 1 turns about the vertical
    # the expressions name the dependent parameters folded in
    assert any("m.link3" in e for e in b.expressions())


# --- the fit on data from Pinocchio's inverse dynamics -------------------------------------
def _synthetic_run(
    dyn: PinocchioDynamics, k: int, hold: tuple[float, ...], seed: int, seconds: float = 6.0
) -> Samples:
    """Joint k swings (multi-sine), the others at ``hold``; every joint's current is the full
    inverse dynamics per Kt·N plus friction, offset and 5 mA noise (moving joint)."""
    rng = np.random.default_rng(seed)
    rate = 500.0
    t = np.arange(0.0, seconds, 1.0 / rate)
    w = 2 * math.pi * 0.25
    a = np.array([0.5, 0.2, 0.1])
    ph = rng.uniform(0, 2 * math.pi, 3)
    qk = hold[k] + sum(a[j] * np.sin((j + 1) * w * t + ph[j]) for j in range(3))
    qdk = sum(a[j] * (j + 1) * w * np.cos((j + 1) * w * t + ph[j]) for j in range(3))
    qddk = sum(-a[j] * ((j + 1) * w) ** 2 * np.sin((j + 1) * w * t + ph[j]) for j in range(3))
    n = len(hold)
    q = np.tile(np.asarray(hold, float), (len(t), 1))
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    q[:, k], qd[:, k], qdd[:, k] = qk, qdk, qddk
    tau = np.array([dyn.rnea(q[i], qd[i], qdd[i]) for i in range(len(t))])
    i = tau / KTN + 0.2 * np.sign(qd) + 0.25 * qd + 0.4 * 0.1 * qdd - 0.01
    i[:, k] += rng.normal(0, 0.005, len(t))
    rows = len(t)
    return Samples(
        {
            "t": np.repeat(t, n),
            "joint": np.tile(np.arange(1, n + 1), rows),
            "q": q.reshape(-1),
            "qd": qd.reshape(-1),
            "qdd": qdd.reshape(-1),
            "i": i.reshape(-1),
            "phase": np.where(np.arange(rows * n) % n == k, "excite", "hold"),
        },
        source=f"synthetic joint {k + 1}",
    )


@pytest.fixture(scope="module")
def truth(tmp_path_factory: pytest.TempPathFactory) -> dict:
    d = tmp_path_factory.mktemp("arm-truth")
    urdf = perturbed_urdf(d / "true.urdf")
    dyn = PinocchioDynamics(urdf)
    dyn.set_payload(1.937, COM)
    runs = [_synthetic_run(dyn, k, POSE_A, seed=k) for k in range(1, 6)]
    runs.append(_synthetic_run(dyn, 4, POSE_B, seed=9))
    return {"urdf": urdf, "runs": runs, "beta": true_base(urdf, 1.937, COM)}


def test_fit_from_all_joints_recovers_the_base_parameters(truth: dict) -> None:
    base = BaseGravity.of(load_chain("jitri5"))  # the kinematics: the masses are unknown
    fit = fit_gravity([run_data(s, NODES) for s in truth["runs"]], base, KTN)
    nominal = true_base("jitri5", 1.0, COM)
    assert np.abs(nominal - truth["beta"]).max() > 0.5  # the URDF and payload are wrong
    assert np.abs(fit.beta - truth["beta"]).max() < 5e-3  # kg·m (0.05 N·m at 1 m)
    assert np.all(np.abs(fit.beta - truth["beta"]) < 5 * fit.stderr + 1e-4)
    assert max(fit.rms_A.values()) < 0.0075  # the equations are met to the noise (5 mA)


def test_a_run_set_that_leaves_base_parameters_free_is_refused(truth: dict) -> None:
    base = BaseGravity.of(load_chain("jitri5"))
    with pytest.raises(ValueError, match="do not excite every gravity base parameter"):
        fit_gravity([run_data(truth["runs"][0], NODES)], base, KTN)


def test_identified_urdf_carries_the_fitted_base_parameters(truth: dict, tmp_path: Path) -> None:
    chain = load_chain("jitri5")
    base = BaseGravity.of(chain)
    beta = truth["beta"]
    announced = 1.0  # the payload the controller was told: taken out of the links
    pi = link_parameters(beta, base, announced, COM)
    out = write_urdf("jitri5", chain, pi, tmp_path / "id.urdf", "test")
    assert "test" in out.read_text()  # the provenance comment
    again = load_chain(out)
    assert [b.mass for b in again.bodies] == [b.mass for b in chain.bodies]
    dyn = PinocchioDynamics(out)
    dyn.set_payload(announced, COM)
    true_dyn = PinocchioDynamics(truth["urdf"])
    true_dyn.set_payload(1.937, COM)
    rng = np.random.default_rng(4)
    for q in rng.uniform(-3, 3, (50, 6)):
        assert np.abs(dyn.gravity(q) - true_dyn.gravity(q)).max() < 1e-9


# --- the diagnosis with the arm's regressor ------------------------------------------------
def test_diagnosis_names_gravity_on_multi_joint_data_and_the_arm_regressor_explains_it(
    truth: dict,
) -> None:
    data = concatenate([truth["runs"][3], truth["runs"][5]])  # joint 5 at two held poses
    no_gravity = ["offset", "coulomb", "viscous", "inertia"]
    d = diagnose(data, no_gravity, 5, urdf="jitri5", velocity_source="measured")
    assert d.verdict == "gravity"
    assert d.candidates[0].effect == "gravity"
    single = diagnose(data, [*no_gravity, "gravity"], 5, velocity_source="measured")
    with_arm = diagnose(
        data, [*no_gravity, "gravity"], 5, urdf="jitri5", velocity_source="measured"
    )
    assert with_arm.verdict == "none"
    assert with_arm.base.heldout_rms < 2 * with_arm.noise_floor
    assert single.base.heldout_rms > 10 * with_arm.base.heldout_rms  # cos/sin of q5 alone


def test_diagnosis_refuses_an_arm_without_every_joint(truth: dict) -> None:
    one = truth["runs"][3].joint(5)
    with pytest.raises(ValueError, match="needs joints"):
        diagnose(one, ["offset", "coulomb"], 5, urdf="jitri5")


# --- the command line --------------------------------------------------------------------
def test_arm_gravity_fits_csv_files_and_refuses_bad_input(
    truth: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from firmware_py.data import write_csv

    files = []
    for j, s in enumerate(truth["runs"]):
        f = tmp_path / f"run{j}.csv"
        write_csv(f, s)
        files.append(str(f))
    out = tmp_path / "fit"
    code = main(
        ["identify", "arm-gravity", "--config", "jitri5", "--data", *files, "--out", str(out)]
    )
    assert code == 0
    urdf = out / "jitri5_identified.urdf"
    cfg = load_config("jitri5")  # announces 1.937 kg, which is the truth here
    dyn = PinocchioDynamics(urdf)
    dyn.set_payload(cfg.arm.payload_kg, cfg.arm.payload_com_m)  # type: ignore[union-attr]
    true_dyn = PinocchioDynamics(truth["urdf"])
    true_dyn.set_payload(1.937, COM)
    q = np.array(POSE_B)
    assert np.abs(dyn.gravity(q) - true_dyn.gravity(q)).max() < 0.05  # N·m, of ~40
    capsys.readouterr()
    assert main(["identify", "arm-gravity", "--data", *files]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--config" in err[0]
    assert main(["identify", "arm-gravity", "--config", "jitri5", "--data", files[0]]) == 2
    assert "do not excite" in capsys.readouterr().err
    cfg = Path(load_config("jitri5").source).read_text()
    model = Path(load_config("jitri5").model or "")
    two = tmp_path / "jitri5_two_buses.toml"
    two.write_text(
        cfg.replace('"jitri5_model.toml"', f'"{model}"')
        + '\n[[bus]]\nchannel = "a"\nnodes = [1, 2, 3]\n'
        + '\n[[bus]]\nchannel = "b"\nnodes = [4, 5, 6]\n'
    )
    assert main(["identify", "excite", "--arm", "jitri5", "--config", str(two)]) == 2
    assert "one bus" in capsys.readouterr().err
    assert main(["identify", "excite", "--sim", "--arm", "jitri5", "--config", "jitri5",
                 "--hold", "1", "2"]) == 2  # fmt: skip
    assert "6 angles" in capsys.readouterr().err


def test_arm_gravity_fits_runs_of_any_procedure(truth: dict, tmp_path: Path) -> None:
    """The moving joint's rows feed the fit whatever procedure made them: the same runs with
    oscillate's phase names (poseNN-ccw / -cw by direction) give the same base parameters."""
    import json

    from firmware_py.data import write_csv

    files = []
    for j, s in enumerate(truth["runs"]):
        ph = s["phase"].astype(object)
        own = ph != "hold"
        ph[own] = np.where(s["qd"][own] >= 0, "pose01-ccw", "pose01-cw")
        cols = {c: s[c] for c in s.columns}
        cols["phase"] = ph.astype(str)
        f = tmp_path / f"oscillate{j}.csv"
        write_csv(f, Samples(cols, source=f.name))
        files.append(str(f))
    out = tmp_path / "fit"
    code = main(
        ["identify", "arm-gravity", "--config", "jitri5", "--data", *files, "--out", str(out)]
    )
    assert code == 0
    doc = json.loads((out / "arm_gravity.json").read_text())
    beta = np.array([p["value"] for p in doc["base_parameters"]])
    assert np.abs(beta - truth["beta"]).max() < 5e-3  # kg·m, as from the excite runs


def test_payload_fit_with_known_links(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The links as the shipped URDF says, 1.937 kg at an offset centre: fitted back."""
    from firmware_py.data import write_csv

    dyn = PinocchioDynamics("jitri5")
    com = (0.01, -0.02, 0.04)
    dyn.set_payload(1.937, com)
    files = []
    for k in range(1, 6):
        f = tmp_path / f"run{k}.csv"
        write_csv(f, _synthetic_run(dyn, k, POSE_A, seed=20 + k))
        files.append(str(f))
    args = ["identify", "arm-gravity", "--config", "jitri5", "--data", *files]
    assert main([*args, "--fit-payload", "--out", str(tmp_path / "p")]) == 0
    import json

    fit = json.loads((tmp_path / "p" / "arm_gravity.json").read_text())["payload_fit"]
    assert abs(fit["mass_kg"] - 1.937) < 0.03
    assert np.abs(np.array(fit["com_m"]) - com).max() < 0.005
    assert "firmware-py payload" in capsys.readouterr().out
    assert not (tmp_path / "p" / "jitri5_identified.urdf").exists()  # the links stay


# --- lock-step on the emulated arm ----------------------------------------------------------
@pytest.mark.slow
def test_one_joint_runs_while_the_others_are_held(tmp_path: Path) -> None:
    """Joint 6 (the lightest, the shortest run) runs excite; every other joint stays put."""
    code = main(
        [
            "identify",
            "excite",
            "--sim",
            "--arm",
            "jitri5",
            "--config",
            "jitri5",
            "--joint",
            "6",
            "--hold",
            "0",
            "30",
            "30",
            "20",
            "30",
            "0",
            "--seconds",
            "2",
            "--out",
            str(tmp_path),
            "--quiet",
        ]  # fmt: skip
    )
    assert code == 0
    (csv,) = tmp_path.glob("excite-j6-*.csv")
    assert (tmp_path / csv.name.replace(".csv", ".log")).stat().st_size > 0
    s = read_csv(csv)
    assert s.joints == list(NODES)
    hold = np.radians([0, 30, 30, 20, 30, 0])
    for n in NODES:
        j = s.joint(n)
        after = j["phase"] != "arm-approach"
        if n == 6:
            assert np.ptp(j["q"][j["phase"] == "excite"]) > math.radians(20)
        else:
            assert set(j["phase"][after].tolist()) == {"hold"}
            assert np.abs(j["q"][after] - hold[n - 1]).max() < math.radians(1.0)


@pytest.mark.slow
def test_one_joint_runs_on_a_live_bus_while_the_others_are_held(tmp_path: Path) -> None:
    """The same run in real time: the emulated arm serves a virtual python-can bus from its
    own thread (as a robot's drives would), ``identify`` drives it through -i/-c."""
    import threading
    import uuid

    import can

    from firmware_py.emulator import EmulatorNode
    from firmware_py.emulator.arm import load_arm
    from firmware_py.sim.lockstep import SWITCH_INTERVAL_S

    chan = f"arm-live-{uuid.uuid4().hex[:10]}"
    stop = threading.Event()
    bus = can.Bus(interface="virtual", channel=chan, receive_own_messages=False)
    # a shared 2-core machine stalls either thread for tens of ms: the drives (their watchdog,
    # their feedback rate) and the daemon (its rate, its stale-feedback count) are set for that
    arm = load_arm("jitri5").replace_drive(watchdog_ms=250.0, feedback_hz=250.0)
    shipped = load_config("jitri5")
    text = Path(str(shipped.source)).read_text()
    text = text.replace('"jitri5_model.toml"', f'"{shipped.model}"')
    text = text.replace("feedback_hz = 1000.0", "feedback_hz = 250.0")
    config = tmp_path / "jitri5_live.toml"
    config.write_text(text.replace("stale_cycles = 3", "stale_cycles = 25"))
    emu = EmulatorNode(bus, arm, nodes=list(NODES))
    thread = threading.Thread(target=emu.run_realtime, args=(stop,), daemon=True)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # two busy threads in one process (as sim does)
    thread.start()
    while emu.time < 0.5 and thread.is_alive():  # powered up before the run, as drives are
        time.sleep(0.05)
    hold = [0, 30, 30, 20, 30, 0]
    try:
        code = main(
            [
                "identify",
                "excite",
                "--arm",
                "jitri5",
                "--config",
                str(config),
                "-i",
                "virtual",
                "-c",
                chan,
                "--rate",
                "125",
                "--joint",
                "6",
                "--hold",
                *map(str, hold),
                "--seconds",
                "2",
                "--out",
                str(tmp_path),
                "--quiet",
            ]  # fmt: skip
        )
    finally:
        sys.setswitchinterval(switch)
        stop.set()
        thread.join(5)
        bus.shutdown()
    assert code == 0
    (csv,) = tmp_path.glob("excite-j6-*.csv")
    s = read_csv(csv)
    assert s.joints == list(NODES)
    for n in NODES:
        j = s.joint(n)
        after = j["phase"] != "arm-approach"
        if n == 6:
            assert np.ptp(j["q"][j["phase"] == "excite"]) > math.radians(20)
        else:
            assert set(j["phase"][after].tolist()) == {"hold"}
            assert np.abs(j["q"][after] - math.radians(hold[n - 1])).max() < math.radians(1.0)
    # the capture is the bus's: setpoints to and feedback from every joint, python-can's reader
    with can.LogReader(str(tmp_path / csv.name.replace(".csv", ".log"))) as log:
        ids = {m.arbitration_id for m in log}
    codec = default_codec()
    for n in NODES:
        assert codec.frame_id(FrameKind.SETPOINT, n) in ids
        assert codec.frame_id(FrameKind.ENCODER, n) in ids


def test_a_live_arm_run_with_nothing_on_the_bus_stops_at_the_startup_timeout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    chan = f"arm-silent-{time.monotonic_ns()}"
    code = main(
        [
            "identify",
            "excite",
            "--arm",
            "jitri5",
            "--config",
            "jitri5",
            "-i",
            "virtual",
            "-c",
            chan,
            "--joint",
            "2",
            "--out",
            str(tmp_path),
            "--quiet",
        ]  # fmt: skip
    )
    assert code == 1
    assert "STARTUP_TIMEOUT" in capsys.readouterr().err


SESSION = pytest.mark.xdist_group("arm-gravity-session")  # one worker runs the session once


def _deg(q: tuple[float, ...]) -> list[str]:
    return [f"{math.degrees(x):.6g}" for x in q]


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The emulated arm is the perturbed one with the 1.937 kg payload; the controller has the
    shipped URDF and is told 1.0 kg. ``identify arm-gravity`` at pose A (joints 2-6), and
    joint 5 once more at pose B (for the diagnosis)."""
    d = tmp_path_factory.mktemp("arm-session")
    perturbed_urdf(d / "true.urdf")
    arms = Path(__file__).resolve().parents[1] / "firmware_py" / "emulator" / "arms"
    text = (arms / "jitri5.toml").read_text()
    (d / "arm.toml").write_text(
        text.replace('urdf = "../../robots/jitri5.urdf"', 'urdf = "true.urdf"')
    )
    cfg_dir = Path(__file__).resolve().parents[1] / "firmware_py" / "configs"
    cfg_text = (cfg_dir / "jitri5.toml").read_text()
    cfg_text = cfg_text.replace("payload_kg = 1.937", "payload_kg = 1.0")
    cfg_text = cfg_text.replace(
        'model = "jitri5_model.toml"', f'model = "{cfg_dir / "jitri5_model.toml"}"'
    )
    (d / "robot.toml").write_text(cfg_text)
    common = ["--sim", "--arm", str(d / "arm.toml"), "--config", str(d / "robot.toml"), "--quiet"]
    out = d / "runs"
    code = main(["identify", "arm-gravity", *common, "--hold", *_deg(POSE_A), "--seconds", "10",
                 "--out", str(out)])  # fmt: skip
    assert code == 0
    code = main(["identify", "excite", *common, "--joint", "5", "--hold", *_deg(POSE_B),
                 "--seconds", "6", "--out", str(out / "b")])  # fmt: skip
    assert code == 0
    return {"dir": d, "out": out, "true": d / "true.urdf", "config": d / "robot.toml"}


@pytest.mark.slow
def test_a_session_with_oscillate_recovers_the_true_base_parameters(tmp_path: Path) -> None:
    """``arm-gravity --with oscillate``: seed 000's slow swings at poses over each joint's
    range, the other joints held, feed the same fit (one swing cycle per pose here)."""
    import json

    perturbed_urdf(tmp_path / "true.urdf")
    arms = Path(__file__).resolve().parents[1] / "firmware_py" / "emulator" / "arms"
    text = (arms / "jitri5.toml").read_text()
    (tmp_path / "arm.toml").write_text(
        text.replace('urdf = "../../robots/jitri5.urdf"', 'urdf = "true.urdf"')
    )
    cfg_dir = Path(__file__).resolve().parents[1] / "firmware_py" / "configs"
    cfg_text = (cfg_dir / "jitri5.toml").read_text()
    cfg_text = cfg_text.replace("payload_kg = 1.937", "payload_kg = 1.0")
    cfg_text = cfg_text.replace(
        'model = "jitri5_model.toml"', f'model = "{cfg_dir / "jitri5_model.toml"}"'
    )
    (tmp_path / "robot.toml").write_text(cfg_text)
    out = tmp_path / "runs"
    code = main(["identify", "arm-gravity", "--sim", "--arm", str(tmp_path / "arm.toml"),
                 "--config", str(tmp_path / "robot.toml"), "--quiet", "--hold", *_deg(POSE_A),
                 "--with", "oscillate", "--cycles", "1", "--out", str(out)])  # fmt: skip
    assert code == 0
    assert [f.name.split("-")[1] for f in sorted(out.glob("oscillate-j*.csv"))] == [
        "j2", "j3", "j4", "j5", "j6"
    ]  # fmt: skip
    doc = json.loads((out / "arm_gravity.json").read_text())
    beta = np.array([p["value"] for p in doc["base_parameters"]])
    true = true_base(tmp_path / "true.urdf", 1.937, COM)
    assert np.abs(np.array(doc["prior_base_parameters"]) - true).max() > 0.5
    assert np.abs(beta - true).max() < 0.01  # kg·m


@pytest.mark.slow
@SESSION
def test_session_runs_joint_by_joint_with_the_others_held(session: dict) -> None:
    files = sorted(session["out"].glob("excite-j*.csv"))
    assert [f.name.split("-")[1] for f in files] == ["j2", "j3", "j4", "j5", "j6"]  # j1: vertical
    for f in files:
        s = read_csv(f)
        moving = int(f.name.split("-")[1][1:])
        assert (f.with_suffix(".log")).stat().st_size > 0
        for n in NODES:
            j = s.joint(n)
            after = j["phase"] != "arm-approach"
            if n == moving:
                assert np.ptp(j["q"][j["phase"] == "excite"]) > math.radians(40)
            else:
                assert np.abs(j["q"][after] - POSE_A[n - 1]).max() < math.radians(1.0)


@pytest.mark.slow
@SESSION
def test_session_recovers_the_true_base_parameters(session: dict) -> None:
    import json

    doc = json.loads((session["out"] / "arm_gravity.json").read_text())
    beta = np.array([p["value"] for p in doc["base_parameters"]])
    true = true_base(session["true"], 1.937, COM)
    told = np.array(doc["prior_base_parameters"])  # the shipped URDF with 1.0 kg
    assert np.abs(told - true).max() > 0.5
    assert np.abs(beta - true).max() < 0.01  # kg·m


@pytest.mark.slow
@SESSION
def test_held_gravity_drift_falls_with_the_identified_urdf(session: dict) -> None:
    from dataclasses import replace

    from firmware_py.sim.arm import arm_scenario, hold

    arm = replace(arm_scenario(), urdf=session["true"].resolve())
    before, _ = hold(arm, poses=1, urdf="jitri5", payload_kg=1.0)
    after, _ = hold(arm, poses=2, urdf=session["out"] / "jitri5_identified.urdf", payload_kg=1.0)
    assert before > 5.0  # degrees: the wrong model lets the arm sag
    assert after < 0.5


@pytest.mark.slow
@SESSION
def test_diagnosis_on_the_emulated_arm_names_gravity_then_ends_near_noise(session: dict) -> None:
    (a,) = session["out"].glob("excite-j5-*.csv")
    (b,) = (session["out"] / "b").glob("excite-j5-*.csv")
    data = concatenate([read_csv(a), read_csv(b)])
    no_gravity = ["offset", "coulomb", "viscous", "inertia"]
    d = diagnose(data, no_gravity, 5, urdf="jitri5", phases=["excite"])
    assert d.verdict == "gravity"
    single = diagnose(data, [*no_gravity, "gravity"], 5, phases=["excite"])
    done = diagnose(data, [*no_gravity, "gravity"], 5, urdf="jitri5", phases=["excite"])
    assert done.verdict == "none"
    assert done.base.heldout_rms < 2 * done.noise_floor
    assert single.base.heldout_rms > 10 * done.base.heldout_rms
