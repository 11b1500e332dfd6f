"""Back-EMF: the drive's current falling short of its command once the bridge hits the bus.

teo_shoulder at a lowered bus (12 V: Kb·N·q̇ alone reaches it near 1.06 rad/s) is driven by a
fast excite; the emulator's PI current loop saturates physically. The diagnosis must find the
voltage knee from i_cmd − i with Kb·N/R and V/R near the scenario's truth, the voltage-limit
model must take most of the shortfall away, and it must not blame the measured current on
back-EMF: the motion is consistent with the current that really flowed (see
``firmware_py/diagnosis/shortfall.py``). At the normal 24 V the same joint never saturates below
1.5 rad/s, and ``backemf`` is skipped with that reason.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from firmware_py.data.samples import Samples
from firmware_py.diagnosis.diagnose import diagnose
from firmware_py.diagnosis.shortfall import deficit, fit_shortfall
from firmware_py.emulator import Scenario, load_scenario
from firmware_py.identification.plans import excite
from firmware_py.identification.source import ExperimentSource, Range
from firmware_py.sim.lockstep import run_lockstep

pytestmark = pytest.mark.slow  # back-EMF diagnosis on emulated runs: ~1 min of CPU

RANGE = Range(-1.2, 1.2)
BASE = ["offset", "gravity", "coulomb", "viscous", "inertia"]  # an excite: inertia is in


LOW_BUS = pytest.mark.xdist_group("backemf-12V")  # one worker runs the 12 V experiment once


def _scenario(bus_V: float) -> Scenario:
    return load_scenario("teo_shoulder").replace_joint(hall_noise_A=0.03, bus_voltage_V=bus_V)


@pytest.fixture(scope="module")
def data() -> Callable[[float], tuple[Samples, Scenario]]:
    cache: dict[float, tuple[Samples, Scenario]] = {}

    def get(bus_V: float) -> tuple[Samples, Scenario]:
        if bus_V not in cache:
            sc = _scenario(bus_V)
            src = ExperimentSource(1, excite(RANGE, seconds=15.0, max_speed=1.5), RANGE)
            run_lockstep(sc, src, seconds=src.planned_seconds(0.0) + 1.0)
            assert src.aborted is None, src.aborted
            cache[bus_V] = (src.samples(), sc)
        return cache[bus_V]

    return get


@LOW_BUS
def test_voltage_knee_found_at_a_low_bus(data: Callable[[float], tuple[Samples, Scenario]]) -> None:
    s, sc = data(12.0)
    j = sc.joint
    d = diagnose(s, BASE)
    sf = d.shortfall
    assert sf is not None and sf.found, d.summary()
    rho, limit = j.kb_Vs_rad * j.gear_ratio / j.resistance_ohm, j.bus_voltage_V / j.resistance_ohm
    print(f"Kb·N/R {sf.rho_A_s_per_rad:.3g} vs {rho:.3g}; V/R {sf.limit_A:.3g} vs {limit:.3g}")
    assert abs(sf.rho_A_s_per_rad / rho - 1) <= 0.1, d.summary()
    assert abs(sf.limit_A / limit - 1) <= 0.1, d.summary()
    assert sf.rms_after_A <= 0.5 * sf.rms_A, d.summary()  # the shortfall error falls by half
    assert "backemf" not in d.skipped, d.summary()
    # the measured current is consistent with the motion (nothing else is missing in it), so
    # the missing effect is the drive's: back-EMF, named from the shortfall it explains
    assert d.verdict == "backemf", d.summary()
    top = next(c for c in d.candidates if c.effect == "backemf")
    assert top.heldout_rms == d.base.heldout_rms and top.err >= 0.5
    assert d.as_json()["drive_shortfall"]["found"] is True


def test_no_saturation_at_the_normal_bus(data: Callable[[float], tuple[Samples, Scenario]]) -> None:
    s, _ = data(24.0)
    d = diagnose(s, BASE)
    assert d.shortfall is not None and not d.shortfall.found, d.summary()
    assert "no voltage saturation" in d.skipped["backemf"], d.skipped


@LOW_BUS
def test_no_i_cmd_no_backemf(data: Callable[[float], tuple[Samples, Scenario]]) -> None:
    s, _ = data(12.0)
    cols = {k: s[k] for k in s.columns if k != "i_cmd"}
    d = diagnose(Samples(cols, source="no-icmd"), BASE)
    assert d.shortfall is None and "no i_cmd" in d.skipped["backemf"], d.skipped


def test_fit_shortfall_recovers_a_synthetic_knee() -> None:
    """Independent of the emulator: a voltage-limited loop written out, with noise."""
    rng = np.random.default_rng(3)
    n = 20_000
    qd = 2.0 * np.sin(np.linspace(0, 40, n))
    i_cmd = 0.8 * np.sign(qd) + 0.3 * qd + rng.normal(0, 0.2, n)
    i = i_cmd - deficit(i_cmd, qd, 4.0, 6.0) + rng.normal(0, 0.01, n)
    sf = fit_shortfall(i_cmd, i, qd)
    assert sf.found
    assert abs(sf.rho_A_s_per_rad / 4.0 - 1) <= 0.05 and abs(sf.limit_A / 6.0 - 1) <= 0.05
    assert abs(sf.gain - 1) <= 0.05
    quiet = fit_shortfall(i_cmd, i_cmd + rng.normal(0, 0.01, n), qd)
    assert not quiet.found


def test_fit_shortfall_sees_through_a_current_sensor_offset() -> None:
    """A Hall sensor reading 0.3 A high shifts i_cmd − i everywhere: the knee is still found,
    and the offset is reported (a constant shortfall is the sensor, not the voltage)."""
    rng = np.random.default_rng(4)
    n = 20_000
    qd = 2.0 * np.sin(np.linspace(0, 40, n))
    i_cmd = 0.8 * np.sign(qd) + 0.3 * qd + rng.normal(0, 0.2, n)
    i = i_cmd - deficit(i_cmd, qd, 4.0, 6.0) + 0.3 + rng.normal(0, 0.01, n)
    sf = fit_shortfall(i_cmd, i, qd)
    assert sf.found
    assert abs(sf.rho_A_s_per_rad / 4.0 - 1) <= 0.05 and abs(sf.limit_A / 6.0 - 1) <= 0.05
    assert abs(sf.offset_A + 0.3) <= 0.02
    quiet = fit_shortfall(i_cmd, i_cmd + 0.3 + rng.normal(0, 0.01, n), qd)
    assert not quiet.found  # an offset alone is no back-EMF
