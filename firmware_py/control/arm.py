"""The arm controller: g(q) of the whole chain from the URDF, per-joint friction from the model
file, a payload the operator can change at run time, and seed 000's collision stop.

Per cycle, for the joints in chain order:

    I_cmd,k = g_k(q) / (Kt·N)_k + [static + ξ·friction + back-EMF]_k(q_k, q̇_k, T_k)

The collision monitor runs in every mode. Its residual is the measured current minus the
current the model says the observed motion needs,

    r_k = I_meas,k − ([M(q) + N²Jm]·q̈ + C(q,q̇)q̇ + g(q))_k / (Kt·N)_k − I_friction,k(q̇_k),

i.e. an external torque estimate in motor amperes (q̈ from the drive's velocity, differenced).
Filtered at a first-order K_O this is the generalized-momentum observer (De Luca & Mattone
2003; Haddadin et al. 2017), r = K_O·(p − p(0) − ∫(τ_m − τ_f + Cᵀq̇ − g + r) dt) with
p = M̄(q)q̇, sampled: p_k − p_{k−1} = M̄_k·Δq̇_k + ΔM̄_k·q̇, and ΔM̄·q̇ − Cᵀq̇·Δt = C q̇·Δt, so
its integrand per cycle is this residual times Δt and it needs the velocity step Δq̇, never a
q̈ estimate on its own (a test holds the two forms together). An impact channel (the observer
at ``fast_hz`` minus its ``base_s`` average: a band that a guiding hand, which changes its
push over tenths of a second, hardly reaches) catches a collision; the load channel (the
observer at 1/``slow_s``) catches a sustained unexplained load such as an unannounced
payload. Each threshold is ``n_sigma × noise`` plus ``speed_A_per_rad_s × |q̇|`` (friction and
velocity errors grow with speed); the slow one also allows ``guide_A`` for the hand that
guides the arm.

The encoders sit on the motors. Through a compliant gear (``compliant_gears``; every harmonic
drive winds up and has some lost motion) the residual is the external torque minus M(q)·δ̈,
δ the gear's deflection (motor − link): a motor-side torque the model gets wrong — the
friction and velocity errors the speed term allows for, a friction step as the motor
reverses — first accelerates the rotor alone (N²Jm), for the part of a gear period before the
spring passes it on; the residual reads that as the whole arm moving, M̄·(N²Jm)⁻¹ times too
large, and couples it into the other joints through M's off-diagonal terms; after it, and
at every flank change of the lost motion, the gear rings at its mode. So on compliant gears
(1) the impact channel's observer gain is ``observer_hz`` (30 Hz), below the gears' mode
(50–60 Hz here): a first-order observer can never exceed the peak of a burst it filters, and
shrinks one that lasts a quarter gear period and the ringing after it — the rigid arm's
300 Hz passed both whole; and (2) its model-error allowance is |M̄(q)|·(N²Jm)⁻¹
(element-wise absolute, refreshed with the noise floor) applied to the rigid one (as
torques), the peak of the rotor-alone burst. The noise floor is learned through the same
filters; the load channel (0.3 s, far below the gear's mode) stays as it is. Nothing of the
gear's stiffness or backlash is in the monitor. With rigid gears the monitor is the 300 Hz
one, unchanged.

When a channel passes its threshold the controller switches to
``gravity`` mode in that same cycle and, for ``stop_s``, adds a damping current
−(M(q)_kk + N²Jm)/``stop_tau_s``·q̇_k that takes the motion (and any rebound) out; then the arm
is compliant to the contact. It reports the joint, the residual and the ``collision`` reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from firmware_py.control.feedback import JointFeedback
from firmware_py.control.shaping import FrictionShaping
from firmware_py.control.source import CompensationController
from firmware_py.model import Group, JointModel, Mode, friction_scale
from firmware_py.model.arm import ArmDynamics
from firmware_py.protocol import DriveState, EStopReason

NOISE_EVERY = 10  # cycles between updates of the pose-dependent noise floor


@dataclass(frozen=True)
class CollisionConfig:
    """Thresholds of the collision monitor (see the module docstring); currents in A."""

    enabled: bool = True
    noise_A: tuple[float, ...] = (0.01,)  # the least noise floor per joint (one value: all)
    n_sigma_fast: float = 12.0
    n_sigma_slow: float = 12.0
    speed_A_per_rad_s: float = 0.3
    stick_band_rad_s: float = 0.05  # below it the model's smoothed Coulomb law differs from a
    # stuck joint's true friction by up to the Coulomb level: added to the thresholds there
    guide_A: tuple[float, ...] = (0.8,)  # the most a guiding hand is expected to load a joint
    fast_hz: float = 300.0
    base_s: float = 0.02  # the impact channel is the fast residual minus this average
    slow_s: float = 0.3
    stop_s: float = 0.3  # after a detection, the motion is damped out over this
    stop_tau_s: float = 0.05  # ... with a damping current of time constant M(q)_kk / D_k
    settle_s: float = 0.5  # after the drives enable (brake released, currents slewed in);
    # the noise floor is measured over its second half, the arm at rest
    compliant_gears: bool = False  # harmonic drives with wind-up and lost motion (see below)
    observer_hz: float = 30.0  # compliant gears: the impact channel's observer gain K_O/2π,
    # below the gears' lowest mode (√(k/N²Jm) = 50 Hz for k = 4e4 N·m/rad, N²Jm = 0.4 kg·m²)

    def per_joint(self, values: tuple[float, ...], n: int) -> np.ndarray:
        if len(values) == 1:
            return np.full(n, float(values[0]))
        if len(values) != n:
            raise ValueError(f"collision: {len(values)} values for {n} joints")
        return np.asarray(values, float)


@dataclass(frozen=True)
class CollisionEvent:
    """One detection: which joint, how large, on which channel, in which cycle."""

    t: float
    cycle: int
    node: int
    channel: str  # "impact" (fast) or "load" (slow, e.g. an unannounced payload)
    residual_A: float
    threshold_A: float
    reason: EStopReason = EStopReason.COLLISION

    def text(self) -> str:
        return (
            f"COLLISION ({self.reason.name}, {self.channel}) on joint {self.node}: residual "
            f"{self.residual_A:+.3f} A over {self.threshold_A:.3f} A; mode gravity"
        )


@dataclass
class CollisionMonitor:
    """The residual filters and thresholds of every joint (chain order)."""

    config: CollisionConfig
    nodes: tuple[int, ...]
    rate_hz: float
    r_fast: np.ndarray = field(init=False)
    r_slow: np.ndarray = field(init=False)
    last: np.ndarray = field(init=False)  # the latest raw residual [A]

    def __post_init__(self) -> None:
        n = len(self.nodes)
        c = self.config
        self.noise_floor = c.per_joint(c.noise_A, n)
        self.noise = self.noise_floor.copy()
        self.qdd_noise = np.zeros(n)  # rad/s², learned over the settle period
        self._learn: list[np.ndarray] = []
        self.guide = c.per_joint(c.guide_A, n)
        fast_hz = c.observer_hz if c.compliant_gears else c.fast_hz
        self.a_fast = 1.0 - math.exp(-2.0 * math.pi * fast_hz / self.rate_hz)
        self.a_slow = 1.0 - math.exp(-1.0 / (c.slow_s * self.rate_hz))
        self.a_base = 1.0 - math.exp(-1.0 / (c.base_s * self.rate_hz))
        self.r_base = np.zeros(n)
        self.r_fast = np.zeros(n)
        self.r_slow = np.zeros(n)
        self.last = np.zeros(n)
        self.primed = 0
        self.latched = False  # reported; re-armed once every residual is under half threshold
        self.amplify: np.ndarray | None = None  # compliant gears: |M̄|·B⁻¹ in A per A
        self.events: list[CollisionEvent] = []
        # the largest |channel| / threshold seen per joint since the start (impact, load)
        self.peak_ratio = np.zeros((2, n))

    def learn(self, r: np.ndarray) -> None:
        """One residual of the settle period's second half: the impact channel's noise."""
        self._learn.append(r.copy())

    def learned(self, inertia_per_A: np.ndarray) -> None:
        """End of the settle period: the noise floor per joint is what the impact channel
        showed at rest (its filters run over the samples), never below ``noise_A``. Most of
        it is the q̈ estimate's noise times the joint's inertia, so it is kept as a q̈ noise
        and scaled by M(q)_kk / (Kt·N)_k (``inertia_per_A``, kg·m²/(N·m/A)) as the arm moves."""
        if len(self._learn) < 20:
            self._learn = []
            return
        R = np.array(self._learn)
        f = R[0].copy()
        b = R[0].copy()
        out = []
        for r in R:
            f += self.a_fast * (r - f)
            b += self.a_base * (r - b)
            out.append(f - b)
        X = np.array(out[len(out) // 4 :])
        self.qdd_noise = X.std(axis=0) / inertia_per_A
        self._learn = []

    def scale_noise(self, inertia_per_A: np.ndarray) -> None:
        """The noise floor at the present pose."""
        self.noise = np.maximum(self.noise_floor, self.qdd_noise * inertia_per_A)

    def amplification(self, mass: np.ndarray, rotor: np.ndarray, ktn: np.ndarray) -> None:
        """Compliant gears at the present pose: |M(q) + B|·B⁻¹ (B = N²Jm), as currents
        (A of allowance on joint k per A on joint j)."""
        mbar = np.abs(mass + np.diag(rotor))
        self.amplify = mbar / rotor[None, :] * (ktn[None, :] / ktn[:, None])

    def reset(self) -> None:
        """Start the filters afresh (a new payload, drives re-enabled)."""
        self.r_fast[:] = 0.0
        self.r_base[:] = 0.0
        self.r_slow[:] = 0.0
        self.primed = 0

    def update(
        self, t: float, cycle: int, r: np.ndarray, qd: np.ndarray, coulomb_A: np.ndarray
    ) -> CollisionEvent | None:
        c = self.config
        self.last = r
        if self.primed == 0:  # start the filters at the first residual, not at 0
            self.r_fast[:] = r
            self.r_base[:] = r
            self.r_slow[:] = r
        self.primed += 1
        self.r_fast += self.a_fast * (r - self.r_fast)
        self.r_base += self.a_base * (r - self.r_base)
        self.r_slow += self.a_slow * (r - self.r_slow)
        aqd = np.abs(qd)
        speed = c.speed_A_per_rad_s * aqd + coulomb_A * np.clip(
            1.0 - aqd / c.stick_band_rad_s, 0, 1
        )
        # through compliant gears the model's motor-side errors reach the residual amplified
        fast_speed = speed if self.amplify is None else self.amplify @ speed
        th_fast = c.n_sigma_fast * self.noise + fast_speed
        th_slow = c.n_sigma_slow * self.noise + speed + self.guide
        fast = self.r_fast - self.r_base
        # the slow average needs its time constant before it means anything
        slow_ready = self.primed > c.slow_s * self.rate_hz
        over_fast = np.abs(fast) / th_fast
        over_slow = np.abs(self.r_slow) / th_slow if slow_ready else np.zeros_like(fast)
        np.maximum(self.peak_ratio[0], over_fast, out=self.peak_ratio[0])
        np.maximum(self.peak_ratio[1], over_slow, out=self.peak_ratio[1])
        worst = max(float(over_fast.max()), float(over_slow.max()))
        if self.latched:
            self.latched = worst > 0.5
            return None
        if worst <= 1.0:
            return None
        if over_fast.max() >= over_slow.max():
            k = int(np.argmax(over_fast))
            ev = CollisionEvent(
                t, cycle, self.nodes[k], "impact", float(fast[k]), float(th_fast[k])
            )
        else:
            k = int(np.argmax(over_slow))
            ev = CollisionEvent(
                t, cycle, self.nodes[k], "load", float(self.r_slow[k]), float(th_slow[k])
            )
        self.events.append(ev)
        self.latched = True
        return ev


def friction_only(model: JointModel) -> JointModel:
    """A joint model without its own gravity terms: the chain's g(q) replaces them."""
    return JointModel([t for t in model.terms if t.group is not Group.GRAVITY])


