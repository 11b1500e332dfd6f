"""Diagnosis on emulator data with one hidden effect, each simulated in the emulator's own
physical form (stiction and a Stribeck curve, tooth-load friction, motor-angle cogging, grease
thinning as the winding warms, churning past a speed knee), run through the identification
experiments in lock-step with the daemon. The verdict must be the hidden effect; adding it and
refitting with the project's fit must bring the held-out RMS down by half and to the noise floor.

Two choices of the data, both physical:
- The Hall sensor noise is 30 mA per 10 kHz sub-step, as real sensors have (tens of mA), not the
  scenario's near-ideal 3 mA: the 1.5 × noise-floor criterion is about sensor noise.
- A moving joint always has inertia, so for every effect but ``inertia`` the base model is
  offset, gravity, coulomb, viscous plus inertia; the ``inertia`` case uses the four alone.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from firmware_py.data.samples import Samples
from firmware_py.diagnosis.diagnose import analysis_state, diagnose
from firmware_py.emulator import Scenario, load_scenario
from firmware_py.identification.plans import Swing, _swings, excite, speed_sweep
from firmware_py.identification.source import ExperimentSource, Range
from firmware_py.model.fit import fit
from firmware_py.model.model import JointModel
from firmware_py.sim.lockstep import run_lockstep

pytestmark = pytest.mark.slow  # each dataset is 20–40 s of lock-step simulation

BASE4 = ["offset", "gravity", "coulomb", "viscous"]
HALL_NOISE_A = 0.03
RANGE = Range(-1.2, 1.2)
EMULATOR_NAME = {"viscous_nonlinear": "high_speed"}


def _scenario(hidden: str | None, name: str = "basic") -> Scenario:
    sc = load_scenario(name).replace_joint(hall_noise_A=HALL_NOISE_A)
    if hidden in (None, "inertia"):
        return sc
    if hidden == "temperature":  # a joint warming fast in a hot cabinet, grease thinning
        sc = sc.replace_joint(
            ambient_C=55.0,
            temperature_init_C=25.0,
            heat_capacity_J_K=1.0,
            thermal_resistance_K_W=15.0,
        )
        return sc.with_effects(temperature={"k_coulomb_per_K": 0.008, "k_viscous_per_K": 0.01})
    return sc.with_effects(**{EMULATOR_NAME.get(hidden, hidden): True})


STRIBECK_SPEEDS = (0.015, 0.025, 0.04, 0.06, 0.1, 0.16, 0.25, 0.4)
COGGING_PHASES = ("slow-c*",)  # the constant-speed passes, not the approach


def _segments(hidden: str | None) -> list:
    if hidden == "cogging":  # ripple shows in the current only at slow constant speed
        return _swings("slow", 0.0, Swing(amplitude=0.04, speed=0.006, accel=0.5, cycles=1), RANGE)
    if hidden == "stribeck":  # log-spaced low speeds separate Stribeck from the rest
        return speed_sweep(
            STRIBECK_SPEEDS, 0.0, RANGE, cruise_s=1.0, min_amplitude=0.02, accel=2.0, cycles=1
        )
    return excite(RANGE, seconds=30.0, max_speed=1.5)


def _run(hidden: str | None, scenario: str = "basic") -> Samples:
    src = ExperimentSource(1, _segments(hidden), RANGE)
    run_lockstep(_scenario(hidden, scenario), src, seconds=src.planned_seconds(0.0) + 3.0)
    assert src.aborted is None, src.aborted
    return src.samples()


@pytest.fixture(scope="module")
def data() -> Callable[..., Samples]:
    """Each dataset generated once per test module (per worker)."""
    cache: dict[tuple[str | None, str], Samples] = {}

    def get(hidden: str | None, scenario: str = "basic") -> Samples:
        key = (None if hidden == "inertia" else hidden, scenario)  # inertia is always there
        if key not in cache:
            cache[key] = _run(hidden, scenario)
        return cache[key]

    return get


def _base(hidden: str | None) -> list[str]:
    return BASE4 if hidden == "inertia" else [*BASE4, "inertia"]


HIDDEN = ["stribeck", "load_friction", "cogging", "temperature", "inertia", "viscous_nonlinear"]


@pytest.mark.parametrize("hidden", HIDDEN)
def test_emulated_hidden_effect(data: Callable[..., Samples], hidden: str) -> None:
    s = data(hidden)
    base = _base(hidden)
    phases = COGGING_PHASES if hidden == "cogging" else None
    d = diagnose(s, base, phases=phases)
    assert d.verdict == hidden, d.summary()
    model = JointModel.from_effects(base)
    model.terms.append(d.candidates[0].term.copy())
    state, y = analysis_state(s, model, phases=phases)
    fit(model, state, y)
    after = diagnose(s, model, phases=phases)
    fall = 1 - after.base.heldout_rms / d.base.heldout_rms
    ratio = after.base.heldout_rms / after.noise_floor
    print(f"{hidden}: fall {fall:.0%}, {ratio:.2f}× the noise floor")
    assert fall >= 0.5, after.summary()
    assert ratio <= 1.5, after.summary()
    assert after.verdict == "none", after.summary()


def test_emulated_negative_control(data: Callable[..., Samples]) -> None:
    d = diagnose(data(None), _base(None))
    assert d.verdict == "none", d.summary()


def test_where_report_on_teo_shoulder_at_high_speed(data: Callable[..., Samples]) -> None:
    d = diagnose(data("viscous_nonlinear", "teo_shoulder"), _base("viscous_nonlinear"))
    worst = d.where[0]
    assert worst.axis == "|qd|" and 0.3 <= worst.lo <= 0.8 and np.isinf(worst.hi), d.summary()
