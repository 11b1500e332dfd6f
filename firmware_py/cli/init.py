"""Write a commented robot.toml and model.toml to start from on a real robot.

robot.toml is the daemon's configuration (bus, loop rate, limits, joints); model.toml is a
model file with the usual terms at zero, for `firmware-py identify` or `firmware-py fit` to
fill in. Every key is explained in the files and in docs/config.md and docs/model-file.md.
The loop rate is the fastest of 1000, 500, 250, 200 and 100 Hz that keeps the bus under 70%
worst case at the bitrate, so `firmware-py run` starts without a load warning.

Examples:
  firmware-py init                                   # one joint on socketcan can0 at 1 Mbit/s
  firmware-py init robot/ --joints 6 -c can1         # six joints on nodes 1..6, in robot/
  firmware-py init --nodes 2,3 --names elbow,wrist -b 500000
  firmware-py identify oscillate --config robot.toml -i socketcan -c can0 --model-out model.toml
  firmware-py run --config robot.toml                # the daemon with the identified model
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware_py.cli.conventions import TOOLS_INTERFACE, bus_default
from firmware_py.protocol import plan_load
from firmware_py.protocol.busload import WARN_LOAD

RATES = (1000.0, 500.0, 250.0, 200.0, 100.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", nargs="?", type=Path, default=Path("."), help="where to write (.)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--joints", type=int, default=1, help="joints on nodes 1..N (1)")
    g.add_argument("--nodes", help="explicit node numbers, e.g. 2,3,5")
    p.add_argument("--names", help="joint names in node order, e.g. shoulder,elbow")
    p.add_argument(
        "-i",
        "--interface",
        default=bus_default("interface", TOOLS_INTERFACE),
        help="python-can interface written into robot.toml (CAN_INTERFACE or ~/.canrc, "
        "python-can's; else socketcan: init writes a real robot's config; firmware-py's "
        "commands default to virtual without one)",
    )
    p.add_argument(
        "-c",
        "--channel",
        default=bus_default("channel", "can0"),
        help="bus channel (CAN_CHANNEL or ~/.canrc, python-can's; else can0)",
    )
    p.add_argument(
        "-b",
        "--bitrate",
        type=int,
        default=bus_default("bitrate", 1_000_000),
        help="bit/s (CAN_BITRATE or ~/.canrc, python-can's; else 1000000)",
    )
    p.add_argument("--force", action="store_true", help="overwrite existing files")


def _nodes(args: argparse.Namespace) -> list[int]:
    if args.nodes:
        try:
            nodes = [int(n) for n in args.nodes.split(",")]
        except ValueError:
            raise ValueError(f"--nodes {args.nodes!r}: expected numbers like 1,2,5") from None
    else:
        nodes = list(range(1, args.joints + 1))
    if not nodes or any(not 1 <= n <= 16 for n in nodes) or len(set(nodes)) != len(nodes):
        raise ValueError(f"nodes {nodes}: need distinct nodes in 1..16 (the DBC's)")
    return nodes


def pick_rate(nodes: list[int], bitrate: int) -> float:
    """The fastest standard loop rate whose worst-case load stays under the warning level."""
    from firmware_py.control import make_config

    for rate in RATES:
        cfg = make_config(tuple(nodes), rate_hz=rate, bitrate=bitrate)
        if plan_load(cfg.frame_rates(), bitrate).load <= WARN_LOAD:
            return rate
    raise ValueError(
        f"{len(nodes)} joints do not fit {bitrate} bit/s even at {RATES[-1]:g} Hz: "
        "split them over buses (fw-busload plan) or raise the bitrate"
    )


def robot_toml(
    nodes: list[int], names: list[str], interface: str, channel: str, bitrate: int, rate: float
) -> str:
    joints = "\n".join(
        f"[[joints]]\nnode = {n}                  # the drive's node: IDs 0x100+n, 0x200+n, ...\n"
        f'name = "{name}"' + ("       # --joint takes this name" if i == 0 else "") + "\n"
        for i, (n, name) in enumerate(zip(nodes, names, strict=True))
    )
    return f"""\
# firmware_py robot configuration, read by `firmware-py run --config robot.toml` (and by
# identify --config). Units: rad, rad/s, A, A/s, Hz, s. Every key is in docs/config.md;
# a command-line option overrides the key of the same name.

