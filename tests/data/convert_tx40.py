"""Convert the Stäubli TX40 excitation run published with FIGAROH into the project's sample CSV.

Source: github.com/thanhndv212/figaroh-plus (Apache-2.0), commit c3b5172849b7, files
examples/staubli_TX40/data/curr_data.csv (per-axis motor torque from the drive current
references, as FIGAROH uses it: joint torque = N·value) and pos_read_data.csv (motor encoder
angles [rad]), 45 000 rows at 5 kHz (ts = 0.0002 s in the example's config), all six axes
moving at once. Only axis 1 is kept: its axis is vertical, so gravity does not act on it.

What is done, and why:
- q = motor angle / 32 (N1 = 32, from the example's config); low-passed with a zero-phase
  4th-order Butterworth at 100 Hz (the cut-off FIGAROH uses for this data).
- qd = central difference of that filtered q; the data has no velocity channel.
- i = joint torque N·m = 32 · curr_data (no current in A is published; the column is torque).
- torque: scipy.signal.decimate by 10 (zero-phase, its own anti-alias filter), q and qd
  sampled at the same instants: 5 kHz → 500 Hz. Nothing else is cut.

The same run with every axis, ``tx40_arm.csv`` (joints 1–6, one row per joint per sample), is
for the diagnosis with the arm's URDF (``--urdf tx40.urdf``, FIGAROH's
``models/staubli_tx40_description/urdf/tx40_mdh_modified.urdf``, copied unchanged): joint
angles q = R⁻¹·(motor angles) with FIGAROH's reduction matrix R (N = 32, 32, 45, −48, 45, 32;
axis 6 is driven through axis 5's motor: R[5, 4] = N6), then shifted into the URDF's
convention (q2 − π/2, q3 + π/2, as FIGAROH calibrates); joint torques τ = T·(curr_data) with
T[4, 5] = N6 (the wrist coupling); filtering, derivative and decimation as for axis 1, so the
arm file's joint 1 equals ``tx40_axis1.csv``.

Run from a checkout: python tests/data/convert_tx40.py [MIRROR_GIT_DIR]
(default /work/.mirror/thanhndv212+figaroh-plus/repo, a bare clone of figaroh-plus).
"""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy import signal

COMMIT = "c3b5172849b744984b7181fd9d517c83fb4242e1"
SOURCE = "examples/staubli_TX40/data"
MIRROR = "/work/.mirror/thanhndv212+figaroh-plus/repo"
OUT = Path(__file__).parent / "staubli_tx40" / "tx40_axis1.csv"
ARM_OUT = OUT.with_name("tx40_arm.csv")
URDF = "models/staubli_tx40_description/urdf/tx40_mdh_modified.urdf"
URDF_OUT = OUT.with_name("tx40.urdf")
GEAR = np.array([32.0, 32.0, 45.0, -48.0, 45.0, 32.0])  # N per axis (T40X_config.yaml)
URDF_SHIFT = np.array([0.0, -np.pi / 2, np.pi / 2, 0.0, 0.0, 0.0])  # FIGAROH's calibration
FS = 5000.0  # Hz, the example's ts = 0.0002 s
DECIMATE = 10  # 5 kHz → 500 Hz
CUTOFF = 100.0  # Hz, FIGAROH's Butterworth cut-off for this data


def show(git_dir: str, path: str) -> str:
    """One file of the pinned commit."""
    return subprocess.run(
        ["git", f"--git-dir={git_dir}", "show", f"{COMMIT}:{path}"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout


def read_table(git_dir: str, name: str) -> np.ndarray:
    """One CSV of the pinned commit's data directory, header skipped."""
    return np.loadtxt(io.StringIO(show(git_dir, f"{SOURCE}/{name}")), delimiter=",", skiprows=1)


def axes(git_dir: str = MIRROR) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, q, qd, tau) of every axis at 500 Hz, q in the URDF's convention (axis 1's is motor
    angle / 32, as FIGAROH has it: its rows of R and T are diagonal)."""
    curr = read_table(git_dir, "curr_data.csv")
    motor = read_table(git_dir, "pos_read_data.csv")
    reduction = np.diag(GEAR)
    reduction[5, 4] = GEAR[5]
    transmission = np.diag(GEAR)
    transmission[4, 5] = GEAR[5]
    b, a = signal.butter(4, CUTOFF / (FS / 2))
    q = signal.filtfilt(b, a, np.linalg.solve(reduction, motor.T).T, axis=0) + URDF_SHIFT
    qd = np.gradient(q, 1.0 / FS, axis=0)
    tau = signal.decimate(curr @ transmission.T, DECIMATE, axis=0, zero_phase=True)
    q, qd = q[::DECIMATE], qd[::DECIMATE]
    return np.arange(len(q)) * DECIMATE / FS, q, qd, tau


def write(out: Path, t: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> Path:
    """The sample CSV, one row per joint (column) per sample; tau in N·m."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w") as f:
        f.write("t,joint,q,qd,tau\n")
        for k in range(len(t)):
            for j in range(q.shape[1]):
                f.write(f"{t[k]:.4f},{j + 1},{q[k, j]:.7f},{qd[k, j]:.6f},{tau[k, j]:.5f}\n")
    return out


def convert(git_dir: str = MIRROR, out: Path = OUT) -> Path:
    """Axis 1 alone."""
    t, q, qd, tau = axes(git_dir)
    return write(out, t, q[:, :1], qd[:, :1], tau[:, :1])


def convert_arm(git_dir: str = MIRROR, out: Path = ARM_OUT, urdf_out: Path = URDF_OUT) -> Path:
    """Every axis, in the URDF's joint convention, and the URDF beside it."""
    write(out, *axes(git_dir))
    urdf_out.write_text(show(git_dir, URDF))
    return out


if __name__ == "__main__":
    print(convert(*sys.argv[1:2]))
    print(convert_arm(*sys.argv[1:2]))
