"""Two processes over real SocketCAN (inside ../shared/tools/with-vcan): the daemon
(`firmware-py run`) and the emulator are separate processes at 250 Hz; `firmware-py estop`
and `firmware-py mode` are a third. Reactions are counted on the reacting side's own clock:
the emulator's sub-steps for the watchdog and the e-stop, the daemon's cycles for feedback
loss. Wall-clock waits below only bound a hang; they are never the measurement."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from firmware_py.protocol import DriveState, EStopReason, FrameKind, default_codec

pytestmark = [pytest.mark.vcan, pytest.mark.usefixtures("vcan0")]

HERE = Path(__file__).resolve().parent
RATE = 100.0  # the guest's system calls are ~100x slower: stay at the low end of 100-250 Hz
# The guest is one host process sharing the host's CPUs with everything else running there;
# on a loaded host it stalls for 100 ms and more. The drives' watchdog and the daemon's stale
# limit are therefore set beyond such stalls; the reactions are still judged exactly, in the
# reacting side's own clock (the default 20 ms / 3 cycles are tested in lock-step in process).
WATCHDOG_MS = 1000.0  # 100 setpoint periods
STALE_CYCLES = 100  # for the tests that must not trip on a stall before their action
STALE_CYCLES_LOSS = 60  # the feedback-loss test: detection must come at exactly this + 1
STARTUP_TIMEOUT_S = 5.0  # the guest may stall for a second while the daemon starts
CHANNEL = "vcan0"
CODEC = default_codec()
HANG_S = 90.0  # generous: imports in the guest are slow; only a hang gets this far


_LIVE: list[Proc] = []  # every process a test started; the fixture kills what is left


@pytest.fixture(autouse=True)
def _no_leftovers() -> Iterator[None]:
    """A failed test must not leave a daemon or an emulator on vcan0 for the next one."""
    yield
    while _LIVE:
        p = _LIVE.pop()
        if p.p.poll() is None:
            p.p.kill()
            p.p.wait(timeout=HANG_S)


def _quiet_bus_or_fail() -> None:
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        stray = _drain(bus, 0.3)
    assert not stray, f"vcan0 is not quiet before the test: {stray[:3]}"


class Proc:
    """A subprocess whose stdout lines are collected by a thread."""

    def __init__(self, args: list[str]) -> None:
        self.p = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        _LIVE.append(self)
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, after: int = 0) -> re.Match[str]:
        rx = re.compile(pattern)
        end = time.monotonic() + HANG_S
        while time.monotonic() < end:
            for ln in self.lines[after:]:
                m = rx.search(ln)
                if m:
                    return m
            if self.p.poll() is not None and not self._t.is_alive():
                break
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r}; output:\n" + "\n".join(self.lines))

    def count(self, pattern: str) -> int:
        return sum(1 for ln in self.lines if re.search(pattern, ln))

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
        rc = self.p.wait(timeout=HANG_S)
        self._t.join(timeout=5)
        return rc


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "firmware_py.cli.main", *args]


def _config(tmp: Path, nodes: tuple[int, ...], stale_cycles: int = STALE_CYCLES) -> Path:
    # the teo_shoulder motor of emulator_proc.py: the back-EMF stuck-encoder check runs too
    motor = "gear_ratio = 160.0\nresistance_ohm = 0.6\nkb_Vs_rad = 0.0706"
    joints = "\n".join(f"[[joints]]\nnode = {n}\n{motor}" for n in nodes)
    model = Path(__file__).resolve().parents[2] / "firmware_py" / "configs"
    p = tmp / "robot.toml"
    p.write_text(
        f'interface = "socketcan"\nchannel = "{CHANNEL}"\nrate_hz = {RATE}\n'
        f'feedback_hz = {RATE}\nstatus_hz = 25.0\nstale_cycles = {stale_cycles}\nmode = "gravity"\n'
        f"startup_timeout_s = {STARTUP_TIMEOUT_S}\n"
        f'model = "{model / "six_joints_model.toml"}"\n'
        "[limits]\nvelocity = 3.0\ncurrent = 5.0\nslew_A_per_s = 200.0\n" + joints + "\n"
    )
    return p


def _emulator(tmp: Path, nodes: tuple[int, ...], q0: float = 1.0) -> tuple[Proc, Path]:
    out = tmp / "emulator.json"
    nodes_s = ",".join(str(n) for n in nodes)
    args = [sys.executable, str(HERE / "emulator_proc.py"), CHANNEL, nodes_s, str(RATE)]
    proc = Proc([*args, str(q0), str(out), str(WATCHDOG_MS)])
    proc.wait_for("^ready")
    return proc, out


def _daemon(cfg: Path) -> Proc:
    d = Proc(_cli("run", "--rt", "--config", str(cfg)))  # --rt: mlockall pre-faults memory
    d.wait_for("all joints fresh, running")
    return d


def _drain(bus: can.BusABC, seconds: float) -> list[can.Message]:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        m = bus.recv(0.05)
        if m is not None:
            out.append(m)
    return out


def _states(frames: list[can.Message]) -> dict[int, list[DriveState]]:
    st: dict[int, list[DriveState]] = {}
    for m in frames:
        lay = CODEC.by_id.get(m.arbitration_id)
        if lay is not None and lay.kind is FrameKind.STATUS:
            v = CODEC.decode(m.arbitration_id, m.data).values
            st.setdefault(lay.node, []).append(DriveState(int(v["state"])))
    return st


def test_sigkill_daemon_every_drive_times_out_within_watchdog_plus_2ms_and_brakes(
    tmp_path: Path,
) -> None:
    _quiet_bus_or_fail()
    nodes = (1, 2)
    emu, out = _emulator(tmp_path, nodes)
    daemon = _daemon(_config(tmp_path, nodes))
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        frames = _drain(bus, 1.0)
        states = _states(frames)
        assert all(states[n][-1] is DriveState.ENABLED for n in nodes), (
            states,
            len(frames),
            daemon.lines,
            emu.lines,
        )
        daemon.stop(signal.SIGKILL)
        after = _states(_drain(bus, WATCHDOG_MS / 1000.0 + 1.0))  # the timeout, then the brake
    emu.stop()
    rep = json.loads(out.read_text())
    per_ms = rep["substep_hz"] / 1000.0
    for j in rep["joints"]:
        timeouts = [s for s, name in j["events"] if name == "timeout"]
        assert len(timeouts) == 1, j["events"]
        waited = timeouts[0] - j["last_feed"]  # emulator sub-steps since the last setpoint
        assert j["watchdog_substeps"] <= waited <= j["watchdog_substeps"] + 2.0 * per_ms
        assert j["state"] == "TIMEOUT" and j["brake"]
        assert after[j["node"]][-1] is DriveState.TIMEOUT
        k = j["node"] - 1
        held = [q[k] for s, q in rep["samples"] if s > timeouts[0] + 30 * per_ms]
        assert len(held) > 20
        assert max(held) - min(held) < math.radians(0.01)  # the brake holds the raised link
        assert held[0] == pytest.approx(1.0, abs=math.radians(2.0))


def test_kill_emulator_daemon_faults_and_estops_within_stale_plus_one_cycles(
    tmp_path: Path,
) -> None:
    _quiet_bus_or_fail()
    emu, _ = _emulator(tmp_path, (1,))
    daemon = _daemon(_config(tmp_path, (1,), STALE_CYCLES_LOSS))
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        _drain(bus, 0.5)
        assert daemon.count("E-STOP") == 0, daemon.lines  # no trip before the kill
        before = len(daemon.lines)
        emu.stop(signal.SIGKILL)
        m = daemon.wait_for(
            r"cycle (\d+): E-STOP (\w+): joint 1: no encoder and current feedback"
            r" for (\d+) cycles \(limit (\d+)\)",
            after=before,
        )
        frames = _drain(bus, 0.5)
    rc = daemon.stop()
    assert m.group(2) == "FEEDBACK_LOSS"
    assert int(m.group(4)) == STALE_CYCLES_LOSS
    assert int(m.group(3)) == STALE_CYCLES_LOSS + 1  # in the daemon's own cycles
    estops = [
        CODEC.decode(f.arbitration_id, f.data).values for f in frames if f.arbitration_id == 0x001
    ]
    assert estops and estops[0]["reason"] == EStopReason.FEEDBACK_LOSS and estops[0]["source"] == 0
    assert rc == 4  # it ended with the e-stop still latched


def test_estop_tool_stops_every_drive_latched_until_clear(tmp_path: Path) -> None:
    _quiet_bus_or_fail()
    nodes = (1, 2)
    emu, out = _emulator(tmp_path, nodes)
    daemon = _daemon(_config(tmp_path, nodes))
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        _drain(bus, 0.3)
        r = subprocess.run(
            _cli("estop", "--interface", "socketcan", "--channel", CHANNEL), timeout=HANG_S
        )
        assert r.returncode == 0
        # the tool sends the frame and tells the daemon through its socket: whichever is first
        daemon.wait_for("e-stop heard from source 254|E-STOP OPERATOR: operator via control")
        trips = [ln for ln in daemon.lines if "E-STOP" in ln]
        assert all("E-STOP OPERATOR" in ln for ln in trips), trips  # no trip of its own
        during = _states(_drain(bus, 0.5))  # the socket also holds statuses from before
        for n in nodes:
            assert DriveState.ESTOP in during[n], during
            latched = during[n][during[n].index(DriveState.ESTOP) :]
            assert set(latched) == {DriveState.ESTOP}, during  # and it stayed there
        before_clear = len(daemon.lines)
        r = subprocess.run(
            _cli("estop", "--clear", "--interface", "socketcan", "--channel", CHANNEL),
            timeout=HANG_S,
        )
        assert r.returncode == 0
        daemon.wait_for("by the operator", after=before_clear)  # through its socket
        daemon.wait_for("all joints fresh, running", after=before_clear)
        time.sleep(0.3)
        resumed = _states(_drain(bus, 0.5))
    assert daemon.stop() == 0
    emu.stop()
    assert all(resumed[n][-1] is DriveState.ENABLED for n in nodes), resumed
    rep = json.loads(out.read_text())
    per_cycle = rep["substep_hz"] / RATE
    rx = rep["estop_rx"][0]
    for j in rep["joints"]:
        names = [n for _, n in j["events"]]
        (at,) = [s for s, n in j["events"] if n == "estop"]
        assert (at - rx) / per_cycle <= 2  # on the emulator's step clock
        assert names.index("estop") < names.index("estop_clear") < len(names)
        assert j["counters"]["refused"] > 0  # setpoints while latched were refused


def test_mode_switch_reaches_a_running_daemon(tmp_path: Path) -> None:
    _quiet_bus_or_fail()
    emu, _ = _emulator(tmp_path, (1,))
    daemon = _daemon(_config(tmp_path, (1,)))
    base = ["--interface", "socketcan", "--channel", CHANNEL]
    ok = subprocess.run(_cli("mode", "lfzg", "--xi", "0.4", *base), capture_output=True, text=True)
    bad = subprocess.run(_cli("mode", "lfzg", *base), capture_output=True, text=True)
    st = subprocess.run(_cli("mode", "status", *base), capture_output=True, text=True)
    daemon.wait_for("mode lfzg xi=0.4")
    assert daemon.stop() == 0
    emu.stop()
    assert ok.returncode == 0 and ok.stdout.startswith("ok mode lfzg"), ok.stdout + ok.stderr
    assert bad.returncode == 2 and "--xi" in bad.stderr
    assert st.returncode == 0 and "cycles" in st.stdout
