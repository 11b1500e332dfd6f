"""How fast the emulator runs in lock-step: µs per physics sub-step and per ``node.step(1 ms)``.

A benchmark, not a test: the figures depend on the machine. ``make bench`` can call
``emulator_benchmark()`` and print or store its dict.
"""

from __future__ import annotations

import time
from typing import Any

from firmware_py.emulator.harness import Rig
from firmware_py.emulator.scenario import EFFECT_DEFAULTS, load_scenario

ALL_BUT_CURVE = [e for e in EFFECT_DEFAULTS if e != "friction_curve"]


def _physics_us(effects: list[str] | None, substeps: int) -> float:
    sc = load_scenario("teo_shoulder")
    if effects is not None:
        sc = sc.only_effects(*effects)
    with Rig(sc.replace_joint(q_init_rad=0.5)) as rig:
        ph = rig.node.joints[0].physics
        chunk = 10  # what a 1 kHz feedback rate gives
        t = time.perf_counter()
        for k in range(substeps // chunk):
            ph.advance(chunk, 1, 0.2, False, k * chunk * ph.dt)
        return (time.perf_counter() - t) / substeps * 1e6


def _step_us(joints: int, steps: int) -> float:
    with Rig(load_scenario("teo_shoulder"), nodes=list(range(1, joints + 1))) as rig:
        node = rig.node
        total = 0.0
        for _ in range(steps):
            for n in rig.nodes:
                rig.setpoint(n, 0.1)
            t = time.perf_counter()
            node.step(0.001)
            total += time.perf_counter() - t
            rig.collect()
        return total / steps * 1e6


def _lockstep_60s_wall() -> float:
    with Rig(load_scenario("teo_shoulder")) as rig:
        t = time.perf_counter()
        rig.run(60.0, current=0.1)
        return time.perf_counter() - t


def emulator_benchmark(quick: bool = False) -> dict[str, Any]:
    n = 50_000 if quick else 300_000
    steps = 1000 if quick else 5000
    out: dict[str, Any] = {
        "emu_substep_us_default": _physics_us(None, n),
        "emu_substep_us_all_effects": _physics_us(ALL_BUT_CURVE, n),
        "emu_step_1ms_us_1_joint": _step_us(1, steps),
        "emu_step_1ms_us_6_joints": _step_us(6, steps),
    }
    if not quick:
        out["emu_lockstep_60s_1_joint_wall_s"] = _lockstep_60s_wall()
    return out


if __name__ == "__main__":
    for k, v in emulator_benchmark().items():
        print(f"{k:34s} {v:8.2f}")
