"""SAFETY.md's reactions over real SocketCAN, each hazard repeated (``--runs``, ≥ 20 for the
table) with the daemon, the emulator and the tools as separate processes; run it inside the
vcan guest (``with-vcan``), ``firmware-py bench --only safety_vcan`` does.

Every reaction is judged on kernel timestamps: the SocketCAN receive stamps of a listening
socket in this process (the guest's wall clock; an action's own time is ``time.time()`` taken
just before it), or on the reacting side's own clock (the emulator's sub-steps, the daemon's
cycles). Loops run at 100 Hz with the drive watchdog at 1 s and a stale limit of 60–100 cycles:
the one-CPU guest stalls for hundreds of ms on a loaded host. The vcan tests
(``tests/vcan/``) use the same processes and helpers, one run per hazard.

    with-vcan python -m firmware_py.sim.vcan_bench --runs 20
    with-vcan python -m firmware_py.sim.vcan_bench --runs 3 --only bus_clear,stuck_encoder
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from firmware_py.protocol import DriveState, EStopReason, FrameKind, SetpointMode, default_codec

RATE = 100.0  # the guest's system calls are ~100x slower: stay at the low end of 100-250 Hz
# The guest is one host process sharing the host's CPUs with everything else running there;
# on a loaded host it stalls for 100 ms and more. The drives' watchdog and the daemon's stale
# limit are therefore set beyond such stalls; the reactions are still judged exactly, in the
# reacting side's own clock (the default 20 ms / 3 cycles are tested in lock-step in process).
WATCHDOG_MS = 1000.0  # 100 setpoint periods
STALE_CYCLES = 100  # for the runs that must not trip on a stall before their action
STALE_CYCLES_LOSS = 60  # the feedback-loss runs: detection must come at exactly this + 1
STARTUP_TIMEOUT_S = 5.0  # the guest may stall for a second while the daemon starts
CHANNEL = "vcan0"
CODEC = default_codec()
HANG_S = 90.0  # generous: imports in the guest are slow; only a hang gets this far
ESTOP_ID = CODEC.frame_id(FrameKind.ESTOP)

LIVE: list[Proc] = []  # every process started here; the tests' fixture kills what is left


class Proc:
    """A subprocess whose stdout lines are collected by a thread."""

    def __init__(self, args: list[str]) -> None:
        self.p = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        LIVE.append(self)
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

    def count(self, pattern: str, after: int = 0) -> int:
        return sum(1 for ln in self.lines[after:] if re.search(pattern, ln))

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
        rc = self.p.wait(timeout=HANG_S)
        self._t.join(timeout=5)
        return rc


def kill_leftovers() -> None:
    """Kill every process started here that still runs (a failed run must not leave a daemon
    or an emulator on vcan0 for the next one)."""
    while LIVE:
        p = LIVE.pop()
        if p.p.poll() is None:
            p.p.kill()
            p.p.wait(timeout=HANG_S)


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "firmware_py.cli.main", *args]


def config(
    tmp: Path,
    nodes: tuple[int, ...],
    stale_cycles: int = STALE_CYCLES,
    startup_timeout_s: float = STARTUP_TIMEOUT_S,
) -> Path:
    """The daemon's robot config on vcan0 at RATE, gravity mode, with the emulator's motor
    data (the teo_shoulder motor: the back-EMF stuck-encoder check runs too)."""
    motor = "gear_ratio = 160.0\nresistance_ohm = 0.6\nkb_Vs_rad = 0.0706"
    joints = "\n".join(f"[[joints]]\nnode = {n}\n{motor}" for n in nodes)
    model = Path(__file__).resolve().parents[1] / "configs"
    p = tmp / "robot.toml"
    p.write_text(
        f'interface = "socketcan"\nchannel = "{CHANNEL}"\nrate_hz = {RATE}\n'
        f"feedback_hz = {RATE}\nstatus_hz = 25.0\nstale_cycles = {stale_cycles}\n"
        f'mode = "gravity"\nstartup_timeout_s = {startup_timeout_s}\n'
        f'model = "{model / "six_joints_model.toml"}"\n'
        "[limits]\nvelocity = 3.0\ncurrent = 5.0\nslew_A_per_s = 200.0\n" + joints + "\n"
    )
    return p


def start_emulator(tmp: Path, nodes: tuple[int, ...], q0: float = 1.0) -> tuple[Proc, Path]:
    """``firmware_py.sim.emulator_proc`` on vcan0; its JSON report goes to the path returned."""
    out = tmp / "emulator.json"
    nodes_s = ",".join(str(n) for n in nodes)
    args = [sys.executable, "-m", "firmware_py.sim.emulator_proc", CHANNEL, nodes_s, str(RATE)]
    proc = Proc([*args, str(q0), str(out), str(WATCHDOG_MS)])
    proc.wait_for("^ready")
    return proc, out


def start_daemon(cfg: Path, *extra: str) -> Proc:
    d = Proc(cli("run", "--rt", "--config", str(cfg), *extra))  # --rt: mlockall pre-faults
    d.wait_for("all joints fresh, running")
    return d


def drain(bus: can.BusABC, seconds: float) -> list[can.Message]:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        m = bus.recv(0.05)
        if m is not None:
            out.append(m)
    return out


def frames_after(
    bus: can.BusABC,
    t0: float,
    enough: Callable[[list[can.Message]], bool],
    hang_s: float = HANG_S,
) -> list[can.Message]:
    """The frames the kernel stamped at or after ``t0`` (SocketCAN receive time, the guest's
    wall clock), read until ``enough`` says so: whatever the socket queued before is skipped
    however long its backlog is. A receive error (the interface went down under the socket)
    is passed over. ``hang_s`` only bounds a hang."""
    out: list[can.Message] = []
    end = time.monotonic() + hang_s
    while time.monotonic() < end and not enough(out):
        try:
            m = bus.recv(0.05)
        except can.CanError:
            continue
        if m is not None and m.timestamp >= t0:
            out.append(m)
    return out


def quiet_bus_or_fail() -> None:
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        stray = drain(bus, 0.3)
    assert not stray, f"vcan0 is not quiet: {stray[:3]}"


def setpoints(frames: list[can.Message]) -> list[tuple[float, int, int]]:
    """(kernel stamp, node, mode) of every setpoint frame."""
    out = []
    for m in frames:
        lay = CODEC.by_id.get(m.arbitration_id)
        if lay is not None and lay.kind is FrameKind.SETPOINT:
            out.append(
                (m.timestamp, lay.node, int(CODEC.decode(m.arbitration_id, m.data).values["mode"]))
            )
    return out


def modes(frames: list[can.Message]) -> list[int]:
    return [mode for _, _, mode in setpoints(frames)]


def states(frames: list[can.Message]) -> dict[int, list[DriveState]]:
    st: dict[int, list[DriveState]] = {}
    for m in frames:
        lay = CODEC.by_id.get(m.arbitration_id)
        if lay is not None and lay.kind is FrameKind.STATUS:
            v = CODEC.decode(m.arbitration_id, m.data).values
            st.setdefault(lay.node, []).append(DriveState(int(v["state"])))
    return st


def estops(frames: list[can.Message]) -> list[tuple[float, dict[str, float]]]:
    """(kernel stamp, decoded values) of every EStop frame."""
    return [
        (m.timestamp, dict(CODEC.decode(m.arbitration_id, m.data).values))
        for m in frames
        if m.arbitration_id == ESTOP_ID
    ]


def stats(xs: list[float]) -> dict[str, float]:
    if not xs:
        return {"runs": 0, "median": math.nan, "worst": math.nan}
    return {"runs": len(xs), "median": statistics.median(xs), "worst": max(xs)}


def ip_link(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", "link", "set", CHANNEL, *args], capture_output=True, text=True)


def _clear_frame(source: int) -> can.Message:
    return can.Message(arbitration_id=ESTOP_ID, data=[2, 1, source, 0], is_extended_id=False)


def operator_clear(path: Path, daemon: Proc, after: int) -> None:
    """The operator's deliberate reset through the daemon's control socket; returns once the
    daemon runs again (its line after ``after``)."""
    _request_clear(path)
    daemon.wait_for("all joints fresh, running", after=after)


def clear_to_current_ms(bus: can.BusABC, path: Path, daemon: Proc, after: int) -> float:
    """``operator_clear``, timed: ms from the request to the first current setpoint on the bus."""
    t_op = time.time()
    _request_clear(path)
    fs = frames_after(bus, t_op, lambda fs: SetpointMode.CURRENT in modes(fs))
    ms = _ms(next(t for t, _, m in setpoints(fs) if m == SetpointMode.CURRENT) - t_op)
    daemon.wait_for("all joints fresh, running", after=after)
    return ms


def _request_clear(path: Path) -> None:
    from firmware_py.protocol.control_socket import request

    reply = request(path, "clear", timeout=HANG_S)
    assert reply.startswith("ok e-stop cleared"), reply


def _ms(s: float) -> float:
    return s * 1e3


# --- the hazards ----------------------------------------------------------------------------
def bus_clear(tmp: Path, runs: int) -> dict[str, Any]:
    """An e-stop from the bus, then EStop clear frames claiming sources 0, 1 and 254: the
    daemon must keep sending disable (100 setpoints judged, stamped after the clear frames);
    then the operator's clear through the socket resumes current."""
    from firmware_py.cli.estop import estop_message
    from firmware_py.protocol.control_socket import socket_path

    emu, _ = start_emulator(tmp, (1,))
    daemon = start_daemon(config(tmp, (1,)))
    path = socket_path("socketcan", CHANNEL, create=False)
    released, first_sp, resume, judged = 0, [], [], []
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(runs):
            before = len(daemon.lines)
            bus.send(estop_message())
            daemon.wait_for("e-stop heard from source 254", after=before)
            t_clear = time.time()
            for source in (0, 1, 254):  # the daemon's own source, a drive's, the tool's
                bus.send(_clear_frame(source))
            daemon.wait_for("e-stop clear frame from source 0 ignored", after=before)
            sps = setpoints(frames_after(bus, t_clear, lambda fs: len(modes(fs)) >= 100))
            released += any(mode == SetpointMode.CURRENT for _, _, mode in sps)
            judged.append(len(sps))
            first_sp.append(_ms(sps[0][0] - t_clear))
            resume.append(clear_to_current_ms(bus, path, daemon, before))
    rc = daemon.stop()
    emu.stop()
    return {
        "bus_clear_runs": runs,
        "bus_clear_released_runs": released,
        "bus_clear_setpoints_judged_min": min(judged),
        "bus_clear_first_setpoint_after_clear_ms": stats(first_sp),
        "bus_clear_operator_clear_to_current_ms": stats(resume),
        "bus_clear_daemon_status": rc,
    }


