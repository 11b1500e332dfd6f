"""The cheaper cycle's code paths (issue 11, session 4) against the plain ones they replace:
the generated group packer against its loop, Message objects refilled in place against new
ones, the table's one-loop drain against ``ingest`` frame by frame, and a whole loop that
refills against one that builds new Messages, on real python-can virtual buses."""

from __future__ import annotations

import math
import uuid

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.control import CompensationController, JointLimits, make_config
from firmware_py.control.bench_peer import LayoutFeeder, models_for
from firmware_py.control.feedback import FeedbackTable
from firmware_py.control.loop import ControlLoop
from firmware_py.control.setpoint_pack import GroupPacker
from firmware_py.model import Mode
from firmware_py.protocol import DriveState, FrameKind, default_codec, frame_crc

CODEC = default_codec()
SIX = (1, 2, 3, 4, 5, 6)
LIMITS = JointLimits(q_min=-2.0, q_max=2.6, velocity=3.0, current=5.0, slew_A_per_s=200.0)

currents = st.one_of(
    st.floats(-40.0, 40.0, allow_nan=False),
    st.sampled_from([0.0, -0.0, 0.005, -0.005, 10.23, -10.24, 1e9, -1e9]),
)


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(["packed", "fd"]),
    st.lists(st.integers(1, 16), min_size=1, max_size=16, unique=True),
    st.lists(st.dictionaries(st.integers(1, 16), currents), min_size=1, max_size=20),
    st.lists(st.sampled_from([0, 1, 2, 3]), min_size=20, max_size=20),
)
def test_generated_group_packer_equals_its_loop(layout, nodes, cycles, modes) -> None:
    """payloads (generated), refill (generated, in place) and payloads_loop: the same bytes
    and counters cycle after cycle (counters wrap; nodes missing from the dict are 0 A)."""
    nodes = tuple(sorted(nodes))
    gen, ref, loop = (GroupPacker(CODEC, nodes, layout) for _ in range(3))
    msgs = ref.refill({}, 0)  # the objects refill writes into, every call
    loop.payloads_loop({}, 0)
    gen.payloads({}, 0)
    for k, cur in enumerate(cycles * 2):  # > 16 cycles: the 4-bit counters wrap
        mode = modes[k % len(modes)]
        want = loop.payloads_loop(cur, mode)
        assert gen.payloads(cur, mode) == want
        got = ref.refill(cur, mode)
        assert got is msgs and all(a is b for a, b in zip(got, msgs, strict=True))
        assert [(m.arbitration_id, m.is_fd, bytes(m.data)) for m in got] == want
        assert all(isinstance(m.data, bytearray) and m.dlc == len(m.data) for m in got)
        assert [(m.arbitration_id, m.is_fd, bytes(m.data)) for m in gen.messages(cur, mode)] == [
            (fid, fd, data) for fid, fd, data in loop.payloads_loop(cur, mode)
        ]
        ref.payloads_loop(cur, mode)  # keep ref's counters with gen's (messages advanced gen)
    assert gen.counters == loop.counters == ref.counters


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    node = draw(st.sampled_from((1, 1, 2, 7)))  # 7: a node the table does not control
    kind = draw(st.sampled_from((FrameKind.FEEDBACK, FrameKind.ENCODER, FrameKind.STATUS)))
    lay = CODEC.layout(kind, node)
    body = bytearray(draw(st.binary(min_size=lay.dlc, max_size=lay.dlc)))
    if lay.crc_byte is not None and draw(st.booleans()):  # random fields under a valid CRC
        body[lay.crc_byte] = frame_crc(lay.frame_id, body[: lay.crc_byte])
    how = draw(st.sampled_from(("data", "data", "data", "error", "remote", "extended", "short")))
    if how == "short":
        body = body[: draw(st.integers(0, lay.dlc - 1))]
    return can.Message(
        arbitration_id=lay.frame_id if how != "error" else draw(st.sampled_from((0x40, 0x04))),
        data=body if how != "remote" else None,
        is_extended_id=how == "extended",
        is_remote_frame=how == "remote",
        is_error_frame=how == "error",
        dlc=lay.dlc if how == "remote" else None,
    )


def _state(t: FeedbackTable) -> tuple:
    def norm(v: object) -> object:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    joints = {n: tuple(norm(getattr(j, s)) for s in j.__slots__) for n, j in t.joints.items()}
    return (
        joints,
        dict(t.bad_frames),
        dict(t.unknown_ids),
        t.other_nodes,
        t.ignored_kinds,
        t.frames,
        t.bus_errors,
    )


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(frames(), max_size=8), min_size=1, max_size=12))
def test_drain_equals_ingest_frame_by_frame(batches: list[list[can.Message]]) -> None:
    """FeedbackTable.drain over a real virtual bus against ingest of the same frames one by
    one: every slot and counter equal; ``seen`` gets every frame in order."""
    ch = f"drain-{uuid.uuid4().hex}"
    tx, rx = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    drained, single = FeedbackTable((1, 2)), FeedbackTable((1, 2))
    seen: list[can.Message] = []
    try:
        for cycle, batch in enumerate(batches, start=1):
            for m in batch:
                tx.send(m)
            assert drained.drain(rx.recv, cycle, seen.append) is None
            for m in batch:
                single.ingest(m, cycle)
            assert [(m.arbitration_id, bytes(m.data)) for m in seen] == [
                (m.arbitration_id, bytes(m.data)) for m in batch
            ]
            seen.clear()
            assert _state(drained) == _state(single)
    finally:
        tx.shutdown()
        rx.shutdown()


