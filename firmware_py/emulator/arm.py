"""A whole emulated arm: the URDF's coupled rigid-body dynamics M(q)q̈ + C(q,q̇)q̇ + g(q) = τ
(Pinocchio's articulated-body algorithm) under six drives, each with the motor, current loop,
friction effects and sensors of ``physics.JointPhysics``, all vectorised across the joints.

Why a second physics: in an arm the joints are coupled at every sub-step, so they cannot be
advanced one after the other; the per-joint electrics, friction and sensors are the same
equations as ``JointPhysics`` written over numpy arrays (one row per joint), and the
single-link scenarios keep using ``JointPhysics`` unchanged. The reflected rotor inertia N²·Jm
enters the mass matrix; friction is semi-implicit as in ``JointPhysics`` (dt·∂F/∂q̇ added to
the diagonal for that sub-step). Coulomb friction is the true step with stiction, as there
(Stribeck and the brake raise the breakaway level; ``presliding`` replaces the step by Dahl's
law): stuck joints are held at zero acceleration in the coupled solve, and released one by one
while the friction they would need exceeds their static level. ``gear_compliance`` splits a
joint into its motor side (rotor, friction, brake, encoder) and its link (in M(q)), joined by
the gear's spring-damper with backlash, as in ``JointPhysics``.

Scriptable: ``Obstacle`` (a spring-damper half-space touching a point on any link) and
``PayloadChange`` (the tool's payload changes at a time, unannounced to the daemon).

The emulator shares only the protocol with the rest of firmware_py: this module reads the URDF
with Pinocchio, never with firmware_py.model.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from firmware_py.emulator.physics import BRIDGE_CURRENT, HandFn
from firmware_py.emulator.scenario import DriveConfig, JointParams, Scenario, scenario_from_dict

ARM_DIR = Path(__file__).resolve().parent / "arms"
CHUNK_HZ = 1000.0  # M(q) and h(q, q̇) are recomputed at least this often
NOISE_BLOCK = 4096  # Hall noise numbers drawn at a time per joint

# the effects JointPhysics has that the arm implements across joints
ARM_EFFECTS = (
    "gravity",
    "coulomb",
    "viscous",
    "stribeck",
    "load_friction",
    "gear_ripple",
    "lifting_friction",
    "gear_compliance",
    "cogging",
    "temperature",
    "high_speed",
    "nonlinear_viscous",
    "lubricant_film",
    "friction_curve",
    "presliding",
)


@dataclass(frozen=True)
class Obstacle:
    """A half-space {x : n·(x − point) < 0} that pushes back on ``link``'s point ``offset_m``
    (in that link's frame) with stiffness·depth + damping·depth rate along n, from ``t0``."""

    link: str
    offset_m: tuple[float, float, float]
    point_m: tuple[float, float, float]
    normal: tuple[float, float, float]
    stiffness_N_m: float = 2.0e4
    damping_Ns_m: float = 50.0
    t0: float = 0.0


@dataclass(frozen=True)
class PayloadChange:
    """At ``t`` the tool carries ``mass_kg`` at ``com_m`` (tool frame) instead."""

    t: float
    mass_kg: float
    com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ArmScenario:
    """An arm: the URDF, one drive scenario per joint (motor, gear, sensors, friction effects;
    their link mechanics are ignored, the URDF has them), a payload, scripted events."""

    name: str
    urdf: Path
    joints: tuple[Scenario, ...]
    drive: DriveConfig = field(default_factory=DriveConfig)
    payload_kg: float = 0.0
    payload_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q_init_rad: tuple[float, ...] | None = None
    gravity_m_s2: float = 9.81
    obstacles: tuple[Obstacle, ...] = ()
    payload_changes: tuple[PayloadChange, ...] = ()
    description: str = ""
    source: str = ""

    @property
    def n(self) -> int:
        return len(self.joints)

    def with_effects(self, **switches: bool | Mapping[str, Any]) -> ArmScenario:
        """The same effect switches on every joint."""
        return replace(self, joints=tuple(j.with_effects(**switches) for j in self.joints))

    def only_effects(self, *names: str) -> ArmScenario:
        return replace(self, joints=tuple(j.only_effects(*names) for j in self.joints))

    def with_payload(self, mass_kg: float, com_m: Sequence[float] = (0.0, 0.0, 0.0)) -> ArmScenario:
        return replace(self, payload_kg=float(mass_kg), payload_com_m=_vec3(com_m))

    def with_obstacles(self, *obs: Obstacle) -> ArmScenario:
        return replace(self, obstacles=tuple(obs))

    def with_payload_changes(self, *ch: PayloadChange) -> ArmScenario:
        return replace(self, payload_changes=tuple(ch))

    def with_q_init(self, q: Sequence[float]) -> ArmScenario:
        if len(q) != self.n:
            raise ValueError(f"{self.name}: q_init needs {self.n} angles")
        return replace(self, q_init_rad=tuple(float(x) for x in q))

    def replace_drive(self, **fields: Any) -> ArmScenario:
        joints = tuple(j.replace_drive(**fields) for j in self.joints)
        return replace(self, joints=joints, drive=joints[0].drive)

    def truth(self) -> list[dict[str, Any]]:
        """Each joint's drive truth (``Scenario.truth``), in chain order."""
        return [j.truth() for j in self.joints]


def _vec3(v: Sequence[float]) -> tuple[float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 3 or not all(math.isfinite(x) for x in t):
        raise ValueError(f"expected 3 finite numbers, got {list(v)}")
    return t  # type: ignore[return-value]


def arm_names() -> list[str]:
    return sorted(p.stem for p in ARM_DIR.glob("*.toml"))


def load_arm(name_or_path: str | Path) -> ArmScenario:
    """A shipped arm scenario by name (``jitri5``) or a TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = ARM_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise FileNotFoundError(f"no arm {name_or_path!r}; shipped: {', '.join(arm_names())}")
    with path.open("rb") as f:
        data = tomllib.load(f)
    return arm_from_dict(data, path)


def arm_from_dict(data: Mapping[str, Any], path: Path) -> ArmScenario:
    src = str(path)
    known = {"name", "description", "urdf", "drive", "groups", "joints", "payload", "q_init_rad"}
    known |= {"gravity_m_s2"}
    extra = set(data) - known
    if extra:
        raise ValueError(f"{src}: unknown keys {sorted(extra)}")
    urdf = (path.parent / str(data["urdf"])).resolve()
    if not urdf.exists():
        raise ValueError(f"{src}: urdf {urdf} does not exist")
    groups = dict(data.get("groups", {}))
    drive = dict(data.get("drive", {}))
    joints = []
    for k, g in enumerate(data.get("joints", [])):
        if g not in groups:
            raise ValueError(f"{src}: joints[{k}] = {g!r} is not a [groups] table")
        spec = {"name": f"{data.get('name', path.stem)}.{g}", "drive": drive, **groups[g]}
        joints.append(scenario_from_dict(spec, source=f"{src} [groups.{g}]"))
    pl = dict(data.get("payload", {}))
    q0 = data.get("q_init_rad")
    arm = ArmScenario(
        name=str(data.get("name", path.stem)),
        urdf=urdf,
        joints=tuple(joints),
        drive=joints[0].drive if joints else DriveConfig(),
        payload_kg=float(pl.get("mass_kg", 0.0)),
        payload_com_m=_vec3(pl.get("com_m", (0.0, 0.0, 0.0))),
        q_init_rad=tuple(float(x) for x in q0) if q0 is not None else None,
        gravity_m_s2=float(data.get("gravity_m_s2", 9.81)),
        description=str(data.get("description", "")),
        source=src,
    )
    for j in arm.joints:
        bad = set(j.effects) - set(ARM_EFFECTS)
        if bad:
            raise ValueError(f"{src}: effects {sorted(bad)} are not simulated on arms")
    return arm


def _col(params: Sequence[Mapping[str, Any] | None], key: str, off: float) -> np.ndarray:
    return np.array([float(p[key]) if p is not None else off for p in params])


class ArmPhysics:
    """The state of every joint as arrays (index k is the k-th joint of the chain).
    ``advance(n, bridge, i_cmd, brake, t)`` runs n sub-steps with per-joint drive outputs."""

    def __init__(self, arm: ArmScenario, substep_hz: float, seed: int = 0) -> None:
        import pinocchio as pin  # the arm's rigid-body dynamics

        self._pin = pin
        self.arm = arm
        self.dt = 1.0 / substep_hz
        self.chunk = max(1, round(substep_hz / CHUNK_HZ))  # sub-steps per rigid-body update
        self.model = pin.buildModelFromUrdf(str(arm.urdf))
        if self.model.nq != self.model.nv:
            raise ValueError(f"{arm.urdf}: continuous joints are not supported in the emulator")
        n = self.model.nv
        if n != arm.n:
            raise ValueError(f"{arm.source}: {arm.n} joint drives for a URDF with {n} joints")
        self.n = n
        self._unit = np.ones(n)  # the friction factors without temperature (read only)
        self.model.gravity.linear = np.array([0.0, 0.0, -arm.gravity_m_s2])
        self.data = self.model.createData()
        self._base_inertia = [pin.Inertia(x) for x in self.model.inertias]
        frames = self.model.frames
        tip = frames[len(frames) - 1]
        self._tip_joint = tip.parentJoint
        self._tip_placement = tip.placement
        self.rngs = [np.random.default_rng(seed * 1000 + k + 1) for k in range(n)]
        # each joint's Hall noise is drawn from its stream in blocks (the same numbers, in the
        # same order, as one draw per chunk: a draw costs more than the numbers it makes)
        self._noise_buf = [np.zeros(0) for _ in range(n)]
        self._noise_pos = [0] * n
        self._noise_blk = np.zeros((0, n))  # the scaled numbers of every joint (_hall_noise)
        self._noise_blk_pos = 0
        self.params: list[JointParams] = [j.joint for j in arm.joints]
        P = self.params
        self.ktn = np.array([p.kt_link for p in P])
        self.kbn = np.array([p.kb_Vs_rad * p.gear_ratio for p in P])
        self.ratio = np.array([p.gear_ratio for p in P])
        self.rotor = np.array([p.gear_ratio**2 * p.rotor_inertia_kgm2 for p in P])
        self.vbus = np.array([p.bus_voltage_V for p in P])
        wc = 2.0 * np.pi * np.array([p.current_loop_hz for p in P])
        self.kp = np.array([p.inductance_H for p in P]) * wc
        self.ki_dt = np.array([p.resistance_ohm for p in P]) * wc * self.dt
        self.hall_gain = 1.0 + np.array([p.hall_gain_error for p in P])
        self.hall_off = np.array([p.hall_offset_A for p in P])
        self.hall_lsb = np.array([p.hall_lsb_A for p in P])
        self.hall_sigma = np.array([p.hall_noise_A for p in P])
        self.cnt_per_rad = np.array([p.encoder_cpr * p.gear_ratio / (2 * math.pi) for p in P])
        wb = np.array([p.velocity_bandwidth_rad_s for p in P])
        self.pll_kp = 2.0 * wb * self.dt
        self.pll_ki = wb * wb * self.dt
        self.brake_t = np.array([p.brake_torque_Nm for p in P])
        self.ambient = np.array([p.ambient_C for p in P])
        # per-joint constants the 1 ms chunks read (kept as arrays: the lock-step cycle is
        # short, and rebuilding them from the parameter list cost a tenth of it)
        self._R0 = np.array([p.resistance_ohm for p in P])
        self._alpha = np.array([p.copper_alpha_per_K for p in P])
        self._L = np.array([p.inductance_H for p in P])
        self._rth = np.array([p.thermal_resistance_K_W for p in P])
        self._cap = np.array([p.heat_capacity_J_K for p in P])
        self._lower = np.tril_indices(n, -1)  # crba fills the upper triangle of M
        self._flags_key: tuple[bool, ...] = ()
        self._flags = np.zeros(0, np.int64)
        self.model.armature = np.zeros(n)  # the rotors are the kernel's (N²·Jm per joint)
        # state: the kernel's matrix, one row per quantity (q, qd, ... are views of its rows)
        import firmware_py.emulator.arm_kernel as K

        self._K = K
        self.S = np.zeros((K.N_S, n))
        q0 = arm.q_init_rad if arm.q_init_rad is not None else (0.0,) * n
        self.S[K.S_Q] = q0
        self.S[K.S_QM] = q0
        self.S[K.S_PE] = q0
        self.comp = np.zeros(n, dtype=bool)
        # a stuck encoder (fault injection) reads this value; NaN while it works
        self.encoder_stuck_at = np.full(n, np.nan)
        self.temperature = np.array(
            [p.ambient_C if p.temperature_init_C is None else p.temperature_init_C for p in P]
        )
        self.acc_i_meas = np.zeros(n)
        self.acc_n = np.zeros(n, dtype=np.int64)
        # Bridge frame accumulators: the bridge voltage sampled once a chunk (≤ 1 ms, as a
        # drive samples its duty cycle) and the Hall current of every sub-step
        self.acc_u_bridge = np.zeros(n)
        self.acc_i_bridge = np.zeros(n)
        self.acc_n_bridge = np.zeros(n, dtype=np.int64)
        self.saturated_substeps = np.zeros(n, dtype=np.int64)
        self.contact_force_N = 0.0
        self.contact_first_substep: int | None = None
        self.substep = 0
        self.hands: list[HandFn | None] = [None] * n
        self.hand_t0 = np.zeros(n)
        self.hand_torque = np.zeros(n)
        self.hand_peak = np.zeros(n)
        self.obstacles = list(arm.obstacles)
        # what _obstacle_terms gives without obstacles (read only: the kernel loops over none)
        self._no_obstacle = (np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0))
        self._obstacle_frames = [self.model.getFrameId(o.link) for o in self.obstacles]
        for o, fid in zip(self.obstacles, self._obstacle_frames, strict=True):
            if fid >= len(self.model.frames):
                raise ValueError(f"{arm.source}: obstacle on unknown link {o.link!r}")
        self._pending = sorted(arm.payload_changes, key=lambda c: c.t)
        self.payload_kg = 0.0
        self.payload_com = (0.0, 0.0, 0.0)
        self.set_payload(arm.payload_kg, arm.payload_com_m)
        self.effects: list[Mapping[str, Mapping[str, Any]]] = [j.effects for j in arm.joints]
        self.set_all_effects(self.effects)
        self._resistance()
        self._load_kernel()

    def _load_kernel(self) -> None:
        """Load (or compile) the sub-step kernel now, with no sub-step: a real-time emulator's
        first frame must not wait for it."""
        K, n = self._K, self.n
        z, zi, zb = np.zeros(n), np.zeros(n, np.int64), np.zeros(n, np.bool_)
        K.substeps(0, self.dt, self.S.copy(), self._P, np.zeros((0, n)), np.eye(n), z, z, z,
                   zi, z, zb, z, z, self.cog_a, self.cog_h, self.cog_ph, np.zeros((0, n)),
                   np.zeros(0), np.zeros(0), np.zeros(0), z, np.zeros(8, np.int64))  # fmt: skip

    q = property(lambda self: self.S[self._K.S_Q])
    qd = property(lambda self: self.S[self._K.S_V])
    qm = property(lambda self: self.S[self._K.S_QM])  # motor side, link radians
    vm = property(lambda self: self.S[self._K.S_VM])
    qdd = property(lambda self: self.S[self._K.S_QDD])
    i = property(lambda self: self.S[self._K.S_I])
    i_meas = property(lambda self: self.S[self._K.S_IM])
    voltage = property(lambda self: self.S[self._K.S_U])
    integ = property(lambda self: self.S[self._K.S_INTEG])
    pos_est = property(lambda self: self.S[self._K.S_PE])
    vel_est = property(lambda self: self.S[self._K.S_VE])
    friction_torque = property(lambda self: self.S[self._K.S_F])

    # --- configuration -----------------------------------------------------------------
    def set_payload(self, mass_kg: float, com_m: Sequence[float]) -> None:
        """The physical payload on the tool (no message to anyone: it is the world changing)."""
        pin = self._pin
        k = self._tip_joint
        inertia = pin.Inertia(self._base_inertia[k])
        if mass_kg > 0:
            c = self._tip_placement.act(np.asarray(com_m, float))
            inertia = inertia + pin.Inertia(float(mass_kg), c, np.zeros((3, 3)))
        self.model.inertias[k] = inertia
        self.payload_kg = float(mass_kg)
        self.payload_com = _vec3(com_m)

    def set_effects(self, k: int, effects: Mapping[str, Mapping[str, Any]]) -> None:
        eff = list(self.effects)
        eff[k] = effects
        self.set_all_effects(eff)

    def set_all_effects(self, effects: Sequence[Mapping[str, Mapping[str, Any]]]) -> None:
        """Compile every joint's enabled effects into parameter arrays (zero where off)."""
        for e in effects:
            bad = set(e) - set(ARM_EFFECTS)
            if bad:
                raise ValueError(f"effects {sorted(bad)} are not simulated on arms")
        self.effects = list(effects)
        E = self.effects
        g = [e.get("coulomb") for e in E]
        self.fc_pos = _col(g, "pos_Nm", 0.0)
        self.fc_neg = _col(g, "neg_Nm", 0.0)
        g = [e.get("viscous") for e in E]
        self.bv_pos = _col(g, "pos_Nms", 0.0)
        self.bv_neg = _col(g, "neg_Nms", 0.0)
        g = [e.get("stribeck") for e in E]
        self.stribeck_mask = np.array([x is not None for x in g])
        self.fs = _col(g, "fs_Nm", 0.0)
        self.vs = _col(g, "vs_rad_s", 1.0)
        self.s_exp = _col(g, "exponent", 2.0)
        g = [e.get("load_friction") for e in E]
        self.load_on = any(x is not None for x in g)
        self.mu = _col(g, "mu", 0.0)
        g = [e.get("gear_ripple") for e in E]
        self.ripple_on = any(x is not None for x in g)
        self.r_cos = _col(g, "cos", 0.0)
        self.r_sin = _col(g, "sin", 0.0)
        self.r_order = _col(g, "order", 2.0) * self.ratio
        g = [e.get("lifting_friction") for e in E]
        self.lift_on = any(x is not None for x in g)
        self.lift_c = _col(g, "coulomb_Nm", 0.0)
        self.lift_b = _col(g, "viscous_Nms", 0.0)
        g = [e.get("gear_compliance") for e in E]
        was = self.comp
        self.comp = np.array([x is not None for x in g])
        self.k_gear = _col(g, "stiffness_Nm_rad", 0.0)
        self.c_gear = _col(g, "damping_Nms_rad", 0.0)
        self.half_backlash = 0.5 * _col(g, "backlash_rad", 0.0)
        if self.comp.any():
            self._check_gear_modes()
        if (self.comp != was).any():
            # a gear switched compliant starts at static equilibrium: wound up by the gravity
            # load (g = k·(qm − q ∓ backlash/2)); a rigid one has its motor where its link is
            tg = self.gravity_torque()
            S, K = self.S, self._K
            for k in np.flatnonzero(self.comp != was):
                S[K.S_VM, k] = S[K.S_V, k]
                S[K.S_QM, k] = S[K.S_Q, k]
                if self.comp[k] and abs(tg[k]) > 1e-9:  # rounding does not pick a flank
                    side = math.copysign(self.half_backlash[k], tg[k])
                    S[K.S_QM, k] += tg[k] / self.k_gear[k] + side
        g = [e.get("cogging") for e in E]
        kmax = max((len(x["amplitudes_Nm"]) for x in g if x is not None), default=0)
        self.cogging_on = kmax > 0
        self.cog_a = np.zeros((self.n, kmax))
        self.cog_h = np.zeros((self.n, kmax))
        self.cog_ph = np.zeros((self.n, kmax))
        for k, x in enumerate(g):
            if x is None:
                continue
            m = len(x["amplitudes_Nm"])
            self.cog_a[k, :m] = np.array(x["amplitudes_Nm"]) * self.ratio[k]
            self.cog_h[k, :m] = np.array(x["harmonics"]) * self.ratio[k]
            self.cog_ph[k, :m] = x["phases_rad"]
        g = [e.get("temperature") for e in E]
        self.temperature_on = any(x is not None for x in g)
        self.k_coulomb = _col(g, "k_coulomb_per_K", 0.0)
        self.k_viscous = _col(g, "k_viscous_per_K", 0.0)
        self.t_ref = np.array(
            [
                float(x["reference_C"]) if x else p.ambient_C
                for x, p in zip(g, self.params, strict=True)
            ]
        )
        g = [e.get("high_speed") for e in E]
        self.hs_on = any(x is not None for x in g)
        self.hs_knee = _col(g, "knee_rad_s", 1.0)
        self.hs_gain = _col(g, "gain_Nm", 0.0)
        self.hs_exp = _col(g, "exponent", 2.0)
        g = [e.get("nonlinear_viscous") for e in E]
        self.nv_on = any(x is not None for x in g)
        self.nv_c2 = _col(g, "quadratic_Nms2_rad2", 0.0)
        self.nv_c3 = _col(g, "cubic_Nms3_rad3", 0.0)
        g = [e.get("lubricant_film") for e in E]
        self.film_on = any(x is not None for x in g)
        self.film_drag = _col(g, "drag_Nm", 0.0)
        self.film_inv_vref = 1.0 / _col(g, "reference_rad_s", 1.0)
        self.film_power = 1.0 - _col(g, "thickness_exponent", 0.0)
        g = [e.get("friction_curve") for e in E]
        self.curve_on = any(x is not None for x in g)
        self.curve = np.array([x["coefs_A"] if x else [0.0] * 4 for x in g], float)
        self.curve_cx = np.array(
            [60.0 / (2 * math.pi) / float(x["speed_unit_rpm"]) if x else 0.0 for x in g]
        )
        self.curve_sp = _col(g, "scale_pos", 0.0) * self.ktn
        self.curve_sn = _col(g, "scale_neg", 0.0) * self.ktn
        g = [e.get("presliding") for e in E]
        self.dahl = np.array([x is not None for x in g], float)
        self.x_pre = _col(g, "distance_rad", 1.0)
        if hasattr(self, "R"):
            self._P = self._param_matrix()

    def _check_gear_modes(self) -> None:
        """Refuse a compliant gear whose mode (motor side against the link, the other joints
        free, at the present pose) is too fast for the sub-step's explicit spring."""
        pin = self._pin
        M = pin.crba(self.model, self.data, self.S[self._K.S_Q]).copy()
        M[self._lower] = M.T[self._lower]
        inv_m = np.diag(np.linalg.inv(M))
        for k in np.flatnonzero(self.comp):
            w = math.sqrt(self.k_gear[k] * (inv_m[k] + 1.0 / self.rotor[k]))
            if w * self.dt > 1.0:
                raise ValueError(
                    f"gear_compliance on joint {k + 1}: its gear mode ({w / (2 * math.pi):.0f} Hz)"
                    f" needs substep_hz ≥ {w:.0f}"
                )

    def _resistance(self) -> None:
        self.R = self._R0 * (1.0 + self._alpha * (self.temperature - self.ambient))
        self.a_el = np.exp(-self.R * self.dt / self._L)
        if not hasattr(self, "_P"):
            self._P = self._param_matrix()
        self._P[self._K.P_INVR] = 1.0 / self.R
        self._P[self._K.P_AEL] = self.a_el

    def _standard_normal(self, k: int, n: int) -> np.ndarray:
        """The next n numbers of joint k's noise stream."""
        buf, pos = self._noise_buf[k], self._noise_pos[k]
        if pos + n > len(buf):
            buf = np.concatenate([buf[pos:], self.rngs[k].standard_normal(max(NOISE_BLOCK, n))])
            pos = 0
            self._noise_buf[k] = buf
        self._noise_pos[k] = pos + n
        return buf[pos : pos + n]

    def _hall_noise(self, n: int) -> np.ndarray:
        """(n, joints): each joint's next n noise numbers times its σ (0 where σ is not
        positive). Served from a block of every joint's scaled numbers: a joint's stream is the
        same however it is cut (``_standard_normal``), so these are the numbers, and the
        products, one draw per joint per chunk gives; read only (the kernel reads it)."""
        blk, pos = self._noise_blk, self._noise_blk_pos
        if pos + n > len(blk):
            m = max(NOISE_BLOCK, n)
            new = np.zeros((m, self.n))
            for k in range(self.n):
                s = self.hall_sigma[k]
                if s > 0:
                    new[:, k] = self._standard_normal(k, m) * s
            blk = np.concatenate([blk[pos:], new])
            pos = 0
            self._noise_blk = blk
        self._noise_blk_pos = pos + n
        return blk[pos : pos + n]

    def set_hand(self, k: int, fn: HandFn | None, t0: float) -> None:
        self.hands[k] = fn
        self.hand_t0[k] = t0
        self.hand_peak[k] = 0.0
        if fn is None:
            self.hand_torque[k] = 0.0

    def trace_lists(self) -> tuple[list[float], list[float], list[float], list[float], list[float]]:
        """q, q̇, i, temperature and hand torque of every joint as Python floats: what each
        ``ArmJointView`` gives one at a time (float of the same element), for a per-cycle
        trace of all joints in five reads."""
        K = self._K
        S = self.S
        return (
            S[K.S_Q].tolist(),
            S[K.S_V].tolist(),
            S[K.S_I].tolist(),
            self.temperature.tolist(),
            self.hand_torque.tolist(),
        )

    def take_mean_current(self, k: int) -> float:
        if self.acc_n[k] == 0:
            return float(self.i_meas[k])
        m = float(self.acc_i_meas[k] / self.acc_n[k])
        self.acc_i_meas[k] = 0.0
        self.acc_n[k] = 0
        return m

    def take_bridge_means(self, k: int) -> tuple[float, float]:
        """Joint k's mean bridge voltage [V] and Hall current [A] since the last call."""
        n = int(self.acc_n_bridge[k])
        if n == 0:
            return float(self.voltage[k]), float(self.i_meas[k])
        out = (float(self.acc_u_bridge[k] / n), float(self.acc_i_bridge[k] / n))
        self.acc_u_bridge[k] = self.acc_i_bridge[k] = 0.0
        self.acc_n_bridge[k] = 0
        return out

    def position_measured(self, k: int) -> float:
        """Encoder position [rad at the link]: the motor side, in counts (or a stuck reading)."""
        if not math.isnan(self.encoder_stuck_at[k]):
            return float(self.encoder_stuck_at[k])
        c = self.cnt_per_rad[k]
        return float(math.floor(self.qm[k] * c) / c)

    def stick_encoder(self, k: int, stuck: bool = True) -> None:
        """Fault injection: joint k's encoder keeps its present reading (or works again)."""
        self.encoder_stuck_at[k] = math.nan
        if stuck:
            self.encoder_stuck_at[k] = self.position_measured(k)
        self._P[self._K.P_ESTUCK, k] = float(stuck)
        self._P[self._K.P_EVAL, k] = self.encoder_stuck_at[k] if stuck else 0.0

    def gravity_torque(self) -> np.ndarray:
        """g(q) of the present pose and payload [N·m] (what holding the arm takes)."""
        return self._pin.computeGeneralizedGravity(self.model, self.data, self.q).copy()

    # --- the sub-step loop -------------------------------------------------------------
    def _param_matrix(self) -> np.ndarray:
        """The per-joint parameters as the kernel's rows (see arm_kernel.P_*)."""
        import firmware_py.emulator.arm_kernel as K

        P = np.zeros((K.N_P, self.n))
        P[K.P_KTN] = self.ktn
        P[K.P_KBN] = self.kbn
        P[K.P_VBUS] = self.vbus
        P[K.P_KP] = self.kp
        P[K.P_KIDT] = self.ki_dt
        P[K.P_INVR] = 1.0 / self.R
        P[K.P_AEL] = self.a_el
        P[K.P_GAIN] = self.hall_gain
        P[K.P_HOFF] = self.hall_off
        P[K.P_LSB] = self.hall_lsb
        P[K.P_CNT] = self.cnt_per_rad
        P[K.P_PLLKP] = self.pll_kp
        P[K.P_PLLKI] = self.pll_ki
        P[K.P_ROTOR] = self.rotor
        P[K.P_FCPOS] = self.fc_pos
        P[K.P_FCNEG] = self.fc_neg
        P[K.P_BVPOS] = self.bv_pos
        P[K.P_BVNEG] = self.bv_neg
        P[K.P_STRIB] = self.stribeck_mask.astype(float)
        P[K.P_FS] = self.fs
        P[K.P_VS] = self.vs
        P[K.P_SEXP] = self.s_exp
        P[K.P_MU] = self.mu
        P[K.P_RCOS] = self.r_cos
        P[K.P_RSIN] = self.r_sin
        P[K.P_RORD] = self.r_order
        P[K.P_LIFTC] = self.lift_c
        P[K.P_LIFTB] = self.lift_b
        P[K.P_HSKNEE] = self.hs_knee
        P[K.P_HSGAIN] = self.hs_gain
        P[K.P_HSEXP] = self.hs_exp
        P[K.P_NVC2] = self.nv_c2
        P[K.P_NVC3] = self.nv_c3
        P[K.P_FILMC] = self.film_drag
        P[K.P_FILMIV] = self.film_inv_vref
        P[K.P_FILMP] = self.film_power
        P[K.P_C1], P[K.P_C2], P[K.P_C3], P[K.P_C4] = self.curve.T
        P[K.P_CX] = self.curve_cx
        P[K.P_CSP] = self.curve_sp
        P[K.P_CSN] = self.curve_sn
        P[K.P_BRAKET] = self.brake_t
        P[K.P_DAHL] = self.dahl
        P[K.P_XPRE] = self.x_pre
        P[K.P_COMP] = self.comp.astype(float)
        P[K.P_KG] = self.k_gear
        P[K.P_CG] = self.c_gear
        P[K.P_HB] = self.half_backlash
        stuck = ~np.isnan(self.encoder_stuck_at)
        P[K.P_ESTUCK] = stuck.astype(float)
        P[K.P_EVAL] = np.where(stuck, self.encoder_stuck_at, 0.0)
        return P

    def _obstacle_terms(
        self, q: np.ndarray, v: np.ndarray, t: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per obstacle: the row n·J (depth rate per joint rate), the depth, k and c now."""
        pin = self._pin
        model, data = self.model, self.data
        if not self.obstacles:  # the common case: the same four empty arrays every chunk
            return self._no_obstacle
        active = [(o, f) for o, f in zip(self.obstacles, self._obstacle_frames, strict=True)]
        active = [(o, f) for o, f in active if t >= o.t0]
        m = len(active)
        rows = np.zeros((m, self.n))
        d0 = np.zeros(m)
        ks = np.zeros(m)
        cs = np.zeros(m)
        if not m:
            return rows, d0, ks, cs
        pin.forwardKinematics(model, data, q)
        for r, (o, fid) in enumerate(active):
            pl = pin.updateFramePlacement(model, data, fid)
            x = pl.act(np.asarray(o.offset_m, float))
            nrm = np.asarray(o.normal, float)
            nrm = nrm / np.linalg.norm(nrm)
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            arm_r = x - pl.translation
            Jp = J[:3] - np.cross(arm_r, J[3:].T).T  # velocity of the touching point
            # depth(q) = n·(point − x(q)), so ∂depth/∂q = −n·Jp; the push f·n on the point is
            # the generalised torque (n·Jp)ᵀ·f
            rows[r] = nrm @ Jp
            d0[r] = float(nrm @ (np.asarray(o.point_m, float) - x))
            ks[r] = o.stiffness_N_m
            cs[r] = o.damping_Ns_m
        return rows, d0, ks, cs

    def advance(
        self, n: int, bridge: np.ndarray, i_cmd: np.ndarray, brake: np.ndarray, t_start: float
    ) -> None:
        """n sub-steps; ``bridge``, ``i_cmd``, ``brake`` are per joint, constant over them."""
        if n <= 0:
            return
        K = self._K
        pin = self._pin
        model, data = self.model, self.data
        dt = self.dt
        t_end = t_start + n * dt
        while self._pending and self._pending[0].t < t_end - 0.5 * dt:
            ch = self._pending[0]
            k = round((ch.t - t_start) / dt)
            if k > 0:  # run up to the change, then the rest
                self.advance(k, bridge, i_cmd, brake, t_start)
                self.advance(n - k, bridge, i_cmd, brake, t_start + k * dt)
                return
            self._pending.pop(0)
            self.set_payload(ch.mass_kg, ch.com_m)
        nj = self.n
        if self.temperature_on:
            dT = self.temperature - self.t_ref
            kc = np.maximum(0.1, 1.0 - self.k_coulomb * dT)
            kv = np.maximum(0.1, 1.0 - self.k_viscous * dT)
        else:
            kc = kv = self._unit
        P = self._P
        S = self.S
        S[K.S_ACCIM] = 0.0
        S[K.S_ACCI2] = 0.0
        S[K.S_NSAT] = 0.0
        noise = self._hall_noise(n)
        key = (
            self.load_on,
            self.ripple_on,
            self.lift_on,
            self.hs_on,
            self.nv_on,
            self.curve_on,
            self.cogging_on,
            bool(self.comp.any()),
            self.film_on,
        )
        if key != self._flags_key:  # the kernel's switches, made again only when they change
            self._flags_key = key
            self._flags = np.array(key, dtype=np.int64)
        flags = self._flags
        bridge_a = np.asarray(bridge, dtype=np.int64)
        icmd_a = np.asarray(i_cmd, dtype=float)
        brake_a = np.asarray(brake, dtype=np.bool_)
        done = 0
        f_max = 0.0
        while done < n:
            m = min(self.chunk, n - done)
            t = t_start + done * dt
            q = S[K.S_Q].copy()
            v = S[K.S_V].copy()
            M = pin.crba(model, data, q).copy()
            M[self._lower] = M.T[self._lower]
            h = pin.nonLinearEffects(model, data, q, v).copy()
            g = pin.computeGeneralizedGravity(model, data, q).copy() if self.lift_on else h
            ext = np.zeros(nj)
            for k, fn in enumerate(self.hands):
                if fn is not None:
                    th = fn(t - self.hand_t0[k], float(q[k]), float(v[k]))
                    ext[k] = th
                    self.hand_torque[k] = th
                    if abs(th) > self.hand_peak[k]:
                        self.hand_peak[k] = abs(th)
            rows, d0, ks, cs = self._obstacle_terms(q, v, t)
            fo = K.substeps(
                m,
                dt,
                S,
                P,
                noise[done : done + m],
                M,
                h,
                g,
                ext,
                bridge_a,
                icmd_a,
                brake_a,
                kc,
                kv,
                self.cog_a,
                self.cog_h,
                self.cog_ph,
                rows,
                d0,
                ks,
                cs,
                q,
                flags,
            )
            f_max = max(f_max, fo)
            self.acc_u_bridge += m * S[K.S_U]
            done += m
        self.contact_force_N = f_max
        S[K.S_INTEG] *= bridge_a == BRIDGE_CURRENT
        self.acc_i_meas += S[K.S_ACCIM]
        self.acc_n += n
        self.acc_i_bridge += S[K.S_ACCIM]
        self.acc_n_bridge += n
        self.saturated_substeps += S[K.S_NSAT].astype(np.int64)
        self.substep += n
        if f_max > 0.0 and self.contact_first_substep is None:
            self.contact_first_substep = self.substep - n
        tn = n * dt
        heat = S[K.S_ACCI2] * dt * self.R
        loss = (self.temperature - self.ambient) / self._rth * tn
        self.temperature = self.temperature + (heat - loss) / self._cap
        self._resistance()


class ArmJointView:
    """One joint of an ``ArmPhysics``, with the attributes the drive and the frames read from a
    ``JointPhysics`` (so ``EmulatedJoint`` serves both)."""

    def __init__(self, arm: ArmPhysics, k: int) -> None:
        self.arm = arm
        self.k = k
        self.p = arm.params[k]

    q = property(lambda self: float(self.arm.q[self.k]))
    qd = property(lambda self: float(self.arm.qd[self.k]))
    qm = property(lambda self: float(self.arm.qm[self.k]))
    vm = property(lambda self: float(self.arm.vm[self.k]))
    qdd = property(lambda self: float(self.arm.qdd[self.k]))
    i = property(lambda self: float(self.arm.i[self.k]))
    i_meas = property(lambda self: float(self.arm.i_meas[self.k]))
    temperature = property(lambda self: float(self.arm.temperature[self.k]))
    vel_est = property(lambda self: float(self.arm.vel_est[self.k]))
    hand_torque = property(lambda self: float(self.arm.hand_torque[self.k]))
    hand_peak = property(lambda self: float(self.arm.hand_peak[self.k]))
    friction_torque = property(lambda self: float(self.arm.friction_torque[self.k]))
    saturated_substeps = property(lambda self: int(self.arm.saturated_substeps[self.k]))

    @property
    def position_measured(self) -> float:
        return self.arm.position_measured(self.k)

    def take_mean_current(self) -> float:
        return self.arm.take_mean_current(self.k)

    def take_bridge_means(self) -> tuple[float, float]:
        return self.arm.take_bridge_means(self.k)

    def stick_encoder(self, stuck: bool = True) -> None:
        self.arm.stick_encoder(self.k, stuck)

    def set_hand(self, fn: HandFn | None, t0: float) -> None:
        self.arm.set_hand(self.k, fn, t0)

    def set_effects(self, effects: Mapping[str, Mapping[str, Any]]) -> None:
        self.arm.set_effects(self.k, effects)

    def advance(self, *args: Any) -> None:
        raise RuntimeError("an arm's joints advance together (ArmPhysics.advance)")
