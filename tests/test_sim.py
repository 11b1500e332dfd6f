"""The co-simulation itself: deterministic, the truth model matches the scenario, the demo
writes its plot and its JSON figures."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from firmware_py.control import CompensationController
from firmware_py.emulator import load_scenario
from firmware_py.model import Mode
from firmware_py.sim import run_lockstep, truth_model, unrepresented
from firmware_py.sim.experiments import acceptance_setup, representable

pytestmark = pytest.mark.slow  # demo runs and co-simulation: ~2.5 min of CPU


def test_lockstep_is_deterministic() -> None:
    sc, model = acceptance_setup()
    sc = sc.replace_joint(q_init_rad=0.7)
    runs = [
        run_lockstep(sc, CompensationController({1: model}, Mode.ZFZG), seconds=0.5, seed=3)
        for _ in range(2)
    ]
    for f in ("q", "qd", "i_meas", "i_cmd"):
        assert np.array_equal(getattr(runs[0].joint(1), f), getattr(runs[1].joint(1), f))
    assert runs[0].cycles == 500 and runs[0].t[-1] == pytest.approx(0.5)


def test_truth_model_holds_the_link_with_the_current_the_physics_needs() -> None:
    sc, model = acceptance_setup()
    q0 = math.radians(50.0)
    res = run_lockstep(
        sc.replace_joint(q_init_rad=q0), CompensationController({1: model}), seconds=0.5
    )
    j = res.joint(1)
    need = sc.joint.mgl * math.sin(q0) / (sc.joint.kt_Nm_A * sc.joint.gear_ratio)
    assert j.i_cmd[-1] == pytest.approx(need, rel=1e-3)
    assert np.mean(j.i_meas[-100:]) == pytest.approx(need, abs=0.005)  # Hall: 3 mA noise
    assert abs(j.q[-1] - q0) < math.radians(0.05)


def test_unrepresentable_effects_are_named() -> None:
    sc = load_scenario("teo_shoulder").with_effects(high_speed=True, stribeck=True)
    assert {"high_speed", "stribeck"} <= set(unrepresented(sc))
    assert set(representable(sc).effects) == {"gravity", "coulomb", "viscous"}
    assert "cogging" in truth_model(sc.with_effects(cogging=True)).effects


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "firmware_py.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_demo_lockstep_writes_its_plot(tmp_path: Path) -> None:
    png = tmp_path / "demo" / "demo_teo_shoulder.png"
    r = _cli("demo", "--lockstep", "--no-figures", "--out", str(png.parent))
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(png.resolve()) in r.stdout
    rows = {
        ln.split()[0]: ln.split() for ln in r.stdout.splitlines() if ln.startswith(("off", "zfzg"))
    }
    peak_off, peak_on = float(rows["off"][2]), float(rows["zfzg"][2])
    assert peak_on < 0.1 * peak_off


def test_demo_json_prints_the_acceptance_figures() -> None:
    r = _cli("demo", "--json")
    assert r.returncode == 0, r.stderr
    fig = json.loads(r.stdout)
    assert set(fig) == {
        "hold_drift_deg",
        "off_fall_deg",
        "glide_variation",
        "lfzg_final_speed_dps",
        "effort_ratio",
        "breakaway_ratio",
    }
    assert fig["hold_drift_deg"] < 0.5 and fig["off_fall_deg"] > 30
    assert fig["glide_variation"] < 0.15 and fig["lfzg_final_speed_dps"] < 0.5
    assert fig["effort_ratio"] < 0.1
    assert 0.9 < fig["breakaway_ratio"] < 1.1  # the hand breaks static friction, nothing more
