"""The diagnosis on real measured data (``tests/data``, provenance and licence in its README).

Stäubli TX40, axis 1 (vertical: no gravity), from FIGAROH PLUS. Its authors published the
rigid-body dynamics of the whole arm plus, per axis, an offset, Coulomb and viscous friction
and the rotor inertia.

- With every axis and the arm's URDF (``tx40_arm.csv``, ``tx40.urdf``) that structure is
  expressible: ``inertia`` is the axis' row of the arm's rigid-body regressor. Issue 8's
  acceptance: following the verdicts from offset, Coulomb, viscous must end *below* the
  held-out RMS of the authors' structure; here inertia comes first, and friction rising less
  than linearly with speed (``viscous_sublinear``, which the authors' model lacks) takes it
  27% below.
- With axis 1 alone (``tx40_axis1.csv``) the other axes' coupling is not expressible: the
  verdicts reach the single-joint projection of the authors' structure and stop there, saying
  that structure is left.

PAL TIAGo, arm_1 (vertical shoulder, harmonic drive, ~100 Hz ROS log, the file holds this joint
only). The first verdict is inertia, the authors' structure: with q̈'s bandwidth searched (a few
Hz for this slow excitation) its held-out gain passes the gate. The end then *equals* the
authors' structure: issue 8's "below" is not reached on this file (what is left is a friction
memory over ~7° after reversals, longer than any pre-sliding; see docs/diagnose.md).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from firmware_py.data.samples import read_csv
from firmware_py.diagnosis.diagnose import diagnose
from firmware_py.estimation.blocks import CHUNKS_PER_FOLD
from firmware_py.model.model import JointModel

pytestmark = pytest.mark.slow
DATA = Path(__file__).parent / "data" / "staubli_tx40"
TX40 = DATA / "tx40_axis1.csv"
TX40_ARM = DATA / "tx40_arm.csv"
TX40_URDF = DATA / "tx40.urdf"
TIAGO = Path(__file__).parent / "data" / "tiago" / "tiago_arm1.csv"
AUTHORS = ["offset", "coulomb", "viscous", "inertia"]
START = ["offset", "coulomb", "viscous"]


def follow(samples, start, **kw):  # type: ignore[no-untyped-def]
    """Add each verdict until ``none``: the diagnoses, first to last."""
    steps = [diagnose(samples, start, **kw)]
    while steps[-1].verdict != "none" and len(steps) < 8:
        d = steps[-1]
        verdict = next(c for c in d.candidates if c.effect == d.verdict)
        model = JointModel([*d.fitted_base.terms, verdict.term.copy()])
        steps.append(diagnose(samples, model, **kw))
    return steps


@pytest.mark.parametrize("chunks_per_fold", [CHUNKS_PER_FOLD, 1])
def test_tx40_arm_verdicts_end_below_the_authors_structure(chunks_per_fold: int) -> None:
    """Issue 8's criterion, *below*, under the default held-out folds (chunks spread over the
    record); and the margin this test was written with (20%; 27% was measured) under the
    scoring it was measured on, one contiguous block per fold. The folds score the authors'
    36-column structure better (it no longer extrapolates to the record's ends: 2.82 against
    3.08 N·m) and the end a little worse (2.32 against 2.26): 18% below there."""
    s = read_csv(TX40_ARM)
    kw = {"joint": 1, "urdf": TX40_URDF, "chunks_per_fold": chunks_per_fold}
    authors = diagnose(s, AUTHORS, candidates=(), **kw).base.heldout_rms
    steps = follow(s, START, **kw)
    verdicts = [d.verdict for d in steps]
    # what the authors' model lacks: friction rising less than linearly with speed
    assert verdicts == ["inertia", "viscous_sublinear", "none"], steps[-1].summary()
    end = steps[-1].base.heldout_rms
    margin = 0.8 if chunks_per_fold == 1 else 1.0
    assert end < margin * authors, f"{verdicts}: ends at {end:.4g}, authors' {authors:.4g}"
    film = steps[-1].fitted_base.term("viscous_sublinear")
    assert film is not None and film.coefs[0] > 0 and 0.5 < film.hyper["power"] < 0.95


def test_tx40_axis1_alone_reaches_the_authors_projection_and_says_what_is_left() -> None:
    s = read_csv(TX40)
    authors = diagnose(s, AUTHORS, candidates=()).base.heldout_rms
    steps = follow(s, START)
    assert [d.verdict for d in steps] == ["inertia", "none"], steps[-1].summary()
    end = steps[-1]
    assert end.base.heldout_rms == pytest.approx(authors, rel=0.01)
    assert end.base.heldout_rms < 0.35 * steps[0].base.heldout_rms
    assert "structure is left" in end.summary()


def test_tiago_first_verdict_is_inertia_and_the_end_is_the_authors_structure() -> None:
    s = read_csv(TIAGO)
    steps = follow(s, START)
    assert [d.verdict for d in steps] == ["inertia", "none"], steps[-1].summary()
    inertia = steps[-1].fitted_base.term("inertia")
    assert inertia is not None
    cutoff = inertia.hyper["qdd_cutoff_hz"]
    assert 1.0 <= cutoff < 10.0  # slow excitation: q̈ is noise above a few hertz
    # the authors' structure scored fairly: with the same q̈ as the ladder's inertia
    authors_model = JointModel.from_effects(AUTHORS)
    authors_model.term("inertia").hyper["qdd_cutoff_hz"] = cutoff  # type: ignore[union-attr]
    authors = diagnose(s, authors_model, candidates=()).base.heldout_rms
    assert steps[-1].base.heldout_rms <= 1.001 * authors


def test_arm_data_must_hold_every_joint_of_the_urdf() -> None:
    from firmware_py.data.samples import DataError

    with pytest.raises(DataError, match="needs joints"):
        diagnose(read_csv(TX40), START, joint=1, urdf=TX40_URDF)


def test_tx40_arm_add_it_and_watch_the_error_fall(tmp_path: Path) -> None:
    """The user's loop through the commands: fit with the URDF, add the verdict shaped from
    the data, refit (the model file names its URDF, so no --urdf again), compare. The error
    falls under the default held-out folds (18%) and by the margin this test was written with
    under the scoring that margin was measured on, one block per fold (27%; see the ladder
    test above)."""
    import json

    from firmware_py.cli.main import main
    from firmware_py.model.file import ModelFile

    model = tmp_path / "tx40.toml"
    data, urdf = str(TX40_ARM), str(TX40_URDF)
    terms = ",".join(AUTHORS)
    assert (
        main(["fit", data, "--joint", "1", "--terms", terms, "--urdf", urdf, "--out", str(model)])
        == 0
    )
    assert ModelFile.load(model).joint(1).urdf == urdf
    assert (
        main(
            [
                "model",
                "add",
                "viscous_sublinear",
                "--model",
                str(model),
                "--joint",
                "1",
                "--data",
                data,
            ]
        )
        == 0
    )
    assert main(["fit", data, "--joint", "1", "--model", str(model), "--out", str(model)]) == 0
    out = tmp_path / "ladder.json"
    plot = tmp_path / "ladder" / "ladder.png"  # compare --out DIR: ladder.png in it
    rc = main(
        [
            "compare",
            data,
            "--model",
            str(model),
            "--joint",
            "1",
            "--json",
            str(out),
            "--out",
            str(plot.parent),
        ]
    )
    assert rc == 0
    rungs = json.loads(out.read_text())["versions"]
    assert [r["change"] for r in rungs] == ["first", "+viscous_sublinear", "refit"]
    assert rungs[-1]["heldout_rms"] < rungs[0]["heldout_rms"]
    assert plot.stat().st_size > 0
    blocked = tmp_path / "blocked.json"
    args = ["compare", data, "--model", str(model), "--joint", "1", "--json", str(blocked)]
    assert main([*args, "--no-plot", "--chunks-per-fold", "1"]) == 0
    rungs = json.loads(blocked.read_text())["versions"]
    assert rungs[-1]["heldout_rms"] < 0.8 * rungs[0]["heldout_rms"]
