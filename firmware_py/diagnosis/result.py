"""What a diagnosis returns: the base model's score, each candidate's evidence, the verdict.

Plain data with ``as_json`` (the ``--json`` document) and ``summary`` (the printout), so the
pipeline (``firmware_py.diagnosis.diagnose``), the report, the ladder and the CLI share one
vocabulary of results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_py.diagnosis.regimes import Regime, worst_per_axis
from firmware_py.diagnosis.shortfall import Shortfall
from firmware_py.diagnosis.spectrum import SpatialSpectrum
from firmware_py.estimation.gate import (
    BIC_THRESHOLD,
    CONSISTENT_BLOCKS,
    MIN_HELDOUT_GAIN,
    SMALL_HELDOUT_GAIN,
)
from firmware_py.model.model import JointModel
from firmware_py.model.terms import Term


@dataclass
class Candidate:
    effect: str
    heldout_rms: float
    heldout_gain: float
    delta_bic: float
    significant: bool
    params: dict[str, float]
    evidence: str
    err: float  # share of the base residual variance this term explains (in-sample)
    blocks_better: int
    term: Term
    unphysical: str = ""  # passed the gate, but the fit is not that effect (why)

    def as_json(self) -> dict[str, Any]:
        return {
            "unphysical": self.unphysical,
            "effect": self.effect,
            "heldout_rms": self.heldout_rms,
            "heldout_gain": self.heldout_gain,
            "delta_bic": self.delta_bic,
            "significant": self.significant,
            "params": self.params,
            "err": self.err,
            "blocks_better": self.blocks_better,
            "evidence": self.evidence,
        }


@dataclass
class BaseScore:
    terms: list[str]
    rms: float  # in-sample, fitted on every block
    heldout_rms: float
    fit_percent: float  # held-out (1 − NRMSE)·100
    params: dict[str, float]

    def as_json(self) -> dict[str, Any]:
        return {
            "terms": self.terms,
            "rms": self.rms,
            "heldout_rms": self.heldout_rms,
            "fit_percent": self.fit_percent,
            "params": self.params,
        }


@dataclass
class Diagnosis:
    joint: int
    samples: int
    base: BaseScore
    noise_floor: float
    n_eff: float
    where: list[Regime]
    candidates: list[Candidate]
    verdict: str
    warnings: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    as_stands: dict[str, float] | None = None
    then: list[str] = field(default_factory=list)
    cogging_peak: dict[str, float] = field(default_factory=dict)
    shortfall: Shortfall | None = None  # i_cmd − i against a voltage limit, when i_cmd is there
    # arrays for the report (not serialised)
    t: np.ndarray | None = None
    measured: np.ndarray | None = None
    predicted: np.ndarray | None = None
    state: dict[str, np.ndarray] = field(default_factory=dict)
    ig: np.ndarray | None = None
    spectrum: SpatialSpectrum | None = None
    fitted_base: JointModel | None = None
    unit: str = "A"  # of the measured column: "A", or "N·m" for data measured as torque

    @property
    def residual(self) -> np.ndarray:
        assert self.measured is not None and self.predicted is not None
        return self.measured - self.predicted

    def as_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "joint": self.joint,
            "samples": self.samples,
            "base": self.base.as_json(),
            "noise_floor": self.noise_floor,
            "n_eff": self.n_eff,
            "where": [w.as_json() for w in self.where],
            "candidates": [c.as_json() for c in self.candidates],
            "verdict": self.verdict,
            "unit": self.unit,
            "then": self.then,
            "warnings": self.warnings,
            "skipped": self.skipped,
        }
        if self.as_stands is not None:
            d["as_stands"] = self.as_stands
        if self.cogging_peak:
            d["spatial_peak"] = self.cogging_peak
        if self.shortfall is not None:
            d["drive_shortfall"] = self.shortfall.as_json()
        return d

    def _left_over(self) -> str:
        """After a `none`: say whether structure is left that the vocabulary cannot express."""
        if not (self.noise_floor > 0 and math.isfinite(self.noise_floor)):
            return ""
        ratio = self.base.heldout_rms / self.noise_floor
        refused = [c for c in self.candidates if c.unphysical]
        if refused:
            best = refused[0]
            return (
                f"; but {best.effect}'s columns would take the held-out RMS down "
                f"{100 * best.heldout_gain:.0f}%, and that fit is not {best.effect} "
                f"({best.unphysical}): structure is left that no effect of the vocabulary "
                f"expresses ({ratio:.2g}× the noise floor; see the where-report)"
            )
        if ratio <= 1.5:
            return f", and the model is at the noise ({ratio:.2g}× the floor)"
        return (
            f"; but the held-out RMS is {ratio:.2g}× the noise floor: structure is left that "
            "no effect of the vocabulary expresses (see the where-report)"
        )

    def summary(self) -> str:
        """The printout: plain words, worst first."""
        b = self.base
        u = self.unit
        lines = [
            f"joint {self.joint}: {self.samples} samples, base model {', '.join(b.terms)}",
            f"  RMS {b.rms:.4g} {u} (in-sample), held-out RMS {b.heldout_rms:.4g} {u}, "
            f"fit {b.fit_percent:.1f}% (held-out); noise floor {self.noise_floor:.4g} {u}",
        ]
        if self.as_stands is not None:
            lines.append(
                f"  the model as it stands (no refit): RMS {self.as_stands['rms']:.4g} {u}, "
                f"fit {self.as_stands['fit_percent']:.1f}%"
            )
        lines.append("where it fails (held-out residual, worst regime per axis):")
        for g in worst_per_axis(self.where)[:6]:
            lines.append(f"  {g.axis:<9} {g.sentence(u)}")
        lines.append("candidates (ranked by held-out RMS):")
        for c in self.candidates:
            mark = "*" if c.significant else " "
            lines.append(f" {mark} {c.evidence}")
        for e, why in self.skipped.items():
            lines.append(f"   {e}: not tried ({why})")
        if self.shortfall is not None:
            lines.append(f"drive: {self.shortfall.sentence()}")
        lines += [f"warning: {w}" for w in self.warnings]
        if self.verdict == "none":
            lines.append(
                "verdict: none — no candidate passes the gate (held-out gain ≥ "
                f"{100 * MIN_HELDOUT_GAIN:.0f}%, or ≥ {100 * SMALL_HELDOUT_GAIN:.0f}% on "
                f"{100 * CONSISTENT_BLOCKS:.0f}% of the chunks, and ΔBIC < {BIC_THRESHOLD:g}); "
                "nothing to add"
                f"{self._left_over()}"
            )
        else:
            top = next(c for c in self.candidates if c.effect == self.verdict)
            lines.append(
                f"verdict: {self.verdict} — add it: held-out RMS {b.heldout_rms:.4g} → "
                f"{top.heldout_rms:.4g} {u} ({100 * top.heldout_gain:.0f}% lower)"
            )
            if self.then:
                lines.append(f"  still significant once it is in: {', '.join(self.then)}")
        return "\n".join(lines)