interface = "{interface}"      # python-can interface: socketcan, pcan, kvaser, virtual, ...
channel = "{channel}"             # python-can channel of that interface
bitrate = {bitrate}            # bit/s; the start-up load check refuses a configuration over 100%
rate_hz = {rate:g}             # control loop rate: one setpoint per joint per cycle
feedback_hz = {rate:g}         # encoder + current frames per joint per second (drive setting)
status_hz = 50.0          # drive Status heartbeat per joint per second (drive setting)
stale_cycles = 3          # feedback older than this many cycles: fault and e-stop
mode = "gravity"          # start mode: off | gravity | lfzg | zfzg (`firmware-py mode` switches)
xi = 0.5                  # share of friction compensated in lfzg, 0 < xi < 1
model = "model.toml"      # the model file, relative to this file (`firmware-py fit` writes it)
ramp_down_s = 0.2         # on SIGTERM the current ramps to zero over this, then drives disable

[friction_shaping]        # how friction compensation fades near rest (anti-chatter)
tanh_width_rad_s = 0.01   # friction weight tanh(|qd| / width); 0 turns the fade off
deadband_rad_s = 0.0      # speeds below this count as rest (no friction compensation)
velocity_tau_s = 0.0      # low-pass time constant of qd for the friction terms; 0 = off

[limits]                  # every joint's limits; a joint's own [joints.limits] overrides them
q_min = -3.1416           # rad: below it the e-stop trips (position_limit); SET THIS
q_max = 3.1416            # rad: above it the e-stop trips; SET THIS to the joint's range
velocity = 2.0            # rad/s: |qd| above it is a runaway (zfzg): e-stop
current = 5.0             # A: setpoints are clamped to +-current (the drive's limit or less)
slew_A_per_s = 200.0      # A/s: the most a setpoint may change per second

{joints}"""


def model_toml(nodes: list[int]) -> str:
    blocks = []
    for n in nodes:
        blocks.append(f"""\
[[joints.{n}.terms]]
effect = "gravity"        # a·cos q + b·sin q [A]: Ic·cos(q − q0) of seed 000
[joints.{n}.terms.coefs]
cos_A = 0.0
sin_A = 0.0

[[joints.{n}.terms]]
effect = "coulomb"        # Coulomb friction c·sign(qd) [A]
directional = true        # c+ and c− fitted apart (pos_A for qd > 0, neg_A for qd < 0)
[joints.{n}.terms.coefs]
pos_A = 0.0
neg_A = 0.0

[[joints.{n}.terms]]
effect = "viscous"        # viscous friction p1·qd/v_scale [A]
powers = [1]
v_scale = 1.0             # rad/s
[joints.{n}.terms.coefs]
p1_A = 0.0
""")
    return """\
# firmware_py compensation model: what the daemon commands per joint, as a sum of terms that
# are linear in their coefficients. Currents in A, angles in rad, velocities in rad/s,
# temperatures in degC; the unit is in each coefficient's name. Every effect, its options and
# its coefficients are in docs/model-file.md.
#
# These terms start at zero: fill them in with the identification experiments or a fit, e.g.
#   firmware-py identify oscillate --config robot.toml --model-out model.toml
#   firmware-py fit runs/excite.csv --model model.toml --out model.toml
# Each of those appends a version to [[history]] (`firmware-py model show` lists them).
format = "firmware_py.model"
format_version = 1
comment = "written by firmware-py init: every coefficient is zero until identified or fitted"
version = 0

""" + "\n".join(blocks)


def run(args: argparse.Namespace) -> int:
    try:
        nodes = _nodes(args)
        names = args.names.split(",") if args.names else [f"joint{n}" for n in nodes]
        if len(names) != len(nodes) or any(not n.strip() for n in names):
            raise ValueError(f"--names: give {len(nodes)} names, one per node {nodes}")
        if args.bitrate <= 0:
            raise ValueError("--bitrate must be positive")
        rate = pick_rate(nodes, args.bitrate)
    except ValueError as e:
        print(f"firmware-py init: {e}", file=sys.stderr)
        return 2
    out = {
        args.dir / "robot.toml": robot_toml(
            nodes, names, args.interface, args.channel, args.bitrate, rate
        ),
        args.dir / "model.toml": model_toml(nodes),
    }
    existing = [str(p) for p in out if p.exists()]
    if existing and not args.force:
        print(
            f"firmware-py init: {' and '.join(existing)} already there; --force overwrites",
            file=sys.stderr,
        )
        return 1
    args.dir.mkdir(parents=True, exist_ok=True)
    for path, text in out.items():
        path.write_text(text)
        print(f"wrote {path}")
    print(
        f"{len(nodes)} joint(s) {nodes} on {args.interface}:{args.channel} at {args.bitrate} bit/s,"
        f" loop {rate:g} Hz. Set [limits] q_min/q_max to the joints' ranges, then identify:\n"
        f"  firmware-py identify oscillate --config {args.dir / 'robot.toml'} "
        f"--model-out {args.dir / 'model.toml'}"
    )
    return 0
