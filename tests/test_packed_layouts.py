"""The packed frame layouts (issue 11): group setpoints, one Feedback frame per joint, CAN FD;
bytes against cantools, the emulator speaking every layout, the bus-load figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.control import (
    CompensationController,
    ConfigError,
    JointLimits,
    load_config,
    make_config,
)
from firmware_py.control.feedback import FeedbackTable
from firmware_py.control.setpoint_pack import GroupPacker
from firmware_py.emulator import load_scenario
from firmware_py.emulator.packer import FramePacker
from firmware_py.model import Mode, ModelFile
from firmware_py.protocol import FrameKind, default_codec, setpoint_crc
from firmware_py.sim.lockstep import LockStep

CODEC = default_codec()
DB = cantools.database.load_file(str(CODEC.dbc_path), strict=True)
ROOT = Path(__file__).resolve().parent.parent
SIX = (1, 2, 3, 4, 5, 6)
LIMITS = JointLimits(q_min=-2.0, q_max=2.6, velocity=3.0, current=5.0)


def _cantools_bytes(fid: int, values: dict[str, float]) -> bytes:
    """cantools' bytes with our CRC over the ID and the bytes before the CRC byte."""
    msg = DB.get_message_by_frame_id(fid)
    full = {s.name: values.get(s.name, 0.0) for s in msg.signals}
    full["crc"] = 0
    data = bytearray(msg.encode(full, scaling=True, strict=True))
    b = CODEC.by_id[fid].crc_byte
    assert b is not None
    data[b] = setpoint_crc(fid, bytes(data[:b]))
    return bytes(data)


currents = st.floats(-12.0, 12.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(["packed", "fd"]),
    st.lists(st.integers(1, 16), min_size=1, max_size=16, unique=True),
    st.data(),
    st.sampled_from([0, 1]),
)
def test_group_setpoints_are_cantools_bytes(layout, nodes, data, mode) -> None:
    gp = GroupPacker(CODEC, tuple(sorted(nodes)), layout)
    cur = {n: data.draw(currents) for n in nodes}
    k = data.draw(st.integers(0, 19))
    for _ in range(k + 1):
        msgs = gp.messages(cur, mode)
    for m in msgs:
        lay = CODEC.by_id[m.arbitration_id]
        assert m.is_fd is (layout == "fd") and len(m.data) == lay.dlc
        first = 1 if lay.kind is FrameKind.SETPOINT_ALL else 3 * (lay.node - 1) + 1
        sig = {s.name: s for s in lay.signals}
        want: dict[str, float] = {"counter": (k + 1) & 0xF}
        for n in nodes:
            slot = n - first + 1
            if f"current_{slot}" not in sig or n < first:
                continue
            s = sig[f"current_{slot}"]
            want[f"current_{slot}"] = (
                round(min(max(cur[n], s.minimum), s.maximum) / s.scale) * s.scale
            )
            want[f"mode_{slot}"] = mode
        assert bytes(m.data) == _cantools_bytes(m.arbitration_id, want)
        decoded = CODEC.decode(m.arbitration_id, m.data)  # the CRC checks
        assert decoded.values["counter"] == want["counter"]


@settings(max_examples=150, deadline=None)
@given(
    st.integers(1, 16),
    st.floats(-3.1, 3.1),
    st.floats(-4.0, 4.0),
    st.floats(-10.0, 10.0),
    st.integers(0, 15),
)
def test_feedback_frame_is_cantools_bytes_and_decodes(node, q, qd, i, ctr) -> None:
    p = FramePacker(CODEC, FrameKind.FEEDBACK, node)
    assert p.names == ("position", "velocity", "current", "counter")
    data = p.pack(q, qd, i, ctr)
    lay = CODEC.layout(FrameKind.FEEDBACK, node)
    sig = {s.name: s for s in lay.signals}
    want = {
        n: round(v / sig[n].scale) * sig[n].scale
        for n, v in (("position", q), ("velocity", qd), ("current", i))
    }
    want["counter"] = ctr
    assert data == _cantools_bytes(lay.frame_id, want)
    v = CODEC.decode(lay.frame_id, data).values
    assert v["position"] == pytest.approx(q, abs=sig["position"].scale)
    assert v["velocity"] == pytest.approx(qd, abs=sig["velocity"].scale)
    bad = bytearray(data)
    bad[1] ^= 0x10
    with pytest.raises(Exception, match="crc"):
        CODEC.decode(lay.frame_id, bytes(bad))


