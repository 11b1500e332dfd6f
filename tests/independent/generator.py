"""An independent single-joint data generator: its own physics, parameters and conventions.

Written apart from firmware_py (nothing imported from it, no constant copied), so that data from
it can show biases that the project's own emulator shares with the model. The only thing shared
is the output file format: a CSV with ``t, joint, q, qd, i, i_cmd, temp, phase``.

Internally everything is SI at the link: torques in N·m, the link angle ``phi`` measured from the
hanging-down position, the motor angle ``theta`` with its own zero and the opposite sign (the
harmonic drive reverses). The drive reports in the joint's convention (positive current
accelerates q positive) with its own encoder zero. See README.md next to this file.
"""

from __future__ import annotations

import csv
import io
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.signal import butter, lfilter, sosfiltfilt

# The hidden-effect vocabulary this corpus covers (names as the tool under test spells them).
EFFECTS: tuple[str, ...] = (
    "offset",
    "gravity",
    "coulomb",
    "viscous",
    "inertia",
    "stribeck",
    "load_friction",
    "against_gravity",
    "cogging",
    "gear_ripple",
    "temperature",
    "backemf",
    "viscous_nonlinear",
    "viscous_sublinear",
    "presliding",
)
# Always present physically; "hidden" means left out of the base model.
ALWAYS_PRESENT: tuple[str, ...] = ("offset", "gravity", "coulomb", "viscous", "inertia")
RATES_HZ: tuple[int, ...] = (100, 250, 1000)

TICK_HZ = 4000  # the drive's internal loop: encoder read, velocity estimator, current sample
DT = 1.0 / TICK_HZ
PHYS_HZ = 1000  # physics evaluated on this grid (every report rate divides it)
ENC_BITS = 18
ENC_STEP = 2.0 * np.pi / 2**ENC_BITS  # output encoder quantum [rad]
CURRENT_LSB = 1e-3  # the drive's current resolution [A]
TEMP_LSB = 0.1  # temperature sensor resolution [°C]
GEAR = 80  # harmonic drive ratio
KT = 0.045  # motor torque constant [N·m/A] (= back-EMF constant [V·s/rad])
K_LINK = KT * GEAR  # link torque per amp [N·m/A]
J_ROTOR = 1.5e-5  # motor rotor + wave generator [kg·m²]
PHI_LO, PHI_HI = -0.5, 2.5  # usable link range from hanging-down [rad]
SPEEDS = np.geomspace(0.002, 1.75, 12)  # cruise ladder [rad/s]
ORACLE_MIN_SPEED = 0.001  # the oracle scores samples moving at least this fast [rad/s]


@dataclass
class Dataset:
    """One generated CSV and what the generator knows about it."""

    csv_path: Path
    hidden: str | None
    rate_hz: float
    seed: int
    true_noise_rms_A: float
    oracle_ratio: float
    truth: dict[str, float | str]
    rows: int
    session_s: float
    joint_params: dict[str, float] = field(default_factory=dict)


@dataclass
class Generated:
    """A dataset in memory: the reported columns and what only the generator knows."""

    hidden: str | None
    rate_hz: int
    seed: int
    columns: dict[str, np.ndarray]  # t, q, qd, i, i_cmd, temp as reported
    phase: np.ndarray
    clean: np.ndarray  # the measured current without sensor noise and quantisation [A]
    phi: np.ndarray  # true link angle from hanging-down [rad]
    v: np.ndarray  # true link velocity [rad/s]
    a: np.ndarray  # true link acceleration [rad/s²]
    params: dict[str, float]
    truth: dict[str, float | str]
    true_noise_rms_A: float
    oracle_ratio: float


# --------------------------------------------------------------------------- experiment design


@dataclass
class _Plan:
    """The planned link velocity and acceleration on the tick grid, with phase labels."""

    v: np.ndarray
    a: np.ndarray
    labels: list[tuple[int, str]]  # (first tick, label)
    phi0: float


