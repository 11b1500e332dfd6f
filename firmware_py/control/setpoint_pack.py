"""The loop's setpoint encoder: the setpoint layout is read from the DBC once (through the
codec) and each frame is then a few integer operations and the CRC, about a third of the cost
of the generic ``Codec.setpoint``. A property test checks both give the same bytes."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import can

from firmware_py.protocol import Codec, FrameKind
from firmware_py.protocol.crc import CRC8_TABLE, crc_from, id_crc_state


class SetpointPacker:
    def __init__(self, codec: Codec, nodes: tuple[int, ...]) -> None:
        self._plan: dict[
            int, tuple[int, float, float, int, int, int, float, float, int, int, int, int]
        ] = {}
        for n in nodes:
            lay = codec.layout(FrameKind.SETPOINT, n)
            sig = {s.name: s for s in lay.signals}
            cur, mode, ctr, crc = sig["current"], sig["mode"], sig["counter"], sig["crc"]
            if lay.dlc != 4 or crc.start != 24 or crc.length != 8:
                raise ValueError(f"{lay.name}: expected a 4-byte frame with the CRC in byte 3")
            if max(s.start + s.length for s in (cur, mode, ctr)) > 24:
                raise ValueError(f"{lay.name}: current, mode and counter must fit bytes 0..2")
            self._plan[n] = (
                lay.frame_id,
                cur.scale,
                cur.offset,
                cur.start,
                cur.mask,
                mode.start,
                cur.minimum,
                cur.maximum,
                ctr.start,
                mode.mask,
                ctr.mask,
                id_crc_state(lay.frame_id),
            )

    def message(self, node: int, current: float, mode: int, counter: int) -> can.Message:
        """The setpoint frame; a current outside the DBC's range is clamped to it."""
        fid, data = self.payload(node, current, mode, counter)
        return can.Message(arbitration_id=fid, is_extended_id=False, data=data, check=False)

    def payload(self, node: int, current: float, mode: int, counter: int) -> tuple[int, bytes]:
        """(ID, payload) of the setpoint frame, for the raw SocketCAN path."""
        plan = self._plan[node]
        fid, scale, offset, start, mask, m_start, lo, hi, c_start, m_mask, c_mask, crc0 = plan
        if current < lo:
            current = lo
        elif current > hi:
            current = hi
        raw = (round((current - offset) / scale) & mask) << start
        raw |= (mode & m_mask) << m_start | (counter & c_mask) << c_start
        body = raw.to_bytes(3, "little")
        return fid, body + bytes((crc_from(crc0, body),))


LAYOUTS = ("separate", "packed", "fd")


