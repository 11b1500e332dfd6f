"""Scenarios: the physical truth of an emulated joint, read from TOML files shipped here.

A scenario is one joint type (mechanics, motor, sensors, drive settings) plus a set of friction
effects, each switched on or off with its own parameters. Every friction parameter is a
link-side torque in N·m (rad/s for speeds) unless its name says otherwise; the TOML files say
where each number comes from. Tests switch effects with ``with_effects`` / ``without_effects``
and read the truth back with ``truth()``; nothing here knows about the compensation model.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_py.emulator.hand import HandScript, hand_from_dicts
from firmware_py.protocol import DEFAULT_STATUS_HZ, TimeoutAction

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

# Every effect the emulator simulates, with its default parameters (link side, SI units).
EFFECT_DEFAULTS: dict[str, dict[str, Any]] = {
    "gravity": {},
    # Fc·sign(v), a true step with stiction at |τ| ≤ Fc; a different Fc per direction
    "coulomb": {"pos_Nm": 1.0, "neg_Nm": 1.0},
    # B·v, a different B per direction
    "viscous": {"pos_Nms": 0.5, "neg_Nms": 0.5},
    # (Fc + (Fs − Fc)·exp(−|v/vs|^α))·sign(v), with true stiction at |τ| ≤ Fs
    "stribeck": {"fs_Nm": 2.0, "vs_rad_s": 0.05, "exponent": 2.0},
    # the Coulomb level grows by mu·|transmitted torque| (harmonic-drive tooth load)
    "load_friction": {"mu": 0.1},
    # harmonic-drive ripple: transmitted torque × (cos·cos(k·θm) + sin·sin(k·θm)), k = order
    # per wave-generator (motor) turn: 2 for a harmonic drive; it grows with the load
    "gear_ripple": {"cos": 0.03, "sin": 0.01, "order": 2.0},
    # extra friction only while moving against gravity (v·g > 0): seed 001's τ_fg, physically
    # the tooth load of lifting; c·sign(v) + b·v
    "lifting_friction": {"coulomb_Nm": 1.0, "viscous_Nms": 1.0},
    # a two-mass gear: motor and link joined by a stiff spring-damper with a dead zone
    # (backlash, full width). Friction and the brake act on the motor side, gravity and the hand
    # on the link; the encoder is on the motor, so it does not see the wind-up
    "gear_compliance": {"stiffness_Nm_rad": 4.0e4, "damping_Nms_rad": 20.0, "backlash_rad": 3e-4},
    # Σ a_k·sin(h_k·θm + φ_k), θm = N·q the motor angle; a_k in N·m at the motor
    "cogging": {"amplitudes_Nm": [0.002], "harmonics": [24.0], "phases_rad": [0.0]},
    # grease thins as the winding warms: F(T) = F0·(1 − k·(T − T0))
    "temperature": {"k_coulomb_per_K": 0.004, "k_viscous_per_K": 0.008, "reference_C": 25.0},
    # past the knee, churning losses: extra = gain·((|v| − knee)/knee)^exponent, odd in v
    "high_speed": {"knee_rad_s": 0.55, "gain_Nm": 3.0, "exponent": 2.0},
    # grease shear growing faster than linear at every speed: c2·|v|·v + c3·v³ (odd in v)
    "nonlinear_viscous": {"quadratic_Nms2_rad2": 2.0, "cubic_Nms3_rad3": 0.0},
    # a lubricant film in the gear (elastohydrodynamic): the film's thickness grows with speed
    # as (v/v_ref)^thickness_exponent (Hamrock–Dowson: 0.67), its shear stress is viscosity ×
    # speed / thickness, so the drag is drag_Nm·(|v|/v_ref)^(1 − thickness_exponent), odd in v
    "lubricant_film": {"drag_Nm": 2.0, "reference_rad_s": 1.0, "thickness_exponent": 0.67},
    # a measured friction current vs speed (seed 000 eq. 18): I = p1·x³ + p2·x² + p3·x + p4,
    # x = |link speed in r/min| / speed_unit_rpm; torque = Kt·N·I·scale_dir·sign(v)
    "friction_curve": {
        "coefs_A": [0.1276, -0.248, 0.06986, 1.581],
        "speed_unit_rpm": 20.0,
        "scale_pos": 1.0,
        "scale_neg": 0.85,
    },
    # pre-sliding (Dahl): after a reversal the Coulomb level fc builds up along the path,
    # dF/dx = (fc/x_pre)·(1 − F/fc·sign(v)); x_pre is the pre-sliding distance at the link
    "presliding": {"distance_rad": 0.005},
}


@dataclass(frozen=True)
class JointParams:
    """One joint's hardware: link, gear, motor, sensors, brake and thermal path (SI units)."""

    # mechanics
    gear_ratio: float = 160.0
    link_mass_kg: float = 4.446
    link_com_m: float = 0.41
    link_inertia_com_kgm2: float = 0.0  # about the link's own centre of mass
    payload_kg: float = 0.0
    payload_lever_m: float = 0.0
    zero_angle_rad: float = 0.0  # the link hangs at q = zero_angle; positive q lifts it
    q_init_rad: float | None = None  # None: start hanging
    gravity_m_s2: float = 9.81
    # motor and drive electrics
    kt_Nm_A: float = 0.0706
    kb_Vs_rad: float = 0.0706
    rotor_inertia_kgm2: float = 1.8e-5
    resistance_ohm: float = 0.6
    inductance_H: float = 0.5e-3
    bus_voltage_V: float = 24.0
    current_limit_A: float = 5.0
    current_loop_hz: float = 1000.0  # PI bandwidth: Kp = L·ωc, Ki = R·ωc
    # Hall current sensor
    hall_offset_A: float = 0.0
    hall_gain_error: float = 0.0
    hall_noise_A: float = 0.003
    hall_lsb_A: float = 0.001
    # incremental encoder on the motor shaft, velocity from a tracking loop (PLL)
    encoder_cpr: int = 8000
    velocity_bandwidth_rad_s: float = 300.0
    # holding brake
    brake_torque_Nm: float = 60.0
    # winding thermal model
    ambient_C: float = 25.0
    temperature_init_C: float | None = None  # None: ambient
    heat_capacity_J_K: float = 150.0
    thermal_resistance_K_W: float = 4.0
    copper_alpha_per_K: float = 0.0039
    max_temperature_C: float = 120.0

    @property
    def mass_total(self) -> float:
        return self.link_mass_kg + self.payload_kg

    @property
    def mgl(self) -> float:
        """Gravity torque amplitude [N·m] at the link: m·g·l summed over link and payload."""
        m_l = self.link_mass_kg * self.link_com_m + self.payload_kg * self.payload_lever_m
        return m_l * self.gravity_m_s2

    @property
    def lever(self) -> float:
        """Distance of the combined centre of mass from the axis [m]."""
        m = self.mass_total
        return (self.mgl / self.gravity_m_s2) / m if m > 0 else 0.0

    @property
    def link_inertia(self) -> float:
        return (
            self.link_inertia_com_kgm2
            + self.link_mass_kg * self.link_com_m**2
            + self.payload_kg * self.payload_lever_m**2
        )

    @property
    def inertia(self) -> float:
        """Total inertia seen at the link: J_link + N²·Jm."""
        return self.link_inertia + self.gear_ratio**2 * self.rotor_inertia_kgm2

    @property
    def kt_link(self) -> float:
        """Link torque per ampere of motor current: Kt·N."""
        return self.kt_Nm_A * self.gear_ratio


