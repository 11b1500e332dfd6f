"""The model file: versioned, human-readable TOML that the daemon loads with ``--model``.

Every change (a fit, an added term) appends a version to ``history`` holding a full snapshot of
the joint's terms, the data it was fitted on and its held-out RMS, so ``compare`` can score
every version on new data and show the error falling.
"""

from __future__ import annotations

import datetime as dt
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from firmware_py.fileio import write_atomic
from firmware_py.model.model import JointModel

FORMAT = "firmware_py.model"
FORMAT_VERSION = 1


class ModelFileError(ValueError):
    """A model file that cannot be read; the message names the file and the problem."""


@dataclass
class Version:
    version: int
    joint: int
    note: str
    model: JointModel
    data: list[str] = field(default_factory=list)
    heldout_rms_A: float | None = None
    fit_percent: float | None = None
    created: str = ""

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "version": self.version,
            "joint": self.joint,
            "created": self.created,
            "note": self.note,
            "terms": self.model.effects,
            "data": list(self.data),
        }
        if self.heldout_rms_A is not None:
            d["heldout_rms_A"] = float(self.heldout_rms_A)
        if self.fit_percent is not None:
            d["fit_percent"] = float(self.fit_percent)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Version:
        return cls(
            version=int(d["version"]),
            joint=int(d["joint"]),
            note=str(d.get("note", "")),
            model=JointModel.from_dict(d.get("model", {})),
            data=list(d.get("data", [])),
            heldout_rms_A=d.get("heldout_rms_A"),
            fit_percent=d.get("fit_percent"),
            created=str(d.get("created", "")),
        )


@dataclass
class ModelFile:
    """Per-joint models (node number -> JointModel) and the history of versions."""

    joints: dict[int, JointModel] = field(default_factory=dict)
    history: list[Version] = field(default_factory=list)
    comment: str = ""

    def joint(self, node: int | None = None) -> JointModel:
        """The model of ``node``; with None, the only joint in the file."""
        if node is None:
            if len(self.joints) != 1:
                raise ModelFileError(
                    f"the file has joints {sorted(self.joints)}: say which with --joint"
                )
            return next(iter(self.joints.values()))
        if node not in self.joints:
            raise ModelFileError(f"no joint {node} in the model file (has {sorted(self.joints)})")
        return self.joints[node]

    def record(
        self,
        node: int,
        note: str,
        data: list[str] | None = None,
        heldout_rms_A: float | None = None,
        fit_percent: float | None = None,
    ) -> Version:
        """Append a snapshot of joint ``node`` as the next version."""
        v = Version(
            version=(self.history[-1].version + 1) if self.history else 1,
            joint=node,
            note=note,
            model=self.joints[node].copy(),
            data=list(data or []),
            heldout_rms_A=heldout_rms_A,
            fit_percent=fit_percent,
            created=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        )
        self.history.append(v)
        return v

    def versions(self, node: int) -> list[Version]:
        return [v for v in self.history if v.joint == node]

    # --- I/O ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION}
        if self.comment:
            d["comment"] = self.comment
        d["version"] = self.history[-1].version if self.history else 0
        d["joints"] = {str(n): m.to_dict() for n, m in sorted(self.joints.items())}
        d["history"] = [v.to_dict() for v in self.history]
        return d

    def save(self, path: str | Path) -> None:
        header = (
            "# firmware_py compensation model. Currents in A, angles in rad, velocities in\n"
            "# rad/s, temperatures in degC; units are in the coefficient names.\n"
            "# [joints.N] is what the daemon runs; [[history]] keeps every version.\n"
        )
        write_atomic(path, header + tomli_w.dumps(self.to_dict()))  # all or nothing

    @classmethod
    def load(cls, path: str | Path) -> ModelFile:
        p = Path(path)
        try:
            d = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ModelFileError(f"{p}: no such model file") from None
        except tomllib.TOMLDecodeError as e:
            raise ModelFileError(f"{p}: not valid TOML: {e}") from None
        if d.get("format") != FORMAT:
            raise ModelFileError(f"{p}: not a firmware_py model file (format = {FORMAT!r} missing)")
        try:
            joints = {int(n): JointModel.from_dict(m) for n, m in d.get("joints", {}).items()}
            history = [Version.from_dict(v) for v in d.get("history", [])]
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
            # (OverflowError: an inf where an integer belongs, e.g. a version)
            raise ModelFileError(f"{p}: {e}") from None
        for n, m in sorted(joints.items()):
            _check_finite(p, f"joint {n}", m)
        for v in history:
            _check_finite(p, f"history version {v.version} (joint {v.joint})", v.model)
        return cls(joints=joints, history=history, comment=str(d.get("comment", "")))


def _check_finite(path: Path, where: str, model: JointModel) -> None:
    """A NaN or infinite coefficient would become a NaN current: refuse the file, naming it."""
    for t in model.terms:
        for name, c in zip(t.coef_names, t.coefs, strict=True):
            if not math.isfinite(float(c)):
                raise ModelFileError(
                    f"{path}: {where}: term {t.effect}: {name} = {c} is not finite"
                )
        for name, h in t.hyper.items():
            if not math.isfinite(float(h)):
                raise ModelFileError(
                    f"{path}: {where}: term {t.effect}: {name} = {h} is not finite"
                )
