"""The emulator as its own process for the vcan tests and the vcan bench, reporting on its own
step clock.

It runs ``EmulatorNode.run_realtime`` on a SocketCAN channel (the emulator's real-time mode, as
``firmware-py emulate`` does) and, on SIGTERM, writes a JSON report: every drive event with its
sub-step, the sub-step of the last accepted setpoint, when EStop frames arrived, and (sub-step,
q) samples, so the tests judge reactions in the emulator's sub-steps, not in wall time.
SIGUSR1 injects a fault: every joint's encoder sticks and a hand drags joint 1 0.2 rad down
at 0.4 rad/s peak (the back-EMF stuck-encoder check's case); SIGUSR2 ends it (the encoders
work again, the hand lets go), so the bench can repeat it. The report also has the sub-steps of
every setpoint received per node and the fault's onsets and e-stop arrivals with joint 1's q.
Its socket lets in only the IDs the drives act on (``EmulatorNode.accepted_ids``), as a real
drive's CAN acceptance filter does.

usage: python -m firmware_py.sim.emulator_proc CHANNEL NODES FEEDBACK_HZ Q0_RAD OUT_JSON
       [WATCHDOG_MS]
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time

import can

from firmware_py.emulator import EmulatorNode, HandScript, SpringDrag, load_scenario
from firmware_py.protocol import FrameKind, default_codec
from firmware_py.sim.experiments import representable


def main() -> int:
    channel, nodes_s, hz_s, q0_s, out = sys.argv[1:6]
    nodes = [int(n) for n in nodes_s.split(",")]
    sc = representable(load_scenario("teo_shoulder"))
    watchdog_ms = float(sys.argv[6]) if len(sys.argv) > 6 else 20.0
    sc = sc.replace_drive(feedback_hz=float(hz_s), status_hz=25.0, watchdog_ms=watchdog_ms)
    sc = sc.replace_joint(q_init_rad=float(q0_s))
    bus = can.Bus(interface="socketcan", channel=channel)
    node = EmulatorNode(bus, sc, nodes=nodes)
    # the drives' acceptance filter, in the kernel: a flood on another ID (cangen on 0x7F0)
    # must not hold these drives in their drain past their watchdog, as it held no real drive
    bus.set_filters(
        [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in node.accepted_ids()]
    )
    codec = default_codec()
    estop_id = codec.frame_id(FrameKind.ESTOP)
    setpoint_ids = {codec.frame_id(FrameKind.SETPOINT, n): n for n in nodes}
    estop_rx: list[int] = []
    estop_q: list[float] = []  # joint 1's true q when each e-stop frame arrived
    setpoint_rx: dict[int, list[int]] = {n: [] for n in nodes}
    handle = node.handle

    def recording_handle(msg: can.Message, now: int | None = None) -> None:
        at = node.substeps if now is None else now
        if msg.arbitration_id == estop_id:
            estop_rx.append(at)
            estop_q.append(node.joint(nodes[0]).q)
        elif (n := setpoint_ids.get(msg.arbitration_id)) is not None:
            setpoint_rx[n].append(at)
        handle(msg, now)

    node.handle = recording_handle  # type: ignore[method-assign]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda s, f: stop.set())

    onsets: list[tuple[int, float]] = []  # (sub-step, joint 1's q) of each SIGUSR1

    def stuck_and_drag(signum: int, frame: object) -> None:  # runs in the main thread
        for n in nodes:
            node.stick_encoder(n)
        q = node.joint(nodes[0]).q
        onsets.append((node.substeps, q))
        drag = SpringDrag(0.0, 0.94, q, q - 0.2, 300.0, 30.0, None)  # peak 0.4 rad/s
        node.set_hand(nodes[0], HandScript([drag]))

    def unstick(signum: int, frame: object) -> None:
        for n in nodes:
            node.stick_encoder(n, False)
        node.set_hand(nodes[0], None)

    signal.signal(signal.SIGUSR1, stuck_and_drag)
    signal.signal(signal.SIGUSR2, unstick)
    samples: list[tuple[int, list[float]]] = []

    def sampler() -> None:
        while not stop.is_set():
            samples.append((node.substeps, [j.q for j in node.joints]))
            time.sleep(0.01)

    threading.Thread(target=sampler, daemon=True).start()
    with contextlib.suppress(OSError):  # it stands in for hardware, which does not starve
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
    print("ready", flush=True)
    node.run_realtime(stop)
    report = {
        "substep_hz": node.substep_hz,
        "substeps": node.substeps,
        "estop_rx": estop_rx,
        "estop_q": estop_q,
        "setpoint_rx": {str(n): s for n, s in setpoint_rx.items()},
        "stuck_onsets": onsets,
        "samples": samples,
        "joints": [
            {
                "node": j.node,
                "state": j.drive.state.name,
                "events": [(s, n) for s, _, n in j.events],
                "last_feed": j.drive.last_feed,
                "watchdog_substeps": j.drive.watchdog_substeps,
                "brake": j.brake_engaged,
                "counters": dict(j.drive.counters),
            }
            for j in node.joints
        ],
    }
    with open(out, "w") as f:
        json.dump(report, f)
    bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
