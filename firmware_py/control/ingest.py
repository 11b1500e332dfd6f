"""Compiled ingest (issue 11): one straight-line function per feedback ID of the table's joints,
generated from the DBC layout, that checks the DLC, the CRC (unrolled, the ID's share of it
precomputed), extracts and range-checks every field and writes the joint's slots, without the
generic path's dict of values, ``Decoded`` tuple and kind dispatch.

A compiled function takes only frames that are entirely good; for anything else (wrong DLC,
CRC, a value outside the DBC's range) it returns False and the table's generic path decodes
the frame again and counts it by reason, so the counters cannot differ. A property test feeds
both paths the same random frames and compares every slot and counter.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from firmware_py.protocol import FrameKind, MessageLayout
from firmware_py.protocol.codec import RANGE_TOLERANCE
from firmware_py.protocol.crc import CRC8_TABLE, id_crc_state

if TYPE_CHECKING:
    from firmware_py.control.feedback import FeedbackTable, JointFeedback

IngestFn = Callable[[bytes | bytearray, int], bool]

# the alive counter's modulo per feedback kind (the generic path uses the same table)
COUNTER_MODULO = {
    FrameKind.ENCODER: 256,
    FrameKind.CURRENT: 256,
    FrameKind.FEEDBACK: 16,
    FrameKind.BRIDGE: 256,
}
# kinds the compiled ingest knows (a Bridge frame, a few per second, takes the generic path)
COMPILED = (FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.FEEDBACK)

# what each kind stores, after the counter advanced: (signal, slot) pairs
_STORE = {
    FrameKind.CURRENT: (
        ("current", "current"),
        ("bus_voltage", "bus_voltage"),
        ("temperature", "temp"),
    ),
    FrameKind.FEEDBACK: (("current", "current"),),
}


def _bits(start: int, length: int) -> str:
    """The unsigned value of bits start..start+length-1 (little-endian, as ``int.from_bytes(
    data, 'little') >> start & mask``) from the byte locals b0, b1, ...: small-int operations
    on the bytes it spans instead of shifts of a 56- or 64-bit int (about half the cost)."""
    parts = []
    bit, end = start, start + length
    while bit < end:
        k, lo = divmod(bit, 8)
        take = min(8 - lo, end - bit)
        e = f"b{k}" if lo == 0 else f"(b{k} >> {lo})"
        if lo + take < 8:  # the field ends inside this byte: the bits above are not ours
            e = f"({e} & {(1 << take) - 1})"
        if bit > start:
            e = f"({e} << {bit - start})"
        parts.append(e)
        bit += take
    return f"({' | '.join(parts)})"


def compile_ingest(
    table: FeedbackTable, layout: MessageLayout, joint: JointFeedback, never: int
) -> IngestFn | None:
    """The fast ingest of one feedback ID for ``joint``, or None when the layout is not one
    this compiler knows (the generic path then takes every frame of it)."""
    kind = layout.kind
    if kind not in COMPILED or layout.crc_byte is None:
        return None
    names = {s.name for s in layout.signals}
    need = {"counter", "crc"} | ({"position", "velocity"} if kind != FrameKind.CURRENT else set())
    need |= {sig for sig, _ in _STORE.get(kind, ())}
    if not need <= names:
        return None
    b = layout.crc_byte
    # the bytes up to the CRC as locals, the CRC as one expression from the ID's register
    crc = "C0"
    for k in range(b):
        crc = f"T[{crc} ^ b{k}]"
    lines = [
        "def ingest(data, cycle):",
        f"    if len(data) != {layout.dlc}:",
        "        return False",
        f"    {', '.join(f'b{k}' for k in range(layout.dlc))}, = data",
        f"    if {crc} ^ 255 != b{b}:",
        "        return False",
    ]
    consts: dict[str, object] = {"T": CRC8_TABLE, "C0": id_crc_state(layout.frame_id)}
    direct_counter = False
    for k, s in enumerate(layout.signals):
        if s.name == "crc":
            continue
        r = _bits(s.start, s.length)
        r_lo, r_hi = 0, s.mask
        if s.signed:  # two's complement without a branch: (r ^ sign) - sign
            sign = 1 << (s.length - 1)
            r = f"(({r} ^ {sign}) - {sign})"
            r_lo, r_hi = -sign, sign - 1
        if s.name == "counter" and s.scale == 1.0 and s.offset == 0.0:
            lines.append(f"    counter = {r}")  # int(r * 1.0 + 0.0) is r
            direct_counter = True
            value = "counter"
        else:
            # r * scale + 0.0 is r * scale bit for bit when the scale is positive (an int r
            # of 0 gives +0.0 either way): the add is left out then
            consts[f"sc{k}"], consts[f"of{k}"] = s.scale, s.offset
            add = "" if s.offset == 0.0 and s.scale > 0.0 else f" + of{k}"
            lines.append(f"    s_{s.name} = {r} * sc{k}{add}")
            value = f"s_{s.name}"
        lt, ht = s.minimum - RANGE_TOLERANCE, s.maximum + RANGE_TOLERANCE
        ends = (r_lo * s.scale + s.offset, r_hi * s.scale + s.offset)
        if not (lt <= min(ends) and max(ends) <= ht):  # else no raw value can leave the range
            consts[f"lt{k}"], consts[f"ht{k}"] = lt, ht
            lines += [f"    if not lt{k} <= {value} <= ht{k}:", "        return False"]
    modulo = COUNTER_MODULO[kind]
    attr = "current_counter" if kind == FrameKind.CURRENT else "encoder_counter"
    lines += [
        *(() if direct_counter else ("    counter = int(s_counter)",)),
        f"    last = j.{attr}",
        "    step = 1",
        "    if last >= 0:",
        f"        step = (counter - last) % {modulo}",
        f"        if step == 0 or step > {modulo // 2}:",
        "            j.repeated += 1",
        "            tbl.bad_frames['stale_counter'] += 1",
        "            return True",
        "        j.skipped += step - 1",
        f"    j.{attr} = counter",
    ]
    if kind != FrameKind.CURRENT:  # q, q̇ and the fastest change since the last check
        lines += [
            "    if j.encoder_cycle != NEVER:",
            "        dt = step / FB_HZ",  # max(step / FB_HZ, cycles / CY_HZ), inline
            "        d2 = (cycle - j.encoder_cycle) / CY_HZ",
            "        if d2 > dt:",
            "            dt = d2",
            "        r = abs(s_position - j.q) / dt",
            "        if r > j.q_rate:",
            "            j.q_rate = r",
            "        r = abs(s_velocity - j.qd) / dt",
            "        if r > j.qd_rate:",
            "            j.qd_rate = r",
            "        j.frozen = j.frozen + step if s_position == j.q else 0",
            "    j.encoder_steps += step",
            "    j.q = s_position",
            "    j.qd = s_velocity",
        ]
    for sig, slot in _STORE.get(kind, ()):
        lines.append(f"    j.{slot} = s_{sig}")
    if kind == FrameKind.ENCODER:
        lines.append("    j.encoder_cycle = cycle")
    elif kind == FrameKind.CURRENT:
        lines.append("    j.current_cycle = cycle")
    else:
        lines.append("    j.encoder_cycle = j.current_cycle = cycle")
    lines.append("    return True")
    namespace: dict[str, object] = {**consts, "j": joint, "tbl": table, "NEVER": never}
    namespace.update(FB_HZ=table.feedback_hz, CY_HZ=table.cycle_hz)
    exec("\n".join(lines), namespace)  # noqa: S102 - source built above from the DBC layout
    return namespace["ingest"]  # type: ignore[return-value]
