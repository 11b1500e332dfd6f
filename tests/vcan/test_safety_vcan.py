"""Issue 9 over real SocketCAN (inside ../shared/tools/with-vcan), daemon, emulator and tools
as separate processes: a clear frame from the bus never releases the daemon, the interface
going down is a latched bus fault that only the operator's clear ends, no drive answering is a
fault, and the control socket goes with the daemon. Loops at 100 Hz with the widened watchdog
and stale limits of test_two_process; wall-clock waits only bound a hang."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import can
import pytest
from test_two_process import (  # tests/vcan is on sys.path (pytest's prepend import mode)
    CHANNEL,
    CODEC,
    HANG_S,
    RATE,
    Proc,
    _cli,
    _config,
    _daemon,
    _emulator,
    _no_leftovers,  # noqa: F401 - the autouse fixture that kills what a test left
    _quiet_bus_or_fail,
)

from firmware_py.cli.estop import estop_message
from firmware_py.protocol import EStopReason, FrameKind, SetpointMode
from firmware_py.protocol.control_socket import request, socket_path
from firmware_py.sim import vcan_bench as vb

pytestmark = [pytest.mark.vcan, pytest.mark.usefixtures("vcan0")]
BASE = ["--interface", "socketcan", "--channel", CHANNEL]


_modes, _frames_after = vb.modes, vb.frames_after


def _can_utils_or_skip(tool: str) -> None:
    """CI installs can-utils; a developer's machine may not have it: a skip that says so."""
    if shutil.which(tool) is None:
        pytest.skip(f"can-utils' {tool} not found (apt-get install -y can-utils)")


def test_a_clear_frame_on_the_bus_never_releases_the_daemon(tmp_path: Path) -> None:
    """Failure 2: `cansend vcan0 001#02010000` (a clear claiming source 0) released the
    daemon's latch and 1.3 A flowed again."""
    _quiet_bus_or_fail()
    emu, _ = _emulator(tmp_path, (1,))
    daemon = _daemon(_config(tmp_path, (1,)))
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        r = subprocess.run(_cli("estop", *BASE), capture_output=True, text=True, timeout=HANG_S)
        assert r.returncode == 0, r.stderr
        daemon.wait_for("E-STOP OPERATOR|e-stop heard from source 254")
        t_clear = time.time()
        for source in (0, 1, 254):  # the daemon's own source, a drive's, the operator tool's
            bus.send(
                can.Message(arbitration_id=0x001, data=[2, 1, source, 0], is_extended_id=False)
            )
        daemon.wait_for("e-stop clear frame from source 0 ignored")
        # the 100 setpoints after the clear frames (stamped after them: the backlog of frames
        # from before the e-stop, however long, is not judged)
        frames = _frames_after(bus, t_clear, lambda fs: len(_modes(fs)) >= 100)
        modes = _modes(frames)
        assert len(modes) >= 100 and set(modes) == {SetpointMode.DISABLE}, modes
        before = len(daemon.lines)
        t_op = time.time()
        r = subprocess.run(
            _cli("estop", "--clear", *BASE), capture_output=True, text=True, timeout=HANG_S
        )
        assert r.returncode == 0 and "e-stop cleared" in r.stdout, r.stdout + r.stderr
        daemon.wait_for("by the operator", after=before)
        daemon.wait_for("all joints fresh, running", after=before)
        resumed = _modes(_frames_after(bus, t_op, lambda fs: SetpointMode.CURRENT in _modes(fs)))
    assert daemon.stop() == 0
    emu.stop()
    assert SetpointMode.CURRENT in resumed
    clears = [
        CODEC.decode(f.arbitration_id, f.data).values for f in frames if f.arbitration_id == 0x001
    ]
    assert all(c["action"] == 1 for c in clears)  # the daemon re-asserts, never clears


_ip = vb.ip_link