def test_drain_returns_the_receive_error_and_counts_what_came_before() -> None:
    ch = f"drain-{uuid.uuid4().hex}"
    tx, rx = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    t = FeedbackTable((1,))
    tx.send(CODEC.message(FrameKind.FEEDBACK, 1, position=0.1, velocity=0.0, current=0.0))
    got: list[can.Message | None] = [rx.recv(1.0)]
    tx.shutdown()
    rx.shutdown()  # a closed bus raises on recv, as an interface that went down does

    def recv(timeout: float) -> can.Message | None:
        if got:
            return got.pop()
        return rx.recv(timeout)

    err = t.drain(recv, 1)
    assert isinstance(err, can.CanError)
    assert t.frames == 1 and t.joints[1].encoder_cycle == 1


def _loop(layout: str, ch: str, recorder: object | None = None) -> ControlLoop:
    cfg = make_config(SIX, layout=layout, limits=LIMITS, status_hz=50.0)
    ctl = CompensationController(models_for(SIX), Mode.ZFZG, 1.0)
    bus = can.Bus(interface="virtual", channel=ch)
    return ControlLoop(bus, cfg, ctl, recorder=recorder)  # type: ignore[arg-type]


class _Keep:
    """A recorder that keeps every Message object it is given (as the file recorder does)."""

    def __init__(self) -> None:
        self.kept: list[can.Message] = []

    def add(self, msg: can.Message, *, rx: bool) -> None:
        if not rx:
            self.kept.append(msg)


def test_a_loop_refilling_its_messages_sends_what_one_building_new_ones_sends() -> None:
    """Two loops, the same feedback: one refills the same Message objects (virtual bus, no
    recorder), one builds new ones (a recorder keeps them). Every frame heard on the bus is
    the same, and the recorder's objects are not changed by later cycles."""
    for layout in ("packed", "fd"):
        chans = [f"refill-{uuid.uuid4().hex}" for _ in range(2)]
        keep = _Keep()
        loops = [_loop(layout, chans[0]), _loop(layout, chans[1], keep)]
        assert loops[0]._refill and not loops[1]._refill
        feeders = [
            LayoutFeeder(can.Bus(interface="virtual", channel=c), SIX, layout) for c in chans
        ]
        heard: list[list[tuple[int, bytes]]] = [[], []]
        snapshot: list[tuple[int, bytes]] = []
        try:
            for k in range(300):
                for lp, fd, got in zip(loops, feeders, heard, strict=True):
                    for m in fd.frames():
                        fd.bus.send(m)
                    lp.cycle(k * 0.001)
                    if k == 0:  # no Status frames are fed: the drives say enabled once
                        for j in lp.table.joints.values():
                            j.drive_state = DriveState.ENABLED
                            j.status_cycle = lp.cycle_index
                    while (m := fd.bus.recv(0.0)) is not None:
                        got.append((m.arbitration_id, bytes(m.data)))
                if k == 150:  # the recorder's objects as they were sent
                    snapshot = [(m.arbitration_id, bytes(m.data)) for m in keep.kept]
            for lp in loops:
                assert lp.phase.value == "running" and lp.safety.latched is None
            assert heard[0] == heard[1]
            assert len(set(heard[0])) > 250  # the currents and counters change every cycle
            sent = {fid for fid, _ in heard[0]}
            setpoint_ids = {fid for fid, _, _, _, _ in loops[0]._group.frames}  # type: ignore[union-attr]
            assert setpoint_ids <= sent
            assert [(m.arbitration_id, bytes(m.data)) for m in keep.kept[: len(snapshot)]] == (
                snapshot
            )
            assert len({id(m) for m in keep.kept}) == len(keep.kept)  # new objects each time
        finally:
            for lp in loops:
                lp.bus.shutdown()
            for fd in feeders:
                fd.bus.shutdown()


def test_the_back_emf_check_judges_every_bridge_frame_while_the_joint_moves() -> None:
    """The loop's stuck check skips its work while no joint is frozen, but the back-EMF check
    before it must still take every Bridge frame: a joint dragged by a hand (its encoder never
    frozen) with the motor's data configured has each Bridge frame judged in the cycle that
    received it (``bridge_new`` cleared), and never trips."""
    from firmware_py.emulator import HandScript, Push
    from firmware_py.sim import LockStep
    from firmware_py.sim.experiments import acceptance_setup, motor_data

    sc, model = acceptance_setup()
    cfg = make_config((1,), limits=JointLimits(velocity=8.0, current=5.0), motor=motor_data(sc))
    ctl = CompensationController({1: model}, Mode.GRAVITY)
    judged, moving_bridges = [0], [0]

    def every_cycle(k: int, t: float, loop: ControlLoop, emu: object) -> None:
        j = loop.table.joints[1]
        if j.bridge_cycle == loop.cycle_index and j.frozen == 0:
            moving_bridges[0] += 1  # a Bridge frame arrived this cycle, nothing frozen
            assert not j.bridge_new, "the back-EMF check skipped a Bridge frame"
            judged[0] += 1

    with LockStep(sc.replace_joint(q_init_rad=1.0), ctl, config=cfg) as sim:
        sim.run(0.3)
        sim.emulator.set_hand(1, HandScript([Push(0.0, 1.0, 6.0)]))
        sim.run(1.0, every_cycle)
        assert sim.loop.phase.value == "running" and sim.loop.safety.latched is None
    assert moving_bridges[0] >= 3 and judged[0] == moving_bridges[0]