def interface_down(tmp: Path, runs: int) -> dict[str, Any]:
    """Per run a fresh daemon: vcan0 down for 0.5 s after the BUS FAULT line, up again; the
    daemon's first frames after the link is back (disable setpoints, the BUS_FAULT e-stop),
    no current until the operator's clear; then down again and SIGTERM: exit 5, socket gone."""
    from firmware_py.protocol.control_socket import socket_path

    emu, _ = start_emulator(tmp, (1,))
    cfg = config(tmp, (1,))
    path = socket_path("socketcan", CHANNEL, create=False)
    first, first_estop, resume = [], [], []
    current_before_clear = lines = survived = 0
    exit5 = socket_gone = tracebacks = 0
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(runs):
            daemon = start_daemon(cfg)
            before = len(daemon.lines)
            down = ip_link("down")
            if down.returncode != 0:
                raise RuntimeError(f"cannot set {CHANNEL} down: {down.stderr.strip()}")
            try:
                daemon.wait_for(r"BUS FAULT: (send|receive) failed", after=before)
                time.sleep(0.5)  # down for 50 cycles: the daemon keeps trying
                survived += daemon.p.poll() is None
            finally:
                t_up = time.time()
                ip_link("up")
            daemon.wait_for("the bus is back", after=before)
            fs = frames_after(
                bus,
                t_up,
                lambda fs: (
                    len(modes(fs)) >= 100
                    and any(e["reason"] == EStopReason.BUS_FAULT for _, e in estops(fs))
                ),
            )
            ours = [m for m in fs if m.arbitration_id == ESTOP_ID or setpoints([m])]
            first.append(_ms(ours[0].timestamp - t_up))
            first_estop.append(
                _ms(next(t for t, e in estops(fs) if e["reason"] == EStopReason.BUS_FAULT) - t_up)
            )
            current_before_clear += any(m == SetpointMode.CURRENT for m in modes(fs))
            resume.append(clear_to_current_ms(bus, path, daemon, before))
            lines += daemon.count("BUS FAULT", after=before)
            again = len(daemon.lines)
            ip_link("down")  # and the daemon ends while it is down
            try:
                daemon.wait_for("BUS FAULT", after=again)
                exit5 += daemon.stop() == 5
            finally:
                ip_link("up")
            socket_gone += not path.exists()
            tracebacks += daemon.count("Traceback")
    emu.stop()
    return {
        "interface_down_runs": runs,
        "interface_down_daemon_alive_while_down": survived,
        "interface_down_bus_fault_lines_per_episode": lines / runs,
        "interface_down_first_frame_after_up_ms": stats(first),
        "interface_down_first_bus_fault_estop_after_up_ms": stats(first_estop),
        "interface_down_runs_with_current_before_clear": current_before_clear,
        "interface_down_operator_clear_to_current_ms": stats(resume),
        "interface_down_exit_5": exit5,
        "interface_down_socket_removed": socket_gone,
        "interface_down_tracebacks": tracebacks,
    }


