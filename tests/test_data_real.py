"""The public real-robot datasets under tests/data load as sample CSVs with the units and rates
tests/data/README.md documents, and the project's fit reads the published friction back out of
them: the check that the conversion kept the physics (gear ratio, torque scale, sign)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from firmware_py.cli.main import main
from firmware_py.data.samples import Samples, read_csv

DATA = Path(__file__).parent / "data"
TX40 = DATA / "staubli_tx40" / "tx40_axis1.csv"
TIAGO = DATA / "tiago" / "tiago_arm1.csv"

# Stäubli TX40 axis 1 as its authors identified it (FIGAROH's TX40 example config, N·m and
# N·m·s/rad at the joint): Coulomb fs1, viscous fv1.
TX40_PUBLISHED = {"coulomb.coulomb_A": 7.14, "viscous.p1_A": 8.05}
PUBLISHED_TOLERANCE = 0.10  # the fitted value within 10 % of the published one


def _load(path: Path) -> Samples:
    s = read_csv(path)
    assert s.joints == [1]
    return s


def _best_lag(x: np.ndarray, y: np.ndarray, max_lag: int) -> tuple[int, float]:
    """The delay (in samples) and gain that best map x onto y: y[k] ≈ gain·x[k − lag]."""
    best = (np.inf, 0, 0.0)
    n = len(x) - 2 * max_lag
    for lag in range(max_lag):
        a, b = y[max_lag + lag : max_lag + lag + n], x[max_lag : max_lag + n]
        gain = float(a @ b / (b @ b))
        err = float(np.sum((a - gain * b) ** 2))
        best = min(best, (err, lag, gain))
    return best[1], best[2]


def test_tx40_file_is_500_hz_joint_torque_of_a_fast_excitation() -> None:
    s = _load(TX40)
    dt = np.diff(s["t"])
    assert len(s) == 4500  # 9 s of the 5 kHz log, decimated by 10
    assert np.allclose(dt, 0.002, atol=1e-6)
    # joint angle [rad] within the axis' travel; speed up to the TX40's ~5 rad/s
    assert -1.8 < s["q"].min() < -1.7 and 2.0 < s["q"].max() < 2.15
    assert 4.0 < np.abs(s["qd"]).max() < 5.5
    # tau is joint torque [N·m], tens of N·m (not a motor current in A, not motor-side torque)
    assert s.unit == "N·m"
    assert 70.0 < np.abs(s["i"]).max() < 100.0
    # qd is the derivative of q: integrating it gives q back
    q_int = s["q"][0] + np.concatenate([[0.0], np.cumsum(0.5 * (s["qd"][1:] + s["qd"][:-1]) * dt)])
    assert np.max(np.abs(q_int - s["q"])) < 0.01


def test_tiago_file_is_the_100_hz_ros_log_with_motor_current_in_ampere() -> None:
    s = _load(TIAGO)
    dt = np.diff(s["t"])
    assert len(s) == 8022
    assert abs(np.median(dt) - 0.010) < 2e-4 and dt.min() > 0.0 and dt.max() < 0.0125
    assert 0.06 < s["q"].min() < 0.07 and 1.2 < s["q"].max() < 1.3
    assert 0.25 < np.abs(s["qd"]).max() < 0.35
    # effort is the motor current [A], logged to the mA; 1.7 A at most on this run
    assert 1.5 < np.abs(s["i"]).max() < 2.0
    assert np.allclose(s["i"] * 1000.0, np.round(s["i"] * 1000.0), atol=1e-6)
    # qd is the controller's velocity estimate: dq/dt delayed by ~0.14 s (a filter in the
    # driver), at a gain of 0.98 (README); the delay is why diagnose prefers qd from q here
    dqdt = np.gradient(s["q"], s["t"])
    lag, gain = _best_lag(dqdt, s["qd"], max_lag=40)
    assert 0.10 < lag * np.median(dt) < 0.18
    assert 0.95 < gain < 1.0


def test_tx40_fit_reproduces_the_published_friction(tmp_path: Path) -> None:
    out = tmp_path / "fit.json"
    rc = main(
        [
            "fit",
            str(TX40),
            "--terms",
            "offset,coulomb,viscous,inertia",
            "--out",
            str(tmp_path / "m.toml"),
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    params = json.loads(out.read_text())["params"]
    for name, published in TX40_PUBLISHED.items():
        fitted = params[name]["value"]
        assert fitted == pytest.approx(published, rel=PUBLISHED_TOLERANCE), name


def test_torque_data_is_printed_in_newton_metres(tmp_path: Path) -> None:
    """A file with tau instead of i: every figure of the diagnosis is in N·m, and a written
    copy keeps the column name."""
    from firmware_py.data.samples import read_csv, write_csv
    from firmware_py.diagnosis.diagnose import diagnose

    s = read_csv(TX40)
    text = diagnose(s, ["offset", "coulomb", "viscous"], candidates=("inertia",)).summary()
    assert "N·m (in-sample)" in text and " A " not in text, text
    copy = tmp_path / "copy.csv"
    write_csv(copy, s)
    assert copy.read_text().splitlines()[0].endswith("tau")
    assert read_csv(copy).unit == "N·m"
