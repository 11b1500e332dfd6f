"""Co-simulation of the emulator and the daemon (lock-step and threaded real time), and the
scenario truth as a compensation model."""

from firmware_py.sim.lockstep import (
    TRACE_FIELDS,
    JointTrace,
    LockStep,
    SimResult,
    run_lockstep,
    run_threaded,
)
from firmware_py.sim.truth import REPRESENTABLE, truth_model, unrepresented

__all__ = [
    "REPRESENTABLE",
    "TRACE_FIELDS",
    "JointTrace",
    "LockStep",
    "SimResult",
    "run_lockstep",
    "run_threaded",
    "truth_model",
    "unrepresented",
]