def _six_models() -> dict:
    mf = ModelFile.load(load_config("six_joints").model)  # type: ignore[arg-type]
    return {n: mf.joint(n) for n in SIX}


@pytest.mark.parametrize("layout", ["packed", "fd"])
def test_emulator_and_daemon_run_six_joints_in_every_layout(layout: str) -> None:
    cfg = make_config(SIX, layout=layout, limits=LIMITS)
    sc = load_scenario("teo_shoulder").replace_joint(q_init_rad=0.8)
    ctl = CompensationController(_six_models(), Mode.GRAVITY)
    with LockStep(sc, ctl, nodes=SIX, config=cfg) as sim:
        ids: list[int] = []
        fds: list[bool] = []
        orig = sim.bus_ctl.send

        def spy(msg: can.Message, timeout: float | None = None) -> None:
            ids.append(msg.arbitration_id)
            fds.append(msg.is_fd)
            orig(msg, timeout)

        sim.bus_ctl.send = spy  # type: ignore[method-assign]
        sim.run(1.0)
        loop, emu = sim.loop, sim.emulator
    assert loop.phase.value == "running", loop.messages
    assert not loop.table.bad_frames
    per_cycle = len(ids) / loop.cycle_index
    assert per_cycle == pytest.approx(1 if layout == "fd" else 2, abs=0.01)
    assert all(fds) is (layout == "fd")
    for j in emu.joints:
        d = j.drive
        assert d.state.name == "ENABLED" and d.counters["counter_errors"] == 0
        assert d.counters["accepted"] >= 990
        assert abs(j.q - 0.8) < 0.02  # gravity held through the packed frames
        fb = loop.table.joints[j.node]
        assert fb.current == pytest.approx(j.current_measured, abs=0.02)
    # one Feedback frame per joint per ms, nothing else but Status
    assert loop.table.frames < 6 * 1000 * 1.1 + 6 * 50 * 1.5


def test_a_corrupted_group_frame_is_refused_by_every_drive_in_it() -> None:
    cfg = make_config(SIX, layout="packed", limits=LIMITS)
    sc = load_scenario("teo_shoulder").replace_joint(q_init_rad=0.8)
    with LockStep(
        sc, CompensationController(_six_models(), Mode.GRAVITY), nodes=SIX, config=cfg
    ) as sim:
        sim.run(0.1)
        gp = GroupPacker(CODEC, SIX, "packed")
        msg = gp.messages(dict.fromkeys(SIX, 1.0), 1)[1]  # joints 4..6
        msg.data[0] ^= 0x01
        sim.bus_ctl.send(msg)
        sim.run(0.01)
        counts = [j.drive.counters["crc_errors"] for j in sim.emulator.joints]
    assert counts == [0, 0, 0, 1, 1, 1]


def test_packed_layout_refuses_limits_its_frames_cannot_carry() -> None:
    with pytest.raises(ConfigError, match="current"):
        make_config(SIX, layout="packed", limits=JointLimits(current=20.0))
    with pytest.raises(ConfigError, match="velocity"):
        make_config(SIX, layout="fd", limits=JointLimits(velocity=6.0))
    with pytest.raises(ConfigError, match="layout"):
        make_config(SIX, layout="tight")
    make_config(SIX, layout="fd", limits=JointLimits(current=20.0))  # FD slots carry ±30 A


def _plan(*args: str) -> list[dict]:
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "firmware_py" / "tools" / "fw_busload.py"),
            "plan",
            "--json",
            *args,
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode in (0, 1), r.stderr
    return json.loads(r.stdout)


