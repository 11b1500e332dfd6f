"""The SocketCAN hot path without a ``can.Message`` per frame (issue 11).

python-can builds a ``Message`` (a dozen attributes, a timestamp from an ioctl) for every frame
received and parses one for every frame sent; at 1 kHz with many joints that is most of a
cycle. On SocketCAN the daemon instead reads python-can's own raw socket into preallocated
``can_frame`` buffers, a batch at a time, and writes setpoints as packed bytes on the same
socket. Everything else (opening the bus, filters, logging, players, other interfaces) stays
python-can's: the loop uses this path only on a ``socketcan`` bus and only while no recorder
wants ``Message`` objects.
"""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Callable

import can

CAN_MTU = 16  # struct can_frame
CANFD_MTU = 72  # struct canfd_frame
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CANFD_BRS = 0x01
BATCH = 32
# a recording daemon's socket (``--record``): a receive buffer that holds seconds of a flood,
# and the kernel's count of the frames it still had to drop (linux/sock_diag.h)
RECORD_RCVBUF = 64 * 1024 * 1024
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
SO_MEMINFO, SK_MEMINFO_DROPS, SK_MEMINFO_VARS = 55, 8, 9
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@ll")
_ANC = socket.CMSG_SPACE(_TIMESPEC.size)


def raw_socket(bus: can.BusABC) -> socket.socket | None:
    """python-can's raw socket of a SocketCAN bus, or None for any other interface."""
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket) and sock.family == getattr(socket, "AF_CAN", -1):
        return sock
    return None


def grow_rcvbuf(sock: socket.socket, size: int = RECORD_RCVBUF) -> int:
    """Ask for a ``size`` receive buffer (SO_RCVBUFFORCE as root, beyond net.core.rmem_max;
    else SO_RCVBUF, capped there); returns what the kernel granted (it doubles the request)."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, size)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def socket_drops(sock: socket.socket) -> int | None:
    """The frames the kernel dropped at this socket because its receive buffer was full
    (SO_MEMINFO's SK_MEMINFO_DROPS), or None where the kernel does not say."""
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * SK_MEMINFO_VARS)
    except OSError:
        return None
    return int(struct.unpack_from("I", raw, 4 * SK_MEMINFO_DROPS)[0])


class RawCanPath:
    """Drain and send on python-can's SocketCAN socket with preallocated frame buffers."""

    def __init__(self, sock: socket.socket, batch: int = BATCH) -> None:
        self.sock = sock
        self.bufs = [bytearray(CANFD_MTU) for _ in range(batch)]
        self.lens = [0] * batch
        self.frames_in = 0
        self.frames_out = 0
        self.send_errors = 0
        self.recv_error: OSError | None = None  # the last receive failure, for the loop to report
        self.send_error: OSError | None = None
        # per ID: a can_frame (or canfd_frame) whose header is filled once; the data is
        # written into it before each send
        self._out: dict[int, tuple[bytearray, int]] = {}

    def drain(
        self, use: Callable[[int, bytes, int], None], cycle: int, limit: int = 1 << 62
    ) -> int:
        """Every waiting frame, at most ``limit``, to ``use(can_id with flags, data, cycle)``;
        returns how many (``limit``: frames may be left in the socket)."""
        recv_into = self.sock.recv_into
        bufs, lens = self.bufs, self.lens
        batch = len(bufs)
        total = 0
        while True:
            want = batch if limit - total >= batch else limit - total
            got = 0
            while got < want:  # fill the batch straight from the socket
                try:
                    lens[got] = recv_into(bufs[got], CANFD_MTU, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as e:  # interface down: never raised, the loop reports it
                    self.recv_error = e
                    break
                got += 1
            for k in range(got):
                b = bufs[k]
                n = b[4]
                if n > (8 if lens[k] == CAN_MTU else 64):
                    n = 0
                use(int.from_bytes(b[0:4], "little"), bytes(b[8 : 8 + n]), cycle)
            total += got
            if got < want or total >= limit:  # the socket is empty, or the budget is spent
                self.frames_in += total
                return total

    def drain_stamped(
        self,
        use: Callable[[int, bytes, int], None],
        seen: Callable[[int, bytes, float, bool], None],
        cycle: int,
        limit: int,
    ) -> int:
        """``drain`` for a recording daemon: each frame also goes to ``seen(can_id with
        flags, data, kernel timestamp, fd)`` first, one ``recvmsg`` a frame (python-can's
        receive costs a ``select`` more, and a Message the loop does not need). At most
        ``limit`` frames a cycle: a flood faster than the drain must not hold the cycle in
        here (no setpoints); the rest waits in the socket's buffer for the next cycle."""
        recvmsg_into = self.sock.recvmsg_into
        buf = self.bufs[0]
        bufs = [buf]
        total = 0
        while total < limit:
            try:
                n, anc, _, _ = recvmsg_into(bufs, _ANC, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # interface down: never raised, the loop reports it
                self.recv_error = e
                break
            ts = 0.0
            for level, kind, d in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, ns = _TIMESPEC.unpack_from(d)
                    ts = sec + ns * 1e-9
            k = buf[4]
            if k > (8 if n == CAN_MTU else 64):
                k = 0
            can_id, data = int.from_bytes(buf[0:4], "little"), bytes(buf[8 : 8 + k])
            seen(can_id, data, ts or time.time(), n == CANFD_MTU)
            use(can_id, data, cycle)
            total += 1
        self.frames_in += total
        return total

    def send(self, frame_id: int, data: bytes, fd: bool = False) -> bool:
        """One frame from packed bytes; False (counted) if the socket refuses it."""
        slot = self._out.get(frame_id)
        if slot is None or (len(slot[0]) == CANFD_MTU) != fd:
            buf = bytearray(CANFD_MTU if fd else CAN_MTU)
            buf[0:4] = (frame_id & 0x7FF).to_bytes(4, "little")
            if fd:
                buf[5] = CANFD_BRS
            slot = self._out[frame_id] = (buf, len(buf))
        buf = slot[0]
        n = len(data)
        buf[4] = n
        buf[8 : 8 + n] = data
        try:  # never block the cycle on a full transmit queue (EAGAIN counts like ENOBUFS)
            self.sock.send(buf, socket.MSG_DONTWAIT)
        except OSError as e:  # ENOBUFS, ENETDOWN: the loop latches a bus fault
            self.send_errors += 1
            self.send_error = e
            return False
        self.frames_out += 1
        return True
