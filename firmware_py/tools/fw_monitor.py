"""fw-monitor: a live table of the joints on the bus, one row per joint, refreshed at 10 Hz.

It only listens (it never sends), so it runs beside the daemon as a separate process without
slowing it. Per joint: position, velocity, measured and commanded current (commanded from the
Setpoint frames on the bus), the model's residual if --model is given, drive state and fault,
frame rates per message type, CRC and counter errors (as the drive reports them in Status, and
as the monitor sees them itself), and the watchdog margin: how long until the drive's setpoint
watchdog would fire if no further setpoint came. Changed values are highlighted, as cansniffer
highlights changed bytes. --once and --json print one snapshot for scripts.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from firmware_py.cli.conventions import STDOUT, add_json_argument, bus_default, write_json
from firmware_py.protocol.busload import DEFAULT_BITRATE, frame_bits_exact
from firmware_py.protocol.candump import (
    FLAG_BAD_CRC,
    FLAG_STALE_COUNTER,
    FLAG_UNKNOWN_ID,
    FrameAnnotator,
)
from firmware_py.protocol.codec import Codec, FrameKind, default_codec
from firmware_py.tools._common import (
    Frame,
    ToolParser,
    add_source_arguments,
    check_file,
    fail,
    file_frames,
    live_frames,
    open_bus,
    queued_frames,
)

EPILOG = """\
examples:
  fw-monitor vcan0                              # live table at 10 Hz (Ctrl-C to quit)
  fw-monitor --file session.log               # a capture (`firmware-py run --record`)
  fw-monitor vcan0 --model model.toml           # with the model's residual per joint
  fw-monitor vcan0 --plot q i i_cmd             # and a live plot of q and the currents
  fw-monitor vcan0 --once --duration 2          # one text snapshot after 2 s, for scripts
  fw-monitor --file capture.blf --json          # a snapshot of the end of a capture, as JSON

