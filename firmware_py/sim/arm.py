"""The arm experiments of issue 10 in lock-step simulated time: the emulated JITRI5-like arm
(coupled URDF dynamics under six drives) against the daemon's arm controller with the true
model, as ``firmware-py demo --arm jitri5`` runs and the acceptance tests check.

- ``fig14``: the hand drags link 2 from vertical to horizontal and back, twice (seed 000,
  Fig. 14), with and without compensation; joint 2's current and every joint's peak hand torque.
- ``hold``: from random poses, drag to another, release; the worst joint's drift over 2 s.
- ``payload``: a payload lands on the tool, announced to the daemon (hold drift) or not (flag).
- ``collision``: the arm glides in zfzg into an obstacle; cycles from contact to the stop.
- ``guiding``: a long hand-guiding run with random drags of every joint: false alarms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from firmware_py.control import JointLimits, make_config
from firmware_py.control.arm import ArmController, CollisionConfig
from firmware_py.emulator import HandScript, SpringDrag
from firmware_py.emulator.arm import ArmScenario, Obstacle, PayloadChange, load_arm
from firmware_py.model import Mode
from firmware_py.model.arm import make_dynamics
from firmware_py.sim.lockstep import LockStep, SimResult
from firmware_py.sim.truth import truth_model

OBSERVE_S = 2.0
WALL_STIFFNESS = 1.0e6  # N/m: a rigid wall (a steel frame, a machine guard) behind a tool
SOFT_STIFFNESS = 7.5e4  # N/m: ISO/TS 15066's hand and finger (75 N/mm), reported beside it
# a firm grip per joint group [N·m/rad, N·m·s/rad]: the large joints carry the arm
GRIP = {"large": (400.0, 40.0), "small": (40.0, 4.0)}
GUIDE = {"large": (60.0, 15.0), "small": (8.0, 2.0)}  # a relaxed, guiding hand


def arm_scenario(name: str = "jitri5") -> ArmScenario:
    """The arm with only the effects the model represents exactly (Coulomb, viscous)."""
    arm = load_arm(name)
    keep = ("coulomb", "viscous")
    return arm.only_effects(*[e for e in keep if any(e in j.effects for j in arm.joints)])


def _group(arm: ArmScenario, k: int) -> str:
    return "large" if arm.joints[k].joint.kt_link >= arm.joints[0].joint.kt_link * 0.99 else "small"


def arm_controller(
    arm: ArmScenario,
    mode: Mode | str = Mode.ZFZG,
    *,
    payload_known: bool = True,
    collision: CollisionConfig | None = None,
    backend: str = "auto",
    rate_hz: float = 1000.0,
    urdf: str | Path | None = None,
    payload_kg: float | None = None,
) -> ArmController:
    """The daemon's controller with the arm's true parameters (the URDF, Kt·N, N²·Jm, friction);
    ``urdf`` and ``payload_kg`` give it another description (an identified or a wrong one)."""
    nodes = tuple(range(1, arm.n + 1))
    models = {n: truth_model(j) for n, j in zip(nodes, arm.joints, strict=True)}
    if payload_kg is None:
        payload_kg = arm.payload_kg if payload_known else 0.0
    return ArmController(
        make_dynamics(urdf or arm.urdf, backend),
        nodes,
        models,
        [j.joint.kt_link for j in arm.joints],
        [j.joint.gear_ratio**2 * j.joint.rotor_inertia_kgm2 for j in arm.joints],
        mode,
        rate_hz=rate_hz,
        collision=collision or with_gears(arm, CollisionConfig()),
        payload_kg=payload_kg,
        payload_com_m=arm.payload_com_m,
    )


def with_gears(arm: ArmScenario, collision: CollisionConfig) -> CollisionConfig:
    """The monitor told that the gears are compliant where the emulated arm's are (what an
    integrator knows of a harmonic-drive arm); only that, none of the emulator's terms. The
    default of ``arm_controller``; a config passed to it is used as given."""
    if not any("gear_compliance" in j.effects for j in arm.joints):
        return collision
    return replace(collision, compliant_gears=True)


def arm_config(arm: ArmScenario, rate_hz: float = 1000.0):  # noqa: ANN201 - RobotConfig
    """The daemon's config for the arm, each joint with its motor's data (the back-EMF
    stuck-encoder check runs on every joint)."""
    nodes = tuple(range(1, arm.n + 1))
    lim = JointLimits(q_min=-3.0, q_max=3.0, velocity=4.0, current=12.0, slew_A_per_s=2000.0)
    cfg = make_config(nodes, rate_hz=rate_hz, limits=lim)
    joints = []
    for jc, j in zip(cfg.joints, arm.joints, strict=True):
        p = j.joint
        joints.append(
            replace(
                jc,
                gear_ratio=p.gear_ratio,
                resistance_ohm=p.resistance_ohm,
                kb_Vs_rad=p.kb_Vs_rad,
                resistance_ref_C=p.ambient_C,
            )
        )
    return replace(cfg, joints=tuple(joints))


@dataclass
class ArmRun:
    result: SimResult
    controller: ArmController
    extra: dict[str, Any] = field(default_factory=dict)

    def q(self) -> np.ndarray:
        """(cycles, joints) true link angles."""
        return np.stack([self.result.joint(n).q for n in sorted(self.result.joints)], axis=1)


def run_arm(
    arm: ArmScenario,
    ctl: ArmController,
    seconds: float,
    hands: dict[int, HandScript] | None = None,
    on_cycle: Callable[..., bool | None] | None = None,
    seed: int = 0,
) -> ArmRun:
    nodes = tuple(range(1, arm.n + 1))
    with LockStep(arm, ctl, nodes=nodes, config=arm_config(arm), hand=hands, seed=seed) as sim:  # type: ignore[arg-type]
        sim.run(seconds, on_cycle)
    return ArmRun(sim.result(), ctl)


class LetGo(HandScript):
    """A hand that lets go over ``fade_s`` from ``t_release`` on, as a person's does (a
    grip that vanished in one millisecond would itself be an impact)."""

    def __init__(self, script: HandScript, t_release: float, fade_s: float = 0.15) -> None:
        super().__init__(script.segments)
        self.t_release = t_release
        self.fade_s = fade_s

    def torque(self, t: float, q: float, qd: float) -> float:
        w = 1.0 - (t - self.t_release) / self.fade_s
        if w <= 0.0:
            return 0.0
        return super().torque(t, q, qd) * (1.0 if w >= 1.0 else w)

    @property
    def end(self) -> float:
        return self.t_release + self.fade_s


def hold_hands(
    arm: ArmScenario,
    q_from: Sequence[float],
    q_to: Sequence[float],
    t0: float,
    t1: float,
    release_t: float | None,
) -> dict[int, HandScript]:
    """A firm hand on every joint: q_from → q_to on a minimum-jerk path, held, released."""
    out = {}
    for k in range(arm.n):
        kk, cc = GRIP[_group(arm, k)]
        out[k + 1] = HandScript([SpringDrag(t0, t1, q_from[k], q_to[k], kk, cc, release_t)])
    return out


def random_poses(n: int, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    span = np.array([1.5, 1.2, 1.4, 1.5, 1.5, 1.5])
    return rng.uniform(-span, span, (n, 6))


def hold(
    arm: ArmScenario | None = None,
    poses: int = 5,
    mode: Mode = Mode.GRAVITY,
    seed: int = 5,
    urdf: str | Path | None = None,
    payload_kg: float | None = None,
) -> tuple[float, list[float]]:
    """Worst joint drift [°] over 2 s after release, over ``poses`` random drags: each drag
    takes 3.5 s on a minimum-jerk path, the hand holds the pose 1 s (it settles), lets go.
    ``urdf`` / ``payload_kg``: what the controller is told, if not the truth."""
    arm = arm or arm_scenario()
    P = random_poses(poses + 1, seed)
    drifts = []
    for p in range(poses):
        a = arm.with_q_init(P[p])
        t1 = 0.2 + 3.5
        rel = t1 + 1.0
        hands = hold_hands(a, P[p], P[p + 1], 0.2, t1, rel)
        ctl = arm_controller(a, mode, urdf=urdf, payload_kg=payload_kg)
        run = run_arm(a, ctl, rel + OBSERVE_S, hands)
        i = int(np.searchsorted(run.result.t, rel))
        q = run.q()
        drifts.append(float(np.degrees(np.abs(q[i:] - q[i]).max())))
    return max(drifts), drifts


def payload(announced: bool, arm: ArmScenario | None = None) -> dict[str, Any]:
    """A 1.937 kg block lands on the tool at t = 1 s while the arm is held still in gravity
    mode at an outstretched pose; the daemon is told (``firmware-py payload``) or not."""
    base = arm or arm_scenario()
    q0 = np.array([0.0, 1.2, 0.4, 0.3, 0.0, 0.0])
    m, com = 1.937, base.payload_com_m
    a = base.with_payload(0.0).with_q_init(q0).with_payload_changes(PayloadChange(1.0, m, com))
    ctl = arm_controller(a, Mode.GRAVITY)

    def on_cycle(k: int, t: float, loop, emu) -> None:  # noqa: ANN001
        if announced and abs(t - 1.0) < 0.5e-3:
            ctl.set_payload(m, com)

    run = run_arm(a, ctl, 3.5, None, on_cycle)
    q = run.q()
    i = int(np.searchsorted(run.result.t, 1.0))
    ev = [e for e in ctl.collisions if e.t >= 1.0]
    return {
        "drift_deg": float(np.degrees(np.abs(q[i:] - q[i]).max())),
        "flagged": bool(ev),
        "events": ev,
        "false_before": [e for e in ctl.collisions if e.t < 1.0],
        "delay_s": (ev[0].t - 1.0) if ev else math.nan,
        "run": run,
    }


def collision(
    arm: ArmScenario | None = None,
    speed_rad_s: float = 0.375,
    stiffness_N_m: float = WALL_STIFFNESS,
    collision_config: CollisionConfig | None = None,
) -> dict[str, Any]:
    """Joint 1 turns the outstretched arm in zfzg (a hand brings it to speed and lets go) into
    a wall; the cycles from the first contact to the daemon's stop, and the mode after it."""
    base = arm or arm_scenario()
    q0 = np.array([0.0, 1.2, 0.4, 0.3, 0.0, 0.0])
    # the wall: a vertical plane the tool meets after about 0.25 rad of joint 1
    a = base.with_q_init(q0)
    model_tool = _tool_position(a, q0)
    r = math.hypot(model_tool[0], model_tool[1])
    ang = math.atan2(model_tool[1], model_tool[0]) + 0.25
    nrm = (math.sin(ang), -math.cos(ang), 0.0)  # faces the oncoming tool
    wall = Obstacle(
        "tool0",
        (0.0, 0.0, 0.0),
        (r * math.cos(ang), r * math.sin(ang), 0.0),
        nrm,
        stiffness_N_m=stiffness_N_m,
        damping_Ns_m=100.0,
    )
    a = a.with_obstacles(wall)
    ctl = arm_controller(a, Mode.ZFZG, collision=collision_config)
    # a guiding hand drags joint 1 on a minimum-jerk path and lets go at its peak speed,
    # where the path does not accelerate, so letting go is no jolt
    kk, cc = GUIDE["large"]
    t_push, dur = 0.6, 1.0
    dq = speed_rad_s * dur / 1.875
    state: dict[str, Any] = {"t_release": t_push + 0.5 * dur}
    push = HandScript([SpringDrag(t_push, t_push + dur, q0[0], q0[0] + dq, kk, cc)])
    hands = {1: LetGo(push, state["t_release"] - 0.075)}

    def on_cycle(k: int, t: float, loop, emu) -> bool | None:  # noqa: ANN001
        return bool(ctl.collisions) and t > ctl.collisions[0].t + 0.5

    run = run_arm(a, ctl, 3.0, hands, on_cycle)
    emu = run.result.emulator
    first = emu.arm.contact_first_substep if emu.arm is not None else None
    ev = ctl.collisions[0] if ctl.collisions else None
    out: dict[str, Any] = {"event": ev, "mode": ctl.mode.value, "run": run, **state}
    if first is not None and ev is not None:
        t_contact = first / emu.substep_hz
        out["t_contact"] = t_contact
        out["detect_cycles"] = int(round((ev.t - t_contact) * 1000.0))
    else:
        out["detect_cycles"] = math.inf
    return out