class _Watchdog:
    """Fed the frames read so far: per node the last setpoint's kernel stamp before its drive
    reported TIMEOUT, and that Status frame's stamp; true once every node has timed out."""

    def __init__(self, nodes: tuple[int, ...]) -> None:
        self.nodes = nodes
        self.last: dict[int, float] = {}
        self.timeout: dict[int, float] = {}
        self.k = 0
        self.t_kill = math.inf  # set just before the SIGKILL

    def __call__(self, fs: list[can.Message]) -> bool:
        self.feed(fs[self.k :])
        self.k = len(fs)
        return len(self.timeout) == len(self.nodes)

    def feed(self, frames: list[can.Message]) -> None:
        for m in frames:
            lay = CODEC.by_id.get(m.arbitration_id)
            if lay is None or lay.node not in self.nodes or lay.node in self.timeout:
                continue
            if lay.kind is FrameKind.SETPOINT:
                self.last[lay.node] = m.timestamp
            elif lay.kind is FrameKind.STATUS:
                v = CODEC.decode(m.arbitration_id, m.data).values
                # a TIMEOUT reported before the kill (the last run's drive, not yet cleared
                # by the new daemon when the status was sampled) is not this run's
                if DriveState(int(v["state"])) is DriveState.TIMEOUT and m.timestamp >= self.t_kill:
                    self.timeout[lay.node] = m.timestamp


