"""The command-line conventions every command shares, so they are written once: python-can's
bus options (``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``), ``--json [FILE]`` (no file
means stdout), ``--out DIR`` defaulting to ``runs/<command>-<time>/`` on every command that
writes several files or plots (``--out FILE`` only names one file a command writes: fit's model,
bench's JSON, fw-plot's PNG), ``--plot``/``--no-plot`` a switch, never a path (the PNGs go into
``--out DIR``), ``--joint`` by node or by the config's joint name, and quantities with units
(``30deg``, ``0.5rad/s``, ``20rpm``)."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, NoReturn

from firmware_py.fileio import write_atomic

STDOUT = "-"

# The two default interfaces, and why they differ (every -i help says so):
# firmware-py's commands meet the emulator inside one process (demo, --sim, the Python API) and
# must run with no hardware; the fw-* tools watch frames that other processes send, which python-
# can's virtual bus (one process's alone) can never carry.
DEFAULT_INTERFACE = "virtual"
TOOLS_INTERFACE = "socketcan"
_INTERFACE_WHY = {
    DEFAULT_INTERFACE: "python-can's bus inside this one process, where the emulator and the "
    "daemon meet with no hardware; a robot or a vcan: -i socketcan -c can0. The fw-* tools "
    "default to socketcan",
    TOOLS_INTERFACE: "a tool watches frames that other processes send, and python-can's virtual "
    "bus lives inside one process. firmware-py's own commands default to virtual",
}
_json_stream: list[Any] = []  # where `--json` with no file writes while text goes to stderr

# unit -> factor to SI, per kind of quantity; the first entry of each kind is its SI unit
UNITS: dict[str, dict[str, float]] = {
    "angle": {"rad": 1.0, "deg": math.pi / 180, "°": math.pi / 180, "mrad": 1e-3},
    "angular_velocity": {
        "rad/s": 1.0,
        "deg/s": math.pi / 180,
        "°/s": math.pi / 180,
        "rpm": 2 * math.pi / 60,
        "r/min": 2 * math.pi / 60,
    },
    "angular_acceleration": {"rad/s2": 1.0, "rad/s²": 1.0, "deg/s2": math.pi / 180},
    "current": {"A": 1.0, "mA": 1e-3},
    "current_rate": {"A/s": 1.0},
    "time": {"s": 1.0, "ms": 1e-3, "min": 60.0},
    "frequency": {"Hz": 1.0, "kHz": 1e3},
}
_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S*)\s*$")


class CommandParser(argparse.ArgumentParser):
    """argparse with can-utils manners: a bad argument is one line on stderr (with the hint
    to ask for --help) and exit status 2; the usage block is for --help."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")

    def parse_known_args(  # type: ignore[override]
        self, args: list[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        """As argparse, and a path after the ``--plot`` switch (its old form on demo and
        compare) is told where the PNG goes now, instead of "unrecognized arguments"."""
        ns, extra = super().parse_known_args(args, namespace)
        argv = list(sys.argv[1:] if args is None else args)
        for k, token in enumerate(argv[:-1]):
            if token == "--plot" and argv[k + 1] in extra and argv[k + 1].endswith(".png"):
                self.error(f"--plot takes no path ({argv[k + 1]}): the PNG goes into --out DIR")
        return ns, extra


def parse_quantity(text: str, kind: str, bare: str | None = None) -> float:
    """``text`` in SI units of ``kind``. A bare number is in ``bare`` (default: the SI unit);
    a number with a unit is converted. Raises ValueError naming the units it knows."""
    units = UNITS[kind]
    m = _NUMBER.match(text)
    if not m:
        raise ValueError(f"{text!r}: expected a number with an optional unit ({', '.join(units)})")
    value, unit = float(m.group(1)), m.group(2) or bare or next(iter(units))
    if unit not in units:
        raise ValueError(f"{text!r}: unknown unit {unit!r} (use {', '.join(units)})")
    return value * units[unit]


def quantity(kind: str, bare: str | None = None, to: str | None = None) -> Callable[[str], float]:
    """An argparse ``type=`` accepting any unit of ``kind``. It gives SI values, or values in
    ``to``; ``bare`` (default: ``to``, else SI) is the unit of a plain number, so an old flag
    documented in degrees keeps its meaning while ``0.5rad`` works too."""
    bare = bare or to

    def convert(text: str) -> float:
        try:
            si = parse_quantity(text, kind, bare)
            return si / UNITS[kind][to] if to else si
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    convert.__name__ = kind  # argparse names the type in its error message
    return convert


def interface_help(default: str | None, what: str = "") -> str:
    """The -i help of every command: its default and why it is that one (virtual for
    firmware-py, socketcan for the fw-* tools)."""
    suffix = f" {what}" if what else ""
    if default is None:
        return f"python-can interface{suffix} (no default: -i socketcan -c can0, or --sim)"
    why = _INTERFACE_WHY.get(default)
    return f"python-can interface{suffix} (default {default}" + (f": {why})" if why else ")")


def add_bus_arguments(
    p: argparse.ArgumentParser | Any,
    interface: str | None = None,
    channel: str | None = None,
    what: str = "",
) -> None:
    """python-can's spellings: -i/--interface, -c/--channel, -b/--bitrate."""
    suffix = f" {what}" if what else ""
    p.add_argument("-i", "--interface", default=interface, help=interface_help(interface, what))
    p.add_argument(
        "-c", "--channel", default=channel, help=f"bus channel{suffix} ({channel or 'see below'})"
    )
    p.add_argument("-b", "--bitrate", type=int, default=None, help="bus bitrate [bit/s]")


def add_daemon_arguments(p: argparse.ArgumentParser | Any) -> None:
    """Where a command finds the running daemon (mode, payload): its bus and control socket."""
    p.add_argument(
        "-i",
        "--interface",
        default=DEFAULT_INTERFACE,
        help=interface_help(DEFAULT_INTERFACE, "of the daemon"),
    )
    p.add_argument("-c", "--channel", default="firmware_py", help="the daemon's channel")
    p.add_argument("--socket", type=Path, default=None, help="the daemon's control socket")


def add_json_argument(p: argparse.ArgumentParser | Any, what: str) -> None:
    """--json [FILE]: one JSON document, to FILE or (no FILE, or -) to stdout."""
    p.add_argument(
        "--json",
        nargs="?",
        const=STDOUT,
        default=None,
        metavar="FILE",
        help=f"{what} as one JSON document, to FILE or stdout",
    )


def write_json(dest: str | Path, doc: Any, indent: int | None = 2) -> str | None:
    """Write ``doc`` to ``dest`` (``-``: stdout). Returns the file written, or None for stdout.
    ``indent=None`` keeps a document on one line (the fw-* tools print JSON Lines)."""
    text = json.dumps(doc, indent=indent, default=float) + "\n"
    if str(dest) == STDOUT:
        stream = _json_stream[-1] if _json_stream else sys.stdout
        stream.write(text)
        stream.flush()
        return None
    write_atomic(dest, text)  # temporary file, fsync, rename: the old file or the whole new one
    return str(dest)


@contextlib.contextmanager
def json_on_stdout() -> Iterator[None]:
    """While a command runs with ``--json`` and no file: stdout carries the JSON document alone
    (for ``jq`` and scripts) and every other line the command prints goes to stderr."""
    _json_stream.append(sys.stdout)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        _json_stream.pop()


def add_out_argument(p: argparse.ArgumentParser | Any, command: str, what: str) -> None:
    """--out DIR: where the files of one run go, ``runs/<command>-<time>/`` unless given."""
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"directory for {what} (default runs/{command}-<time>/)",
    )


def add_plot_argument(p: argparse.ArgumentParser | Any, what: str, default: bool) -> None:
    """--plot/--no-plot: a switch on every command, never a path; the PNGs go into --out DIR.
    On by default where the plot is what the command is for (demo, compare)."""
    p.add_argument(
        "--plot",
        action=argparse.BooleanOptionalAction,
        default=default,
        help=f"write {what} as PNG into --out DIR (default {'on' if default else 'off'})",
    )


def out_dir(args: argparse.Namespace, command: str) -> Path:
    """The run's --out DIR, created (the default one on first use)."""
    if args.out is None:
        args.out = default_out_dir(command)
    args.out.mkdir(parents=True, exist_ok=True)
    return args.out


def default_out_dir(command: str, now: float | None = None) -> Path:
    """``runs/<command>-<YYYYmmdd-HHMMSS>/``: several files per run, none in the current
    directory, and a second run never overwrites the first."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    return Path("runs") / f"{command}-{stamp}"


def resolve_joint(value: str | int | None, joints: Mapping[int, str], where: str) -> int:
    """The node of ``--joint``: a node number, a joint's name from the config, or nothing when
    there is exactly one joint. ``joints`` maps node -> name (name may be empty)."""
    if value is None or value == "":
        if len(joints) == 1:
            return next(iter(joints))
        listed = ", ".join(f"{n} ({name})" if name else str(n) for n, name in joints.items())
        raise ValueError(f"{where} has {len(joints)} joints; choose one with --joint ({listed})")
    text = str(value).strip()
    if text.isdigit():
        node = int(text)
        if joints and node not in joints:
            raise ValueError(f"--joint {node}: {where} has joints {sorted(joints)}")
        return node
    for node, name in joints.items():
        if name and name == text:
            return node
    names = [name for name in joints.values() if name]
    raise ValueError(
        f"--joint {text!r}: no joint of that name in {where}"
        + (f" (names: {', '.join(names)})" if names else " (its joints have no names)")
    )


def progress_enabled(quiet: bool, stream: Any = None) -> bool:
    """Progress bars only on a terminal: redirected to a log they are kilobytes of noise."""
    stream = sys.stderr if stream is None else stream
    return not quiet and bool(getattr(stream, "isatty", lambda: False)())
