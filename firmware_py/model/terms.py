"""Compensation terms: each is a small physical effect, linear in its coefficients.

A term maps the joint state to a current [A]: ``current = regressors(state) @ coefs``. The same
term serves three users: the control loop (``value``, scalar, fast), the fit (``regressors``,
vectorised) and the diagnosis (``effect``, ``group`` and ``signature`` say what it is).
Nonlinear shape parameters (a Stribeck velocity, a cogging period) are ``hyper`` and are
searched outside the linear fit, within ``hyper_bounds``.

State arrays (all numpy, same length): q [rad], qd [rad/s], qdd [rad/s²], temp [°C],
ig [A] (the model's gravity current at q, filled in by the model), i_cmd [A] (may be absent).

Friction terms are the PHYSICAL law: sign(q̇), a true step at q̇ = 0 (``friction_sign``). The
anti-chatter shaping of the *command* (tanh width, deadband, velocity low-pass) is not a law of
the joint; it lives once, in the controller (``firmware_py.control.shaping``), configured in the
robot config. A fitted regressor that carried the shaping would bias every friction fit.
At q̇ = 0 exactly the sign is 0: a joint at rest has indeterminate static friction, and the
fit and the diagnosis leave such samples out (``firmware_py.estimation.selection``).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar

import numpy as np

State = Mapping[str, np.ndarray]

LEGACY_HYPER = ("smooth_rad_s",)  # old model files carried the command shaping per term


class Group(StrEnum):
    """How a term enters the command: I_cmd = static + gravity + ξ·friction + electrical."""

    STATIC = "static"  # offsets and position ripple: always compensated (except mode off)
    GRAVITY = "gravity"
    FRICTION = "friction"  # scaled by ξ in lfzg, full in zfzg, absent in gravity mode
    ELECTRICAL = "electrical"  # back-EMF: compensated with friction
    INERTIA = "inertia"  # explains measurements, never commanded (ZFZG leaves inertia)


@dataclass(frozen=True)
class Signature:
    """Where an effect lives, for the diagnosis: the axis its experiment varies (a candidate's
    "tell X and Y apart" names the experiments of both axes)."""

    axis: str  # "qd", "q", "temp", "qdd", "i_cmd", "none"


def friction_sign(v: np.ndarray) -> np.ndarray:
    """sign(v): the direction friction opposes, a true step (0 at rest)."""
    return np.sign(np.asarray(v, float))


def sgn(v: float) -> float:
    """Scalar sign for the loop's hot path."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@dataclass
class Term:
    """Base class. Subclasses set ``effect``, ``group``, ``coef_names`` and implement
    ``regressors`` (vectorised) and ``value`` (scalar, for the loop)."""

    coefs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    hyper: dict[str, float] = field(default_factory=dict)

    effect: ClassVar[str] = ""
    group: ClassVar[Group] = Group.FRICTION
    signature: ClassVar[Signature] = Signature("none")
    needs: ClassVar[tuple[str, ...]] = ("qd",)
    uses_ig: ClassVar[bool] = False  # sees the model's own gravity current (refit in passes)
    path_dependent: ClassVar[bool] = False  # has memory along q: regressors need every row
    default_hyper: ClassVar[dict[str, float]] = {}
    hyper_bounds: ClassVar[dict[str, tuple[float, float]]] = {}

    def __post_init__(self) -> None:
        hyper = {k: v for k, v in self.hyper.items() if k not in LEGACY_HYPER}
        self.hyper = {**self.default_hyper, **hyper}
        n = len(self.coef_names)
        self.coefs = np.zeros(n) if len(self.coefs) == 0 else np.asarray(self.coefs, float)
        if self.coefs.shape != (n,):
            raise ValueError(f"{self.effect}: expected {n} coefficients {self.coef_names}")

    @property
    def coef_names(self) -> tuple[str, ...]:
        raise NotImplementedError

    def regressors(self, s: State) -> np.ndarray:
        """(n, k) matrix whose columns multiply the k coefficients."""
        raise NotImplementedError

    def predict(self, s: State) -> np.ndarray:
        return self.regressors(s) @ self.coefs

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        """Scalar current for the control loop (no qdd, no i_cmd: those are not commanded)."""
        raise NotImplementedError

    # --- serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"effect": self.effect}
        d.update(self.options())
        d["coefs"] = {n: float(c) for n, c in zip(self.coef_names, self.coefs, strict=True)}
        if self.hyper:
            d["hyper"] = dict(self.hyper)
        return d

    def options(self) -> dict[str, Any]:
        """Structural options (not fitted), written to the model file."""
        return {}

    def copy(self) -> Term:
        return type(self)(**self.options(), coefs=self.coefs.copy(), hyper=dict(self.hyper))


