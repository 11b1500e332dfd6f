"""``Safety.limit_into`` (the packed layouts' one loop over the joints) against ``limit`` node by
node: the same currents, slew state and counters for random commands (NaN, ±inf, beyond the
clamp, steps beyond the slew limit) and ramp scales."""

from __future__ import annotations

import math

import numpy as np

from firmware_py.control.config import JointLimits, make_config
from firmware_py.control.safety import Safety

NODES = (1, 2, 3, 4)


def test_limit_into_equals_limit_node_by_node() -> None:
    rng = np.random.default_rng(7)
    cfg = make_config(NODES, limits=JointLimits(current=2.0, slew_A_per_s=300.0))
    one, many = Safety(cfg), Safety(cfg)
    specials = (math.nan, math.inf, -math.inf, 1e9, -1e9)
    for _ in range(2000):
        cmds = {}
        for n in NODES:
            if rng.random() < 0.8:  # a node left out of the commands gets 0 A
                r = rng.random()
                cmds[n] = float(rng.choice(specials)) if r < 0.05 else float(rng.normal(0, 2.5))
        scale = float(rng.choice((1.0, 0.5, 0.0)))
        want = {n: one.limit(n, scale * cmds.get(n, 0.0)) for n in NODES}
        out: dict[int, float] = {}
        also: dict[int, float] = {}
        many.limit_into(NODES, cmds, scale, out, also)
        assert out == also == want
    assert many.prev == one.prev
    for name in ("clamped", "slewed", "nonfinite"):
        assert getattr(many, name) == getattr(one, name), name
    assert one.clamped and one.slewed and one.nonfinite  # every branch was taken


def _check_commands_plain(s: Safety, cmds: dict[int, float]) -> tuple[bool, list[int]]:
    """check_commands as a plain loop (isfinite, abs): (bad, the nodes it trips for)."""
    from firmware_py.control.safety import COMMAND_FAULT_FACTOR

    tripped = []
    for node, i in cmds.items():
        lim = s.limits.get(node)
        if lim is None:
            continue
        if math.isfinite(i) and abs(i) <= COMMAND_FAULT_FACTOR * lim.current:
            continue
        tripped.append(node)
    return bool(tripped), tripped


def test_check_commands_equals_the_plain_loop() -> None:
    """The one-comparison test (±2× the limit) against isfinite + abs: the same verdict, the
    same trips in order and the same non-finite counts."""
    rng = np.random.default_rng(11)
    for current in (2.0, 5.0, 12.0):  # (the config refuses an infinite limit)
        cfg = make_config(NODES, limits=JointLimits(current=current))
        s = Safety(cfg)
        specials = (math.nan, math.inf, -math.inf, 1e308, -1e308, 4.0, -4.0, 4.0000001, 0.0)
        nonfinite = 0
        for k in range(3000):
            cmds = {}
            for n in (*NODES, 9):  # 9: a node without limits is not checked
                if rng.random() < 0.8:
                    r = rng.random()
                    cmds[n] = float(rng.choice(specials)) if r < 0.2 else float(rng.normal(0, 4))
            want_bad, want_nodes = _check_commands_plain(s, cmds)
            before = len(s.trips)
            assert s.check_commands(k, cmds) is want_bad
            assert [int(t.detail.split()[1].rstrip(":")) for t in s.trips[before:]] == want_nodes
            nonfinite += sum(1 for n in want_nodes if not math.isfinite(cmds[n]))
            assert sum(s.nonfinite.values()) == nonfinite
        assert s.trips  # faults were seen