class ArmController:
    """Gravity of the whole chain plus per-joint friction, with the collision monitor.

    ``nodes`` are the joints in chain order; ``kt_link`` is Kt·N per joint [N·m/A] and
    ``rotor_link`` N²·Jm per joint [kg·m²] (the reflected rotor inertia the residual needs).
    """

    def __init__(
        self,
        dynamics: ArmDynamics,
        nodes: Sequence[int],
        models: Mapping[int, JointModel],
        kt_link: Sequence[float],
        rotor_link: Sequence[float],
        mode: Mode | str = Mode.GRAVITY,
        xi: float = 0.5,
        *,
        rate_hz: float = 1000.0,
        shaping: FrictionShaping | None = None,
        collision: CollisionConfig | None = None,
        payload_kg: float = 0.0,
        payload_com_m: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.dyn = dynamics
        self.nodes = tuple(nodes)
        n = len(self.nodes)
        if dynamics.n != n:
            raise ValueError(f"the URDF has {dynamics.n} joints, the config {n}")
        self.ktn = np.asarray(kt_link, float)
        self.rotor = np.asarray(rotor_link, float)
        if self.ktn.shape != (n,) or self.rotor.shape != (n,) or not (self.ktn > 0).all():
            raise ValueError("kt_link and rotor_link need one positive value per joint")
        if collision is not None and collision.compliant_gears and not (self.rotor > 0).all():
            raise ValueError("collision: compliant_gears needs every joint's N²·Jm (rotor_link)")
        fr = {node: friction_only(models[node]) for node in self.nodes}
        self.friction = CompensationController(fr, mode, xi, shaping=shaping, rate_hz=rate_hz)
        self.friction_full = CompensationController(fr, Mode.ZFZG, shaping=shaping, rate_hz=rate_hz)
        self.rate_hz = float(rate_hz)
        # each joint's friction level at a crawl [A]: the model's Coulomb current
        self._coulomb_A = np.array(
            [
                0.5
                * (
                    abs(fr[n].command(0.0, 0.05, 25.0, Mode.ZFZG))
                    + abs(fr[n].command(0.0, -0.05, 25.0, Mode.ZFZG))
                )
                for n in self.nodes
            ]
        )
        self.monitor = (
            CollisionMonitor(collision, self.nodes, self.rate_hz)
            if collision is not None and collision.enabled
            else None
        )
        self.mode = Mode.OFF
        self.xi = 1.0
        self.set_mode(mode, xi)
        self._enabled_cycles = 0  # consecutive cycles with every drive enabled
        self._learning = True  # the first settle period measures the noise floor
        self.set_payload(payload_kg, payload_com_m)
        self._qd_prev: np.ndarray | None = None
        self._cycle = 0
        self._stop_until = -math.inf
        self._stop_gain = np.zeros(n)  # A per rad/s while stopping
        self._said: list[str] = []
        self.last_gravity_A = np.zeros(n)

    # --- operator actions -----------------------------------------------------------------
    def set_mode(self, mode: Mode | str, xi: float | None = None) -> None:
        mode = Mode(mode)
        xi = self.xi if xi is None else float(xi)
        friction_scale(mode, xi)
        self.friction.set_mode(mode, xi)
        self.mode, self.xi = mode, xi

    def set_payload(self, mass_kg: float, com_m: Sequence[float]) -> None:
        """The payload the operator announces: the model follows, the monitor starts afresh."""
        self.dyn.set_payload(mass_kg, com_m)
        self.payload_kg = float(mass_kg)
        self.payload_com = tuple(float(x) for x in com_m)
        # the model changed at once, the drives' currents follow within a few cycles: the
        # monitor settles again, as after an enable
        self._enabled_cycles = 0
        if getattr(self, "monitor", None) is not None:
            self.monitor.reset()  # type: ignore[union-attr]

    def take_messages(self) -> list[str]:
        out, self._said = self._said, []
        return out

    @property
    def collisions(self) -> list[CollisionEvent]:
        return self.monitor.events if self.monitor is not None else []

    # --- the cycle --------------------------------------------------------------------------
    def commands(self, t: float, fb: Mapping[int, JointFeedback]) -> dict[int, float]:
        self._cycle += 1
        js = [fb.get(node) for node in self.nodes]
        if any(j is None or not j.seen for j in js):
            return dict.fromkeys(self.nodes, 0.0)
        q = np.array([j.q for j in js])  # type: ignore[union-attr]
        qd = np.array([j.qd for j in js])  # type: ignore[union-attr]
        g = self.dyn.gravity(q)
        ig = g / self.ktn
        self.last_gravity_A = ig
        if self.monitor is not None:
            self._watch(t, fb, js, q, qd)
        if self.mode is Mode.OFF:
            return dict.fromkeys(self.nodes, 0.0)
        fr = self.friction.commands(t, fb)
        if t < self._stop_until:
            ig = ig - self._stop_gain * qd
        return {node: float(ig[k]) + fr[node] for k, node in enumerate(self.nodes)}

    def _watch(self, t, fb, js, q: np.ndarray, qd: np.ndarray) -> None:  # noqa: ANN001
        prev = self._qd_prev
        self._qd_prev = qd
        mon = self.monitor
        assert mon is not None
        if all(j.drive_state is DriveState.ENABLED for j in js):
            self._enabled_cycles += 1
        else:
            self._enabled_cycles = 0
            mon.reset()
        settle = round(mon.config.settle_s * self.rate_hz)
        if prev is None or self._enabled_cycles < settle // 2:
            return
        qdd = (qd - prev) * self.rate_hz
        tau = self.dyn.rnea(q, qd, qdd) + self.rotor * qdd
        ff = self.friction_full.commands(t, fb)
        i_model = tau / self.ktn + np.array([ff[n] for n in self.nodes])
        i_meas = np.array([j.current for j in js])
        r = i_meas - i_model
        if self._enabled_cycles < settle:
            if self._learning:
                mon.learn(r)
            return
        if self._learning or self._cycle % NOISE_EVERY == 0:
            inertia = (self.dyn.mass_diagonal(q) + self.rotor) / self.ktn
            if self._learning:
                mon.learned(inertia)
                self._learning = False
            mon.scale_noise(inertia)
            if mon.config.compliant_gears:
                mon.amplification(self.dyn.mass_matrix(q), self.rotor, self.ktn)
        ev = mon.update(t, self._cycle, r, qd, self._coulomb_A)
        if ev is not None:
            self.set_mode(Mode.GRAVITY)
            c = mon.config
            inertia = self.dyn.mass_diagonal(q) + self.rotor
            self._stop_gain = inertia / c.stop_tau_s / self.ktn
            self._stop_until = t + c.stop_s
            self._said.append(ev.text())

    def finished(self, t: float) -> bool:
        return False
