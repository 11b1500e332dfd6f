"""fw-busload: will the configuration fit on the bus (plan), and how loaded is it (measure)?

plan     offline, from the DBC and the rates: the load per bus with worst-case bit stuffing
         (the design figure: it must stay under 100%, and under 70% to leave headroom), and the
         load expected with the stuffing that typical payloads really cause.
measure  live or from a capture: the load with every frame's stuff bits counted exactly, as
         can-utils' canbusload -e does.
"""

from __future__ import annotations

import math
import random
import sys
import time
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_py.cli.conventions import (
    TOOLS_INTERFACE,
    add_json_argument,
    bus_default,
    interface_help,
    write_json,
)
from firmware_py.protocol.busload import (
    DEFAULT_BITRATE,
    DEFAULT_STATUS_HZ,
    FrameRate,
    LoadReport,
    frame_bits_exact,
    frame_bits_worst,
    frame_bits_worst_fd,
    implied_rates,
    layout_rates,
    plan_load,
)
from firmware_py.protocol.codec import Codec, FrameKind, MessageLayout, default_codec
from firmware_py.tools._common import (
    Frame,
    ToolParser,
    add_channel_arguments,
    check_file,
    fail,
    file_frames,
    live_frames,
    open_bus,
)

EPILOG = """\
examples:
  fw-busload plan --joints 6 --rate 1000 --status-hz 50     # 6 joints at 1 kHz on 1 Mbit/s
  fw-busload plan --config robot.toml                       # rates and [[bus]] split from a file
  fw-busload plan --joints 6 --rate 1000 --status-hz 10 --layout packed   # fits 1 Mbit/s
  fw-busload plan --joints 6 --rate 1000 --layout fd --data-bitrate 5000000  # CAN FD
  fw-busload measure --file capture.log                     # exact stuffing, like canbusload -e
  fw-busload measure vcan0 --duration 10 --bitrate 1000000  # live, one line per second

plan config (TOML; the daemon's rate_hz / feedback_hz / status_hz / [[joints]] keys are read):
  bitrate = 1000000
  rate_hz = 1000          # setpoints per joint per second
  feedback_hz = 1000      # encoder and current frames per joint per second
  status_hz = 50
  sync_hz = 0
  layout = "separate"     # or "packed" (group setpoints, one Feedback per joint) or "fd"
  data_bitrate = 5000000  # CAN FD data phase (layout "fd")
  joints = 6              # or [[joints]] tables with node = N
  [[bus]]                 # optional: split joints across buses
  name = "can0"
  nodes = [1, 2, 3]
exit status: 0 fits, 1 over 100% worst case (plan) or an error, 2 bad arguments
"""

WARN = 0.70
# typical operating envelope per unit: the stuffing that real payloads cause depends on them
TYPICAL = {"A": (-2.0, 2.0), "rad": (-math.pi, math.pi), "rad/s": (-0.5, 0.5)}
TYPICAL |= {"V": (47.0, 49.0), "degC": (25.0, 60.0)}
SAMPLES = 128


# --- plan -------------------------------------------------------------------------------------
@dataclass
class BusPlan:
    name: str
    nodes: list[int]
    bitrate: int | None  # None: not configured (a virtual bus), 1 Mbit/s assumed


@dataclass
class PlanConfig:
    buses: list[BusPlan]
    rates: dict[FrameKind, float] = field(default_factory=dict)
    layout: str = "separate"  # separate, packed (classic groups) or fd (issue 11)
    data_bitrate: int | None = None  # CAN FD data phase (layout fd)


def _num(d: Mapping[str, Any], key: str, default: float, where: str) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or v < 0:
        raise ValueError(f"{where}: {key} = {v!r} should be a non-negative number")
    return float(v)