def _qd(s: State) -> np.ndarray:
    return np.asarray(s["qd"], float)


# ---------------------------------------------------------------------------------------
@dataclass
class Offset(Term):
    """A constant current, e.g. a Hall-sensor offset."""

    effect: ClassVar[str] = "offset"
    group: ClassVar[Group] = Group.STATIC
    signature: ClassVar[Signature] = Signature("none")
    needs: ClassVar[tuple[str, ...]] = ()

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("offset_A",)

    def regressors(self, s: State) -> np.ndarray:
        return np.ones((len(s["q"]), 1))

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        return float(self.coefs[0])


@dataclass
class Gravity(Term):
    """a·cos q + b·sin q. Seed 000's Ic·cos(q − q0) and seed 001's m·g·(L/2)·sin(q) are both this
    form; ``from_ic`` and ``from_mass`` convert."""

    effect: ClassVar[str] = "gravity"
    group: ClassVar[Group] = Group.GRAVITY
    signature: ClassVar[Signature] = Signature("q")
    needs: ClassVar[tuple[str, ...]] = ("q",)

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("cos_A", "sin_A")

    @classmethod
    def from_ic(cls, ic: float, q0: float = 0.0) -> Gravity:
        """Ic·cos(q − q0): Ic is the current that holds the link level (seed 000, eq. 9)."""
        return cls(coefs=np.array([ic * math.cos(q0), ic * math.sin(q0)]))

    @classmethod
    def from_mass(
        cls, mass: float, lever: float, kt: float, ratio: float, zero: float = 0.0, g0: float = 9.81
    ) -> Gravity:
        """m·g·l·sin(q − zero) / (Kt·N): a point mass at ``lever`` (seed 001, eq. 19)."""
        a = mass * g0 * lever / (kt * ratio)
        return cls(coefs=np.array([-a * math.sin(zero), a * math.cos(zero)]))

    @property
    def ic(self) -> float:
        return float(math.hypot(*self.coefs))

    def regressors(self, s: State) -> np.ndarray:
        q = np.asarray(s["q"], float)
        return np.column_stack([np.cos(q), np.sin(q)])

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        return float(self.coefs[0] * math.cos(q) + self.coefs[1] * math.sin(q))


@dataclass
class Coulomb(Term):
    """Coulomb friction current c·sign(qd); ``directional`` fits c+ and c− apart."""

    directional: bool = False
    effect: ClassVar[str] = "coulomb"
    signature: ClassVar[Signature] = Signature("qd")

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("pos_A", "neg_A") if self.directional else ("coulomb_A",)

    def options(self) -> dict[str, Any]:
        return {"directional": self.directional}

    def regressors(self, s: State) -> np.ndarray:
        sg = friction_sign(_qd(s))
        if self.directional:
            return np.column_stack([np.maximum(sg, 0.0), np.minimum(sg, 0.0)])
        return sg[:, None]

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        sg = sgn(qd)
        if self.directional:
            return float(self.coefs[0] * max(sg, 0.0) + self.coefs[1] * min(sg, 0.0))
        return float(self.coefs[0] * sg)


@dataclass
class SpeedPolynomial(Term):
    """Friction current as a polynomial in speed, applied with the sign of qd:
    Σ p_k·|qd/v_scale|^k·sign(qd). Powers (1,) is plain viscous friction; (2, 3), i.e.
    |qd|·qd and qd³, is the nonlinear viscous rise past 30–35 °/s (seed 001); (0, 1, 2, 3)
    with a normalised speed is seed 000's eq. 18."""

    powers: tuple[int, ...] = (1,)
    v_scale: float = 1.0
    effect: ClassVar[str] = "speed_poly"
    signature: ClassVar[Signature] = Signature("qd")

    def __post_init__(self) -> None:
        self.powers = tuple(int(p) for p in self.powers)
        super().__post_init__()

    @property
    def coef_names(self) -> tuple[str, ...]:
        return tuple(f"p{p}_A" for p in self.powers)

    def options(self) -> dict[str, Any]:
        return {"powers": list(self.powers), "v_scale": self.v_scale}

    def regressors(self, s: State) -> np.ndarray:
        qd = _qd(s)
        x = np.abs(qd) / self.v_scale
        sg = friction_sign(qd)
        return np.column_stack([x**p * sg for p in self.powers])

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        x = abs(qd) / self.v_scale
        sg = sgn(qd)
        total = 0.0
        for p, c in zip(self.powers, self.coefs, strict=True):
            total += c * x**p * sg
        return float(total)


