"""A fast frame codec compiled from the DBC.

cantools parses the DBC (the single source of truth) once; this module turns each message into
a flat list of integer bit fields, so encode and decode cost a few microseconds instead of the
tens that cantools' general path takes. A property test checks that both agree bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import NamedTuple

import can
import cantools

from firmware_py.protocol.crc import frame_crc

DEFAULT_DBC = Path(__file__).resolve().parent / "firmware_py.dbc"


class FrameKind(StrEnum):
    """The function of a frame; it is the DBC message name before ``_J<node>``."""

    ESTOP = "EStop"
    SYNC = "Sync"
    SETPOINT = "Setpoint"
    SETPOINT_GROUP = "SetpointGroup"  # joints 3k-2..3k in one classic frame; node = k
    SETPOINT_ALL = "SetpointAll"  # every joint in one CAN FD frame
    ENCODER = "Encoder"
    FEEDBACK = "Feedback"  # position, velocity and current in one frame
    CURRENT = "Current"
    BRIDGE = "Bridge"  # bridge voltage and current over a heartbeat period (back-EMF)
    COMMAND = "DriveCommand"
    STATUS = "Status"


class FrameError(ValueError):
    """A frame that must be counted and ignored. ``reason`` is a short tag for the counters."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class SignalLayout:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    choices: dict[int, str] | None

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


@dataclass(frozen=True, slots=True)
class MessageLayout:
    name: str
    frame_id: int
    dlc: int
    kind: FrameKind
    node: int  # 0 for broadcasts; the group number k for SetpointGroup_Gk
    signals: tuple[SignalLayout, ...]
    is_fd: bool = False
    crc_byte: int | None = None  # a "crc" signal in this byte covers the ID and bytes before it

    @property
    def has_crc(self) -> bool:
        """A ``crc`` signal fills a whole byte: encode computes it, decode checks it."""
        return self.crc_byte is not None


class Decoded(NamedTuple):
    kind: FrameKind
    node: int
    values: dict[str, float]


def _split_name(name: str) -> tuple[FrameKind, int]:
    for sep in ("_J", "_G"):
        if sep in name:
            kind, node = name.rsplit(sep, 1)
            return FrameKind(kind), int(node)
    return FrameKind(name), 0


RANGE_TOLERANCE = 1e-9
CRC_SIGNAL = "crc"


def _compile_decoder(layout: MessageLayout) -> Callable[[bytes], dict | tuple]:
    """A decoder for one message with its bit fields, scales and range checks as constants:
    straight-line code, about twice as fast as a loop over a field table. It returns the
    values, or (signal, value, lo, hi) for the first value outside the DBC's range."""
    lines = ["def decode(data):", "    raw = int.from_bytes(data, 'little')"]
    consts: dict[str, float] = {}
    for k, s in enumerate(layout.signals):
        lines.append(f"    r = (raw >> {s.start}) & {s.mask}")
        if s.signed:
            sign = 1 << (s.length - 1)
            lines.append(f"    if r & {sign}:")
            lines.append(f"        r -= {sign << 1}")
        consts[f"sc{k}"], consts[f"of{k}"] = s.scale, s.offset
        consts[f"lo{k}"], consts[f"hi{k}"] = s.minimum, s.maximum
        consts[f"lt{k}"] = s.minimum - RANGE_TOLERANCE
        consts[f"ht{k}"] = s.maximum + RANGE_TOLERANCE
        lines.append(f"    v{k} = r * sc{k} + of{k}")
        lines.append(f"    if not lt{k} <= v{k} <= ht{k}:")
        lines.append(f"        return ({s.name!r}, v{k}, lo{k}, hi{k})")
    items = ", ".join(f"{s.name!r}: v{k}" for k, s in enumerate(layout.signals))
    lines.append(f"    return {{{items}}}")
    namespace: dict[str, object] = dict(consts)
    exec("\n".join(lines), namespace)  # noqa: S102 - source built above from the DBC layout
    return namespace["decode"]  # type: ignore[return-value]


