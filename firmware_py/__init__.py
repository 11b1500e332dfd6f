"""firmware_py: sensorless hand-guiding of DC-servo robot joints over CAN.

The Python API (``firmware_py.api``, see docs/api.md) is importable from here; it loads on
first use, so ``import firmware_py`` and the commands stay quick to start."""

from __future__ import annotations

import os
from typing import Any

# One BLAS thread unless the user says otherwise. Every matrix here is small (a control cycle's
# vectors, a fit's few dozen columns): threads only spin. Measured: one diagnosis of a 225k-row
# 1 kHz record took 11.8 s of CPU with OpenBLAS's default threads and 3.9 s with one (shared
# 2-vCPU Intel Xeon at load 13). Set before numpy loads; the environment's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
__all__ = ["Daemon", "__version__", "connect", "diagnose", "load_data"]


def __getattr__(name: str) -> Any:
    if name in ("Daemon", "connect", "diagnose", "load_data"):
        from firmware_py import api

        return getattr(api, name)
    raise AttributeError(f"module 'firmware_py' has no attribute {name!r}")
