"""End to end on teo_shoulder with hidden Stribeck friction, through the commands a user runs:
the daemon drives `identify excite` on the emulator, `diagnose` names stribeck, `model add` and
`fit` refit the model, and the daemon then runs old and new models for the hand-guiding glide
and hold experiments.

`fit` works on diagnose's footing (rows at rest and in stick-slip left out, lag-free velocity
when it explains the data better); without that its Stribeck amplitude came out near 10 A and
the new model guided worse.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from firmware_py.cli.main import main
from firmware_py.emulator import load_scenario
from firmware_py.model.file import ModelFile
from firmware_py.model.model import Mode
from firmware_py.sim.experiments import hold, push

BASE = "offset,gravity,coulomb,viscous,inertia"  # a moving arm always has inertia

pytestmark = pytest.mark.slow


def test_teo_shoulder_hidden_stribeck_end_to_end(tmp_path: Path) -> None:
    run = tmp_path / "run"
    rc = main(
        ["identify", "excite", "--joint", "1", "--sim", "--scenario", "teo_shoulder",
         "--effect", "stribeck=on", "--out", str(run)]
    )  # fmt: skip
    assert rc == 0
    data = str(run / "excite.csv")
    diag = tmp_path / "diag.json"
    assert main(["diagnose", data, "--terms", BASE, "--json", str(diag)]) == 0
    assert json.loads(diag.read_text())["verdict"] == "stribeck"
    old, new = tmp_path / "old.toml", tmp_path / "new.toml"
    assert main(["fit", data, "--terms", BASE, "--out", str(old)]) == 0
    shutil.copy(old, new)
    assert main(["model", "add", "stribeck", "--model", str(new), "--data", data]) == 0
    assert main(["fit", data, "--model", str(new), "--out", str(new)]) == 0
    sc = load_scenario("teo_shoulder").with_effects(stribeck=True)
    figures = {}
    for name, path in (("old", old), ("new", new)):
        setup = (sc, ModelFile.load(path).joint(1))
        glide = push(Mode.ZFZG, target_dps=10.0, push_Nm=10.0, setup=setup).value
        drift = hold(Mode.ZFZG, setup=setup).value
        figures[name] = (glide, drift)
    (g_old, h_old), (g_new, h_new) = figures["old"], figures["new"]
    assert g_new < g_old and h_new <= h_old, figures
