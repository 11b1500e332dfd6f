"""Scenario files, the effect switches, the hand script, the import rule and real-time mode."""

from __future__ import annotations

import ast
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import firmware_py.emulator as emulator
from firmware_py.emulator import (
    EmulatorNode,
    HandScript,
    Push,
    Rig,
    SpringDrag,
    load_scenario,
    scenario_names,
)
from firmware_py.protocol import DriveState

PACKAGE = Path(emulator.__file__).resolve().parent


def test_the_emulator_imports_only_the_protocol_from_the_project() -> None:
    offenders = []
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) >= 6
    for path in files:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for n in names:
                if n.startswith("firmware_py") and not n.startswith(
                    ("firmware_py.protocol", "firmware_py.emulator")
                ):
                    offenders.append(f"{path.name}: {n}")
    assert offenders == []


def test_shipped_scenarios_load_and_teo_matches_seed_001() -> None:
    assert scenario_names() == ["basic", "jitri_link", "teo_shoulder"]
    t = load_scenario("teo_shoulder").truth()
    assert (t["mass"], t["lever"], t["kt"], t["ratio"]) == (4.446, 0.41, 0.0706, 160.0)
    assert t["effects"] == ["coulomb", "gravity", "viscous"]
    # eq. 20 of seed 001 read as motor current: 0.49 A / 0.586 A, 0.009 / 0.005 A per °/s
    assert t["coulomb_pos_A"] == pytest.approx(0.49, abs=1e-3)
    assert t["coulomb_neg_A"] == pytest.approx(0.586, abs=1e-3)
    assert t["viscous_pos_A_per_rad_s"] * math.pi / 180 == pytest.approx(0.009, rel=1e-3)
    assert t["viscous_neg_A_per_rad_s"] * math.pi / 180 == pytest.approx(0.005, rel=1e-3)
    assert t["gravity_current_A"] == pytest.approx(4.446 * 9.81 * 0.41 / (0.0706 * 160))


def test_effect_switches_and_clear_errors() -> None:
    sc = load_scenario("teo_shoulder")
    on = sc.with_effects(stribeck={"fs_Nm": 8.0, "vs_rad_s": 0.05})
    assert on.enabled("stribeck") and on.truth()["stribeck.fs_Nm"] == 8.0
    assert not sc.enabled("stribeck")  # scenarios are values: the original is unchanged
    off = on.without_effects("viscous")
    assert not off.enabled("viscous") and off.truth()["viscous_pos_Nms"] == 0.0
    again = off.with_effects(viscous=True)  # back on with its own parameters
    assert again.truth()["viscous_pos_Nms"] == sc.truth()["viscous_pos_Nms"]
    with pytest.raises(ValueError, match="unknown effect"):
        sc.with_effects(backlash=True)
    with pytest.raises(ValueError, match="unknown parameter"):
        sc.with_effects(stribeck={"fs": 8.0})
    moved = sc.replace_joint(payload_kg=1.0, payload_lever_m=0.82)
    assert moved.truth()["mgl"] == pytest.approx((4.446 * 0.41 + 0.82) * 9.81)
    with pytest.raises(FileNotFoundError, match="shipped"):
        load_scenario("nope")


def test_toml_hand_script_drags_then_releases(tmp_path: Path) -> None:
    text = (PACKAGE / "scenarios" / "basic.toml").read_text()
    text += """
[[hand]]
type = "spring_drag"
t0 = 0.1
t1 = 1.1
q_from = 0.0
q_to = 1.5707963
stiffness_Nm_rad = 400.0
damping_Nms_rad = 20.0
release_t = 1.5
"""
    path = tmp_path / "dragged.toml"
    path.write_text(text)
    sc = load_scenario(path)
    assert isinstance(sc.hand, HandScript)
    with Rig(sc) as rig:
        j = rig.node.joints[0]
        rig.run(1.45, current=0.0)
        assert j.q == pytest.approx(math.pi / 2, abs=0.15)  # held against gravity by the hand
        assert j.hand_torque > 0.5 * sc.truth()["mgl"]
        rig.run(0.5, current=0.0)
        assert j.hand_torque == 0.0
        assert j.q < 1.0  # released in 'off' (0 A): it falls
        assert j.hand_peak >= sc.truth()["mgl"] * 0.9