def test_interface_down_is_a_latched_bus_fault_until_the_operator_clears(tmp_path: Path) -> None:
    """Failure 3: after `ip link set vcan0 down` the daemon died with a traceback, exit 1, no
    ramp-down and a stale control socket; when the link came back nothing ran."""
    _quiet_bus_or_fail()
    emu, _ = _emulator(tmp_path, (1,))
    daemon = _daemon(_config(tmp_path, (1,)))
    down = _ip("down")
    if down.returncode != 0:
        pytest.skip(f"cannot set {CHANNEL} down here: {down.stderr.strip()}")
    try:
        daemon.wait_for(r"BUS FAULT: (send|receive) failed")
        time.sleep(0.5)  # down for 50 cycles: the daemon keeps trying
        assert daemon.p.poll() is None, daemon.lines
    finally:
        up = _ip("up")
    assert up.returncode == 0, up.stderr
    daemon.wait_for("the bus is back")
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        # 100 setpoints and an e-stop re-assert after the bus came back
        frames = _frames_after(
            bus, 0.0, lambda fs: len(_modes(fs)) >= 100 and any(f.arbitration_id == 1 for f in fs)
        )
        modes = _modes(frames)
        assert modes and set(modes) == {SetpointMode.DISABLE}, modes  # no current by itself
        estops = [
            CODEC.decode(f.arbitration_id, f.data).values for f in frames if f.arbitration_id == 1
        ]
        assert estops and all(e["reason"] == EStopReason.BUS_FAULT for e in estops)
        before = len(daemon.lines)
        t_op = time.time()
        r = subprocess.run(
            _cli("estop", "--clear", *BASE), capture_output=True, text=True, timeout=HANG_S
        )
        assert r.returncode == 0, r.stdout + r.stderr
        daemon.wait_for("all joints fresh, running", after=before)
        resumed = _modes(_frames_after(bus, t_op, lambda fs: SetpointMode.CURRENT in _modes(fs)))
    assert SetpointMode.CURRENT in resumed
    assert daemon.count("BUS FAULT") == 1  # one line for the episode
    assert daemon.stop() == 0
    emu.stop()
    assert not socket_path("socketcan", CHANNEL, create=False).exists()


def test_interface_down_at_exit_is_status_5_and_the_socket_is_removed(tmp_path: Path) -> None:
    _quiet_bus_or_fail()
    emu, _ = _emulator(tmp_path, (1,))
    daemon = _daemon(_config(tmp_path, (1,)))
    down = _ip("down")
    if down.returncode != 0:
        pytest.skip(f"cannot set {CHANNEL} down here: {down.stderr.strip()}")
    try:
        daemon.wait_for("BUS FAULT")
        rc = daemon.stop()
    finally:
        _ip("up")
    emu.stop()
    assert rc == 5, daemon.lines
    assert not any("Traceback" in ln for ln in daemon.lines), daemon.lines
    assert not socket_path("socketcan", CHANNEL, create=False).exists()


def test_no_drive_answering_is_a_fault_naming_the_joint(tmp_path: Path) -> None:
    """Failure 4, as a user runs it: `firmware-py run` with no drive on the bus."""
    _quiet_bus_or_fail()
    d = Proc(_cli("run", "--config", str(_config(tmp_path, (1, 2))), "--duration", "30"))
    d.wait_for(r"E-STOP STARTUP_TIMEOUT: joint 1 \(no encoder and current feedback\), 2 ")
    assert d.stop() == 4
    assert not socket_path("socketcan", CHANNEL, create=False).exists()


def test_sigkill_leaves_a_socket_the_next_daemon_replaces(tmp_path: Path) -> None:
    _quiet_bus_or_fail()
    emu, _ = _emulator(tmp_path, (1,))
    cfg = _config(tmp_path, (1,))
    first = _daemon(cfg)
    first.stop(signal.SIGKILL)
    path = socket_path("socketcan", CHANNEL, create=False)
    assert path.exists()  # SIGKILL cannot be handled
    time.sleep(1.5)  # the drive's watchdog (1 s here) times out; the next daemon clears it
    second = _daemon(cfg)
    r = subprocess.run(_cli("mode", "status", *BASE), capture_output=True, text=True)
    assert r.returncode == 0 and "cycles" in r.stdout, r.stdout + r.stderr
    assert second.stop() == 0
    emu.stop()
    assert not path.exists()


RUNS = 2  # the e-stop latches again after the operator's clear; ≥ 20 runs: the vcan bench


def test_estop_reaction_over_vcan_repeated(tmp_path: Path) -> None:
    """The e-stop path over SocketCAN, RUNS times against one daemon and one emulator: the
    operator's frame (from this process) latches every drive within 2 cycles on the
    emulator's step clock; each time the operator's clear through the daemon's socket
    resumes. The median and worst over ≥ 20 runs come from ``firmware_py.sim.vcan_bench``
    (``firmware-py bench --only safety_vcan``)."""
    _quiet_bus_or_fail()
    nodes = (1, 2)
    emu, out = _emulator(tmp_path, nodes)
    daemon = _daemon(_config(tmp_path, nodes))
    path = socket_path("socketcan", CHANNEL, create=False)
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(RUNS):
            before = len(daemon.lines)
            bus.send(estop_message())
            daemon.wait_for("e-stop heard from source 254", after=before)
            reply = request(path, "clear", timeout=HANG_S)
            assert reply.startswith("ok e-stop cleared"), reply
            daemon.wait_for("all joints fresh, running", after=before)
    assert daemon.stop() == 0
    emu.stop()
    rep = json.loads(out.read_text())
    per_cycle = rep["substep_hz"] / RATE
    rx = rep["estop_rx"]
    assert len(rx) >= RUNS
    for j in rep["joints"]:
        at = [s for s, n in j["events"] if n == "estop"]
        assert len(at) == RUNS, j["events"]
        for a in at:  # the frame that latched it: the last one received at or before
            assert (a - max(s for s in rx if s <= a)) / per_cycle <= 2