class _Planner:
    """Builds the one experiment design: cruises, excitation, small reversals, dwells."""

    def __init__(self, phi0: float) -> None:
        self.v: list[np.ndarray] = []
        self.a: list[np.ndarray] = []
        self.labels: list[tuple[int, str]] = []
        self.n = 0
        self.phi0 = phi0
        self.phi = phi0

    def _add(self, v: np.ndarray, a: np.ndarray, label: str) -> None:
        self.labels.append((self.n, label))
        self.v.append(v)
        self.a.append(a)
        self.n += len(v)
        self.phi += float(np.sum(v) * DT)

    def dwell(self, seconds: float) -> None:
        k = int(round(seconds * TICK_HZ))
        self._add(np.zeros(k), np.zeros(k), "hold")

    def move(self, speed: float, sign: int, distance: float, label: str, a_max: float) -> None:
        """Cycloidal ramps (jerk zero at both ends) to ``speed``, a cruise, back to rest:
        ``distance`` in all; each ramp covers speed·t_r/2 and peaks at 2·speed/t_r."""
        t_r = max(0.35, 2.0 * speed / a_max)
        speed = min(speed, distance / t_r)  # a short move is all ramp, at a lower top speed
        t_c = max(distance / speed - t_r, 0.0)
        kr = int(round(t_r * TICK_HZ))
        kc = int(round(t_c * TICK_HZ))
        tau = np.arange(kr) / kr
        up = speed * (tau - np.sin(2 * np.pi * tau) / (2 * np.pi))
        aup = speed / t_r * (1.0 - np.cos(2 * np.pi * tau))
        v = np.concatenate([up, np.full(kc, speed), speed - up])
        a = np.concatenate([aup, np.zeros(kc), -aup])
        self._add(sign * v, sign * a, label)

    def transfer(self, target: float) -> None:
        d = target - self.phi
        if abs(d) > 0.02:
            self.move(1.0, 1 if d > 0 else -1, abs(d), "transfer", 5.0)
            self.dwell(0.3)

    def burst(self, sign: int, seconds: float, rng: np.random.Generator) -> None:
        """One-directional multisine velocity: large accelerations, no zero crossing."""
        k = int(round(seconds * TICK_HZ))
        t = np.arange(k) * DT
        tw = 0.4
        w = np.ones(k)
        dw = np.zeros(k)
        m = t < tw
        w[m] = 0.5 * (1 - np.cos(np.pi * t[m] / tw))
        dw[m] = 0.5 * np.pi / tw * np.sin(np.pi * t[m] / tw)
        m2 = t > seconds - tw
        w[m2] = 0.5 * (1 - np.cos(np.pi * (seconds - t[m2]) / tw))
        dw[m2] = -0.5 * np.pi / tw * np.sin(np.pi * (seconds - t[m2]) / tw)
        p1, p2 = rng.uniform(0, 2 * np.pi, 2)
        f1, f2 = 1.3, 2.9
        s = 0.8 + 0.42 * np.sin(2 * np.pi * f1 * t + p1) + 0.28 * np.sin(2 * np.pi * f2 * t + p2)
        ds = 0.42 * 2 * np.pi * f1 * np.cos(2 * np.pi * f1 * t + p1) + 0.28 * 2 * np.pi * f2 * (
            np.cos(2 * np.pi * f2 * t + p2)
        )
        self._add(sign * w * s, sign * (dw * s + w * ds), "excite")

    def pair(self, speed: float) -> None:
        """One cruise each way at ``speed``, starting toward the side with more room."""
        if speed < 0.03:
            dist = speed * 1.7
        else:
            dist = min(speed * 2.2, 1.5)
        a_max = 6.0 if speed > 0.8 else 4.0
        room_up, room_dn = PHI_HI - self.phi, self.phi - PHI_LO
        if max(room_up, room_dn) < dist + 0.05:
            self.transfer(0.5 * (PHI_LO + PHI_HI))
            room_up, room_dn = PHI_HI - self.phi, self.phi - PHI_LO
        first = 1 if room_up >= room_dn else -1
        for sign in (first, -first):
            self.move(speed, sign, dist, f"cruise_{'p' if sign > 0 else 'n'}{speed:.4g}", a_max)
            self.dwell(0.3)

    def reversals(self, rng: np.random.Generator) -> None:
        """Small back-and-forth moves (0.5-1.5 deg) through rest: friction memory shows here."""
        sign = 1
        for _ in range(5):
            amp = np.deg2rad(rng.uniform(0.6, 1.5))
            speed = float(rng.choice([0.02, 0.03, 0.05]))
            self.move(speed, sign, amp, "reversal", 1.0)
            self.dwell(0.25)
            sign = -sign

    def plan(self) -> _Plan:
        return _Plan(np.concatenate(self.v), np.concatenate(self.a), self.labels, self.phi0)