def config_from_dict(d: Mapping[str, Any], where: str = "config") -> PlanConfig:
    """The planning view of a config: which nodes on which bus, and frames per second."""
    rate = _num(d, "rate_hz", 1000.0, where)
    rates = implied_rates(
        rate,
        _num(d, "feedback_hz", rate, where),
        _num(d, "status_hz", DEFAULT_STATUS_HZ, where),
        _num(d, "sync_hz", 0.0, where),
    )
    if d.get("format") == "firmware_py.model":
        raise ValueError(f"{where}: this is a model file; plan reads the robot config")
    bitrate = int(_num(d, "bitrate", 0, where)) or None  # None: assumed 1 Mbit/s
    joints = d.get("joints", 1)
    if isinstance(joints, int) and not isinstance(joints, bool) and joints >= 1:
        nodes = list(range(1, joints + 1))
    elif isinstance(joints, list) and all(isinstance(j, dict) and "node" in j for j in joints):
        nodes = [int(j["node"]) for j in joints]
    else:
        raise ValueError(f"{where}: joints must be a count or [[joints]] tables with node = N")
    buses = []
    for i, b in enumerate(d.get("bus", [])):
        if not isinstance(b, dict) or not isinstance(b.get("nodes"), list):
            raise ValueError(f"{where}: bus[{i}] needs nodes = [..]")
        buses.append(
            BusPlan(
                str(b.get("name", f"can{i}")),
                [int(n) for n in b["nodes"]],
                int(_num(b, "bitrate", bitrate or 0, f"{where}: bus[{i}]")) or None,
            )
        )
    if not buses:
        buses = [BusPlan(str(d.get("channel", "can0")), nodes, bitrate)]
    layout = d.get("layout", "separate")
    if layout not in ("separate", "packed", "fd"):
        raise ValueError(f"{where}: layout = {layout!r}; use separate, packed or fd")
    data_bitrate = int(_num(d, "data_bitrate", 0, where)) or None
    return PlanConfig(buses, rates, layout, data_bitrate)


def bus_rates(
    codec: Codec, bus: BusPlan, rates: Mapping[FrameKind, float], layout: str = "separate"
) -> list[FrameRate]:
    """Frames per second on one bus in the frame layout; broadcasts (Sync) go on every bus."""
    out = layout_rates(
        codec,
        bus.nodes,
        layout,
        rates.get(FrameKind.SETPOINT, 0.0),
        rates.get(FrameKind.ENCODER, 0.0),
        rates.get(FrameKind.STATUS, 0.0),
    )
    for kind in (FrameKind.SYNC, FrameKind.ESTOP):
        hz = rates.get(kind, 0.0)
        if hz > 0:
            lay = codec.layout(kind, 0)
            out.append(FrameRate(lay.name, lay.frame_id, lay.dlc, hz))
    return out


def typical_bits(codec: Codec, layout: MessageLayout, samples: int = SAMPLES) -> float:
    """Mean exact frame length over payloads drawn from a typical operating envelope:
    physical signals by unit (TYPICAL), enumerations over their value tables, alive counters
    over their whole cycle; CRCs follow from the rest; other fields (error counts) at 0."""
    rng = random.Random(layout.frame_id)
    total = 0
    for k in range(samples):
        values: dict[str, float] = {}
        for s in layout.signals:
            if s.name == "counter":
                values[s.name] = k % (s.mask + 1)
            elif s.choices:
                values[s.name] = rng.choice(sorted(s.choices))
            elif s.unit in TYPICAL:
                lo, hi = TYPICAL[s.unit]
                values[s.name] = min(max(rng.uniform(lo, hi), s.minimum), s.maximum)
            else:
                values[s.name] = max(s.minimum, 0.0) if s.minimum <= 0 <= s.maximum else s.minimum
        if layout.kind is FrameKind.SETPOINT:
            msg = codec.setpoint(
                layout.node, values["current"], int(values["mode"]), int(values["counter"])
            )
            data = bytes(msg.data)
        else:
            data = codec.encode(layout.kind, layout.node, **values)
        total += frame_bits_exact(layout.frame_id, data)
    return total / samples


