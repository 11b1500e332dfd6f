"""``--record`` under a flood, as separate processes in real time: the daemon (``firmware-py
run --record``) on python-can's ``udp_multicast`` bus and several sender processes that share
the flood between them (one Python process does not reach 30,000 frames/s in real time here),
or (``--socketcan vcan0``, inside the vcan guest) on SocketCAN, the senders on raw CAN
sockets.

On udp_multicast it must run inside ../shared/tools/with-netns (a private namespace with only
``lo``: no frame leaves the machine); it refuses to open ``udp_multicast`` anywhere else. Each
sender numbers its frames (ID 0x7F0 + sender, the number in the data) and paces them on the
monotonic clock in 1 ms batches; at the end the recording is read back and every sender's
numbers are checked one by one. The kernel's drop counter of the daemon's socket
(/proc/net/udp; on SocketCAN the daemon's own report, from SO_MEMINFO) says whether a frame
missing from the file was lost before the daemon could read it or by the recorder.

    with-netns python -m firmware_py.sim.record_flood --fps 30000 --seconds 60 --senders 3
    with-vcan python -m firmware_py.sim.record_flood --socketcan vcan0 --fps 30000 --seconds 60
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

GROUP = "239.74.163.7"
FLOOD_ID = 0x7F0  # sender k sends ID FLOOD_ID + k (below 0x800; no frame of the DBC there)
BATCH_S = 0.001


def _in_netns() -> bool:
    return bool(os.environ.get("WITH_NETNS"))


def _udp_sender(k: int) -> tuple[Callable[[int], None], Callable[[], None]]:
    import can

    bus = can.Bus(interface="udp_multicast", channel=GROUP, receive_own_messages=False)

    def put(n: int) -> None:
        bus.send(
            can.Message(
                arbitration_id=FLOOD_ID + k, data=n.to_bytes(4, "little"), is_extended_id=False
            )
        )

    return put, bus.shutdown


def _socketcan_sender(k: int, channel: str) -> tuple[Callable[[int], None], Callable[[], None]]:
    """A raw CAN socket (one ``send`` a frame, no python-can Message); a full transmit queue
    (ENOBUFS) is waited out, so every frame counted as sent was sent."""
    sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_RECV_OWN_MSGS, 0)
    sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, b"")  # it receives nothing
    sock.bind((channel,))
    frame = bytearray(16)
    frame[0:4] = (FLOOD_ID + k).to_bytes(4, "little")
    frame[4] = 4

    def put(n: int) -> None:
        frame[8:12] = n.to_bytes(4, "little")
        while True:
            try:
                sock.send(frame)
                return
            except OSError as e:
                if e.errno != errno.ENOBUFS:
                    raise
                time.sleep(0.0001)

    return put, sock.close


def send(
    k: int, fps: float, seconds: float, start_at: float, socketcan: str | None = None
) -> dict[str, Any]:
    """Sender ``k``: ``fps`` frames/s for ``seconds`` from the monotonic time ``start_at``
    (paced on the monotonic clock: a sender that falls behind catches up in bigger batches)."""
    put, close = _socketcan_sender(k, socketcan) if socketcan else _udp_sender(k)
    sent = 0
    total = round(fps * seconds)
    late = 0.0
    try:
        while time.monotonic() < start_at:
            time.sleep(0.001)
        t0 = time.monotonic()
        while sent < total:
            now = time.monotonic()
            due = min(total, int((now - t0) * fps) + 1)
            late = max(late, (now - t0) - sent / fps)
            while sent < due:
                put(sent)
                sent += 1
            rest = t0 + sent / fps - time.monotonic()
            if rest > 0:
                time.sleep(min(rest, BATCH_S))
        span = time.monotonic() - t0
    finally:
        close()
    return {"sender": k, "sent": sent, "seconds": span, "fps": sent / span, "late_s": late}


def _socket_drops(pid: int) -> int | None:
    """The kernel's drop count of the UDP sockets process ``pid`` holds (/proc/net/udp)."""
    try:
        inodes = {
            os.readlink(f"/proc/{pid}/fd/{fd}")[8:-1]
            for fd in os.listdir(f"/proc/{pid}/fd")
            if os.readlink(f"/proc/{pid}/fd/{fd}").startswith("socket:[")
        }
        drops = 0
        for path in ("/proc/net/udp", "/proc/net/udp6"):
            if not os.path.exists(path):
                continue
            for line in Path(path).read_text().splitlines()[1:]:
                f = line.split()
                if f[9] in inodes:
                    drops += int(f[-1])
        return drops
    except OSError:
        return None


def _config(tmp: Path, seconds: float, channel: str | None = None) -> Path:
    model = Path(__file__).resolve().parent.parent / "configs" / "teo_shoulder_model.toml"
    cfg = tmp / "flood.toml"
    bus = (
        f'interface = "socketcan"\nchannel = "{channel}"\nrate_hz = 100.0\n'
        if channel
        else f'interface = "udp_multicast"\nchannel = "{GROUP}"\nrate_hz = 1000.0\n'
    )
    cfg.write_text(
        bus + f'startup_timeout_s = {seconds + 60.0}\nmodel = "{model}"\n[[joints]]\nnode = 1\n'
    )
    return cfg


