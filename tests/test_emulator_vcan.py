"""The emulator as its own process on real SocketCAN: it enables on setpoints, feeds back, and
latches its timeout when the controller stops. Runs inside ../shared/tools/with-vcan; skipped
elsewhere. Only outcomes are checked, never wall-clock timing (the guest is slow)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import can
import pytest

from firmware_py.protocol import DriveState, FrameKind, default_codec

pytestmark = [pytest.mark.vcan, pytest.mark.usefixtures("vcan0")]


def test_emulator_process_over_socketcan_enables_feeds_back_and_times_out() -> None:
    codec = default_codec()
    cmd = [
        sys.executable,
        "-m",
        "firmware_py.cli.main",
        "emulate",
        "--interface",
        "socketcan",
        "--channel",
        "vcan0",
        "--joints",
        "2",
        "--feedback-hz",
        "100",
        "--status-hz",
        "20",
        "--json",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bus = can.Bus(interface="socketcan", channel="vcan0")
    try:
        assert proc.stderr is not None
        line = ""
        while "emulating" not in line:
            line = proc.stderr.readline()
            assert line, "the emulator exited before it started"
        states: dict[int, int] = {}
        encoders = 0
        for k in range(60):  # 100 Hz setpoints for about 0.6 s
            for n in (1, 2):
                bus.send(codec.setpoint(n, 0.0, 1, k))
            time.sleep(0.01)
            while (msg := bus.recv(timeout=0)) is not None:
                kind, node, v = codec.decode(msg.arbitration_id, bytes(msg.data))
                encoders += kind is FrameKind.ENCODER
                if kind is FrameKind.STATUS:
                    states[node] = int(v["state"])
        assert encoders > 0
        # the controller is gone: wait (bounded) for both drives to report the timeout
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and set(states.values()) != {DriveState.TIMEOUT}:
            msg = bus.recv(timeout=0.5)
            if msg is not None and msg.arbitration_id in (0x701, 0x702):
                states[msg.arbitration_id - 0x700] = int(
                    codec.decode(msg.arbitration_id, bytes(msg.data)).values["state"]
                )
        assert states == {1: DriveState.TIMEOUT, 2: DriveState.TIMEOUT}
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        bus.shutdown()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    for j in summary["joints"]:
        assert j["state"] == "timeout"
        assert j["accepted"] > 0
