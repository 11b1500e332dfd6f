"""Sample tables: one row per joint per sample, as the identification experiments write them and
the fit and the diagnosis read them.

Columns: t [s], joint, q [rad], qd [rad/s], qdd [rad/s², optional], i [A, measured Hall
current], i_cmd [A, optional], temp [°C, optional], phase [text, optional]. Extra columns are
kept but ignored. Data measured as joint torque (a torque sensor, or a drive that reports
torque) may carry ``tau`` [N·m] instead of ``i``: it is read into the same column and
``Samples.unit`` says "N·m", so every printout names the unit the data is in.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_py.fileio import atomic_path

COLUMNS = ("t", "joint", "q", "qd", "qdd", "i", "i_cmd", "temp", "phase")
REQUIRED = ("t", "joint", "q", "qd", "i")
NUMERIC = ("t", "q", "qd", "qdd", "i", "i_cmd", "temp")
TORQUE = "tau"  # the measured column's name in data measured as torque [N·m]


class DataError(ValueError):
    """Bad input data; the message names the file, the row and the column."""


@dataclass
class Samples:
    """Columns as numpy arrays (``phase`` as an array of str), for one or more joints."""

    columns: dict[str, np.ndarray]
    source: str = ""
    notes: list[str] = field(default_factory=list)
    unit: str = "A"  # of the measured column i: "A", or "N·m" when the file had tau

    def __len__(self) -> int:
        return len(self.columns["t"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def has(self, name: str) -> bool:
        return name in self.columns

    @property
    def joints(self) -> list[int]:
        return sorted({int(j) for j in self.columns["joint"]})

    def select(self, mask: np.ndarray) -> Samples:
        cols = {k: v[mask] for k, v in self.columns.items()}
        return Samples(cols, self.source, list(self.notes), self.unit)

    def joint(self, node: int) -> Samples:
        return self.select(self.columns["joint"] == node)

    def state(self) -> dict[str, np.ndarray]:
        """The model's input: q, qd and, where present, qdd, temp, i_cmd."""
        return {
            k: self.columns[k] for k in ("q", "qd", "qdd", "temp", "i_cmd") if k in self.columns
        }


def write_csv(path: str | Path, samples: Samples) -> None:
    """Write the standard columns that are present, in the standard order."""
    names = [c for c in COLUMNS if samples.has(c)]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([TORQUE if (c == "i" and samples.unit == "N·m") else c for c in names])
        cols = [samples[c] for c in names]
        for k in range(len(samples)):
            w.writerow(
                [
                    (f"{col[k]:.9g}" if isinstance(col[k], float | np.floating) else col[k])
                    for col in cols
                ]
            )


def read_csv(path: str | Path) -> Samples:
    """Read a sample CSV, checking every value; a bad one raises DataError naming file, row
    (1-based, counting the header as row 1) and column."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: no such file")
    with open(p, newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DataError(f"{p}: empty file") from None
        unit = "A"
        if "i" not in header and TORQUE in header:
            header[header.index(TORQUE)] = "i"
            unit = "N·m"
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise DataError(f"{p}: missing column(s) {', '.join(missing)} (header: {header})")
        idx = {c: header.index(c) for c in COLUMNS if c in header}
        raw: dict[str, list[object]] = {c: [] for c in idx}
        for rownum, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) < len(header):
                raise DataError(f"{p}: row {rownum}: {len(row)} fields, header has {len(header)}")
            for c, k in idx.items():
                text = row[k].strip()
                if c == "phase":
                    raw[c].append(text)
                    continue
                try:
                    v = int(text) if c == "joint" else float(text)
                except ValueError:
                    raise DataError(
                        f"{p}: row {rownum}, column {c}: {text!r} is not a number"
                    ) from None
                if c != "joint" and not np.isfinite(v):
                    raise DataError(f"{p}: row {rownum}, column {c}: {text!r} is not finite")
                raw[c].append(v)
    cols = {
        c: (
            np.array(v, dtype=str)
            if c == "phase"
            else np.array(v, dtype=int if c == "joint" else float)
        )
        for c, v in raw.items()
    }
    if len(cols["t"]) == 0:
        raise DataError(f"{p}: no data rows")
    s = Samples(cols, str(p), unit=unit)
    check_time(s)
    return s


def naming(error: Exception, *files: object) -> str:
    """The error as one line that names the input: prefixed with the files when it does not
    name one (a diagnosis deep down knows the samples, not where they came from)."""
    text = " ".join(str(error).split()) or type(error).__name__
    names = [str(f) for f in files if f is not None]
    if names and not any(n in text for n in names):
        text = f"{', '.join(names)}: {text}"
    return text


def check_time(s: Samples) -> None:
    """Time must increase strictly within each joint."""
    for node in s.joints:
        rows = np.flatnonzero(s["joint"] == node)
        t = s["t"][rows]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if len(bad):
            k = rows[bad[0] + 1]
            raise DataError(
                f"{s.source}: row {k + 2}, column t: time {t[bad[0] + 1]} does not increase "
                f"(previous {t[bad[0]]}) for joint {node}"
            )


def concatenate(parts: list[Samples], gap_s: float = 1.0) -> Samples:
    """Several recordings as one, each later one shifted in time to start ``gap_s`` after the
    one before ends (a gap the derivative and the held-out blocks see as a new run)."""
    if not parts:
        raise DataError("no samples to concatenate")
    names = [c for c in parts[0].columns if all(p.has(c) for p in parts)]
    cols: dict[str, list[np.ndarray]] = {c: [] for c in names}
    offset = 0.0
    for p in parts:
        t = np.asarray(p["t"], float)
        shift = offset - (float(t.min()) if len(t) else 0.0)
        for c in names:
            cols[c].append(t + shift if c == "t" else p[c])
        if len(t):
            offset = float(t.max()) + shift + gap_s
    return Samples(
        {c: np.concatenate(v) for c, v in cols.items()}, " + ".join(p.source for p in parts)
    )
