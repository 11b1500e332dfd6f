"""What every fw-* tool shares: can-utils style argument errors, opening a bus or a log file,
and one loop that yields frames with exact timestamps until a stop condition."""

from __future__ import annotations

import argparse
import contextlib
import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import can

from firmware_py.cli.conventions import (
    TOOLS_INTERFACE,
    bus_default,
    interface_help,
    python_can_config,
    python_can_source,
)
from firmware_py.protocol.candump import timestamp_ns

INTERFACES = ("virtual", "socketcan", "udp_multicast")
LOG_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".trc", ".mf4")
_TIMESPEC = struct.Struct("@ll")
_U32 = struct.Struct("@I")
SO_RCVBUFFORCE = 33  # Linux socket options Python's socket module does not name
SO_RXQ_OVFL = 40
SOCKETCAN_RCVBUF = 4 << 20  # a Python reader stalls longer than candump: queue ~4 MB of frames


class ToolParser(argparse.ArgumentParser):
    """argparse with can-utils manners: a bad argument is one line on stderr and status 2."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")

    def parse_args(self, args: Any = None, namespace: Any = None) -> Any:  # type: ignore[override]
        """As argparse, then one ``channel``: can-utils' positional or python-can's -c."""
        a = super().parse_args(args, namespace)
        opt = getattr(a, "channel_option", None)
        if opt is not None:
            if getattr(a, "channel", None) not in (None, opt):
                self.error(f"channel given twice: {a.channel} and -c {opt}")
            a.channel = opt
        if hasattr(a, "channel") and a.channel is None and getattr(a, "file", None) is None:
            a.channel = python_can_config().get("channel")  # python-can's CAN_CHANNEL, ~/.canrc
        return a


def add_channel_arguments(p: argparse.ArgumentParser, channel_help: str) -> None:
    """The channel as can-utils takes it (positional) or as python-can does (-c/--channel)."""
    configured = python_can_config().get("channel")
    if configured is not None:
        channel_help += f" (default {configured}, from {python_can_source('channel')})"
    else:
        channel_help += " (default: CAN_CHANNEL or ~/.canrc, python-can's)"
    p.add_argument("channel", nargs="?", help=channel_help)
    p.add_argument(
        "-c", "--channel", dest="channel_option", metavar="CHANNEL", help="the same, as an option"
    )


def add_source_arguments(p: argparse.ArgumentParser, channel_help: str) -> None:
    """The live-or-file options every tool accepts."""
    add_channel_arguments(p, channel_help)
    p.add_argument(
        "-i",
        "--interface",
        default=bus_default("interface", TOOLS_INTERFACE),
        choices=INTERFACES,
        help=interface_help(TOOLS_INTERFACE, "for live input"),
    )
    p.add_argument("--file", type=Path, help="read a capture (.log .asc .blf) instead of a bus")
    p.add_argument(
        "--dbc", type=Path, help="DBC file (default: the bundled one, `firmware-py dbc`)"
    )


@dataclass(frozen=True)
class Frame:
    """A received frame with its timestamp in integer nanoseconds and its channel name;
    ``dropped`` is the kernel's count of frames this socket lost so far (SocketCAN only)."""

    msg: can.Message
    ts_ns: int
    channel: str
    dropped: int = 0


def channel_name(channel: object, default: str) -> str:
    """A printable channel: python-can's file readers give ints for .asc/.blf channels."""
    if channel is None or channel == "":
        return default
    if isinstance(channel, int):
        return f"can{channel}"
    return str(channel)


def open_bus(interface: str, channel: str) -> can.BusABC:
    """A receive-only python-can bus; raises OSError/CanError with a readable message. On
    SocketCAN the receive queue is enlarged and the kernel counts dropped frames for us."""
    if interface == "virtual":
        return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    bus = can.Bus(interface=interface, channel=channel)
    sock = getattr(bus, "socket", None)
    if interface == "socketcan" and isinstance(sock, socket.socket):
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, SOCKETCAN_RCVBUF)  # needs root
        except OSError:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKETCAN_RCVBUF)  # capped
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
    return bus