def plan_bus(
    codec: Codec,
    bus: BusPlan,
    rates: Mapping[FrameKind, float],
    layout: str = "separate",
    data_bitrate: int | None = None,
) -> dict[str, Any]:
    frame_rates = bus_rates(codec, bus, rates, layout)
    report: LoadReport = plan_load(frame_rates, bus.bitrate, data_bitrate)
    expected = 0.0
    for r in frame_rates:
        lay = codec.by_id[r.frame_id]
        if r.fd:  # typical stuffing of the data phase, scaled as the worst-case model does
            ratio = (report.data_bitrate or 1) / report.bitrate
            worst_cl, typ_cl = frame_bits_worst(lay.dlc), typical_bits(codec, lay)
            expected += r.hz * frame_bits_worst_fd(lay.dlc, ratio) * (typ_cl / worst_cl)
        else:
            expected += r.hz * typical_bits(codec, lay)
    worst = report.load
    return {
        "bus": bus.name,
        "nodes": bus.nodes,
        "bitrate": report.bitrate,
        "bitrate_configured": report.bitrate_configured,
        "layout": layout,
        "data_bitrate": report.data_bitrate,
        "frames_per_s": report.frames_per_s,
        "worst_load": worst,
        "expected_load": expected / report.bitrate,
        "headroom": 1.0 - worst,
        "headroom_frames_per_s": max(0.0, (1.0 - worst) * report.bitrate / frame_bits_worst(8)),
        "verdict": report.verdict(),
        "table": report.table(),
    }


def print_plan(result: dict[str, Any]) -> None:
    print(f"== {result['bus']}: joints {result['nodes']}")
    print(result["table"])
    print(
        f"expected {100 * result['expected_load']:.1f}% with typical stuffing; "
        f"headroom {100 * result['headroom']:.1f}% of the bus worst case "
        f"(~{result['headroom_frames_per_s']:,.0f} more 8-byte frames/s)"
    )
    if result["worst_load"] > WARN:
        print(
            f"warning: {result['bus']} is over {100 * WARN:.0f}% worst case: lower the rates, "
            "split the joints across buses or use CAN FD"
        )


# --- measure ----------------------------------------------------------------------------------
@dataclass
class Measurement:
    """Frames and exact bits per ID, and the load they imply over the capture's span."""

    bitrate: int
    frames: dict[int, int] = field(default_factory=dict)
    bits: dict[int, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None
    _pending: list[tuple[int, int]] = field(default_factory=list)  # frames at last_ns

    def add(self, fr: Frame) -> None:
        m = fr.msg
        bits = frame_bits_exact(
            m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame
        )
        if self.first_ns is None:
            self.first_ns = fr.ts_ns
        if self.last_ns is not None and fr.ts_ns > self.last_ns:
            self._commit()
        self.last_ns = fr.ts_ns if self.last_ns is None else max(self.last_ns, fr.ts_ns)
        self._pending.append((m.arbitration_id, bits))

    def _commit(self) -> None:
        for fid, bits in self._pending:
            self.frames[fid] = self.frames.get(fid, 0) + 1
            self.bits[fid] = self.bits.get(fid, 0) + bits
        self._pending.clear()

    @property
    def span_s(self) -> float:
        """From the first frame to the last; frames at the last instant are not counted, so
        periodic traffic gives its true rate."""
        if self.first_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.first_ns) / 1e9

    def load(self, span_s: float | None = None, include_last: bool = False) -> float:
        if include_last:
            self._commit()
        span = span_s if span_s is not None else self.span_s
        return sum(self.bits.values()) / (span * self.bitrate) if span > 0 else 0.0

    def result(self, codec: Codec, span_s: float | None = None) -> dict[str, Any]:
        span = span_s if span_s is not None else self.span_s
        if span_s is not None:
            self._commit()
        rows = []
        for fid in sorted(self.frames):
            lay = codec.by_id.get(fid)
            rows.append(
                {
                    "id": fid,
                    "message": lay.name if lay else "?",
                    "frames": self.frames[fid],
                    "hz": self.frames[fid] / span if span else 0.0,
                    "bits_per_frame": self.bits[fid] / self.frames[fid],
                    "kbit_s": self.bits[fid] / span / 1e3 if span else 0.0,
                }
            )
        return {
            "bitrate": self.bitrate,
            "span_s": span,
            "frames": sum(self.frames.values()),
            "bits": sum(self.bits.values()),
            "load": self.load(span),
            "rows": rows,
        }