def daemon_kill(tmp: Path, runs: int) -> dict[str, Any]:
    """Per run a fresh daemon against one emulator (2 drives), SIGKILLed once running: each
    drive's watchdog brakes. Kernel stamps: the last setpoint to a drive → its TIMEOUT status
    (sent at once on the change); the emulator's clock: sub-steps since the last setpoint;
    the link held by the brake afterwards (its q over 30–500 ms after the timeout)."""
    nodes = (1, 2)
    emu, out = start_emulator(tmp, nodes)
    cfg = config(tmp, nodes)
    bus_ms: list[float] = []
    missed: list[str] = []
    enabled_before = 0
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(runs):
            daemon = start_daemon(cfg)
            watch = _Watchdog(nodes)
            t_run = time.time()  # what the socket holds from before is not judged
            # 1 s of the daemon running, by the frames' stamps: a 1 s wall-clock drain spent
            # it on the socket's backlog from the daemon's start-up (its full receive buffer)
            # and saw the last setpoint up to seconds early, or none ("not seen")
            t_end = t_run + 1.0
            pre = frames_after(bus, t_run, lambda fs, t=t_end: bool(fs) and fs[-1].timestamp >= t)
            watch.feed(pre)
            t_kill = watch.t_kill = time.time()
            daemon.stop(signal.SIGKILL)
            # from t_run on again: the setpoints still queued when the kill came count too
            seen = frames_after(bus, t_run, watch, hang_s=WATCHDOG_MS / 1e3 + 10.0)
            st = states([m for m in pre + seen if m.timestamp < t_kill])
            enabled_before += all(st.get(n, [None])[-1] is DriveState.ENABLED for n in nodes)
            after = [m for m in seen if m.timestamp >= t_kill]
            for n in nodes:
                if n in watch.timeout and n in watch.last:
                    bus_ms.append(_ms(watch.timeout[n] - watch.last[n]))
                else:  # said, never dropped: which drive, what the bus carried, the emulator
                    missed.append(
                        f"node {n}: {len(after)} frames after the kill, last setpoint "
                        f"{n in watch.last}, emulator running {emu.p.poll() is None}"
                    )
            time.sleep(0.6)  # the brake holds: sampled by the emulator
    emu.stop()
    rep = json.loads(out.read_text())
    f = rep["substep_hz"]
    waited, moved = [], []
    braked = 0
    for j in rep["joints"]:
        rx = rep["setpoint_rx"][str(j["node"])]
        for to in (s for s, name in j["events"] if name == "timeout"):
            waited.append(_ms((to - max(s for s in rx if s <= to)) / f))
            held = [q[j["node"] - 1] for s, q in rep["samples"] if to + 0.03 * f < s < to + 0.5 * f]
            if held:
                moved.append(math.degrees(max(held) - min(held)))
        braked += j["brake"]
    return {
        "daemon_kill_runs": runs,
        "daemon_kill_drives": len(nodes),
        "daemon_kill_enabled_before": enabled_before,
        "daemon_kill_watchdog_ms": WATCHDOG_MS,
        "daemon_kill_last_setpoint_to_timeout_status_ms": stats(bus_ms),
        "daemon_kill_timeout_status_not_seen": missed,
        "daemon_kill_emulator_timeouts": len(waited),
        "daemon_kill_emulator_last_setpoint_to_timeout_ms": stats(waited),
        "daemon_kill_held_deg": stats(moved),
        "daemon_kill_braked_at_end": braked,
    }


