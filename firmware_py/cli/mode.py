"""Switch a running daemon's mode: off, gravity, lfzg (with --xi in (0, 1)) or zfzg.

The daemon (``firmware-py run``) listens on a UNIX datagram socket named after its bus, under
$XDG_RUNTIME_DIR/firmware-py/ or /tmp/firmware-py-<uid>/, e.g. socketcan-can0.sock. Give the
same --interface and --channel as the daemon, or --socket PATH. ``status`` prints its report.

Examples:
  firmware-py mode zfzg --interface socketcan --channel can0
  firmware-py mode lfzg --xi 0.5 --interface socketcan --channel can0
  firmware-py mode status --interface socketcan --channel can0
"""

from __future__ import annotations

import argparse
import sys

from firmware_py.cli.conventions import add_daemon_arguments
from firmware_py.protocol.control_socket import SocketDirError, request, socket_path

MODES = ("off", "gravity", "lfzg", "zfzg")  # model.Mode, without importing the model (numpy)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mode", choices=[*MODES, "status", "estop"])
    p.add_argument("--xi", type=float, default=None, help="friction share for lfzg, 0 < xi < 1")
    add_daemon_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.mode == "lfzg" and args.xi is None:
        print("firmware-py mode: lfzg needs --xi (0 < xi < 1)", file=sys.stderr)
        return 2
    if args.xi is not None and not 0.0 < args.xi < 1.0:  # NaN fails this too
        print(f"firmware-py mode: --xi {args.xi} outside 0 < xi < 1", file=sys.stderr)
        return 2
    try:
        path = args.socket or socket_path(args.interface, args.channel, create=False)
    except (SocketDirError, FileNotFoundError) as e:
        print(f"firmware-py mode: no daemon reachable: {e}", file=sys.stderr)
        return 1
    if args.mode in ("status", "estop"):
        line = args.mode
    else:
        line = f"mode {args.mode}" + ("" if args.xi is None else f" {args.xi}")
    try:
        reply = request(path, line)
    except (OSError, TimeoutError) as e:
        print(f"firmware-py mode: no daemon at {path}: {e}", file=sys.stderr)
        return 1
    print(reply)
    return 0 if reply.startswith("ok") else 1
