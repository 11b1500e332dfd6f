"""Virtual DC-servo joints answering on a CAN bus: physics, drive firmware and scenarios.

The emulator stands in for the hardware, so it shares only ``firmware_py.protocol`` with the
rest of the project; every effect is simulated physically here, never borrowed from the model.

    sc = load_scenario("teo_shoulder").with_effects(stribeck={"fs_Nm": 8.0})
    node = EmulatorNode(bus, sc, nodes=[1, 2, 3], seed=0)
    node.step(0.001)                  # lock-step: drain, 10 kHz sub-steps, send what fell due
    node.joints[0].q, node.joints[0].drive.state, node.joints[0].events

Conventions: q is the link angle [rad], positive lifts; the link hangs at ``zero_angle_rad``.
Every effect parameter is a link-side torque in N·m (per rad/s for slopes) unless its name says
otherwise (cogging amplitudes are at the motor). Effects: gravity, coulomb, viscous, stribeck,
load_friction, gear_ripple, lifting_friction, gear_compliance, cogging, temperature,
high_speed, nonlinear_viscous, lubricant_film, friction_curve, presliding (see
``EFFECT_DEFAULTS``). ``Scenario.truth()`` gives the true parameters; ``Rig`` is a lock-step
test bench with a raw setpoint sender.
The drive's state machine and its contract with the daemon are in ``drive``. A whole arm
(``load_arm("jitri5")``: a URDF's coupled dynamics under one drive per joint, an obstacle, a
payload change) runs on the same ``EmulatorNode``; see ``arm``.
"""

from firmware_py.emulator.arm import (
    ArmPhysics,
    ArmScenario,
    Obstacle,
    PayloadChange,
    arm_names,
    load_arm,
)
from firmware_py.emulator.drive import DriveFirmware
from firmware_py.emulator.hand import HandScript, Push, SpringDrag
from firmware_py.emulator.harness import Rig
from firmware_py.emulator.joint import EmulatedJoint
from firmware_py.emulator.node import EmulatorNode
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
    "ArmPhysics",
    "ArmScenario",
    "Obstacle",
    "PayloadChange",
    "arm_names",
    "load_arm",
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
