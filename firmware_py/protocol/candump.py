"""candump's text formats, its filter syntax, and the DBC meaning of a frame.

Field engineers read CAN traffic as can-utils prints it, so our tools print exactly the same
characters: the default ``  vcan0  101   [8]  00 11 ...`` line, the ``-L`` log line
``(1436509052.249713) vcan0 101#0011...`` and the ``-t a|d|z|A`` timestamp styles. Timestamps
are carried as integer nanoseconds: a float epoch time cannot hold microseconds and
nanoseconds exactly, and a one-microsecond difference would break byte-for-byte equality.

The annotator adds what a frame means to the runtime (joint, message, signals with units) and
flags what the drive or the controller would reject: bad CRC, stale alive counter, unknown ID,
wrong DLC, value outside the DBC's range.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

import can
import cantools

from firmware_py.protocol.codec import Codec, FrameError, FrameKind, MessageLayout

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x000007FF
CAN_ERR_MASK = 0x1FFFFFFF

TIMESTAMP_STYLES = ("a", "d", "z", "A")


# --- timestamps ---------------------------------------------------------------------------
def timestamp_ns(msg: can.Message) -> int:
    """Integer nanoseconds of a python-can timestamp, exact for microsecond sources (log
    files, candump): float seconds are first rounded to the microsecond they came from."""
    return round(msg.timestamp * 1e6) * 1000


class TimestampFormatter:
    """candump's timestamp prefix, including the trailing space; "" when style is None.

    'a' absolute, 'A' absolute with local date, 'z' since the first frame, 'd' since the
    previous frame. Without ``use_ns`` candump works in whole microseconds, truncated."""

    def __init__(self, style: str | None, use_ns: bool = False) -> None:
        if style is not None and style not in TIMESTAMP_STYLES:
            raise ValueError(f"unknown timestamp style {style!r}: use a, d, z or A")
        self.style = style
        self.use_ns = use_ns
        self._last: int | None = None

    def __call__(self, ts_ns: int) -> str:
        style = self.style
        if style is None:
            return ""
        if not self.use_ns:
            ts_ns -= ts_ns % 1000
        sec, nsec = divmod(ts_ns, 1_000_000_000)
        frac = f"{nsec:09d}" if self.use_ns else f"{nsec // 1000:06d}"
        if style == "a":
            return f"({sec:010d}.{frac}) "
        if style == "A":
            return f"({time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(sec))}.{frac}) "
        if self._last is None:
            self._last = ts_ns
        diff = max(ts_ns - self._last, 0)
        if style == "d":
            self._last = ts_ns
        dsec, dnsec = divmod(diff, 1_000_000_000)
        dfrac = f"{dnsec:09d}" if self.use_ns else f"{dnsec // 1000:06d}"
        return f"({dsec:03d}.{dfrac}) "


# --- frame text -----------------------------------------------------------------------------
def _id_text(msg: can.Message) -> str:
    if msg.is_error_frame:
        return f"{(msg.arbitration_id & CAN_ERR_MASK) | CAN_ERR_FLAG:08X}"
    if msg.is_extended_id:
        return f"{msg.arbitration_id & CAN_EFF_MASK:08X}"
    return f"{msg.arbitration_id & CAN_SFF_MASK:03X}"


def _fd_flags(msg: can.Message) -> int:
    return (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0) | 4


def format_log_frame(msg: can.Message) -> str:
    """The compact frame of candump -L and cansend: ``101#0011``, ``101#R``, ``101##4AA``."""
    ident = _id_text(msg)
    if msg.is_remote_frame and not msg.is_fd:
        dlc = msg.dlc
        return f"{ident}#R" + (f"{dlc:X}" if 0 < dlc <= 8 else "")
    if msg.is_fd:
        return f"{ident}##{_fd_flags(msg) & 0xF:X}{bytes(msg.data).hex().upper()}"
    return f"{ident}#{bytes(msg.data).hex().upper()}"


def format_long_frame(msg: can.Message, indent_sff: bool = False) -> str:
    """candump's default frame text: ID, ``[len]`` and spaced hex bytes. ``indent_sff`` pads
    11-bit IDs to the width of 29-bit ones, as candump does once it has seen a 29-bit frame."""
    ident = _id_text(msg)
    if indent_sff and len(ident) == 3:
        ident = "     " + ident
    data = bytes(msg.data)
    hexes = "".join(f" {b:02X}" for b in data)
    if msg.is_fd:
        return f"{ident}  [{len(data):02d}] {hexes}"
    if msg.is_remote_frame:
        return f"{ident}   [{msg.dlc}]  remote request"
    text = f"{ident}   [{len(data)}] {hexes}"
    if msg.is_error_frame:
        text += " " * (3 * (8 - len(data)) + 3) + "ERRORFRAME"
    return text


