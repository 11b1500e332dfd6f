"""Inputs of the diagnosis: bus captures decoded with the DBC, the zero-phase acceleration,
held-out folds of contiguous chunks and the spatial spectrum."""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_py.data.capture import read_capture, read_samples
from firmware_py.data.derivative import acceleration
from firmware_py.data.samples import DataError
from firmware_py.diagnosis.spectrum import spatial_spectrum
from firmware_py.estimation.blocks import block_bounds, block_index, held_out_blocks
from firmware_py.estimation.solver import BlockGram
from firmware_py.protocol import FrameKind, default_codec

N = 400


def _frames(skip_encoder: int | None = None, bad_dlc_at: int | None = None) -> list[can.Message]:
    """Two joints at 1 kHz: setpoint, then encoder and current frames, as the bus carries."""
    codec = default_codec()
    out = []
    for k in range(N):
        t = 1000.0 + k * 1e-3
        for node in (1, 2):
            q = 0.1 * node + 0.5 * math.sin(2 * math.pi * 0.5 * t)
            qd = 0.5 * 2 * math.pi * 0.5 * math.cos(2 * math.pi * 0.5 * t)
            sp = codec.setpoint(node, current=0.3 * node, mode=1, counter=k)
            sp.timestamp = t
            out.append(sp)
            if skip_encoder != k:
                e = codec.message(
                    FrameKind.ENCODER, node, t + 0.0002, position=q, velocity=qd, counter=k % 256
                )
                out.append(e)
            c = codec.message(
                FrameKind.CURRENT,
                node,
                t + 0.0003,
                current=0.25 * node + 0.001 * k,
                bus_voltage=24.0,
                temperature=30.0 + node,
                counter=k % 256,
            )
            if bad_dlc_at == k and node == 1:
                c = can.Message(
                    arbitration_id=c.arbitration_id,
                    data=bytes(c.data[:5]),
                    is_extended_id=False,
                    timestamp=c.timestamp,
                )
            out.append(c)
    return out


def _write(path: Path, msgs: list[can.Message]) -> None:
    with can.Logger(str(path)) as log:
        for m in msgs:
            log(m)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_capture_decodes_every_joint(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"cap{suffix}"
    _write(path, _frames())
    s = read_samples(path)
    assert s.joints == [1, 2]
    j2 = s.joint(2)
    assert len(j2) == N
    np.testing.assert_allclose(j2["i"], 0.5 + 0.001 * np.arange(N), atol=1e-9)
    np.testing.assert_allclose(j2["i_cmd"], 0.6, atol=1e-9)
    np.testing.assert_allclose(j2["temp"], 32.0, atol=1e-9)
    t = j2["t"] - j2["t"][0]
    q_expected = 0.2 + 0.5 * np.sin(2 * math.pi * 0.5 * (1000.0 + np.arange(N) * 1e-3))
    np.testing.assert_allclose(j2["q"], q_expected, atol=2e-7)
    assert np.all(np.diff(t) > 0)


def test_capture_counts_bad_and_lost_frames(tmp_path: Path) -> None:
    path = tmp_path / "bad.log"
    _write(path, _frames(skip_encoder=100, bad_dlc_at=200))
    s = read_capture(path)
    notes = " | ".join(s.notes)
    assert "dlc 1" in notes
    assert "Encoder_J1 1" in notes and "Encoder_J2 1" in notes
    assert "Current_J1 1" in notes  # the bad-DLC frame leaves a gap in its counter
    # neither the bad Current frame nor the one whose Encoder frame was lost becomes a sample
    assert "2 Current frames without an Encoder frame" in notes  # k = 100 on both joints
    assert len(s.joint(1)) == N - 2
    assert len(s.joint(2)) == N - 1


def test_capture_with_no_usable_joint_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "empty.log"
    _write(path, [can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False)])
    with pytest.raises(DataError, match="no joint has both"):
        read_capture(path)


def test_acceleration_is_zero_phase() -> None:
    t = np.arange(5000) / 1000.0
    w = 2 * math.pi * 1.5
    qd = np.sin(w * t) + 0.002 * np.random.default_rng(0).standard_normal(len(t))
    qdd = acceleration(t, qd)
    inner = slice(500, -500)
    truth = w * np.cos(w * t)
    # no lag: the estimate matches the true derivative, not a shifted copy
    assert np.max(np.abs(qdd[inner] - truth[inner])) < 0.02 * w
    lag = np.argmax(np.correlate(qdd[inner], truth[inner], "full")) - (len(truth[inner]) - 1)
    assert lag == 0


def test_acceleration_does_not_smear_across_a_gap() -> None:
    t = np.concatenate([np.arange(1000), 5000 + np.arange(1000)]) / 1000.0
    qd = np.concatenate([np.zeros(1000), np.ones(1000)])
    qdd = acceleration(t, qd)
    assert np.max(np.abs(qdd)) < 1e-9


