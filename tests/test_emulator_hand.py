"""The hand script's torque: only the segments acting at t are summed (an index by time), which
must give the sum over every segment, the script's definition, bit for bit."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.emulator import HandScript, SpringDrag
from firmware_py.emulator.hand import Push
from firmware_py.sim import arm as A

times = st.floats(-5.0, 25.0, allow_nan=False)


@st.composite
def segments(draw: st.DrawFn) -> Push | SpringDrag:
    t0 = draw(times)
    if draw(st.booleans()):
        return Push(t0, draw(st.floats(-1.0, 10.0)), draw(st.floats(-20.0, 20.0)))
    t1 = t0 + draw(st.floats(1e-3, 10.0))
    release = draw(st.one_of(st.none(), st.floats(0.0, 10.0).map(lambda d: t1 + d)))
    q = st.floats(-2.0, 2.0)
    return SpringDrag(t0, t1, draw(q), draw(q), draw(st.floats(0.0, 500.0)), 10.0, release)


def _full_sum(script: HandScript, t: float, q: float, qd: float) -> float:
    """The definition: every segment's torque, in script order."""
    total = 0.0
    for s in script.segments:
        total += s.torque(t, q, qd)
    return total


def _bits(x: float) -> bytes:
    return np.float64(x).tobytes()


@settings(max_examples=300, deadline=None)
@given(st.lists(segments(), max_size=12), st.lists(times, min_size=1, max_size=20))
def test_the_indexed_sum_is_the_full_sum_bit_for_bit(segs: list, ts: list[float]) -> None:
    script = HandScript(segs)
    # at every window's bounds too, where a segment starts or stops acting
    edges = [b for s in segs for b in (s.t0, s.end) if math.isfinite(b)]
    for t in [*ts, *edges, *(math.nextafter(b, -math.inf) for b in edges)]:
        assert _bits(script.torque(t, 0.3, -0.7)) == _bits(_full_sum(script, t, 0.3, -0.7))


def test_a_ten_minute_guiding_script_gives_the_full_sum_through_the_run() -> None:
    """The scripts of the 600 s guiding runs (~130 segments per joint), every 61st cycle."""
    arm = A.arm_scenario()
    hands = A.guiding_hands(arm, 600.0)
    t = np.arange(0, 600_000) * 1e-3
    for h in hands.values():
        assert len(h.segments) > 100
        for tk in t[::61]:
            assert _bits(h.torque(float(tk), 0.1, 0.2)) == _bits(_full_sum(h, float(tk), 0.1, 0.2))


def test_segments_acting_at_once_add_in_script_order() -> None:
    """Overlapping windows: both act; outside them nothing; a NaN time is every segment's."""
    a = SpringDrag(0.0, 1.0, 0.0, 1.0, 100.0, 5.0, 3.0)
    b = Push(0.5, 1.0, 2.0)
    s = HandScript([a, b])
    assert s.torque(0.75, 0.0, 0.0) == a.torque(0.75, 0.0, 0.0) + 2.0
    assert s.torque(1.5, 0.2, 0.0) == a.torque(1.5, 0.2, 0.0)
    assert s.torque(3.0, 0.2, 0.0) == 0.0 and s.torque(-1.0, 0.2, 0.0) == 0.0
    assert math.isnan(s.torque(math.nan, 0.0, 0.0))
