"""Side-by-side figures (issue 11): the daemon's cycle against the same cycle written as a user
would write it with python-can and cantools, in the same run, on the same bus, with the same
frames; and the cycle's cost against joint count, frame layout and rate.

The *peer* is what a careful user writes without this project: ``db.decode_message`` for each
received frame, the model's gravity, Coulomb and viscous friction as plain ``math``,
``message.encode`` for each setpoint and a bitwise CRC-8 loop, one ``can.Message`` per frame.
Both cycles drain the same 12 feedback frames (fed between cycles, outside the timing) and send
6 setpoints. Blocks of the two alternate, so a burst of load on the shared machine hits both.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable

import can
import cantools

from firmware_py.control.config import JointLimits, RobotConfig, load_config, make_config
from firmware_py.control.loop import ControlLoop
from firmware_py.control.source import CompensationController
from firmware_py.control.stats import Histogram
from firmware_py.model import JointModel, Mode, ModelFile
from firmware_py.protocol import DriveState, FrameKind, default_codec

SIX_LIMITS = JointLimits(q_min=-2.0, q_max=2.6, velocity=3.0, current=5.0, slew_A_per_s=200.0)


def models_for(nodes: tuple[int, ...]) -> dict[int, JointModel]:
    """The six-joint benchmark models, repeated for more joints."""
    mf = ModelFile.load(load_config("six_joints").model)  # type: ignore[arg-type]
    return {n: mf.joint(1 + (n - 1) % 6) for n in nodes}


FEED_PERIOD = 2048  # the feeder's frames repeat after this many calls (counters wrap in it)


class LayoutFeeder:
    """Stands in for the drives: per call, each joint's feedback in the layout (Encoder +
    Current, or one Feedback frame), counters advancing and positions moving. The frames of
    one period are built once and sent again (python-can copies a frame per receiver), so the
    drives' stand-in costs the benchmarked process its sends only, as hardware would cost it
    nothing."""

    def __init__(self, bus: can.BusABC | None, nodes: tuple[int, ...], layout: str) -> None:
        self.bus, self.nodes, self.layout = bus, nodes, layout
        self.codec = default_codec()
        self.k = 0
        self._made: dict[int, list[can.Message]] = {}

    def frames(self) -> list[can.Message]:
        self.k += 1
        key = self.k % FEED_PERIOD
        out = self._made.get(key)
        if out is None:
            out = self._made[key] = self._build(key)
        return out

    def _build(self, k: int) -> list[can.Message]:
        c = self.codec
        out = []
        half = FEED_PERIOD // 2
        for n in self.nodes:
            ph = ((k + n) % FEED_PERIOD) / half  # a triangle: no jump the plausibility check trips
            q = 0.5 + 0.3 * (ph if ph <= 1.0 else 2.0 - ph)
            if self.layout == "separate":
                out.append(
                    c.message(FrameKind.ENCODER, n, position=q, velocity=0.1, counter=k & 0xFF)
                )
                out.append(
                    c.message(
                        FrameKind.CURRENT,
                        n,
                        current=0.8,
                        bus_voltage=24.0,
                        temperature=30.0,
                        counter=k & 0xFF,
                    )
                )
            else:
                m = c.message(
                    FrameKind.FEEDBACK, n, position=q, velocity=0.1, current=0.8, counter=k & 0xF
                )
                m.is_fd = m.bitrate_switch = self.layout == "fd"
                out.append(m)
        return out

    def feed(self) -> None:
        assert self.bus is not None
        for m in self.frames():
            self.bus.send(m)
        while self.bus.recv(0.0) is not None:  # the setpoints the cycle sent
            pass


def loop_setup(
    nodes: tuple[int, ...], layout: str = "separate", rate_hz: float = 1000.0
) -> tuple[RobotConfig, ControlLoop, LayoutFeeder]:
    cfg = make_config(nodes, layout=layout, rate_hz=rate_hz, limits=SIX_LIMITS, status_hz=50.0)
    ctl = CompensationController(models_for(nodes), Mode.ZFZG, 1.0)
    ch = f"bench-{uuid.uuid4().hex}"
    loop = ControlLoop(can.Bus(interface="virtual", channel=ch), cfg, ctl)
    feeder = LayoutFeeder(can.Bus(interface="virtual", channel=ch), nodes, layout)
    feeder.feed()
    loop.cycle(0.0)
    for j in loop.table.joints.values():  # status frames are not fed: force the running phase
        j.drive_state = DriveState.ENABLED
        j.status_cycle = loop.cycle_index
    return cfg, loop, feeder


def close(loop: ControlLoop, feeder: LayoutFeeder) -> None:
    loop.bus.shutdown()
    if feeder.bus is not None:
        feeder.bus.shutdown()


# --- the peer -------------------------------------------------------------------------------
def crc8_bitwise(data: bytes) -> int:
    """CRC-8/SAE-J1850 as a user writes it from the specification: bit by bit."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


