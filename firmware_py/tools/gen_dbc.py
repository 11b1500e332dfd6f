"""Generate dbc/firmware_py.dbc, the single source of truth for every frame on the bus.

IDs are chosen by function first, so CAN arbitration (lowest ID wins) gives the right
priorities: e-stop > SYNC > current setpoints > encoder > Hall current > bridge voltage >
drive command > status heartbeat. Within a function block the joint's node number is the low bits.

    make dbc                                       # the same, from a checkout
    python -m firmware_py.tools.gen_dbc            # rewrite dbc/firmware_py.dbc
    python -m firmware_py.tools.gen_dbc --check    # exit 1 if the committed file differs
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

MAX_JOINTS = 16
DBC_PATH = Path(__file__).resolve().parents[2] / "dbc" / "firmware_py.dbc"  # a checkout

ESTOP_ID = 0x001
SYNC_ID = 0x010
SETPOINT_ALL_ID = 0x0F0  # CAN FD: every joint's setpoint in one frame
SETPOINT_GROUP_BASE = 0x0F0  # + group k = 1..6: joints 3k-2..3k in one classic frame
GROUP_SIZE = 3
FEEDBACK_BASE = 0x240  # + n: position, velocity and current of joint n in one frame
SETPOINT_ALL_BYTES = 48  # a CAN FD length (8, 12, 16, 20, 24, 32, 48, 64)
SETPOINT_BASE = 0x100
ENCODER_BASE = 0x200
CURRENT_BASE = 0x300
BRIDGE_BASE = 0x380  # + n: the bridge voltage and current, means over a heartbeat period
COMMAND_BASE = 0x600
STATUS_BASE = 0x700

DRIVE_STATES = {0: "disabled", 1: "enabled", 2: "timeout", 3: "estop", 4: "fault"}
MODES = {0: "disable", 1: "current"}
TIMEOUT_ACTIONS = {0: "brake", 1: "damp", 2: "coast"}
FAULT_CODES = {
    0: "none",
    1: "overcurrent",
    2: "undervoltage",
    3: "overtemperature",
    4: "encoder",
    5: "watchdog",
    6: "estop",
    7: "velocity_limit",
    8: "current_limit_active",
}
ESTOP_ACTIONS = {1: "assert", 2: "clear"}
ESTOP_REASONS = {
    0: "unspecified",
    1: "operator",
    2: "feedback_loss",
    3: "velocity_limit",
    4: "current_limit",
    5: "drive_fault",
    6: "collision",
    7: "shutdown",
    8: "position_limit",
    9: "command_invalid",
    10: "bus_fault",
    11: "startup_timeout",
    12: "feedback_implausible",
    13: "encoder_stuck",
}
DRIVE_COMMANDS = {
    1: "clear_fault",
    2: "set_watchdog_ms",
    3: "set_timeout_action",
    4: "set_feedback_hz",
    5: "set_sync_mode",
}


@dataclass(frozen=True)
class Signal:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    comment: str
    choices: dict[int, str] | None = None


@dataclass(frozen=True)
class Message:
    name: str
    frame_id: int
    dlc: int
    sender: str
    cycle_ms: int
    comment: str
    signals: tuple[Signal, ...]
    fd: bool = False  # a CAN FD frame (VFrameFormat StandardCAN_FD)


def _counter(start: int, length: int = 8) -> Signal:
    return Signal(
        "counter",
        start,
        length,
        False,
        1,
        0,
        0,
        2**length - 1,
        "",
        "Alive counter, +1 per frame, wraps.",
    )


def joint_messages(node: int) -> list[Message]:
    j = f"J{node}"
    return [
        Message(
            f"Setpoint_{j}",
            SETPOINT_BASE + node,
            4,
            "Controller",
            1,
            f"Current setpoint for joint {node}. The drive rejects and counts a bad CRC "
            "or a repeated or skipped alive counter. "
            "Only valid setpoints feed the drive's watchdog.",
            (
                Signal(
                    "current",
                    0,
                    16,
                    True,
                    0.001,
                    0,
                    -30,
                    30,
                    "A",
                    "Commanded motor current (q-axis).",
                ),
                Signal("mode", 16, 4, False, 1, 0, 0, 1, "", "0 disables the bridge.", MODES),
                Signal(
                    "counter", 20, 4, False, 1, 0, 0, 15, "", "Alive counter: previous + 1 mod 16."
                ),
                _crc(24, "bytes 0..2"),
            ),
        ),
        Message(
            f"Encoder_{j}",
            ENCODER_BASE + node,
            8,
            f"Joint{node}",
            1,
            f"Link-side position and the drive's velocity estimate for joint {node}. "
            "The controller drops and counts a frame with a bad CRC.",
            (
                Signal("position", 0, 26, True, 2e-7, 0, -6.7, 6.7, "rad", "Link angle."),
                Signal(
                    "velocity", 26, 22, True, 1e-5, 0, -20, 20, "rad/s", "Link velocity estimate."
                ),
                _counter(48),
                _crc(56, "bytes 0..6"),
            ),
        ),
        Message(
            f"Current_{j}",
            CURRENT_BASE + node,
            8,
            f"Joint{node}",
            1,
            f"Hall-sensor current, bus voltage and winding temperature of joint {node}. "
            "The controller drops and counts a frame with a bad CRC.",
            (
                Signal("current", 0, 16, True, 0.001, 0, -30, 30, "A", "Measured Hall current."),
                Signal("bus_voltage", 16, 16, False, 0.01, 0, 0, 100, "V", "DC bus voltage."),
                Signal(
                    "temperature", 32, 16, True, 0.01, 0, -40, 200, "degC", "Winding temperature."
                ),
                _counter(48),
                _crc(56, "bytes 0..6"),
            ),
        ),
        Message(
            f"Bridge_{j}",
            BRIDGE_BASE + node,
            6,
            f"Joint{node}",
            20,
            f"Bridge (terminal) voltage and Hall current of joint {node}, each the mean over the "
            "period since the previous Bridge frame; sent with every periodic Status heartbeat. "
            "V - R*i is the motor's back-EMF Kb*N*w: the motor's speed without the encoder, so "
            "a stuck encoder shows at any speed. The controller drops and counts a frame with a "
            "bad CRC.",
            (
                Signal(
                    "voltage",
                    0,
                    16,
                    True,
                    0.005,
                    0,
                    -160,
                    160,
                    "V",
                    "Mean bridge voltage the drive applied (duty times bus voltage).",
                ),
                Signal("current", 16, 16, True, 0.001, 0, -30, 30, "A", "Mean Hall current."),
                _counter(32),
                _crc(40, "bytes 0..4"),
            ),
        ),
        Message(
            f"DriveCommand_{j}",
            COMMAND_BASE + node,
            4,
            "Controller",
            0,
            f"Configuration and fault clearing for joint {node}. Does not feed the watchdog.",
            (
                Signal("command", 0, 8, False, 1, 0, 1, 5, "", "What to do.", DRIVE_COMMANDS),
                Signal("value", 16, 16, False, 1, 0, 0, 65535, "", "Argument of the command."),
            ),
        ),
        Message(
            f"Status_{j}",
            STATUS_BASE + node,
            8,
            f"Joint{node}",
            20,
            f"Drive state heartbeat of joint {node}, 10-100 Hz. Error counters saturate at 65535.",
            (
                Signal("state", 0, 4, False, 1, 0, 0, 4, "", "Drive state.", DRIVE_STATES),
                Signal(
                    "timeout_action",
                    4,
                    4,
                    False,
                    1,
                    0,
                    0,
                    2,
                    "",
                    "Action on setpoint timeout.",
                    TIMEOUT_ACTIONS,
                ),
                Signal("fault_code", 8, 8, False, 1, 0, 0, 8, "", "Latched fault.", FAULT_CODES),
                Signal(
                    "crc_errors", 16, 16, False, 1, 0, 0, 65535, "", "Setpoints with a bad CRC."
                ),
                Signal(
                    "counter_errors",
                    32,
                    16,
                    False,
                    1,
                    0,
                    0,
                    65535,
                    "",
                    "Setpoints with a repeated or skipped alive counter.",
                ),
                Signal(
                    "frame_errors",
                    48,
                    16,
                    False,
                    1,
                    0,
                    0,
                    65535,
                    "",
                    "Frames with a wrong DLC or an invalid value, "
                    "and setpoints refused while latched.",
                ),
            ),
        ),
    ]


def _crc(start: int, covers: str) -> Signal:
    return Signal(
        "crc",
        start,
        8,
        False,
        1,
        0,
        0,
        255,
        "",
        f"CRC-8/SAE-J1850 over the 2-byte little-endian ID then {covers}.",
    )


def packed_messages(n_joints: int) -> list[Message]:
    """The packed layouts (issue 11): fewer frames per cycle, so 6 joints at 1 kHz fit one
    1 Mbit/s classic bus (group setpoints + one feedback frame per joint) or CAN FD."""
    msgs: list[Message] = []
    for node in range(1, n_joints + 1):
        msgs.append(
            Message(
                f"Feedback_J{node}",
                FEEDBACK_BASE + node,
                7,
                f"Joint{node}",
                1,
                f"Position, velocity and Hall current of joint {node} in one frame (the packed "
                "layouts); bus voltage and temperature are left to the separate frames.",
                (
                    Signal(
                        "position", 0, 19, True, 1.2e-5, 0, -3.1457, 3.1457, "rad", "Link angle."
                    ),
                    Signal(
                        "velocity",
                        19,
                        13,
                        True,
                        0.001,
                        0,
                        -4.095,
                        4.095,
                        "rad/s",
                        "Link velocity estimate.",
                    ),
                    Signal(
                        "current",
                        32,
                        12,
                        True,
                        0.005,
                        0,
                        -10.235,
                        10.235,
                        "A",
                        "Measured Hall current.",
                    ),
                    Signal(
                        "counter",
                        44,
                        4,
                        False,
                        1,
                        0,
                        0,
                        15,
                        "",
                        "Alive counter: previous + 1 mod 16.",
                    ),
                    _crc(48, "bytes 0..5"),
                ),
            )
        )
    for k in range(1, (n_joints + GROUP_SIZE - 1) // GROUP_SIZE + 1):
        first = GROUP_SIZE * (k - 1) + 1
        slots = [n for n in range(first, first + GROUP_SIZE)]
        sigs = [
            Signal(
                f"current_{i + 1}",
                11 * i,
                11,
                True,
                0.01,
                0,
                -10.23,
                10.23,
                "A",
                f"Commanded current of joint {n}.",
            )
            for i, n in enumerate(slots)
        ]
        sigs += [
            Signal(
                f"mode_{i + 1}",
                33 + i,
                1,
                False,
                1,
                0,
                0,
                1,
                "",
                f"Joint {n}: 0 disables the bridge.",
                MODES,
            )
            for i, n in enumerate(slots)
        ]
        sigs.append(
            Signal("counter", 36, 4, False, 1, 0, 0, 15, "", "Alive counter: previous + 1 mod 16.")
        )
        sigs.append(_crc(40, "bytes 0..4"))
        msgs.append(
            Message(
                f"SetpointGroup_G{k}",
                SETPOINT_GROUP_BASE + k,
                6,
                "Controller",
                1,
                f"Current setpoints of joints {slots[0]}..{slots[-1]} in one classic frame (10 mA "
                "steps). Each drive takes its slot; CRC, counter and watchdog as for Setpoint_Jn.",
                tuple(sigs),
            )
        )
    sigs = [
        Signal(
            f"current_{n}",
            16 * (n - 1),
            16,
            True,
            0.001,
            0,
            -30,
            30,
            "A",
            f"Commanded current of joint {n}.",
        )
        for n in range(1, MAX_JOINTS + 1)
    ]
    base = 16 * MAX_JOINTS
    sigs += [
        Signal(
            f"mode_{n}",
            base + n - 1,
            1,
            False,
            1,
            0,
            0,
            1,
            "",
            f"Joint {n}: 0 disables the bridge.",
            MODES,
        )
        for n in range(1, MAX_JOINTS + 1)
    ]
    sigs.append(
        Signal(
            "counter",
            base + MAX_JOINTS,
            4,
            False,
            1,
            0,
            0,
            15,
            "",
            "Alive counter: previous + 1 mod 16.",
        )
    )
    crc_at = base + MAX_JOINTS + 8
    sigs.append(_crc(crc_at, f"bytes 0..{crc_at // 8 - 1}"))
    msgs.append(
        Message(
            "SetpointAll",
            SETPOINT_ALL_ID,
            SETPOINT_ALL_BYTES,
            "Controller",
            1,
            "Every joint's current setpoint in one CAN FD frame (1 mA steps). Each drive takes its "
            "slot; CRC, counter and watchdog as for Setpoint_Jn.",
            tuple(sigs),
            fd=True,
        )
    )
    return msgs


def all_messages(n_joints: int = MAX_JOINTS) -> list[Message]:
    msgs = [
        Message(
            "EStop",
            ESTOP_ID,
            4,
            "Controller",
            0,
            "Emergency stop broadcast, highest priority. Latched by every drive until a clear.",
            (
                Signal("action", 0, 8, False, 1, 0, 1, 2, "", "Assert or clear.", ESTOP_ACTIONS),
                Signal(
                    "reason", 8, 8, False, 1, 0, 0, max(ESTOP_REASONS), "", "Why.", ESTOP_REASONS
                ),
                Signal(
                    "source",
                    16,
                    8,
                    False,
                    1,
                    0,
                    0,
                    255,
                    "",
                    "0 controller, 1-31 joint node, 254 operator tool.",
                ),
                _counter(24),
            ),
        ),
        Message(
            "Sync",
            SYNC_ID,
            1,
            "Controller",
            1,
            "Optional SYNC: drives in sync mode answer with one feedback set.",
            (_counter(0),),
        ),
    ]
    for node in range(1, n_joints + 1):
        msgs.extend(joint_messages(node))
    msgs.extend(packed_messages(n_joints))
    return sorted(msgs, key=lambda m: m.frame_id)


def _fmt(x: float) -> str:
    return repr(int(x)) if float(x).is_integer() else repr(x)


def render(n_joints: int = MAX_JOINTS) -> str:
    msgs = all_messages(n_joints)
    nodes = ["Controller"] + [f"Joint{n}" for n in range(1, n_joints + 1)]
    out = [
        'VERSION "firmware_py 1"',
        "",
        "NS_ :",
        "",
        "BS_:",
        "",
        "BU_: " + " ".join(nodes),
        "",
    ]
    for m in msgs:
        receivers = "Controller" if m.sender != "Controller" else "Vector__XXX"
        if m.sender == "Controller" and "_J" in m.name:
            receivers = "Joint" + m.name.rsplit("_J", 1)[1]
        elif m.sender == "Controller" and m.name.startswith("Setpoint"):
            receivers = "Vector__XXX"  # several joints
        out.append(f"BO_ {m.frame_id} {m.name}: {m.dlc} {m.sender}")
        for s in m.signals:
            sign = "-" if s.signed else "+"
            out.append(
                f" SG_ {s.name} : {s.start}|{s.length}@1{sign} ({_fmt(s.scale)},{_fmt(s.offset)}) "
                f'[{_fmt(s.minimum)}|{_fmt(s.maximum)}] "{s.unit}" {receivers}'
            )
        out.append("")
    out.append(
        'CM_ "ID layout, function first so arbitration gives priority: '
        "0x001 EStop, 0x010 Sync, 0x0F0 SetpointAll (CAN FD), 0x0F0+k SetpointGroup "
        "(joints 3k-2..3k), 0x100+n Setpoint, 0x200+n Encoder, 0x240+n Feedback, 0x300+n Current, "
        "0x380+n Bridge, 0x600+n DriveCommand, 0x700+n Status; n = joint node 1..16. "
        'Generated by make dbc (python -m firmware_py.tools.gen_dbc).";'
    )
    for m in msgs:
        out.append(f'CM_ BO_ {m.frame_id} "{m.comment}";')
        for s in m.signals:
            out.append(f'CM_ SG_ {m.frame_id} {s.name} "{s.comment}";')
    out.append('BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;')
    out.append(
        'BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG",'
        + ",".join(['"reserved"'] * 10)
        + ',"StandardCAN_FD","ExtendedCAN_FD";'
    )
    out.append('BA_DEF_DEF_ "GenMsgCycleTime" 0;')
    out.append('BA_DEF_DEF_ "VFrameFormat" "StandardCAN";')
    for m in msgs:
        out.append(f'BA_ "GenMsgCycleTime" BO_ {m.frame_id} {m.cycle_ms};')
    for m in msgs:
        if m.fd:
            out.append(f'BA_ "VFrameFormat" BO_ {m.frame_id} 14;')
    for m in msgs:
        for s in m.signals:
            if s.choices:
                vals = " ".join(f'{k} "{v}"' for k, v in sorted(s.choices.items()))
                out.append(f"VAL_ {m.frame_id} {s.name} {vals} ;")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--joints", type=int, default=MAX_JOINTS, help="joints to generate (1-31)")
    p.add_argument("--out", type=Path, default=DBC_PATH, metavar="FILE", help="output file")
    p.add_argument("--check", action="store_true", help="compare instead of writing")
    a = p.parse_args(argv)
    if not 1 <= a.joints <= 31:
        p.error("--joints must be 1..31")
    text = render(a.joints)
    if a.check:
        ok = a.out.exists() and a.out.read_text() == text
        print(f"{a.out}: {'up to date' if ok else 'differs from the generator output'}")
        return 0 if ok else 1
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(f"wrote {a.out} ({len(all_messages(a.joints))} messages)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
