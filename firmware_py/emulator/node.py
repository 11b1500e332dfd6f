"""The emulator on a bus: N joints answering as DC-servo drives, in lock-step or in real time.

``EmulatorNode.step(dt)`` is lock-step simulated time: it drains the bus (``recv(timeout=0)``),
applies the frames at the present sub-step, runs the physics sub-steps up to ``time + dt`` and
sends the feedback, status and event frames that fell due, each sampled at its own sub-step.
Reaction times are therefore exact in the emulator's own step clock (``substeps``).
``run_realtime`` does the same paced by the wall clock, handling each frame when it arrives.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import can
import numpy as np

from firmware_py.emulator.arm import ArmJointView, ArmPhysics, ArmScenario
from firmware_py.emulator.hand import HandScript
from firmware_py.emulator.joint import EmulatedJoint
from firmware_py.emulator.scenario import Scenario
from firmware_py.protocol import (
    Codec,
    FrameError,
    FrameKind,
    default_codec,
)

COOL_MARGIN_K = 5.0  # an over-temperature fault clears only this far below the limit


class EmulatorNode:
    """Emulated drives for ``nodes`` on one python-can bus: copies of one joint scenario, or
    the joints of one arm (an ``ArmScenario``: coupled dynamics, one drive per joint)."""

    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario | ArmScenario,
        nodes: Sequence[int] | None = None,
        seed: int = 0,
        codec: Codec | None = None,
        trace: bool = False,
        layout: str = "separate",
    ) -> None:
        """``layout`` chooses the feedback frames (separate: Encoder + Current; packed: one
        Feedback per joint; fd: the same as CAN FD); setpoints are taken in every layout."""
        self.bus = bus
        self.layout = layout
        self.scenario = scenario
        self.codec = codec or default_codec()
        self.arm: ArmPhysics | None = None
        if isinstance(scenario, ArmScenario):
            node_ids = list(nodes) if nodes is not None else list(range(1, scenario.n + 1))
            if len(node_ids) != scenario.n:
                raise ValueError(f"arm {scenario.name} has {scenario.n} joints, nodes {node_ids}")
        else:
            node_ids = list(nodes) if nodes is not None else [1]
        if len(set(node_ids)) != len(node_ids):
            raise ValueError(f"duplicate node ids in {node_ids}")
        for n in node_ids:
            if n not in self.codec.nodes:
                raise ValueError(f"node {n} is not in the DBC (nodes {self.codec.nodes})")
        self.substep_hz = scenario.drive.substep_hz
        if isinstance(scenario, ArmScenario):
            self.arm = ArmPhysics(scenario, self.substep_hz, seed=seed)
            self.joints = [
                EmulatedJoint(n, sc, self.codec, seed * 1000 + n, ArmJointView(self.arm, k), layout)
                for k, (n, sc) in enumerate(zip(node_ids, scenario.joints, strict=True))
            ]
        else:
            self.joints = [
                EmulatedJoint(n, scenario, self.codec, seed * 1000 + n, layout=layout)
                for n in node_ids
            ]
        self._by_node = {j.node: j for j in self.joints}
        c = self.codec
        self._setpoint_ids = {c.frame_id(FrameKind.SETPOINT, j.node): j for j in self.joints}
        self._command_ids = {c.frame_id(FrameKind.COMMAND, j.node): j for j in self.joints}
        kind = FrameKind.ENCODER if layout == "separate" else FrameKind.FEEDBACK
        self._encoder_ids = {c.frame_id(kind, j.node): j.node for j in self.joints}
        # group setpoints (SetpointGroup_Gk, SetpointAll): ID -> [(joint, its slot)]
        self._group_ids: dict[int, list[tuple[EmulatedJoint, int]]] = {}
        for lay in c.by_id.values():
            if lay.kind is FrameKind.SETPOINT_ALL:
                first = 1
            elif lay.kind is FrameKind.SETPOINT_GROUP:
                first = 3 * (lay.node - 1) + 1
            else:
                continue
            names = {s.name for s in lay.signals}
            mine = [
                (j, j.node - first + 1)
                for j in self.joints
                if f"current_{j.node - first + 1}" in names and j.node >= first
            ]
            if mine:
                self._group_ids[lay.frame_id] = mine
        # latency trace (wall clock, this process): feedback leaving -> the next setpoint arriving
        self.trace = trace
        self.latencies_s: list[float] = []
        self._fb_sent: dict[int, float] = {}
        self._estop_id = c.frame_id(FrameKind.ESTOP)
        self._sync_id = c.frame_id(FrameKind.SYNC)
        self.substeps = 0
        self._target = 0.0
        self.counters: dict[str, int] = {
            "received": 0,
            "ignored": 0,
            "estop_errors": 0,
            "sync_errors": 0,
            "sent": 0,
            "send_errors": 0,
            "recv_errors": 0,
        }
        if getattr(scenario, "hand", None) is not None:
            for j in self.joints:
                j.set_hand(scenario.hand, 0.0)

    @property
    def time(self) -> float:
        """Simulated seconds."""
        return self.substeps / self.substep_hz

    def joint(self, node: int) -> EmulatedJoint:
        return self._by_node[node]

    def set_hand(self, node: int, script: HandScript | None) -> None:
        """The person's hand on joint ``node``; the script's times start now."""
        self._by_node[node].set_hand(script, self.time)

    def stick_encoder(self, node: int, stuck: bool = True) -> None:
        """Fault injection: joint ``node``'s encoder keeps its present reading (the alive
        counter goes on, the drive's velocity estimate decays to 0), or works again."""
        self._by_node[node].physics.stick_encoder(stuck)

    def set_effects(self, node: int | None = None, **switches: Any) -> None:
        """Switch effects on a running joint (all joints when ``node`` is None)."""
        for j in self.joints if node is None else [self._by_node[node]]:
            j.scenario = j.scenario.with_effects(**switches)
            j.physics.set_effects(j.scenario.effects)

    def set_payload(self, mass_kg: float, com_m: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """An arm's tool now carries this payload (the world changes; nobody is told)."""
        if self.arm is None:
            raise ValueError("set_payload: this emulator runs single joints, not an arm")
        self.arm.set_payload(mass_kg, com_m)

    # --- frames in ---------------------------------------------------------------------
    def handle(self, msg: can.Message, now: int | None = None) -> None:
        """Apply one received frame at sub-step ``now`` (the present one unless given: the
        frame's joints must have reached it); never raises on bad payloads."""
        self.counters["received"] += 1
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.counters["ignored"] += 1
            return
        aid = msg.arbitration_id
        if now is None:
            now = self.substeps
        group = self._group_ids.get(aid)
        if group is not None:
            self._group_setpoint(aid, msg, group, now)
            return
        j = self._setpoint_ids.get(aid)
        if j is not None:
            if self.trace and j.node in self._fb_sent:
                self.latencies_s.append(time.perf_counter() - self._fb_sent.pop(j.node))
            j._now = now
            try:
                kind, _, v = self.codec.decode(aid, bytes(msg.data))
                j.drive.on_setpoint(v["current"], int(v["mode"]), int(v["counter"]), now)
            except FrameError as e:
                j.drive.counters["crc_errors" if e.reason == "crc" else "frame_errors"] += 1
            except (ValueError, TypeError, KeyError):
                j.drive.counters["frame_errors"] += 1
            j.after_input(now)
            return
        j = self._command_ids.get(aid)
        if j is not None:
            j._now = now
            try:
                _, _, v = self.codec.decode(aid, bytes(msg.data))
                j.drive.on_command(
                    int(v["command"]),
                    int(v["value"]),
                    j.physics.temperature > j.physics.p.max_temperature_C - COOL_MARGIN_K,
                )
            except (FrameError, ValueError, TypeError, KeyError):
                j.drive.counters["frame_errors"] += 1
            j.after_input(now)
            return
        if aid == self._estop_id:
            try:
                _, _, v = self.codec.decode(aid, bytes(msg.data))
            except (FrameError, ValueError, TypeError, KeyError):
                self.counters["estop_errors"] += 1
                return
            for j in self.joints:
                j._now = now
                j.drive.on_estop(int(v["action"]))
                j.after_input(now)
            return
        if aid == self._sync_id:
            if len(msg.data) != self.codec.layout(FrameKind.SYNC).dlc:
                self.counters["sync_errors"] += 1
                return
            for j in self.joints:
                if j.drive.sync_mode:
                    j.queue_feedback(now)
            return
        self.counters["ignored"] += 1

    def _group_setpoint(
        self, aid: int, msg: can.Message, group: list[tuple[EmulatedJoint, int]], now: int
    ) -> None:
        """One frame, several drives: each takes its slot; a bad frame counts on each."""
        try:
            _, _, v = self.codec.decode(aid, bytes(msg.data))
        except FrameError as e:
            for j, _ in group:
                j.drive.counters["crc_errors" if e.reason == "crc" else "frame_errors"] += 1
            return
        c = int(v["counter"])
        for j, slot in group:
            if self.trace and j.node in self._fb_sent:
                self.latencies_s.append(time.perf_counter() - self._fb_sent.pop(j.node))
            j._now = now
            j.drive.on_setpoint(v[f"current_{slot}"], int(v[f"mode_{slot}"]), c, now)
            j.after_input(now)

    def accepted_ids(self) -> set[int]:
        """The IDs these drives act on: a real drive's CAN acceptance filter lets only these
        in, so a flood on any other ID never reaches its firmware (``handle`` counts the
        rest as ignored)."""
        return {
            *self._group_ids,
            *self._setpoint_ids,
            *self._command_ids,
            self._estop_id,
            self._sync_id,
        }

    def drain(self) -> int:
        """Apply every frame waiting on the bus; returns how many."""
        n = 0
        while True:
            msg = self._recv(0.0)
            if msg is None:
                return n
            self.handle(msg)
            n += 1

    def _recv(self, timeout: float) -> can.Message | None:
        """One frame or None; a bus error is counted, never raised (the drive keeps running)."""
        try:
            return self.bus.recv(timeout=timeout)
        except (can.CanError, OSError):
            self.counters["recv_errors"] += 1
            return None

    # --- physics and frames out ----------------------------------------------------------
    def advance_to_substep(self, end: int) -> None:
        """Every joint's physics up to sub-step ``end`` (single joints from wherever each one
        is: in real time a frame advances only the joints it concerns, see ``joints_of``)."""
        if self.arm is None:
            for j in self.joints:
                if j.at < end:
                    j.advance_to(j.at, end)
                    j.at = end
            if end > self.substeps:
                self.substeps = end
            return
        now = self.substeps
        if end <= now:
            return
        self._advance_arm(now, end)
        self.substeps = end

    def joints_of(self, msg: can.Message) -> list[EmulatedJoint]:
        """The joints a received frame acts on: none for frames this node ignores (its own
        feedback heard back on a multicast bus, other nodes' frames), so no physics is run
        for them; all for e-stop and Sync."""
        aid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return []
        j = self._setpoint_ids.get(aid) or self._command_ids.get(aid)
        if j is not None:
            return [j]
        group = self._group_ids.get(aid)
        if group is not None:
            return [j for j, _ in group]
        if aid == self._estop_id or aid == self._sync_id:
            return self.joints
        return []

    def _advance_for(self, msg: can.Message, end: int) -> int:
        """Real time: bring the frame's joints (all of an arm's) to sub-step ``end`` before the
        frame applies; returns the sub-step it applies at."""
        end = max(end, self.substeps)
        js = self.joints_of(msg)
        if not js:
            return end
        if self.arm is not None or js is self.joints:
            self.advance_to_substep(end)
            return end
        for j in js:
            if j.at < end:
                j.advance_to(j.at, end)
                j.at = end
        return end

    def _advance_arm(self, now: int, end: int) -> None:
        """The arm's joints advance together, from one joint's event to the next."""
        arm = self.arm
        assert arm is not None
        js = self.joints
        f = self.substep_hz
        while now < end:
            stop = min(j.next_stop(now, end) for j in js)
            if stop > now:
                drives = [j.drive for j in js]
                arm.advance(
                    stop - now,
                    np.array([d.bridge for d in drives]),
                    np.array([d.i_cmd for d in drives]),
                    np.array([d.brake for d in drives]),
                    now / f,
                )
                now = stop
            for j in js:
                j.at_stop(now)
        for j in js:
            j._now = end

    def flush(self, late: list[float] | None = None, wall_of_sim: float = 0.0) -> int:
        """Send queued frames in time order (then ID order, as arbitration would). In real time,
        ``late`` collects how long after its due time each feedback frame left [s]."""
        out: list[tuple[int, int, can.Message]] = []
        for j in self.joints:
            if j.outbox:
                out.extend(j.outbox)
                j.outbox.clear()
        if not out:
            return 0
        out.sort(key=lambda x: (x[0], x[1]))
        send = self.bus.send
        trace = self.trace
        for _, aid, msg in out:
            try:
                send(msg)
                self.counters["sent"] += 1
                if aid in self._encoder_ids:
                    if trace:
                        self._fb_sent[self._encoder_ids[aid]] = time.perf_counter()
                    if late is not None:
                        late.append(time.perf_counter() - wall_of_sim - msg.timestamp)
            except (can.CanError, OSError):
                self.counters["send_errors"] += 1
        return len(out)

    def step(self, dt: float) -> None:
        """Lock-step: drain the bus, run the physics for ``dt`` simulated seconds, send."""
        if not dt >= 0 or math.isinf(dt):
            raise ValueError(f"dt must be a finite non-negative time, got {dt}")
        self.drain()
        self._target = max(self._target, self.time) + dt
        self.advance_to_substep(round(self._target * self.substep_hz))
        self.flush()

    def run_realtime(
        self,
        stop_event: threading.Event,
        duration: float | None = None,
        max_lag: float = 0.05,
    ) -> dict[str, float]:
        """Real time: physics follows the wall clock, each frame is applied when it arrives.

        If the process falls more than ``max_lag`` behind (a stall), the emulator skips ahead
        rather than racing to catch up, and counts the skipped time. Returns timing figures,
        including how late feedback frames left (p50/p99/max, µs, on this process's clock).
        """
        f = self.substep_hz
        wall0 = time.perf_counter()
        sim0 = self.time
        skipped = 0.0
        loops = 0
        late: list[float] = []
        while not stop_event.is_set():
            elapsed = time.perf_counter() - wall0
            if duration is not None and elapsed >= duration:
                break
            target = sim0 + elapsed - skipped
            if target - self.time > max_lag:
                skipped += target - self.time - max_lag
                target = sim0 + elapsed - skipped
            self.advance_to_substep(int(target * f))
            self.flush(late, wall0 - sim0 + skipped)
            loops += 1
            wait = self._next_due() - target
            # sleep until a frame arrives or one falls due (the physics needs no wake-ups)
            msg = self._recv(min(max(wait, 0.0), 0.02))
            while msg is not None:
                elapsed = time.perf_counter() - wall0
                self.handle(msg, self._advance_for(msg, int((sim0 + elapsed - skipped) * f)))
                msg = self._recv(0.0)
            self.flush(late, wall0 - sim0 + skipped)
        self._target = self.time
        out = {"wall_s": time.perf_counter() - wall0, "skipped_s": skipped, "loops": loops}
        if late:
            late.sort()
            for name, p in (("p50", 0.5), ("p99", 0.99)):
                out[f"feedback_late_{name}_us"] = 1e6 * late[min(len(late) - 1, int(p * len(late)))]
            out["feedback_late_max_us"] = 1e6 * late[-1]
        return out

    def _next_due(self) -> float:
        due = math.inf
        for j in self.joints:
            for s in (j.next_feedback, j.next_status, j.drive.watchdog_deadline()):
                if s is not None and s < due:
                    due = s
        return due / self.substep_hz if due != math.inf else self.time + 0.001

    # --- summaries -----------------------------------------------------------------------
    def summary(self) -> list[dict[str, Any]]:
        return [
            {
                "node": j.node,
                "state": j.drive.state.name.lower(),
                "fault": j.drive.fault.name.lower(),
                "q": j.q,
                "qd": j.qd,
                "current": j.current,
                "temperature": j.temperature,
                **j.drive.counters,
            }
            for j in self.joints
        ]