def design() -> _Plan:
    """The one experiment design used for every dataset (fixed; nothing depends on the seed)."""
    rng = np.random.default_rng(20261215)
    p = _Planner(phi0=0.9)
    p.dwell(0.5)
    stations = [-0.3, 1.6, 0.4, 2.3, 1.0, -0.1, 1.9, 0.7, 2.1, 0.1, 1.3, 2.4]
    orders = ([0, 9, 3, 6, 1, 11, 5, 2, 8, 4, 10, 7], [7, 2, 10, 4, 0, 8, 11, 3, 6, 1, 9, 5])
    k = 0
    for order in orders:
        for j, idx in enumerate(order):
            speed = float(SPEEDS[idx])
            if speed < 0.05:
                p.transfer(stations[k % len(stations)])
                k += 1
            p.pair(speed)
            if j % 4 == 1:  # an excitation block
                p.transfer(PHI_LO + 0.25)
                p.burst(1, 2.3, rng)
                p.dwell(0.35)
                p.burst(-1, 2.3, rng)
                p.dwell(0.35)
            if j % 6 == 3:  # a block of small reversals
                p.transfer(stations[k % len(stations)])
                k += 1
                p.reversals(rng)
    return p.plan()


# --------------------------------------------------------------------------- the joint


def _rng(*key: object) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(repr(key).encode()))


def joint_parameters(hidden: str | None, seed: int) -> dict[str, float]:
    """The physical joint, drawn per (effect, seed); SI at the link unless named _A (amps)."""
    r = _rng("joint", hidden, seed)
    p: dict[str, float] = {
        "J_link": r.uniform(0.10, 0.16),
        "M_grav": r.uniform(5.5, 8.0),  # m·g·l [N·m]
        "Fc": r.uniform(0.35, 0.7) * K_LINK,  # [N·m]
        "Fv": r.uniform(0.3, 0.7),  # [N·m·s/rad]
        "offset_A": float(r.choice([-1, 1]) * r.uniform(0.015, 0.06)),
        "noise_ou_A": r.uniform(0.006, 0.013),
        "noise_tau_s": r.uniform(0.008, 0.03),
        "noise_white_A": r.uniform(0.003, 0.006),
        "enc_zero": r.uniform(-np.pi, np.pi),
        "theta_zero": r.uniform(0, 2 * np.pi),
        "R_wind": 1.4,  # [Ohm]
        "V_lim": 43.0,  # drive's voltage limit on a 48 V bus [V]
        "T_amb": r.uniform(21.0, 25.0),
    }
    p["J"] = p["J_link"] + GEAR**2 * J_ROTOR
    e = _rng("effect", hidden, seed)
    if hidden == "stribeck":
        p["Fs_ratio"] = e.uniform(1.3, 1.8)
        p["vs"] = e.uniform(0.015, 0.08)
        p["alpha"] = e.uniform(1.0, 2.0)
    elif hidden == "load_friction":
        p["mu"] = e.uniform(0.06, 0.12)
    elif hidden == "cogging":
        p["cog1_A"] = e.uniform(0.04, 0.07)  # motor-torque ripple, in amps of motor current
        p["cog2_A"] = e.uniform(0.015, 0.035)
        p["cog1_ph"] = e.uniform(0, 2 * np.pi)
        p["cog2_ph"] = e.uniform(0, 2 * np.pi)
    elif hidden == "temperature":
        p["kc_per_K"] = e.uniform(0.010, 0.018)  # Coulomb falls linearly
        p["kv_per_K"] = e.uniform(0.02, 0.03)  # grease viscosity falls exponentially
    elif hidden == "backemf":
        # a 12 V bench supply: the drive saturates when lifting at the top speeds
        need = (0.9 * p["M_grav"] + p["Fc"] + p["Fv"] * 1.4) / K_LINK
        p["V_lim"] = KT * GEAR * 1.4 + p["R_wind"] * need * e.uniform(0.9, 1.0)
    elif hidden == "viscous_nonlinear":
        p["vnl_cubic"] = float(e.integers(0, 2))  # 1: c·v³, 0: c·|v|·v
        extra = e.uniform(0.12, 0.2) * K_LINK  # added torque at 1.75 rad/s
        p["vnl_c"] = extra / (1.75**3 if p["vnl_cubic"] else 1.75**2)
    elif hidden == "against_gravity":
        # lifting loads the gear teeth more than lowering: extra friction only then
        p["lift_c"] = e.uniform(0.08, 0.15) * K_LINK  # [N·m]
        p["lift_b"] = e.uniform(0.04, 0.1) * K_LINK  # [N·m·s/rad]
    elif hidden == "viscous_sublinear":
        # a lubricant film in the gear: shear ∝ speed / film thickness, the film thickening
        # with speed, so the film's drag grows as speed^n with n below 1
        p["film_n"] = e.uniform(0.4, 0.7)
        p["film_c"] = e.uniform(0.1, 0.16) * K_LINK  # its drag at 1 rad/s [N·m]
    elif hidden == "gear_ripple":
        # the flexspline is flexed twice per wave-generator (motor) turn: the torque it
        # transmits is modulated at twice the motor angle
        p["hd_ripple"] = e.uniform(0.03, 0.06)  # of the transmitted torque
        p["hd_ph"] = e.uniform(0, 2 * np.pi)
    elif hidden == "presliding":
        p["x_ps"] = e.uniform(0.0012, 0.004)  # Dahl: Fc/sigma0 [rad]
    return p