class Codec:
    """Encode and decode the project's frames; every layout comes from the DBC."""

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        self.dbc_path = Path(dbc_path) if dbc_path else DEFAULT_DBC
        try:
            self.db = cantools.database.load_file(str(self.dbc_path), strict=True)
        except Exception as e:  # cantools raises many types; a bad DBC is one printable line
            text = "".join(c if c.isprintable() else "?" for c in " ".join(str(e).split()))
            raise ValueError(f"{self.dbc_path}: not a DBC cantools accepts: {text[:300]}") from None
        self.by_id: dict[int, MessageLayout] = {}
        self._by_kind: dict[tuple[FrameKind, int], MessageLayout] = {}
        # decode plan per ID: (layout, dlc, decoder compiled from the layout, CRC byte or None)
        self._plan: dict[
            int, tuple[MessageLayout, int, Callable[[bytes], dict | tuple], int | None]
        ] = {}
        for msg in self.db.messages:
            if msg.is_extended_frame:
                raise ValueError(f"{msg.name}: only 11-bit frames are supported")
            kind, node = _split_name(msg.name)
            sigs = []
            for s in msg.signals:
                if s.byte_order != "little_endian":
                    raise ValueError(f"{msg.name}.{s.name}: only little-endian signals")
                sigs.append(
                    SignalLayout(
                        s.name,
                        s.start,
                        s.length,
                        s.is_signed,
                        float(s.scale),
                        float(s.offset),
                        float(s.minimum if s.minimum is not None else -math.inf),
                        float(s.maximum if s.maximum is not None else math.inf),
                        s.unit or "",
                        {int(k): str(v) for k, v in s.choices.items()} if s.choices else None,
                    )
                )
            crc = next((x for x in sigs if x.name == "crc"), None)
            crc_byte = None
            if crc is not None and crc.start % 8 == 0 and crc.length == 8:
                crc_byte = crc.start // 8
            layout = MessageLayout(
                msg.name, msg.frame_id, msg.length, kind, node, tuple(sigs), msg.is_fd, crc_byte
            )
            self.by_id[msg.frame_id] = layout
            self._by_kind[(kind, node)] = layout
            self._plan[msg.frame_id] = (
                layout,
                msg.length,
                _compile_decoder(layout),
                layout.crc_byte,
            )
        self.nodes = sorted({n for (_, n) in self._by_kind if n})

    # --- lookup -------------------------------------------------------------------------
    def layout(self, kind: FrameKind, node: int = 0) -> MessageLayout:
        try:
            return self._by_kind[(kind, node)]
        except KeyError:
            raise KeyError(f"the DBC has no {kind} frame for node {node}") from None

    def frame_id(self, kind: FrameKind, node: int = 0) -> int:
        return self.layout(kind, node).frame_id

    # --- encode -------------------------------------------------------------------------
    def encode(self, kind: FrameKind, node: int = 0, **values: float) -> bytes:
        """Pack physical values into the payload; out-of-range values raise ValueError. A
        frame with a CRC gets it computed (a ``crc`` value given is ignored)."""
        layout = self.layout(kind, node)
        raw = 0
        crc = layout.has_crc
        for s in layout.signals:
            if crc and s.name == CRC_SIGNAL:
                continue
            v = float(values.get(s.name, 0.0))
            if not math.isfinite(v):
                raise ValueError(f"{layout.name}.{s.name}: {v} is not finite")
            if not s.minimum - 1e-9 <= v <= s.maximum + 1e-9:
                raise ValueError(
                    f"{layout.name}.{s.name}={v} outside [{s.minimum}, {s.maximum}] {s.unit}"
                )
            r = round((v - s.offset) / s.scale)
            raw |= (r & s.mask) << s.start
        data = raw.to_bytes(layout.dlc, "little")
        if crc:
            b = layout.crc_byte
            assert b is not None
            data = data[:b] + bytes((frame_crc(layout.frame_id, data[:b]),)) + data[b + 1 :]
        return data

    def message(
        self, kind: FrameKind, node: int = 0, timestamp: float = 0.0, **values: float
    ) -> can.Message:
        layout = self.layout(kind, node)
        data = self.encode(kind, node, **values)  # with its CRC computed
        return can.Message(
            arbitration_id=layout.frame_id,
            is_extended_id=False,
            is_fd=layout.is_fd,
            bitrate_switch=layout.is_fd,
            data=data,
            timestamp=timestamp,
        )

    def counter_mask(self, kind: FrameKind, node: int = 0) -> int:
        """The largest value of a frame's alive counter (2**bits − 1, from the DBC): counters
        wrap with it, so a DBC with wider counters needs no code change."""
        layout = self._by_kind[(kind, node)]
        return next(s.mask for s in layout.signals if s.name == "counter")

    def setpoint(self, node: int, current: float, mode: int, counter: int) -> can.Message:
        """A setpoint frame with its alive counter and CRC filled in."""
        layout = self._by_kind[(FrameKind.SETPOINT, node)]
        body = self.encode(
            FrameKind.SETPOINT,
            node,
            current=current,
            mode=mode,
            counter=counter & self.counter_mask(FrameKind.SETPOINT, node),
        )
        return can.Message(arbitration_id=layout.frame_id, is_extended_id=False, data=body)

    # --- decode -------------------------------------------------------------------------
    def decode(self, arbitration_id: int, data: bytes | bytearray) -> Decoded:
        """Decode one frame. Raises FrameError for an unknown ID, a wrong DLC, a value outside
        the DBC's range or, on frames with a ``crc`` signal (setpoints, feedback), a bad CRC."""
        plan = self._plan.get(arbitration_id)
        if plan is None:
            raise FrameError("unknown_id", f"0x{arbitration_id:03X}")
        layout, dlc, decoder, crc = plan
        if len(data) != dlc:
            raise FrameError("dlc", f"{layout.name} has DLC {len(data)}, expected {dlc}")
        if crc is not None and frame_crc(arbitration_id, data[:crc]) != data[crc]:
            raise FrameError("crc", f"{layout.name} CRC mismatch")
        values = decoder(data)
        if type(values) is tuple:  # (signal, value, lo, hi): outside the DBC's range
            name, v, lo, hi = values
            raise FrameError("range", f"{layout.name}.{name}={v} outside [{lo}, {hi}]")
        return Decoded(layout.kind, layout.node, values)  # type: ignore[arg-type]


_default: Codec | None = None


def default_codec() -> Codec:
    """The codec for the project's own DBC, parsed once per process."""
    global _default
    if _default is None:
        _default = Codec()
    return _default
