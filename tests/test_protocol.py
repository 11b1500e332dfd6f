"""The DBC, its generator, the enums, the CRC and the bus-load arithmetic."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import cantools
import pytest

from firmware_py.protocol import (
    DEFAULT_DBC,
    BusOverloadError,
    FrameError,
    FrameKind,
    FrameRate,
    check_load,
    crc8,
    default_codec,
    frame_bits_exact,
    frame_bits_worst,
    frame_crc,
    plan_load,
)
from firmware_py.protocol.enums import ENUM_SIGNALS

ROOT = Path(__file__).resolve().parent.parent


def test_dbc_loads_strictly_without_warnings() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        db = cantools.database.load_file(str(ROOT / "dbc" / "firmware_py.dbc"), strict=True)
    # EStop, Sync; 6 per joint (Bridge the sixth); the packed layouts: Feedback per joint,
    # 6 groups, SetpointAll
    assert len(db.messages) == 2 + 6 * 16 + 16 + 6 + 1


def test_packaged_dbc_is_the_committed_one() -> None:
    assert DEFAULT_DBC.resolve() == (ROOT / "dbc" / "firmware_py.dbc").resolve()


def test_generator_agrees_with_committed_dbc() -> None:
    r = subprocess.run(
        [sys.executable, str(ROOT / "firmware_py" / "tools" / "gen_dbc.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_ids_are_ordered_by_function_priority() -> None:
    codec = default_codec()
    order = [FrameKind.SETPOINT, FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.STATUS]
    estop, sync = codec.frame_id(FrameKind.ESTOP), codec.frame_id(FrameKind.SYNC)
    blocks = [[codec.frame_id(k, n) for n in codec.nodes] for k in order]
    assert estop < sync < min(blocks[0])
    for lower, higher in zip(blocks, blocks[1:], strict=False):
        assert max(lower) < min(higher)


def test_every_signal_has_unit_or_is_dimensionless_and_fits_its_bits() -> None:
    for layout in default_codec().by_id.values():
        for s in layout.signals:
            if s.scale != 1:
                assert s.unit, f"{layout.name}.{s.name} is scaled but has no unit"
            lo_raw = -(1 << (s.length - 1)) if s.signed else 0
            hi_raw = (1 << (s.length - 1)) - 1 if s.signed else (1 << s.length) - 1
            assert lo_raw * s.scale + s.offset <= s.minimum
            assert s.maximum <= hi_raw * s.scale + s.offset


def test_enums_match_value_tables() -> None:
    codec = default_codec()
    for (kind, signal), enum in ENUM_SIGNALS.items():
        layout = codec.layout(FrameKind(kind), 1 if kind not in ("EStop", "Sync") else 0)
        choices = next(s.choices for s in layout.signals if s.name == signal)
        assert choices == {m.value: m.name.lower() for m in enum}


def test_crc8_check_value() -> None:
    assert crc8(b"123456789") == 0x4B


def test_setpoint_crc_covers_id_and_payload() -> None:
    codec = default_codec()
    msg = codec.setpoint(3, 1.25, 1, 7)
    assert codec.decode(msg.arbitration_id, msg.data).values["current"] == pytest.approx(1.25)
    flipped = bytearray(msg.data)
    flipped[0] ^= 0x01
    with pytest.raises(FrameError) as e:
        codec.decode(msg.arbitration_id, bytes(flipped))
    assert e.value.reason == "crc"
    # the same bytes sent to another joint fail: the ID is inside the CRC
    with pytest.raises(FrameError):
        codec.decode(codec.frame_id(FrameKind.SETPOINT, 4), msg.data)


def test_decode_rejects_unknown_id_wrong_dlc_and_out_of_range() -> None:
    codec = default_codec()
    with pytest.raises(FrameError, match="unknown_id"):
        codec.decode(0x7FF, bytes(8))
    with pytest.raises(FrameError, match="dlc"):
        codec.decode(codec.frame_id(FrameKind.ENCODER, 1), bytes(7))
    fid = codec.frame_id(FrameKind.CURRENT, 1)
    body = (0x7FFF).to_bytes(2, "little") + bytes(5)  # 32.767 A > 30 A, with a valid CRC
    with pytest.raises(FrameError, match="range"):
        codec.decode(fid, body + bytes((frame_crc(fid, body),)))


def test_worst_case_bits_match_can_figures() -> None:
    assert frame_bits_worst(8) == 135
    assert 111 <= frame_bits_exact(0x101, bytes(8)) <= 135
    # all-zero data stuffs heavily; alternating bits never do
    assert frame_bits_exact(0x555, bytes([0x55] * 8)) < frame_bits_exact(0x000, bytes(8))


def test_bus_load_refuses_over_capacity_and_reports_on_virtual() -> None:
    rates = [FrameRate(f"f{k}", 0x200 + k, 8, 1000.0) for k in range(18)]
    with pytest.raises(BusOverloadError):
        check_load(plan_load(rates, bitrate=1_000_000))
    notes = check_load(plan_load(rates))
    assert notes and "reported only" in notes[0]
    light = plan_load(rates[:4], bitrate=1_000_000)
    assert check_load(light) == []
    assert light.load == pytest.approx(4 * 1000 * 135 / 1e6)
