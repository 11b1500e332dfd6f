"""Identification on a whole arm: one joint runs a procedure while the others are held.

Why joint by joint: each single-link procedure (oscillate, speed-sweep, excite, …) then sees
one moving joint whose gravity, friction and inertia are what its analysis expects, and the
held joints keep the rest of the arm, and so the moving joint's gravity load, fixed. The
moving joint's rows are the data of the arm's gravity fit (``firmware_py.identification.
arm_gravity``); the held joints, at rest, carry static friction of any value up to breakaway,
so they are recorded but not fitted.

``ArmExperimentSource`` is a command source for the daemon's loop: first every joint moves on
a minimum-jerk path to the held pose (phase ``arm-approach``), then the moving joint runs its
procedure (an ``ExperimentSource``) while each other joint is held there by a position and
velocity PI (phase ``hold``). Every joint gets the arm model's gravity current g(q)/(Kt·N) fed
forward (the controller's URDF and payload; a wrong one is what the PI and the fit correct).
It stops itself (current to zero) on an e-stop, a drive fault, lost feedback, the moving joint
leaving its range or a held joint moving more than ``hold_tol`` from its pose.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from firmware_py.control import RobotConfig
from firmware_py.control.feedback import JointFeedback
from firmware_py.data import Samples, write_csv
from firmware_py.identification.pi import Cascade, Gains
from firmware_py.identification.procedures import Options
from firmware_py.identification.source import ExperimentSource, Range
from firmware_py.model.arm import ArmDynamics
from firmware_py.protocol import DriveState

APPROACH_SPEED = 0.3  # rad/s: the slowest joint's mean speed on the way to the held pose
APPROACH_MIN_S = 2.0
SETTLE_S = 0.5
HOLD_TOL = math.radians(1.0)
REFERENCE_INERTIA_A = 0.08  # A·s²/rad: the joint the default gains are tuned for (pi.Gains)


def min_jerk(s: float) -> tuple[float, float]:
    """Position and speed shape (per unit distance, per unit time) of a minimum-jerk move."""
    s = min(max(s, 0.0), 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4


def joint_gains(inertia_A: float, current_limit: float, rate_hz: float) -> Gains:
    """The default cascade scaled to a joint's inertia (A·s²/rad: (M_kk + N²Jm)/(Kt·N)), so each
    joint of the arm gets the same loop bandwidths; the integrator may hold half the limit
    (a gravity model that is wrong by that much is what it corrects)."""
    g = Gains.for_rate(rate_hz)
    k = max(inertia_A, 1e-4) / REFERENCE_INERTIA_A
    return Gains(
        kp_vel=g.kp_vel * k,
        ki_vel=g.ki_vel * k,
        kp_pos=g.kp_pos,
        ki_pos=g.ki_pos,
        i_int_max=0.5 * current_limit,
        v_int_max=g.v_int_max,
    )


class ArmExperimentSource:
    """Joint ``nodes[moving]`` runs ``experiment`` (its node must match), the others are held
    at ``hold_q`` (rad, chain order). ``ktn`` is Kt·N [N·m/A], ``rotor`` N²·Jm [kg·m²] and
    ``current_limits`` [A] per joint; ``dynamics`` is the controller's arm model."""

    def __init__(
        self,
        nodes: Sequence[int],
        moving: int,
        experiment: ExperimentSource,
        hold_q: Sequence[float],
        dynamics: ArmDynamics,
        ktn: Sequence[float],
        rotor: Sequence[float],
        current_limits: Sequence[float],
        *,
        rate_hz: float = 1000.0,
        hold_tol: float = HOLD_TOL,
        name: str = "experiment",
    ) -> None:
        self.nodes = tuple(nodes)
        n = len(self.nodes)
        self.k = int(moving)
        if experiment.node != self.nodes[self.k]:
            raise ValueError(
                f"the experiment runs joint {experiment.node}, not {self.nodes[moving]}"
            )
        self.hold = np.asarray(hold_q, float)
        if self.hold.shape != (n,) or dynamics.n != n:
            raise ValueError(f"hold pose and arm model need {n} joints")
        self.exp = experiment
        self.exp.feedforward = self._moving_ff
        self.dyn = dynamics
        self.ktn = np.asarray(ktn, float)
        self.rotor = np.asarray(rotor, float)
        self.limits = np.asarray(current_limits, float)
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.hold_tol = float(hold_tol)
        self.name = name
        inertia = (dynamics.mass_diagonal(self.hold) + self.rotor) / self.ktn
        self.cascades = [
            Cascade(joint_gains(float(inertia[j]), float(self.limits[j]), self.rate_hz))
            for j in range(n)
        ]
        experiment.cascade = Cascade(
            joint_gains(float(inertia[self.k]), float(self.limits[self.k]), self.rate_hz)
        )
        experiment.current_limit = min(experiment.current_limit, float(self.limits[self.k]))
        self.aborted_why: str | None = None
        self._t0: float | None = None
        self._q0 = np.zeros(n)
        self._approach_s = APPROACH_MIN_S
        self._ig = np.zeros(n)
        self._done = False
        self.max_hold_error = np.zeros(n)  # the most each held joint left its pose [rad]
        self._rows: dict[str, list[list[float]]] = {
            c: [[] for _ in range(n)] for c in ("t", "q", "qd", "i", "i_cmd", "temp")
        }
        self._phases: list[list[str]] = [[] for _ in range(n)]

    # --- progress ---------------------------------------------------------------------------
    def planned_seconds(self, q_start: float | Sequence[float] = 0.0) -> float:
        q0 = np.broadcast_to(np.asarray(q_start, float), self.hold.shape)
        return (
            self._approach_time(q0) + SETTLE_S + self.exp.planned_seconds(float(self.hold[self.k]))
        )

    def _approach_time(self, q0: np.ndarray) -> float:
        return max(APPROACH_MIN_S, float(np.abs(self.hold - q0).max()) / APPROACH_SPEED)

    @property
    def elapsed(self) -> float:
        return self.exp.elapsed + (self._approach_s + SETTLE_S if self.exp.elapsed else 0.0)

    @property
    def aborted(self) -> str | None:
        return self.aborted_why or self.exp.aborted

    @property
    def pushes_stopped_by_limit(self) -> dict[str, bool]:
        return self.exp.pushes_stopped_by_limit

    def abort(self, why: str) -> None:
        if not self._done:
            self.aborted_why = why
            self._done = True
        self.exp.abort(why)

    # --- CommandSource ----------------------------------------------------------------------
    def finished(self, t: float) -> bool:
        return self._done or self.exp.finished(t)

    def _moving_ff(self, q: float, qd: float) -> float:
        return float(self._ig[self.k])

    def _zeros(self) -> dict[int, float]:
        return dict.fromkeys(self.nodes, 0.0)

    def commands(self, t: float, fb: Mapping[int, JointFeedback]) -> dict[int, float]:
        if self.finished(t):
            return self._zeros()
        js = [fb.get(n) for n in self.nodes]
        if any(j is None or not j.seen for j in js):
            if self._t0 is not None:
                self.abort("feedback lost from a joint of the arm")
            return self._zeros()
        for n, j in zip(self.nodes, js, strict=True):
            if j.drive_state in (DriveState.ESTOP, DriveState.FAULT, DriveState.TIMEOUT):  # type: ignore[union-attr]
                self.abort(f"drive {n} reports {j.drive_state.name} ({j.fault.name})")  # type: ignore[union-attr]
                return self._zeros()
        q = np.array([j.q for j in js])  # type: ignore[union-attr]
        qd = np.array([j.qd for j in js])  # type: ignore[union-attr]
        if self._t0 is None:
            self._t0, self._q0 = t, q.copy()
            self._approach_s = self._approach_time(q)
        self._ig = self.dyn.gravity(q) / self.ktn
        tau = t - self._t0
        out = np.zeros(len(self.nodes))
        if tau < self._approach_s + SETTLE_S:
            s, v = min_jerk(tau / self._approach_s)
            ref = self._q0 + (self.hold - self._q0) * s
            vref = (self.hold - self._q0) * v / self._approach_s
            for j in range(len(self.nodes)):
                out[j] = self.cascades[j].step(ref[j], vref[j], q[j], qd[j], self.dt, self._ig[j])
            phase = "arm-approach"
            phases = [phase] * len(self.nodes)
        else:
            err = np.abs(q - self.hold)
            err[self.k] = 0.0
            self.max_hold_error = np.maximum(self.max_hold_error, err)
            if err.max() > self.hold_tol:
                j = int(np.argmax(err))
                self.abort(
                    f"held joint {self.nodes[j]} moved {math.degrees(err[j]):.2f}° from its pose "
                    f"(more than {math.degrees(self.hold_tol):.2f}°)"
                )
                return self._zeros()
            for j in range(len(self.nodes)):
                if j != self.k:
                    out[j] = self.cascades[j].step(
                        self.hold[j], 0.0, q[j], qd[j], self.dt, self._ig[j]
                    )
            cmd = self.exp.commands(t, fb)
            out[self.k] = cmd[self.nodes[self.k]]
            if self.exp.finished(t):
                self._done = True
                return self._zeros()
            phases = ["hold"] * len(self.nodes)
            phases[self.k] = self.exp.last_phase
        out = np.clip(out, -self.limits, self.limits)
        self._record(tau, js, out, phases)
        return {n: float(out[j]) for j, n in enumerate(self.nodes)}

    def _record(
        self, tau: float, js: Sequence[JointFeedback | None], cmd: np.ndarray, phases: list[str]
    ) -> None:
        r = self._rows
        for j, f in enumerate(js):
            assert f is not None
            r["t"][j].append(tau)
            r["q"][j].append(f.q)
            r["qd"][j].append(f.qd)
            r["i"][j].append(f.current)
            r["i_cmd"][j].append(float(cmd[j]))
            r["temp"][j].append(f.temp if math.isfinite(f.temp) else math.nan)
            self._phases[j].append(phases[j])

    def samples(self) -> Samples:
        """Every joint's rows (the standard table, one row per joint per cycle, in time order)."""
        n = len(self.nodes)
        m = len(self._rows["t"][0])
        cols: dict[str, np.ndarray] = {}
        for c, per in self._rows.items():
            cols[c] = np.column_stack([np.asarray(per[j], float) for j in range(n)]).reshape(-1)
        cols["joint"] = np.tile(np.asarray(self.nodes, int), m)
        cols["phase"] = np.column_stack(
            [np.asarray(self._phases[j], dtype=str) for j in range(n)]
        ).reshape(-1)
        if np.all(np.isnan(cols["temp"])):
            del cols["temp"]
        s = Samples(cols, source=self.name)
        if self.aborted:
            s.notes.append(f"aborted: {self.aborted}")
        return s


