"""Several CAN buses served by one daemon in the same cycle (issue 10 §4, issue 11).

An arm's joints may be split over buses (``[[bus]]`` in the robot config) so each carries its
share of the frames. ``BusSet`` gives the loop what it uses of one python-can bus: ``recv``
drains every bus in turn (None once all are empty), ``send`` routes a frame by its ID to the
bus of its joint (group setpoints to every bus with a joint of the group, broadcasts such as
the e-stop to all of them), ``shutdown`` closes them all.
"""

from __future__ import annotations

from collections.abc import Sequence

import can

from firmware_py.protocol import Codec, FrameKind, default_codec

BROADCASTS = (FrameKind.ESTOP, FrameKind.SYNC, FrameKind.SETPOINT_ALL)


class BusSet:
    """Buses and the joints on each; a frame for a joint goes only to that joint's bus."""

    def __init__(
        self,
        buses: Sequence[can.BusABC],
        nodes: Sequence[Sequence[int]],
        codec: Codec | None = None,
    ) -> None:
        if len(buses) != len(nodes) or not buses:
            raise ValueError("one node list per bus, and at least one bus")
        self.buses = list(buses)
        self.channel_info = " + ".join(getattr(b, "channel_info", "?") for b in self.buses)
        codec = codec or default_codec()
        owner: dict[int, int] = {}
        for k, ns in enumerate(nodes):
            for n in ns:
                if n in owner:
                    raise ValueError(f"joint {n} is on two buses")
                owner[n] = k
        every = tuple(range(len(self.buses)))
        self._route: dict[int, tuple[int, ...]] = {}
        for fid, lay in codec.by_id.items():
            if lay.kind in BROADCASTS:
                self._route[fid] = tuple(k for k in every if nodes[k]) or every
            elif lay.kind is FrameKind.SETPOINT_GROUP:
                first = 3 * (lay.node - 1) + 1
                on = sorted({owner[n] for n in range(first, first + 3) if n in owner})
                self._route[fid] = tuple(on)
            elif lay.node in owner:
                self._route[fid] = (owner[lay.node],)
        self._every = every
        self._next = 0
        self.unrouted = 0  # frames for joints on no bus of this set (sent nowhere)

    def recv(self, timeout: float | None = 0.0) -> can.Message | None:
        """The next waiting frame from any bus, the buses in turn frame by frame (the loop's
        drain stops at a budget: a flooded bus must not keep the others' frames out); None
        when every bus is empty. Only a zero timeout is served (the loop drains, never waits)."""
        n = len(self.buses)
        for _ in range(n):
            k = self._next
            self._next = (k + 1) % n
            msg = self.buses[k].recv(0.0)
            if msg is not None:
                return msg
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        route = self._route.get(msg.arbitration_id, self._every)
        if not route:
            self.unrouted += 1
            return
        for k in route:
            self.buses[k].send(msg, timeout)

    def shutdown(self) -> None:
        for b in self.buses:
            b.shutdown()
