"""The raw SocketCAN hot path (issue 11) on real vcan0: the daemon drains python-can's own
socket into preallocated buffers and sends packed bytes; the emulator on another python-can
bus sees the same setpoints as with the Message API, in the three layouts (separate, packed,
and CAN FD on vcan0 set to MTU 72 for the test). Runs inside ../shared/tools/with-vcan;
outcomes only, never timing."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from firmware_py.control import CompensationController, JointLimits, make_config
from firmware_py.control.config import load_config
from firmware_py.control.loop import ControlLoop
from firmware_py.emulator import EmulatorNode, load_scenario
from firmware_py.model import Mode, ModelFile

pytestmark = [pytest.mark.vcan, pytest.mark.usefixtures("vcan0")]
NODES = (1, 2, 3)
MTU = Path("/sys/class/net/vcan0/mtu")
CANFD_MTU = 72


def _set_mtu(mtu: int) -> str:
    """vcan0's MTU (it can change only while the link is down); the error text, or ''."""
    for args in (["down"], ["mtu", str(mtu)], ["up"]):
        r = subprocess.run(["ip", "link", "set", "vcan0", *args], capture_output=True, text=True)
        if r.returncode != 0:
            subprocess.run(["ip", "link", "set", "vcan0", "up"], capture_output=True)
            return r.stderr.strip() or f"ip link set vcan0 {' '.join(args)}: {r.returncode}"
    return ""


@pytest.fixture
def layout(request: pytest.FixtureRequest) -> Iterator[str]:
    """The layout under test; for "fd", vcan0 is a CAN FD interface (MTU 72) during the test
    and gets its MTU back after. At MTU 16 (classic CAN) every 48-byte SetpointAll is refused
    by the kernel: send errors and an e-stop. The sid guest's vcan0 comes up at 2060 (CAN XL)."""
    name: str = request.param
    before = int(MTU.read_text())
    if name != "fd" or before == CANFD_MTU:
        yield name
        return
    if err := _set_mtu(CANFD_MTU):
        pytest.skip(f"vcan0 cannot carry CAN FD here: {err}")
    try:
        yield name
    finally:
        assert not _set_mtu(before), f"vcan0's MTU {before} could not be restored"


def _run(layout: str, raw: bool, cycles: int = 300) -> tuple[ControlLoop, EmulatorNode]:
    mf = ModelFile.load(load_config("six_joints").model)  # type: ignore[arg-type]
    cfg = make_config(
        NODES,
        layout=layout,
        rate_hz=100.0,
        stale_cycles=50,
        limits=JointLimits(q_min=-2.0, q_max=2.6, velocity=3.0),
    )
    emu_bus = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    ctl_bus = can.Bus(interface="socketcan", channel="vcan0", fd=layout == "fd")
    sc = load_scenario("teo_shoulder").replace_joint(q_init_rad=0.8)
    emu = EmulatorNode(emu_bus, sc, nodes=list(NODES), layout=layout)
    ctl = CompensationController({n: mf.joint(n) for n in NODES}, Mode.GRAVITY)
    loop = ControlLoop(ctl_bus, cfg, ctl, raw=raw)
    try:
        for k in range(cycles):
            emu.step(0.01)
            time.sleep(0.002)  # the kernel delivers; the order of events stays the same
            loop.cycle(k * 0.01)
        emu.step(0.01)
    finally:
        emu_bus.shutdown()
        ctl_bus.shutdown()
    return loop, emu


@pytest.mark.parametrize("layout", ["separate", "packed", "fd"], indirect=True)
def test_raw_path_runs_the_joints_like_the_message_api(layout: str) -> None:
    loop, emu = _run(layout, raw=True)
    assert loop.raw is not None and loop.raw.frames_in > 0 and loop.raw.frames_out > 0
    assert loop.phase.value == "running", loop.messages
    assert not loop.table.bad_frames and loop.send_errors == 0
    for j in emu.joints:
        assert j.drive.state.name == "ENABLED"
        assert j.drive.counters["crc_errors"] == 0 and j.drive.counters["frame_errors"] == 0
        assert abs(j.q - 0.8) < 0.05
    ref, ref_emu = _run(layout, raw=False)
    assert ref.raw is None
    for a, b in zip(emu.joints, ref_emu.joints, strict=True):
        assert a.drive.counters["accepted"] == pytest.approx(b.drive.counters["accepted"], abs=3)
    for n in NODES:
        assert loop.last_cmd[n] == pytest.approx(ref.last_cmd[n], abs=0.02)
