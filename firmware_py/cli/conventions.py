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
import os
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
        """As argparse, and a path after the ``--plot`` switch: its old form on demo and
        compare still writes that file, with a deprecation line (``plot_file``); elsewhere it is
        told where the PNG goes now, instead of "unrecognized arguments"."""
        ns, extra = super().parse_known_args(args, namespace)
        argv = list(sys.argv[1:] if args is None else args)
        for k, token in enumerate(argv[:-1]):
            path = argv[k + 1]
            if token == "--plot" and path in extra and path.endswith(".png"):
                if not hasattr(ns, "plot_file"):
                    self.error(f"--plot takes no path ({path}): the PNG goes into --out DIR")
                print(
                    f"{self.prog}: --plot {path} is deprecated: --plot is a switch and the PNG "
                    "goes into --out DIR; writing this one file as asked",
                    file=sys.stderr,
                )
                extra.remove(path)
                ns.plot, ns.plot_file = True, Path(path)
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


_CAN_ENV = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}
NO_PYTHON_CAN = (
    "python-can's CAN_INTERFACE/CAN_CHANNEL and ~/.canrc are not read here: they name the bus "
    "you use, and simulated drives there could meet a real robot"
)


def python_can_config() -> dict[str, Any]:
    """The bus python-can's own configuration names, read as python-can's CLI reads it
    (``can.util.load_config``: CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE and CAN_CONFIG, then the
    ``[default]`` section of ~/can.conf, /etc/can.conf, ~/.can, ~/.canrc). Only the keys it
    sets: ``interface``, ``channel`` (a string) and ``bitrate`` (an int); a python-can user's
    setup is then every command's default when no flag is given."""
    from can import CanInterfaceNotImplementedError, util

    try:
        cfg: dict[str, Any] = dict(util.load_config())
    except CanInterfaceNotImplementedError:
        # load_config insists on an interface it knows. Without one, or with an unknown one
        # (opening the bus then says so, as for -i), the same sources, first one wins
        cfg = {}
        for source in (util.load_environment_config(), util.load_file_config()):
            for key, value in source.items():
                cfg.setdefault("interface" if key == "bustype" else key, value)
    out: dict[str, Any] = {}
    for key in _CAN_ENV:
        value = cfg.get(key)
        if value is None or value == "":
            continue
        if key == "bitrate":
            try:
                value = int(str(value))
            except ValueError:
                continue  # not a number: python-can would refuse it too; ours stays
        out[key] = value if key == "bitrate" else str(value)
    return out


def python_can_source(key: str) -> str:
    """Where python-can's value for ``key`` came from, for the help texts."""
    env = _CAN_ENV[key]
    if os.environ.get(env):
        return env
    return "CAN_CONFIG" if os.environ.get("CAN_CONFIG") else "python-can's config file"


def bus_default(key: str, fallback: Any) -> Any:
    """python-can's configured ``key`` (interface, channel, bitrate), else ``fallback``."""
    return python_can_config().get(key, fallback)


def interface_help(default: str | None, what: str = "", python_can: bool = True) -> str:
    """The -i help of every command: its default and why it is that one (virtual for
    firmware-py, socketcan for the fw-* tools), after python-can's own configuration where
    the command reads it (``python_can``)."""
    suffix = f" {what}" if what else ""
    configured = python_can_config().get("interface") if python_can else None
    if default is None:
        text = "no default: -i socketcan -c can0, or --sim"
    else:
        why = _INTERFACE_WHY.get(default)
        text = f"default {default}" + (f": {why}" if why else "")
    if configured is not None:
        source = python_can_source("interface")
        return f"python-can interface{suffix} ({configured}, from {source}; without it: {text})"
    if python_can:
        where = "CAN_INTERFACE or ~/.canrc, python-can's"
        return f"python-can interface{suffix} ({where}; else {text})"
    return f"python-can interface{suffix} ({text}; {NO_PYTHON_CAN})"


def channel_help(default: str | None, what: str = "") -> str:
    """The -c help: python-can's configured channel, or the command's own default."""
    suffix = f" {what}" if what else ""
    configured = python_can_config().get("channel")
    if configured is not None:
        shown = f"{configured}, from {python_can_source('channel')}"
        return f"bus channel{suffix} ({shown}; without it: {default or 'none'})"
    return f"bus channel{suffix} (CAN_CHANNEL or ~/.canrc, python-can's; else {default or 'none'})"


def add_bus_arguments(
    p: argparse.ArgumentParser | Any,
    interface: str | None = None,
    channel: str | None = None,
    what: str = "",
    python_can: bool = True,
    config_first: bool = False,
) -> None:
    """python-can's spellings: -i/--interface, -c/--channel, -b/--bitrate. With
    ``python_can`` (the default) a flag not given is python-can's configured one, then the
    command's; without it (emulate, demo) python-can's configuration is not read. With
    ``config_first`` the robot config's bus comes before python-can's: the defaults stay
    None and the command calls ``fill_from_python_can`` after reading its config."""
    suffix = f" {what}" if what else ""
    pc = python_can_config() if python_can and not config_first else {}
    ihelp = interface_help(interface, what, python_can)
    chelp = channel_help(channel, what) if python_can else f"bus channel{suffix} ({channel})"
    bhelp = "bus bitrate [bit/s]" + (
        " (CAN_BITRATE or ~/.canrc, python-can's)" if python_can else ""
    )
    if config_first:
        ihelp, chelp, bhelp = (
            h.replace(" (", " (--config's, then ", 1) for h in (ihelp, chelp, bhelp)
        )
    p.add_argument("-i", "--interface", default=pc.get("interface", interface), help=ihelp)
    p.add_argument("-c", "--channel", default=pc.get("channel", channel), help=chelp)
    p.add_argument("-b", "--bitrate", type=int, default=pc.get("bitrate"), help=bhelp)


def fill_from_python_can(args: argparse.Namespace) -> None:
    """The bus options not given (None) from python-can's configuration."""
    for key, value in python_can_config().items():
        if getattr(args, key, None) is None:
            setattr(args, key, value)


def add_daemon_arguments(p: argparse.ArgumentParser | Any) -> None:
    """Where a command finds the running daemon (mode, payload): its bus and control socket."""
    p.add_argument(
        "-i",
        "--interface",
        default=bus_default("interface", DEFAULT_INTERFACE),
        help=interface_help(DEFAULT_INTERFACE, "of the daemon"),
    )
    p.add_argument(
        "-c",
        "--channel",
        default=bus_default("channel", "firmware_py"),
        help=channel_help("firmware_py", "of the daemon"),
    )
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


def add_plot_argument(
    p: argparse.ArgumentParser | Any, what: str, default: bool, old_path: bool = False
) -> None:
    """--plot/--no-plot: a switch on every command, never a path; the PNGs go into --out DIR.
    On by default where the plot is what the command is for (demo, compare). ``old_path``:
    the command once took ``--plot FILE`` (demo, compare); that form still writes FILE, with a
    deprecation line, into ``args.plot_file`` (None otherwise)."""
    if old_path:
        p.set_defaults(plot_file=None)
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
