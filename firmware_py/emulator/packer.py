"""Fast packing of the drive's outgoing frames, compiled from the codec's DBC layouts.

The emulator sends two feedback frames per joint per millisecond; the codec's general encoder
validates every keyword, which costs more than the frame's physics. Here each frame's fields
are fixed once (order, bit position, scale) from the same DBC layouts, values are clamped to the
DBC ranges instead of raising, and a test checks the bytes equal the codec's.
"""

from __future__ import annotations

from firmware_py.protocol import Codec, FrameKind
from firmware_py.protocol.crc import crc_from, id_crc_state


class FramePacker:
    """Packs one message's signals, given positionally in the layout's order. A byte-aligned
    ``crc`` signal is not given: it is computed over the ID and the bytes before it."""

    def __init__(self, codec: Codec, kind: FrameKind, node: int = 0) -> None:
        lay = codec.layout(kind, node)
        self.frame_id = lay.frame_id
        self.dlc = lay.dlc
        self.is_fd = lay.is_fd
        self.crc_byte = lay.crc_byte
        self._crc0 = id_crc_state(lay.frame_id)  # the CRC register after the ID bytes
        sigs = [s for s in lay.signals if not (s.name == "crc" and lay.crc_byte is not None)]
        self.names = tuple(s.name for s in sigs)
        self._fields = tuple(
            (s.start, s.mask, s.scale, s.offset, s.minimum, s.maximum) for s in sigs
        )

    def pack(self, *values: float) -> bytes:
        """The payload; out-of-range values are clamped, NaN becomes the signal's zero."""
        raw = 0
        for (start, mask, scale, offset, lo, hi), v in zip(self._fields, values, strict=True):
            if v != v:
                v = 0.0 if lo <= 0.0 <= hi else lo
            elif v < lo:
                v = lo
            elif v > hi:
                v = hi
            raw |= (round((v - offset) / scale) & mask) << start  # as the codec rounds
        b = self.crc_byte
        if b is None:
            return raw.to_bytes(self.dlc, "little")
        body = (raw & ((1 << (8 * b)) - 1)).to_bytes(b, "little")
        tail = (raw >> (8 * (b + 1))).to_bytes(self.dlc - b - 1, "little")
        return body + bytes((crc_from(self._crc0, body),)) + tail