def _tool_position(arm: ArmScenario, q: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(arm.urdf))
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId("tool0")].translation.copy()


def guiding_hands(
    arm: ArmScenario, seconds: float, seed: int = 11, q0: Sequence[float] | None = None
) -> dict[int, HandScript]:
    """Random guiding: each joint is dragged by up to 0.8 rad on minimum-jerk moves of 2-5 s
    (at most 0.75 rad/s), held 0.5-2 s between them, within ±1.2 rad, by a relaxed hand."""
    rng = np.random.default_rng(seed)
    span = np.array([1.2, 1.0, 1.2, 1.2, 1.2, 1.2])
    q0 = np.zeros(arm.n) if q0 is None else np.asarray(q0, float)
    out = {}
    for k in range(arm.n):
        kk, cc = GUIDE[_group(arm, k)]
        segs = []
        t = 0.2
        q = q0[k]
        while t < seconds:
            dur = float(rng.uniform(2.0, 5.0))
            hold_s = float(rng.uniform(0.5, 2.0))
            lo, hi = max(-span[k], q - 0.8), min(span[k], q + 0.8)
            target = float(rng.uniform(lo, hi))
            end = t + dur + hold_s
            segs.append(SpringDrag(t, t + dur, q, target, kk, cc, end))
            q, t = target, end
        out[k + 1] = HandScript(segs)
    return out