def test_minimum_jerk_anchor_and_push() -> None:
    d = SpringDrag(1.0, 3.0, 0.0, 2.0, 100.0, 10.0)
    assert d.anchor(0.5) == (0.0, 0.0) and d.anchor(4.0) == (2.0, 0.0)
    q, v = d.anchor(2.0)
    assert q == pytest.approx(1.0) and v == pytest.approx(2.0 * 1.875 / 2.0)
    p = Push(0.5, 0.1, 3.0)
    assert [p.torque(t, 0, 0) for t in (0.4, 0.5, 0.59, 0.6)] == [0.0, 3.0, 3.0, 0.0]
    free = load_scenario("basic").only_effects().replace_drive(brake_when_disabled=False)
    with Rig(free) as rig:
        rig.node.set_hand(1, HandScript([Push(0.0, 0.2, 5.0)]))
        rig.run(0.5, current=0.0, mode=0)  # bridge off: nothing but the hand acts
        j = rig.node.joints[0]
        # a free joint: the push's impulse is the momentum it leaves
        assert j.qd * rig.node.scenario.truth()["inertia"] == pytest.approx(1.0, rel=0.01)


def test_realtime_mode_follows_the_wall_clock_and_its_watchdog_is_exact() -> None:
    """In real time the watchdog still fires on the emulator's own step clock. No wall-clock
    threshold (shared machines): the test waits, with a generous bound, for what must happen,
    and checks the exact part on the emulator's clock."""
    import can

    sc = load_scenario("teo_shoulder")
    ch = f"rt-{os.getpid()}"
    emu_bus = can.Bus(interface="virtual", channel=ch)
    ctl = can.Bus(interface="virtual", channel=ch)
    node = EmulatorNode(emu_bus, sc, nodes=[1, 2], trace=True)
    stop = threading.Event()
    th = threading.Thread(target=node.run_realtime, args=(stop,), daemon=True)
    th.start()
    got = 0
    try:
        from firmware_py.protocol import default_codec

        codec = default_codec()
        for k in range(100):
            for n in (1, 2):
                ctl.send(codec.setpoint(n, 0.0, 1, k))
            time.sleep(0.002)
            while ctl.recv(timeout=0) is not None:
                got += 1
        deadline = time.monotonic() + 30.0  # liveness bound only: normally 20 ms of sim time
        while time.monotonic() < deadline and not all(
            j.drive.state is DriveState.TIMEOUT for j in node.joints
        ):
            time.sleep(0.01)
    finally:
        stop.set()
        th.join(5)
        emu_bus.shutdown()
        ctl.shutdown()
    assert not th.is_alive()
    assert got > 0  # feedback flowed while the controller was talking
    assert node.time > 0.0
    # the latency trace paired setpoints with the feedback that went out before them
    assert 0 < len(node.latencies_s) <= 200 and min(node.latencies_s) >= 0.0
    for j in node.joints:
        assert j.drive.state is DriveState.TIMEOUT
        (fired,) = j.event_substeps("timeout")
        assert fired - j.drive.last_feed == round(0.02 * node.substep_hz)


@pytest.mark.slow
def test_cli_runs_and_exits_cleanly_on_sigterm() -> None:
    cmd = [sys.executable, "-m", "firmware_py.cli.main", "emulate", "--joints", "2", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = ""
    while "emulating" not in line:
        line = proc.stderr.readline()
        assert line, "the emulator exited before it started"
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert [j["node"] for j in summary["joints"]] == [1, 2]
    assert summary["sim_time_s"] > 0.2
    assert summary["bus"]["sent"] > 100


def test_cli_rejects_bad_effects_with_a_one_line_error() -> None:
    cmd = [sys.executable, "-m", "firmware_py.cli.main", "emulate", "--effect", "viscous=maybe"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "NAME=on" in r.stderr and len(r.stderr.strip().splitlines()) == 1
