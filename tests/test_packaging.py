"""Packaging as a new user meets it: the version, ``python -m``, the bundled DBC, and a wheel
installed (not editable) into a fresh venv that runs the README's first commands from another
directory."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

import firmware_py
from firmware_py.protocol import DEFAULT_DBC

ROOT = Path(__file__).resolve().parent.parent


def run(
    *argv: str | Path, cwd: Path | None = None, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(a) for a in argv], capture_output=True, text=True, timeout=timeout, cwd=cwd
    )


def test_version_from_main_and_python_m(tmp_path: Path) -> None:
    want = f"firmware-py {firmware_py.__version__}"
    for argv in (["--version"], ["-V"]):
        r = run(sys.executable, "-m", "firmware_py", *argv, cwd=tmp_path)
        assert (r.returncode, r.stdout.strip()) == (0, want), r.stderr


def test_python_m_runs_a_subcommand(tmp_path: Path) -> None:
    r = run(sys.executable, "-m", "firmware_py", "dbc", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()) == DEFAULT_DBC.resolve()
    assert Path(r.stdout.strip()).read_text().startswith("VERSION")


def test_fw_lint_without_arguments_checks_the_bundled_dbc(tmp_path: Path) -> None:
    r = run(sys.executable, "-m", "firmware_py.tools.fw_lint", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.splitlines() == [f"{DEFAULT_DBC}: OK: 121 messages, 567 signals, joints 1-16"]


def test_pyproject_version_is_the_package_version() -> None:
    import tomllib

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" in meta["project"]["dynamic"]
    attr = meta["tool"]["setuptools"]["dynamic"]["version"]["attr"]
    assert attr == "firmware_py.__version__"
    assert (ROOT / "LICENSE").read_text().lstrip().startswith("Apache License")
    assert "## [Unreleased]" in (ROOT / "CHANGELOG.md").read_text()


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A wheel built from this checkout, installed with --no-deps into a fresh venv whose
    dependencies come from this venv's site-packages (a .pth line: no network, and the
    checkout's editable finder is not loaded, since nested .pth files are not processed)."""
    tmp = tmp_path_factory.mktemp("wheel")
    r = run(
        sys.executable,
        "-m",
        "pip",
        "wheel",
        "--no-deps",
        "-q",
        "-w",
        tmp / "dist",
        ROOT,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = (tmp / "dist").glob("firmware_py-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for need in (
        "firmware_py/py.typed",
        "firmware_py/__main__.py",
        "firmware_py/protocol/firmware_py.dbc",
    ):
        assert need in names
    venv = tmp / "venv"
    r = run(sys.executable, "-m", "venv", venv)
    assert r.returncode == 0, r.stderr
    py = venv / "bin" / "python"
    site = run(py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").stdout.strip()
    Path(site, "project-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = run(py, "-m", "pip", "install", "-q", "--no-deps", "--no-index", wheel, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return venv


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_runs_the_first_commands(installed: Path, tmp_path: Path) -> None:
    bin_ = installed / "bin"
    env = {**os.environ, "PATH": f"{bin_}{os.pathsep}{os.environ['PATH']}"}
    env.pop("PYTHONPATH", None)

    def cmd(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            list(argv), capture_output=True, text=True, timeout=timeout, cwd=tmp_path, env=env
        )

    r = cmd("firmware-py", "--version")
    assert (r.returncode, r.stdout.strip()) == (0, f"firmware-py {firmware_py.__version__}")
    r = cmd("firmware-py", "dbc")
    dbc = Path(r.stdout.strip())
    assert r.returncode == 0 and dbc.is_relative_to(installed), (dbc, installed)
    assert not dbc.is_symlink() and dbc.read_text() == DEFAULT_DBC.read_text()
    r = cmd("fw-lint")
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.splitlines() == [f"{dbc}: OK: 121 messages, 567 signals, joints 1-16"]
    argv = ["identify", "speed-sweep", "--sim", "--scenario", "jitri_link"]
    r = cmd("firmware-py", *argv, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "R² = 1.0000" in r.stdout  # eq. 18 recovered, as the README says
    (run_dir,) = (tmp_path / "runs").iterdir()  # no --joint, and the files under runs/
    assert run_dir.name.startswith("identify-speed-sweep-")
    assert {p.name for p in run_dir.iterdir()} == {"speed-sweep.log", "speed-sweep.csv"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]
    assert "%|" not in r.stderr  # no progress bar into a captured stream
    r = cmd("firmware-py", "estop")  # the default virtual bus: no daemon could hear it
    assert r.returncode == 2 and "nobody would hear the e-stop" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
