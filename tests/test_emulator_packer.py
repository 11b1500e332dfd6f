"""The emulator's fast frame packers produce the codec's bytes exactly (property test)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.emulator.packer import FramePacker
from firmware_py.protocol import FrameKind, default_codec

CODEC = default_codec()
KINDS = (FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.STATUS)


def _signals(kind: FrameKind, node: int) -> list:
    """The signals the packer takes (the CRC is computed)."""
    lay = CODEC.layout(kind, node)
    return [s for s in lay.signals if not (lay.has_crc and s.name == "crc")]


@st.composite
def frame(draw: st.DrawFn) -> tuple[FrameKind, int, list[float]]:
    kind = draw(st.sampled_from(KINDS))
    node = draw(st.integers(1, 16))
    values = []
    for s in _signals(kind, node):
        raw = draw(st.integers(0, s.mask))
        if s.signed and raw >= 1 << (s.length - 1):
            raw -= 1 << s.length
        v = raw * s.scale + s.offset
        v = min(max(v, s.minimum), s.maximum)
        values.append(v + draw(st.floats(-0.49, 0.49)) * s.scale)  # between two steps
    return kind, node, values


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(frame())
def test_packer_equals_the_codec_on_in_range_values(f: tuple[FrameKind, int, list[float]]) -> None:
    kind, node, values = f
    sigs = _signals(kind, node)
    values = [min(max(v, s.minimum), s.maximum) for v, s in zip(values, sigs, strict=True)]
    expected = CODEC.encode(kind, node, **dict(zip([s.name for s in sigs], values, strict=True)))
    packer = FramePacker(CODEC, kind, node)
    assert packer.pack(*values) == expected
    assert FramePacker.pack(packer, *values) == expected  # the loop the compiled one unrolls


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_compiled_packer_equals_the_loop_on_any_values(data: st.DataObject) -> None:
    """The unrolled ``pack`` each packer compiles gives the class's loop's bytes on any input:
    out of range, NaN, infinite, integers, on every kind the emulator sends."""
    kind = data.draw(st.sampled_from((*KINDS, FrameKind.BRIDGE, FrameKind.FEEDBACK)))
    node = data.draw(st.integers(1, 16))
    packer = FramePacker(CODEC, kind, node)
    values = [
        data.draw(st.one_of(st.floats(allow_nan=True), st.integers(-(2**40), 2**40)))
        for _ in packer.names
    ]
    assert packer.pack(*values) == FramePacker.pack(packer, *values)
    with pytest.raises(ValueError):
        packer.pack(*values, 0.0)


def test_packer_clamps_out_of_range_and_nan_instead_of_raising() -> None:
    p = FramePacker(CODEC, FrameKind.ENCODER, 1)
    sig = {s.name: s for s in CODEC.layout(FrameKind.ENCODER, 1).signals}
    top = CODEC.encode(
        FrameKind.ENCODER,
        1,
        position=sig["position"].maximum,
        velocity=sig["velocity"].minimum,
        counter=255,
    )
    assert p.pack(1e9, -1e9, 1e6) == top
    zero = CODEC.encode(FrameKind.ENCODER, 1, position=0.0, velocity=0.0, counter=0)
    assert p.pack(math.nan, math.nan, math.nan) == zero
    decoded = CODEC.decode(p.frame_id, p.pack(0.123, -4.5, 7)).values
    assert decoded["position"] == 0.123 and decoded["velocity"] == -4.5


@settings(max_examples=100, deadline=None)
@given(
    st.integers(0, 0x7FF),
    st.binary(min_size=0, max_size=64),
    st.floats(0.0, 1e6),
    st.booleans(),
)
def test_frame_has_the_slots_the_message_constructor_gives(
    aid: int, data: bytes, ts: float, fd: bool
) -> None:
    """The emulator's frames are built slot by slot: every slot as python-can's keyword
    constructor sets it, the payload a bytearray of its own."""
    import can

    from firmware_py.emulator.joint import frame

    got = frame(aid, data, ts, fd)
    want = can.Message(
        arbitration_id=aid,
        is_extended_id=False,
        is_fd=fd,
        bitrate_switch=fd,
        data=data,
        timestamp=ts,
    )
    slots = [s for s in can.Message.__slots__ if s != "__weakref__"]
    assert len(slots) == 12
    for s in slots:
        assert type(getattr(got, s)) is type(getattr(want, s)), s
        assert getattr(got, s) == getattr(want, s), s
    assert got.data is not data
