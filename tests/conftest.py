"""Fixtures shared by the test modules."""

from __future__ import annotations

import os
import socket

import pytest

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as firmware_py does, before numpy loads (see its docstring)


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
    return "vcan0"