def feedback_loss(tmp: Path, runs: int) -> dict[str, Any]:
    """One daemon (stale limit 60 cycles); per run an emulator is started, the operator clears
    (after the first), and the emulator is SIGKILLed: FEEDBACK_LOSS at stale + 1 of the
    daemon's cycles; kernel stamps: the drive's last feedback frame → the daemon's e-stop."""
    from firmware_py.protocol.control_socket import socket_path

    cfg = config(tmp, (1,), STALE_CYCLES_LOSS)
    path = socket_path("socketcan", CHANNEL, create=False)
    cycles, bus_ms = [], []
    false_trips = 0
    fb_ids = {
        CODEC.frame_id(k, 1) for k in (FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.BRIDGE)
    }
    rx = re.compile(
        r"cycle (\d+): E-STOP FEEDBACK_LOSS: joint 1: no encoder and current feedback"
        r" for (\d+) cycles"
    )
    daemon: Proc | None = None
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(runs):
            emu, _ = start_emulator(tmp, (1,))
            if daemon is None:
                daemon = start_daemon(cfg)
            else:
                before = len(daemon.lines)
                operator_clear(path, daemon, before)
            before = len(daemon.lines)
            t_run = time.time()  # frames from before (the last run's e-stops) are not judged
            pre = [f for f in drain(bus, 0.5) if f.timestamp >= t_run]
            false_trips += daemon.count("E-STOP", after=before)
            emu.stop(signal.SIGKILL)
            m = daemon.wait_for(rx.pattern, after=before)
            cycles.append(float(m.group(2)))
            fs = pre + frames_after(
                bus,
                t_run,
                lambda fs: any(e["reason"] == EStopReason.FEEDBACK_LOSS for _, e in estops(fs)),
            )
            t_e = next(t for t, e in estops(fs) if e["reason"] == EStopReason.FEEDBACK_LOSS)
            t_fb = max(f.timestamp for f in fs if f.arbitration_id in fb_ids and f.timestamp < t_e)
            bus_ms.append(_ms(t_e - t_fb))
    assert daemon is not None
    rc = daemon.stop()
    return {
        "feedback_loss_runs": runs,
        "feedback_loss_stale_cycles": STALE_CYCLES_LOSS,
        "feedback_loss_cycles": stats(cycles),
        "feedback_loss_last_feedback_to_estop_ms": stats(bus_ms),
        "feedback_loss_trips_before_the_kill": false_trips,
        "feedback_loss_daemon_status": rc,
    }