@dataclass
class Viscous(SpeedPolynomial):
    """Linear viscous friction current, Fv·qd."""

    effect: ClassVar[str] = "viscous"


@dataclass
class ViscousNonlinear(SpeedPolynomial):
    """|qd|·qd and qd³: friction that rises faster than linear at speed (seed 001's failure).
    With a knee speed k > 0 the powers are of max(|qd| − k, 0): losses that set in only past
    the knee (seed 001 sees the model fail above 30–35 °/s); k = 0 is the plain polynomial."""

    powers: tuple[int, ...] = (2, 3)
    effect: ClassVar[str] = "viscous_nonlinear"
    signature: ClassVar[Signature] = Signature("qd")
    default_hyper: ClassVar[dict[str, float]] = {
        "knee_rad_s": 0.0,
    }

    def regressors(self, s: State) -> np.ndarray:
        qd = _qd(s)
        x = np.maximum(np.abs(qd) - self.hyper["knee_rad_s"], 0.0) / self.v_scale
        return np.column_stack([x**p * np.sign(qd) for p in self.powers])

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        x = max(abs(qd) - self.hyper["knee_rad_s"], 0.0) / self.v_scale
        sg = math.copysign(1.0, qd) if qd else 0.0
        return float(sum(c * x**p * sg for p, c in zip(self.powers, self.coefs, strict=True)))


@dataclass
class ViscousSublinear(Term):
    """c·|qd|^p·sign(qd) with 0 < p < 1: friction rising less than linearly with speed. In a
    lubricated contact (gear teeth, bearings) the film thickens with speed (film thickness
    ∝ speed^0.67 in elastohydrodynamic theory), so the shear stress, ∝ speed / thickness,
    grows as a power below 1; Olsson et al.'s general static friction model writes it
    Fv·|v|^δv. The power is searched. Beside viscous, the pair spans concave friction curves."""

    effect: ClassVar[str] = "viscous_sublinear"
    signature: ClassVar[Signature] = Signature("qd")
    default_hyper: ClassVar[dict[str, float]] = {"power": 0.5}
    hyper_bounds: ClassVar[dict[str, tuple[float, float]]] = {"power": (0.2, 0.9)}

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("sublinear_A",)

    def regressors(self, s: State) -> np.ndarray:
        qd = _qd(s)
        return (np.abs(qd) ** self.hyper["power"] * friction_sign(qd))[:, None]

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        return float(self.coefs[0] * abs(qd) ** self.hyper["power"] * sgn(qd))


@dataclass
class Stribeck(Term):
    """Extra friction near zero speed: ΔF·exp(−|qd/vs|^α)·sign(qd); vs is searched."""

    effect: ClassVar[str] = "stribeck"
    signature: ClassVar[Signature] = Signature("qd")
    default_hyper: ClassVar[dict[str, float]] = {
        "vs_rad_s": 0.05,
        "alpha": 1.0,
    }
    hyper_bounds: ClassVar[dict[str, tuple[float, float]]] = {"vs_rad_s": (0.002, 3.0)}

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("stribeck_A",)

    def regressors(self, s: State) -> np.ndarray:
        qd = _qd(s)
        h = self.hyper
        return (np.exp(-(np.abs(qd / h["vs_rad_s"]) ** h["alpha"])) * friction_sign(qd))[:, None]

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        h = self.hyper
        return float(self.coefs[0] * math.exp(-(abs(qd / h["vs_rad_s"]) ** h["alpha"])) * sgn(qd))