class GroupPacker:
    """Setpoints of several joints per frame, as ``layout`` says: ``packed`` sends one classic
    ``SetpointGroup_Gk`` per group of three nodes in use, ``fd`` one CAN FD ``SetpointAll``.
    Each frame has its own alive counter and its CRC; slots of unused nodes say disable, 0 A.
    The field plan (bit positions, scales, ranges) is read from the DBC once."""

    def __init__(self, codec: Codec, nodes: tuple[int, ...], layout: str) -> None:
        if layout not in ("packed", "fd"):
            raise ValueError(f"layout {layout!r}: GroupPacker packs 'packed' or 'fd'")
        self.layout = layout
        # per frame: (layout, [(node, slot current field, slot mode field)], crc byte)
        self.frames: list[tuple[int, int, bool, list[tuple[int, tuple, int]], int]] = []
        self._masks: list[int] = []
        lays = []
        if layout == "fd":
            lays.append((codec.layout(FrameKind.SETPOINT_ALL), nodes, 1))
        else:
            for g in sorted({(n - 1) // 3 + 1 for n in nodes}):
                lays.append((codec.layout(FrameKind.SETPOINT_GROUP, g), nodes, 3 * (g - 1) + 1))
        for lay, use, first in lays:
            sig = {s.name: s for s in lay.signals}
            slots = []
            for n in use:
                slot = n - first + 1
                cur, mode = sig.get(f"current_{slot}"), sig.get(f"mode_{slot}")
                if cur is None or mode is None:
                    continue
                slots.append(
                    (
                        n,
                        (cur.start, cur.mask, cur.scale, cur.offset, cur.minimum, cur.maximum),
                        mode.start,
                    )
                )
            ctr = sig["counter"]
            if lay.crc_byte is None:
                raise ValueError(f"{lay.name}: no byte-aligned 8-bit CRC")
            self.frames.append((lay.frame_id, lay.dlc, lay.is_fd, slots, ctr.start))
            self._masks.append(ctr.mask)
        # per frame: (CRC byte, CRC register after the ID, zero padding after the CRC)
        self._tail = [
            (lay.crc_byte, id_crc_state(lay.frame_id), bytes(lay.dlc - lay.crc_byte - 1))
            for lay, _, _ in lays
        ]
        self.counters = [0] * len(self.frames)
        self._fn = self._compile()
        self._reused = [
            can.Message(
                arbitration_id=fid,
                is_extended_id=False,
                is_fd=fd,
                bitrate_switch=fd,
                data=bytearray(dlc),
                check=False,
            )
            for fid, dlc, fd, _, _ in self.frames
        ]
        self._refill = self._compile(self._reused)

    def payloads(self, currents: Mapping[int, float], mode: int) -> list[tuple[int, bool, bytes]]:
        """(ID, is_fd, payload) per frame; currents outside a slot's range are clamped.
        Straight-line code generated from the plan (``_compile``); ``payloads_loop`` is the
        same computation as a loop, which a property test holds it to."""
        return self._fn(currents, mode)  # type: ignore[no-any-return]

    def payloads_loop(
        self, currents: Mapping[int, float], mode: int
    ) -> list[tuple[int, bool, bytes]]:
        """``payloads`` as a loop over the plan: the reference the compiled code is held to."""
        out = []
        counters, masks, tail = self.counters, self._masks, self._tail
        m = mode & 1
        for k, (fid, _, fd, slots, c_start) in enumerate(self.frames):
            c = counters[k] = (counters[k] + 1) & masks[k]
            raw = c << c_start
            for node, (start, mask, scale, offset, lo, hi), m_start in slots:
                i = currents.get(node, 0.0)
                if i < lo:
                    i = lo
                elif i > hi:
                    i = hi
                raw |= (round((i - offset) / scale) & mask) << start | m << m_start
            b, crc, pad = tail[k]
            body = raw.to_bytes(b, "little")
            for x in body:
                crc = CRC8_TABLE[crc ^ x]
            out.append((fid, fd, body + bytes((crc ^ 0xFF,)) + pad))
        return out

    def _compile(self, into: list[can.Message] | None = None) -> Callable[..., object]:
        """One function for every frame of the plan: no loop over frames or slots, the plan's
        numbers as constants, the CRC unrolled from the ID's register, the CRC byte and the
        zero padding put in with the body in one ``to_bytes``. It returns the payloads, or,
        given ``into`` (a Message per frame), writes them into those and returns the list."""
        ns: dict[str, object] = {"T": CRC8_TABLE, "K": self.counters, "round": round, "M": into}
        lines = ["def payloads(currents, m):", "    get = currents.get", "    m &= 1"]
        made = []
        for k, (fid, dlc, fd, slots, c_start) in enumerate(self.frames):
            b, crc0, _ = self._tail[k]
            mbits = 0
            for _, _, m_start in slots:
                mbits |= 1 << m_start
            lines += [
                f"    c = K[{k}] = (K[{k}] + 1) & {self._masks[k]}",
                f"    raw = c << {c_start} | m * {mbits}",
            ]
            for s, (node, (start, mask, scale, offset, lo, hi), _) in enumerate(slots):
                v = f"{k}_{s}"
                ns[f"LO{v}"], ns[f"HI{v}"], ns[f"SC{v}"], ns[f"OF{v}"] = lo, hi, scale, offset
                lines += [
                    f"    i = get({node}, 0.0)",
                    f"    if i < LO{v}:",
                    f"        i = LO{v}",
                    f"    elif i > HI{v}:",
                    f"        i = HI{v}",
                    # i - 0.0 is i bit for bit (-0.0 too): the subtraction only where it counts
                    f"    raw |= (round({'i' if offset == 0.0 else f'(i - OF{v})'} / SC{v}) & "
                    f"{mask}) << {start}",
                ]
            c = str(crc0)
            for x in range(b):
                c = f"T[{c} ^ x{x}]"
            lines.append(
                f"    {', '.join(f'x{x}' for x in range(b))}, = raw.to_bytes({b}, 'little')"
            )
            lines.append(f"    c = {c}")
            payload = f"(raw | (c ^ 255) << {8 * b}).to_bytes({dlc}, 'little')"
            if into is None:
                lines.append(f"    p{k} = {payload}")
                made.append(f"({fid}, {fd}, p{k})")
            else:
                ns[f"D{k}"] = into[k].data
                lines.append(f"    D{k}[:] = {payload}")
        lines.append(f"    return [{', '.join(made)}]" if into is None else "    return M")
        exec("\n".join(lines), ns)  # noqa: S102 - source built above from the DBC layout
        return ns["payloads"]  # type: ignore[return-value]

    def messages(self, currents: Mapping[int, float], mode: int) -> list[can.Message]:
        """The frames as new ``can.Message`` objects."""
        return [
            can.Message(
                arbitration_id=fid,
                is_extended_id=False,
                is_fd=fd,
                bitrate_switch=fd,
                data=data,
                check=False,
            )
            for fid, fd, data in self.payloads(currents, mode)
        ]

    def refill(self, currents: Mapping[int, float], mode: int) -> list[can.Message]:
        """The frames in the same ``can.Message`` objects every call, payloads written in
        place: for a bus that copies or serialises a frame in ``send`` and keeps nothing
        (the caller decides; a recorder keeps the objects it is given)."""
        return self._refill(currents, mode)  # type: ignore[no-any-return]

    def limits(self) -> dict[int, float]:
        """The largest current magnitude each node's slot can carry [A]."""
        return {n: min(-f[4], f[5]) for _, _, _, slots, _ in self.frames for n, f, _ in slots}
