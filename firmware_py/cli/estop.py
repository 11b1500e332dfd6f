"""Assert or clear an e-stop from another process: the operator's tool.

Who may clear what (ISO 13850 / IEC 60204-1: resetting a stop never restarts by itself; only
the operator's deliberate reset does):

- The daemon's latch opens only by `firmware-py estop --clear` through the daemon's control
  socket (private to the user who runs it). The daemon then broadcasts the clear to the
  drives and waits for fresh feedback before any current flows. A clear frame on the bus never
  releases a daemon, whatever source it claims.
- A drive's latch opens by an EStop clear frame; with no daemon on the bus this tool sends it.

`estop` (assert) sends the EStop frame (ID 0x001, source 254) on the bus first, the fastest
way to every drive, and also tells the daemon through its socket. On the `virtual` interface
the bus is private to each process: with no daemon socket there, nobody would hear the e-stop,
so the tool refuses.

Exit status: 0 done, 1 the bus or the daemon failed, 2 bad arguments or nobody to tell.

Examples:
  firmware-py estop --interface socketcan --channel can0
  firmware-py estop --clear --interface socketcan --channel can0
  firmware-py estop --reason collision --channel vcan0 --interface socketcan
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import can

from firmware_py.cli.conventions import (
    DEFAULT_INTERFACE,
    bus_default,
    channel_help,
    interface_help,
)
from firmware_py.protocol import Codec, EStopAction, EStopReason, FrameKind, default_codec
from firmware_py.protocol.control_socket import SocketDirError, find_daemon, request
from firmware_py.protocol.enums import ESTOP_SOURCE_OPERATOR_TOOL


def estop_message(
    clear: bool = False,
    reason: EStopReason = EStopReason.OPERATOR,
    source: int = ESTOP_SOURCE_OPERATOR_TOOL,
    codec: Codec | None = None,
) -> can.Message:
    """The EStop frame; the counter is taken from the clock so repeated sends differ."""
    codec = codec or default_codec()
    return codec.message(
        FrameKind.ESTOP,
        action=EStopAction.CLEAR if clear else EStopAction.ASSERT,
        reason=reason,
        source=source,
        counter=int(time.time() * 1000) & codec.counter_mask(FrameKind.ESTOP),
    )


def _open(interface: str, channel: str) -> can.BusABC:
    """Like control.bus.open_bus, without importing the daemon (numpy, the model): an e-stop
    tool must start fast, also on a slow machine."""
    if interface == "udp_multicast" and not os.environ.get("WITH_NETNS"):
        raise OSError(
            "udp_multicast is refused outside an isolated network namespace: its frames would "
            "reach the local network (run it under `unshare -n` or `ip netns exec`, with "
            "WITH_NETNS=1 set)"
        )
    kw = {"receive_own_messages": False} if interface == "virtual" else {}
    return can.Bus(interface=interface, channel=channel, **kw)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--clear", action="store_true", help="the operator's reset of the e-stop")
    p.add_argument(
        "--reason",
        default="operator",
        choices=[r.name.lower() for r in EStopReason],
        help="reason carried in the frame (default: operator)",
    )
    p.add_argument(
        "-i",
        "--interface",
        default=bus_default("interface", DEFAULT_INTERFACE),
        help=interface_help(DEFAULT_INTERFACE),
    )
    p.add_argument(
        "-c",
        "--channel",
        default=bus_default("channel", "firmware_py"),
        help=channel_help("firmware_py"),
    )
    p.add_argument("--repeat", type=int, default=1, help="send this many times, 10 ms apart")


def _send(args: argparse.Namespace, clear: bool) -> str | None:
    """Send the frame on the bus; the error text, or None."""
    try:
        bus = _open(args.interface, args.channel)
    except (OSError, can.CanError, ValueError) as e:
        return str(e)
    try:
        msg = estop_message(clear, EStopReason[args.reason.upper()])
        for i in range(max(1, args.repeat)):
            if i:
                time.sleep(0.01)
            bus.send(msg)
    except can.CanError as e:
        return f"send failed: {e}"
    finally:
        bus.shutdown()
    return None


def run(args: argparse.Namespace) -> int:
    where = f"{args.interface}:{args.channel}"
    try:
        daemon = find_daemon(args.interface, args.channel)
    except SocketDirError as e:
        print(f"firmware-py estop: {e}", file=sys.stderr)
        return 2
    heard = args.interface != "virtual"  # a virtual bus is this process's alone
    if args.clear:
        if daemon is not None:  # the daemon clears its latch and broadcasts the clear
            try:
                reply = request(daemon, "clear")
            except (OSError, TimeoutError) as e:
                print(
                    f"firmware-py estop: the daemon at {daemon} did not answer: {e}",
                    file=sys.stderr,
                )
                return 1
            print(f"e-stop cleared by the daemon on {where}: {reply}")
            return 0 if reply.startswith("ok") else 1
        if not heard:
            print(
                f"firmware-py estop: no daemon on {where} and the virtual bus is private to "
                "this process: nobody would hear the clear",
                file=sys.stderr,
            )
            return 2
        err = _send(args, clear=True)
        if err:
            print(f"firmware-py estop: {err}", file=sys.stderr)
            return 1
        print(f"e-stop clear sent on {where} (no daemon runs there: the drives' latches)")
        return 0
    if daemon is None and not heard:
        print(
            f"firmware-py estop: no daemon on {where} and the virtual bus is private to this "
            "process: nobody would hear the e-stop",
            file=sys.stderr,
        )
        return 2
    err = _send(args, clear=False) if heard else None
    told = ""
    if daemon is not None:
        try:
            told = request(daemon, "estop")
        except (OSError, TimeoutError) as e:
            told = f"error: {e}"
    if err and not told.startswith("ok"):
        print(f"firmware-py estop: {err}" + (f"; daemon: {told}" if told else ""), file=sys.stderr)
        return 1
    print(
        f"e-stop asserted ({args.reason}) on {where}"
        + (f"; daemon: {told}" if told else "")
        + (f"; bus frame failed: {err}" if err else "")
    )
    return 0 if told.startswith("ok") or not daemon else 1