class CandumpFormatter:
    """Turns frames into candump lines: the default layout or, with ``log``, the -L layout.

    Holds what candump keeps between frames: the previous timestamp for -t d/z, and whether a
    29-bit frame has been seen (11-bit IDs are indented from then on)."""

    def __init__(
        self,
        timestamp: str | None = None,
        log: bool = False,
        use_ns: bool = False,
        width: int = 0,
        extra: bool = False,
    ) -> None:
        if log:  # -L always stamps; only absolute and zero-based make sense in a log
            timestamp = timestamp if timestamp == "z" else "a"
        self.log = log
        self.stamp = TimestampFormatter(timestamp, use_ns)
        self.width = width
        self.extra = extra  # candump -x: RX/TX direction (and CAN FD's BRS/ESI flags)
        self._indent_sff = False

    def line(self, msg: can.Message, ts_ns: int, channel: str) -> str:
        if msg.is_extended_id or msg.is_error_frame:
            self._indent_sff = True
        stamp = self.stamp(ts_ns)
        if self.log:
            tail = (" R" if msg.is_rx else " T") if self.extra else ""
            return f"{stamp}{channel:>{self.width}} {format_log_frame(msg)}{tail}"
        info = ""
        if self.extra:
            fd = (
                ("B" if msg.bitrate_switch else "-")
                + " "
                + ("E" if msg.error_state_indicator else "-")
            )
            info = f"  {'RX' if msg.is_rx else 'TX'} {fd}"
        frame = format_long_frame(msg, self._indent_sff)
        return f" {stamp} {channel:>{self.width}}{info}  {frame}"


_LOG_LINE = re.compile(r"^\((\d+)\.(\d+)\)\s+(\S+)\s+([0-9A-Fa-f]+)#(#?)(\S*)")


def parse_log_line(line: str) -> tuple[int, str, can.Message]:
    """Parse a candump -L line into (timestamp ns, channel, message)."""
    m = _LOG_LINE.match(line.strip())
    if not m:
        raise ValueError(f"not a candump log line: {line.strip()!r}")
    sec, frac, channel, ident, fd, rest = m.groups()
    ts_ns = int(sec) * 1_000_000_000 + int(frac.ljust(9, "0")[:9])
    extended = len(ident) == 8
    can_id = int(ident, 16)
    kwargs: dict = {
        "timestamp": ts_ns / 1e9,
        "channel": channel,
        "is_extended_id": extended,
        "arbitration_id": can_id & (CAN_EFF_MASK if extended else CAN_SFF_MASK),
    }
    if extended and can_id & CAN_ERR_FLAG:
        kwargs["is_error_frame"] = True
        kwargs["arbitration_id"] = can_id & CAN_ERR_MASK
    if fd:
        flags = int(rest[0], 16)
        kwargs.update(
            is_fd=True, bitrate_switch=bool(flags & 1), error_state_indicator=bool(flags & 2)
        )
        kwargs["data"] = bytes.fromhex(rest[1:])
    elif rest[:1] in ("R", "r"):
        kwargs.update(is_remote_frame=True, dlc=int(rest[1:2] or "0", 16))
    else:
        kwargs["data"] = bytes.fromhex(rest)
    return ts_ns, channel, can.Message(**kwargs)


# --- filters --------------------------------------------------------------------------------
@dataclass(frozen=True)
class IdFilter:
    """One candump filter: ``id:mask`` matches when rx & mask == id & mask, ``id~mask`` when
    they differ. An 8-digit ID selects 29-bit frames, as in candump."""

    can_id: int
    mask: int
    inverted: bool = False

    def matches(self, raw_id: int) -> bool:
        hit = (raw_id & self.mask) == (self.can_id & self.mask)
        return hit != self.inverted


@dataclass
class FrameFilter:
    """candump's filter set for one interface: any filter matching admits a frame (or all of
    them, after ``j``); no filter admits everything."""

    filters: list[IdFilter] = field(default_factory=list)
    join: bool = False

    def matches(self, msg: can.Message) -> bool:
        if not self.filters:
            return True
        raw = raw_can_id(msg)
        hits = (f.matches(raw) for f in self.filters)
        return all(hits) if self.join else any(hits)


def raw_can_id(msg: can.Message) -> int:
    """The Linux can_id: the ID plus the EFF and RTR flag bits."""
    raw = msg.arbitration_id & (CAN_EFF_MASK if msg.is_extended_id else CAN_SFF_MASK)
    if msg.is_extended_id:
        raw |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        raw |= CAN_RTR_FLAG
    return raw


_FILTER = re.compile(r"^([0-9A-Fa-f]{1,8})([:~])([0-9A-Fa-f]{1,8})$")


