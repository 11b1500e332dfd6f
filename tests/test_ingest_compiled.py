"""The compiled ingest (issue 11) against the table's generic path: the same random frames
(good ones, corrupted CRCs, wrong DLCs, values outside the DBC's range with a valid CRC,
repeated, jumping and backward counters, other nodes, unknown IDs) must leave every joint's
slots and every counter identical."""

from __future__ import annotations

import dataclasses
import math

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.control.feedback import FeedbackTable
from firmware_py.control.ingest import _bits
from firmware_py.protocol import FrameError, FrameKind, default_codec, frame_crc

CODEC = default_codec()
NODES = (1, 2, 3)
KINDS = (FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.FEEDBACK, FrameKind.STATUS)
EDGES = (0x00, 0x01, 0x7F, 0x80, 0xFD, 0xFE, 0xFF)
COUNTERS = (0, 1, 2, 3, 7, 8, 9, 15, 127, 128, 129, 130, 255)


@st.composite
def frame(draw: st.DrawFn) -> tuple[int, bytes]:
    node = draw(st.sampled_from((1, 1, 1, 2, 4)))  # 4: a node the table does not control
    kind = draw(st.sampled_from(KINDS))
    lay = CODEC.layout(kind, node)
    how = draw(st.sampled_from(("good", "good", "good", "bytes", "edges", "bad_crc", "dlc")))
    if how == "good":
        values = {}
        for s in lay.signals:
            if s.name == "crc":
                continue
            if s.name == "counter":  # steps of 0, 1, 2, half the modulo and backwards
                values[s.name] = float(draw(st.sampled_from(COUNTERS)) & s.mask)
            elif s.choices:
                values[s.name] = float(draw(st.sampled_from(sorted(s.choices))))
            else:
                lo, hi = max(s.minimum, -1e3), min(s.maximum, 1e3)
                values[s.name] = draw(st.floats(lo, hi, allow_nan=False))
        return lay.frame_id, CODEC.encode(kind, node, **values)
    if how == "edges":  # fields at the ends of their bit ranges: just outside the DBC's ranges
        body = bytearray(draw(st.lists(st.sampled_from(EDGES), min_size=lay.dlc, max_size=lay.dlc)))
    else:
        body = bytearray(draw(st.binary(min_size=lay.dlc, max_size=lay.dlc)))
    if how == "dlc":
        return lay.frame_id, bytes(body[: draw(st.integers(0, lay.dlc - 1))])
    if lay.crc_byte is not None:  # random fields under a valid CRC: ranges, counters
        b = lay.crc_byte
        body[b] = frame_crc(lay.frame_id, body[:b]) ^ (0x5A if how == "bad_crc" else 0)
    return lay.frame_id, bytes(body)


def _state(t: FeedbackTable) -> dict[str, object]:
    def norm(v: object) -> object:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    joints = {
        n: {k: norm(v) for k, v in dataclasses.asdict(j).items()} for n, j in t.joints.items()
    }
    return {
        "joints": joints,
        "bad": dict(t.bad_frames),
        "unknown": dict(t.unknown_ids),
        "other": t.other_nodes,
        "ignored": t.ignored_kinds,
        "frames": t.frames,
        "estops": t.estops,
    }


@settings(max_examples=300, deadline=None)
@given(
    frames=st.lists(st.tuples(frame(), st.integers(0, 3)), min_size=1, max_size=60),
    raw=st.booleans(),
)
def test_compiled_ingest_equals_the_generic_path(
    frames: list[tuple[tuple[int, bytes], int]], raw: bool
) -> None:
    fast, generic = FeedbackTable(NODES), FeedbackTable(NODES, compiled=False)
    direct = FeedbackTable(NODES)  # driven through its compiled functions one by one
    assert fast._fast and not generic._fast
    cycle = 0
    for (fid, data), gap in frames:
        cycle += gap  # several frames per cycle, and cycles with none
        for t in (fast, generic):
            if raw:
                t.ingest_raw(fid, data, cycle)
            else:
                t.ingest(can.Message(arbitration_id=fid, data=data, is_extended_id=False), cycle)
        direct.frames += 1
        fn = direct._fast.get(fid)
        taken = fn is not None and fn(data, cycle)
        if not taken:
            direct._use(fid, data, cycle)
        # the compiled path takes every good frame of its ID and nothing else
        assert taken == (fn is not None and _decodes(fid, data)), (fid, data.hex())
    assert _state(fast) == _state(generic) == _state(direct)


def _decodes(fid: int, data: bytes) -> bool:
    try:
        CODEC.decode(fid, data)
    except FrameError:
        return False
    return True


def test_every_feedback_id_of_the_table_is_compiled() -> None:
    """A DBC change that the compiler no longer understands must be seen, not fall back quietly."""
    t = FeedbackTable(NODES)
    want = {
        CODEC.frame_id(k, n)
        for n in NODES
        for k in (FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.FEEDBACK)
    }
    assert set(t._fast) == want


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=8, max_size=8), st.integers(1, 40), st.data())
def test_bit_fields_from_the_byte_locals_equal_the_big_int_shift(data, length, d) -> None:
    start = d.draw(st.integers(0, 64 - length))
    local = {f"b{k}": data[k] for k in range(8)}
    want = (int.from_bytes(data, "little") >> start) & ((1 << length) - 1)
    assert eval(_bits(start, length), {}, local) == want  # noqa: S307 - our generated code