def print_measure(res: dict[str, Any], name: str) -> None:
    print(f"{'ID':>5} {'message':<18} {'frames':>8} {'Hz':>9} {'bits':>6} {'kbit/s':>9}")
    for r in res["rows"]:
        print(
            f"{r['id']:5X} {r['message']:<18} {r['frames']:8d} {r['hz']:9.1f} "
            f"{r['bits_per_frame']:6.1f} {r['kbit_s']:9.1f}"
        )
    print(
        f"{name}@{_rate_text(res['bitrate'])}: bus load {100 * res['load']:.1f}% exact stuffing, "
        f"{res['frames']:,} frames in {res['span_s']:.3f} s"
    )


def _rate_text(bitrate: int) -> str:
    if bitrate % 1_000_000 == 0:
        return f"{bitrate // 1_000_000}M"
    return f"{bitrate // 1000}k" if bitrate % 1000 == 0 else str(bitrate)


def measure_live(a: Any, codec: Codec) -> int:
    """canbusload -e style: one line per interval, then the table for the whole run."""
    try:
        bus = open_bus(a.interface, a.channel)
    except Exception as e:
        return fail("fw-busload", f"{a.interface} {a.channel}: {e}")
    total = Measurement(a.bitrate)
    window = Measurement(a.bitrate)
    start = time.monotonic()
    tick = start + a.interval
    try:
        for fr in live_frames(bus, a.channel, duration_s=a.duration):
            if fr is not None:
                total.add(fr)
                window.add(fr)
            now = time.monotonic()
            if now >= tick:
                w = window.result(codec, span_s=now - (tick - a.interval))
                print(
                    f" {a.channel}@{_rate_text(a.bitrate)} {w['frames']:8d} {w['bits']:9d} "
                    f"{100 * w['load']:5.1f}%",
                    flush=True,
                )
                window = Measurement(a.bitrate)
                tick += a.interval
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    res = total.result(codec, span_s=time.monotonic() - start)
    if a.json:
        write_json(a.json, res, indent=None)
    else:
        print_measure(res, a.channel)
    return 0


def measure_frames(frames: Iterable[Frame], bitrate: int, codec: Codec) -> dict[str, Any]:
    m = Measurement(bitrate)
    for fr in frames:
        m.add(fr)
    return m.result(codec)


