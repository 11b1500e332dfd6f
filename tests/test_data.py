"""The sample CSV: round trip and clear errors naming file, row and column."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_py.data import DataError, Samples, read_csv, write_csv


def _samples(n: int = 10) -> Samples:
    t = np.arange(n) * 0.001
    return Samples(
        {
            "t": t,
            "joint": np.ones(n, int),
            "q": np.sin(t),
            "qd": np.cos(t),
            "i": 0.1 * t,
            "phase": np.array(["excite"] * n),
        }
    )


def test_round_trip(tmp_path) -> None:
    p = tmp_path / "d.csv"
    write_csv(p, _samples())
    back = read_csv(p)
    assert np.allclose(back["q"], _samples()["q"])
    assert list(back["phase"]) == ["excite"] * 10


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda lines: [lines[0].replace(",i,", ",x,")] + lines[1:], "missing column"),
        (
            lambda lines: lines[:3] + [lines[3].replace(lines[3].split(",")[2], "nan")] + lines[4:],
            "row 4, column q",
        ),
        (lambda lines: lines[:5] + [lines[2]] + lines[6:], "row 6, column t"),
        (lambda lines: lines[:2] + ["0.5,1,abc,0,0,x"] + lines[3:], "row 3, column q"),
    ],
)
def test_bad_input_names_file_row_and_column(tmp_path, edit, message) -> None:
    p = tmp_path / "d.csv"
    write_csv(p, _samples())
    lines = p.read_text().splitlines()
    p.write_text("\n".join(edit(lines)) + "\n")
    with pytest.raises(DataError, match=message) as e:
        read_csv(p)
    assert "d.csv" in str(e.value)
