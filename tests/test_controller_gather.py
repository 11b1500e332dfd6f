"""The compensation controller's straight-line gather (issue 11) against its general loop:
the same feedback sequences (joints unseen, NaN temperatures, both signs of q̇, shaping with
a velocity filter and a deadband, every mode) give the same currents bit for bit."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from firmware_py.control.bench_peer import models_for
from firmware_py.control.feedback import NEVER, FeedbackTable
from firmware_py.control.shaping import FrictionShaping
from firmware_py.control.source import CompensationController
from firmware_py.model import Mode

NODES = (1, 2, 3)
MODELS = models_for(NODES)  # loaded once: the controllers only read them


@pytest.mark.parametrize(
    ("width", "deadband", "tau"),
    list(itertools.product((0.0, 0.01, 0.2), (0.0, 0.005), (0.0, 0.01))),
)
def test_gather_equals_the_general_loop(width: float, deadband: float, tau: float) -> None:
    rng = np.random.default_rng(11)
    shaping = FrictionShaping(width, deadband, tau)
    for mode in (Mode.GRAVITY, Mode.ZFZG, Mode.LFZG, Mode.OFF):
        fast, general = (CompensationController(MODELS, mode, 0.5, shaping=shaping) for _ in "ab")
        general._fused = lambda fb, scale: None  # type: ignore[method-assign,assignment]
        fused, taken = fast._fused, []

        def counted(fb, scale, fused=fused, taken=taken):  # type: ignore[no-untyped-def]
            out = fused(fb, scale)
            taken.append(out is not None)
            return out

        fast._fused = counted  # type: ignore[method-assign]
        table = FeedbackTable(NODES)
        gathered = 0
        for cycle in range(200):
            for j in table.joints.values():
                j.q = float(rng.uniform(-2.0, 2.0))
                j.qd = float(rng.choice((-1.0, 1.0)) * rng.exponential(0.02))
                j.temp = math.nan if rng.random() < 0.1 else float(rng.uniform(10.0, 60.0))
                seen = rng.random() < 0.9
                j.encoder_cycle = j.current_cycle = cycle if seen else NEVER
            gathered += all(j.encoder_cycle != NEVER for j in table.joints.values())
            assert fast.commands(0.0, table.joints) == general.commands(0.0, table.joints)
        assert gathered > 50  # the straight-line path was exercised
        if mode is not Mode.OFF:  # (OFF returns zeros before any gather)
            assert sum(taken) == gathered  # taken exactly when every joint was seen
