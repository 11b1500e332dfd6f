"""Fixtures shared by the test modules, and the order the tests are handed to xdist workers."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

import firmware_py  # noqa: E402, F401  (one BLAS thread, set before numpy loads: see its __init__)

# python-can's own configuration names every command's default bus (CAN_INTERFACE, ...): a
# developer's setting must not send the tests' commands (or their subprocesses) to that bus.
for _name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
    os.environ.pop(_name, None)

# Inside the vcan guest, /tmp is the host's (hostfs), so /tmp/firmware-py-<uid>, the daemons'
# control sockets, is shared by every guest running at once: a daemon in one guest replaced
# another guest's socket and a test found it still there. /run is the guest's own tmpfs.
if os.environ.get("WITH_VCAN_GUEST") and os.path.ismount("/run"):
    os.makedirs("/run/firmware-py-tests/firmware-py", mode=0o700, exist_ok=True)
    os.environ["XDG_RUNTIME_DIR"] = "/run/firmware-py-tests"

# The longest single tests, longest first (measured with --durations on the shared 2-vCPU
# machine: the arm's three took 590-900 s each at load 13, a tenth of the suite's test time),
# started first so that no worker is left running one of them alone at the end: longest-first
# is the classic remedy for a long tail. Each worker holds one test queued behind the one it
# runs, so the first four pair up as 1+3 and 2+4. A stale name only loses the ordering.
LONGEST = (
    "test_arm_control.py::test_no_false_alarms_over_ten_minutes_of_hand_guiding",
    "test_arm_control.py::test_compliant_gears_no_false_alarms_over_ten_minutes_of_hand_guiding",
    "test_arm_control.py::test_demo_arm_json_has_the_acceptance_keys_and_meets_them",
    "test_arm_control.py::test_fig14_session_compensation_takes_the_weight_off_the_hand",
    "test_arm_control.py::test_hold_drift_after_release_from_five_random_poses",
    "test_packaging.py::test_wheel_in_a_fresh_venv_runs_the_first_commands",
    "test_readme.py::test_diagnose_session_as_printed",
    "test_diag_end_to_end.py::test_teo_shoulder_hidden_stribeck_end_to_end",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under xdist (``-n 2``): the LONGEST tests first, then every ``slow`` one, then the rest,
    each in collection order (``--dist loadgroup --no-loadscope-reorder`` in pyproject hands
    them out in this order). A single process keeps the files' order, so a module fixture
    shared by its slow and fast tests is still built once."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return

    def rank(item: pytest.Item) -> tuple[int, int]:
        name = item.nodeid.split("/")[-1].split("[")[0]
        if name in LONGEST:
            return 0, LONGEST.index(name)
        return (1 if item.get_closest_marker("slow") else 2), 0

    items[:] = [it for _, it in sorted(enumerate(items), key=lambda p: (rank(p[1]), p[0]))]


@pytest.fixture
def vcan0() -> str:
    """The SocketCAN channel vcan0, or a skip that says why there is none: the kernels here have
    no CAN, so these tests run inside ../shared/tools/with-vcan (``.ci/vcan-tests``)."""
    if not hasattr(socket, "AF_CAN"):
        pytest.skip("no AF_CAN in this Python")
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind(("vcan0",))
    except OSError as e:
        pytest.skip(f"no SocketCAN vcan0 here ({e}); run through ../shared/tools/with-vcan")
    flags = Path("/sys/class/net/vcan0/flags")
    if flags.exists() and not int(flags.read_text(), 16) & 0x1:  # IFF_UP
        pytest.fail("vcan0 is down: an earlier test set it down and did not bring it back up")
    return "vcan0"
