"""Tell a running arm daemon its payload: mass [kg] and centre of mass [m] in the tool frame.

The daemon's g(q) includes it from the next cycle on, and its collision monitor starts afresh,
so an announced payload is not a collision (an unannounced one is flagged as one). The daemon
listens on the control socket named after its bus (as for `firmware-py mode`).

Examples:
  firmware-py payload 1.937 --com 0 0 0.03 --interface socketcan --channel can0
  firmware-py payload 0                        # the gripper is empty again
  firmware-py payload 5 --com 0.02 0 0.08 --socket /run/user/1000/firmware-py/virtual-arm.sock
"""

from __future__ import annotations

import argparse
import math
import sys

from firmware_py.cli.conventions import add_daemon_arguments
from firmware_py.control.ctlsock import request, socket_path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mass_kg", type=float, help="payload mass [kg], 0 for none")
    p.add_argument("--com", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"))
    add_daemon_arguments(p)


def run(args: argparse.Namespace) -> int:
    vals = [args.mass_kg, *args.com]
    if not all(math.isfinite(v) for v in vals) or args.mass_kg < 0:
        print("firmware-py payload: mass must be >= 0 and every number finite", file=sys.stderr)
        return 2
    path = args.socket or socket_path(args.interface, args.channel)
    line = "payload " + " ".join(f"{v:.17g}" for v in vals)
    try:
        reply = request(path, line)
    except (OSError, TimeoutError) as e:
        print(f"firmware-py payload: no daemon at {path}: {e}", file=sys.stderr)
        return 1
    print(reply)
    return 0 if reply.startswith("ok") else 1
