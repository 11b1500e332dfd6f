"""python-can's own configuration as every command's default bus, read as python-can's CLI reads
it (can.util.load_config): CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE, then ~/.canrc's [default]
section; a flag, and a robot config given with --config, come first. emulate and demo never read
it (simulated drives on the bus it names could meet a real robot). All on the virtual interface
with the real commands; HOME is a fresh directory, so the developer's own ~/.canrc is not read."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import can.util
import pytest

from firmware_py.cli.conventions import python_can_config
from firmware_py.cli.main import main
from firmware_py.tools import fw_monitor

ENV = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@pytest.fixture(autouse=True)
def _no_python_can_setup(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[None]:
    for name in ENV:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # ~/.canrc, ~/.can, ~/can.conf: this test's own
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf exists here: python-can would read it in every test")
    yield


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = main(["run", "--duration", "0.2", *argv])  # no drive answers; 0.2 s < start-up timeout
    cap = capsys.readouterr()
    return rc, cap.out + cap.err


def test_it_is_python_cans_own_reading(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    assert python_can_config() == {}
    monkeypatch.setenv("CAN_CHANNEL", "only-a-channel")  # load_config refuses: no interface
    assert python_can_config() == {"channel": "only-a-channel"}
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    want = can.util.load_config()
    assert python_can_config() == {
        "interface": want["interface"],
        "channel": want["channel"],
        "bitrate": want["bitrate"],
    }
    assert python_can_config()["bitrate"] == 250000


def test_run_takes_the_bus_from_the_environment_and_flags_and_config_come_first(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out = _run([], capsys)
    assert rc == 0 and "on virtual:firmware_py," in out and "of 1 Mbit/s (assumed)" in out
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "pc-env")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    rc, out = _run([], capsys)
    assert rc == 0 and "on virtual:pc-env," in out and "of 0.5 Mbit/s:" in out, out
    rc, out = _run(["-c", "pc-flag"], capsys)
    assert rc == 0 and "on virtual:pc-flag," in out, out
    rc, out = _run(["--config", "teo_shoulder"], capsys)  # a robot's file names its own bus
    assert rc == 0 and "on virtual:firmware_py," in out, out
    monkeypatch.setenv("CAN_INTERFACE", "nonesuch")
    rc, out = _run([], capsys)
    assert rc == 1 and 'Unknown interface type "nonesuch"' in out, out


def test_canrc_is_read_and_the_environment_comes_before_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = pc-file\nbitrate = 800000\n"
    )
    rc, out = _run([], capsys)
    assert rc == 0 and "on virtual:pc-file," in out and "of 0.8 Mbit/s:" in out, out
    monkeypatch.setenv("CAN_CHANNEL", "pc-env")  # key by key, as python-can merges them
    rc, out = _run([], capsys)
    assert rc == 0 and "on virtual:pc-env," in out and "of 0.8 Mbit/s:" in out, out


def test_tools_estop_identify_and_init_default_to_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as e:
        fw_monitor.main(["--once", "--duration", "0.1", "-i", "virtual"])
    assert e.value.code == 2 and "CAN_CHANNEL" in capsys.readouterr().err
    assert main(["identify", "speed-sweep", "--scenario", "jitri_link"]) == 2
    assert "give --sim, or --interface and --channel" in capsys.readouterr().err

    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "pc-tools")
    assert fw_monitor.main(["--once", "--duration", "0.1"]) == 0
    assert capsys.readouterr().out.startswith("fw-monitor pc-tools ")
    assert main(["estop"]) == 2  # found no daemon there, on the bus python-can names
    assert "no daemon on virtual:pc-tools" in capsys.readouterr().err
    assert main(["identify", "speed-sweep", "--scenario", "jitri_link"]) == 2
    assert "give --sim" not in capsys.readouterr().err  # it has a bus; the joint is next

    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can1")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    assert main(["init", str(tmp_path / "robot")]) == 0
    toml = (tmp_path / "robot" / "robot.toml").read_text()
    assert 'interface = "socketcan"' in toml and 'channel = "can1"' in toml
    assert "bitrate = 500000" in toml


def test_emulate_and_demo_never_read_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "nonesuch")  # read, it would fail to open
    monkeypatch.setenv("CAN_CHANNEL", "can0")
    assert main(["emulate", "--seconds", "0.1"]) == 0
    capsys.readouterr()
    for command in ("emulate", "demo"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert "CAN_INTERFACE/CAN_CHANNEL and ~/.canrc are not read here" in " ".join(
            capsys.readouterr().out.split()
        )


def test_every_help_says_where_the_default_comes_from(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def helptext(argv: list[str]) -> str:
        with pytest.raises(SystemExit):
            main([*argv, "--help"])
        return " ".join(capsys.readouterr().out.split())

    for command in ("run", "estop", "mode", "payload", "identify", "init"):
        assert "CAN_INTERFACE or ~/.canrc, python-can's" in helptext([command]), command
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "pc-help")
    text = helptext(["estop"])
    assert "(virtual, from CAN_INTERFACE;" in text and "(pc-help, from CAN_CHANNEL;" in text
    with pytest.raises(SystemExit):
        fw_monitor.main(["--help"])
    assert "(default pc-help, from CAN_CHANNEL)" in " ".join(capsys.readouterr().out.split())
