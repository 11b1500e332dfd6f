"""speed-sweep over real SocketCAN (inside ../shared/tools/with-vcan): the emulator is its own
process (`firmware-py emulate`), and `firmware-py identify` runs the experiment in real time
through the daemon's loop at 100 Hz, as against a live joint. The checks are on what was
measured (friction current against speed) and on the files written, never on wall time. The
guest's system calls are ~100× slower than native and a cycle there can take 0.1 s (the host is
shared), so the drive watchdog (1 s), the loop's stale-feedback limit (250 cycles) and its
velocity limit (8 rad/s) are far wider than on a real bus, the link has no gravity (a current
held through a stall then balances friction instead of dropping the link) and the ramps are
gentle (5 rad/s²): this test is about correctness over SocketCAN, not timing."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from firmware_py.data import read_csv
from firmware_py.protocol import FrameKind, default_codec

pytestmark = [pytest.mark.vcan, pytest.mark.usefixtures("vcan0")]

CHANNEL = "vcan0"
RATE = 100.0
HANG_S = 240.0  # only a hang gets this far (imports and real time in the guest are slow)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "firmware_py.cli.main", *args]


def _eq18(speed_rpm: float) -> float:
    x = speed_rpm / 20.0
    return ((0.1276 * x - 0.248) * x + 0.06986) * x + 1.581


def test_speed_sweep_over_socketcan_against_the_emulator_process(tmp_path: Path) -> None:
    emu = subprocess.Popen(
        _cli(
            "emulate", "--interface", "socketcan", "--channel", CHANNEL,
            "--scenario", "jitri_link", "--feedback-hz", str(RATE), "--watchdog-ms", "1000",
            "--effect", "gravity=off",
        ),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        # wait until the emulated drive answers (its Status heartbeat), bounded only for a hang
        codec = default_codec()
        status_id = codec.frame_id(FrameKind.STATUS, 1)
        with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
            end = time.monotonic() + HANG_S
            while time.monotonic() < end:
                m = bus.recv(0.5)
                if m is not None and m.arbitration_id == status_id:
                    break
            else:
                pytest.fail("the emulator never sent a Status frame")
        out = tmp_path / "run"
        ident = subprocess.run(
            _cli(
                "identify", "speed-sweep", "--joint", "1", "--interface", "socketcan",
                "--channel", CHANNEL, "--rate", str(RATE), "--range", "-95", "95",
                "--stale-cycles", "250", "--velocity-limit", "8", "--rt",
                "--speeds", "5", "9", "13", "17", "21", "25", "--accel", "5", "--out", str(out),
                "--json", str(out / "sweep.json"), "--quiet",
            ),
            capture_output=True, text=True, timeout=HANG_S,
        )  # fmt: skip
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.wait(timeout=30)
    assert ident.returncode == 0, ident.stdout + ident.stderr
    doc = json.loads((out / "sweep.json").read_text())
    points = doc["points"]
    assert len(points) == 6
    for p in points:
        assert p["if_A"] == pytest.approx(_eq18(p["speed_rpm"]), rel=0.03), p
    assert doc["fits"]["eq18"]["r2"] > 0.9
    s = read_csv(out / "speed-sweep.csv")
    assert math.isclose(max(abs(s["qd"])), 25 * 2 * math.pi / 60, rel_tol=0.2)
    # the raw capture is real SocketCAN traffic, readable by python-can
    n_setpoints = sum(
        1
        for m in can.LogReader(out / "speed-sweep.log")
        if m.arbitration_id == codec.frame_id(FrameKind.SETPOINT, 1)
    )
    assert n_setpoints >= len(s)