# --- command line -------------------------------------------------------------------------------
def build_parser() -> ToolParser:
    p = ToolParser(prog="fw-busload", description=__doc__, epilog=EPILOG)
    p.add_argument(
        "--dbc", type=Path, help="DBC file (default: the bundled one, `firmware-py dbc`)"
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=ToolParser)
    pl = sub.add_parser("plan", help="offline load from the DBC and the rates", epilog=EPILOG)
    pl.add_argument("--config", type=Path, help="TOML with rates, joints and buses")
    pl.add_argument("--joints", type=int, help="joints 1..N on one bus")
    pl.add_argument("--rate", type=float, help="setpoint (and feedback) frames per joint per s")
    pl.add_argument("--feedback-hz", type=float, help="encoder and current frames per joint per s")
    pl.add_argument("--status-hz", type=float, help="status frames per joint per s")
    pl.add_argument("--sync-hz", type=float, help="SYNC broadcasts per s")
    pl.add_argument("-b", "--bitrate", type=int, help="bit/s (default 1000000)")
    pl.add_argument(
        "--layout",
        choices=("separate", "packed", "fd"),
        help="frames: separate (Setpoint/Encoder/Current), packed (groups, classic), fd",
    )
    pl.add_argument("--data-bitrate", type=int, help="CAN FD data phase bit/s (default 5000000)")
    add_json_argument(pl, "the plan")
    me = sub.add_parser("measure", help="exact load, live or from a capture", epilog=EPILOG)
    add_channel_arguments(me, "live CAN channel, e.g. vcan0")
    me.add_argument(
        "-i",
        "--interface",
        default=bus_default("interface", TOOLS_INTERFACE),
        choices=("virtual", "socketcan"),
        help=interface_help(TOOLS_INTERFACE, "for live input"),
    )
    me.add_argument("--file", type=Path, help="capture (.log .asc .blf)")
    me.add_argument(
        "-b",
        "--bitrate",
        type=int,
        default=bus_default("bitrate", DEFAULT_BITRATE),
        help="bit/s (CAN_BITRATE or ~/.canrc, python-can's; else 1M)",
    )
    me.add_argument("--duration", type=float, help="live: stop after this many seconds")
    me.add_argument("--interval", type=float, default=1.0, help="live: seconds per line")
    add_json_argument(me, "the measurement")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    try:
        codec = Codec(a.dbc) if a.dbc else default_codec()
    except Exception as e:
        return fail(p.prog, f"{a.dbc}: cannot load DBC: {e}")
    if a.command == "plan":
        return _plan(p, a, codec)
    if (a.file is None) == (a.channel is None):
        p.error("measure needs a live channel (or CAN_CHANNEL) or --file CAPTURE (one of them)")
    if a.bitrate <= 0:
        p.error("--bitrate must be positive")
    if a.file is None:
        if a.interval <= 0:
            p.error("--interval must be positive")
        return measure_live(a, codec)
    check_file(p, a.file)
    try:
        res = measure_frames(file_frames(a.file), a.bitrate, codec)
    except (OSError, ValueError) as e:
        return fail(p.prog, f"{a.file}: {e}")
    if res["span_s"] <= 0:
        return fail(p.prog, f"{a.file}: fewer than two instants of traffic, no rate to measure")
    if a.json:
        write_json(a.json, res, indent=None)
    else:
        print_measure(res, a.file.name)
    return 0


def _plan(p: ToolParser, a: Any, codec: Codec) -> int:
    d: dict[str, Any] = {}
    if a.config is not None:
        try:
            d = tomllib.loads(a.config.read_text())
        except FileNotFoundError:
            p.error(f"{a.config}: no such file")
        except tomllib.TOMLDecodeError as e:
            return fail(p.prog, f"{a.config}: not valid TOML: {e}")
    flags = {
        "joints": a.joints,
        "rate_hz": a.rate,
        "feedback_hz": a.feedback_hz,
        "status_hz": a.status_hz,
        "sync_hz": a.sync_hz,
        "bitrate": a.bitrate,
        "layout": a.layout,
        "data_bitrate": a.data_bitrate,
    }
    d.update({k: v for k, v in flags.items() if v is not None})
    if a.joints is not None:
        d.pop("bus", None)
    try:
        cfg = config_from_dict(d, str(a.config or "flags"))
        for bus in cfg.buses:
            if bus.bitrate is not None and bus.bitrate <= 0:
                raise ValueError(f"bus {bus.name}: bitrate must be positive")
            bad = [n for n in bus.nodes if n not in codec.nodes]
            if bad:
                raise ValueError(f"bus {bus.name}: nodes {bad} are not in the DBC")
    except ValueError as e:
        p.error(str(e))
    results = [plan_bus(codec, b, cfg.rates, cfg.layout, cfg.data_bitrate) for b in cfg.buses]
    if a.json:
        write_json(
            a.json, [{k: v for k, v in r.items() if k != "table"} for r in results], indent=None
        )
    else:
        for r in results:
            print_plan(r)
    return 1 if any(r["worst_load"] > 1.0 for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