@dataclass(frozen=True)
class DriveConfig:
    """Drive firmware settings at power-up; DriveCommand frames change them at run time."""

    watchdog_ms: float = 20.0
    timeout_action: TimeoutAction = TimeoutAction.BRAKE
    feedback_hz: float = 1000.0
    status_hz: float = DEFAULT_STATUS_HZ
    sync_mode: bool = False
    substep_hz: float = 10_000.0
    brake_when_disabled: bool = True  # a cobot joint holds on its brake while disabled


@dataclass(frozen=True)
class Scenario:
    """A joint type with its effects; N emulated joints are N copies on nodes 1..N."""

    name: str
    description: str = ""
    joint: JointParams = field(default_factory=JointParams)
    drive: DriveConfig = field(default_factory=DriveConfig)
    effects: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # enabled ones
    params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # all, on and off
    hand: HandScript | None = None
    source: str = ""

    def enabled(self, effect: str) -> bool:
        return effect in self.effects

    def with_effects(self, **switches: bool | Mapping[str, Any]) -> Scenario:
        """Switch effects on (``True`` or a dict of parameters to change) or off (``False``)."""
        params = {k: dict(v) for k, v in self.params.items()}
        on = set(self.effects)
        for name, sw in switches.items():
            _check_effect(name)
            if sw is False:
                on.discard(name)
                continue
            if isinstance(sw, Mapping):
                params[name] = _merge_params(name, params.get(name, {}), sw)
            elif sw is not True:
                raise TypeError(f"effect {name}: expected True, False or a dict, got {sw!r}")
            on.add(name)
        return self._rebuild(params, on)

    def without_effects(self, *names: str) -> Scenario:
        return self.with_effects(**dict.fromkeys(names, False))

    def only_effects(self, *names: str) -> Scenario:
        """Exactly these effects on, every other off."""
        for n in names:
            _check_effect(n)
        return self._rebuild({k: dict(v) for k, v in self.params.items()}, set(names))

    def replace_joint(self, **fields: Any) -> Scenario:
        return dataclasses.replace(self, joint=dataclasses.replace(self.joint, **fields))

    def replace_drive(self, **fields: Any) -> Scenario:
        if "timeout_action" in fields:
            fields["timeout_action"] = _timeout_action(fields["timeout_action"])
        return dataclasses.replace(self, drive=dataclasses.replace(self.drive, **fields))

    def _rebuild(self, params: dict[str, dict[str, Any]], on: set[str]) -> Scenario:
        effects = {k: params[k] for k in EFFECT_DEFAULTS if k in on}
        return dataclasses.replace(self, effects=effects, params=params)

    def truth(self) -> dict[str, Any]:
        """The true physical parameters, for tests; torques at the link, currents in motor A.

        Friction entries are zero when their effect is off, so a test can compare a fit with
        ``truth()`` directly. ``<effect>.<param>`` keys give every enabled effect's parameters.
        """
        j = self.joint
        ktn = j.kt_link
        c = self.effects.get("coulomb", {})
        v = self.effects.get("viscous", {})
        t: dict[str, Any] = {
            "scenario": self.name,
            "effects": sorted(self.effects),
            "kt": j.kt_Nm_A,
            "kb": j.kb_Vs_rad,
            "ratio": j.gear_ratio,
            "kt_link": ktn,
            "mass": j.mass_total,
            "lever": j.lever,
            "mgl": j.mgl if self.enabled("gravity") else 0.0,
            "gravity_current_A": (j.mgl / ktn) if self.enabled("gravity") else 0.0,
            "zero_angle": j.zero_angle_rad,
            "inertia": j.inertia,
            "link_inertia": j.link_inertia,
            "rotor_inertia": j.rotor_inertia_kgm2,
            "resistance": j.resistance_ohm,
            "inductance": j.inductance_H,
            "bus_voltage": j.bus_voltage_V,
            "current_limit": j.current_limit_A,
            "hall_offset_A": j.hall_offset_A,
            "hall_gain_error": j.hall_gain_error,
            "coulomb_pos_Nm": float(c.get("pos_Nm", 0.0)),
            "coulomb_neg_Nm": float(c.get("neg_Nm", 0.0)),
            "viscous_pos_Nms": float(v.get("pos_Nms", 0.0)),
            "viscous_neg_Nms": float(v.get("neg_Nms", 0.0)),
        }
        for key in ("coulomb_pos", "coulomb_neg"):
            t[key + "_A"] = t[key + "_Nm"] / ktn
        for key in ("viscous_pos", "viscous_neg"):
            t[key + "_A_per_rad_s"] = t[key + "_Nms"] / ktn
        for name, p in self.effects.items():
            for k, val in p.items():
                t[f"{name}.{k}"] = val
        return t


