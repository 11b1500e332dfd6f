"""fw-dump: candump for firmware_py, byte for byte, with the DBC meaning of each frame.

Prints CAN traffic exactly as can-utils' candump does (default layout, -L log layout, -t
timestamps, id:mask / id~mask filters, -n and -T), from any python-can interface or from a
capture file, and with --decode says what each frame means to the runtime: joint, message,
signals with units, and flags for a bad CRC, a stale alive counter or an unknown ID.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterable, Iterator
from typing import TextIO

import can

from firmware_py.protocol.candump import (
    CandumpFormatter,
    FrameAnnotator,
    FrameFilter,
    parse_channel_spec,
    parse_filters,
)
from firmware_py.protocol.codec import Codec, default_codec
from firmware_py.tools._common import (
    Frame,
    ToolParser,
    add_source_arguments,
    check_file,
    fail,
    file_frames,
    live_frames,
    open_bus,
)

EPILOG = """\
examples:
  fw-dump vcan0                          # like candump vcan0
  fw-dump -L vcan0 > capture.log         # candump -L log format, replayable by canplayer
  fw-dump -t d vcan0,101:7FF,200~700     # delta timestamps; ID 101 and everything not 2xx
  fw-dump --decode --joint 3 vcan0       # joint 3's frames with signals, units and flags
  fw-dump -i virtual -n 100 demo         # 100 frames from a python-can virtual bus
  fw-dump --decode --file capture.blf    # decode a capture (.log .asc .blf)

filters (candump syntax, after the channel, comma separated):
  <id>:<mask>  matches when rx_id & mask == id & mask
  <id>~<mask>  matches when rx_id & mask != id & mask
  j            join: every filter must match (default: any)
flags printed by --decode: !bad_crc  !stale_counter (did not advance by one)  !unknown_id
  !bad_dlc  !out_of_range
"""


def build_parser() -> ToolParser:
    p = ToolParser(prog="fw-dump", description=__doc__, epilog=EPILOG)
    add_source_arguments(p, "CAN channel with optional candump filters, e.g. vcan0,101:7FF")
    p.add_argument("-t", dest="timestamp", choices=("a", "d", "z", "A"), help="timestamp style")
    p.add_argument("-N", dest="use_ns", action="store_true", help="nanosecond timestamps")
    p.add_argument("-L", dest="log", action="store_true", help="log file format on stdout")
    p.add_argument("-x", dest="extra", action="store_true", help="print RX/TX (candump -x)")
    p.add_argument("-n", dest="count", type=_positive, help="stop after COUNT frames")
    p.add_argument(
        "-T", dest="timeout_ms", type=_positive, help="stop after MS ms without a frame (live)"
    )
    p.add_argument("--filter", default="", help="extra candump filters, e.g. 101:7FF,200~700")
    p.add_argument("--joint", type=_positive, action="append", help="only this joint (repeatable)")
    p.add_argument("--decode", action="store_true", help="add the DBC meaning of each frame")
    p.add_argument("--decode-below", action="store_true", help="print the meaning on the next line")
    return p


def _positive(text: str) -> int:
    try:
        v = int(text, 0)
    except ValueError:
        raise ValueError(text) from None
    if v < 1:
        raise ValueError(text)
    return v


_positive.__name__ = "positive integer"


def select_frames(
    frames: Iterable[Frame | None],
    flt: FrameFilter,
    joints: set[int] | None,
    codec: Codec,
    count: int | None,
) -> Iterator[Frame | None]:
    """candump's filters, then the joint selection, then the -n limit."""
    seen = 0
    for fr in frames:
        if fr is None:
            yield None
            continue
        if not flt.matches(fr.msg):
            continue
        if joints is not None:
            layout = None if fr.msg.is_extended_id else codec.by_id.get(fr.msg.arbitration_id)
            if layout is None or layout.node not in joints:
                continue
        yield fr
        seen += 1
        if count is not None and seen >= count:
            return


def _with_rx_channel(fr: Frame | None) -> Frame | None:
    """On ``any``, each frame carries the interface it arrived on."""
    if fr is None or not fr.msg.channel:
        return fr
    return Frame(fr.msg, fr.ts_ns, str(fr.msg.channel), fr.dropped)


def main(
    argv: list[str] | None = None, out: TextIO | None = None, stop: threading.Event | None = None
) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    out = out or sys.stdout
    if a.file is None and a.channel is None:
        p.error("give a CAN channel (e.g. vcan0, or CAN_CHANNEL) or --file CAPTURE")
    name, flt = "any", FrameFilter()
    try:
        if a.channel:
            name, flt = parse_channel_spec(a.channel)
        extra = parse_filters(a.filter.split(","))
    except ValueError as e:
        p.error(str(e))
    flt.filters.extend(extra.filters)
    flt.join = flt.join or extra.join
    if a.file is not None:
        check_file(p, a.file)
    try:
        codec = Codec(a.dbc) if a.dbc else default_codec()
    except Exception as e:  # cantools raises many types for a bad DBC
        return fail(p.prog, f"{a.dbc}: cannot load DBC: {e}")
    joints = set(a.joint) if a.joint else None
    bus: can.BusABC | None = None
    if a.file is not None:
        source: Iterable[Frame | None] = file_frames(a.file)
        if name != "any":
            source = (f for f in source if f.channel == name)
        width = 0  # candump pads names to the longest interface; a file has no such list
    else:
        every = name == "any" and a.interface == "socketcan"  # candump any: all interfaces
        try:
            bus = open_bus(a.interface, "" if every else name)
        except Exception as e:  # OSError, CanError, ValueError from python-can backends
            return fail(p.prog, f"{a.interface} {name}: {e}")
        source = live_frames(bus, name, a.timeout_ms, stop=stop)
        if every:
            source = (_with_rx_channel(f) for f in source)
        width = 0 if every else len(name)
    fmt = CandumpFormatter(a.timestamp, a.log, a.use_ns, width, a.extra)
    annotator = FrameAnnotator(codec) if (a.decode or a.decode_below) else None
    live = bus is not None
    dropped = 0
    try:
        for fr in select_frames(source, flt, joints, codec, a.count):
            if fr is None:
                continue
            if fr.dropped != dropped:  # on stderr: stdout stays exactly candump's stream
                n = fr.dropped - dropped
                dropped = fr.dropped
                print(
                    f"{p.prog}: DROPCOUNT: dropped {n} CAN frame{'s' if n > 1 else ''} on "
                    f"'{fr.channel}' socket (total drops {dropped})",
                    file=sys.stderr,
                )
            fmt.width = max(fmt.width, len(fr.channel))  # candump widens as interfaces appear
            line = fmt.line(fr.msg, fr.ts_ns, fr.channel)
            if annotator is not None:
                meaning = annotator.annotate(fr.msg).text()
                line += f"\n\t{meaning}" if a.decode_below else f"  :: {meaning}"
            out.write(line + "\n")
            if live:
                out.flush()
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:
        return 0
    except (can.CanError, OSError, ValueError) as e:
        return fail(p.prog, str(e))
    finally:
        if bus is not None:
            bus.shutdown()
    out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