@dataclass
class LoadFriction(Term):
    """Friction growing with the load the gear transmits, as in harmonic drives:
    μ·|ig + j_link·qdd|·sign(qd). The transmitted torque is gravity plus the link's own inertial
    torque (the rotor's is on the motor side): ``link_inertia_A_s2_per_rad`` (hyper, searched;
    0 = gravity alone). The loop commands it on gravity alone (it has no q̈)."""

    effect: ClassVar[str] = "load_friction"
    signature: ClassVar[Signature] = Signature("q")
    needs: ClassVar[tuple[str, ...]] = ("q", "qd")
    uses_ig: ClassVar[bool] = True
    default_hyper: ClassVar[dict[str, float]] = {"link_inertia_A_s2_per_rad": 0.0}

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("mu",)

    def regressors(self, s: State) -> np.ndarray:
        load = np.asarray(s["ig"], float)
        j = self.hyper["link_inertia_A_s2_per_rad"]
        if j and "qdd" in s:
            load = load + j * np.asarray(s["qdd"], float)
        return (np.abs(load) * friction_sign(_qd(s)))[:, None]

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        return float(self.coefs[0] * abs(ig) * sgn(qd))


@dataclass
class CoulombGravityPoly(Term):
    """Seed 000, eq. 19: the Coulomb current (ccw − cw) as a·Ig² + b·|Ig| + c of the gravity
    current. Half of it opposes motion: value = ½·(a·Ig² + b·|Ig| + c)·sign(qd)."""

    effect: ClassVar[str] = "coulomb_gravity_poly"
    signature: ClassVar[Signature] = Signature("q")
    needs: ClassVar[tuple[str, ...]] = ("q", "qd")
    uses_ig: ClassVar[bool] = True

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("a_per_A", "b", "c_A")

    def regressors(self, s: State) -> np.ndarray:
        g = np.abs(s["ig"])
        sg = 0.5 * friction_sign(_qd(s))
        return np.column_stack([g * g * sg, g * sg, sg])

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        g = abs(ig)
        a, b, c = self.coefs
        return float(0.5 * (a * g * g + b * g + c) * sgn(qd))


@dataclass
class AgainstGravity(Term):
    """Seed 001's τ_fg (eqs. 14–15, 23): extra friction only while lifting (ΔU > 0, i.e. qd and
    the gravity current share a sign): w·(c_v·qd + c_q·q + c_0·sign(qd)). ``position = false``
    drops the seed's empirical c_q·q: the tooth load of lifting as a Coulomb and a viscous
    part alone, the form the diagnosis tries."""

    position: bool = True
    effect: ClassVar[str] = "against_gravity"
    signature: ClassVar[Signature] = Signature("qd")
    needs: ClassVar[tuple[str, ...]] = ("q", "qd")
    uses_ig: ClassVar[bool] = True

    def __post_init__(self) -> None:
        self.position = bool(self.position)
        super().__post_init__()

    @property
    def coef_names(self) -> tuple[str, ...]:
        if not self.position:
            return ("cv_A_s_per_rad", "c0_A")
        return ("cv_A_s_per_rad", "cq_A_per_rad", "c0_A")

    def options(self) -> dict[str, Any]:
        return {} if self.position else {"position": False}

    def regressors(self, s: State) -> np.ndarray:
        qd = _qd(s)
        w = (qd * np.asarray(s["ig"]) > 0).astype(float)
        sg = friction_sign(qd)
        if not self.position:
            return np.column_stack([w * qd, w * sg])
        return np.column_stack([w * qd, w * np.asarray(s["q"], float), w * sg])

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        if qd * ig <= 0:
            return 0.0
        if not self.position:
            cv, c0 = self.coefs
            return float(cv * qd + c0 * sgn(qd))
        cv, cq, c0 = self.coefs
        return float(cv * qd + cq * q + c0 * sgn(qd))


