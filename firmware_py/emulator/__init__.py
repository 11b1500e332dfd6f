"""Virtual DC-servo joints answering on a CAN bus: physics, drive firmware and scenarios.

The emulator stands in for the hardware, so it shares only ``firmware_py.protocol`` with the
rest of the project; every effect is simulated physically here, never borrowed from the model.
"""

from firmware_py.emulator.drive import DriveFirmware
from firmware_py.emulator.hand import HandScript, Push, SpringDrag
from firmware_py.emulator.harness import Rig
from firmware_py.emulator.node import EmulatedJoint, EmulatorNode
from firmware_py.emulator.physics import JointPhysics
from firmware_py.emulator.scenario import (
    EFFECT_DEFAULTS,
    DriveConfig,
    JointParams,
    Scenario,
    load_scenario,
    scenario_from_dict,
    scenario_names,
)

__all__ = [
    "EFFECT_DEFAULTS",
    "DriveConfig",
    "DriveFirmware",
    "EmulatedJoint",
    "EmulatorNode",
    "HandScript",
    "JointParams",
    "JointPhysics",
    "Push",
    "Rig",
    "Scenario",
    "SpringDrag",
    "load_scenario",
    "scenario_from_dict",
    "scenario_names",
]