# --- one arm session: the procedure on each joint in turn --------------------------------------
DEFAULT_SWING = math.radians(45.0)  # each joint swings ± this about its held angle
# held poses for the gravity fit: two generic poses of the JITRI5-like arm (any pose where
# no two gravity-loaded axes line up will do; the fit refuses a set that leaves a base
# parameter free)
DEFAULT_HOLDS = ((0.0, 0.6, 0.5, 0.4, 0.6, 0.0), (0.0, -0.4, 0.9, -0.5, -0.7, 0.5))


@dataclass
class ArmRun:
    """One joint's run: which joint, at which held pose, where its files are, what happened."""

    joint: int  # chain index
    node: int
    hold: tuple[float, ...]
    csv: Path
    capture: Path
    samples: Samples
    aborted: str | None
    max_hold_error_rad: float  # the most any held joint left its pose
    loop_report: str = ""  # the daemon loop's timing report (live runs)


def carries_gravity(dynamics: ArmDynamics, k: int, poses: int = 50, seed: int = 0) -> bool:
    """False for a joint whose gravity torque is zero in every pose (an axis along gravity)."""
    rng = np.random.default_rng(seed)
    qs = rng.uniform(-math.pi, math.pi, (poses, dynamics.n))
    return any(abs(float(dynamics.gravity(q)[k])) > 1e-9 for q in qs)