@dataclass
class LookupTable(Term):
    """A 1-D table over q or qd with linear interpolation; the table values are the
    coefficients (hat-function regressors), so it fits by the same least squares."""

    axis: str = "qd"
    breakpoints: tuple[float, ...] = (-1.0, 0.0, 1.0)
    table_group: str = "friction"
    effect: ClassVar[str] = "table"

    def __post_init__(self) -> None:
        if self.axis not in ("q", "qd"):
            raise ValueError("a lookup table is over 'q' or 'qd'")
        self.breakpoints = tuple(float(b) for b in self.breakpoints)
        if len(self.breakpoints) < 2 or any(np.diff(self.breakpoints) <= 0):
            raise ValueError("lookup breakpoints must be at least two, strictly increasing")
        self._group = Group(self.table_group)
        super().__post_init__()

    @property
    def group(self) -> Group:  # type: ignore[override]
        return self._group

    @property
    def coef_names(self) -> tuple[str, ...]:
        return tuple(f"at_{i}_A" for i in range(len(self.breakpoints)))

    def options(self) -> dict[str, Any]:
        return {
            "axis": self.axis,
            "breakpoints": list(self.breakpoints),
            "table_group": self.table_group,
        }

    def regressors(self, s: State) -> np.ndarray:
        x = np.clip(np.asarray(s[self.axis], float), self.breakpoints[0], self.breakpoints[-1])
        eye = np.eye(len(self.breakpoints))
        return np.column_stack([np.interp(x, self.breakpoints, eye[k]) for k in range(len(eye))])

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        """Scalar interpolation without numpy: a few hundred ns instead of ~2 µs."""
        x = q if self.axis == "q" else qd
        bp = self.breakpoints
        if x <= bp[0]:
            return float(self.coefs[0])
        if x >= bp[-1]:
            return float(self.coefs[-1])
        k = bisect.bisect_right(bp, x) - 1
        w = (x - bp[k]) / (bp[k + 1] - bp[k])
        return float((1.0 - w) * self.coefs[k] + w * self.coefs[k + 1])


@dataclass
class Cogging(Term):
    """Ripple periodic in position: Σ_k a_k·sin(k·c·q) + b_k·cos(k·c·q), with c cycles per joint
    revolution (searched from the residual's spatial spectrum)."""

    harmonics: int = 1
    effect: ClassVar[str] = "cogging"
    group: ClassVar[Group] = Group.STATIC
    signature: ClassVar[Signature] = Signature("q")
    needs: ClassVar[tuple[str, ...]] = ("q",)
    default_hyper: ClassVar[dict[str, float]] = {"cycles_per_rev": 160.0}
    hyper_bounds: ClassVar[dict[str, tuple[float, float]]] = {"cycles_per_rev": (1.0, 10000.0)}

    @property
    def coef_names(self) -> tuple[str, ...]:
        return tuple(n for k in range(1, self.harmonics + 1) for n in (f"sin{k}_A", f"cos{k}_A"))

    def options(self) -> dict[str, Any]:
        return {"harmonics": self.harmonics}

    def regressors(self, s: State) -> np.ndarray:
        q = np.asarray(s["q"], float)
        c = self.hyper["cycles_per_rev"]
        cols = []
        for k in range(1, self.harmonics + 1):
            cols += [np.sin(k * c * q), np.cos(k * c * q)]
        return np.column_stack(cols)

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        c = self.hyper["cycles_per_rev"]
        total = 0.0
        for k in range(1, self.harmonics + 1):
            total += self.coefs[2 * k - 2] * math.sin(k * c * q) + self.coefs[2 * k - 1] * math.cos(
                k * c * q
            )
        return float(total)


@dataclass
class Temperature(Term):
    """Friction that changes as the joint warms: (T − T0)·qd and (T − T0)·sign(qd)."""

    effect: ClassVar[str] = "temperature"
    signature: ClassVar[Signature] = Signature("temp")
    needs: ClassVar[tuple[str, ...]] = ("qd", "temp")
    default_hyper: ClassVar[dict[str, float]] = {
        "t0_C": 25.0,
    }

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("viscous_A_s_per_rad_K", "coulomb_A_per_K")

    def regressors(self, s: State) -> np.ndarray:
        dt = np.asarray(s["temp"], float) - self.hyper["t0_C"]
        qd = _qd(s)
        return np.column_stack([dt * qd, dt * friction_sign(qd)])

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        dt = temp - self.hyper["t0_C"]
        return float(dt * (self.coefs[0] * qd + self.coefs[1] * sgn(qd)))


