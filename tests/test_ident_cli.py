"""identify and fit end to end: real lock-step runs, real capture files through python-can's
reader, the CSV through the checked reader, model files through the model-file loader."""

from __future__ import annotations

import contextlib
import io
import json
import math

import can
import numpy as np
import pytest

from firmware_py.cli.estop import estop_message
from firmware_py.cli.main import main
from firmware_py.data import read_csv
from firmware_py.emulator import load_scenario
from firmware_py.identification import plans
from firmware_py.identification.procedures import build
from firmware_py.identification.runner import default_config, experiment_limits, stop_on_trip
from firmware_py.identification.source import ExperimentSource, Range
from firmware_py.model import ModelFile
from firmware_py.protocol import FrameKind, default_codec
from firmware_py.sim import LockStep

DEG = math.pi / 180


# the tests that read the one angle-sweep run share a worker (--dist loadgroup): it runs once
ANGLE_SWEEP = pytest.mark.xdist_group("ident-cli-angle-sweep")


@pytest.fixture(scope="module")
def angle_sweep_run(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    out = tmp_path_factory.mktemp("angle")
    argv = ["identify", "angle-sweep", "--joint", "1", "--sim", "--scenario", "teo_shoulder"]
    argv += ["--angles", "0", "90", "30", "--cycles", "1", "--out", str(out), "--quiet"]
    argv += ["--json", str(out / "fit.json"), "--plot"]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        rc = main(argv)
    return out, rc, printed.getvalue()


@pytest.mark.slow
@ANGLE_SWEEP
def test_identify_writes_capture_csv_json_plot_and_table_1(angle_sweep_run) -> None:
    out, rc, printed = angle_sweep_run
    assert rc == 0
    for col in ("angle [°]", "ccw [A]", "cw [A]", "average [A]", "Coulomb [A]"):
        assert col in printed
    s = read_csv(out / "angle-sweep.csv")
    assert {"t", "joint", "q", "qd", "i", "i_cmd", "phase"} <= set(s.columns)
    assert {f"pose{k:02d}-ccw" for k in range(4)} <= set(s["phase"])
    # the capture holds the setpoints the loop sent, one a cycle, decodable with the DBC
    codec = default_codec()
    kinds = [
        codec.decode(m.arbitration_id, m.data).kind for m in can.LogReader(out / "angle-sweep.log")
    ]
    assert kinds.count(FrameKind.SETPOINT) >= len(s)
    assert kinds.count(FrameKind.ENCODER) >= len(s)
    doc = json.loads((out / "fit.json").read_text())
    eq19 = doc["fits"]["eq19"]
    assert set(eq19["params"]) == {"a_per_A", "b", "c_A"}
    assert all({"value", "stderr"} <= set(p) for p in eq19["params"].values())
    assert {"sse", "r2"} <= set(eq19)
    # teo's Coulomb does not depend on the load: ccw − cw is the constant c of eq. 19
    truth = load_scenario("teo_shoulder").truth()
    rows = doc["table"]
    assert len(rows) == 4
    viscous = (truth["viscous_pos_A_per_rad_s"] + truth["viscous_neg_A_per_rad_s"]) * 0.1
    expect = truth["coulomb_pos_A"] + truth["coulomb_neg_A"] + viscous  # swing at 0.1 rad/s
    for r in rows:
        assert r["coulomb_A"] == pytest.approx(expect, rel=0.03)
    assert (out / "angle-sweep_eq19.png").stat().st_size > 1000


@pytest.mark.slow
@ANGLE_SWEEP
def test_fit_writes_a_versioned_model_and_appends_history(angle_sweep_run, tmp_path) -> None:
    out, _, _ = angle_sweep_run
    model = tmp_path / "model.toml"
    data = str(out / "angle-sweep.csv")
    terms = "gravity,offset,coulomb_directional,viscous"
    assert main(["fit", data, "--terms", terms, "--out", str(model)]) == 0
    capture = str(out / "angle-sweep.log")
    assert main(["fit", capture, "--model", str(model), "--out", str(model)]) == 0
    mf = ModelFile.load(model)
    assert [v.version for v in mf.history] == [1, 2]
    assert mf.history[0].data == [data] and mf.history[1].data == [capture]
    assert mf.history[1].heldout_rms_A is not None
    g = mf.joint(1).term("gravity")
    truth = load_scenario("teo_shoulder").truth()
    assert g.ic == pytest.approx(truth["gravity_current_A"], rel=0.05)


def test_fit_rejects_unknown_terms_and_missing_files(tmp_path, capsys) -> None:
    out = str(tmp_path / "m.toml")
    assert main(["fit", str(tmp_path / "none.csv"), "--terms", "gravity", "--out", out]) == 1
    assert "no such file" in capsys.readouterr().err
    csv = tmp_path / "d.csv"
    csv.write_text("t,joint,q,qd,i\n0,1,0,0,0\n0.001,1,0,0,0\n")
    assert main(["fit", str(csv), "--terms", "gravity,magic", "--out", out]) == 1
    assert "unknown term 'magic'" in capsys.readouterr().err


def test_a_plan_outside_the_joint_range_is_refused() -> None:
    r = Range(-10 * DEG, 120 * DEG)
    with pytest.raises(ValueError, match="outside the joint's range"):
        ExperimentSource(1, plans.oscillate([119 * DEG], r), r)


def test_experiment_aborts_with_zero_current_on_an_operator_estop() -> None:
    r = Range(-10 * DEG, 120 * DEG)
    src = ExperimentSource(1, plans.oscillate([30 * DEG, 60 * DEG], r), r)
    cfg = default_config(1, 1000.0, experiment_limits(src, velocity=3.0, current=5.0))
    with LockStep(load_scenario("teo_shoulder"), src, config=cfg) as sim:
        operator = can.Bus(interface="virtual", channel=sim.channel)
        sim.run(1.0)
        assert src.aborted is None and not src.finished(sim.t)
        sent_cycle = sim.k
        operator.send(estop_message())
        for _ in range(200):
            sim.step()
            if stop_on_trip(sim.loop, src):
                break
        operator.shutdown()
        assert src.finished(sim.t)
        assert "OPERATOR" in (src.aborted or "")
        # the loop latches within a cycle; the source records nothing after that
        assert sim.loop.safety.latched.cycle - sent_cycle <= 1
        assert len(src.samples()) <= sent_cycle + 1
        assert src.commands(sim.t, sim.loop.table.joints) == {1: 0.0}


def test_experiment_refuses_to_resume_after_the_loop_paused() -> None:
    r = Range(-10 * DEG, 120 * DEG)
    src = ExperimentSource(1, plans.oscillate([30 * DEG], r), r)
    cfg = default_config(1, 1000.0, experiment_limits(src, velocity=3.0, current=5.0))
    with LockStep(load_scenario("teo_shoulder"), src, config=cfg) as sim:
        sim.run(0.5)
        fb = sim.loop.table.joints
        n = len(src.samples())
        # the loop calls again after 2 s of silence (as after an e-stop and its clear)
        out = src.commands(sim.t + 2.0, fb)
        assert out == {1: 0.0} and "paused" in (src.aborted or "")
        assert len(src.samples()) == n


@pytest.mark.slow
@ANGLE_SWEEP
def test_the_csv_alone_reproduces_the_analysis(angle_sweep_run) -> None:
    """Phases carry everything the analysis needs: re-analysing the CSV gives the same fit."""
    out, _, _ = angle_sweep_run
    doc = json.loads((out / "fit.json").read_text())
    r = Range(-10 * DEG, 120 * DEG)
    again = build("angle-sweep", r).analyse(read_csv(out / "angle-sweep.csv"))
    for name, p in again.fit("eq19").params.items():
        assert p[0] == pytest.approx(doc["fits"]["eq19"]["params"][name]["value"], rel=1e-6)


@pytest.mark.slow
def test_excite_data_fits_gravity_and_inertia(tmp_path) -> None:
    """The multi-sine covers the range at speed: a least-squares fit with inertia finds the
    scenario's gravity and inertia."""
    argv = ["identify", "excite", "--joint", "1", "--sim", "--scenario", "teo_shoulder"]
    assert main([*argv, "--seconds", "12", "--out", str(tmp_path), "--quiet"]) == 0
    s = read_csv(tmp_path / "excite.csv")
    ex = s["phase"] == "excite"
    span = np.degrees(np.ptp(s["q"][ex]))
    assert span > 0.6 * 126  # most of the range less margins
    model = tmp_path / "m.toml"
    terms = "gravity,coulomb_directional,viscous,inertia"
    assert main(["fit", str(tmp_path / "excite.csv"), "--terms", terms, "--out", str(model)]) == 0
    m = ModelFile.load(model).joint(1)
    truth = load_scenario("teo_shoulder").truth()
    assert m.term("gravity").ic == pytest.approx(truth["gravity_current_A"], rel=0.05)
    j = m.term("inertia").coefs[0]
    assert j == pytest.approx(truth["inertia"] / truth["kt_link"], rel=0.1)
