"""The receive drain's bound: at most a budget of frames a cycle, and a bus that keeps the
drain at its budget for longer than the stale limit is a fault (receive overload).

An unbounded drain lets a flood (``cangen -g 0`` on a foreign ID, a babbling node on a
feedback ID) hold the cycle in its drain: no setpoints, nobody told. The bound is a frame
budget, not a time budget: frames count the same on every machine (the lock-step tests are
exact, as every other check here counts cycles), and the budget bounds the drain's time by
the per-frame cost, which is the machine's figure (the bench's).

The budget is what the configured buses can physically carry in one cycle, at the shortest
classic frame (47 bit times, no data), with DRAIN_HEADROOM: the configuration's own frames are
a fraction of it, and on a shared bus other nodes' frames are legitimate too, but no CAN bus
at that bitrate carries more. So on a real bus the drain always catches up (after a stall,
within a few cycles); only a flood beyond any bus (vcan, ``virtual``, a software node gone
wild) or a daemon too slow for its bus keeps it at its budget.

The fault's window is the stale limit plus one cycle. Frames read in a cycle arrived after
the drain last emptied the socket, so while the drain has stopped at its budget for at most
``stale_cycles`` cycles in a row, every frame it reads is at most that many cycles old: within
what the stale check allows. One cycle more and the feedback in use may be older than that
while it looks fresh. Cycle lateness is not used: it is the host's (load, a stall), not the
bus's, and the bound already keeps a flood from making the cycle late.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_py.control.config import RobotConfig
from firmware_py.control.rawcan import BATCH
from firmware_py.protocol.busload import DEFAULT_BITRATE, frame_bits_unstuffed

# 1.5 × the bus's frame rate at the shortest classic frame: the backlog after a stall drains
# at least half as fast as the bus can fill it, and CAN FD's shortest frame (~35 nominal bit
# times at a 5× data phase) still fits
DRAIN_HEADROOM = 1.5


def drain_budget(config: RobotConfig) -> int:
    """Frames the drain takes at most in one cycle: DRAIN_HEADROOM × the frames every
    configured bus (its bitrate, else the bus-load check's 1 Mbit/s) carries in a cycle at
    the shortest frame, never below one receive batch."""
    shortest = frame_bits_unstuffed(0)
    fps = sum((b.bitrate or DEFAULT_BITRATE) / shortest for b in config.bus_list)
    return max(BATCH, math.ceil(DRAIN_HEADROOM * fps / config.rate_hz))


@dataclass
class DrainGuard:
    """Counts the cycles whose drain stopped at its budget (frames left for the next cycle)
    and says when that has lasted ``window`` cycles in a row."""

    budget: int
    window: int
    over: int = 0  # cycles whose drain stopped at the budget
    run: int = 0  # ... in a row, now
    worst: int = 0  # the longest such run
    episodes: int = 0  # runs that reached the window (each one a fault)

    @classmethod
    def for_config(cls, config: RobotConfig, budget: int | None = None) -> DrainGuard:
        return cls(drain_budget(config) if budget is None else budget, config.stale_cycles + 1)

    def note(self, got: int) -> bool:
        """After a cycle's drain took ``got`` frames: True in every cycle of a run that has
        reached the window (the loop latches; the latch ignores repeats)."""
        if got < self.budget:
            self.run = 0
            return False
        self.over += 1
        self.run += 1
        if self.run > self.worst:
            self.worst = self.run
        if self.run == self.window:
            self.episodes += 1
        return self.run >= self.window