@dataclass
class Inertia(Term):
    """J·qdd in current units. It explains measurements; the controller never commands it.

    On multi-joint data with the arm's URDF (``arm_columns`` set), the term is the joint's row
    of the arm's rigid-body regressor without gravity (inertia of every link at the current
    pose, Coriolis, centrifugal: ``firmware_py.model.arm_regressor``), read from the state's
    ``arm_inertia`` array, plus J·qdd for the rotor; the columns kept are the identifiable ones
    on the data it was fitted on, and ``urdf`` names the description they index, so a model
    file says which arm it was fitted for.

    ``qdd_cutoff_hz`` > 0: q̈ is the derivative of q̇ low-passed (zero phase) at that frequency,
    a shape parameter searched like any other. Why: q̈ is estimated, and its noise attenuates
    the fitted inertia and hides it (errors in variables); how much bandwidth the motion has,
    and so where the estimate should stop, depends on the experiment (a 100 Hz arm log of slow
    excitation wants a few Hz, a 1 kHz sweep more). 0 uses the state's q̈ (measured, or the
    default estimate)."""

    arm_columns: tuple[int, ...] = ()
    urdf: str = ""
    effect: ClassVar[str] = "inertia"
    group: ClassVar[Group] = Group.INERTIA
    signature: ClassVar[Signature] = Signature("qdd")
    needs: ClassVar[tuple[str, ...]] = ("qdd",)
    path_dependent: ClassVar[bool] = True  # a filtered q̈ needs the whole record in time order
    default_hyper: ClassVar[dict[str, float]] = {"qdd_cutoff_hz": 0.0}
    hyper_bounds: ClassVar[dict[str, tuple[float, float]]] = {"qdd_cutoff_hz": (1.0, 25.0)}

    def __post_init__(self) -> None:
        self.arm_columns = tuple(int(c) for c in self.arm_columns)
        super().__post_init__()

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("inertia_A_s2_per_rad", *(f"arm_{c}" for c in self.arm_columns))

    def options(self) -> dict[str, Any]:
        if not self.arm_columns:
            return {}
        return {"arm_columns": list(self.arm_columns), "urdf": self.urdf}

    def regressors(self, s: State) -> np.ndarray:
        cut = float(self.hyper.get("qdd_cutoff_hz", 0.0))
        if cut > 0 and "t" in s:
            from firmware_py.data.derivative import acceleration

            qdd = acceleration(s["t"], s["qd"], cutoff_hz=cut)[:, None]
        else:
            qdd = np.asarray(s["qdd"], float)[:, None]
        if not self.arm_columns:
            return qdd
        if "arm_inertia" not in s:
            raise ValueError(
                "this inertia term is the arm's (arm_columns): the data needs every joint and "
                "the arm's URDF (diagnose --urdf)"
            )
        return np.column_stack([qdd, np.asarray(s["arm_inertia"])[:, list(self.arm_columns)]])

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        return 0.0


@dataclass
class BackEMF(Term):
    """Seed 000, eq. 21: extra current Kb·ω/Rm to make up for back-EMF when teaching fast.
    ω = N·qd, so the coefficient is Kb·N/Rm in A per rad/s of the link. In diagnosis, with
    i_cmd present, it models the current lost at speed: regressor (i_cmd − i_pred)-free form
    qd·|qd| is not used; the loss is linear in qd once the loop saturates."""

    effect: ClassVar[str] = "backemf"
    group: ClassVar[Group] = Group.ELECTRICAL
    signature: ClassVar[Signature] = Signature("i_cmd")

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("kb_n_over_r_A_s_per_rad",)

    def regressors(self, s: State) -> np.ndarray:
        """Zero: back-EMF never shows in the measured current (the motion always matches the
        current that flowed); its coefficient comes from the drive's shortfall i_cmd − i
        (``firmware_py.diagnosis.shortfall``), and a fit leaves it as it is."""
        return np.zeros((len(s["qd"]), 1))

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        return float(self.coefs[0] * qd)