def _socketcan_recv(bus: can.BusABC, timeout: float) -> tuple[can.Message, int, int] | None:
    """Receive from a SocketcanBus keeping the kernel's nanoseconds exact: python-can's float
    timestamp loses them, and candump's microseconds would then differ once in ~15 frames.
    Under load it costs one system call a frame (it only waits when nothing is queued)."""
    from can.interfaces.socketcan.constants import CANFD_MTU, SO_TIMESTAMPNS
    from can.interfaces.socketcan.socketcan import dissect_can_frame

    sock: socket.socket = bus.socket  # type: ignore[attr-defined]
    anc_size = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_U32.size)
    try:
        cf, anc, msg_flags, addr = sock.recvmsg(CANFD_MTU, anc_size, socket.MSG_DONTWAIT)
    except BlockingIOError:
        ready, _, _ = select.select([sock], [], [], max(timeout, 0.0))
        if not ready:
            return None
        cf, anc, msg_flags, addr = sock.recvmsg(CANFD_MTU, anc_size)
    ts_ns, dropped = time.time_ns(), 0
    for level, kind, data in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            sec, nsec = _TIMESPEC.unpack_from(data)
            ts_ns = sec * 1_000_000_000 + nsec
        elif level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
            (dropped,) = _U32.unpack_from(data)
    can_id, dlc, fd_flags, data = dissect_can_frame(cf)
    extended = bool(can_id & 0x80000000)
    msg = can.Message(
        timestamp=ts_ns / 1e9,
        arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
        is_extended_id=extended,
        is_remote_frame=bool(can_id & 0x40000000),
        is_error_frame=bool(can_id & 0x20000000),
        is_fd=len(cf) == CANFD_MTU,
        bitrate_switch=bool(fd_flags & 1),
        error_state_indicator=bool(fd_flags & 2),
        dlc=dlc,
        data=data,
        channel=addr[0] if isinstance(addr, tuple) else addr,
        is_rx=not msg_flags & socket.MSG_DONTROUTE,
    )
    return msg, ts_ns, dropped


def receive(bus: can.BusABC, timeout: float) -> tuple[can.Message, int, int] | None:
    """One frame, its timestamp in ns (exact on SocketCAN) and the socket's drop count so
    far, or None after ``timeout``."""
    if type(bus).__name__ == "SocketcanBus":
        return _socketcan_recv(bus, timeout)
    msg = bus.recv(timeout=max(timeout, 0.0))
    if msg is None:
        return None
    return msg, (timestamp_ns(msg) if msg.timestamp else time.time_ns()), 0


def live_frames(
    bus: can.BusABC,
    channel: str,
    idle_timeout_ms: int | None = None,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    poll_s: float = 0.05,
) -> Iterator[Frame | None]:
    """Frames from a live bus. Yields None every ``poll_s`` without traffic so a caller can
    redraw. Ends after ``idle_timeout_ms`` without a frame (candump -T), after ``duration_s``,
    or when ``stop`` is set."""
    start = time.monotonic()
    last_rx = start
    while stop is None or not stop.is_set():
        now = time.monotonic()
        wait = poll_s
        if duration_s is not None:
            if now - start >= duration_s:
                return
            wait = min(wait, duration_s - (now - start))
        if idle_timeout_ms is not None:
            if (now - last_rx) * 1000 >= idle_timeout_ms:
                return
            wait = min(wait, idle_timeout_ms / 1000 - (now - last_rx))
        got = receive(bus, wait)
        if got is None:
            yield None
            continue
        last_rx = time.monotonic()
        yield Frame(*got[:2], channel, got[2])


def queued_frames(bus: can.BusABC, channel: str, until_ns: int) -> Iterator[Frame]:
    """Frames already waiting in the receive queue and stamped up to ``until_ns``: a snapshot
    taken by a process that lags behind the traffic still counts every frame of its window."""
    while (got := receive(bus, 0.0)) is not None:
        yield Frame(*got[:2], channel, got[2])
        if got[1] > until_ns:
            return


def file_frames(path: Path, default_channel: str = "can0") -> Iterator[Frame]:
    """Frames of a capture through python-can's LogReader (format from the suffix)."""
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            yield Frame(msg, timestamp_ns(msg), channel_name(msg.channel, default_channel))


def check_file(p: ToolParser, path: Path) -> None:
    if not path.exists():
        p.error(f"{path}: no such file")
    if path.suffix.lower() not in LOG_SUFFIXES:
        p.error(f"{path}: unknown capture format {path.suffix!r} (use .log, .asc or .blf)")


def fail(prog: str, message: str, status: int = 1) -> int:
    """One line on stderr, like can-utils' perror(), and the status to return."""
    print(f"{prog}: {message}", file=sys.stderr)
    return status
