"""Benchmarks of the daemon (issue 2, section 7): the figures, not pass/fail tests.

Each section is a function ``(quick) -> dict`` of JSON figures; ``SECTIONS`` lists them in
order, and other packages may add theirs with ``register`` (the diagnosis timing, say).

- ``codec``: µs per frame to decode feedback and encode setpoints.
- ``model``: the compensation model for 1..32 joints: term by term, compiled, numpy.
- ``peer``: the 6-joint cycle against the same cycle written with python-can + cantools.
- ``scaling``: work against joints (1, 6, 16) and rate (250, 500, 1000 Hz), both layouts.
- ``raw``: on SocketCAN (vcan0), the raw-socket hot path against python-can's Message API.
- ``work``: one daemon cycle for 6 joints on the virtual bus: drain and decode 12 feedback
  frames, compute the compensation, limit, encode and send 6 setpoints.
- ``lateness``: the real-time runner at 1 kHz for 60 s (quick: 5 s), normal scheduling and
  ``--rt``; each cycle does the 6-joint work, the 12 frames are fed between cycles.
- ``ingest``: frames per second the daemon's drain takes in from a full queue.
- ``e2e``: see ``firmware_py.sim.bench_e2e`` (two processes, udp_multicast, with-netns; the
  separate and the packed layout).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import uuid
from collections.abc import Callable

import can

from firmware_py.control.bench_peer import LayoutFeeder
from firmware_py.control.config import RobotConfig, load_config
from firmware_py.control.loop import ControlLoop
from firmware_py.control.runner import Runner, RunOptions, request_realtime
from firmware_py.control.source import CompensationController
from firmware_py.control.stats import Histogram
from firmware_py.model import Mode, ModelFile
from firmware_py.protocol import default_codec

Section = Callable[[bool], dict[str, float]]
SECTIONS: dict[str, Section] = {}


def register(name: str, fn: Section) -> None:
    """Add a section (e.g. ``diagnose``) to ``firmware-py bench``."""
    SECTIONS[name] = fn


class Feeder(LayoutFeeder):
    """Stands in for 6 drives: 12 feedback frames (encoder + current) per call, counters
    advancing, positions moving, so every cycle decodes and computes real values (the
    benchmark's ``LayoutFeeder`` in the separate-frames layout)."""

    def __init__(self, bus: can.BusABC, nodes: tuple[int, ...]) -> None:
        super().__init__(bus, nodes, "separate")


def six_joint_setup(channel: str | None = None) -> tuple[RobotConfig, ControlLoop, Feeder]:
    cfg = load_config("six_joints")
    mf = ModelFile.load(cfg.model)  # type: ignore[arg-type]
    ctl = CompensationController(
        {n: mf.joint(n) for n in cfg.nodes}, Mode.ZFZG, 1.0, shaping=cfg.shaping
    )
    ch = channel or f"bench-{uuid.uuid4().hex}"
    loop_bus = can.Bus(interface="virtual", channel=ch)
    feed_bus = can.Bus(interface="virtual", channel=ch)
    loop = ControlLoop(loop_bus, cfg, ctl)
    feeder = Feeder(feed_bus, cfg.nodes)
    feeder.feed()
    loop.cycle(0.0)  # status frames are not fed: force the running phase for the benchmark
    _force_running(loop)
    return cfg, loop, feeder


def _force_running(loop: ControlLoop) -> None:
    from firmware_py.protocol import DriveState

    for j in loop.table.joints.values():
        j.drive_state = DriveState.ENABLED
        j.status_cycle = loop.cycle_index


def _close(loop: ControlLoop, feeder: Feeder) -> None:
    loop.bus.shutdown()
    feeder.bus.shutdown()


def bench_codec(quick: bool) -> dict[str, float]:
    c = default_codec()
    feeder = Feeder(None, tuple(range(1, 7)))  # type: ignore[arg-type]
    frames = [(m.arbitration_id, bytes(m.data)) for m in feeder.frames()]
    n = 2_000 if quick else 20_000
    t0 = time.perf_counter_ns()
    for _ in range(n):
        for fid, data in frames:
            c.decode(fid, data)
    t_dec = (time.perf_counter_ns() - t0) / (n * len(frames)) / 1000.0
    t0 = time.perf_counter_ns()
    for i in range(n):
        for node in range(1, 7):
            c.setpoint(node, 1.234, 1, i)
    t_enc = (time.perf_counter_ns() - t0) / (n * 6) / 1000.0
    return {
        "codec_us_per_frame": (12 * t_dec + 6 * t_enc) / 18.0,
        "codec_decode_us": t_dec,
        "codec_encode_setpoint_us": t_enc,
    }


def _best_us(fn: Callable[[], object], reps: int, rounds: int = 5) -> float:
    """µs per call, the best of ``rounds`` (the least disturbed by the shared machine)."""
    best = math.inf
    for _ in range(rounds):
        t0 = time.perf_counter_ns()
        for _ in range(reps // rounds):
            fn()
        best = min(best, (time.perf_counter_ns() - t0) / (reps // rounds) / 1000.0)
    return best


def bench_model(quick: bool) -> dict[str, float | str]:
    """The compensation model for 1..32 joints (copies of the six-joint models): term by term
    (``JointModel.command``), the compiled straight-line function and numpy across joints.
    The controller uses the compiled one; numpy is here to show where it would start to pay."""
    import numpy as np

    from firmware_py.model.compiled import NumpyModels, compile_models

    cfg = load_config("six_joints")
    mf = ModelFile.load(cfg.model)  # type: ignore[arg-type]
    reps = 500 if quick else 5000
    out: dict[str, float | str] = {}
    best_np = "never up to 32 joints"
    for nj in (1, 6, 8, 16, 32):
        ms = {n: mf.joint(1 + (n - 1) % 6) for n in range(1, nj + 1)}
        cm, nm = compile_models(ms), NumpyModels(ms)
        x = [v for k in range(nj) for v in (0.5 + 0.01 * k, 0.1, 30.0, 1.0)]
        q, qd, temp = np.array(x[0::4]), np.array(x[1::4]), np.array(x[2::4])
        figs = [
            _best_us(
                lambda ms=ms: [m.command(0.5, 0.1, 30.0, Mode.ZFZG, 1.0) for m in ms.values()], reps
            ),
            _best_us(lambda cm=cm, x=x: cm.fn(x, 1.0), reps),
            _best_us(lambda nm=nm, a=(q, qd, temp): nm.command(*a, Mode.ZFZG, 1.0), reps),
        ]
        out[f"model_terms_{nj}j_us"], out[f"model_compiled_{nj}j_us"] = figs[0], figs[1]
        out[f"model_numpy_{nj}j_us"] = figs[2]
        if figs[2] < figs[1] and best_np.startswith("never"):
            best_np = f"from {nj} joints"
    out["model_compiled_us_per_added_joint"] = (
        out["model_compiled_32j_us"] - out["model_compiled_1j_us"]  # type: ignore[operator]
    ) / 31.0
    out["model_numpy_faster"] = best_np
    return out


def _work_cycles(n: int) -> dict[str, float]:
    _, loop, feeder = six_joint_setup()
    loop.work.reset()
    try:
        for k in range(n):
            feeder.feed()
            loop.cycle(k * 0.001)
        assert loop.phase.value == "running", loop.messages
        assert loop.table.frames >= 12 * n
    finally:
        _close(loop, feeder)
    return loop.work.summary()


def bench_work(quick: bool) -> dict[str, float | str]:
    """Work per cycle under the normal scheduler, then again under SCHED_FIFO as ``--rt`` runs
    the daemon (other processes on this shared machine then cannot preempt a cycle)."""
    n = 3_000 if quick else 30_000
    s = _work_cycles(n)
    out: dict[str, float | str] = {
        "work_p50_us": s["p50_us"],
        "work_p99_us": s["p99_us"],
        "work_max_us": s["max_us"],
    }
    rep = request_realtime(lock_memory=False)
    try:
        s = _work_cycles(n)
    finally:
        _drop_realtime()
    out.update(work_p50_rt_us=s["p50_us"], work_p99_rt_us=s["p99_us"], work_rt_got=rep.text())
    out.update(_work_without_bus(n))
    return out


def _work_without_bus(n: int) -> dict[str, float]:
    """The same cycle's own share: decode and ingest 12 frames, check, compute, limit and pack 6
    setpoints, with python-can's virtual bus (a deep copy per send, a queue per receive) left
    out. The difference to ``work`` is what the bus interface costs."""
    _, loop, feeder = six_joint_setup()
    h = Histogram("work_nobus")
    table, safety, src = loop.table, loop.safety, loop.source
    pack = loop._pack
    try:
        batches = [feeder.frames() for _ in range(n)]
        for k, frames in enumerate(batches):
            t0 = time.perf_counter_ns()
            cyc = loop.cycle_index = loop.cycle_index + 1
            for m in frames:
                table.ingest(m, cyc)
            safety.check(table.joints, cyc, running=True)
            cmds = src.commands(k * 0.001, table.joints)
            for node in loop.nodes:
                pack.message(node, safety.limit(node, cmds.get(node, 0.0)), 1, k)
            h.add_ns(time.perf_counter_ns() - t0)
        assert safety.latched is None, safety.latched
    finally:
        _close(loop, feeder)
    s = h.summary()
    return {"work_nobus_p50_us": s["p50_us"], "work_nobus_p99_us": s["p99_us"]}


def _drop_realtime() -> None:
    """Back to the normal scheduler, so the sections that follow are not measured under FIFO."""
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _run_timed(
    seconds: float, rt: bool, spin: bool = False, layout: str = "separate"
) -> tuple[Histogram, Histogram, int, str]:
    if layout == "separate":
        cfg, loop, feeder = six_joint_setup()
    else:
        from firmware_py.control.bench_peer import loop_setup

        cfg, loop, feeder = loop_setup((1, 2, 3, 4, 5, 6), layout)  # type: ignore[assignment]
    runner = Runner(loop, RunOptions(cfg.rate_hz, seconds, rt, spin, 10), say=lambda s: None)
    runner.between_cycles.append(feeder.feed)
    loop.work.reset()
    try:
        runner.run()
    finally:
        _close(loop, feeder)
        if rt:
            _drop_realtime()
    rep = runner.rt_report.text() if runner.rt_report else "normal scheduling"
    return loop.lateness, loop.work, loop.overruns, rep


def bench_lateness(quick: bool) -> dict[str, float | str]:
    seconds = 5.0 if quick else 60.0
    out: dict[str, float | str] = {"lateness_seconds": seconds}
    lat, _, over, _ = _run_timed(seconds, rt=False)
    s = lat.summary()
    out.update(
        lateness_p50_us=s["p50_us"],
        lateness_p99_us=s["p99_us"],
        lateness_max_us=s["max_us"],
        overruns_normal=float(over),
    )
    lat, work, over, rep = _run_timed(seconds, rt=True)
    s = lat.summary()
    out.update(
        lateness_p50_rt_us=s["p50_us"],
        lateness_p99_rt_us=s["p99_us"],
        lateness_max_rt_us=s["max_us"],
        overruns_60s=float(over) * (60.0 / seconds),
        rt_got=rep,
        work_p99_live_us=work.summary()["p99_us"],
    )
    lat, _, over, _ = _run_timed(seconds, rt=True, spin=True)
    s = lat.summary()
    out.update(
        lateness_p99_rt_spin_us=s["p99_us"],
        lateness_max_rt_spin_us=s["max_us"],
        overruns_rt_spin=float(over),
    )
    lat, work, over, _ = _run_timed(seconds, rt=True, layout="packed")
    out.update(
        lateness_p99_rt_packed_us=lat.summary()["p99_us"],
        overruns_60s_packed=float(over) * (60.0 / seconds),
        overruns_packed_share=float(over) / max(1.0, lat.n),
        work_p50_live_packed_us=work.summary()["p50_us"],
        work_p99_live_packed_us=work.summary()["p99_us"],
    )
    return out


def bench_ingest(quick: bool) -> dict[str, float]:
    _, loop, feeder = six_joint_setup()
    n = 20_000 if quick else 200_000
    best = 0.0
    try:
        for _ in range(3):
            frames: list[can.Message] = []
            while len(frames) < n:  # fresh counters each round, or they would all be stale
                frames.extend(feeder.frames())
            for m in frames:
                feeder.bus.send(m)
            before = loop.table.frames
            t0 = time.perf_counter()
            loop.cycle(0.0)
            dt = time.perf_counter() - t0
            got = loop.table.frames - before
            best = max(best, got / dt)
            feeder.feed()
    finally:
        _close(loop, feeder)
    return {"ingest_fps": best}


def _peer(quick: bool) -> dict[str, float | str]:
    from firmware_py.control.bench_peer import bench_peer

    return bench_peer(quick)


def _scaling(quick: bool) -> dict[str, float | str]:
    from firmware_py.control.bench_peer import bench_scaling

    return bench_scaling(quick)


def _raw(quick: bool) -> dict[str, float | str]:
    from firmware_py.control.bench_peer import bench_raw

    return bench_raw(quick)


for _name, _fn in (
    ("codec", bench_codec),
    ("model", bench_model),
    ("work", bench_work),
    ("peer", _peer),
    ("scaling", _scaling),
    ("raw", _raw),
    ("ingest", bench_ingest),
    ("lateness", bench_lateness),
):
    register(_name, _fn)  # type: ignore[arg-type]