def dahl_state(q: np.ndarray, distance: float) -> np.ndarray:
    """Dahl's friction state z ∈ [−1, 1] along the path q: dz/dq = (1 − z·s)/x_p with s the
    direction of travel, integrated exactly. Within a run of one direction z relaxes towards s
    with e^(−|q − q_start|/x_p); z carries over at each reversal (the memory). Rate-independent:
    only the path matters, not the speed."""
    q = np.asarray(q, float)
    n = len(q)
    z = np.zeros(n)
    if n < 2:
        return z
    s = np.sign(np.diff(q, prepend=q[0]))
    moved = np.flatnonzero(s)
    if len(moved) == 0:
        return z
    # the direction of the last move, carried over samples that did not move
    last = np.maximum.accumulate(np.where(s != 0, np.arange(n), 0))
    d = s[last]
    d[: moved[0]] = 0.0
    edges = np.flatnonzero(np.diff(d)) + 1
    starts = np.r_[moved[0], edges[edges > moved[0]]]
    stops = np.r_[starts[1:], n]
    z0 = 0.0
    for a, b in zip(starts, stops, strict=True):
        sd = d[a]
        ref = q[a - 1] if a > 0 else q[a]
        z[a:b] = sd - (sd - z0) * np.exp(-sd * (q[a:b] - ref) / distance)
        z0 = float(z[b - 1])
    return z


@dataclass
class Presliding(Term):
    """Friction with memory at reversals (Dahl, the simplest pre-sliding law): after each
    reversal friction builds up over a pre-sliding distance x_p along the path instead of
    stepping. The current is c·(z − sign(qd)), z the Dahl state along q: added to the base's
    Coulomb c_C·sign(qd), c = c_C turns the step into Dahl's curve. x_p is searched, within
    what pre-sliding can be: harmonic drives slide fully after roughly 0.1–1° of output motion
    (shared/reference/effects.md), so the search stops at 2°; friction that builds up over
    longer distances is not pre-sliding and is left for the where-report."""

    effect: ClassVar[str] = "presliding"
    signature: ClassVar[Signature] = Signature("q")
    needs: ClassVar[tuple[str, ...]] = ("q", "qd")
    path_dependent: ClassVar[bool] = True
    default_hyper: ClassVar[dict[str, float]] = {"distance_rad": 0.005}
    hyper_bounds: ClassVar[dict[str, tuple[float, float]]] = {"distance_rad": (2e-4, 0.035)}

    def __post_init__(self) -> None:
        super().__post_init__()
        self._z = 0.0
        self._q: float | None = None

    @property
    def coef_names(self) -> tuple[str, ...]:
        return ("presliding_A",)

    def regressors(self, s: State) -> np.ndarray:
        z = dahl_state(np.asarray(s["q"], float), self.hyper["distance_rad"])
        return (z - friction_sign(_qd(s)))[:, None]

    def value(self, q: float, qd: float, temp: float, ig: float) -> float:
        """Stateful: z follows the q the loop sees, cycle by cycle (one joint per model)."""
        if self._q is not None and q != self._q:
            dq = q - self._q
            sd = 1.0 if dq > 0.0 else -1.0
            self._z = sd - (sd - self._z) * math.exp(-abs(dq) / self.hyper["distance_rad"])
        self._q = q
        return float(self.coefs[0] * (self._z - sgn(qd)))


TERM_TYPES: dict[str, type[Term]] = {
    t.effect: t
    for t in (
        Offset,
        Gravity,
        Coulomb,
        Viscous,
        ViscousNonlinear,
        ViscousSublinear,
        SpeedPolynomial,
        Stribeck,
        LoadFriction,
        CoulombGravityPoly,
        AgainstGravity,
        LookupTable,
        Cogging,
        Temperature,
        Inertia,
        BackEMF,
        Presliding,
    )
}


def term_from_dict(d: Mapping[str, Any]) -> Term:
    """Rebuild a term from its model-file table; unknown effects raise with the known names."""
    d = dict(d)
    effect = d.pop("effect")
    cls = TERM_TYPES.get(effect)
    if cls is None:
        raise ValueError(f"unknown term {effect!r}; known: {', '.join(sorted(TERM_TYPES))}")
    coefs = d.pop("coefs", {})
    hyper = d.pop("hyper", {})
    if "powers" in d:
        d["powers"] = tuple(d["powers"])
    if "breakpoints" in d:
        d["breakpoints"] = tuple(d["breakpoints"])
    term = cls(**d, hyper=hyper)
    missing = [n for n in term.coef_names if n not in coefs and coefs]
    if missing:
        raise ValueError(f"term {effect}: missing coefficients {missing}")
    term.coefs = np.array([float(coefs.get(n, 0.0)) for n in term.coef_names])
    return term


def make_term(effect: str, **options: Any) -> Term:
    """A fresh (zero) term of the vocabulary name ``effect``."""
    return term_from_dict({"effect": effect, **options})