def stuck_encoder(tmp: Path, runs: int) -> dict[str, Any]:
    """SIGUSR1 sticks the emulator's encoder while a hand drags the joint at 0.4 rad/s peak;
    the daemon trips ENCODER_STUCK from the Bridge frames' back-EMF. Kernel stamps: the
    signal → the ENCODER_STUCK e-stop frame; the emulator's clock: the onset → the e-stop
    frame's arrival, and how far the joint moved from the frozen reading by then. SIGUSR2
    ends the fault, the operator clears, the next run starts."""
    from firmware_py.protocol.control_socket import socket_path

    emu, out = start_emulator(tmp, (1,))
    daemon = start_daemon(config(tmp, (1,)))
    path = socket_path("socketcan", CHANNEL, create=False)
    bus_ms: list[float] = []
    named = 0
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(runs):
            before = len(daemon.lines)
            t_sig = time.time()
            emu.p.send_signal(signal.SIGUSR1)
            daemon.wait_for(r"E-STOP ENCODER_STUCK: joint 1: .*back-EMF", after=before)
            named += 1
            fs = frames_after(
                bus,
                t_sig,
                lambda fs: any(e["reason"] == EStopReason.ENCODER_STUCK for _, e in estops(fs)),
            )
            t_e = next(t for t, e in estops(fs) if e["reason"] == EStopReason.ENCODER_STUCK)
            bus_ms.append(_ms(t_e - t_sig))
            emu.p.send_signal(signal.SIGUSR2)
            time.sleep(0.3)
            operator_clear(path, daemon, before)
    rc = daemon.stop()
    emu.stop()
    rep = json.loads(out.read_text())
    f = rep["substep_hz"]
    emu_ms, moved = [], []
    for at, q0 in rep["stuck_onsets"]:
        k = next(i for i, s in enumerate(rep["estop_rx"]) if s >= at)
        emu_ms.append(_ms((rep["estop_rx"][k] - at) / f))
        moved.append(abs(rep["estop_q"][k] - q0) * 1e3)
    (j,) = rep["joints"]
    estopped = sum(1 for _, name in j["events"] if name == "estop")
    return {
        "stuck_encoder_runs": runs,
        "stuck_encoder_tripped_naming_joint": named,
        "stuck_encoder_signal_to_estop_frame_ms": stats(bus_ms),
        "stuck_encoder_emulator_onset_to_estop_ms": stats(emu_ms),
        "stuck_encoder_moved_mrad": stats(moved),
        "stuck_encoder_drive_estops": estopped,
        "stuck_encoder_daemon_status": rc,
    }


def startup_timeout(tmp: Path, runs: int) -> dict[str, Any]:
    """Per run a daemon with no drive on the bus and the default 1 s start-up timeout:
    STARTUP_TIMEOUT naming the joint; kernel stamps: its first frame → the e-stop frame."""
    from firmware_py.protocol.control_socket import socket_path

    cfg = config(tmp, (1,), startup_timeout_s=1.0)
    cycles, bus_ms = [], []
    exit4 = socket_gone = 0
    rx = r"cycle (\d+): E-STOP STARTUP_TIMEOUT: joint 1 \(no encoder and current feedback\)"
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(runs):
            t0 = time.time()
            d = Proc(cli("run", "--rt", "--config", str(cfg), "--duration", "30"))
            m = d.wait_for(rx)
            cycles.append(float(m.group(1)))
            fs = frames_after(
                bus,
                t0,
                lambda fs: any(e["reason"] == EStopReason.STARTUP_TIMEOUT for _, e in estops(fs)),
            )
            t_e = next(t for t, e in estops(fs) if e["reason"] == EStopReason.STARTUP_TIMEOUT)
            bus_ms.append(_ms(t_e - fs[0].timestamp))
            exit4 += d.stop() == 4
            socket_gone += not socket_path("socketcan", CHANNEL, create=False).exists()
    return {
        "startup_timeout_runs": runs,
        "startup_timeout_s": 1.0,
        "startup_timeout_trip_cycle": stats(cycles),
        "startup_timeout_first_frame_to_estop_ms": stats(bus_ms),
        "startup_timeout_exit_4": exit4,
        "startup_timeout_socket_removed": socket_gone,
    }


