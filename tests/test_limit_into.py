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
