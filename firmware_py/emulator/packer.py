"""Fast packing of the drive's outgoing frames, compiled from the codec's DBC layouts.

The emulator sends two feedback frames per joint per millisecond; the codec's general encoder
validates every keyword, which costs more than the frame's physics. Here each frame's fields
are fixed once (order, bit position, scale) from the same DBC layouts, values are clamped to the
DBC ranges instead of raising, and a test checks the bytes equal the codec's.
"""

from __future__ import annotations

from collections.abc import Callable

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
        self.pack = self._compile()  # type: ignore[method-assign]

    def _compile(self) -> Callable[..., bytes]:
        """``pack`` with this layout's fields unrolled and its constants inlined: the same
        operations in the same order, so the same bytes (a test compares it with ``pack``),
        without the loop, the tuple unpacking and the attribute reads per frame."""
        args = [f"v{k}" for k in range(len(self._fields))]
        lines = ["def pack(*values):", f"    {', '.join(args) + ','} = values" if args else ""]
        lines.append("    raw = 0")

        def c(x: float) -> str:  # the constant as Python reads it back, exactly
            return repr(float(x)) if isinstance(x, float) else repr(int(x))

        for a, (start, mask, scale, offset, lo, hi) in zip(args, self._fields, strict=True):
            zero = c(0.0 if lo <= 0.0 <= hi else lo)
            lo, hi, scale, offset = c(lo), c(hi), c(scale), c(offset)  # type: ignore[assignment]
            lines += [
                f"    if {a} != {a}:",
                f"        {a} = {zero}",
                f"    elif {a} < {lo}:",
                f"        {a} = {lo}",
                f"    elif {a} > {hi}:",
                f"        {a} = {hi}",
                f"    raw |= (round(({a} - {offset}) / {scale}) & {mask}) << {start}",
            ]
        b = self.crc_byte
        if b is None:
            lines.append(f"    return raw.to_bytes({self.dlc}, 'little')")
        else:
            lines += [
                f"    body = (raw & {(1 << (8 * b)) - 1}).to_bytes({b}, 'little')",
                f"    tail = (raw >> {8 * (b + 1)}).to_bytes({self.dlc - b - 1}, 'little')",
                f"    return body + bytes((crc_from({self._crc0}, body),)) + tail",
            ]
        env: dict[str, object] = {"crc_from": crc_from}
        exec("\n".join(lines), env)  # noqa: S102 - our own layout's numbers, nothing read in
        return env["pack"]  # type: ignore[return-value]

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