columns: q [rad], qd [rad/s], I meas / I cmd / resid [A], T [degC], Hz setpoint/encoder/
current/status, crc and cnt errors as drive/seen, frm: the drive's frame errors (refused or
malformed setpoints), wd: watchdog margin [ms] (negative: the drive's watchdog has fired).
fault: the drive's fault code, and after "<" the first fault since it was clear, which is the
cause (estop<watchdog: the watchdog fired, then the e-stop latched)

keys (live, on a terminal): p pause/resume, 1-9 show one joint, 0 all joints, s sort by node /
|I meas| / drive errors, q quit
"""

WINDOW_NS = 1_000_000_000  # rates and bus load over the last second
KINDS = (FrameKind.SETPOINT, FrameKind.ENCODER, FrameKind.CURRENT, FrameKind.STATUS)
HIGHLIGHT, RESET = "\x1b[1;31m", "\x1b[0m"


@dataclass
class JointView:
    """What the bus says about one joint."""

    node: int
    q: float | None = None
    qd: float | None = None
    current: float | None = None
    current_cmd: float | None = None
    temperature: float | None = None
    bus_voltage: float | None = None
    state: str | None = None
    fault: str | None = None
    first_fault: str | None = None  # the cause: a WATCHDOG is followed by the e-stop it trips
    drive_crc_errors: int = 0
    drive_counter_errors: int = 0
    drive_frame_errors: int = 0
    seen_crc_errors: int = 0
    seen_counter_errors: int = 0
    last_setpoint_ns: int | None = None
    qd_prev: tuple[int, float] | None = None
    qdd: float = 0.0
    times: dict[FrameKind, deque[int]] = field(default_factory=lambda: {k: deque() for k in KINDS})


class Monitor:
    """Folds frames into per-joint views; ``snapshot`` turns them into plain data."""

    def __init__(
        self,
        codec: Codec,
        watchdog_ms: float = 20.0,
        bitrate: int = DEFAULT_BITRATE,
        models: dict[int, Any] | None = None,
    ) -> None:
        self.codec = codec
        self.annotator = FrameAnnotator(codec)
        self.watchdog_ms = watchdog_ms
        self.bitrate = bitrate
        self.models = models
        self.joints: dict[int, JointView] = {}
        self.bits: deque[tuple[int, float]] = deque()
        self._bit_stats: dict[tuple[int, bool], tuple[int, float]] = {}
        self._bit_dlc: dict[tuple[int, bool], int] = {}
        self.kind_times: dict[str, deque[int]] = {}
        self.frames = 0
        self.unknown = 0
        self.last_ns: int | None = None

    def _frame_bits(self, m: Any) -> float:
        """Exact stuffing for every 16th frame of an ID, the ID's running mean in between: the
        exact count costs ~30 us a frame, and the monitor must stay light beside the daemon."""
        key = (m.arbitration_id, m.is_extended_id)
        n, mean = self._bit_stats.get(key, (0, 0.0))
        if n % 16 == 0 or len(m.data) != self._bit_dlc.get(key):
            exact = frame_bits_exact(
                m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame
            )
            k = n // 16 + 1 if len(m.data) == self._bit_dlc.get(key) else 1
            mean = mean + (exact - mean) / k if k > 1 else float(exact)
            self._bit_dlc[key] = len(m.data)
        self._bit_stats[key] = (n + 1, mean)
        return mean

    def joint(self, node: int) -> JointView:
        if node not in self.joints:
            self.joints[node] = JointView(node)
        return self.joints[node]

    def add(self, fr: Frame) -> None:
        m, ts = fr.msg, fr.ts_ns
        self.frames += 1
        self.last_ns = ts if self.last_ns is None else max(self.last_ns, ts)
        self.bits.append((ts, self._frame_bits(m)))
        a = self.annotator.annotate(m)
        if FLAG_UNKNOWN_ID in a.flags or a.kind is None:
            self.unknown += 1
            self.kind_times.setdefault("unknown", deque()).append(ts)
            return
        self.kind_times.setdefault(a.kind.value, deque()).append(ts)
        if not a.joint:
            return
        j = self.joint(a.joint)
        if a.kind in j.times:
            j.times[a.kind].append(ts)
        if FLAG_BAD_CRC in a.flags:
            j.seen_crc_errors += 1
        if FLAG_STALE_COUNTER in a.flags:
            j.seen_counter_errors += 1
        if a.flags and a.flags != (FLAG_STALE_COUNTER,):
            return  # values of a refused frame are not the joint's state
        v = a.values()
        labels = {s.name: s.label for s in a.signals}
        if a.kind is FrameKind.SETPOINT:
            j.current_cmd = v["current"] if labels.get("mode") != "disable" else 0.0
            j.last_setpoint_ns = ts
        elif a.kind is FrameKind.ENCODER:
            j.q, j.qd = v["position"], v["velocity"]
            if j.qd_prev is not None and ts > j.qd_prev[0]:
                raw = (j.qd - j.qd_prev[1]) / ((ts - j.qd_prev[0]) / 1e9)
                j.qdd += 0.1 * (raw - j.qdd)  # smoothed: a finite difference is noisy
            j.qd_prev = (ts, j.qd)
        elif a.kind is FrameKind.CURRENT:
            j.current, j.bus_voltage = v["current"], v["bus_voltage"]
            j.temperature = v["temperature"]
        elif a.kind is FrameKind.STATUS:
            j.state, j.fault = labels.get("state"), labels.get("fault_code")
            if j.fault in (None, "none"):
                j.first_fault = None  # cleared: the next fault is a new cause
            elif j.first_fault is None:
                j.first_fault = j.fault
            j.drive_crc_errors = int(v["crc_errors"])
            j.drive_counter_errors = int(v["counter_errors"])
            j.drive_frame_errors = int(v["frame_errors"])

    def _trim(self, now: int) -> None:
        edge = now - WINDOW_NS
        for dq in (
            *(t for j in self.joints.values() for t in j.times.values()),
            *self.kind_times.values(),
        ):
            while dq and dq[0] <= edge:
                dq.popleft()
        while self.bits and self.bits[0][0] <= edge:
            self.bits.popleft()

    def residual(self, j: JointView) -> float | None:
        model = (self.models or {}).get(j.node)
        if model is None or None in (j.q, j.qd, j.current):
            return None
        state = {
            "q": np.array([j.q]),
            "qd": np.array([j.qd]),
            "qdd": np.array([j.qdd]),
            "temp": np.array([j.temperature if j.temperature is not None else 25.0]),
            "i_cmd": np.array([j.current_cmd if j.current_cmd is not None else j.current]),
        }
        return float(j.current - model.predict(state)[0])  # type: ignore[operator]

    def snapshot(self, now_ns: int | None = None, window_ns: int | None = None) -> dict[str, Any]:
        """Plain data for --json and for the table. Rates are per second over the last second
        (or over ``window_ns`` when the capture is shorter)."""
        now = now_ns if now_ns is not None else (self.last_ns or time.time_ns())
        self._trim(now)
        span = min(WINDOW_NS, window_ns) if window_ns else WINDOW_NS
        per_s = 1e9 / span
        bits = sum(b for _, b in self.bits)
        joints = []
        for node in sorted(self.joints):
            j = self.joints[node]
            margin = None
            if j.last_setpoint_ns is not None:
                margin = self.watchdog_ms - (now - j.last_setpoint_ns) / 1e6
            joints.append(
                {
                    "node": node,
                    "q": j.q,
                    "qd": j.qd,
                    "current": j.current,
                    "current_cmd": j.current_cmd,
                    "residual": self.residual(j),
                    "temperature": j.temperature,
                    "state": j.state,
                    "fault": j.fault,
                    "first_fault": j.first_fault,
                    "rates": {k.value: len(j.times[k]) * per_s for k in KINDS},
                    "crc_errors": {"drive": j.drive_crc_errors, "seen": j.seen_crc_errors},
                    "counter_errors": {
                        "drive": j.drive_counter_errors,
                        "seen": j.seen_counter_errors,
                    },
                    "frame_errors": j.drive_frame_errors,
                    "watchdog_margin_ms": margin,
                }
            )
        return {
            "time": now / 1e9,
            "bus": {
                "load": bits * per_s / self.bitrate,
                "bitrate": self.bitrate,
                "frames_per_s": len(self.bits) * per_s,
                "rates": {k: len(v) * per_s for k, v in sorted(self.kind_times.items())},
                "frames": self.frames,
                "unknown_frames": self.unknown,
            },
            "watchdog_ms": self.watchdog_ms,
            "model": self.models is not None,
            "joints": joints,
        }


# --- the table ----------------------------------------------------------------------------------
COLUMNS = (
    ("joint", 5),
    ("state", 8),
    ("fault", 16),
    ("q", 9),
    ("qd", 8),
    ("I meas", 7),
    ("I cmd", 7),
    ("resid", 7),
    ("T", 6),
    ("Hz sp/enc/cur/st", 21),
    ("crc", 7),
    ("cnt", 7),
    ("frm", 6),
    ("wd ms", 6),
)


def _num(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def _fault_text(j: dict[str, Any]) -> str:
    """The drive's fault, with its first cause when a later fault replaced it (estop<watchdog)."""
    fault, first = j["fault"], j.get("first_fault")
    if not fault:
        return "?"
    return f"{fault}<{first}" if first and first != fault else fault


def row_cells(j: dict[str, Any], with_model: bool) -> list[str]:
    r = j["rates"]
    hz = "/".join(f"{r[k.value]:.0f}" for k in KINDS)
    cells = [
        f"J{j['node']}",
        j["state"] or "?",
        _fault_text(j),
        _num(j["q"], "+.4f"),
        _num(j["qd"], "+.3f"),
        _num(j["current"], "+.3f"),
        _num(j["current_cmd"], "+.3f"),
        _num(j["residual"], "+.3f") if with_model else "",
        _num(j["temperature"], ".1f"),
        hz,
        f"{j['crc_errors']['drive']}/{j['crc_errors']['seen']}",
        f"{j['counter_errors']['drive']}/{j['counter_errors']['seen']}",
        str(j["frame_errors"]),
        _num(j["watchdog_margin_ms"], "+.1f"),
    ]
    return cells


def render(
    snap: dict[str, Any],
    previous: dict[int, list[str]] | None,
    channel: str,
    color: bool,
    note: str = "",
) -> tuple[str, dict[int, list[str]]]:
    """The table as text, and its cells (to highlight what changes at the next refresh)."""
    b = snap["bus"]
    rates = " ".join(f"{k} {v:.0f}/s" for k, v in b["rates"].items())
    head = [
        f"fw-monitor {channel}  bus load {100 * b['load']:.1f}% of {b['bitrate'] / 1e6:g} Mbit/s"
        f"  {b['frames_per_s']:.0f} frames/s  watchdog {snap['watchdog_ms']:g} ms",
        f"frames/s by type: {rates or '-'}",
    ]
    if note:
        head.append(note)
    cols = [c for c in COLUMNS if snap["model"] or c[0] != "resid"]
    lines = [*head, "  ".join(f"{n:>{w}}" for n, w in cols)]
    cells_now: dict[int, list[str]] = {}
    for j in snap["joints"]:
        cells = row_cells(j, snap["model"])
        if not snap["model"]:
            del cells[7]
        cells_now[j["node"]] = cells
        before = (previous or {}).get(j["node"])
        out = []
        for i, ((_, w), text) in enumerate(zip(cols, cells, strict=True)):
            padded = f"{text:>{w}}"
            if color and before is not None and before[i] != text:
                padded = HIGHLIGHT + padded + RESET
            out.append(padded)
        lines.append("  ".join(out))
    if not snap["joints"]:
        lines.append("(no joint frames yet)")
    return "\n".join(lines), cells_now


# --- keys ---------------------------------------------------------------------------------------
SORTS = ("node", "current", "errors")
KEYS_HELP = "keys: p pause  1-9 joint  0 all  s sort  q quit"


@dataclass
class View:
    """What the keys change, as cansniffer and moteus tview users expect: pause the refresh,
    show one joint, sort the rows by node, by |I meas| or by drive errors."""

    paused: bool = False
    joint: int | None = None
    sort: str = "node"
    quit: bool = False

    def key(self, ch: str) -> None:
        if ch == "p":
            self.paused = not self.paused
        elif ch == "0":
            self.joint = None
        elif ch.isdigit():
            self.joint = int(ch)
        elif ch == "s":
            self.sort = SORTS[(SORTS.index(self.sort) + 1) % len(SORTS)]
        elif ch in ("q", "\x1b"):
            self.quit = True

    def apply(self, snap: dict[str, Any]) -> dict[str, Any]:
        joints = [j for j in snap["joints"] if self.joint is None or j["node"] == self.joint]
        if self.sort == "current":
            joints.sort(key=lambda j: -abs(j["current"] or 0.0))
        elif self.sort == "errors":
            joints.sort(
                key=lambda j: (
                    -(j["crc_errors"]["drive"] + j["counter_errors"]["drive"] + j["frame_errors"])
                )
            )
        return {**snap, "joints": joints}

    def line(self) -> str:
        shown = "all joints" if self.joint is None else f"joint {self.joint}"
        state = "PAUSED  " if self.paused else ""
        return f"{state}{shown}, sorted by {self.sort}   ({KEYS_HELP})"


@contextlib.contextmanager
def keys_from(stream: Any) -> Iterator[Callable[[], str]]:
    """Single key presses from a terminal without Enter (cbreak); elsewhere never a key."""
    try:
        import termios
        import tty

        fd = stream.fileno()
        if not stream.isatty():
            raise OSError("not a terminal")
        saved = termios.tcgetattr(fd)
    except (OSError, ValueError, ImportError, AttributeError):
        yield lambda: ""
        return
    tty.setcbreak(fd)

    def read() -> str:
        ready, _, _ = select.select([fd], [], [], 0)
        return os.read(fd, 1).decode(errors="ignore") if ready else ""

    try:
        yield read
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


# --- live plot ----------------------------------------------------------------------------------
PLOT_SIGNALS = {  # --plot name -> (snapshot key, unit)
    "q": ("q", "rad"),
    "qd": ("qd", "rad/s"),
    "i": ("current", "A"),
    "i_cmd": ("current_cmd", "A"),
    "resid": ("residual", "A"),
    "temp": ("temperature", "degC"),
}


class LivePlot:
    """--plot SIGNAL...: the chosen signals of every joint over the last ``window_s``, one panel
    per signal, redrawn with the table (matplotlib; fw-plot draws a capture the same way)."""

    def __init__(self, signals: list[str], window_s: float = 10.0, show: bool = True) -> None:
        import matplotlib

        if not show:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.plt, self.signals, self.window_s, self.show = plt, signals, window_s, show
        self.fig, axes = plt.subplots(len(signals), 1, sharex=True, squeeze=False)
        self.axes = [row[0] for row in axes]
        for ax, s in zip(self.axes, signals, strict=True):
            ax.set_ylabel(f"{s} [{PLOT_SIGNALS[s][1]}]")
            ax.grid(alpha=0.3)
        self.axes[-1].set_xlabel("t [s]")
        self.data: dict[tuple[str, int], deque[tuple[float, float]]] = {}
        self.lines: dict[tuple[str, int], Any] = {}
        if show:
            plt.ion()
            plt.show(block=False)

    def add(self, snap: dict[str, Any]) -> None:
        t = float(snap["time"])
        for j in snap["joints"]:
            for s in self.signals:
                v = j.get(PLOT_SIGNALS[s][0])
                if v is None:
                    continue
                dq = self.data.setdefault((s, j["node"]), deque())
                dq.append((t, float(v)))
                while dq and dq[0][0] < t - self.window_s:
                    dq.popleft()

    def draw(self) -> None:
        t_end = max((dq[-1][0] for dq in self.data.values() if dq), default=0.0)
        for (s, node), dq in self.data.items():
            ax = self.axes[self.signals.index(s)]
            xs = [p[0] - t_end for p in dq]
            ys = [p[1] for p in dq]
            if (s, node) not in self.lines:
                (self.lines[(s, node)],) = ax.plot(xs, ys, lw=0.9, label=f"J{node}")
                ax.legend(loc="upper left", fontsize="small")
            else:
                self.lines[(s, node)].set_data(xs, ys)
            ax.relim()
            ax.autoscale_view()
        self.axes[-1].set_xlim(-self.window_s, 0.0)
        if self.show:
            self.plt.pause(0.001)


# --- command line -------------------------------------------------------------------------------
def load_models(path: Path) -> tuple[dict[int, Any] | None, str]:
    """The joints' models from a model file, or None and why not."""
    try:
        from firmware_py.model import ModelFile, ModelFileError
    except ImportError as e:
        return None, f"model: not available in this build ({e}); residual column left out"
    try:
        return dict(ModelFile.load(path).joints), ""
    except ModelFileError as e:
        return None, f"model: {e}; residual column left out"


def main(
    argv: list[str] | None = None, out: TextIO | None = None, stop: threading.Event | None = None
) -> int:
    p = ToolParser(prog="fw-monitor", description=__doc__, epilog=EPILOG)
    add_source_arguments(p, "CAN channel, e.g. vcan0")
    p.add_argument("--model", type=Path, help="model file: adds each joint's residual [A]")
    p.add_argument("--watchdog-ms", type=float, default=20.0, help="drive watchdog (default 20)")
    p.add_argument(
        "-b",
        "--bitrate",
        type=int,
        default=bus_default("bitrate", DEFAULT_BITRATE),
        help="for the bus load (CAN_BITRATE or ~/.canrc, python-can's; else 1000000)",
    )
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    add_json_argument(p, "one snapshot, then exit;")
    p.add_argument(
        "--duration", type=float, default=1.0, help="--once/--json: listen this long [s]"
    )
    p.add_argument("--no-color", action="store_true", help="no highlighting")
    p.add_argument(
        "--plot",
        nargs="+",
        metavar="SIGNAL",
        choices=list(PLOT_SIGNALS),
        help=f"live: a matplotlib view of these signals ({', '.join(PLOT_SIGNALS)}), last 10 s",
    )
    a = p.parse_args(argv)
    out = out or sys.stdout
    if (a.file is None) == (a.channel is None):
        p.error("give a live CAN channel (vcan0, or CAN_CHANNEL) or --file CAPTURE (one of them)")
    if a.watchdog_ms <= 0 or a.bitrate <= 0 or a.duration <= 0:
        p.error("--watchdog-ms, --bitrate and --duration must be positive")
    if a.file is not None:
        check_file(p, a.file)
    if a.plot and (a.file is not None or a.once or a.json):
        p.error("--plot is the live view; for a capture use fw-plot CAPTURE SIGNAL...")
    try:
        codec = Codec(a.dbc) if a.dbc else default_codec()
    except Exception as e:
        return fail(p.prog, f"{a.dbc}: cannot load DBC: {e}")
    models, note = load_models(a.model) if a.model else (None, "")
    if note:
        print(f"fw-monitor: {note}", file=sys.stderr)
    mon = Monitor(codec, a.watchdog_ms, a.bitrate, models)
    snapshot_only = a.once or a.json or a.file is not None
    if a.file is not None:
        first: int | None = None
        for fr in file_frames(a.file):
            first = fr.ts_ns if first is None else first
            mon.add(fr)
        window = (mon.last_ns - first) if (first is not None and mon.last_ns) else None
        snap = mon.snapshot(window_ns=window or None)
        _print_snapshot(snap, a, out, a.file.name, note)
        return 0
    try:
        bus = open_bus(a.interface, a.channel)
    except Exception as e:
        return fail(p.prog, f"{a.interface} {a.channel}: {e}")
    color = out.isatty() and not a.no_color
    view = View()
    plot = LivePlot(a.plot) if a.plot else None
    previous: dict[int, list[str]] | None = None
    started = time.time_ns()
    next_draw = time.monotonic() + 0.1
    keys = contextlib.ExitStack()
    key = keys.enter_context(keys_from(sys.stdin if color and not snapshot_only else None))
    try:
        duration = a.duration if snapshot_only else None
        for fr in live_frames(bus, a.channel, duration_s=duration, stop=stop, poll_s=0.02):
            if fr is not None:
                mon.add(fr)
            while ch := key():
                view.key(ch)
                next_draw = 0.0  # show the change at once
            if view.quit:
                break
            if snapshot_only or view.paused or time.monotonic() < next_draw:
                continue
            next_draw = time.monotonic() + 0.1
            now = time.time_ns()
            snap = view.apply(mon.snapshot(now, now - started))
            if plot is not None:
                plot.add(snap)
                plot.draw()
            text, previous = render(snap, previous, a.channel, color, note)
            if color:
                text += "\n" + view.line()
            out.write("\x1b[H\x1b[2J" + text + "\n" if color else text + "\n\n")
            out.flush()
        if snapshot_only:
            now = time.time_ns()
            for fr in queued_frames(bus, a.channel, now):
                if fr.ts_ns <= now:
                    mon.add(fr)
            _print_snapshot(mon.snapshot(now, now - started), a, out, a.channel, note)
    except KeyboardInterrupt:
        pass
    finally:
        keys.close()  # the terminal back as it was
        bus.shutdown()
    return 0


def _print_snapshot(snap: dict[str, Any], a: Any, out: TextIO, name: str, note: str) -> None:
    if a.json:
        if a.json == STDOUT:
            out.write(json.dumps(snap) + "\n")
        else:
            write_json(a.json, snap, indent=None)
    else:
        out.write(render(snap, None, name, False, note)[0] + "\n")


if __name__ == "__main__":
    sys.exit(main())
