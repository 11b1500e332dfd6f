"""The README walked top to bottom: every command block is either run here as written, in a
fresh directory with the installed commands on PATH, or named with the reason it is not (a
new block fails the inventory until someone decides). The bus-watching session runs in the
SocketCAN guest (marked vcan)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)

# section title -> how the test treats its command blocks
WALKED = {
    "Identify a joint in five commands": "test_identify_block_runs_as_written",
    "Diagnose: where the model fails, and what is missing": "test_diagnose_session_as_printed",
    "Watching the bus": "test_bus_watching_session_in_the_guest",
    "Diagnosing a joint of an arm": "test_arm_diagnosis_as_printed",
}
NOT_RUN = {
    "firmware_py": "make demo / make test: the whole suite is what runs this test (recursion)",
    "Layout": "a directory listing, not commands",
    "A whole arm: JITRI5, coupled gravity, payload, collision stop": (
        "gravity is run as a command by tests/test_arm_gravity.py against Pinocchio; run + payload"
        " need a daemon on a bus with an arm (tests/test_arm_control.py drives the same socket"
        " request); demo --arm simulates minutes (its --json is a slow test there); the arm's"
        " identify sessions are slow tests in tests/test_arm_identification.py (lock-step, and"
        " live against a threaded emulated arm: socketcan needs a real arm)"
    ),
}


def sections() -> list[tuple[str, str, str]]:
    """(section title, fence language, block text) for every fenced block, in order."""
    text = (ROOT / "README.md").read_text()
    out = []
    for m in FENCE.finditer(text):
        titles = re.findall(r"^#+ (.+)$", text[: m.start()], re.M)
        out.append((titles[-1] if titles else "", m.group(1), m.group(2)))
    return out


def commands(block: str, lang: str) -> list[str]:
    """Shell commands of a block: ``$ `` lines of a console block (their output skipped), or
    every line of an sh block; continuations joined, comments left to the shell."""
    lines = block.splitlines()
    if lang == "console":
        lines = [ln[2:] for ln in lines if ln.startswith("$ ")]
    joined, parts = [], []
    for ln in lines:
        more = ln.endswith("\\")
        parts.append(ln.removesuffix("\\").strip())
        if not more:
            if cmd := " ".join(p for p in parts if p):
                joined.append(cmd)
            parts = []
    return joined


def block(title: str) -> tuple[str, str]:
    (found,) = [(lang, text) for t, lang, text in sections() if t == title]
    return found


def run_block(title: str, cwd: Path) -> tuple[str, str]:
    """(the block's text, what its commands printed), each command run as written in ``cwd``
    and required to succeed."""
    lang, text = block(title)
    printed = ""
    for cmd in commands(text, lang):
        r = sh(cmd, cwd)
        assert r.returncode == 0, (cmd, r.stdout[-2000:], r.stderr[-2000:])
        printed += r.stdout
    return text, printed


def env() -> dict[str, str]:
    return {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "COLUMNS": "100"}


def sh(cmd: str, cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", "-c", cmd], cwd=cwd, env=env(), capture_output=True, text=True, timeout=timeout
    )


def test_every_readme_block_is_walked_or_named() -> None:
    seen = {t for t, lang, _ in sections() if lang in ("sh", "console", "")}
    assert seen <= set(WALKED) | set(NOT_RUN), sorted(seen - set(WALKED) - set(NOT_RUN))
    assert set(WALKED) <= seen, "a walked section lost its block"
    assert all(name in globals() for name in WALKED.values())


def test_commands_join_continuations_and_skip_console_output() -> None:
    assert commands("a \\\n    b  # c\nd\n", "sh") == ["a b  # c", "d"]
    assert commands("$ x --y\nprinted\n$ z\n", "console") == ["x --y", "z"]


@pytest.mark.slow
def test_identify_block_runs_as_written(tmp_path: Path) -> None:
    lang, text = block("Identify a joint in five commands")
    cmds = commands(text, lang)
    assert len(cmds) == 5 and cmds[-1].startswith("firmware-py run ")
    for cmd in cmds[:-1]:
        r = sh(cmd, tmp_path)
        assert r.returncode == 0, (cmd, r.stdout[-2000:], r.stderr[-2000:])
    assert (tmp_path / "model.toml").exists() and (tmp_path / "check.toml").exists()
    assert {"oscillate.csv", "torque-steps.csv", "excite.csv"} <= {
        p.name for p in (tmp_path / "runs").iterdir()
    }
    # the daemon is for the robot: on the default virtual bus no drive answers, so as written
    # it loads the identified model, starts in zfzg, then says no drive answered, and exits 4
    # (the e-stop latched) instead of hand-guiding nothing
    p = subprocess.Popen(
        ["bash", "-c", f"exec {cmds[-1]}"],
        cwd=tmp_path,
        env=env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=60)
    assert "mode zfzg" in out, (out, err)
    assert p.returncode == 4 and "is the drive powered, on this bus" in out + err, (out, err)


@pytest.mark.slow
def test_diagnose_session_as_printed(tmp_path: Path) -> None:
    """The console session: its commands as written, and the lines it prints that matter (the
    verdicts and the ladder's length) as the README shows them."""
    text, printed = run_block("Diagnose: where the model fails, and what is missing", tmp_path)
    for want in re.findall(r"^(verdict: \S+|joint 1: \d+ versions scored on \S+)", text, re.M):
        assert want in printed, (want, printed[-3000:])
    assert (tmp_path / "report" / "index.html").exists()


@pytest.mark.slow
def test_arm_diagnosis_as_printed() -> None:
    """The arm session on the checkout's real data (read only): its verdict lines as shown."""
    text, printed = run_block("Diagnosing a joint of an arm", ROOT)
    wants = re.findall(r"^verdict: .+$", text, re.M)
    assert len(wants) == 2
    for want in wants:
        assert want in printed, (want, printed[-3000:])


# Only a hang gets this far: the one-CPU guest shares the host's CPUs, and a watcher's start-up
# (Python, python-can, the DBC) took 2 s there on a quiet host and more than 4 s at load.
HANG_S = 120.0


def _quiet_vcan0() -> list[str]:
    """Frames already on vcan0 before the session: a process an earlier test left running."""
    with can.Bus(interface="socketcan", channel="vcan0") as bus:
        end, seen = time.monotonic() + 0.3, []
        while time.monotonic() < end:
            if (m := bus.recv(0.05)) is not None:
                seen.append(f"{m.arbitration_id:03X}")
    return seen


def _watch(cmd: str, cwd: Path, shown: Callable[[str], bool]) -> tuple[str, str, int]:
    """Run a watching tool as written until it has shown ``shown`` (or HANG_S), then Ctrl-C it
    as a user does; (stdout, stderr, exit status). A fixed few seconds made the test a timing
    threshold: at load the tool was still importing when its Ctrl-C came, and printed nothing."""
    p = subprocess.Popen(
        ["bash", "-c", f"exec {cmd}"],  # exec: the Ctrl-C reaches the tool itself
        cwd=cwd,
        env=env(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(p.stdout or ()), daemon=True)
    reader.start()
    end = time.monotonic() + HANG_S
    while time.monotonic() < end and p.poll() is None and not shown("".join(out)):
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=HANG_S)
    reader.join(timeout=HANG_S)
    return "".join(out), err, p.returncode


@pytest.mark.vcan
def test_bus_watching_session_in_the_guest(vcan0: str, tmp_path: Path) -> None:
    """The session as written: the two background jobs, then each watching tool until it has
    shown the daemon's traffic (they run until Ctrl-C), then the daemon's clean exit."""
    lang, text = block("Watching the bus")
    cmds = commands(text, lang)
    background = [c for c in cmds if c.split("#")[0].strip().endswith("&")]
    watchers = [c.split("#")[0].strip() for c in cmds if c not in background]
    assert len(background) == 2 and [w.split()[0] for w in watchers] == [
        "fw-dump",
        "fw-monitor",
        "fw-busload",
    ]
    assert not (stray := _quiet_vcan0()), f"vcan0 carries frames before the session: {stray[:5]}"
    # The jobs as written; the shell then waits for a line on stdin, and stops the daemon
    # (its status printed), then the drives, as the user ends them.
    script = "\n".join(background[:1]) + "\nemu=$!\n" + background[1] + "\ndaemon=$!\n"
    script += "read -r _\n"
    script += 'kill -TERM $daemon; wait $daemon; echo "=== daemon exit $?"\n'
    script += "kill -TERM $emu; wait $emu\n"
    jobs = subprocess.Popen(
        ["bash", "-c", script],
        cwd=tmp_path,
        env=env(),
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    shown: dict[str, Callable[[str], bool]] = {
        "fw-dump": lambda o: "Encoder_J1" in o and "Setpoint_J1" in o,
        "fw-monitor": lambda o: re.search(r"^\s*J1\s", o, re.M) is not None,
        "fw-busload": lambda o: "vcan0" in o,
    }
    parts: dict[str, tuple[str, str, int]] = {}
    try:
        for w in watchers:
            parts[w.split()[0]] = _watch(w, tmp_path, shown[w.split()[0]])
    finally:
        out, err = jobs.communicate("stop\n", timeout=HANG_S)
    dump, monitor, busload = (parts[t] for t in ("fw-dump", "fw-monitor", "fw-busload"))
    assert "Encoder_J1" in dump[0] and "Setpoint_J1" in dump[0], (dump[0][-3000:], dump[1])
    assert re.search(r"^\s*J1\s", monitor[0], re.M), (monitor[0][-2000:], monitor[1][-2000:])
    assert "vcan0" in busload[0], (busload[0][-2000:], busload[1][-2000:])
    assert "=== daemon exit 0" in out, (out[-3000:], err[-3000:])
