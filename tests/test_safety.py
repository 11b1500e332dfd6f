"""Issue 9 (safe under faults and bad input), in process: the daemon and the emulator in
lock-step on a virtual bus, frames injected by a third bus as a rogue or broken node would.
Each test reproduces one of the issue's numbered failures; reactions count daemon cycles."""

from __future__ import annotations

import math
import os
import random
import resource
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_py.cli.estop import estop_message
from firmware_py.cli.main import main
from firmware_py.control import (
    CONFIG_DIR,
    CompensationController,
    ConfigError,
    FrameRecorder,
    JointFeedback,
    JointLimits,
    load_config,
    make_config,
)
from firmware_py.control.ctlsock import ControlSocket
from firmware_py.control.loop import Phase
from firmware_py.control.rawcan import RawCanPath
from firmware_py.control.safety import STUCK_S
from firmware_py.control.validate import check_models
from firmware_py.emulator import EmulatorNode, HandScript, Push, load_scenario
from firmware_py.fileio import atomic_path, write_atomic
from firmware_py.model import Mode, ModelFile, ModelFileError
from firmware_py.protocol import (
    DriveState,
    EStopReason,
    FrameKind,
    SetpointMode,
    default_codec,
    frame_crc,
)
from firmware_py.protocol.control_socket import SocketDirError, socket_path
from firmware_py.sim import LockStep
from firmware_py.sim.experiments import acceptance_setup, motor_data, off_fall
from firmware_py.sim.fuzz import fuzz_frames, fuzz_loaders
from firmware_py.sim.safety_bench import DRAG_MRAD, SLOW_SPEEDS, arm_stuck_run, drag_run, stuck_run

CODEC = default_codec()
LIMITS = JointLimits(velocity=8.0, current=5.0)


@pytest.fixture(scope="module")
def setup() -> tuple:
    return acceptance_setup()


def _running(setup: tuple) -> LockStep:
    sc, model = setup
    sim = LockStep(
        sc.replace_joint(q_init_rad=1.0),
        CompensationController({1: model}, Mode.GRAVITY),
        config=make_config((1,), limits=LIMITS),
    )
    sim.run(0.2)
    assert sim.loop.phase is Phase.RUNNING
    return sim