def estop(tmp: Path, runs: int) -> dict[str, Any]:
    """The operator's e-stop frame (from this process) against one daemon and two drives;
    kernel stamps: the frame → each drive's ESTOP status (sent at once on the change); the
    emulator's clock: the frame's arrival → the drive's latch. The operator's clear resumes."""
    from firmware_py.cli.estop import estop_message
    from firmware_py.protocol.control_socket import socket_path

    nodes = (1, 2)
    emu, out = start_emulator(tmp, nodes)
    daemon = start_daemon(config(tmp, nodes))
    path = socket_path("socketcan", CHANNEL, create=False)
    bus_ms: list[float] = []
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(runs):
            before = len(daemon.lines)
            t_e = time.time()
            bus.send(estop_message())

            def latched(fs: list[can.Message]) -> bool:
                st = states(fs)
                return all(DriveState.ESTOP in st.get(n, []) for n in nodes)

            fs = frames_after(bus, t_e, latched)
            for n in nodes:
                t = next(
                    m.timestamp
                    for m in fs
                    if m.arbitration_id == CODEC.frame_id(FrameKind.STATUS, n)
                    and states([m])[n][0] is DriveState.ESTOP
                )
                bus_ms.append(_ms(t - t_e))
            daemon.wait_for("e-stop heard from source 254", after=before)
            operator_clear(path, daemon, before)
    rc = daemon.stop()
    emu.stop()
    rep = json.loads(out.read_text())
    rx = rep["estop_rx"]
    emu_ms = []
    for j in rep["joints"]:
        for a in (s for s, n in j["events"] if n == "estop"):
            emu_ms.append(_ms((a - max(s for s in rx if s <= a)) / rep["substep_hz"]))
    return {
        "estop_runs": runs,
        "estop_frame_to_estop_status_ms": stats(bus_ms),
        "estop_emulator_frame_to_latch_ms": stats(emu_ms),
        "estop_daemon_status": rc,
    }


FLOOD_BITRATE = 125_000  # the flood run's configured bitrate: a drain budget of 40 frames
FLOOD_STALE_CYCLES = 20  # ... and its overload window: stale_cycles + 1 = 21 cycles


