"""End-to-end latency with two processes over python-can's ``udp_multicast`` interface.

A feedback frame leaves the emulator; the daemon's next cycle turns it into a setpoint; the
setpoint arrives back at the emulator. Both ends of that interval are stamped in the emulator
process (one clock). To tell which feedback caused a setpoint, joint 1's feedback carries a tag
that the daemon's echo source sends back as joint 1's current: in the separate layout the
encoder's 8-bit alive counter (in mA: 256 ms before a tag repeats), in the packed layout (one
Feedback frame per joint, setpoints three joints per frame) the reported current, which the
probe overwrites with a running tag of 0..63 × 10 mA (the 4-bit counter would repeat every
16 ms). Everything else is the real loop and runner for 6 joints at 1 kHz. Only inside
``with-netns`` (a private namespace with nothing but loopback): ``run`` re-executes this module
there.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping
from pathlib import Path

import can
import numpy as np

from firmware_py.control.bus import NETNS_ENV
from firmware_py.control.config import JointLimits, make_config
from firmware_py.control.feedback import JointFeedback
from firmware_py.control.loop import ControlLoop
from firmware_py.control.runner import Runner, RunOptions
from firmware_py.fileio import write_atomic
from firmware_py.protocol import FrameError, FrameKind, default_codec

GROUP = "239.74.163.2"
NODES = (1, 2, 3, 4, 5, 6)


def with_netns_path() -> Path | None:
    for cand in (
        os.environ.get("FWPY_WITH_NETNS"),
        Path.cwd().parent / "shared" / "tools" / "with-netns",
        Path(__file__).resolve().parents[3] / "shared" / "tools" / "with-netns",
        "/work/shared/tools/with-netns",
    ):
        if cand and Path(cand).exists():
            return Path(cand)
    return None


def run(quick: bool) -> dict[str, float | str]:
    """From outside: re-execute inside with-netns, once per layout (separate, packed), and
    return the figures (``e2e_*`` separate, ``e2e_packed_*`` packed; nan if impossible)."""
    out: dict[str, float | str] = {}
    for layout, prefix in (("separate", "e2e_"), ("packed", "e2e_packed_")):
        got = _run_layout(quick, layout)
        out.update({prefix + k[len("e2e_") :]: v for k, v in got.items()})
    return out


def _run_layout(quick: bool, layout: str) -> dict[str, float | str]:
    nan = {"e2e_p50_us": math.nan, "e2e_p99_us": math.nan}
    if os.environ.get(NETNS_ENV):
        return inner(quick, layout)
    tool = with_netns_path()
    if tool is None or shutil.which("ip") is None:
        return {**nan, "e2e_note": "with-netns not found: two-process latency not measured"}
    with tempfile.TemporaryDirectory(prefix="fwpy-e2e-") as tmp:
        out = Path(tmp) / "e2e.json"
        cmd = [str(tool), sys.executable, "-m", "firmware_py.sim.bench_e2e", "inner", str(out)]
        cmd += ["--layout", layout] + (["--quick"] if quick else [])
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0 or not out.exists():
            why = (r.stderr.strip().splitlines() or ["no output"])[-1]
            return {**nan, "e2e_note": f"with-netns run failed ({r.returncode}): {why}"}
        return json.loads(out.read_text())


TAG_A = 0.01  # packed layout: one tag step in joint 1's current (the group slot's 10 mA)
TAGS = 64  # packed layout: tags before one repeats (64 ms at 1 kHz)


class EchoSource:
    """Commands joint 1 its feedback tag as current, so the setpoint names its cause: the
    encoder counter in mA (separate layout), the reported current rounded to the tag step
    (packed)."""

    def __init__(self, layout: str = "separate") -> None:
        self.packed = layout != "separate"

    def commands(self, t: float, fb: Mapping[int, JointFeedback]) -> dict[int, float]:
        j = fb[1]
        if self.packed:
            i = j.current
            return {1: round(i / TAG_A) * TAG_A if math.isfinite(i) else 0.0}
        c = j.encoder_counter
        return {1: (c if c >= 0 else 0) * 0.001}

    def finished(self, t: float) -> bool:
        return False


def inner(quick: bool, layout: str = "separate") -> dict[str, float | str]:
    """Inside the namespace: the probe emulator as a subprocess, the daemon here."""
    seconds = 3.0 if quick else 60.0  # issue 11: 60 s with 0 trips
    with tempfile.TemporaryDirectory(prefix="fwpy-probe-") as tmp:
        out = Path(tmp) / "probe.json"
        cmd = [sys.executable, "-m", "firmware_py.sim.bench_e2e", "probe", str(out), layout]
        probe = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        assert probe.stdout is not None
        if probe.stdout.readline().strip() != "ready":
            raise RuntimeError("the probe emulator did not start")
        cfg = make_config(
            NODES,
            limits=JointLimits(slew_A_per_s=1e5),
            stale_cycles=2000,
            ramp_down_s=0.001,
            layout=layout,
        )
        bus = can.Bus(interface="udp_multicast", channel=GROUP)
        loop = ControlLoop(bus, cfg, EchoSource(layout))
        runner = Runner(loop, RunOptions(1000.0, seconds, True, False, 10), say=lambda s: None)
        try:
            runner.run()
        finally:
            bus.shutdown()
            probe.send_signal(signal.SIGTERM)
            probe.wait(timeout=30)
        got = json.loads(out.read_text())
        lat = np.asarray(got["latency_us"], float)
        emu = got.get("emulator", {})
    lat_s = loop.lateness.summary()
    return {
        "e2e_layout": layout,
        "e2e_p50_us": float(np.percentile(lat, 50)) if len(lat) else math.nan,
        "e2e_p99_us": float(np.percentile(lat, 99)) if len(lat) else math.nan,
        "e2e_samples": float(len(lat)),
        "e2e_daemon_lateness_p99_us": lat_s["p99_us"],
        "e2e_daemon_overruns": float(loop.overruns),
        "e2e_rt": runner.rt_report.text() if runner.rt_report else "",
        "e2e_trips": "; ".join(m for m in loop.messages if "E-STOP" in m) or "none",
        "e2e_seconds": seconds,
        # how well the emulator process kept real time for the 6 joints
        "e2e_emulator_skipped_s": float(emu.get("skipped_s", math.nan)),
        "e2e_emulator_feedback_late_p99_us": float(emu.get("feedback_late_p99_us", math.nan)),
        "e2e_emulator_cpu_share": float(emu.get("cpu_share", math.nan)),
    }


class _StampBus:
    """The probe's bus: tags and stamps joint 1's feedback going out, and stamps the setpoints
    coming in that carry a tag back (the first one per tag and sending: the latency)."""

    def __init__(self, bus: can.BusABC, layout: str = "separate") -> None:
        c = default_codec()
        self.bus = bus
        self.codec = c
        self.packed = layout != "separate"
        if self.packed:
            self.fb = c.frame_id(FrameKind.FEEDBACK, 1)
            self.sp = c.frame_id(FrameKind.SETPOINT_GROUP, 1)
        else:
            self.fb = c.frame_id(FrameKind.ENCODER, 1)
            self.sp = c.frame_id(FrameKind.SETPOINT, 1)
        self.k = 0
        self.sent: dict[int, int] = {}
        self.answered: set[tuple[int, int]] = set()
        self.latency_us: list[float] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.fb:
            _, _, v = self.codec.decode(self.fb, msg.data)
            if self.packed:  # the tag replaces the reported current (CRC recomputed)
                self.k += 1
                tag = self.k % TAGS
                v["current"] = tag * TAG_A
                msg.data = bytearray(self.codec.encode(FrameKind.FEEDBACK, 1, **v))
            else:
                tag = int(v["counter"])
            self.sent[tag] = time.monotonic_ns()
        self.bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout)
        if msg is not None and msg.arbitration_id == self.sp:
            now = time.monotonic_ns()
            try:
                _, _, v = self.codec.decode(self.sp, msg.data)
            except FrameError:
                return msg
            if self.packed:
                mode, tag = v["mode_1"], round(v["current_1"] / TAG_A)
            else:
                mode, tag = v["mode"], round(v["current"] / 0.001) & 0xFF
            t_sent = self.sent.get(tag)
            key = (tag, t_sent or 0)
            if mode == 1 and t_sent is not None and key not in self.answered:
                self.answered.add(key)  # only the first setpoint a feedback frame causes
                self.latency_us.append((now - t_sent) / 1000.0)
        return msg

    def shutdown(self) -> None:
        self.bus.shutdown()


def probe(out: Path, layout: str = "separate") -> None:
    from firmware_py.emulator import EmulatorNode, load_scenario

    # latency, not safety, is measured here: a late cycle must not end the run in a timeout
    sc = load_scenario("teo_shoulder").replace_drive(watchdog_ms=2000.0)
    bus = _StampBus(can.Bus(interface="udp_multicast", channel=GROUP), layout)
    node = EmulatorNode(bus, sc, nodes=list(NODES), layout=layout)  # type: ignore[arg-type]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda s, f: stop.set())
    with contextlib.suppress(OSError):  # it stands in for hardware: do not let it starve
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
    print("ready", flush=True)
    cpu0 = time.process_time()
    timing = node.run_realtime(stop)
    timing["cpu_share"] = (time.process_time() - cpu0) / max(timing["wall_s"], 1e-9)
    write_atomic(out, json.dumps({"latency_us": bus.latency_us, "emulator": timing}))
    bus.shutdown()


def main(argv: list[str]) -> int:
    if not os.environ.get(NETNS_ENV):
        print("bench_e2e: only inside with-netns (udp_multicast must not reach the network)")
        return 2
    if argv[0] == "probe":
        probe(Path(argv[1]), argv[2] if len(argv) > 2 else "separate")
        return 0
    layout = argv[argv.index("--layout") + 1] if "--layout" in argv else "separate"
    res = inner("--quick" in argv, layout)
    write_atomic(argv[1], json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
