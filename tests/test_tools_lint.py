"""fw-lint: the project's DBC passes; each kind of broken DBC is reported, one line each."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py.tools import fw_lint, gen_dbc

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "firmware_py" / "tools" / "fw_lint.py"
BASE = gen_dbc.render(2)  # the generator's own output, for two joints


def mutate_signal(text: str, message: str, signal: str, old: str, new: str) -> str:
    """Edit one SG_ line inside one BO_ block."""
    block = re.search(rf"^BO_ \d+ {message}:.*?(?=^BO_|\Z)", text, re.M | re.S)
    assert block, message
    body = block.group(0)
    line = next(ln for ln in body.splitlines() if ln.startswith(f" SG_ {signal} :"))
    assert old in line, (old, line)
    return text.replace(body, body.replace(line, line.replace(old, new, 1)), 1)


def drop_line(text: str, pattern: str) -> str:
    out, n = re.subn(rf"^{pattern}.*\n", "", text, count=1, flags=re.M)
    assert n == 1, pattern
    return out


def lint(tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    """fw-lint in-process (the subprocess path is tested on the project DBC)."""
    path = tmp_path / "user.dbc"
    path.write_text(text)
    capsys.readouterr()
    rc = fw_lint.main([str(path)])
    return rc, capsys.readouterr().out.splitlines()


def test_project_dbc_is_ok() -> None:
    r = subprocess.run(
        [sys.executable, str(TOOL), str(ROOT / "dbc")], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stdout
    assert r.stdout.splitlines() == [
        f"{ROOT / 'dbc' / 'firmware_py.dbc'}: OK: 121 messages, 567 signals, joints 1-16"
    ]


def test_generated_two_joint_dbc_is_ok(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, lines = lint(tmp_path, BASE, capsys)
    assert rc == 0 and lines[0].endswith("OK: 18 messages, 107 signals, joints 1-2")


CASES = {
    "unit": (
        lambda t: mutate_signal(t, "Encoder_J1", "position", '"rad"', '""'),
        ["Encoder_J1.position: no unit on a scaled physical signal (factor 2e-07, offset 0)"],
    ),
    "range_bits": (
        lambda t: mutate_signal(t, "Setpoint_J1", "current", "[-30|30]", "[-40|40]"),
        [
            "Setpoint_J1.current: range [-40|40] with factor 0.001 needs raw -40000..40000, "
            "which does not fit 16 signed bits (-32768..32767)"
        ],
    ),
    "no_range": (
        lambda t: mutate_signal(t, "Current_J2", "temperature", "[-40|200]", "[0|0]"),
        ["Current_J2.temperature: no range"],
    ),
    "value_table_missing": (
        lambda t: drop_line(t, r"VAL_ 1793 state "),
        ["Status_J1.state: no value table (VAL_): the runtime names these values DriveState"],
    ),
    "value_table_wrong_name": (
        lambda t: t.replace('6 "estop" 7 "velocity_limit"', '6 "e_stop" 7 "velocity_limit"', 1),
        ["Status_J1.fault_code: value 6 is 'e_stop', the runtime calls it 'estop'"],
    ),
    "no_crc": (
        lambda t: drop_line(t, r" SG_ crc : 24\|8@1\+ \(1,0\) \[0\|255\] \"\" Joint2"),
        ["Setpoint_J2: no 'crc' field: the runtime needs the CRC"],
    ),
    "short_counter": (
        lambda t: mutate_signal(
            t, "Setpoint_J1", "counter", "20|4@1+ (1,0) [0|15]", "20|2@1+ (1,0) [0|3]"
        ),
        ["Setpoint_J1.counter: alive counter has 2 bits: at least 4"],
    ),
    "priority": (
        lambda t: t.replace(" 1793 ", " 224 ").replace("BO_ 1793 ", "BO_ 224 "),
        ["Status_J1: ID 0x0E0 wins arbitration over SetpointAll (0x0F0), which must have priority"],
    ),
    "overlap": (
        lambda t: mutate_signal(t, "Encoder_J1", "velocity", "26|22@", "18|22@"),
        ["Encoder_J1.position: overlaps velocity in bits 18..25"],
    ),
    "dlc": (
        lambda t: t.replace("BO_ 769 Current_J1: 8 Joint1", "BO_ 769 Current_J1: 7 Joint1"),
        [
            "Current_J1.crc: reaches bit 63, past the DLC of 7 bytes",
            "Current_J1.crc: CRC must be the unsigned 8-bit last byte (CRC-8 over the ID and "
            "the bytes before it)",
        ],
    ),
    "missing_message": (
        lambda t: re.sub(r"^BO_ 514 Encoder_J2:.*?\n\n", "", t, count=1, flags=re.M | re.S),
        ["Encoder_J2: missing: joint 2 needs it"],
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_broken_dbc_reported(tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]) -> None:
    edit, expected = CASES[case]
    text = edit(BASE)
    assert text != BASE
    rc, lines = lint(tmp_path, text, capsys)
    assert rc == 1
    prefix = f"{tmp_path / 'user.dbc'}: "
    assert all(ln.startswith(prefix) for ln in lines)
    got = [ln.removeprefix(prefix) for ln in lines]
    assert len(got) == len(expected), got
    for have, want in zip(got, expected, strict=True):
        assert have.startswith(want), (have, want)


def test_several_problems_one_line_each(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = BASE
    for case in ("unit", "overlap", "priority", "no_crc"):
        text = CASES[case][0](text)
    rc, lines = lint(tmp_path, text, capsys)
    assert rc == 1 and len(lines) == 4


def test_unparseable_and_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, lines = lint(tmp_path, "BO_ this is not a dbc\n SG_ ???", capsys)
    assert rc == 1 and len(lines) == 1 and ": cannot parse: " in lines[0]
    bad = [sys.executable, str(TOOL), str(tmp_path / "missing.dbc")]
    r = subprocess.run(bad, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "missing.dbc: no such file" in r.stderr
    h = subprocess.run([sys.executable, str(TOOL), "-h"], capture_output=True, text=True)
    assert h.returncode == 0 and "examples:" in h.stdout and "fw-lint dbc/" in h.stdout


def test_problem_lines_are_sorted_by_bus_order() -> None:
    probs = fw_lint.check_database(
        __import__("cantools").database.load_string(
            CASES["overlap"][0](CASES["unit"][0](BASE)), strict=False
        )
    )
    assert [p.order for p in probs] == sorted(p.order for p in probs)
