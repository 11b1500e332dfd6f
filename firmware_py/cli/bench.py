"""Benchmarks of the daemon: loop work, wake-up lateness, overruns, codec, ingest, two-process
end-to-end latency; the figures are printed and written as JSON.

Sections (run in this order; --only picks some):
  codec     µs per frame, decode and setpoint encode
  model     the compensation model for 1..32 joints: term by term, compiled, numpy
  peer      the 6-joint cycle against python-can + cantools + math (speedup_vs_cantools_loop)
  scaling   work against joints (1, 6, 16) and rate (250, 500, 1000 Hz), both layouts
  raw       SocketCAN only (vcan0): raw-socket hot path against python-can's Message API
  work      one cycle for 6 joints: decode 12 frames, compute, encode and send 6
  ingest    frames per second the daemon drains from a full queue
  lateness  the 1 kHz runner for 60 s (5 s with --quick): normal, --rt, --rt with spin
  e2e       daemon and emulator as two processes over udp_multicast inside with-netns,
            separate and packed layouts (e2e_*, e2e_packed_*)
  arm       6 coupled joints: g(q) own vs Pinocchio, daemon work per cycle with g(q) and the
            collision monitor next to 6 single links, emulator CPU s per simulated s
  diagnose  diagnosis timing, when firmware_py.diagnosis provides bench_section(quick)
  safety    SAFETY.md's figures: fuzz counts (10^6 frames, 10^4 files), reactions per hazard
            (100 lock-step runs), the stuck encoder, degraded-bus outcomes, --record under
            a flood for 60 s: in process, the recorder alone at 30,000 frames/s, and the
            daemon with three udp_multicast sender processes in with-netns at 30,000 frames/s
            (quick: 10^5, 10^3, 20 runs, 5 s)
  safety_vcan  SAFETY.md's SocketCAN figures, in the vcan guest ($FWPY_WITH_VCAN, else
            ../shared/tools/with-vcan): each vcan hazard 20 times (quick: 3) with daemon,
            emulator and tools as processes, judged on kernel timestamps; --record under a
            flood over vcan0 (not part of a plain `firmware-py bench`: run it with --only)

Timing on a shared machine is noisy: these are figures to record with the hardware, not tests.

Examples:
  firmware-py bench
  firmware-py bench --quick --out /tmp/bench.json
  firmware-py bench --only codec,work,ingest
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

from firmware_py.control import bench
from firmware_py.fileio import write_atomic
from firmware_py.sim import bench_e2e, safety_bench

TARGETS = {
    "work_p99_us": ("<=", 250.0),  # 25 % of the 1 ms period (issue 11)
    "speedup_vs_cantools_loop": (">=", 3.0),
    "speedup_packed_vs_cantools_loop": (">=", 3.0),
    "overruns_packed_share": ("<=", 0.001),
    "lateness_p99_rt_us": ("<=", 100.0),
    "overruns_60s": ("<=", 0.0),
    "ingest_fps": (">=", 30_000.0),
}
ON_REQUEST = frozenset({"safety_vcan"})
KEYS = (
    "work_p50_us",
    "work_p99_us",
    "ours_p50_us",
    "ours_packed_p50_us",
    "peer_p50_us",
    "speedup_vs_cantools_loop",
    "speedup_packed_vs_cantools_loop",
    "speedup_fd_vs_cantools_loop",
    "speedup_nobus_vs_cantools_loop",
    "model_compiled_us_per_added_joint",
    "overruns_packed_share",
    "work_p99_rt_us",
    "lateness_p99_us",
    "lateness_p99_rt_us",
    "lateness_p99_rt_spin_us",
    "overruns_60s",
    "e2e_p50_us",
    "e2e_p99_us",
    "ingest_fps",
    "codec_us_per_frame",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out",
        type=Path,
        default=Path("bench-results/bench.json"),
        metavar="FILE",
        help="the figures, one JSON file (bench-results/bench.json)",
    )
    p.add_argument("--quick", action="store_true", help="short runs (5 s lateness, 3 s e2e)")
    p.add_argument("--only", default=None, help="comma-separated sections")


def sections() -> dict:
    s = dict(bench.SECTIONS)
    s["e2e"] = bench_e2e.run
    s["arm"] = _arm_section
    s["safety"] = safety_bench.run
    s["safety_vcan"] = safety_bench.run_vcan
    try:
        diag = importlib.import_module("firmware_py.diagnosis.bench")
        s["diagnose"] = diag.bench_section
    except (ImportError, AttributeError):
        pass
    return s


def _arm_section(quick: bool) -> dict[str, float]:
    """The arm's section needs Pinocchio and numba (the ``arm`` extra): imported on use."""
    from firmware_py.sim import bench_arm

    return bench_arm.run(quick)


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                cpu = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    py = platform.python_version()
    return f"{cpu}, {os.cpu_count()} CPUs, Linux {platform.release()}, Python {py}"


def run(args: argparse.Namespace) -> int:
    avail = sections()
    # the vcan guest's section boots a VM for ~15 min: only when asked for by name
    names = args.only.split(",") if args.only else [n for n in avail if n not in ON_REQUEST]
    unknown = [n for n in names if n not in avail]
    if unknown:
        print(f"firmware-py bench: unknown sections {unknown}; have {list(avail)}", file=sys.stderr)
        return 2
    res: dict[str, object] = {"machine": _machine(), "quick": args.quick}
    for name in names:
        t0 = time.monotonic()
        print(f"[{name}] ...", flush=True)
        try:
            figs = avail[name](args.quick)
        except Exception as e:  # one broken section must not lose the others
            figs = {f"{name}_error": f"{type(e).__name__}: {e}"}
        res.update(figs)
        res[f"{name}_loadavg"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
        shown = ", ".join(
            f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}" for k, v in figs.items()
        )
        print(f"[{name}] {time.monotonic() - t0:.1f} s: {shown}", flush=True)
    print("\nfigure                     value      target")
    for k in KEYS:
        v = res.get(k)
        if v is None:
            continue
        tgt = TARGETS.get(k)
        verdict = ""
        if tgt is not None and isinstance(v, float) and not math.isnan(v):
            ok = v <= tgt[1] if tgt[0] == "<=" else v >= tgt[1]
            verdict = f"{tgt[0]} {tgt[1]:g}  " + ("met" if ok else "MISSED")
        print(f"{k:<22} {v:12.1f}   {verdict}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.out, json.dumps(res, indent=2) + "\n")
    print(f"\nwritten: {args.out}")
    return 0
