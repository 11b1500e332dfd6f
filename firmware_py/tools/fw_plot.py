"""fw-plot: the signals of a capture or a sample CSV against time, one panel per signal.

The offline view of what fw-monitor shows live: a candump .log / .asc / .blf capture is decoded
with the DBC (every joint found in it), a sample CSV is read as identify writes it. Each joint
is one line in each panel; --joint picks some.

signals: q [rad], qd [rad/s], qdd [rad/s²], i [A] (measured), i_cmd [A] (commanded), temp [degC]
"""

from __future__ import annotations

import sys
from pathlib import Path

from firmware_py.data import DataError
from firmware_py.tools._common import ToolParser, fail

SIGNALS = {"q": "rad", "qd": "rad/s", "qdd": "rad/s²", "i": "A", "i_cmd": "A", "temp": "degC"}
EPILOG = """\
examples:
  fw-plot session.log                          # q, qd, i and i_cmd of every joint -> session.png
  fw-plot session.blf i i_cmd --joint 2        # the currents of joint 2
  fw-plot runs/identify-excite-*/excite.csv q i --out excite.png
"""


def main(argv: list[str] | None = None) -> int:
    p = ToolParser(prog="fw-plot", description=__doc__, epilog=EPILOG)
    p.add_argument("capture", type=Path, help="a capture (.log .asc .blf) or a sample CSV")
    p.add_argument("signals", nargs="*", help=f"signals to plot ({', '.join(SIGNALS)})")
    p.add_argument("--joint", type=int, action="append", help="only this joint (repeatable)")
    p.add_argument(
        "--out", type=Path, metavar="PNG", help="PNG to write (default: the capture's name .png)"
    )
    a = p.parse_args(argv)
    signals = a.signals or ["q", "qd", "i", "i_cmd"]
    bad = [s for s in signals if s not in SIGNALS]
    if bad:
        p.error(f"unknown signal(s) {', '.join(bad)}; known: {', '.join(SIGNALS)}")
    if not a.capture.exists():
        p.error(f"{a.capture}: no such file")
    from firmware_py.data.capture import read_samples

    try:
        samples = read_samples(a.capture)
    except (DataError, ValueError, OSError) as e:
        return fail(p.prog, f"{a.capture}: {e}")
    joints = [j for j in samples.joints if not a.joint or j in a.joint]
    if not joints:
        return fail(p.prog, f"{a.capture}: no joint {a.joint} (has {samples.joints})")
    present = [s for s in signals if samples.has(s)]
    if not present:
        return fail(p.prog, f"{a.capture}: none of {', '.join(signals)} in it")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(present), 1, sharex=True, figsize=(10, 2.2 * len(present)))
    axes = [axes] if len(present) == 1 else list(axes)
    for ax, s in zip(axes, present, strict=True):
        for j in joints:
            part = samples.joint(j)
            ax.plot(part["t"] - samples["t"][0], part[s], lw=0.8, label=f"J{j}")
        ax.set_ylabel(f"{s} [{SIGNALS[s]}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(a.capture.name)
    fig.tight_layout()
    out = a.out or a.capture.with_suffix(".png")
    fig.savefig(out, dpi=110)
    print(f"{out}: {', '.join(present)} of joint(s) {joints}, {len(samples)} samples")
    return 0


if __name__ == "__main__":
    sys.exit(main())
