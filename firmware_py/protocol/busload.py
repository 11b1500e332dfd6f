"""CAN bus load: bits per frame (worst-case or exact stuffing) and the load a set of rates implies.

A classic base frame carries 47 + 8·DLC bits before stuffing (111 for DLC 8). Stuff bits can
occur in the 34 + 8·DLC bits from SOF to the end of the CRC; the worst case is one every four
bits after the first, which gives 135 bits for DLC 8: the figure can-utils' canbusload uses.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from firmware_py.protocol.codec import FrameKind

WARN_LOAD = 0.70
MAX_LOAD = 1.00
DEFAULT_BITRATE = 1_000_000


def frame_bits_unstuffed(dlc: int, extended: bool = False) -> int:
    return (67 if extended else 47) + 8 * dlc


def frame_bits_worst(dlc: int, extended: bool = False) -> int:
    """Bits on the wire with the worst-case number of stuff bits."""
    stuffable = (54 if extended else 34) + 8 * dlc
    return frame_bits_unstuffed(dlc, extended) + (stuffable - 1) // 4


def _crc15(bits: list[int]) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def _push(bits: list[int], value: int, n: int) -> None:
    bits.extend((value >> (n - 1 - i)) & 1 for i in range(n))


def frame_bits_exact(
    arbitration_id: int, data: bytes, extended: bool = False, rtr: bool = False
) -> int:
    """Bits on the wire for this exact frame, stuffing counted bit by bit (canbusload -e)."""
    bits: list[int] = [0]  # SOF
    dlc = len(data)
    if extended:
        _push(bits, arbitration_id >> 18, 11)
        bits += [1, 1]  # SRR, IDE
        _push(bits, arbitration_id & 0x3FFFF, 18)
        bits += [1 if rtr else 0, 0, 0]  # RTR, r1, r0
    else:
        _push(bits, arbitration_id, 11)
        bits += [1 if rtr else 0, 0, 0]  # RTR, IDE, r0
    _push(bits, dlc, 4)
    if not rtr:
        for byte in data:
            _push(bits, byte, 8)
    _push(bits, _crc15(bits), 15)
    stuff = 0
    run_bit, run_len = bits[0], 1
    for b in bits[1:]:
        if b == run_bit:
            run_len += 1
            if run_len == 5:
                stuff += 1
                run_bit, run_len = 1 - b, 1  # the stuff bit starts a new run
        else:
            run_bit, run_len = b, 1
    # CRC delimiter, ACK slot, ACK delimiter, EOF (7), intermission (3)
    return len(bits) + stuff + 13


def frame_bits_worst_fd(n_bytes: int, data_ratio: float) -> float:
    """A CAN FD base frame with bit-rate switch, worst-case stuffing, in nominal bit times:
    the arbitration phase (SOF..BRS, 17 bits + 4 stuff) and the tail (CRC delimiter, ACK, EOF,
    intermission: 13) at the nominal rate; ESI, DLC, data (dynamic stuffing), stuff count and
    CRC (17 bits up to 16 bytes, 21 above, fixed stuff bits every 4) at ``data_ratio`` times
    the nominal rate (data bit rate / nominal bit rate)."""
    crc = 17 if n_bytes <= 16 else 21
    dyn = 5 + 8 * n_bytes
    data_bits = dyn + (dyn - 1) // 4 + 4 + crc + -(-(4 + crc) // 4)
    return 21 + 13 + data_bits / data_ratio


@dataclass(frozen=True)
class FrameRate:
    name: str
    frame_id: int
    dlc: int
    hz: float
    fd: bool = False  # sent as CAN FD with bit-rate switch


DEFAULT_DATA_BITRATE = 5_000_000


def layout_rates(
    codec: Any,
    nodes: Iterable[int],
    layout: str,
    rate_hz: float,
    feedback_hz: float,
    status_hz: float,
) -> list[FrameRate]:
    """Frames per second for ``nodes`` in a frame layout (issue 11): ``separate`` (Setpoint,
    Encoder and Current per joint), ``packed`` (SetpointGroup per three nodes, Feedback per
    joint, classic) or ``fd`` (one SetpointAll, Feedback per joint as CAN FD); Status and
    Bridge (sent with every periodic Status) per joint in all of them."""
    nodes = tuple(nodes)
    fd = layout == "fd"
    per = implied_rates(rate_hz, feedback_hz, status_hz)
    rate_hz, feedback_hz, status_hz = (
        per[FrameKind.SETPOINT],
        per[FrameKind.ENCODER],
        per[FrameKind.STATUS],
    )
    wanted: list[tuple[Any, int, float, bool]] = []
    if layout == "separate":
        for n in nodes:
            wanted += [(FrameKind.SETPOINT, n, rate_hz, False)]
            wanted += [(FrameKind.ENCODER, n, feedback_hz, False)]
            wanted += [(FrameKind.CURRENT, n, feedback_hz, False)]
    elif layout in ("packed", "fd"):
        if fd:
            wanted.append((FrameKind.SETPOINT_ALL, 0, rate_hz, True))
        else:
            for g in sorted({(n - 1) // 3 + 1 for n in nodes}):
                wanted.append((FrameKind.SETPOINT_GROUP, g, rate_hz, False))
        wanted += [(FrameKind.FEEDBACK, n, feedback_hz, fd) for n in nodes]
    else:
        raise ValueError(f"unknown layout {layout!r} (separate, packed, fd)")
    wanted += [(FrameKind.STATUS, n, status_hz, False) for n in nodes]
    wanted += [(FrameKind.BRIDGE, n, per[FrameKind.BRIDGE], False) for n in nodes]
    out = []
    for kind, n, hz, is_fd in wanted:
        if hz <= 0:
            continue
        lay = codec.layout(kind, n)
        out.append(FrameRate(lay.name, lay.frame_id, lay.dlc, hz, is_fd or lay.is_fd))
    return out


@dataclass
class LoadReport:
    bitrate: int
    bitrate_configured: bool
    rows: list[tuple[FrameRate, float]] = field(default_factory=list)  # (rate, bits/s)
    data_bitrate: int | None = None  # CAN FD frames' data phase; their bits are nominal times

    @property
    def bits_per_s(self) -> float:
        return sum(b for _, b in self.rows)

    @property
    def frames_per_s(self) -> float:
        return sum(r.hz for r, _ in self.rows)

    @property
    def load(self) -> float:
        return self.bits_per_s / self.bitrate

    def verdict(self) -> str:
        if self.load > MAX_LOAD:
            return "over capacity"
        if self.load > WARN_LOAD:
            return "warning: over 70%"
        return "ok"

    def summary(self) -> str:
        where = f"{self.bitrate / 1e6:g} Mbit/s" + ("" if self.bitrate_configured else " (assumed)")
        if self.data_bitrate:
            where += f", CAN FD data {self.data_bitrate / 1e6:g} Mbit/s"
        return (
            f"bus load {100 * self.load:.1f}% of {where}: {self.frames_per_s:,.0f} frames/s, "
            f"{self.bits_per_s / 1e3:,.0f} kbit/s worst-case stuffing, {self.verdict()}"
        )

    def table(self) -> str:
        lines = [f"{'ID':>5} {'message':<18} {'DLC':>3} {'Hz':>8} {'kbit/s':>9} {'share':>6}"]
        for r, b in sorted(self.rows, key=lambda x: x[0].frame_id):
            lines.append(
                f"{r.frame_id:5X} {r.name:<18} {r.dlc:3d} {r.hz:8.1f} {b / 1e3:9.1f} "
                f"{100 * b / self.bitrate:5.1f}%"
            )
        lines.append(self.summary())
        return "\n".join(lines)


class BusOverloadError(RuntimeError):
    """The configuration needs more than the bus can carry."""


def plan_load(
    rates: Iterable[FrameRate], bitrate: int | None = None, data_bitrate: int | None = None
) -> LoadReport:
    """Worst-case load; CAN FD frames count their time in nominal bit times."""
    rates = list(rates)
    nominal = bitrate or DEFAULT_BITRATE
    has_fd = any(r.fd for r in rates)
    data = (data_bitrate or DEFAULT_DATA_BITRATE) if has_fd else None
    report = LoadReport(nominal, bitrate is not None, data_bitrate=data)
    for r in rates:
        bits = (
            frame_bits_worst_fd(r.dlc, data / nominal) if r.fd and data else frame_bits_worst(r.dlc)
        )
        report.rows.append((r, r.hz * bits))
    return report


def check_load(report: LoadReport) -> list[str]:
    """Warnings for the operator; raises BusOverloadError when a configured bitrate is exceeded.
    Without a configured bitrate (the virtual bus) the load is only reported."""
    if not report.bitrate_configured:
        return [report.summary() + " (no bitrate configured: reported only)"]
    if report.load > MAX_LOAD:
        raise BusOverloadError(
            report.summary() + ": lower the rates, pack joints, split the bus or use CAN FD"
        )
    if report.load > WARN_LOAD:
        return [report.summary()]
    return []


DEFAULT_STATUS_HZ = 50.0  # the drives' Status heartbeat unless a DriveCommand changes it


def implied_rates(
    rate_hz: float,
    feedback_hz: float | None = None,
    status_hz: float | None = None,
    sync_hz: float = 0.0,
) -> dict[FrameKind, float]:
    """Frames per second per joint (per bus for Sync) that a configuration implies: one setpoint
    per loop cycle, encoder and current feedback at ``feedback_hz`` (default: the loop rate),
    the drive heartbeat and the Bridge frame sent with it. The daemon's start-up load check and
    ``fw-busload plan`` both use it, so they cannot disagree."""
    fb = rate_hz if feedback_hz is None else feedback_hz
    return {
        FrameKind.SETPOINT: rate_hz,
        FrameKind.ENCODER: fb,
        FrameKind.CURRENT: fb,
        FrameKind.STATUS: DEFAULT_STATUS_HZ if status_hz is None else status_hz,
        FrameKind.BRIDGE: DEFAULT_STATUS_HZ if status_hz is None else status_hz,  # with Status
        FrameKind.SYNC: sync_hz,
    }