def test_plan_six_joints_at_1khz_fits_classic_packed_and_fd_but_not_separate() -> None:
    base = ("--joints", "6", "--rate", "1000", "--status-hz", "10", "--bitrate", "1000000")
    sep, packed, fd = (_plan(*base, "--layout", x)[0] for x in ("separate", "packed", "fd"))
    assert sep["worst_load"] > 2.0
    assert 0.9 < packed["worst_load"] < 1.0 and packed["frames_per_s"] == 8120
    assert fd["worst_load"] < 0.7 and fd["frames_per_s"] == 7120
    assert fd["expected_load"] < fd["worst_load"] and packed["expected_load"] < 0.9
    # the daemon's own start-up check agrees with the tool
    cfg = make_config(SIX, layout="packed", bitrate=1_000_000, status_hz=10.0, limits=LIMITS)
    report, warnings = cfg.bus_load()
    assert report.load == pytest.approx(packed["worst_load"])
    assert warnings  # over 70%: the operator is told


# --- several buses (issue 10 §4) -------------------------------------------------------------
def test_sixteen_joints_at_500hz_over_two_buses_planned_and_run() -> None:
    from firmware_py.sim.multibus import MultiBusLockStep

    cfg = load_config("sixteen_joints_two_buses")
    assert [b.nodes for b in cfg.bus_list] == [tuple(range(1, 9)), tuple(range(9, 17))]
    loads = cfg.bus_loads()  # the daemon's start-up check, every bus
    tool = _plan("--config", str(cfg.source))
    assert [r.load for _, r, _ in loads] == pytest.approx([t["worst_load"] for t in tool])
    assert all(r.load < 1.0 for _, r, _ in loads)
    nodes = cfg.nodes
    mf = ModelFile.load(load_config("six_joints").model)  # type: ignore[arg-type]
    models = {n: mf.joint(1 + (n - 1) % 6) for n in nodes}
    sc = load_scenario("teo_shoulder").replace_joint(q_init_rad=0.8)
    with MultiBusLockStep(sc, CompensationController(models, Mode.GRAVITY), cfg) as sim:
        sent: list[list[int]] = [[], []]
        for k, b in enumerate(sim.bus.buses):
            orig = b.send

            def spy(msg, timeout=None, orig=orig, k=k) -> None:
                sent[k].append(msg.arbitration_id)
                orig(msg, timeout)

            b.send = spy  # type: ignore[method-assign]
        sim.run(1.0)
        loop = sim.loop
        joints = sim.joints()
    assert loop.phase.value == "running", loop.messages
    assert len(joints) == 16
    for j in joints:
        assert j.drive.state.name == "ENABLED" and j.drive.counters["counter_errors"] == 0
        assert abs(j.q - 0.8) < 0.02
    codec = default_codec()
    groups = [
        {codec.by_id[i].node for i in ids if codec.by_id[i].kind is FrameKind.SETPOINT_GROUP}
        for ids in sent
    ]
    assert groups == [{1, 2, 3}, {3, 4, 5, 6}]  # group 3 (joints 7..9) goes on both buses
    assert len(sent[0]) / loop.cycle_index == pytest.approx(3, abs=0.01)


def test_bus_tables_must_cover_every_joint_once_and_each_bus_is_checked(tmp_path: Path) -> None:
    from firmware_py.control import config_from_dict
    from firmware_py.protocol import BusOverloadError

    base = {"joints": [{"node": n} for n in SIX], "rate_hz": 1000.0, "status_hz": 10.0}
    with pytest.raises(ConfigError, match="exactly once"):
        config_from_dict({**base, "bus": [{"nodes": [1, 2, 3]}, {"nodes": [3, 4, 5, 6]}]})
    with pytest.raises(ConfigError, match="unknown keys"):
        config_from_dict({**base, "bus": [{"nodes": list(SIX), "speed": 1}]})
    split = config_from_dict(
        {
            **base,
            "rate_hz": 500.0,
            "bus": [
                {"channel": "can0", "bitrate": 1_000_000, "nodes": [1, 2, 3]},
                {"channel": "can1", "bitrate": 500_000, "nodes": [4, 5, 6]},
            ],
        }
    )
    with pytest.raises(BusOverloadError, match="can1"):  # 54% of 1 Mbit/s is 107% of 500 k
        split.bus_loads()
    ok = config_from_dict(
        {
            **base,
            "bus": [
                {"channel": "a", "bitrate": 1_000_000, "nodes": [1, 2]},
                {"channel": "b", "bitrate": 1_000_000, "nodes": [3, 4, 5, 6]},
            ],
            "rate_hz": 500.0,
            "layout": "packed",
        }
    )
    # per bus: its setpoint groups, Feedback, Status and Bridge per joint
    assert [len(r.rows) for _, r, _ in ok.bus_loads()] == [1 + 2 + 2 + 2, 2 + 4 + 4 + 4]


