"""The diagnosis commands as a user runs them: diagnose, model add/show/remove, compare."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_diag_synthetic import BASE, make

from firmware_py.cli.main import main
from firmware_py.data.samples import write_csv
from firmware_py.model.file import ModelFile

pytestmark = (
    pytest.mark.slow
)  # identify + fit + diagnose + compare through the CLI: ~1.5 min of CPU

BASE_ARG = ",".join(BASE)


@pytest.fixture(scope="module")
def stribeck_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("diag") / "excite.csv"
    write_csv(path, make("stribeck"))
    return path


def test_diagnose_writes_json_and_report(
    stribeck_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "d.json"
    rep = tmp_path / "report"
    rc = main(
        [
            "diagnose",
            str(stribeck_csv),
            "--terms",
            BASE_ARG,
            "--json",
            str(out),
            "--report",
            str(rep),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "verdict: stribeck" in text and "fails most for" in text
    doc = json.loads(out.read_text())
    assert doc["verdict"] == "stribeck" and doc["base"]["terms"] == BASE
    index = (rep / "index.html").read_text()
    for png in ("time.png", "regimes.png", "spectrum.png", "autocorrelation.png", "candidates.png"):
        assert (rep / png).stat().st_size > 1000 and png in index


def test_diagnose_bad_input_names_file_row_and_column(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("t,joint,q,qd,i\n0,1,0,0,0\n0.001,1,0,nan,0\n")
    r = subprocess.run(
        [sys.executable, "-m", "firmware_py.cli.main", "diagnose", str(bad), "--terms", BASE_ARG],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1
    assert str(bad) in r.stderr and "row 3" in r.stderr and "column qd" in r.stderr


def test_diagnose_rejects_unknown_effect(stribeck_csv: Path) -> None:
    assert main(["diagnose", str(stribeck_csv), "--terms", "offset,friction"]) == 2


def test_model_add_then_fit_then_diagnose_and_compare(
    stribeck_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mpath = tmp_path / "model.toml"
    assert main(["model", "add", BASE_ARG, "--model", str(mpath), "--joint", "3"]) == 0
    # `firmware-py fit` refits and records the held-out RMS the ladder must agree with

    def refit(note: str) -> None:
        args = ["fit", str(stribeck_csv), "--model", str(mpath), "--joint", "3"]
        assert main([*args, "--out", str(mpath), "--note", note]) == 0

    refit("fit base")
    assert (
        main(["model", "add", "stribeck", "--model", str(mpath), "--data", str(stribeck_csv)]) == 0
    )
    shaped = ModelFile.load(mpath).joints[3].term("stribeck")
    assert shaped is not None and 0.02 < shaped.hyper["vs_rad_s"] < 0.08
    refit("fit with stribeck")
    capsys.readouterr()
    out = tmp_path / "after.json"
    assert main(["diagnose", str(stribeck_csv), "--model", str(mpath), "--json", str(out)]) == 0
    after = json.loads(out.read_text())
    assert after["verdict"] == "none"
    assert after["base"]["heldout_rms"] <= 1.5 * after["noise_floor"]
    assert "as it stands" in capsys.readouterr().out
    plot = tmp_path / "ladder" / "ladder.png"
    ladder_json = tmp_path / "ladder.json"
    assert (
        main(
            [
                "compare",
                str(stribeck_csv),
                "--model",
                str(mpath),
                "--out",
                str(plot.parent),
                "--json",
                str(ladder_json),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "lower" in text and plot.stat().st_size > 1000
    rungs = json.loads(ladder_json.read_text())["versions"]
    fitted = [r for r in rungs if r["note"].startswith("fit")]
    assert fitted[-1]["heldout_rms"] <= 0.5 * fitted[0]["heldout_rms"]
    first_with = next(r for r in rungs if "stribeck" in r["terms"])
    assert first_with["delta_bic"] < -10
    assert np.isclose(fitted[-1]["recorded_heldout_rms"], fitted[-1]["heldout_rms"], rtol=1e-6)
    # show and remove
    assert main(["model", "show", "--model", str(mpath)]) == 0
    assert "stribeck" in capsys.readouterr().out
    assert main(["model", "remove", "stribeck", "--model", str(mpath)]) == 0
    assert ModelFile.load(mpath).joints[3].effects == BASE
    assert main(["model", "remove", "cogging", "--model", str(mpath)]) == 1