def parse_filters(items: list[str]) -> FrameFilter:
    """Parse candump filter items (``101:7FF``, ``200~700``, ``j``); raises ValueError.
    Error-frame masks (``#mask``) are accepted: error frames are always shown."""
    out = FrameFilter()
    for item in items:
        item = item.strip()
        if not item:
            continue
        if item in ("j", "J"):
            out.join = True
            continue
        if item.startswith("#"):
            int(item[1:], 16)  # validated, error frames pass regardless
            continue
        m = _FILTER.match(item)
        if not m:
            raise ValueError(f"bad filter {item!r}: use <can_id>:<can_mask> or <can_id>~<can_mask>")
        ident, op, mask = m.groups()
        can_id = int(ident, 16)
        if len(ident) == 8:
            can_id |= CAN_EFF_FLAG
        out.filters.append(IdFilter(can_id, int(mask, 16), op == "~"))
    return out


def parse_channel_spec(spec: str) -> tuple[str, FrameFilter]:
    """Split candump's ``vcan0,101:7FF,200~700`` into the channel and its filters."""
    name, *items = spec.split(",")
    if not name:
        raise ValueError(f"no interface name in {spec!r}")
    return name, parse_filters(items)


# --- meaning --------------------------------------------------------------------------------
FLAG_UNKNOWN_ID = "unknown_id"
FLAG_BAD_CRC = "bad_crc"
FLAG_STALE_COUNTER = "stale_counter"
FLAG_BAD_DLC = "bad_dlc"
FLAG_RANGE = "out_of_range"

_REASON_FLAG = {"crc": FLAG_BAD_CRC, "dlc": FLAG_BAD_DLC, "range": FLAG_RANGE}


@dataclass(frozen=True)
class SignalValue:
    name: str
    value: float
    unit: str
    label: str | None  # the VAL_ table's name for the value, if any
    integer: bool = False  # integer scale and offset: printed as an int, as cantools does

    def text(self) -> str:
        """``name: value unit``, character for character what ``cantools decode`` prints."""
        if self.label is not None:
            return f"{self.name}: {self.label}"
        v = int(self.value) if self.integer else self.value
        return f"{self.name}: {v}" + (f" {self.unit}" if self.unit else "")


@dataclass(frozen=True)
class Annotation:
    """What a frame means: which joint, which message, its signals and what is wrong."""

    message: str | None
    kind: FrameKind | None
    joint: int
    signals: tuple[SignalValue, ...]
    flags: tuple[str, ...]

    def values(self) -> dict[str, float]:
        return {s.name: s.value for s in self.signals}

    def text(self) -> str:
        if self.message is None:
            return "unknown ID" + "".join(f" !{f}" for f in self.flags if f != FLAG_UNKNOWN_ID)
        who = f"J{self.joint} " if self.joint else ""
        sig = ", ".join(s.text() for s in self.signals)
        flags = "".join(f" !{f}" for f in self.flags)
        return f"{who}{self.message}({sig}){flags}"


class FrameAnnotator:
    """Decodes frames with the project's codec and keeps the per-ID state that a stale counter
    needs: a counter must advance by exactly one from the previous frame of the same ID."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._last_counter: dict[int, int] = {}

    def annotate(self, msg: can.Message) -> Annotation:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            return Annotation(None, None, 0, (), (FLAG_UNKNOWN_ID,))
        layout = self.codec.by_id.get(msg.arbitration_id)
        if layout is None:
            return Annotation(None, None, 0, (), (FLAG_UNKNOWN_ID,))
        flags: list[str] = []
        data = bytes(msg.data)
        try:
            values = self.codec.decode(msg.arbitration_id, data).values
        except FrameError as e:
            flags.append(_REASON_FLAG.get(e.reason, e.reason))
            values = self._lenient_values(layout, data) if e.reason != "dlc" else {}
        sigs = tuple(
            SignalValue(
                s.name,
                values[s.name],
                s.unit,
                (s.choices or {}).get(int(values[s.name])) if s.choices else None,
                s.scale.is_integer() and s.offset.is_integer(),
            )
            for s in layout.signals
            if s.name in values
        )
        if "counter" in values:
            counter_sig = next(s for s in layout.signals if s.name == "counter")
            if self._counter_stale(msg.arbitration_id, int(values["counter"]), counter_sig.mask):
                flags.append(FLAG_STALE_COUNTER)
        return Annotation(layout.name, layout.kind, layout.node, sigs, tuple(flags))

    def _counter_stale(self, frame_id: int, counter: int, mask: int) -> bool:
        prev = self._last_counter.get(frame_id)
        self._last_counter[frame_id] = counter
        return prev is not None and counter != (prev + 1) & mask

    def _lenient_values(self, layout: MessageLayout, data: bytes) -> dict[str, float]:
        """Values of a frame the codec refuses (bad CRC, out of range), through cantools."""
        try:
            decoded = self.codec.db.decode_message(
                layout.frame_id, data, decode_choices=False, scaling=True
            )
        except (cantools.database.DecodeError, ValueError, KeyError):
            return {}
        return {k: float(v) for k, v in decoded.items()}  # type: ignore[arg-type]