class PeerCycle:
    """The 6-joint cycle with python-can + cantools + math: gravity a·cos q + b·sin q,
    directional Coulomb c±·sign(q̇) and viscous (the model's table slopes), the friction
    weighted by tanh(|q̇|/0.01) against chatter as the controller does, clamp, encode, CRC-8,
    send. Parameters are read from the same model file."""

    def __init__(self, bus: can.BusABC, models: dict[int, JointModel], limit_A: float) -> None:
        self.bus = bus
        self.recv: Callable[[float], can.Message | None] = bus.recv
        self.send: Callable[[can.Message], None] = bus.send
        self.db = cantools.database.load_file(str(default_codec().dbc_path))
        self.limit = limit_A
        self.params = {}
        for n, m in models.items():
            g, c, t = m.term("gravity"), m.term("coulomb"), m.term("table")
            assert g is not None and c is not None and t is not None
            bp, tc = t.breakpoints, t.coefs  # type: ignore[attr-defined]
            self.params[n] = (
                float(g.coefs[0]),
                float(g.coefs[1]),
                float(c.coefs[0]),
                float(c.coefs[1]),
                0.01,  # the controller's default tanh width
                float((tc[2] - tc[1]) / (bp[2] - bp[1])),  # viscous slope, q̇ > 0
                float((tc[1] - tc[0]) / (bp[1] - bp[0])),  # q̇ < 0
            )
        self.state = {n: {"q": 0.0, "qd": 0.0, "i": 0.0, "t": 25.0} for n in models}
        self.counter = dict.fromkeys(models, 0)
        self.last: dict[int, float] = {}

    def cycle(self) -> None:
        db, state, recv, send = self.db, self.state, self.recv, self.send
        while True:
            msg = recv(0.0)
            if msg is None:
                break
            fid = msg.arbitration_id
            try:
                d = db.decode_message(fid, msg.data)
            except (KeyError, ValueError, cantools.database.DecodeError):
                continue
            node = fid & 0xFF
            if node not in state:
                continue
            if 0x200 < fid < 0x220:
                state[node]["q"] = d["position"]
                state[node]["qd"] = d["velocity"]
            elif 0x300 < fid < 0x320:
                state[node]["i"] = d["current"]
                state[node]["t"] = d["temperature"]
        for node, (a, b, cp, cn, eps, vp, vn) in self.params.items():
            q, qd = state[node]["q"], state[node]["qd"]
            friction = (cp if qd > 0 else cn if qd < 0 else 0.0) * math.copysign(1.0, qd)
            friction += (vp if qd > 0 else vn) * qd
            i = a * math.cos(q) + b * math.sin(q) + math.tanh(abs(qd) / eps) * friction
            i = max(-self.limit, min(self.limit, i))
            self.last[node] = i
            c = self.counter[node] = (self.counter[node] + 1) & 0xF
            m = db.get_message_by_name(f"Setpoint_J{node}")
            data = bytearray(m.encode({"current": i, "mode": 1, "counter": c, "crc": 0}))
            data[3] = crc8_bitwise(bytes([0x100 + node & 0xFF, (0x100 + node) >> 8]) + data[:3])
            send(can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=False))