# --- the raw SocketCAN path's frame bytes (issue 11) -----------------------------------------
def test_raw_path_frames_are_python_cans_own_socketcan_structs() -> None:
    """Over a datagram socket pair (this host has no AF_CAN): frames written with python-can's
    ``build_can_frame`` are drained as python-can would read them, and frames the raw path
    sends are what python-can's ``dissect_can_frame`` reads."""
    import socket

    from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame

    from firmware_py.control.rawcan import RawCanPath

    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        path = RawCanPath(a, batch=4)
        sent = [
            can.Message(arbitration_id=0x201 + k, data=bytes(range(k, k + 8)), is_extended_id=False)
            for k in range(6)
        ]
        sent.append(
            can.Message(arbitration_id=0x241, data=bytes(7), is_fd=True, bitrate_switch=True)
        )
        sent.append(can.Message(arbitration_id=0x1ABCDE, data=b"\\x01", is_extended_id=True))
        for m in sent:
            b.send(build_can_frame(m))
        got: list[tuple[int, bytes, int]] = []
        assert path.drain(lambda i, d, c: got.append((i, d, c)), 7) == len(sent)  # two batches
        assert [(i & 0x1FFFFFFF, d) for i, d, _ in got] == [
            (m.arbitration_id, bytes(m.data)) for m in sent
        ]
        assert got[-1][0] & 0x80000000 and not got[0][0] & 0xE0000000  # extended flag kept
        assert path.drain(lambda *x: None, 8) == 0  # empty: no wait, no error
        assert path.send(0x0F1, bytes([1, 2, 3, 4, 5, 6]))
        assert path.send(0x0F0, bytes(range(48)), fd=True)
        can_id, n, flags, data = dissect_can_frame(b.recv(72))
        assert (can_id, n, data[:n]) == (0x0F1, 6, bytes([1, 2, 3, 4, 5, 6]))
        can_id, n, flags, data = dissect_can_frame(b.recv(72))
        assert (can_id, n, data[:n], flags & 0x01) == (0x0F0, 48, bytes(range(48)), 1)
        table = FeedbackTable(SIX)
        fb = CODEC.message(
            FrameKind.FEEDBACK, 2, position=0.5, velocity=-0.2, current=1.25, counter=3
        )
        b.send(build_can_frame(fb))
        path.drain(table.ingest_raw, 1)
        j = table.joints[2]
        assert (j.q, j.qd, j.current, j.encoder_cycle) == pytest.approx(
            (0.5, -0.2, 1.25, 1), abs=1.2e-5
        )
    finally:
        a.close()
        b.close()


def test_raw_socketcan_can_be_turned_off_in_the_config() -> None:
    from firmware_py.control import config_from_dict

    base = {"joints": [{"node": 1}]}
    assert config_from_dict(base).raw_socketcan is True
    assert config_from_dict({**base, "raw_socketcan": False}).raw_socketcan is False
    with pytest.raises(ConfigError, match="raw_socketcan"):
        config_from_dict({**base, "raw_socketcan": 1})
    # a non-SocketCAN bus never takes the raw path, whatever the config says
    cfg = make_config((1,))
    bus = can.Bus(interface="virtual", channel="raw-off")
    try:
        from firmware_py.control.loop import ControlLoop

        assert ControlLoop(bus, cfg, CompensationController(_six_models())).raw is None
    finally:
        bus.shutdown()