def truth_of(hidden: str | None, p: dict[str, float]) -> dict[str, float | str]:
    """The hidden effect's true parameters in amps of measured current where that applies."""
    if hidden is None:
        return {}
    t: dict[str, float | str] = {}
    if hidden == "offset":
        t["offset_A"] = p["offset_A"]
    elif hidden == "gravity":
        t["gravity_amplitude_A"] = p["M_grav"] / K_LINK
    elif hidden == "coulomb":
        t["coulomb_A"] = p["Fc"] / K_LINK
    elif hidden == "viscous":
        t["viscous_A_per_rad_s"] = p["Fv"] / K_LINK
    elif hidden == "inertia":
        t["inertia_A_per_rad_s2"] = p["J"] / K_LINK
    elif hidden == "stribeck":
        t.update(
            static_A=p["Fs_ratio"] * p["Fc"] / K_LINK,
            coulomb_A=p["Fc"] / K_LINK,
            vs_rad_s=p["vs"],
            alpha=p["alpha"],
        )
    elif hidden == "load_friction":
        t["mu"] = p["mu"]
        t["law"] = "mu*|M*sin(phi) + J_link*qdd|*sign(qd)"
    elif hidden == "cogging":
        t.update(
            motor_harmonic_1_A=p["cog1_A"],
            motor_harmonic_2_A=p["cog2_A"],
            gear_ratio=float(GEAR),
            cycles_per_output_rev_1=float(GEAR),
            cycles_per_output_rev_2=float(2 * GEAR),
        )
    elif hidden == "temperature":
        t.update(coulomb_per_K=p["kc_per_K"], viscous_per_K=p["kv_per_K"])
    elif hidden == "backemf":
        t.update(
            V_lim=p["V_lim"],
            R_ohm=p["R_wind"],
            Kb_N_over_R_A_per_rad_s=KT * GEAR / p["R_wind"],
            V_over_R_A=p["V_lim"] / p["R_wind"],
        )
    elif hidden == "viscous_nonlinear":
        t.update(
            form="v^3" if p["vnl_cubic"] else "|v|*v",
            coefficient_A=p["vnl_c"] / K_LINK,
        )
    elif hidden == "against_gravity":
        t.update(
            when="v * tau_gravity > 0 (lifting)",
            coulomb_A=p["lift_c"] / K_LINK,
            viscous_A_per_rad_s=p["lift_b"] / K_LINK,
        )
    elif hidden == "gear_ripple":
        t.update(
            form="tau_transmitted * r * sin(2 * theta_motor + ph)",
            fraction=p["hd_ripple"],
            cycles_per_rev=2 * GEAR,
        )
    elif hidden == "viscous_sublinear":
        t.update(form="c*|v|^n*sign(v)", n=p["film_n"], coefficient_A=p["film_c"] / K_LINK)
    elif hidden == "presliding":
        t.update(
            model="Dahl dF/dx = sigma0*(1 - F/Fc*sign(dx))",
            presliding_distance_rad=3 * p["x_ps"],
            presliding_distance_deg=float(np.rad2deg(3 * p["x_ps"])),
            coulomb_A=p["Fc"] / K_LINK,
        )
    return t


def _sign_held(v: np.ndarray) -> np.ndarray:
    """sign(v), and at rest the sign of the last motion (0 before any)."""
    s = np.sign(v)
    idx = np.where(s != 0, np.arange(len(s)), 0)
    np.maximum.accumulate(idx, out=idx)
    held = s[idx]
    held[(idx == 0) & (s[0] == 0)] = 0.0
    return held


def dahl_along(x: np.ndarray, fc: float, x_ps: float) -> np.ndarray:
    """Dahl friction integrated along the path x: on each monotone run
    F = s·Fc + (F_start − s·Fc)·exp(−|x − x_start| / x_ps). Starts at 0; held at rest."""
    dx = np.diff(x, prepend=x[0])
    s = np.sign(dx)
    out = np.zeros(len(x))
    moving = np.flatnonzero(s != 0)
    if len(moving) == 0:
        return out
    # runs of equal nonzero sign (rest samples in between belong to the previous run)
    change = np.flatnonzero(np.diff(s[moving]) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(moving)]])
    f = 0.0
    for a, b in zip(starts, ends, strict=True):
        i0 = moving[a]
        i1 = moving[b] if b < len(moving) else len(x)
        sg = s[i0]
        travelled = np.cumsum(np.abs(dx[i0:i1]))
        seg = sg * fc + (f - sg * fc) * np.exp(-travelled / x_ps)
        out[i0:i1] = seg
        f = float(seg[-1])
    return out