def _timed(fn: Callable[[], None], feed: Callable[[], None], n: int, h: Histogram) -> None:
    for _ in range(n):
        feed()
        t0 = time.perf_counter_ns()
        fn()
        h.add_ns(time.perf_counter_ns() - t0)


def bench_peer(quick: bool) -> dict[str, float | str]:
    """Ours (separate, packed and CAN FD layouts) against the peer, alternating blocks in one
    run. The peer always moves the 18 separate frames, as a user's cycle would."""
    nodes = (1, 2, 3, 4, 5, 6)
    blocks, per = (6, 300) if quick else (20, 1000)
    _, ours, feed_ours = loop_setup(nodes)
    _, packed, feed_packed = loop_setup(nodes, "packed")
    _, fdl, feed_fd = loop_setup(nodes, "fd")
    ch = f"peer-{uuid.uuid4().hex}"
    peer_bus, peer_feed_bus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    peer = PeerCycle(peer_bus, models_for(nodes), SIX_LIMITS.current)
    peer_feed = LayoutFeeder(peer_feed_bus, nodes, "separate")
    h = {k: Histogram(k) for k in ("ours", "packed", "fd", "peer")}
    t = [0.0]

    def ours_cycle() -> None:
        t[0] += 0.001
        ours.cycle(t[0])

    def packed_cycle() -> None:
        packed.cycle(t[0])

    def fd_cycle() -> None:
        fdl.cycle(t[0])

    try:
        for _ in range(blocks):
            _timed(ours_cycle, feed_ours.feed, per, h["ours"])
            _timed(peer.cycle, peer_feed.feed, per, h["peer"])
            _timed(packed_cycle, feed_packed.feed, per, h["packed"])
            _timed(fd_cycle, feed_fd.feed, per, h["fd"])
        for lp in (ours, packed, fdl):
            assert lp.safety.latched is None, lp.safety.latched
        diff = max(abs(peer.last[n] - ours.last_cmd[n]) for n in nodes)
        peer_nobus = _peer_nobus(peer, peer_feed, blocks * per // 2)
        ours_nobus = _work_nobus(ours, feed_ours, blocks * per // 2)
    finally:
        close(ours, feed_ours)
        close(packed, feed_packed)
        close(fdl, feed_fd)
        peer_bus.shutdown()
        peer_feed_bus.shutdown()
    s = {k: v.summary() for k, v in h.items()}
    return {
        "peer_p50_us": s["peer"]["p50_us"],
        "peer_p99_us": s["peer"]["p99_us"],
        "ours_p50_us": s["ours"]["p50_us"],
        "ours_p99_us": s["ours"]["p99_us"],
        "ours_packed_p50_us": s["packed"]["p50_us"],
        "ours_packed_p99_us": s["packed"]["p99_us"],
        "speedup_vs_cantools_loop": s["peer"]["p50_us"] / s["ours"]["p50_us"],
        "speedup_packed_vs_cantools_loop": s["peer"]["p50_us"] / s["packed"]["p50_us"],
        "ours_fd_p50_us": s["fd"]["p50_us"],
        "ours_fd_p99_us": s["fd"]["p99_us"],
        "speedup_fd_vs_cantools_loop": s["peer"]["p50_us"] / s["fd"]["p50_us"],
        "peer_nobus_p50_us": peer_nobus,
        "ours_nobus_p50_us": ours_nobus,
        "speedup_nobus_vs_cantools_loop": peer_nobus / ours_nobus,
        "peer_vs_ours_max_diff_A": diff,
        "peer_frames_per_cycle": 18.0,
        "ours_packed_frames_per_cycle": 8.0,
        "ours_fd_frames_per_cycle": 7.0,
    }


def _peer_nobus(peer: PeerCycle, feeder: LayoutFeeder, n: int) -> float:
    """The peer's cycle with the frames handed over directly and the setpoints kept."""
    h = Histogram("peer_nobus")
    sent: list[can.Message] = []
    recv, send = peer.recv, peer.send
    try:
        peer.send = sent.append  # type: ignore[assignment]
        for _ in range(min(n, 2000)):
            frames = feeder.frames()
            it = iter(frames)
            peer.recv = lambda timeout, it=it: next(it, None)  # type: ignore[misc]
            t0 = time.perf_counter_ns()
            peer.cycle()
            h.add_ns(time.perf_counter_ns() - t0)
            sent.clear()
    finally:
        peer.recv, peer.send = recv, send
    return h.summary()["p50_us"]


def bus_cost(quick: bool) -> dict[str, float]:
    """python-can's in-process virtual bus alone: µs per send (it deep-copies the message for
    every other bus on the channel) and per receive, for an 8-byte frame."""
    ch = f"cost-{uuid.uuid4().hex}"
    a, b = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    n = 5_000 if quick else 50_000
    msg = can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False)
    try:
        t0 = time.perf_counter_ns()
        for _ in range(n):
            a.send(msg)
        send = (time.perf_counter_ns() - t0) / n / 1000.0
        t0 = time.perf_counter_ns()
        for _ in range(n):
            b.recv(0.0)
        recv = (time.perf_counter_ns() - t0) / n / 1000.0
    finally:
        a.shutdown()
        b.shutdown()
    return {"virtual_send_us": send, "virtual_recv_us": recv}


def bench_scaling(quick: bool) -> dict[str, float | str]:
    """Work per cycle against joints (1, 6, 16; separate and packed) on the virtual bus and
    without it; and against rate (250, 500, 1000 Hz) in the real-time runner, 6 joints."""
    from firmware_py.control.runner import Runner, RunOptions

    n = 1_000 if quick else 5_000
    out: dict[str, float | str] = {}
    out.update(bus_cost(quick))
    for nj in (1, 6, 16):
        nodes = tuple(range(1, nj + 1))
        for layout in ("separate", "packed"):
            _, loop, feeder = loop_setup(nodes, layout)
            try:
                loop.work.reset()
                for k in range(n):
                    feeder.feed()
                    loop.cycle(k * 0.001)
                assert loop.safety.latched is None, loop.safety.latched
                w = loop.work.summary()
                nobus = _work_nobus(loop, feeder, n)
            finally:
                close(loop, feeder)
            tag = f"{nj}j_{layout}"
            out[f"work_{tag}_p50_us"], out[f"work_{tag}_p99_us"] = w["p50_us"], w["p99_us"]
            out[f"work_nobus_{tag}_p50_us"] = nobus
    seconds = 2.0 if quick else 10.0
    for hz in (250.0, 500.0, 1000.0):
        for layout in ("separate", "packed"):
            _, loop, feeder = loop_setup((1, 2, 3, 4, 5, 6), layout, hz)
            runner = Runner(loop, RunOptions(hz, seconds, False, False, 10), say=lambda s: None)
            runner.between_cycles.append(feeder.feed)
            loop.work.reset()
            try:
                runner.run()
            finally:
                close(loop, feeder)
            w = loop.work.summary()
            tag = f"{int(hz)}hz_{layout}"
            out[f"rate_{tag}_work_p50_us"] = w["p50_us"]
            out[f"rate_{tag}_cpu_share"] = w["mean_us"] * hz / 1e6
            out[f"rate_{tag}_overruns"] = float(loop.overruns)
    return out


def _work_nobus(loop: ControlLoop, feeder: LayoutFeeder, n: int) -> float:
    """p50 of the cycle's own share: ingest the frames, check, compute, limit, pack, with the
    virtual bus left out (frames handed over directly, packed setpoints not sent)."""
    h = Histogram("nobus")
    table, safety, src = loop.table, loop.safety, loop.source
    group, pack = loop._group, loop._pack
    batches = [feeder.frames() for _ in range(min(n, 2000))]
    for k, frames in enumerate(batches):
        t0 = time.perf_counter_ns()
        cyc = loop.cycle_index = loop.cycle_index + 1
        for m in frames:
            table.ingest(m, cyc)
        safety.check(table.joints, cyc, running=True)
        cmds = src.commands(k * 0.001, table.joints)
        cur = {node: safety.limit(node, cmds.get(node, 0.0)) for node in loop.nodes}
        if group is not None:
            group.messages(cur, 1)
        else:
            for node, i in cur.items():
                pack.message(node, i, 1, k)
        h.add_ns(time.perf_counter_ns() - t0)
    return h.summary()["p50_us"]


def bench_raw(quick: bool) -> dict[str, float | str]:
    """On SocketCAN vcan0 (inside ../shared/tools/with-vcan): the 6-joint cycle with the raw
    socket path against python-can's Message API, and the peer, alternating blocks."""
    try:
        probe = can.Bus(interface="socketcan", channel="vcan0")
    except (OSError, can.CanError, ImportError, ValueError) as e:
        return {"raw_note": f"no SocketCAN vcan0 here ({e}); run it under with-vcan"}
    probe.shutdown()
    nodes = (1, 2, 3, 4, 5, 6)
    blocks, per = (4, 200) if quick else (10, 1000)
    cfg = make_config(nodes, limits=SIX_LIMITS, status_hz=50.0)
    made: list[can.BusABC] = []

    def bus() -> can.BusABC:
        b = can.Bus(interface="socketcan", channel="vcan0")
        made.append(b)
        return b

    loops = {}
    for name, raw in (("raw", True), ("message", False)):
        lp = ControlLoop(
            bus(), cfg, CompensationController(models_for(nodes), Mode.ZFZG, 1.0), raw=raw
        )
        loops[name] = lp
    assert loops["raw"].raw is not None and loops["message"].raw is None
    feeder = LayoutFeeder(bus(), nodes, "separate")
    peer = PeerCycle(bus(), models_for(nodes), SIX_LIMITS.current)
    h = {k: Histogram(k) for k in ("raw", "message", "peer")}
    t = [0.0]

    def feed() -> None:
        feeder.feed()
        time.sleep(0.0005)  # let the kernel deliver to every socket

    def drop_others(keep: object) -> None:
        for lp in loops.values():
            if lp is not keep:
                while lp.bus.recv(0.0) is not None:
                    pass
        if keep is not peer:
            while peer.bus.recv(0.0) is not None:
                pass

    try:
        for lp in loops.values():
            feed()
            lp.cycle(0.0)
            for j in lp.table.joints.values():
                j.drive_state = DriveState.ENABLED
                j.status_cycle = lp.cycle_index
        for _ in range(blocks):
            for name, fn in (
                ("raw", lambda: loops["raw"].cycle(t[0])),
                ("message", lambda: loops["message"].cycle(t[0])),
                ("peer", peer.cycle),
            ):
                keep = peer if name == "peer" else loops[name]
                for _ in range(per):
                    feed()
                    drop_others(keep)
                    t[0] += 0.001
                    t0 = time.perf_counter_ns()
                    fn()
                    h[name].add_ns(time.perf_counter_ns() - t0)
        frames_raw = loops["raw"].table.frames
    finally:
        for b in made:
            b.shutdown()
    s = {k: v.summary() for k, v in h.items()}
    return {
        "raw_work_p50_us": s["raw"]["p50_us"],
        "raw_work_p99_us": s["raw"]["p99_us"],
        "message_work_p50_us": s["message"]["p50_us"],
        "message_work_p99_us": s["message"]["p99_us"],
        "raw_peer_p50_us": s["peer"]["p50_us"],
        "raw_speedup_vs_message_api": s["message"]["p50_us"] / s["raw"]["p50_us"],
        "raw_speedup_vs_cantools_loop": s["peer"]["p50_us"] / s["raw"]["p50_us"],
        "raw_frames_in": float(frames_raw),
    }
