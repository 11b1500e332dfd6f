"""fw-lint: check a DBC against what the firmware_py runtime needs from it.

The DBC is the single source of truth for every frame, so a mistake there becomes a wrong
current on a joint. This checks what the codec and the drives rely on: units on scaled
signals, ranges that fit the signal's bits, value tables for states and faults that match
the runtime's enums, alive counter and CRC on setpoints and feedback, IDs ordered so
arbitration gives EStop < Sync < Setpoint < Encoder < Current < DriveCommand < Status, no
overlapping signals, and DLCs that hold the signals. One line per problem; exit status 1 if
there are any.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

from firmware_py.protocol.codec import DEFAULT_DBC, Codec, FrameKind
from firmware_py.protocol.enums import ENUM_SIGNALS
from firmware_py.tools._common import ToolParser

EPILOG = """\
examples:
  fw-lint                            # the DBC bundled with the package (`firmware-py dbc`)
  fw-lint dbc/firmware_py.dbc        # the project's DBC: prints one OK line, exit 0
  fw-lint dbc/                       # every .dbc in a directory (what CI runs)
  fw-lint my_robot.dbc               # a user's DBC: one line per problem, exit 1

output: <file>: <message>[.<signal>]: <problem>
"""

# arbitration priority of each function: a lower rank must have lower IDs
PRIORITY = (
    FrameKind.ESTOP,
    FrameKind.SYNC,
    FrameKind.SETPOINT_ALL,
    FrameKind.SETPOINT_GROUP,
    FrameKind.SETPOINT,
    FrameKind.ENCODER,
    FrameKind.FEEDBACK,
    FrameKind.CURRENT,
    FrameKind.BRIDGE,
    FrameKind.COMMAND,
    FrameKind.STATUS,
)
# signals the runtime reads or writes, per function
REQUIRED = {
    FrameKind.ESTOP: ("action", "reason", "source", "counter"),
    FrameKind.SETPOINT: ("current", "mode", "counter", "crc"),
    FrameKind.SETPOINT_GROUP: ("current_1", "mode_1", "counter", "crc"),
    FrameKind.SETPOINT_ALL: ("current_1", "mode_1", "counter", "crc"),
    FrameKind.ENCODER: ("position", "velocity", "counter", "crc"),
    FrameKind.FEEDBACK: ("position", "velocity", "current", "counter", "crc"),
    FrameKind.CURRENT: ("current", "counter", "crc"),
    FrameKind.BRIDGE: ("voltage", "current", "counter", "crc"),
    FrameKind.COMMAND: ("command", "value"),
    FrameKind.STATUS: ("state", "fault_code", "crc_errors", "counter_errors"),
}
PER_JOINT = (FrameKind.SETPOINT, FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.STATUS)
MIN_COUNTER_BITS = 4  # the drive checks previous + 1 mod 16


@dataclass(frozen=True)
class Problem:
    where: str  # "Message" or "Message.signal"
    what: str
    order: int = 0  # frame ID, to print in bus order

    def line(self, path: str) -> str:
        return f"{path}: {self.where}: {self.what}"


def split_name(name: str) -> tuple[FrameKind | None, int]:
    """(kind, joint node); 0 for broadcasts and for group frames (SetpointGroup_Gk)."""
    if "_G" in name:
        base, node = name.rsplit("_G", 1)[0], "0"
    else:
        base, node = (name.rsplit("_J", 1) + ["0"])[:2] if "_J" in name else (name, "0")
    try:
        return FrameKind(base), int(node)
    except ValueError:
        return None, 0


def signal_bits(sig: Signal) -> set[int]:
    """The payload bit numbers a signal occupies (DBC numbering)."""
    if sig.byte_order == "little_endian":
        return set(range(sig.start, sig.start + sig.length))
    bits, pos = set(), sig.start
    for _ in range(sig.length):  # Motorola: walk from the MSB towards lower bits, byte-wise
        bits.add(pos)
        pos = pos - 1 if pos % 8 else pos + 15
    return bits


def _fmt(x: float) -> str:
    return f"{x:g}"


def check_signal(msg: Message, sig: Signal, kind: FrameKind | None) -> list[Problem]:
    where, out = f"{msg.name}.{sig.name}", []

    def bad(what: str) -> None:
        out.append(Problem(where, what, msg.frame_id))

    if sig.byte_order != "little_endian":
        bad("big-endian signal: the runtime's codec handles little-endian (Intel) only")
    scale, offset = float(sig.scale), float(sig.offset)
    if scale == 0:
        bad("scale factor is 0")
        return out
    if (not scale.is_integer() or offset != 0) and not sig.unit and not sig.choices:
        bad(f"no unit on a scaled physical signal (factor {_fmt(scale)}, offset {_fmt(offset)})")
    if sig.minimum is None or sig.maximum is None:
        bad("no range: give [min|max] so the codec can refuse impossible values")
    elif sig.minimum > sig.maximum:
        bad(f"range [{_fmt(sig.minimum)}|{_fmt(sig.maximum)}] has min above max")
    else:
        raw = sorted(((sig.minimum - offset) / scale, (sig.maximum - offset) / scale))
        if sig.is_signed:
            lo, hi, kind_txt = -(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1, "signed"
        else:
            lo, hi, kind_txt = 0, 2**sig.length - 1, "unsigned"
        if raw[0] < lo - 1e-6 or raw[1] > hi + 1e-6:
            bad(
                f"range [{_fmt(sig.minimum)}|{_fmt(sig.maximum)}] with factor {_fmt(scale)} "
                f"needs raw {math.floor(raw[0] + 1e-9)}..{math.ceil(raw[1] - 1e-9)}, which does "
                f"not fit {sig.length} {kind_txt} bits ({lo}..{hi})"
            )
    if kind is not None and (kind.value, sig.name) in ENUM_SIGNALS:
        enum = ENUM_SIGNALS[(kind.value, sig.name)]
        choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        if not choices:
            bad(f"no value table (VAL_): the runtime names these values {enum.__name__}")
        for member in enum if choices else ():
            name = member.name.lower()
            if member.value not in choices:
                bad(f"value table lacks {member.value} ({name!r})")
            elif choices[member.value] != name:
                have = choices[member.value]
                bad(f"value {member.value} is {have!r}, the runtime calls it {name!r}")
    return out


def check_message(msg: Message) -> list[Problem]:
    out: list[Problem] = []
    kind, node = split_name(msg.name)

    def bad(what: str, where: str = msg.name) -> None:
        out.append(Problem(where, what, msg.frame_id))

    if kind is None:
        names = ", ".join(k.value for k in PRIORITY)
        bad(f"not a firmware_py message name (expected one of {names}, with _J<node> per joint)")
    elif kind is FrameKind.SETPOINT_GROUP and not msg.name.rsplit("_G", 1)[1].isdigit():
        bad("a setpoint group needs a _G<group> suffix")
    elif kind is not FrameKind.SETPOINT_GROUP and (node == 0) != (
        kind in (FrameKind.ESTOP, FrameKind.SYNC, FrameKind.SETPOINT_ALL)
    ):
        bad("broadcasts are EStop, Sync and SetpointAll; every other message needs _J<node>")
    if msg.is_extended_frame or msg.frame_id > 0x7FF:
        bad(f"ID 0x{msg.frame_id:X} is 29-bit: the runtime uses classic 11-bit IDs")
    if getattr(msg, "is_fd", False):
        if msg.length not in (8, 12, 16, 20, 24, 32, 48, 64) and msg.length > 8:
            bad(f"length {msg.length} is not a CAN FD length (8..64 in the FD steps)")
    elif msg.length > 8:
        bad(f"DLC {msg.length}: a classic frame holds at most 8 bytes (mark it CAN FD)")
    bits = {s.name: signal_bits(s) for s in msg.signals}
    for s in msg.signals:
        out.extend(check_signal(msg, s, kind))
        top = max(bits[s.name], default=-1)
        if top >= 8 * msg.length:
            bad(f"reaches bit {top}, past the DLC of {msg.length} bytes", f"{msg.name}.{s.name}")
    for i, a in enumerate(msg.signals):
        for b in msg.signals[i + 1 :]:
            common = bits[a.name] & bits[b.name]
            if common:
                bad(
                    f"overlaps {b.name} in bits {min(common)}..{max(common)}",
                    f"{msg.name}.{a.name}",
                )
    if kind is not None:
        have = {s.name: s for s in msg.signals}
        for name in REQUIRED.get(kind, ()):
            if name not in have:
                what = {"counter": "alive counter", "crc": "CRC"}.get(name, "signal")
                bad(f"no {name!r} field: the runtime needs the {what}")
        if "counter" in have and have["counter"].length < MIN_COUNTER_BITS:
            bad(
                f"alive counter has {have['counter'].length} bits: at least {MIN_COUNTER_BITS}",
                f"{msg.name}.counter",
            )
        last_byte = (
            FrameKind.SETPOINT,
            FrameKind.SETPOINT_GROUP,
            FrameKind.ENCODER,
            FrameKind.CURRENT,
            FrameKind.BRIDGE,
        )
        if kind in last_byte and "crc" in have:
            crc = have["crc"]
            if crc.length != 8 or crc.start != 8 * (msg.length - 1) or crc.is_signed:
                bad(
                    "CRC must be the unsigned 8-bit last byte (CRC-8 over the ID and the bytes "
                    "before it)",
                    f"{msg.name}.crc",
                )
    return out


def check_database(db: Database) -> list[Problem]:
    out: list[Problem] = []
    by_id: dict[int, Message] = {}
    for m in db.messages:
        if m.frame_id in by_id:
            out.append(Problem(m.name, f"ID 0x{m.frame_id:03X} is also {by_id[m.frame_id].name}"))
        by_id[m.frame_id] = m
        out.extend(check_message(m))
    kinds = [(m, split_name(m.name)) for m in db.messages]
    rank = {k: i for i, k in enumerate(PRIORITY)}
    for m, (kind, _) in kinds:
        if kind is None:
            continue
        for other, (okind, _) in kinds:
            if okind is not None and rank[okind] < rank[kind] and other.frame_id > m.frame_id:
                out.append(
                    Problem(
                        m.name,
                        f"ID 0x{m.frame_id:03X} wins arbitration over {other.name} "
                        f"(0x{other.frame_id:03X}), which must have priority",
                        m.frame_id,
                    )
                )
                break
    present = {split_name(m.name) for m in db.messages}
    nodes = sorted({n for _, n in present if n})
    if (FrameKind.ESTOP, 0) not in present:
        out.append(Problem("EStop", "missing: every drive must hear the e-stop broadcast"))
    for n in nodes:
        for k in PER_JOINT:
            if (k, n) not in present:
                out.append(Problem(f"{k.value}_J{n}", f"missing: joint {n} needs it"))
    return sorted(out, key=lambda p: p.order)


def lint_file(path: Path) -> tuple[list[str], str]:
    """Problem lines, and the OK summary (used when there are none)."""
    try:
        db = cantools.database.load_file(str(path), strict=False)
    except Exception as e:  # cantools raises parse errors of several types
        return [
            f"{path}: cannot parse: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
        ], ""
    lines = [p.line(str(path)) for p in check_database(db)]
    if not lines:
        try:
            Codec(path)  # the runtime's own loader, strict, must accept it too
        except Exception as e:
            lines.append(f"{path}: codec refuses it: {e}")
    nodes = sorted({n for m in db.messages if (n := split_name(m.name)[1])})
    n_sig = sum(len(m.signals) for m in db.messages)
    joints = f"joints {nodes[0]}-{nodes[-1]}" if nodes else "no joints"
    return lines, f"{path}: OK: {len(db.messages)} messages, {n_sig} signals, {joints}"


def main(argv: list[str] | None = None) -> int:
    p = ToolParser(prog="fw-lint", description=__doc__, epilog=EPILOG)
    p.add_argument(
        "paths",
        nargs="*",
        type=Path,
        help="DBC files or directories of them (default: the bundled DBC)",
    )
    a = p.parse_args(argv)
    files: list[Path] = []
    for path in a.paths or [DEFAULT_DBC]:
        if path.is_dir():
            found = sorted(path.glob("*.dbc"))
            if not found:
                p.error(f"{path}: no .dbc files")
            files.extend(found)
        elif path.exists():
            files.append(path)
        else:
            p.error(f"{path}: no such file")
    status = 0
    for f in files:
        problems, summary = lint_file(f)
        for line in problems:
            print(line)
        if problems:
            status = 1
        else:
            print(summary)
    return status


if __name__ == "__main__":
    sys.exit(main())