def law(
    p: dict[str, float],
    hidden: str | None,
    phi: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    temp_grease: np.ndarray,
    dahl: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The joint's true law: current [A, joint convention] and friction torque [N·m].

    At rest (v == 0) the joint sticks: the controller holds the current it had, so the friction
    stays at its value for the last direction of motion."""
    s = _sign_held(v)
    tau_g = p["M_grav"] * np.sin(phi)
    fc = np.full(len(v), p["Fc"])
    fv = np.full(len(v), p["Fv"])
    if hidden == "temperature":
        dt = temp_grease - p["T_amb"]
        fc = fc * (1.0 - p["kc_per_K"] * dt)
        fv = fv * np.exp(-p["kv_per_K"] * dt)
    if hidden == "presliding":
        assert dahl is not None
        f = dahl.copy()
    elif hidden == "stribeck":
        f = (fc + (p["Fs_ratio"] - 1.0) * fc * np.exp(-((np.abs(v) / p["vs"]) ** p["alpha"]))) * s
    else:
        f = fc * s
    f = f + fv * v
    if hidden == "load_friction":
        f = f + p["mu"] * np.abs(tau_g + p["J_link"] * a) * s
    if hidden == "viscous_nonlinear":
        f = f + p["vnl_c"] * (v**3 if p["vnl_cubic"] else np.abs(v) * v)
    if hidden == "against_gravity":
        lifting = v * tau_g > 0
        f = f + lifting * (p["lift_c"] * s + p["lift_b"] * v)
    if hidden == "viscous_sublinear":
        f = f + p["film_c"] * np.abs(v) ** p["film_n"] * s
    tau = p["J"] * a + tau_g + f
    if hidden == "cogging":
        theta = -GEAR * phi + p["theta_zero"]  # motor angle: own zero, reversed by the gear
        ripple_motor = KT * (
            p["cog1_A"] * np.sin(theta + p["cog1_ph"])
            + p["cog2_A"] * np.sin(2 * theta + p["cog2_ph"])
        )
        tau = tau - GEAR * ripple_motor  # motor-side torque maps to the link with the sign flip
    if hidden == "gear_ripple":
        theta = -GEAR * phi + p["theta_zero"]
        transmitted = tau_g + p["J_link"] * a
        tau = tau + transmitted * p["hd_ripple"] * np.sin(2 * theta + p["hd_ph"])
    return tau / K_LINK, f


# --------------------------------------------------------------------------- drive and sensors


def encoder_counts(phi: np.ndarray, p: dict[str, float]) -> np.ndarray:
    """18-bit output encoder with its own zero, unwrapped by the drive (multi-turn count)."""
    return np.floor((phi - p["enc_zero"]) / ENC_STEP).astype(np.int64)


def mt_velocity(counts: np.ndarray, report_ticks: np.ndarray) -> np.ndarray:
    """The drive's M/T velocity: counts between two edge-timed encoder transitions, at least
    2 ms and 4 counts apart (up to 250 ms), over the ticks between them; once no count has come
    for 1.5× the window's mean count interval, at most one count over the time since the last
    one; zero after 3× that interval or 250 ms without a count. Right in sign at 0.002 rad/s;
    lag 1 ms at speed."""
    w_min, c_min, w_max = int(0.002 * TICK_HZ), 4, int(0.25 * TICK_HZ)
    edges = np.flatnonzero(np.diff(counts) != 0) + 1
    if len(edges) < 2:
        return np.zeros(len(report_ticks))
    ce = counts[edges]
    travelled = np.concatenate([[0], np.cumsum(np.abs(np.diff(ce)))])
    j = np.searchsorted(edges, report_ticks, side="right") - 1
    ok = j >= 1
    j = np.clip(j, 0, None)
    e1 = edges[j]
    ja = np.searchsorted(edges, e1 - w_min, side="right") - 1
    jb = np.searchsorted(travelled, travelled[j] - c_min, side="right") - 1
    j0 = np.minimum(ja, jb)
    jmax = np.searchsorted(edges, e1 - w_max, side="left")
    j0 = np.maximum(j0, jmax)
    j0 = np.clip(j0, 0, None)
    ok &= j0 < j
    span = (e1 - edges[j0]).astype(float) * DT
    span[~ok] = 1.0
    v = np.where(ok, (ce[j] - ce[j0]) * ENC_STEP / span, 0.0)
    n_edges = np.maximum(j - j0, 1)
    mean_gap = span / n_edges
    since = (report_ticks - e1).astype(float) * DT
    slow = since > 1.5 * mean_gap
    v = np.where(slow, np.sign(v) * np.minimum(np.abs(v), ENC_STEP / np.maximum(since, DT)), v)
    v[(since > w_max * DT) | (since > 3.0 * mean_gap)] = 0.0
    v[~ok] = 0.0
    return v


def coloured_noise(n: int, rate: float, p: dict[str, float], r: np.random.Generator) -> np.ndarray:
    """Current-sensor noise: an Ornstein-Uhlenbeck part (exactly discretised at this rate) plus
    a white ADC part. The same continuous process at every rate."""
    rho = np.exp(-1.0 / (rate * p["noise_tau_s"]))
    e = r.standard_normal(n) * p["noise_ou_A"] * np.sqrt(1 - rho**2)
    e[0] = r.standard_normal() * p["noise_ou_A"]  # start in the stationary distribution
    ou = lfilter([1.0], [1.0, -rho], e)
    return ou + r.standard_normal(n) * p["noise_white_A"]


def thermal(
    t: np.ndarray, i_phys: np.ndarray, friction_power: np.ndarray, p: dict[str, float]
) -> np.ndarray:
    """Two nodes: the winding heats by I²R, the gear's grease by the winding and by friction,
    and loses to ambient. Returns the grease temperature on ``t``."""
    c_w, c_g, r_wg, r_ga = 25.0, 55.0, 1.5, 6.0  # J/K, J/K, K/W, K/W
    step = 0.1
    edges = np.arange(t[0], t[-1] + step, step)
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(edges) - 1)
    cnt = np.bincount(k, minlength=len(edges)).astype(float)
    cnt[cnt == 0] = 1.0
    p_cu = np.bincount(k, weights=i_phys**2, minlength=len(edges)) / cnt * p["R_wind"]
    p_fr = np.bincount(k, weights=friction_power, minlength=len(edges)) / cnt
    tw = tg = p["T_amb"]
    out = np.empty(len(edges))
    for m in range(len(edges)):
        q_wg = (tw - tg) / r_wg
        tw += step * (p_cu[m] - q_wg) / c_w
        tg += step * (q_wg + p_fr[m] - (tg - p["T_amb"]) / r_ga) / c_g
        out[m] = tg
    return np.interp(t, edges + step, out)


def temp_sensor(t: np.ndarray, tg: np.ndarray, r: np.random.Generator) -> np.ndarray:
    """An NTC on the gear housing: 2 s first-order lag, 0.03 °C noise, 0.1 °C resolution."""
    dt = t[1] - t[0]
    a = dt / (2.0 + dt)
    lagged = lfilter([a], [1.0, -(1 - a)], tg - tg[0]) + tg[0]
    return np.round((lagged + r.standard_normal(len(t)) * 0.03) / TEMP_LSB) * TEMP_LSB


def _saturated_stretches(
    plan: _Plan, p: dict[str, float], i_need: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where the drive's voltage cannot push the planned current, simulate forward: the velocity
    loop asks i_cmd = feedforward (at the measured position) + Kv·(v_plan − v); the bridge
    gives at most |R·i + Kb·N·v| ≤ V. The joint falls behind in speed and, once the loop is
    calm again, carries on along the plan from where it is (velocity mode: lost distance stays
    lost).
    Returns actual v, a, i, i_cmd and phi on the tick grid."""
    v, a = plan.v.copy(), plan.a.copy()
    n = len(v)
    phi_act = plan.phi0 + np.cumsum(v) * DT
    i_act = i_need.copy()
    i_cmd = i_need.copy()
    kbn, res, vl = KT * GEAR, p["R_wind"], p["V_lim"]
    sat = (i_need > (vl - kbn * v) / res) | (i_need < (-vl - kbn * v) / res)
    j, big = p["J"], K_LINK
    kv, imax = 2 * 60.0 * j / big, 8.0
    fc, fv, mg = p["Fc"], p["Fv"], p["M_grav"]
    k = 1
    while True:
        nxt = np.flatnonzero(sat[k:])
        if len(nxt) == 0:
            break
        k = k + int(nxt[0])
        x, xd = float(phi_act[k - 1]), float(v[k - 1])
        calm = 0
        while k < n:
            vp, ap = plan.v[k], plan.a[k]  # feedforward on the measured position
            i_ff = (j * ap + mg * np.sin(x) + fc * np.sign(vp) + fv * vp) / big
            ic = min(max(i_ff + kv * (vp - xd), -imax), imax)
            ia = min(max(ic, (-vl - kbn * xd) / res), (vl - kbn * xd) / res)
            drive = big * ia - mg * np.sin(x)
            if xd != 0.0:
                acc = (drive - fc * np.sign(xd) - fv * xd) / j
                nv = xd + acc * DT
                if nv * xd < 0:  # passes through zero: stick there
                    nv, acc = 0.0, -xd / DT
            elif abs(drive) > fc:
                acc = (drive - fc * np.sign(drive)) / j
                nv = acc * DT
            else:
                acc, nv = 0.0, 0.0
            x += 0.5 * (xd + nv) * DT
            xd = nv
            phi_act[k], v[k], a[k], i_act[k], i_cmd[k] = x, xd, acc, ia, ic
            calm = calm + 1 if (ia == ic and abs(plan.v[k] - xd) < 1e-4) else 0
            k += 1
            if calm >= 40:
                break
        if k < n:  # back on the plan's velocity, from where the joint is
            phi_act[k:] = x + np.cumsum(v[k:]) * DT
    return v, a, i_act, i_cmd, phi_act


# --------------------------------------------------------------------------- the dataset


_DESIGN: _Plan | None = None


def _design() -> _Plan:
    global _DESIGN
    if _DESIGN is None:
        _DESIGN = design()
    return _DESIGN


def _oracle_accel(t: np.ndarray, q: np.ndarray, rate: float) -> np.ndarray:
    """Acceleration from the reported position: second difference, zero-phase 6th-order
    Butterworth at 10 Hz (rate/14 below 140 Hz). From q, not qd: no estimator lag."""
    sos = butter(6, min(10.0, rate / 14.0), fs=rate, output="sos")
    h = float(np.median(np.diff(t)))
    d2 = np.zeros(len(q))
    d2[1:-1] = (q[2:] - 2.0 * q[1:-1] + q[:-2]) / h**2
    return sosfiltfilt(sos, d2)


def generate(effect: str | None, rate_hz: float, seed: int) -> Generated:
    """Generate one dataset in memory (deterministic per effect, rate and seed)."""
    if effect is not None and effect not in EFFECTS:
        raise ValueError(f"unknown effect {effect!r}; one of {', '.join(EFFECTS)}")
    rate = int(rate_hz)
    if rate not in RATES_HZ:
        raise ValueError(f"rate {rate_hz} Hz: one of {RATES_HZ}")
    p = joint_parameters(effect, seed)
    plan = _design()
    n = len(plan.v)
    phi = plan.phi0 + np.cumsum(plan.v) * DT
    v, a = plan.v, plan.a
    stride_phys = TICK_HZ // PHYS_HZ
    ticks_phys = np.arange(0, n, stride_phys)
    t_phys = ticks_phys * DT
    sim: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    if effect == "backemf":
        i_tick, _ = law(p, effect, phi, v, a, np.full(n, p["T_amb"]), None)
        v, a, i_act, i_cmd_t, phi = _saturated_stretches(plan, p, i_tick)
        in_sim = (v != plan.v) | (i_act != i_cmd_t)
        sim = (in_sim[ticks_phys], i_act[ticks_phys], i_cmd_t[ticks_phys])
    ph, vv, aa = phi[ticks_phys], v[ticks_phys], a[ticks_phys]
    dahl = dahl_along(phi, p["Fc"], p["x_ps"])[ticks_phys] if effect == "presliding" else None
    tg = np.full(len(t_phys), p["T_amb"])
    for _ in range(2 if effect == "temperature" else 1):
        i_phys, fric = law(p, effect, ph, vv, aa, tg, dahl)
        tg = thermal(t_phys, i_phys, np.abs(fric * vv), p)
    i_phys, fric = law(p, effect, ph, vv, aa, tg, dahl)
    i_cmd_phys = i_phys.copy()  # below saturation the current loop delivers its command
    if sim is not None:  # where the drive saturated, the forward simulation's currents
        i_phys = np.where(sim[0], sim[1], i_phys)
        i_cmd_phys = np.where(sim[0], sim[2], i_cmd_phys)

    # report
    stride = PHYS_HZ // rate
    sel = np.arange(0, len(t_phys), stride)
    rep_ticks = ticks_phys[sel]
    t = t_phys[sel]
    r = _rng("noise", effect, rate, seed)
    counts = encoder_counts(phi, p)
    q = counts[rep_ticks] * ENC_STEP
    qd = mt_velocity(counts, rep_ticks)
    clean = i_phys[sel] + p["offset_A"]
    i_meas = np.round((clean + coloured_noise(len(t), rate, p, r)) / CURRENT_LSB) * CURRENT_LSB
    i_cmd = np.round(i_cmd_phys[sel] / CURRENT_LSB) * CURRENT_LSB
    temp = temp_sensor(t, tg[sel], r)
    starts = np.array([s for s, _ in plan.labels])
    names = [lab for _, lab in plan.labels]
    phase = [names[k] for k in np.searchsorted(starts, rep_ticks, side="right") - 1]
    noise = i_meas - clean
    true_noise = float(np.sqrt(np.mean(noise**2)))

    # oracle: the true law on the reported columns only
    phi_r = q + p["enc_zero"]
    a_r = _oracle_accel(t, q, rate)
    dahl_r = dahl_along(phi_r, p["Fc"], p["x_ps"]) if effect == "presliding" else None
    if effect == "backemf":
        i_o, _ = law(p, None, phi_r, qd, a_r, temp, None)
    else:
        i_o, _ = law(p, effect, phi_r, qd, a_r, temp, dahl_r)
    i_o = i_o + p["offset_A"]
    m = np.abs(qd) >= ORACLE_MIN_SPEED
    oracle = float(np.sqrt(np.mean((i_meas[m] - i_o[m]) ** 2)) / np.sqrt(np.mean(noise[m] ** 2)))

    return Generated(
        hidden=effect,
        rate_hz=rate,
        seed=seed,
        columns={"t": t, "q": q, "qd": qd, "i": i_meas, "i_cmd": i_cmd, "temp": temp},
        phase=np.array(phase),
        clean=clean,
        phi=ph[sel],
        v=vv[sel],
        a=aa[sel],
        params=p,
        truth=truth_of(effect, p),
        true_noise_rms_A=true_noise,
        oracle_ratio=oracle,
    )


def write_csv(g: Generated, path: Path) -> None:
    """The tool's sample CSV: t, joint, q, qd, i, i_cmd, temp, phase (joint number 3). The rows
    are formatted in one pass and written at once (what ``csv.writer`` writes row by row: its
    own quoting for the phase names, ``\\r\\n`` line ends; a test compares the bytes)."""
    c = g.columns

    def field(text: str) -> str:  # a name as csv.writer quotes it (if it must)
        buf = io.StringIO()
        csv.writer(buf, lineterminator="").writerow([text])
        return buf.getvalue()

    names = {str(p): field(str(p)) for p in np.unique(g.phase)}
    head = io.StringIO()
    csv.writer(head).writerow(["t", "joint", "q", "qd", "i", "i_cmd", "temp", "phase"])
    row = "{:.6f},3,{:.9f},{:.7g},{:.3f},{:.3f},{:.1f},{}\r\n".format
    cols = [np.asarray(c[k]).tolist() for k in ("t", "q", "qd", "i", "i_cmd", "temp")]
    phase = [names[str(p)] for p in g.phase]
    with open(path, "w", newline="") as f:
        f.write(head.getvalue())
        f.write("".join(map(row, *cols, phase)))


def write_csv_rows(g: Generated, path: Path) -> None:
    """``write_csv`` row by row through ``csv.writer``: the reference its bytes are checked
    against."""
    c = g.columns
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "joint", "q", "qd", "i", "i_cmd", "temp", "phase"])
        for k in range(len(c["t"])):
            w.writerow(
                [
                    f"{c['t'][k]:.6f}",
                    3,
                    f"{c['q'][k]:.9f}",
                    f"{c['qd'][k]:.7g}",
                    f"{c['i'][k]:.3f}",
                    f"{c['i_cmd'][k]:.3f}",
                    f"{c['temp'][k]:.1f}",
                    g.phase[k],
                ]
            )


def make_dataset(effect: str | None, rate_hz: float, seed: int, out_dir: Path) -> Dataset:
    """Generate one dataset (deterministic per effect, rate and seed) and write its CSV."""
    g = generate(effect, rate_hz, seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{effect or 'none'}_{g.rate_hz}hz_s{seed}.csv"
    write_csv(g, path)
    t = g.columns["t"]
    return Dataset(
        csv_path=path,
        hidden=effect,
        rate_hz=float(g.rate_hz),
        seed=seed,
        true_noise_rms_A=g.true_noise_rms_A,
        oracle_ratio=g.oracle_ratio,
        truth=g.truth,
        rows=len(t),
        session_s=float(t[-1] - t[0]),
        joint_params={k: float(v) for k, v in g.params.items()},
    )