def test_a_stuck_encoder_at_low_speed_trips_over_socketcan(tmp_path: Path) -> None:
    """The back-EMF check with daemon and emulator as separate processes: SIGUSR1 makes the
    emulator's encoder stick while a hand drags the joint at 0.4 rad/s peak (below the bridge's
    saturation: the current check alone is blind there); the daemon trips ENCODER_STUCK naming
    the joint from the Bridge frames' back-EMF, and the drive latches in e-stop, braked. The
    other two-process tests run the same check with healthy encoders (no false alarm)."""
    _quiet_bus_or_fail()
    emu, out = _emulator(tmp_path, (1,))
    daemon = _daemon(_config(tmp_path, (1,)))
    emu.p.send_signal(signal.SIGUSR1)
    daemon.wait_for(r"E-STOP ENCODER_STUCK: joint 1: .*back-EMF")
    assert daemon.stop() == 4, daemon.lines  # ended with the e-stop latched
    emu.stop()
    rep = json.loads(out.read_text())
    (j,) = rep["joints"]
    assert j["state"] == "ESTOP" and j["brake"], j


def test_record_over_socketcan_holds_a_burst_and_says_what_the_kernel_dropped(
    tmp_path: Path,
) -> None:
    """`--record` on SocketCAN: the recording daemon drains python-can's socket raw (kernel
    timestamps, one recvmsg a frame), with a receive buffer for seconds of a flood and the
    kernel's drop count (SO_MEMINFO) in its report. A 5,000-frame burst from cangen (as fast
    as it sends) overflowed the default buffer and was lost without a word; now every frame
    is in the file, the setpoints the daemon sent too, and the report says 0 drops."""
    _can_utils_or_skip("cangen")
    _quiet_bus_or_fail()
    emu, _ = _emulator(tmp_path, (1,))
    rec = tmp_path / "burst.blf"
    daemon = _daemon(_config(tmp_path, (1,)), "--record", str(rec))
    t0 = time.time()
    n = 5000
    r = subprocess.run(
        ["cangen", CHANNEL, "-I", "7F0", "-L", "4", "-D", "i", "-g", "0", "-n", str(n), "-p", "10"],
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert r.returncode == 0, r.stderr
    time.sleep(0.5)
    rc = daemon.stop()
    assert rc == 0, [ln for ln in daemon.lines if "E-STOP" in ln or "FAULT" in ln]  # what latched
    emu.stop()
    (drops,) = [
        int(m.group(1))
        for ln in daemon.lines
        if (m := re.search(r"recording socket: receive buffer \d+ bytes, kernel drops (\d+)", ln))
    ]
    frames = list(can.LogReader(str(rec)))
    numbers = {int.from_bytes(f.data, "little") for f in frames if f.arbitration_id == 0x7F0}
    assert drops == 0 and numbers == set(range(n)), (drops, len(numbers))
    setpoint = CODEC.frame_id(FrameKind.SETPOINT, 1)
    assert any(f.arbitration_id == setpoint and not f.is_rx for f in frames)  # what it sent
    stamps = [f.timestamp for f in frames if f.arbitration_id == 0x7F0]
    assert t0 <= min(stamps) and max(stamps) <= time.time()  # the kernel's receive stamps


def test_a_flood_beyond_the_bus_is_a_bus_fault_with_one_line_and_status_5(tmp_path: Path) -> None:
    """`cangen -g 0` on a foreign ID held the daemon's cycle in an unbounded drain and nobody
    was told. Over SocketCAN, as separate processes (``vcan_bench.flood_overload``, one run):
    the drain stops at its budget each cycle; at it for stale_cycles + 1 cycles in a row is a
    BUS_FAULT, one stderr line, the e-stop frame on the bus, exit 5, the socket removed and
    the counts in the exit report."""
    _can_utils_or_skip("cangen")
    _quiet_bus_or_fail()
    f = vb.flood_overload(tmp_path, 1)
    assert f["flood_cycles_at_budget_at_the_trip"]["worst"] == f["flood_window_cycles"], f
    assert f["flood_budget_frames_per_cycle"] == 40, f  # 1.5 × 125 kbit/s / 47 bits / 100 Hz
    assert f["flood_one_line"] == f["flood_exit_5"] == f["flood_counts_reported"] == 1, f
    assert f["flood_socket_removed"] == 1, f