def test_blocks_are_contiguous_and_cover_everything() -> None:
    bounds = block_bounds(1003, 10)
    idx = block_index(1003, bounds)
    assert len(bounds) == 10
    assert np.all(np.diff(idx) >= 0) and idx[0] == 0 and idx[-1] == 9
    assert sum(b.stop - b.start for b in bounds) == 1003
    with pytest.raises(ValueError):
        block_bounds(10, 10)


def test_folds_are_chunks_spread_over_the_whole_record() -> None:
    blocks = held_out_blocks(100_003, 10)
    assert len(blocks) == 40 and blocks.n_folds == 10
    idx = block_index(100_003, blocks)
    assert np.all(np.diff(idx) >= 0) and sum(c.stop - c.start for c in blocks) == 100_003
    for f in range(10):  # every fold holds a chunk in each quarter of the record
        mids = [(c.start + c.stop) / 2 for c, g in zip(blocks, blocks.fold, strict=True) if g == f]
        assert [int(4 * m / 100_003) for m in mids] == [0, 1, 2, 3]
    assert len(blocks.time_blocks()) == 10
    short = held_out_blocks(500, 10)  # 500 rows: 2 chunks of 25 per fold, not 4 of 12
    assert len(short) == 20 and min(c.stop - c.start for c in short) >= 20


def test_a_fold_is_scored_by_the_fit_on_the_other_folds() -> None:
    """Held-out SSE of each chunk equals a plain least-squares fit on every row outside its
    fold, evaluated on the chunk's rows."""
    rng = np.random.default_rng(5)
    n = 4000
    x = np.column_stack([np.ones(n), np.linspace(-1, 1, n) ** 3, rng.standard_normal(n)])
    y = x @ np.array([0.3, 2.0, -0.5]) + 0.1 * rng.standard_normal(n)
    blocks = held_out_blocks(n, 5)
    gram = BlockGram.build(x, y, blocks)
    got = gram.heldout_sse()
    fold_of_row = blocks.fold[block_index(n, blocks)]
    for b, c in enumerate(blocks):
        train = fold_of_row != blocks.fold[b]
        theta, *_ = np.linalg.lstsq(x[train], y[train], rcond=None)
        want = float(np.sum((y[c] - x[c] @ theta) ** 2))
        assert got[b] == pytest.approx(want, rel=1e-6)


def test_spatial_spectrum_finds_a_period_in_cycles_per_revolution() -> None:
    rng = np.random.default_rng(2)
    q = np.cumsum(np.full(200_000, 2e-5)) + 0.1 * np.sin(np.arange(200_000) / 5e4)
    r = 0.02 * np.sin(1234.0 * q) + 0.02 * rng.standard_normal(len(q))
    spec = spatial_spectrum(q, r)
    c, ratio = spec.peak()
    assert c == pytest.approx(1234.0, abs=spec.resolution)
    assert ratio > 25
    assert spec.max_cycles > 1234.0


@pytest.mark.slow
def test_one_experiment_log_and_csv_give_one_verdict(tmp_path: Path) -> None:
    """Issue 8: a lock-step capture is stamped with simulated time, so the candump .log and the
    decoded .csv of one `identify excite --sim` run give the same verdict and noise floor."""
    from firmware_py.cli.main import main
    from firmware_py.data.capture import read_samples
    from firmware_py.diagnosis.diagnose import diagnose

    out = tmp_path / "run"
    args = ["identify", "excite", "--sim", "--scenario", "teo_shoulder", "--seconds", "12"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    log, csv = out / "excite.log", out / "excite.csv"
    t = read_samples(log)["t"]
    assert float(np.max(np.diff(t))) < 0.0015  # simulated 1 kHz: no wall-clock gaps
    base = ["offset", "gravity", "coulomb", "viscous"]
    a, b = diagnose(read_samples(log), base), diagnose(read_samples(csv), base)
    assert a.verdict == b.verdict, (a.summary(), b.summary())
    assert a.noise_floor == pytest.approx(b.noise_floor, rel=0.05)


def test_ig_trial_grams_equal_fresh_builds_bit_for_bit() -> None:
    """The ig-start search rewrites a few columns of one design between builds and keeps the
    rest's squares and scaled values: each build equals ``BlockGram.build`` on that matrix."""
    from firmware_py.estimation.solver import BlockGram, _Trials

    rng = np.random.default_rng(4)
    n = 3001
    x = rng.standard_normal((n, 7)) * np.array([1.0, 1e-3, 5.0, 1.0, 2.0, 1e4, 0.5])
    x[:, 3] = 0.0  # an unexcited column keeps scale 1
    y = rng.standard_normal(n)
    bounds = [slice(k * n // 5, (k + 1) * n // 5) for k in range(5)]
    changing = [slice(1, 3), slice(6, 7)]
    trials = _Trials(x, y, bounds, changing)
    for k in range(4):
        if k:
            x[:, 1:3] = rng.standard_normal((n, 2)) * 10.0**k
            x[:, 6] = np.sin(np.arange(n) * k)
        got, want = trials.build(), BlockGram.build(x, y, bounds)
        for name in ("gram", "xty", "yty", "counts", "scale"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), (k, name)