def guiding(
    seconds: float = 600.0,
    arm: ArmScenario | None = None,
    collision_config: CollisionConfig | None = None,
    seed: int = 11,
) -> dict[str, Any]:
    """Hand-guiding of every joint in zfzg for ``seconds``: how many collision reports, and
    the largest |channel| / threshold per joint (impact, load) — the margin of that run."""
    a = arm or arm_scenario()
    ctl = arm_controller(a, Mode.ZFZG, collision=collision_config)
    run = run_arm(a, ctl, seconds, guiding_hands(a, seconds, seed))
    peak = {n: float(np.abs(run.result.joint(n).hand_torque).max()) for n in run.result.joints}
    mon = ctl.monitor
    return {
        "false_alarms": len(ctl.collisions),
        "events": list(ctl.collisions),
        "run": run,
        "peak_hand_Nm": peak,
        "seconds": seconds,
        "impact_ratio": [] if mon is None else [float(x) for x in mon.peak_ratio[0]],
        "load_ratio": [] if mon is None else [float(x) for x in mon.peak_ratio[1]],
    }


def fig14_hands(arm: ArmScenario) -> tuple[dict[int, HandScript], float]:
    """Seed 000's Fig. 14: link 2 dragged vertical → horizontal → vertical, twice; the hand
    keeps the other joints where they are."""
    kk, cc = GRIP["large"]
    segs = []
    t = 1.0
    for _ in range(2):
        segs.append(SpringDrag(t, t + 5.0, 0.0, math.pi / 2, kk, cc, t + 9.0))
        segs.append(SpringDrag(t + 9.0, t + 14.0, math.pi / 2, 0.0, kk, cc, t + 15.0))
        t += 15.0
    hands = hold_hands(arm, np.zeros(arm.n), np.zeros(arm.n), 0.0, 0.01, None)
    hands[2] = HandScript(segs)
    return hands, t + 0.5