def _check_effect(name: str) -> None:
    if name not in EFFECT_DEFAULTS:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECT_DEFAULTS)}")


def _merge_params(name: str, base: Mapping[str, Any], new: Mapping[str, Any]) -> dict[str, Any]:
    allowed = EFFECT_DEFAULTS[name]
    out = {**allowed, **base}
    for k, val in new.items():
        if k == "enabled":
            continue
        if k not in allowed:
            raise ValueError(
                f"effect {name}: unknown parameter {k!r}; known: {', '.join(allowed) or 'none'}"
            )
        if isinstance(allowed[k], list):
            val = [float(x) for x in val]
        else:
            val = float(val)
            if not math.isfinite(val):
                raise ValueError(f"effect {name}.{k}: {val} is not finite")
        out[k] = val
    if name == "cogging":
        n = len(out["amplitudes_Nm"])
        if not len(out["harmonics"]) == len(out["phases_rad"]) == n:
            raise ValueError("effect cogging: amplitudes_Nm, harmonics, phases_rad lengths differ")
    if name == "friction_curve" and len(out["coefs_A"]) != 4:
        raise ValueError("effect friction_curve: coefs_A needs 4 coefficients (p1..p4)")
    return out


def _timeout_action(v: Any) -> TimeoutAction:
    if isinstance(v, TimeoutAction):
        return v
    if isinstance(v, str):
        try:
            return TimeoutAction[v.upper()]
        except KeyError:
            raise ValueError(f"timeout_action {v!r}: use brake, damp or coast") from None
    return TimeoutAction(int(v))