def flood_overload(tmp: Path, runs: int) -> dict[str, Any]:
    """A flood no CAN bus carries: cangen -g 0 on the foreign ID 0x7F0 against a daemon
    configured for 125 kbit/s, so that its drain budget is 40 frames a cycle at 100 Hz (4,000
    frames/s, less than cangen sends in the guest). No drive: the start-up timeout is long, the
    drain is what is judged (the drives' e-stop and braking under the flood are the lock-step
    test's). Per run a fresh daemon: a BUS_FAULT "receive overload", one stderr line, its
    e-stop frame with reason BUS_FAULT, exit 5 and the socket removed; the exit report counts
    the cycles that left frames over. Kernel stamps: cangen's start (``time.time()`` just
    before) → the BUS_FAULT e-stop frame; the daemon's cycles: the run at its budget."""
    from firmware_py.protocol.control_socket import socket_path

    text = config(tmp, (1,), FLOOD_STALE_CYCLES, startup_timeout_s=600.0).read_text()
    cfg = tmp / "flood.toml"
    cfg.write_text(f"bitrate = {FLOOD_BITRATE}\n" + text)
    to_estop, run_cycles = [], []
    one_line = exit5 = socket_gone = reported = 0
    rx = r"BUS FAULT: receive overload: the drain stopped at its budget of (\d+) frames in each "
    rx += r"of the last (\d+) cycles"
    with can.Bus(
        interface="socketcan",
        channel=CHANNEL,
        can_filters=[{"can_id": ESTOP_ID, "can_mask": 0x7FF}],  # the kernel keeps the flood out
    ) as bus:
        for _ in range(runs):
            d = Proc(cli("run", "--rt", "--config", str(cfg)))
            d.wait_for("^running ")
            t0 = time.time()
            gen = subprocess.Popen(
                ["cangen", CHANNEL, "-I", "7F0", "-L", "8", "-D", "i", "-g", "0", "-n", "200000"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                fs = frames_after(
                    bus,
                    t0,
                    lambda fs: any(e["reason"] == EStopReason.BUS_FAULT for _, e in estops(fs)),
                )
                m = d.wait_for(rx)
            finally:
                gen.kill()
                gen.wait(timeout=HANG_S)
            t_e = next(t for t, e in estops(fs) if e["reason"] == EStopReason.BUS_FAULT)
            to_estop.append(_ms(t_e - t0))
            run_cycles.append(float(m.group(2)))
            exit5 += d.stop() == 5
            one_line += d.count("BUS FAULT") == 1
            reported += d.count(r"receive drain: budget \d+ frames a cycle, stopped at it in") == 1
            socket_gone += not socket_path("socketcan", CHANNEL, create=False).exists()
    return {
        "flood_runs": runs,
        "flood_budget_frames_per_cycle": float(m.group(1)),
        "flood_window_cycles": FLOOD_STALE_CYCLES + 1,
        "flood_cycles_at_budget_at_the_trip": stats(run_cycles),
        "flood_start_to_bus_fault_estop_ms": stats(to_estop),
        "flood_one_line": one_line,
        "flood_exit_5": exit5,
        "flood_counts_reported": reported,
        "flood_socket_removed": socket_gone,
    }


SCENARIOS: dict[str, Callable[[Path, int], dict[str, Any]]] = {
    "estop": estop,
    "bus_clear": bus_clear,
    "interface_down": interface_down,
    "daemon_kill": daemon_kill,
    "feedback_loss": feedback_loss,
    "stuck_encoder": stuck_encoder,
    "startup_timeout": startup_timeout,
    "flood_overload": flood_overload,
}


def run(runs: int, only: list[str]) -> dict[str, Any]:
    """Each scenario in turn; one that fails is reported as ``<name>_error`` (with the time it
    took), the others still run."""
    figs: dict[str, Any] = {"vcan_rate_hz": RATE, "vcan_runs": runs}
    for name in only:
        t0 = time.monotonic()
        quiet_bus_or_fail()
        with tempfile.TemporaryDirectory(prefix=f"fwpy-vcan-{name}-") as tmp:
            try:
                figs.update(SCENARIOS[name](Path(tmp), runs))
            except Exception as e:  # one broken scenario must not lose the others
                where = traceback.extract_tb(e.__traceback__)[-1]
                figs[f"{name}_error"] = f"{type(e).__name__}: {e} (line {where.lineno})"[:2000]
            finally:
                kill_leftovers()
        figs[f"{name}_seconds"] = time.monotonic() - t0
        print(f"vcan_bench: {name} {figs[f'{name}_seconds']:.0f} s", file=sys.stderr, flush=True)
    return figs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m firmware_py.sim.vcan_bench",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Examples:\n  with-vcan python -m firmware_py.sim.vcan_bench --runs 20\n"
        "  with-vcan python -m firmware_py.sim.vcan_bench --runs 3 --only bus_clear,estop\n"
        f"scenarios: {', '.join(SCENARIOS)}",
    )
    ap.add_argument("--runs", type=int, default=20, help="repetitions of each scenario (20)")
    ap.add_argument("--only", default=None, help="comma-separated scenarios (default: all)")
    try:
        a = ap.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    only = a.only.split(",") if a.only else list(SCENARIOS)
    bad = [n for n in only if n not in SCENARIOS]
    if bad or a.runs < 1:
        print(
            f"vcan_bench: unknown scenarios {bad} (have {', '.join(SCENARIOS)}) or --runs < 1",
            file=sys.stderr,
        )
        return 2
    if not os.path.exists(f"/sys/class/net/{CHANNEL}"):
        print(f"vcan_bench: no {CHANNEL} here; run it inside with-vcan", file=sys.stderr)
        return 2
    print(json.dumps(run(a.runs, only), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
