"""Named values of the DBC's VAL_ tables; a test checks they match the DBC exactly."""

from __future__ import annotations

from enum import IntEnum


class DriveState(IntEnum):
    DISABLED = 0
    ENABLED = 1
    TIMEOUT = 2
    ESTOP = 3
    FAULT = 4


class SetpointMode(IntEnum):
    DISABLE = 0
    CURRENT = 1


class TimeoutAction(IntEnum):
    BRAKE = 0
    DAMP = 1
    COAST = 2


class FaultCode(IntEnum):
    NONE = 0
    OVERCURRENT = 1
    UNDERVOLTAGE = 2
    OVERTEMPERATURE = 3
    ENCODER = 4
    WATCHDOG = 5
    ESTOP = 6
    VELOCITY_LIMIT = 7
    CURRENT_LIMIT_ACTIVE = 8


class EStopAction(IntEnum):
    ASSERT = 1
    CLEAR = 2


class EStopReason(IntEnum):
    UNSPECIFIED = 0
    OPERATOR = 1
    FEEDBACK_LOSS = 2
    VELOCITY_LIMIT = 3
    CURRENT_LIMIT = 4
    DRIVE_FAULT = 5
    COLLISION = 6
    SHUTDOWN = 7
    POSITION_LIMIT = 8
    COMMAND_INVALID = 9  # the model gave a non-finite or out-of-range current
    BUS_FAULT = 10  # interface down, bus-off, error-passive, send buffer full, receive overload
    STARTUP_TIMEOUT = 11  # a configured joint never answered
    FEEDBACK_IMPLAUSIBLE = 12  # a position or velocity jump no joint can make
    ENCODER_STUCK = 13  # the position stays frozen while the current would move the joint


class DriveCommand(IntEnum):
    CLEAR_FAULT = 1
    SET_WATCHDOG_MS = 2
    SET_TIMEOUT_ACTION = 3
    SET_FEEDBACK_HZ = 4
    SET_SYNC_MODE = 5


ESTOP_SOURCE_CONTROLLER = 0
ESTOP_SOURCE_OPERATOR_TOOL = 254

# (message kind, signal) -> enum, for the agreement test and for decoded printing
ENUM_SIGNALS: dict[tuple[str, str], type[IntEnum]] = {
    ("Status", "state"): DriveState,
    ("Status", "timeout_action"): TimeoutAction,
    ("Status", "fault_code"): FaultCode,
    ("Setpoint", "mode"): SetpointMode,
    ("EStop", "action"): EStopAction,
    ("EStop", "reason"): EStopReason,
    ("DriveCommand", "command"): DriveCommand,
}
