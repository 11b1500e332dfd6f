"""The shared command-line conventions: quantities with units, --joint by node, name or
default, --json [FILE], --out defaulting under runs/, progress bars only on a terminal; and
identify using them (no --joint with --sim, files under runs/, JSON alone on stdout)."""

from __future__ import annotations

import argparse
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py.cli.conventions import (
    default_out_dir,
    parse_quantity,
    progress_enabled,
    resolve_joint,
    write_json,
)
from firmware_py.cli.main import main


@pytest.mark.parametrize(
    ("text", "kind", "bare", "si"),
    [
        ("30deg", "angle", None, math.radians(30)),
        ("30", "angle", None, 30.0),
        ("30", "angle", "deg", math.radians(30)),
        ("0.5rad", "angle", "deg", 0.5),
        ("0.5rad/s", "angular_velocity", None, 0.5),
        ("20rpm", "angular_velocity", None, 20 * 2 * math.pi / 60),
        ("20 r/min", "angular_velocity", None, 20 * 2 * math.pi / 60),
        ("-90°/s", "angular_velocity", None, -math.pi / 2),
        ("250mA", "current", None, 0.25),
        ("1e3", "frequency", None, 1000.0),
        ("20ms", "time", None, 0.02),
    ],
)
def test_quantities_are_converted_to_si(text: str, kind: str, bare: str | None, si: float) -> None:
    assert parse_quantity(text, kind, bare) == pytest.approx(si, rel=1e-12)


@pytest.mark.parametrize(
    ("text", "kind"), [("30furlong", "angle"), ("fast", "angle"), ("3A", "angle")]
)
def test_bad_quantities_name_the_known_units(text: str, kind: str) -> None:
    with pytest.raises(ValueError, match="rad"):
        parse_quantity(text, kind)


def test_joint_by_default_node_or_name() -> None:
    one = {3: "shoulder"}
    assert resolve_joint(None, one, "robot.toml") == 3
    assert resolve_joint("shoulder", one, "robot.toml") == 3
    assert resolve_joint("3", one, "robot.toml") == 3
    two = {1: "base", 2: "elbow"}
    with pytest.raises(ValueError, match=r"2 joints; choose one with --joint \(1 \(base\), 2"):
        resolve_joint(None, two, "robot.toml")
    with pytest.raises(ValueError, match="names: base, elbow"):
        resolve_joint("wrist", two, "robot.toml")
    with pytest.raises(ValueError, match=r"has joints \[1, 2\]"):
        resolve_joint(5, two, "robot.toml")


def test_json_to_file_or_stdout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert write_json(tmp_path / "a.json", {"x": 1}) == str(tmp_path / "a.json")
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": 1}
    assert write_json("-", {"y": 2.5}) is None
    assert json.loads(capsys.readouterr().out) == {"y": 2.5}


def test_out_dir_and_progress() -> None:
    d = default_out_dir("identify-excite", now=0.0)
    assert d.parent == Path("runs") and d.name.startswith("identify-excite-19")
    assert not progress_enabled(False, io.StringIO())  # redirected: no bar
    assert not progress_enabled(True, io.StringIO())


def test_identify_wrong_scenario_names_the_shipped_ones(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", "speed-sweep", "--sim", "--scenario", "jitri"]) == 2
    err = capsys.readouterr().err
    assert "no scenario 'jitri'; shipped: basic, jitri_link, teo_shoulder" in err
    assert "--range" not in err


@pytest.mark.slow
def test_identify_sim_defaults_joint_and_writes_under_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    argv = ["identify", "angle-sweep", "--sim", "--scenario", "teo_shoulder"]
    assert main([*argv, "--angles", "0", "90", "30", "--cycles", "1", "--json"]) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)  # stdout is the JSON alone; the tables went to stderr
    assert doc["joint"] == 1 and doc["procedure"] == "angle-sweep"
    assert "%|" not in err  # no progress bar into a captured stream
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert run_dir.name.startswith("identify-angle-sweep-")
    assert sorted(p.name for p in run_dir.iterdir()) == ["angle-sweep.csv", "angle-sweep.log"]
    assert Path(doc["csv"]).resolve() == (run_dir / "angle-sweep.csv").resolve()
    assert not [p for p in tmp_path.iterdir() if p.name != "runs"]