def run_arm_joint(
    arm: object | None,
    config: RobotConfig,
    k: int,
    hold: Sequence[float],
    procedure: str,
    options: Options,
    out_dir: Path,
    *,
    swing: float = DEFAULT_SWING,
    seed: int = 0,
    progress: Callable[[float, float], None] | None = None,
    rt: bool = False,
) -> ArmRun:
    """Joint ``k`` (chain index) runs ``procedure`` while the others are held at ``hold``:
    in lock-step against the emulated ``arm`` (an ``ArmScenario``), or, with ``arm`` None, in
    real time on ``config``'s bus (``rt`` as ``firmware-py run --rt``). The daemon's side is
    ``config`` (its ``[arm]``: the URDF and payload the controller believes, its joints' Kt,
    N, rotor inertia and limits). Writes <procedure>-j<node>-<tag>.csv and .log."""
    from firmware_py.identification.procedures import build
    from firmware_py.identification.runner import experiment_limits, run_live, run_sim
    from firmware_py.model.arm import make_dynamics

    a = config.arm
    if a is None:
        raise ValueError("the config has no [arm]: give an arm config (e.g. jitri5)")
    dyn = make_dynamics(a.urdf, a.dynamics)
    dyn.set_payload(a.payload_kg, a.payload_com_m)
    node = config.nodes[k]
    lim = config.limits(node)
    lo = max(hold[k] - swing, lim.q_min + math.radians(3.0))
    hi = min(hold[k] + swing, lim.q_max - math.radians(3.0))
    r = Range(lo, hi)
    proc = build(procedure, r, options)
    exp = ExperimentSource(
        node,
        proc.segments,
        r,
        current_limit=lim.current,
        rate_hz=config.rate_hz,
        name=f"{procedure} joint {node}",
    )
    source = ArmExperimentSource(
        config.nodes,
        k,
        exp,
        hold,
        dyn,
        [j.kt_link for j in config.joints],
        [j.rotor_link for j in config.joints],
        [config.limits(n).current for n in config.nodes],
        rate_hz=config.rate_hz,
        name=f"{procedure} joint {node} (others held)",
    )
    vmax = max(proc.max_speed, 1.0) + 1.0
    moving_lim = experiment_limits(exp, velocity=vmax, current=lim.current)
    if arm is not None:
        q0 = list(getattr(arm, "q_init_rad", None) or [0.0] * len(config.nodes))
        lo_start, hi_start = q0[k] - math.radians(1.0), q0[k] + math.radians(1.0)
    else:  # a live arm starts wherever it stands: the approach may use the joint's whole range
        q0 = list(hold)
        lo_start, hi_start = lim.q_min, lim.q_max
    # the approach starts wherever the arm is: the loop's range covers that way too
    moving_lim = replace(
        moving_lim,
        q_min=min(moving_lim.q_min, lo_start),
        q_max=max(moving_lim.q_max, hi_start),
    )
    joints = tuple(
        replace(j, limits=moving_lim if j.node == node else j.limits) for j in config.joints
    )
    cfg = replace(config, joints=joints)
    out_dir.mkdir(parents=True, exist_ok=True)
    tag = "_".join(f"{x:+.2f}" for x in hold)
    stem = f"{procedure}-j{node}-{tag}"
    capture = out_dir / f"{stem}.log"
    if arm is None:
        out = run_live(source, cfg, q_start_guess=q0, record=capture, progress=progress, rt=rt)  # type: ignore[arg-type]
    else:
        cfg = replace(cfg, interface="virtual")
        out = run_sim(
            arm,
            source,  # type: ignore[arg-type]
            cfg,
            q_start_guess=q0,  # type: ignore[arg-type]
            record=capture,
            progress=progress,
            seed=seed,
        )
    csv = out_dir / f"{stem}.csv"
    write_csv(csv, out.samples)
    out.samples.source = str(csv)
    return ArmRun(
        k,
        node,
        tuple(float(x) for x in hold),
        csv,
        capture,
        out.samples,
        out.aborted,
        float(source.max_hold_error.max()),
        out.loop_report,
    )
