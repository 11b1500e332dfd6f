"""Two processes over real SocketCAN (inside ../shared/tools/with-vcan): the daemon
(`firmware-py run`) and the emulator are separate processes at 100 Hz; `firmware-py estop`
and `firmware-py mode` are a third. Reactions are counted on the reacting side's own clock:
the emulator's sub-steps for the watchdog and the e-stop, the daemon's cycles for feedback
loss. Wall-clock waits below only bound a hang; they are never the measurement."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from firmware_py.protocol import DriveState, EStopReason
from firmware_py.sim import vcan_bench as vb

pytestmark = [pytest.mark.vcan, pytest.mark.usefixtures("vcan0")]

# the processes, configs and frame helpers are the vcan bench's (firmware_py.sim.vcan_bench),
# which repeats these hazards ≥ 20 times for SAFETY.md's figures; the tests run each once
CHANNEL, CODEC, HANG_S, RATE = vb.CHANNEL, vb.CODEC, vb.HANG_S, vb.RATE
WATCHDOG_MS, STALE_CYCLES_LOSS = vb.WATCHDOG_MS, vb.STALE_CYCLES_LOSS
Proc = vb.Proc
_cli, _config, _emulator, _daemon = vb.cli, vb.config, vb.start_emulator, vb.start_daemon
_drain, _states, _quiet_bus_or_fail = vb.drain, vb.states, vb.quiet_bus_or_fail


@pytest.fixture(autouse=True)
def _no_leftovers() -> Iterator[None]:
    """A failed test must not leave a daemon or an emulator on vcan0 for the next one."""
    yield
    vb.kill_leftovers()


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


class _HeldFor:
    """``enough`` for ``vb.frames_after``: every node's drive has reported ESTOP and the bus
    has been read ``hold_s`` past the last of them (by the frames' stamps: a wall-clock drain
    spent its time on the socket's backlog at load and saw only the statuses from before)."""

    def __init__(self, nodes: tuple[int, ...], hold_s: float) -> None:
        self.nodes, self.hold_s = nodes, hold_s
        self.first: dict[int, float] = {}
        self.k = 0

    def __call__(self, fs: list[can.Message]) -> bool:
        for m in fs[self.k :]:
            for n, st in _states([m]).items():
                if st[0] is DriveState.ESTOP and n in self.nodes:
                    self.first.setdefault(n, m.timestamp)
        self.k = len(fs)
        return len(self.first) == len(self.nodes) and (
            fs[-1].timestamp >= max(self.first.values()) + self.hold_s
        )


def test_estop_tool_stops_every_drive_latched_until_clear(tmp_path: Path) -> None:
    _quiet_bus_or_fail()
    nodes = (1, 2)
    emu, out = _emulator(tmp_path, nodes)
    daemon = _daemon(_config(tmp_path, nodes))
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        t_e = time.time()
        r = subprocess.run(
            _cli("estop", "--interface", "socketcan", "--channel", CHANNEL), timeout=HANG_S
        )
        assert r.returncode == 0
        # the tool sends the frame and tells the daemon through its socket: whichever is first
        daemon.wait_for("e-stop heard from source 254|E-STOP OPERATOR: operator via control")
        trips = [ln for ln in daemon.lines if "E-STOP" in ln]
        assert all("E-STOP OPERATOR" in ln for ln in trips), trips  # no trip of its own
        during = _states(vb.frames_after(bus, t_e, _HeldFor(nodes, 0.5)))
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
        # the statuses from 0.3 s after it runs, by stamp: 0.5 s of them, and at least one of
        # every drive (a stall of the guest can leave a window without one)
        t_r = time.time() + 0.3
        resumed = _states(
            vb.frames_after(
                bus,
                t_r,
                lambda fs: (
                    bool(fs) and fs[-1].timestamp >= t_r + 0.5 and set(nodes) <= set(_states(fs))
                ),
            )
        )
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