def test_random_frames_on_a_feedback_id_fail_the_crc_and_are_counted(setup: tuple) -> None:
    """Failure 7: a cangen flood on 0x202 was taken as feedback and tripped VELOCITY_LIMIT."""
    rng = np.random.default_rng(9)
    enc = CODEC.frame_id(FrameKind.ENCODER, 1)
    cur = CODEC.frame_id(FrameKind.CURRENT, 1)
    sent = {enc: 0, cur: 0}
    with _running(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as rogue:
        before = sim.loop.table.bad_frames["crc"]
        for _ in range(400):
            for fid in (enc, cur):
                data = rng.bytes(8)
                if frame_crc(fid, data[:-1]) == data[-1]:
                    continue  # 1 in 256 random frames passes an 8-bit CRC: see the jump tests
                rogue.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                sent[fid] += 1
            sim.step()
        loop = sim.loop
    assert loop.table.bad_frames["crc"] - before == sum(sent.values())
    assert loop.safety.latched is None and loop.phase is Phase.RUNNING


def _forge(sim: LockStep, rogue: can.BusABC, dq: float = 0.0, dqd: float = 0.0) -> None:
    j = sim.loop.table.joints[1]
    msg = CODEC.message(
        FrameKind.ENCODER,
        1,
        position=j.q + dq,
        velocity=j.qd + dqd,
        counter=(j.encoder_counter + 1) & 0xFF,
    )
    rogue.send(msg)


@pytest.mark.parametrize(("dq", "dqd"), [(1.0, 0.0), (-0.1, 0.0), (0.0, 5.0)])
def test_a_physically_implausible_encoder_jump_is_a_fault(
    setup: tuple, dq: float, dqd: float
) -> None:
    """An encoder that jumps 1 rad (or 0.1 rad, or its velocity 5 rad/s within 1 ms) while the
    joint is slow and inside its limits: e-stop FEEDBACK_IMPLAUSIBLE in the cycle it arrives."""
    with _running(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as rogue:
        _forge(sim, rogue, dq, dqd)
        n = sim.loop.cycle_index + 1
        sim.loop.cycle(sim.t)  # the daemon's next cycle, before the emulator's next frame
        trip = sim.loop.safety.latched
        sim.step()
    assert trip is not None and trip.reason is EStopReason.FEEDBACK_IMPLAUSIBLE, trip
    assert trip.cycle == n


def test_a_plausible_encoder_step_is_no_fault(setup: tuple) -> None:
    """The negative control: the same forged frame with a step a joint can make passes."""
    with _running(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as rogue:
        _forge(sim, rogue, 0.002, 0.2)  # 2 rad/s and 200 rad/s² over 1 ms
        sim.loop.cycle(sim.t)
        sim.run(0.05)
        assert sim.loop.safety.latched is None


# --- a stuck encoder while current flows -------------------------------------------------------
@pytest.mark.parametrize("push_nm", [40.0, -40.0])
def test_a_stuck_encoder_while_the_motor_turns_is_an_estop(setup: tuple, push_nm: float) -> None:
    """The emulator's encoder sticks (its counter goes on, its velocity decays to 0) while the
    arm is held at 1 rad; then a hand shoves the joint past the ~2.1 rad/s where its bridge
    saturates: the measured current misses the command with the position frozen, so the daemon
    trips ENCODER_STUCK after STUCK_S and the drive brakes. The control, the same shove with a
    healthy encoder, reaches the same speed and trips nothing (its encoder is not frozen)."""
    r = stuck_run(setup, 0, True, push_nm)
    assert r["trip"] == "ENCODER_STUCK", r
    assert r["from_band"] == round(STUCK_S * 1000) - 1, r  # the 20th cycle outside the band
    assert r["braked"], r
    healthy = stuck_run(setup, 0, False, push_nm)
    assert healthy["trip"] == "none", healthy
    assert healthy["peak_qd"] >= r["qd_at_trip"], (r, healthy)  # as fast as the stuck one
    assert r["moved_mrad"] < healthy["moved_mrad"], (r, healthy)


def test_a_frozen_joint_at_rest_or_held_by_a_hand_is_no_stuck_encoder(setup: tuple) -> None:
    """A joint at rest sends the same position frame after frame; with the encoder stuck and
    the current at what holds it (gravity mode, 2 s) that is no fault, nor is ``mode off``
    while a hand holds the arm still (the current misses nothing: 0 A commanded, 0 A
    measured), nor a slow shove; the same shove fast enough to saturate the bridge is."""
    with _running(setup) as sim:
        sim.emulator.stick_encoder(1)
        sim.run(2.0)
        assert sim.loop.table.joints[1].frozen > 2000
        assert sim.loop.safety.latched is None
    assert off_fall(setup).result.loop.safety.trips == []  # a hand holds the arm in off mode
    # a slow shove: unseen by this check (the current meets its command), seen by the
    # back-EMF check once the daemon has the motor's data
    assert stuck_run(setup, 0, True, 12.0)["trip"] == "none"
    slow = stuck_run(setup, 0, True, 12.0, motor=True)
    assert slow["trip"] == "ENCODER_STUCK" and slow["braked"], slow
    with _running(setup) as sim:
        sim.emulator.stick_encoder(1)
        sim.emulator.set_hand(1, HandScript([Push(0.0, 0.25, 40.0)]))
        sim.run(0.5)
        trip = sim.loop.safety.latched
    assert trip is not None and trip.reason is EStopReason.ENCODER_STUCK
    assert "joint 1: the encoder read q = 0.99" in trip.detail and "commanded" in trip.detail


# --- a stuck encoder at low speed: the back-EMF of the Bridge frame ----------------------------
@pytest.mark.parametrize("sign", [-1.0, 1.0])
@pytest.mark.parametrize("peak", SLOW_SPEEDS)
def test_a_stuck_encoder_at_low_speed_is_seen_by_the_back_emf(
    setup: tuple, peak: float, sign: float
) -> None:
    """Below the bridge's saturation the current meets its command, so only the motor's
    back-EMF shows the motion: the encoder sticks while the arm is held at 1 rad, a hand drags
    the joint 0.2 rad down or up with a peak speed of 0.15 to 1.8 rad/s; the Bridge frame's
    V − R·i says the motor turns while every encoder frame repeats its position: e-stop
    ENCODER_STUCK, the drive brakes, the joint stopped long before the drag's end. The same
    drag with a healthy encoder reaches its speed and trips nothing."""
    r = drag_run(setup, peak, True, sign=sign)
    assert r["trip"] == "ENCODER_STUCK", r
    assert "back-EMF" in r["detail"] and "says the motor turns at" in r["detail"], r
    assert r["braked"], r
    assert r["moved_mrad"] < DRAG_MRAD / 2, r
    healthy = drag_run(setup, peak, False, sign=sign)
    assert healthy["trip"] == "none", healthy
    assert healthy["peak_qd"] > 0.8 * peak and healthy["moved_mrad"] > 0.8 * DRAG_MRAD, healthy


@pytest.mark.parametrize("noisy", [False, True])
def test_healthy_joints_never_trip_the_back_emf_check(setup: tuple, noisy: bool) -> None:
    """No false alarm: at rest (every encoder frame repeats the last, so the check judges each
    Bridge frame), also with the encoder stuck at rest (the motor does not turn), slow and fast
    drags and the 40 N·m shove, with ideal or noisy sensors (Hall noise 30 mA, offset 100 mA:
    2 % of the limit, gain +3 %) and the data sheet's R 10 % off either way."""
    sc, model = setup
    if noisy:
        sc = sc.replace_joint(hall_noise_A=0.03, hall_offset_A=0.1, hall_gain_error=0.03)
    for r_scale in (0.9, 1.1):
        motor = motor_data(sc)
        motor["resistance_ohm"] *= r_scale
        cfg = make_config((1,), limits=LIMITS, motor=motor)
        ctl = CompensationController({1: model}, Mode.GRAVITY)
        with LockStep(sc.replace_joint(q_init_rad=1.0), ctl, config=cfg) as sim:
            sim.run(1.0)
            j = sim.loop.table.joints[1]
            assert j.bridge_still and 1 in sim.loop.safety.emf_last  # judged at rest
            sim.emulator.stick_encoder(1)
            sim.run(1.0)
            assert sim.loop.safety.latched is None, sim.loop.safety.latched
        for v in (0.15, 1.0, 2.5):
            for sign in (-1.0, 1.0):
                r = drag_run((sc, model), v, False, r_scale=r_scale, sign=sign)
                assert r["trip"] == "none", (v, sign, r)
    shove = stuck_run((sc, model), 0, False, motor=True)
    assert shove["trip"] == "none" and shove["peak_qd"] > 2.0, shove


@pytest.mark.parametrize("node", [2, 5])
def test_the_arm_daemon_trips_on_a_stuck_encoder_of_an_arm_joint(node: int) -> None:
    """The JITRI5-like arm (coupled dynamics) held in gravity mode by the daemon's arm
    controller; the shoulder's (2) or a wrist's (5) encoder sticks and a hand drags that joint
    at 0.3 rad/s peak: ENCODER_STUCK naming that joint, its drive brakes. The same drag with a
    healthy encoder trips nothing and moves the joint the whole way."""
    pytest.importorskip("pinocchio")
    r = arm_stuck_run(node, True)
    assert r["trip"] == "ENCODER_STUCK", r
    assert r["detail"].startswith(f"joint {node}: ") and "back-EMF" in r["detail"], r
    assert r["braked"], r
    assert r["moved_mrad"] < DRAG_MRAD / 2, r
    healthy = arm_stuck_run(node, False)
    assert healthy["trip"] == "none", healthy
    assert healthy["moved_mrad"] > 0.8 * DRAG_MRAD and healthy["peak_qd"] > 0.25, healthy


# --- 1. model and config validation at load --------------------------------------------------
SHIPPED = CONFIG_DIR / "teo_shoulder_model.toml"


def _model_with(tmp_path: Path, old: str, new: str) -> Path:
    text = SHIPPED.read_text()
    assert old in text
    p = tmp_path / "model.toml"
    p.write_text(text.replace(old, new))
    return p


@pytest.mark.parametrize("line", ["version = inf", "joint = -inf"])
def test_an_infinite_version_or_joint_in_the_history_is_one_line(tmp_path: Path, line: str) -> None:
    """The fuzz found it: ``joint = -inf`` in a history entry was an OverflowError traceback."""
    old = "[[history]]\nversion = 1\njoint = 1"
    key = line.split(" ")[0]
    p = _model_with(tmp_path, old, old.replace(f"{key} = 1", line))
    with pytest.raises(ModelFileError) as e:
        ModelFile.load(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_non_finite_coefficient_is_refused_at_load_naming_file_and_term(
    tmp_path: Path, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Failure 1a: sin_A = nan was accepted; the daemon sent 0 A and the arm fell."""
    p = _model_with(tmp_path, "sin_A = 1.583060959631728", f"sin_A = {value}")
    with pytest.raises(ModelFileError, match=r"model\.toml: joint 1: term gravity: sin_A"):
        ModelFile.load(p)
    assert main(["run", "--model", str(p), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(p) in err[0] and "sin_A" in err[0], err


def test_a_command_beyond_the_current_limit_is_refused_at_load(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Failure 1b: sin_A = 1e9 ran the joint into its end stop at the clamp."""
    p = _model_with(tmp_path, "sin_A = 1.583060959631728", "sin_A = 1e9")
    assert main(["run", "--model", str(p), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert str(p) in err[0] and "term gravity" in err[0] and "1e+09" in err[0], err
    assert "current limit 5 A" in err[0]


def test_the_shipped_models_pass_the_load_check() -> None:
    """The negative control: the models we ship are within their configs' limits."""
    for name in ("teo_shoulder", "six_joints"):
        cfg = load_config(name)
        mf = ModelFile.load(cfg.model)  # type: ignore[arg-type]
        check_models(cfg, {n: mf.joint(n) for n in cfg.nodes}, cfg.model)


def test_every_defaulted_limit_is_listed_and_printed(
    tmp_path: Path, runtime_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Failure 1b: a default ±π position limit stopped the runaway and nothing said so."""
    p = tmp_path / "robot.toml"
    p.write_text(f'model = "{SHIPPED}"\n[limits]\nvelocity = 3.0\n[[joints]]\nnode = 1\n')
    cfg = load_config(p)
    (line,) = [d for d in cfg.defaulted if d.startswith("joint 1")]
    for name in ("q_min = -3.14159", "q_max = 3.14159", "current = 5", "slew_A_per_s = 200"):
        assert name in line, line
    assert " velocity = " not in line  # given in the file
    assert "startup_timeout_s = 1.0" in cfg.defaulted
    main(["run", "--config", str(p), "--duration", "0.05"])
    out = capsys.readouterr().out
    assert f"default: {line}" in out


@pytest.mark.parametrize(
    ("text", "what"),
    [
        ("stale_cycles = 3\nrate_hz = nan\n", "rate_hz = nan is not a finite number"),
        ("[limits]\ncurrent = inf\n", "limits.current = inf is not a finite number"),
        ("[limits]\nq_max = 9.0\n", "outside the encoder frame's range"),
        ("xi = 5.0\n", "xi = 5.0"),
    ],
)
def test_a_bad_config_value_is_one_line_naming_the_file(
    tmp_path: Path, text: str, what: str
) -> None:
    p = tmp_path / "robot.toml"
    p.write_text(text + "[[joints]]\nnode = 1\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value) and what in str(e.value) and "\n" not in str(e.value)


class _Broken:
    """A command source whose model evaluates to ``value`` after ``after_s`` (a NaN from a
    term, or a coefficient that overflows at run time)."""

    def __init__(self, value: float, after_s: float = 0.1) -> None:
        self.value, self.after_s = value, after_s

    def commands(self, t: float, fb: Mapping[int, JointFeedback]) -> dict[int, float]:
        return {1: self.value if t >= self.after_s else 1.0}

    def finished(self, t: float) -> bool:
        return False


@pytest.mark.parametrize("value", [math.nan, math.inf, 11.0])
def test_a_non_finite_or_absurd_command_at_run_time_is_a_fault_not_zero_amps(
    setup: tuple, value: float
) -> None:
    """Failure 1a at run time: never 'running' with 0 A; an e-stop COMMAND_INVALID, broadcast,
    and the drives disabled (braked), in the cycle the command appears."""
    sc, _ = setup
    with LockStep(
        sc.replace_joint(q_init_rad=1.0), _Broken(value), config=make_config((1,), limits=LIMITS)
    ) as sim:
        sim.run(0.3)
        trip = sim.loop.safety.latched
        drive = sim.emulator.joint(1).drive
        assert trip is not None and trip.reason is EStopReason.COMMAND_INVALID, trip
        assert sim.loop.last_mode is SetpointMode.DISABLE
        assert drive.state is DriveState.ESTOP and drive.brake
        assert sim.loop.estops_sent >= 1


# --- 4. start-up gating ----------------------------------------------------------------------
def test_no_joint_answering_is_a_fault_naming_the_joint_and_no_current_is_sent(
    setup: tuple,
) -> None:
    """Failure 4: with no drive on the bus the daemon ran its whole duration, never warning."""
    sc, model = setup
    cfg = make_config((1, 2), limits=LIMITS, startup_timeout_s=0.5)
    modes: list[int] = []
    with (
        LockStep(sc, CompensationController({1: model, 2: model}), nodes=(1, 2), config=cfg) as sim,
        can.Bus(interface="virtual", channel=sim.channel) as tap,
    ):
        sim.emulator_alive = False  # no drive powered
        sim.run(0.8)
        while (m := tap.recv(0)) is not None:
            if CODEC.by_id[m.arbitration_id].kind is FrameKind.SETPOINT:
                modes.append(int(CODEC.decode(m.arbitration_id, m.data).values["mode"]))
        trip = sim.loop.safety.latched
    assert trip is not None and trip.reason is EStopReason.STARTUP_TIMEOUT
    assert trip.cycle == 501  # the first cycle past 0.5 s at 1 kHz
    assert "joint 1 (no encoder and current feedback), 2 (no encoder" in trip.detail
    assert modes and set(modes) == {SetpointMode.DISABLE}


def test_run_with_no_drive_exits_4_after_the_startup_timeout(
    runtime_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["run", "--duration", "3"]) == 4
    out = capsys.readouterr().out
    assert "E-STOP STARTUP_TIMEOUT: joint 1 (no encoder and current feedback)" in out


# --- 2 and 5. e-stop reset semantics, the control socket ---------------------------------
@pytest.fixture
def runtime_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A private XDG_RUNTIME_DIR (other daemons on this machine use /tmp's), short enough for
    a UNIX socket's path (108 bytes)."""
    d = Path(tempfile.mkdtemp(prefix="fw-", dir="/tmp"))
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(d))
    yield d
    shutil.rmtree(d, ignore_errors=True)


def test_a_clear_frame_from_the_bus_never_releases_the_daemon(setup: tuple) -> None:
    """Failure 2 in lock-step: clear frames claiming the daemon's own source, a drive's and the
    operator tool's leave the latch closed and the drives disabled; the operator's clear
    (the control socket's) opens it and broadcasts the clear."""
    with _running(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as rogue:
        sim.loop.estop(EStopReason.POSITION_LIMIT, "test trip")
        sim.run(0.05)
        for source in (0, 1, 254):
            rogue.send(estop_message(clear=True, source=source))
            sim.run(0.05)
        assert sim.loop.safety.latched is not None and sim.loop.phase is Phase.ESTOP
        assert sim.loop.ignored_clears == 3
        assert sim.loop.last_mode is SetpointMode.DISABLE
        sent = sim.loop.estops_sent
        text = sim.loop.operator_clear()
        assert "was POSITION_LIMIT" in text and sim.loop.estops_sent == sent + 1
        sim.run(0.1)
        assert sim.loop.phase is Phase.RUNNING and sim.loop.safety.latched is None


def test_control_socket_validates_every_argument(setup: tuple, runtime_dir: Path) -> None:
    """Failure 6: `mode zfzg 5` was accepted with ξ = 5."""
    with _running(setup) as sim:
        ctl = ControlSocket(sim.loop, socket_path("virtual", "t"))
        try:
            for bad in (
                "mode zfzg 5",
                "mode lfzg 0",
                "mode lfzg 1",
                "mode lfzg nan",
                "mode lfzg -0.2",
                "mode lfzg x",
                "mode warp",
                "mode",
                "estop now",
                "clear all",
                "status x",
                "",
            ):
                assert ctl.handle(bad).startswith("error"), bad
            assert sim.loop.source.xi == 0.5  # type: ignore[attr-defined]
            assert ctl.handle("mode lfzg 0.3").startswith("ok mode lfzg xi=0.3")
            assert stat.S_IMODE(os.stat(ctl.path).st_mode) == 0o600
            assert stat.S_IMODE(os.stat(ctl.path.parent).st_mode) == 0o700
        finally:
            ctl.close()
        assert not ctl.path.exists()


@pytest.mark.parametrize("mode", [0o755, 0o750, 0o701])
def test_a_socket_directory_open_to_others_is_refused(
    setup: tuple, runtime_dir: Path, mode: int, capsys: pytest.CaptureFixture[str]
) -> None:
    """Failure 6: an existing socket directory was reused whatever its mode."""
    d = runtime_dir / "firmware-py"
    d.mkdir()
    d.chmod(mode)
    with pytest.raises(SocketDirError, match=f"mode {mode:04o}, must be 0700"):
        socket_path("virtual", "x")
    assert main(["run", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must be 0700" in err[0], err


def test_a_socket_directory_of_another_user_is_refused(runtime_dir: Path) -> None:
    if os.getuid() != 0:
        pytest.skip("creating a directory owned by another user needs root")
    d = runtime_dir / "firmware-py"
    d.mkdir(mode=0o700)
    os.chown(d, 65534, 65534)
    with pytest.raises(SocketDirError, match="owned by uid 65534"):
        socket_path("virtual", "x")


def _as_nobody() -> list[str] | None:
    """A command prefix that runs as user nobody, or None (with why) where there is none."""
    setpriv = shutil.which("setpriv")
    if os.getuid() != 0 or setpriv is None:
        return None
    return [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]


@pytest.fixture
def shared_runtime_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """An XDG_RUNTIME_DIR every user may traverse (0711), so that only our own directory's
    mode stands between another user and the socket."""
    d = Path(tempfile.mkdtemp(prefix="fwpy-run-", dir="/tmp"))
    d.chmod(0o711)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(d))
    yield d
    shutil.rmtree(d, ignore_errors=True)


CLIENT = (
    "import socket, sys\n"
    "s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)\n"
    "try:\n"
    "    s.sendto(b'clear', sys.argv[1])\n"
    "except PermissionError as e:\n"
    "    print('refused', e.errno); sys.exit(3)\n"
    "print('sent')\n"
)


def test_another_user_cannot_reach_the_control_socket(
    setup: tuple, shared_runtime_dir: Path
) -> None:
    """Run as nobody (setpriv), a client is refused by the 0700 directory and the 0600 socket;
    the control: the same client as nobody reaches an open socket in the same place, and as
    this user it reaches the daemon's (whose latch its clear then opens)."""
    setpriv = shutil.which("setpriv")
    if os.getuid() != 0 or setpriv is None:
        pytest.skip("acting as another user needs root and setpriv")
    nobody = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]
    py = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else sys.executable
    with _running(setup) as sim:
        ctl = ControlSocket(sim.loop, socket_path("virtual", "t"))
        opened = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        open_path = shared_runtime_dir / "open.sock"
        opened.bind(str(open_path))
        open_path.chmod(0o666)
        try:
            sim.loop.estop()
            other = subprocess.run(
                [*nobody, py, "-c", CLIENT, str(ctl.path)], capture_output=True, text=True
            )
            control = subprocess.run(
                [*nobody, py, "-c", CLIENT, str(open_path)], capture_output=True, text=True
            )
            mine = subprocess.run([py, "-c", CLIENT, str(ctl.path)], capture_output=True, text=True)
            ctl.poll()
        finally:
            ctl.close()
            opened.close()
        assert other.returncode == 3 and other.stdout.startswith("refused"), other
        assert control.returncode == 0, control  # nobody could reach a socket left open
        assert mine.returncode == 0, mine
        assert sim.loop.safety.latched is None  # this user's clear got through


def test_estop_on_a_private_virtual_bus_refuses_with_one_line(
    runtime_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Failure 5: `firmware-py estop` said 'e-stop asserted' on a bus nobody else hears."""
    for args in (["estop"], ["estop", "--clear"]):
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "nobody would hear" in err[0], err


# --- 3. bus faults ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("can_id", "data", "what"),
    [
        (0x040, bytes(8), "bus-off"),
        (0x004, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]), "error-passive (tx"),
        (0x004, bytes([0, 0x10, 0, 0, 0, 0, 0, 0]), "error-passive (rx"),
    ],
)
def test_bus_off_and_error_passive_are_latched_faults(
    setup: tuple, can_id: int, data: bytes, what: str
) -> None:
    """SocketCAN's error frames for bus-off and error-passive latch a BUS_FAULT with one line;
    the daemon keeps sending disable and e-stop frames; only the operator's clear resumes."""
    with _running(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as ctrl:
        ctrl.send(can.Message(arbitration_id=can_id, data=data, is_error_frame=True))
        sim.run(0.3)
        loop = sim.loop
        trip = loop.safety.latched
        assert trip is not None and trip.reason is EStopReason.BUS_FAULT and what in trip.detail
        assert loop.phase is Phase.ESTOP and loop.last_mode is SetpointMode.DISABLE
        assert sum("BUS FAULT" in m for m in loop.messages) == 1
        assert loop.estops_sent >= 3  # re-broadcast every 100 ms while latched
        loop.operator_clear()
        sim.run(0.1)
        assert loop.phase is Phase.RUNNING


def test_error_warning_frames_are_counted_not_faults(setup: tuple) -> None:
    """The negative control: an error-warning (data[1] 0x04/0x08) or a lost arbitration is
    counted, no fault."""
    with _running(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as ctrl:
        for can_id, b1 in ((0x004, 0x04), (0x004, 0x08), (0x002, 0)):
            ctrl.send(
                can.Message(
                    arbitration_id=can_id,
                    data=bytes([0, b1, 0, 0, 0, 0, 0, 0]),
                    is_error_frame=True,
                )
            )
        sim.run(0.05)
        assert sim.loop.safety.latched is None
        assert sim.loop.table.bad_frames["error_frame"] == 3


def test_a_bus_that_fails_is_a_latched_fault_not_a_crash(setup: tuple) -> None:
    """Failure 3 in process: the daemon's bus stops working (closed under it): every send and
    receive fails; the loop goes on cycling, latched, one line, trying every cycle."""
    with _running(setup) as sim:
        sim.bus_ctl.shutdown()
        errors = sim.loop.send_errors
        for _ in range(50):
            sim.loop.cycle(sim.t)
        loop = sim.loop
        sim.emulator_alive = False
    trip = loop.safety.latched
    assert trip is not None and trip.reason is EStopReason.BUS_FAULT
    assert sum("BUS FAULT" in m for m in loop.messages) == 1
    assert loop.bus_down and loop.send_errors - errors >= 50  # a disable setpoint every cycle


def _flood(bus: can.BusABC, fid: int, n: int, rng: np.random.Generator) -> None:
    """``n`` frames on ``fid``: random bytes (on a feedback ID they fail its CRC but one in
    256 times, a forged frame the plausibility checks judge: the test keeps them out)."""
    for _ in range(n):
        data = rng.bytes(8)
        while frame_crc(fid, data[:-1]) == data[-1]:
            data = rng.bytes(8)
        bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


@pytest.mark.parametrize("fid", [0x7F0, CODEC.frame_id(FrameKind.ENCODER, 1)])
def test_a_flood_beyond_the_bus_is_a_latched_bus_fault_not_a_stalled_cycle(
    setup: tuple, fid: int
) -> None:
    """A flood no CAN bus carries (``cangen -g 0`` on a foreign ID; a babbling node on the
    joint's own feedback ID) held the cycle in an unbounded drain, and nobody was told. Now
    each cycle drains at most its budget and sends its setpoints; the drain at its budget for
    stale_cycles + 1 cycles in a row is a BUS_FAULT in that cycle, one line, the drives
    e-stopped; an operator's clear while the flood lasts trips again before any current;
    every frame is counted, the cycles that left frames over are reported."""
    rng = np.random.default_rng(14)
    with _running(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as rogue:
        loop = sim.loop
        g = loop.drain_guard
        frames0, sent0, n0 = loop.table.frames, loop.sent, loop.cycle_index
        flooded = 0
        while loop.safety.latched is None and loop.cycle_index - n0 < 3 * g.window:
            _flood(rogue, fid, 2 * g.budget, rng)
            flooded += 2 * g.budget
            sim.step()
            assert loop.table.frames - frames0 == g.budget * (loop.cycle_index - n0)
        trip = loop.safety.latched
        assert trip is not None and trip.reason is EStopReason.BUS_FAULT, trip
        assert "receive overload" in trip.detail and trip.cycle == n0 + g.window
        assert loop.sent - sent0 >= loop.cycle_index - n0  # a setpoint every cycle
        assert sum("BUS FAULT" in m for m in loop.messages) == 1
        for _ in range(g.window):  # the flood goes on: the clear is tripped again at once
            _flood(rogue, fid, 2 * g.budget, rng)
            flooded += 2 * g.budget
            sim.step()
            if loop.cycle_index == n0 + g.window + 2:
                loop.operator_clear()
            assert loop.phase is Phase.ESTOP and loop.last_mode is SetpointMode.DISABLE
        drive = sim.emulator.joint(1).drive
        assert drive.state is DriveState.ESTOP and drive.brake
        assert sum("BUS FAULT" in m for m in loop.messages) == 2  # the episode after the clear
        assert f"receive drain: budget {g.budget} frames a cycle" in loop.report()
        assert g.over == loop.cycle_index - n0 and g.episodes == 1
        sim.run(0.05)  # the flood has stopped: the rest is drained and counted
        assert g.run == 0
        bad = loop.table.bad_frames
        assert (bad["unknown_id"] if fid == 0x7F0 else bad["crc"]) == flooded
        loop.operator_clear()
        sim.run(0.05)
        assert loop.phase is Phase.RUNNING


def test_a_bus_full_of_frames_or_a_backlog_is_no_overload(setup: tuple) -> None:
    """The negative control: as many foreign frames as a 1 Mbit/s bus carries (21 a cycle at
    1 kHz, the shortest frames) for 0.2 s, then a backlog of twice the budget at once (what a
    stall leaves): every frame counted, no trip, the drain always catches up."""
    rng = np.random.default_rng(15)
    with _running(setup) as sim, can.Bus(interface="virtual", channel=sim.channel) as rogue:
        loop = sim.loop
        for _ in range(200):
            _flood(rogue, 0x7F0, 21, rng)
            sim.step()
        _flood(rogue, 0x7F0, 2 * loop.drain_guard.budget, rng)
        sim.run(0.05)
        assert loop.safety.latched is None and loop.phase is Phase.RUNNING
        assert loop.table.bad_frames["unknown_id"] == 200 * 21 + 2 * loop.drain_guard.budget
        assert 0 < loop.drain_guard.worst < loop.drain_guard.window


@pytest.mark.parametrize("layout", ["separate", "packed"])
def test_the_drives_acceptance_filter_lets_in_every_id_they_act_on(layout: str) -> None:
    """The emulator process filters its socket to ``accepted_ids`` (a real drive's acceptance
    filter: a flood on another ID held it in its drain past its watchdog). Every 11-bit ID
    through ``handle``: exactly the IDs outside the filter are ignored, so it loses nothing."""
    rng = random.Random(3)
    with can.Bus(interface="virtual", channel="accept-" + layout) as bus:
        node = EmulatorNode(bus, load_scenario("teo_shoulder"), nodes=[1, 2, 3], layout=layout)
        ids = node.accepted_ids()
        ignored = []
        for fid in range(0x800):
            before = node.counters["ignored"]
            data = bytes(rng.randrange(256) for _ in range(8))
            node.handle(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            if node.counters["ignored"] > before:
                ignored.append(fid)
    assert set(ignored) == set(range(0x800)) - ids and len(ids) > 5


# --- 7 and 8. nothing lost, every bad input one line -------------------------------------
def _gravity_csv(path: Path, rows: int = 400) -> Path:
    """A small sample CSV of a joint whose current is gravity plus noise."""
    rng = np.random.default_rng(3)
    q = np.linspace(-1.0, 1.0, rows)
    i = 1.5 * np.sin(q) + 0.01 * rng.standard_normal(rows)
    lines = ["t,joint,q,qd,i"] + [
        f"{k * 0.001:.3f},1,{q[k]:.6f},0.1,{i[k]:.6f}" for k in range(rows)
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_write_failure_leaves_the_old_model_whole(tmp_path: Path) -> None:
    """Failure 8: with `ulimit -f 1`, `fit --out` truncated the model and its history."""
    data = _gravity_csv(tmp_path / "data.csv")
    out = tmp_path / "model.toml"
    assert main(["fit", str(data), "--terms", "gravity", "--out", str(out)]) == 0
    for k in range(6):  # a history long enough to exceed the limit below
        assert (
            main(["fit", str(data), "--terms", "gravity", "--out", str(out), "--note", f"v{k}"])
            == 0
        )
    before = out.read_bytes()
    limit = len(before) - 100  # the new file (one version more) cannot be written whole

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "firmware_py.cli.main",
            "fit",
            str(data),
            "--terms",
            "gravity",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        preexec_fn=small_files,
        timeout=300,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "left as it was" in err[0], err
    assert out.read_bytes() == before  # the old model and its history, byte for byte
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.csv", "model.toml"]
    assert len(ModelFile.load(out).history) == 7


def test_atomic_write_keeps_the_old_file_when_the_content_fails(tmp_path: Path) -> None:
    p = tmp_path / "x.json"
    write_atomic(p, "old\n")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("the producer failed")
    assert p.read_text() == "old\n" and [f.name for f in tmp_path.iterdir()] == ["x.json"]


@pytest.mark.parametrize("command", ["diagnose", "fit", "compare"])
@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("garbage.blf", b"LOGG" + bytes(range(256)) * 4),
        ("noise.blf", bytes(np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8))),
        ("empty.blf", b""),
        ("garbage.asc", b"date Mon Jan 1\nbase hex\n 0.1 1 123 Rx d 8 zz zz\n\x00\xff"),
        ("one_row.csv", b"t,joint,q,qd,i\n0.0,1,0.1,0.0,0.5\n"),
        ("header.csv", b"t,joint,q,qd,i\n"),
        ("binary.csv", bytes(range(256))),
    ],
)
def test_every_bad_data_file_is_one_line_naming_it_and_a_nonzero_exit(
    tmp_path: Path,
    command: str,
    name: str,
    content: bytes,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Failure 9: a garbage .blf gave a BLFParseError traceback; a 1-row CSV said "0 samples
    is too few" without the file's name."""
    p = tmp_path / name
    p.write_bytes(content)
    model = tmp_path / "m.toml"
    assert (
        main(
            [
                "fit",
                str(_gravity_csv(tmp_path / "ok.csv")),
                "--terms",
                "gravity",
                "--out",
                str(model),
            ]
        )
        == 0
    )
    capsys.readouterr()
    args = {
        "diagnose": ["diagnose", str(p), "--terms", "gravity"],
        "fit": ["fit", str(p), "--terms", "gravity", "--out", str(tmp_path / "new.toml")],
        "compare": ["compare", str(p), "--model", str(model)],
    }[command]
    rc = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0
    assert len(err) == 1 and str(p) in err[0], err
    assert not (tmp_path / "new.toml").exists()


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_record_holds_every_frame_of_a_30000_per_second_flood(
    setup: tuple, tmp_path: Path, suffix: str
) -> None:
    """`--record` under a 30,000 frames/s flood (30 a cycle at 1 kHz, one simulated second;
    the 60 s real-time figure is in `firmware-py bench --only safety`): the file holds every
    flood frame, checked against the sender's count, and every frame the loop saw or sent."""
    sc, model = setup
    path = tmp_path / f"flood{suffix}"
    sent = 0
    with (
        LockStep(
            sc.replace_joint(q_init_rad=1.0),
            CompensationController({1: model}, Mode.GRAVITY),
            config=make_config((1,), limits=LIMITS),
            record=path,
        ) as sim,
        can.Bus(interface="virtual", channel=sim.channel) as flood,
    ):
        for k in range(1000):
            for j in range(30):
                flood.send(
                    can.Message(arbitration_id=0x7F0, data=[k & 0xFF, j], is_extended_id=False)
                )
                sent += 1
            sim.step()
        loop = sim.loop
    frames = list(can.LogReader(str(path)))
    assert sum(1 for f in frames if f.arbitration_id == 0x7F0) == sent == 30_000
    assert len(frames) == loop.table.frames + loop.sent


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_raw_frames_are_recorded_with_their_flags_and_kernel_stamps(
    tmp_path: Path, suffix: str
) -> None:
    """The SocketCAN recording path hands the recorder raw frames (``can_id`` with its flag
    bits, the kernel's timestamp); the file must read back as python-can would have had them
    (the SocketCAN test over vcan is in tests/vcan/test_safety_vcan.py)."""
    path = tmp_path / f"raw{suffix}"
    rec = FrameRecorder(path, channel="vcan0")
    rec.add_raw(0x101, b"\x01\x02", 1000.25, False, rx=False)
    rec.add_raw(0x80000000 | 0x1ABCDE, b"\x07" * 8, 1000.5, False, rx=True)
    rec.add_raw(0x20000000 | 0x004, b"\x00" * 8, 1000.75, False, rx=True)
    rec.close()
    std, ext, err = list(can.LogReader(str(path)))
    assert (std.arbitration_id, std.is_extended_id, bytes(std.data)) == (0x101, False, b"\x01\x02")
    assert (ext.arbitration_id, ext.is_extended_id, bytes(ext.data)) == (
        0x1ABCDE,
        True,
        b"\x07" * 8,
    )
    assert err.is_error_frame
    t = [f.timestamp for f in (std, ext, err)]  # (BLF reads back relative to its start)
    assert [x - t[0] for x in t] == pytest.approx([0.0, 0.25, 0.5], abs=1e-3)


def test_the_recording_drain_takes_at_most_its_limit_a_cycle() -> None:
    """A flood faster than the drain held a recording daemon's cycle in its drain (no
    setpoints for the flood's length: 642 cycles in 27 s at 100 Hz in the vcan guest); the
    drain now stops at its limit and leaves the rest in the socket for the next cycle. A
    datagram socket pair stands in for the CAN socket (the same recvmsg, can_frame bytes)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    with a, b:
        for k in range(100):
            b.send((0x7F0).to_bytes(4, "little") + bytes([4, 0, 0, 0]) + k.to_bytes(8, "little"))
        path = RawCanPath(a)
        seen: list[tuple[int, bytes]] = []
        used: list[int] = []

        def keep(i: int, d: bytes, ts: float, fd: bool) -> None:
            seen.append((i, d))

        got = [path.drain_stamped(lambda i, d, c: used.append(c), keep, c, 40) for c in (1, 2, 3)]
    assert got == [40, 40, 20] and used == [1] * 40 + [2] * 40 + [3] * 20
    assert seen == [(0x7F0, k.to_bytes(4, "little")) for k in range(100)]


def test_the_socketcan_drain_takes_at_most_its_budget_a_cycle() -> None:
    """The non-recording SocketCAN drain (batches of 32 straight into can_frame buffers) was
    unbounded; it now stops at its budget, within a batch, and leaves the rest in the socket
    in order. A datagram socket pair stands in for the CAN socket, as above."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    with a, b:
        for k in range(100):
            b.send((0x7F0).to_bytes(4, "little") + bytes([8, 0, 0, 0]) + k.to_bytes(8, "little"))
        path = RawCanPath(a)
        used: list[tuple[int, int]] = []
        got = [
            path.drain(lambda i, d, c: used.append((c, int.from_bytes(d, "little"))), c, 40)
            for c in (1, 2, 3, 4)
        ]
    assert got == [40, 40, 20, 0] and path.frames_in == 100
    assert used == [(1 + k // 40, k) for k in range(100)]


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_a_killed_recorder_leaves_a_readable_file(
    tmp_path: Path, runtime_dir: Path, suffix: str
) -> None:
    path = tmp_path / f"killed{suffix}"
    d = subprocess.Popen(
        [sys.executable, "-m", "firmware_py.cli.main", "run", "--record", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert d.stdout is not None
    for line in d.stdout:  # the daemon is up and sending (disable setpoints: no drive)
        if line.startswith("running"):
            break
    while not path.exists() or path.stat().st_size < 40_000:
        assert d.poll() is None
        time.sleep(0.05)
    d.kill()
    d.wait(timeout=60)
    frames = list(can.LogReader(str(path)))
    assert len(frames) > 100 and {f.arbitration_id for f in frames} >= {0x101}


# --- 8. fuzz (the 10⁶ / 10⁴ counts: `firmware-py bench --only safety`) ---------------------
def test_random_frames_never_crash_the_daemon_or_the_drives_and_every_one_is_counted() -> None:
    daemon, drives = fuzz_frames(20_000, seed=9)
    assert daemon.crashes == 0 and drives.crashes == 0, daemon.examples + drives.examples
    assert daemon.outcomes["counted"] == drives.outcomes["counted"] == 20_000
    assert daemon.outcomes["crc"] > 0 and daemon.outcomes["used"] > 0  # both paths exercised


def test_random_csvs_models_and_configs_load_or_are_one_line_errors(tmp_path: Path) -> None:
    results = fuzz_loaders(300, tmp_path, seed=9)
    for name, r in results.items():
        assert r.crashes == 0, (name, r.examples)
        assert r.outcomes["refused"] > 0 and r.outcomes["loaded"] > 0, (name, r.outcomes)
        assert r.outcomes["refused"] + r.outcomes["loaded"] == r.inputs == 300


@pytest.mark.parametrize("tool", ["fw_dump", "fw_lint", "fw_busload"])
def test_a_garbage_dbc_is_one_line_and_a_nonzero_exit(tmp_path: Path, tool: str) -> None:
    bad = tmp_path / "bad.dbc"
    bad.write_bytes(bytes(np.random.default_rng(5).integers(0, 256, 3000, dtype=np.uint8)))
    args = {
        "fw_dump": ["--dbc", str(bad), "--file", str(bad.with_suffix(".log")), "--decode"],
        "fw_lint": [str(bad)],
        "fw_busload": ["--dbc", str(bad), "plan", "--joints", "1"],
    }[tool]
    bad.with_suffix(".log").write_text("")
    r = subprocess.run(
        [sys.executable, "-m", f"firmware_py.tools.{tool}", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = (r.stdout + r.stderr).strip().splitlines()
    assert r.returncode != 0 and len(lines) == 1 and str(bad) in lines[0], (r.returncode, lines)


def test_the_process_flood_refuses_bad_options_and_a_bus_outside_the_namespace(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """``python -m firmware_py.sim.record_flood``: a bad option is one line and status 2, and it
    never opens udp_multicast outside with-netns (one line, status 2)."""
    from firmware_py.sim import record_flood

    monkeypatch.delenv("WITH_NETNS", raising=False)
    assert record_flood.main(["--fps", "-5"]) == 2
    assert record_flood.main(["--seconds", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--fps" in err[0] and "with-netns" in err[1], err
