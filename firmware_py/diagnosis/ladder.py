"""The ladder: every version of a model scored on the same data, to watch the error fall.

Each version's structure is refitted on training blocks and scored on held-out blocks (its shape
parameters kept), and its coefficients as stored are scored as they stand. ΔBIC between
consecutive versions uses one effective sample size, from the residual of the last version.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from firmware_py.data.samples import Samples
from firmware_py.diagnosis.diagnose import analysis_selection, diagnose
from firmware_py.estimation.blocks import CHUNKS_PER_FOLD
from firmware_py.estimation.gate import delta_bic
from firmware_py.estimation.noise import effective_samples
from firmware_py.estimation.selection import REST_SPEED
from firmware_py.fileio import atomic_path
from firmware_py.model.file import ModelFile


@dataclass
class Rung:
    version: int
    terms: list[str]
    note: str
    n_coefs: int
    rms: float
    heldout_rms: float
    fit_percent: float
    as_stands_rms: float
    recorded_heldout_rms: float | None
    delta_bic: float  # against the previous rung (0 for the first)
    change: str = ""  # against the previous rung: "+stribeck", "−cogging", "refit", "first"

    def as_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def ladder(
    samples: Samples,
    mf: ModelFile,
    joint: int | None = None,
    rest_speed: float = REST_SPEED,
    chunks_per_fold: int = CHUNKS_PER_FOLD,
) -> tuple[int, list[Rung], float]:
    """(joint, rungs, noise floor) for every version of ``joint`` in the file, each scored on
    held-out folds as ``diagnose`` scores (``chunks_per_fold`` as there)."""
    if joint is None:
        joint = next(iter(mf.joints)) if len(mf.joints) == 1 else None
    if joint is None:
        raise ValueError(f"the model file has joints {sorted(mf.joints)}: say which with --joint")
    versions = mf.versions(joint) or []
    if not versions:
        raise ValueError(f"the model file has no history for joint {joint}")
    # one footing for every version: the rows and the velocity the newest version gets
    sel = analysis_selection(
        samples, versions[-1].model, joint if joint in samples.joints else None, rest_speed
    )
    node, y = sel.joint, sel.y[sel.rows]
    results = [
        diagnose(
            samples,
            v.model,
            node,
            candidates=(),
            rest_speed=rest_speed,
            velocity_source=sel.velocity,
            chunks_per_fold=chunks_per_fold,
        )
        for v in versions
    ]
    last = results[-1]
    n_eff = effective_samples(last.residual) if last.measured is not None else float(len(y))
    floor = last.noise_floor
    rungs: list[Rung] = []
    prev: tuple[float, int] | None = None
    prev_terms: list[str] | None = None
    for v, r in zip(versions, results, strict=True):
        change = _change(prev_terms, v.model.effects)
        prev_terms = v.model.effects
        k = sum(len(t.coef_names) for t in v.model.terms)
        sse = r.base.rms**2 * len(y)
        pred = v.model.predict(sel.state)[sel.rows]
        dbic = 0.0
        if prev is not None:
            dbic = delta_bic(prev[0], sse, k - prev[1], n_eff)
        prev = (sse, k)
        rungs.append(
            Rung(
                version=v.version,
                terms=v.model.effects,
                note=v.note,
                n_coefs=k,
                rms=r.base.rms,
                heldout_rms=r.base.heldout_rms,
                fit_percent=r.base.fit_percent,
                as_stands_rms=float(np.sqrt(np.mean((y - pred) ** 2))),
                recorded_heldout_rms=v.heldout_rms_A,
                delta_bic=dbic,
                change=change,
            )
        )
    return node, rungs, floor


def _change(before: list[str] | None, after: list[str]) -> str:
    """What a version changed: terms added (+), removed (−), or the same terms refitted."""
    if before is None:
        return "first"
    added = [e for e in after if e not in before]
    removed = [e for e in before if e not in after]
    parts = [f"+{e}" for e in added] + [f"−{e}" for e in removed]
    return " ".join(parts) if parts else "refit"


def ladder_table(rungs: list[Rung], floor: float, unit: str = "A") -> str:
    """The versions, one line each; ``unit`` of the data ("A", or "N·m" for torque data)."""
    lines = [
        f"{'ver':>4} {'held-out RMS':>13} {'fit %':>7} {'ΔBIC':>10} {'as stored':>10}  "
        f"{'change':<18} terms",
    ]
    for r in rungs:
        lines.append(
            f"v{r.version:<3} {r.heldout_rms:11.4g} {unit:<3} {r.fit_percent:5.1f} "
            f"{r.delta_bic:10.1f} {r.as_stands_rms:8.4g} {unit:<3} {r.change:<18} "
            f"{', '.join(r.terms)}"
        )
    if rungs:
        first, lastr = rungs[0], rungs[-1]
        drop = 1 - lastr.heldout_rms / first.heldout_rms if first.heldout_rms > 0 else 0.0
        lines.append(
            f"held-out RMS {first.heldout_rms:.4g} → {lastr.heldout_rms:.4g} {unit} "
            f"({100 * drop:.0f}% lower); noise floor {floor:.4g} {unit} "
            f"({lastr.heldout_rms / floor:.2f}× the floor)"
        )
    return "\n".join(lines)


def plot_ladder(rungs: list[Rung], floor: float, path: str) -> None:
    """A PNG of the held-out error falling, version by version, against the noise floor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(rungs))
    ax.plot(x, [r.heldout_rms for r in rungs], "o-", label="held-out RMS (refitted)")
    ax.plot(x, [r.as_stands_rms for r in rungs], "s--", alpha=0.6, label="as stored")
    ax.axhline(floor, color="k", ls=":", label=f"noise floor {floor:.3g} A")
    ax.axhline(1.5 * floor, color="grey", ls=":", lw=0.8, label="1.5 × floor")
    ax.set_xticks(x, [f"v{r.version}\n{r.change}" for r in rungs])
    ax.set_ylabel("current error [A]")
    ax.set_yscale("log")
    ax.set_title("the ladder: error by model version")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