def fig14(mode: Mode = Mode.ZFZG, arm: ArmScenario | None = None) -> dict[str, Any]:
    a = (arm or arm_scenario()).with_q_init(np.zeros(6))
    hands, seconds = fig14_hands(a)
    out = {}
    for key, m in (("off", Mode.OFF), ("on", mode)):
        # without compensation the hand carries the arm: the monitor would call that a load
        watch = replace(with_gears(a, CollisionConfig()), enabled=m is not Mode.OFF)
        ctl = arm_controller(a, m, collision=watch)
        out[key] = run_arm(a, ctl, seconds, hands)
    return out


def plot_fig14(runs: dict[str, ArmRun], path: Path, title: str) -> Path:
    """Seed 000's Fig. 14: joint 2's current without (black) and with (red dashed)
    compensation against time, and joint 2's angle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_i, ax_q) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    styles = {"off": ("k", "-", "without compensation"), "on": ("r", "--", "with compensation")}
    for key, run in runs.items():
        color, ls, label = styles[key]
        j2 = run.result.joint(2)
        ax_i.plot(
            run.result.t, j2.i_meas, color=color, ls=ls, lw=1.3, label=f"joint 2 current, {label}"
        )
        ktn = float(run.controller.ktn[1])
        ax_i.plot(
            run.result.t,
            j2.hand_torque / ktn,
            color=color,
            ls=":",
            lw=1.0,
            label=f"hand effort on joint 2 / (Kt·N), {label}",
        )
        ax_q.plot(run.result.t, np.degrees(j2.q), color=color, ls=ls, lw=1.3, label=label)
    ax_i.set_ylabel("joint 2 current [A]")
    ax_i.legend(fontsize=8, loc="upper right")
    ax_i.set_title(title, fontsize=10)
    ax_q.set_ylabel("joint 2 angle [°] (0 vertical, 90 horizontal)")
    ax_q.set_xlabel("time [s]")
    ax_q.legend(fontsize=8, loc="upper right")
    for ax in (ax_i, ax_q):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def peak_hand(run: ArmRun) -> dict[int, float]:
    """The largest torque the hand gave each joint [N·m]."""
    return {n: float(np.abs(run.result.joint(n).hand_torque).max()) for n in run.result.joints}


def arm_figures(guide_s: float = 600.0, arm: ArmScenario | None = None) -> dict[str, Any]:
    """The figures of ``firmware-py demo --arm jitri5 --json`` (issue 10, section 5)."""
    a = arm or arm_scenario()
    drift, _ = hold(a)
    col = collision(a)
    soft = collision(a, stiffness_N_m=SOFT_STIFFNESS)
    gd = guiding(guide_s, a)
    un = payload(False, a)
    an = payload(True, a)
    ev = col["event"]
    return {
        "hold_drift_deg": drift,
        "collision_detect_cycles": col["detect_cycles"],
        "collision_mode": col["mode"],
        "false_alarms": gd["false_alarms"],
        "payload_unannounced_flagged": un["flagged"],
        "payload_announced_hold_drift_deg": an["drift_deg"],
        # context for the figures above
        "collision_joint": ev.node if ev else None,
        "collision_residual_A": ev.residual_A if ev else None,
        "collision_threshold_A": ev.threshold_A if ev else None,
        "collision_wall_stiffness_N_m": WALL_STIFFNESS,
        "collision_detect_cycles_soft": soft["detect_cycles"],
        "collision_soft_stiffness_N_m": SOFT_STIFFNESS,
        "guiding_s": guide_s,
        "guiding_peak_hand_Nm": list(gd["peak_hand_Nm"].values()),
        "payload_unannounced_delay_s": un["delay_s"],
        "payload_announced_flagged": an["flagged"],
    }