def flood(
    fps: float,
    seconds: float,
    senders: int,
    out: Path,
    record: bool = True,
    socketcan: str | None = None,
) -> dict[str, Any]:
    """The daemon records while ``senders`` processes send ``fps`` frames/s in all (``record``
    False: the same daemon without ``--record``, to tell the receive path from the recorder;
    ``socketcan``: that channel, the daemon at 100 Hz as in the guest)."""
    import can

    out.mkdir(parents=True, exist_ok=True)
    rec = out / "flood.blf"
    cfg = _config(out, seconds, socketcan)
    run_dir = Path(tempfile.mkdtemp(prefix="fw-", dir="/tmp"))
    env = {**os.environ, "XDG_RUNTIME_DIR": str(run_dir)}
    log = (out / "daemon.txt").open("w")
    daemon = subprocess.Popen(
        [sys.executable, "-m", "firmware_py.cli.main", "run", "--config", str(cfg), "--quiet"]
        + (["--record", str(rec)] if record else []),
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    # imports and the bus: the daemon must be draining before the flood starts (its control
    # socket appears just before its first cycle)
    end = time.monotonic() + 60.0
    while time.monotonic() < end and not any(run_dir.rglob("*.sock")):
        time.sleep(0.1)
    time.sleep(0.5)
    start_at = time.monotonic() + 1.0
    results = _python_flood(fps, seconds, senders, start_at, env, socketcan)
    time.sleep(1.0)  # what is still queued reaches the file
    drops = None if socketcan else _socket_drops(daemon.pid)
    daemon.send_signal(signal.SIGTERM)
    rc = daemon.wait(timeout=120)
    log.close()
    report = (out / "daemon.txt").read_text()
    if socketcan:  # the daemon's own count (SO_MEMINFO), also said on its error log
        dm = re.search(r"recording socket: receive buffer \d+ bytes, kernel drops (\d+)", report)
        drops = int(dm.group(1)) if dm else None
    got = re.search(r"unknown ids: (.*)", report)
    received = sum(int(n) for n in re.findall(r"×(\d+)", got.group(1))) if got else 0
    seen: dict[int, set[int]] = {k: set() for k in range(senders)}
    for m in can.LogReader(str(rec)) if record else ():
        k = m.arbitration_id - FLOOD_ID
        if 0 <= k < senders and len(m.data) == 4:
            seen[k].add(int.from_bytes(m.data, "little"))
    sent = sum(r["sent"] for r in results)
    held = sum(len(seen[r["sender"]] & set(range(r["sent"]))) for r in results)
    span = max(r["seconds"] for r in results)
    rcvbuf = re.search(r"receive buffer (\d+) bytes", report)
    return {
        "record_flood_bus": f"socketcan:{socketcan}" if socketcan else "udp_multicast",
        "record_flood_senders": senders,
        "record_flood_seconds": seconds,
        "record_flood_sent": sent,
        "record_flood_fps": sent / span,
        "record_flood_sender_fps": [r["fps"] for r in results],
        "record_flood_sender_late_s": max(r.get("late_s", 0.0) for r in results),
        "record_flood_daemon_received": received,
        "record_flood_held": held,
        "record_flood_every_frame": held == sent,
        "record_flood_socket_drops": drops,
        "record_flood_accounted": drops is not None and held + drops == sent,
        "record_flood_rcvbuf_bytes": int(rcvbuf.group(1)) if rcvbuf else None,
        "record_flood_drop_lines": report.count("RECORD: the kernel dropped"),
        "record_flood_daemon_status": rc,
        "record_flood_file_MB": rec.stat().st_size / 1e6 if record else 0.0,
    }


def _python_flood(
    fps: float,
    seconds: float,
    senders: int,
    start_at: float,
    env: dict[str, str],
    socketcan: str | None,
) -> list[dict[str, Any]]:
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "firmware_py.sim.record_flood", "--send", str(k)]
            + ["--fps", repr(fps / senders), "--seconds", repr(seconds)]
            + ["--start-at", repr(start_at)]
            + (["--socketcan", socketcan] if socketcan else []),
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        for k in range(senders)
    ]
    return [json.loads(p.communicate()[0]) for p in procs]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m firmware_py.sim.record_flood",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Examples:\n  ../shared/tools/with-netns python -m firmware_py.sim.record_flood\n"
        "  ../shared/tools/with-netns python -m firmware_py.sim.record_flood --fps 30000 "
        "--seconds 60 --senders 3 --out /tmp/flood",
    )
    ap.add_argument("--fps", type=float, default=30_000.0, help="frames/s, all senders together")
    ap.add_argument("--seconds", type=float, default=60.0, help="how long the flood lasts")
    ap.add_argument("--senders", type=int, default=3, help="sender processes")
    ap.add_argument("--out", type=Path, default=None, help="directory for the recording")
    ap.add_argument(
        "--socketcan", default=None, metavar="CHANNEL", help="flood SocketCAN (vcan guest)"
    )
    ap.add_argument("--send", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--start-at", type=float, default=0.0, help=argparse.SUPPRESS)
    try:
        a = ap.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    if not (a.fps > 0 and a.seconds > 0 and 1 <= a.senders <= 16):
        print("record_flood: --fps and --seconds must be > 0, --senders 1..16", file=sys.stderr)
        return 2
    if a.socketcan is not None and not os.path.exists(f"/sys/class/net/{a.socketcan}"):
        print(f"record_flood: no {a.socketcan} here; run it inside with-vcan", file=sys.stderr)
        return 2
    if a.socketcan is None and not _in_netns():
        print(
            "record_flood: run it inside ../shared/tools/with-netns (udp_multicast must not "
            "reach any network)",
            file=sys.stderr,
        )
        return 2
    if a.send is not None:
        print(json.dumps(send(a.send, a.fps, a.seconds, a.start_at, a.socketcan)))
        return 0
    with tempfile.TemporaryDirectory(prefix="fwpy-flood-") as tmp:
        res = flood(a.fps, a.seconds, a.senders, a.out or Path(tmp), socketcan=a.socketcan)
    print(json.dumps(res, indent=1))
    return 0 if res["record_flood_every_frame"] else 1


if __name__ == "__main__":
    sys.exit(main())