def test_json_alone_sends_every_other_line_to_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["emulate", "-i", "virtual", "-c", "conv-json", "--seconds", "0.2", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["scenario"] == "teo_shoulder"  # stdout: the document alone
    assert "emulating teo_shoulder" in err  # the human lines still printed, on stderr


def test_fw_tools_take_the_channel_positionally_or_with_c(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from firmware_py.tools import fw_monitor

    argv = ["-i", "virtual", "--duration", "0.1"]
    assert fw_monitor.main([*argv, "-c", "conv-c", "--json", str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text())["bus"]["frames"] == 0
    assert fw_monitor.main([*argv, "conv-pos", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["bus"]["frames"] == 0
    with pytest.raises(SystemExit) as e:
        fw_monitor.main([*argv, "-c", "a", "b"])
    assert e.value.code == 2 and "channel given twice: b and -c a" in capsys.readouterr().err


def test_run_has_a_flag_for_every_limit_and_takes_units() -> None:
    from firmware_py.cli import run as run_cmd
    from firmware_py.cli.conventions import CommandParser
    from firmware_py.control import load_config

    p = CommandParser(prog="firmware-py run")
    run_cmd.add_arguments(p)
    a = p.parse_args(
        [
            "--velocity-limit",
            "90deg/s",
            "--current-limit",
            "2500mA",
            "--slew-limit",
            "100",
            "--range",
            "-10",
            "1.5rad",
            "--stale-cycles",
            "7",
            "--feedback-hz",
            "500",
            "--ramp-down",
            "300ms",
        ]
    )
    assert a.velocity_limit == pytest.approx(math.pi / 2) and a.current_limit == 2.5
    assert a.range == pytest.approx([math.radians(-10), 1.5]) and a.ramp_down == 0.3
    cfg = load_config("teo_shoulder")
    got = cfg.with_overrides(stale_cycles=a.stale_cycles, feedback_hz=a.feedback_hz).with_limits(
        velocity=a.velocity_limit,
        current=a.current_limit,
        slew_A_per_s=a.slew_limit,
        q_min=a.range[0],
        q_max=a.range[1],
    )
    lim = got.limits(1)
    assert (lim.velocity, lim.current, lim.slew_A_per_s) == (a.velocity_limit, 2.5, 100.0)
    assert (lim.q_min, lim.q_max) == (a.range[0], 1.5)
    assert (got.stale_cycles, got.feedback_hz) == (7, 500.0)
    assert cfg.limits(1).velocity != lim.velocity  # the shipped config itself is untouched


def test_run_startup_timeout_flag_is_the_one_the_daemon_uses(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """--startup-timeout replaces the config's 1 s (no drive answers on this virtual channel),
    and a setting given as a flag is no longer printed as a default."""
    argv = ["run", "-c", "conv-startup", "--rate", "100", "--duration", "2"]
    assert main(argv) == 4
    out = capsys.readouterr().out
    assert "within the start-up timeout 1 s" in out and "default: startup_timeout_s = 1.0" in out
    assert main([*argv, "--startup-timeout", "50ms"]) == 4
    out = capsys.readouterr().out
    assert re.search(r"cycle \d+: E-STOP STARTUP_TIMEOUT: .* start-up timeout 0.05 s", out), out
    assert "default: startup_timeout_s" not in out


def test_bad_arguments_are_one_line_and_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["run", "--velocity-limit", "fast"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("firmware-py run: error: argument --velocity-limit: 'fast'")


def test_user_messages_name_no_developer_paths_and_say_things_once(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("WITH_NETNS", raising=False)
    assert main(["estop", "-i", "udp_multicast", "-c", "239.74.163.2"]) == 1
    err = capsys.readouterr().err
    assert "udp_multicast is refused" in err and "shared/tools" not in err
    assert main(["run", "--duration", "0.05", "--quiet", "-c", "conv-once"]) == 0
    assert main(["run", "--duration", "0.05", "-c", "conv-once"]) == 0
    out = capsys.readouterr().out
    assert sum(line.startswith("bus load ") for line in out.splitlines()) == 1
    with pytest.raises(SystemExit):
        main(["diagnose", "--help"])
    helptext = capsys.readouterr().out
    assert "--phase '*-ccw' \\\n      --phase '*-cw'" in helptext  # the continuation survives
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    helptext = " ".join(capsys.readouterr().out.split())
    assert "4 ended with the e-stop latched" in helptext and "5 ended on a bus fault" in helptext
    assert helptext.count("Exit status") == 1  # one list, not two that disagree


@pytest.mark.slow
def test_fit_never_silently_drops_terms_of_the_out_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from firmware_py.model import ModelFile

    data = str(Path(__file__).parent / "data" / "staubli_tx40" / "tx40_axis1.csv")
    out = tmp_path / "m.toml"
    assert main(["fit", data, "--terms", "offset,coulomb,viscous", "--out", str(out)]) == 0
    before = out.read_text()
    capsys.readouterr()
    assert main(["fit", data, "--terms", "offset,coulomb", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "has viscous (version 1: fit offset, coulomb, viscous by least squares)" in err
    assert "--force" in err and out.read_text() == before  # refused: the file is untouched
    assert main(["fit", data, "--terms", "offset,coulomb,viscous,inertia", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "replaces joint 1's offset, coulomb, viscous (version 1:" in said
    assert main(["fit", data, "--terms", "offset,coulomb", "--out", str(out), "--force"]) == 0
    mf = ModelFile.load(out)
    assert mf.joint(1).effects == ["offset", "coulomb"] and len(mf.history) == 3


def test_sim_and_lockstep_are_one_option_on_demo_and_identify() -> None:
    from firmware_py.cli import demo, identify
    from firmware_py.cli.conventions import CommandParser

    for module, dest in ((demo, "lockstep"), (identify, "sim")):
        p = CommandParser()
        module.add_arguments(p)
        extra = ["excite"] if module is identify else []
        for flag in ("--sim", "--lockstep"):
            assert getattr(p.parse_args([*extra, flag]), dest) is True


def test_diagnose_takes_out_dir_as_the_other_commands() -> None:
    from firmware_py.cli import diagnose
    from firmware_py.cli.conventions import CommandParser

    p = CommandParser()
    diagnose.add_arguments(p)
    for flag in ("--out", "--report"):
        assert p.parse_args(["d.csv", "--terms", "offset", flag, "rep"]).out == Path("rep")


def test_every_interface_help_says_its_default_and_the_other_one(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """firmware-py defaults to virtual (one process, no hardware), the fw-* tools to socketcan
    (they watch other processes): both defaults stay, and every -i help says which and why."""
    import importlib

    from firmware_py.cli.conventions import CommandParser
    from firmware_py.cli.main import SUBCOMMANDS
    from firmware_py.tools import fw_busload, fw_dump, fw_monitor

    def interface_help(p: argparse.ArgumentParser) -> str | None:
        actions = [a for a in p._actions if "--interface" in a.option_strings]
        return " ".join((actions[0].help or "").split()) if actions else None

    seen = []
    for name, (module_name, _) in SUBCOMMANDS.items():
        p = CommandParser()
        importlib.import_module(module_name).add_arguments(p)
        text = interface_help(p)
        if text is None or name in ("identify", "init"):  # no default / a robot's file
            continue
        seen.append(name)
        assert "virtual" in text and "fw-* tools default to socketcan" in text, (name, text)
    assert {"run", "demo", "emulate", "estop", "mode", "payload"} <= set(seen)
    for tool, argv in ((fw_dump, []), (fw_monitor, []), (fw_busload, ["measure"])):
        with pytest.raises(SystemExit):
            tool.main([*argv, "--help"])
        text = " ".join(capsys.readouterr().out.split()).replace("- ", "-")  # argparse's wraps
        assert "python-can's; else default socketcan:" in text, (tool.__name__, text)
        assert "firmware-py's own commands default to virtual" in text, tool.__name__


def test_plot_is_a_switch_and_out_says_dir_or_file_on_every_command() -> None:
    """One convention: --plot never takes a path (the PNGs go into --out DIR, and --no-plot
    exists wherever --plot does); --out is DIR where a command writes several files or plots,
    FILE (or PNG) where it names the one file written."""
    import importlib

    from firmware_py.cli.conventions import CommandParser
    from firmware_py.cli.main import SUBCOMMANDS

    plots, outs = [], {}
    for name, (module_name, _) in SUBCOMMANDS.items():
        p = CommandParser()
        importlib.import_module(module_name).add_arguments(p)
        opts = {s: a for a in p._actions for s in a.option_strings}
        if "--out" in opts:
            outs[name] = opts["--out"].metavar
        if "--plot" in opts:
            plots.append(name)
            assert opts["--plot"].nargs == 0 and "--no-plot" in opts, name
            assert outs.get(name) == "DIR", (name, outs.get(name))
    assert {"identify", "demo", "compare", "diagnose"} <= set(plots)
    assert all(m in ("DIR", "FILE") for m in outs.values()), outs
    assert outs["fit"] == "FILE" and outs["identify"] == "DIR"
    # a path after --plot, where it never was one (identify), says where the PNGs go: one
    # line, status 2 (demo and compare once took it: test_compare_plot_path_is_deprecated)
    r = subprocess.run(
        [sys.executable, "-m", "firmware_py", "identify", "speed-sweep", "--plot", "x.png"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--plot takes no path (x.png): the PNG goes into --out DIR" in r.stderr


def test_compare_plot_path_is_deprecated_and_still_writes_that_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The old documented form of demo and compare, ``--plot FILE``, keeps working: the file
    asked for, a deprecation line on stderr, and no runs/ directory."""
    data = str(Path(__file__).parent / "data" / "staubli_tx40" / "tx40_axis1.csv")
    monkeypatch.chdir(tmp_path)
    model = tmp_path / "m.toml"
    assert main(["fit", data, "--terms", "offset,coulomb,viscous", "--out", str(model)]) == 0
    capsys.readouterr()
    assert main(["compare", data, "--model", str(model), "--plot", "old/ladder-old.png"]) == 0
    err = capsys.readouterr().err
    assert "--plot old/ladder-old.png is deprecated" in err and "--out DIR" in err, err
    assert (tmp_path / "old" / "ladder-old.png").read_bytes()[:4] == b"\x89PNG"
    assert not (tmp_path / "runs").exists()
    from firmware_py.cli import demo
    from firmware_py.cli.conventions import CommandParser

    p = CommandParser(prog="firmware-py demo")
    demo.add_arguments(p)
    a = p.parse_args(["--no-plot", "--plot", "d.png"])  # the old form turns the plot on
    assert a.plot is True and a.plot_file == Path("d.png")
    assert p.parse_args([]).plot_file is None


def test_compare_writes_its_plot_into_runs_unless_told(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """compare writes ladder.png into runs/compare-<time>/ unless --out says; --no-plot writes
    nothing (no runs/ directory at all)."""
    data = str(Path(__file__).parent / "data" / "staubli_tx40" / "tx40_axis1.csv")
    monkeypatch.chdir(tmp_path)
    model = tmp_path / "m.toml"
    assert main(["fit", data, "--terms", "offset,coulomb,viscous", "--out", str(model)]) == 0
    assert main(["compare", data, "--model", str(model), "--no-plot"]) == 0
    assert not (tmp_path / "runs").exists() and not (tmp_path / "ladder.png").exists()
    assert main(["compare", data, "--model", str(model)]) == 0
    (png,) = (tmp_path / "runs").glob("compare-*/ladder.png")
    assert png.read_bytes()[:4] == b"\x89PNG" and f"plot: {png.relative_to(tmp_path)}" in (
        capsys.readouterr().out
    )
    assert main(["compare", data, "--model", str(model), "--out", "here"]) == 0
    assert (tmp_path / "here" / "ladder.png").stat().st_size > 1000


@pytest.mark.slow  # two diagnoses of the TX40 recording
def test_diagnose_plot_writes_its_report_into_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """diagnose --plot: the report into runs/diagnose-<time>/; without --plot or --out, no
    file at all."""
    data = str(Path(__file__).parent / "data" / "staubli_tx40" / "tx40_axis1.csv")
    monkeypatch.chdir(tmp_path)
    argv = ["diagnose", data, "--terms", "offset,coulomb,viscous", "--blocks", "5"]
    assert main(argv) == 0 and list(tmp_path.iterdir()) == []
    assert main([*argv, "--plot"]) == 0
    (index,) = (tmp_path / "runs").glob("diagnose-*/index.html")
    assert f"report: {index.relative_to(tmp_path)}" in capsys.readouterr().out
    assert (index.parent / "candidates.png").stat().st_size > 1000