def scenario_names() -> list[str]:
    """The scenarios shipped with the package."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name (``teo_shoulder``) or any TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise FileNotFoundError(
                f"no scenario {name_or_path!r}; shipped: {', '.join(scenario_names())}"
            )
    with path.open("rb") as f:
        data = tomllib.load(f)
    return scenario_from_dict(data, source=str(path))


def scenario_from_dict(data: Mapping[str, Any], source: str = "") -> Scenario:
    known = {"name", "description", "joint", "drive", "effects", "hand"}
    extra = set(data) - known
    if extra:
        raise ValueError(f"{source or 'scenario'}: unknown sections {sorted(extra)}")
    joint_fields = {f.name for f in dataclasses.fields(JointParams)}
    jd = dict(data.get("joint", {}))
    bad = set(jd) - joint_fields
    if bad:
        raise ValueError(f"{source}: unknown [joint] keys {sorted(bad)}")
    joint = JointParams(**jd)
    dd = dict(data.get("drive", {}))
    drive_fields = {f.name for f in dataclasses.fields(DriveConfig)}
    bad = set(dd) - drive_fields
    if bad:
        raise ValueError(f"{source}: unknown [drive] keys {sorted(bad)}")
    if "timeout_action" in dd:
        dd["timeout_action"] = _timeout_action(dd["timeout_action"])
    drive = DriveConfig(**dd)
    if drive.substep_hz < 10_000:
        raise ValueError(f"{source}: substep_hz {drive.substep_hz} < 10 kHz")
    params: dict[str, dict[str, Any]] = {}
    on: set[str] = set()
    for name, spec in dict(data.get("effects", {})).items():
        _check_effect(name)
        params[name] = _merge_params(name, {}, spec)
        if spec.get("enabled", False):
            on.add(name)
    for name in EFFECT_DEFAULTS:
        params.setdefault(name, _merge_params(name, {}, {}))
    hand = hand_from_dicts(data["hand"]) if data.get("hand") else None
    sc = Scenario(
        name=str(data.get("name", Path(source).stem if source else "scenario")),
        description=str(data.get("description", "")),
        joint=joint,
        drive=drive,
        hand=hand,
        source=source,
    )
    return sc._rebuild(params, on)
