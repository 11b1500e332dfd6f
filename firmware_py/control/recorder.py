"""``--record FILE``: every frame sent and received, through python-can's writers.

The loop only puts frames on an unbounded queue; a writer thread drains it to ``can.Logger``
(which picks candump ``.log``, ``.asc``, ``.blf``, ... by the suffix). So a slow disk delays
the file, never the loop, and no frame is dropped: ``close`` waits for the queue to empty.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from pathlib import Path

import can

_STOP = None
_EFF, _RTR, _ERR = 0x80000000, 0x40000000, 0x20000000


class FrameRecorder:
    """Thread-backed frame writer. ``add`` is cheap and never blocks."""

    def __init__(
        self, path: str | Path, channel: str = "can0", clock: Callable[[], float] | None = None
    ) -> None:
        """``clock``, when given, stamps every frame with its time instead of the bus's
        (lock-step runs: simulated seconds, so a capture and its CSV share one time base)."""
        self.path = Path(path)
        self.channel = channel
        self.clock = clock
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = can.Logger(str(self.path))  # raises ValueError on an unknown suffix
        self._q: queue.SimpleQueue[can.Message | tuple[int, bytes, float, bool, bool] | None] = (
            queue.SimpleQueue()
        )
        self.written = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._drain, name="frame-recorder", daemon=True)
        self._thread.start()

    def add(self, msg: can.Message, *, rx: bool) -> None:
        # one file records one bus: the bus's own channel name (a virtual bus's may end in a
        # pid, which BLF would take as a channel number beyond its 16 bits and refuse)
        msg.channel = self.channel
        if self.clock is not None:
            msg.timestamp = self.clock()
        msg.is_rx = rx
        self._q.put(msg)

    def add_raw(self, can_id: int, data: bytes, timestamp: float, fd: bool, *, rx: bool) -> None:
        """A frame as the raw SocketCAN path has it (``can_id`` with its flag bits): the
        writer thread builds the Message, so the loop pays one queue put."""
        self._q.put((can_id, data, timestamp, fd, rx))

    @property
    def backlog(self) -> int:
        """Frames added and not yet written (the writer is behind by this many)."""
        return self._q.qsize()

    def _drain(self) -> None:
        while True:
            msg = self._q.get()
            if msg is _STOP:
                break
            if isinstance(msg, tuple):
                can_id, data, ts, fd, rx = msg
                msg = can.Message(
                    timestamp=self.clock() if self.clock is not None else ts,
                    arbitration_id=can_id & (0x1FFFFFFF if can_id & (_EFF | _ERR) else 0x7FF),
                    is_extended_id=bool(can_id & _EFF),
                    is_remote_frame=bool(can_id & _RTR),
                    is_error_frame=bool(can_id & _ERR),
                    is_fd=fd,
                    data=data,
                    channel=self.channel,
                    is_rx=rx,
                    check=False,
                )
            try:
                self._writer.on_message_received(msg)
                self.written += 1
            except BaseException as e:  # keep draining; report at close
                self.error = e

    def close(self) -> None:
        """Flush every queued frame and close the file."""
        if not self._thread.is_alive():
            return
        self._q.put(_STOP)
        self._thread.join()
        self._writer.stop()
        if self.error is not None:
            raise RuntimeError(f"{self.path}: recording failed: {self.error}") from self.error

    def __enter__(self) -> FrameRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
