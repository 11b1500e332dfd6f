"""The scripted hand-guiding experiments of the acceptance criteria (issue 2, section 6), run in
lock-step on a scenario with only the effects the model can represent and the true model.

The demo prints these figures and the acceptance tests assert on them; both call the same
functions, so what the demo shows is what the tests check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_py.control import CompensationController, JointLimits, RobotConfig, make_config
from firmware_py.emulator import HandScript, Push, Scenario, SpringDrag, load_scenario
from firmware_py.model import JointModel, Mode
from firmware_py.sim.lockstep import LockStep, SimResult
from firmware_py.sim.truth import REPRESENTABLE, truth_model, unrepresented

DRAG_STIFFNESS = 300.0  # N·m/rad: a firm grip
DRAG_DAMPING = 30.0  # N·m·s/rad: about critical for the arm's 1.2 kg·m²
OBSERVE_S = 2.0  # the criteria's "over the next 2 s"


def representable(scenario: Scenario) -> Scenario:
    """The scenario with only the effects ``truth_model`` represents exactly."""
    sc = scenario.only_effects(*[e for e in scenario.effects if e in REPRESENTABLE])
    left = unrepresented(sc)
    if left:
        raise ValueError(f"{scenario.name}: effects the model cannot represent: {left}")
    return sc


def acceptance_setup(name: str = "teo_shoulder") -> tuple[Scenario, JointModel]:
    sc = representable(load_scenario(name))
    return sc, truth_model(sc)


def motor_data(scenario: Scenario) -> dict[str, float]:
    """The scenario's motor as its data sheet gives it (JointConfig's drive fields): what a
    configuration of the real joint would say, for the daemon's back-EMF check."""
    p = scenario.joint
    return {
        "gear_ratio": p.gear_ratio,
        "resistance_ohm": p.resistance_ohm,
        "kb_Vs_rad": p.kb_Vs_rad,
        "resistance_ref_C": p.ambient_C,
    }


def acceptance_config(rate_hz: float = 1000.0, scenario: Scenario | None = None) -> RobotConfig:
    """Limits loose enough for an unassisted fall (off mode) not to trip the velocity limit;
    with ``scenario``, its motor data too (the back-EMF stuck-encoder check then runs)."""
    return make_config(
        (1,),
        rate_hz=rate_hz,
        limits=JointLimits(velocity=8.0, current=5.0),
        motor=motor_data(scenario) if scenario is not None else None,
    )


@dataclass
class Outcome:
    value: float  # the figure of merit
    result: SimResult
    t_release: float  # s, when the hand let go (nan if it never did)

    @property
    def trace(self):  # noqa: ANN201 - JointTrace
        return self.result.joint(1)


def _run(
    scenario: Scenario,
    model: JointModel,
    mode: Mode | str,
    xi: float,
    seconds: float,
    hand: HandScript | None,
    on_cycle=None,  # noqa: ANN001
    rate_hz: float = 1000.0,
) -> SimResult:
    ctl = CompensationController({1: model}, mode, xi)
    cfg = acceptance_config(rate_hz, scenario)
    with LockStep(scenario, ctl, config=cfg, hand=hand) as sim:
        sim.run(seconds, on_cycle)
    return sim.result()


def drag_to_horizontal(duration_s: float = 4.5, release: bool = True) -> HandScript:
    """From hanging (0) to horizontal (90°) on a minimum-jerk path, held 0.5 s, released."""
    t0, t1 = 0.2, 0.2 + duration_s
    return HandScript(
        [
            SpringDrag(
                t0,
                t1,
                0.0,
                math.pi / 2,
                DRAG_STIFFNESS,
                DRAG_DAMPING,
                release_t=(t1 + 0.5) if release else None,
            )
        ]
    )


def hold(mode: Mode | str = Mode.GRAVITY, xi: float = 0.5, setup: tuple | None = None) -> Outcome:
    """Drag to horizontal and release: the largest |Δq| [°] over the next 2 s (a fall in off)."""
    sc, model = setup or acceptance_setup()
    hand = drag_to_horizontal()
    t_rel = hand.end
    res = _run(sc, model, mode, xi, t_rel + OBSERVE_S, hand)
    tr = res.joint(1)
    i_rel = int(np.searchsorted(res.t, t_rel))
    q_rel = tr.q[i_rel]
    window = tr.q[i_rel:]
    return Outcome(float(np.degrees(np.max(np.abs(window - q_rel)))), res, t_rel)


def off_fall(setup: tuple | None = None) -> Outcome:
    """In off mode the released link falls: how far [°] below the release angle it gets."""
    out = hold(Mode.OFF, setup=setup)
    tr = out.trace
    i_rel = int(np.searchsorted(out.result.t, out.t_release))
    out.value = float(np.degrees(tr.q[i_rel] - np.min(tr.q[i_rel:])))
    return out


def push(
    mode: Mode | str = Mode.ZFZG,
    xi: float = 0.5,
    target_dps: float = 20.0,
    push_Nm: float = 8.0,
    setup: tuple | None = None,
) -> Outcome:
    """Push the hanging link until it moves at ``target_dps``, let go, watch 2 s. The value is
    the largest relative speed change max|v/v_release − 1| (zfzg's glide variation)."""
    sc, model = setup or acceptance_setup()
    target = math.radians(target_dps)
    state = {"released": math.nan, "k": -1}

    def on_cycle(k: int, t: float, loop, emu) -> bool:  # noqa: ANN001
        j = emu.joint(1)
        if math.isnan(state["released"]) and j.qd >= target:
            emu.set_hand(1, None)
            state["released"], state["k"] = t, k
        return not math.isnan(state["released"]) and t >= state["released"] + OBSERVE_S

    hand = HandScript([Push(0.05, 10.0, push_Nm)])
    res = _run(sc, model, mode, xi, 10.0, hand, on_cycle)
    if math.isnan(state["released"]):
        raise RuntimeError(f"the push never reached {target_dps} °/s in {mode}")
    tr = res.joint(1)
    i = state["k"]
    v = tr.qd[i:]
    return Outcome(float(np.max(np.abs(v / v[0] - 1.0))), res, state["released"])


def final_speed_dps(out: Outcome) -> float:
    """|q̇| [°/s] at the end of the observation window."""
    return float(np.degrees(abs(out.trace.qd[-1])))


SLIDING_RAD_S = 0.02  # |q̇| above it: the joint slides (past breakaway)
BREAKAWAY_SETTLE_S = 0.25  # after the first slide, the stretched hand relaxes: still breakaway


def split_breakaway(t: np.ndarray, qd: np.ndarray, hand: np.ndarray) -> tuple[float, float]:
    """(breakaway peak, peak once sliding) of |hand torque| [N·m]. Breakaway is every stretch
    at rest plus ``BREAKAWAY_SETTLE_S`` after each start of sliding (the stretched hand
    relaxing); the rest is the effort of moving the sliding joint."""
    tau = np.abs(hand)
    if len(tau) == 0:
        return math.nan, math.nan
    sliding = np.abs(qd) > SLIDING_RAD_S
    settled = sliding.copy()
    for k in np.flatnonzero(sliding[1:] & ~sliding[:-1]) + 1:
        settled[k : int(np.searchsorted(t, t[k] + BREAKAWAY_SETTLE_S))] = False
    if sliding[0]:
        settled[: int(np.searchsorted(t, t[0] + BREAKAWAY_SETTLE_S))] = False
    brk = float(np.max(tau[~settled])) if (~settled).any() else math.nan
    return brk, (float(np.max(tau[settled])) if settled.any() else math.nan)


@dataclass
class Effort(Outcome):
    breakaway_Nm: float = math.nan  # peak hand torque before the joint first slides


def effort(mode: Mode | str, xi: float = 0.5, setup: tuple | None = None) -> Effort:
    """Drag from hanging to horizontal at about 10 °/s (9 s): the peak hand torque [N·m] while
    the joint slides, and apart from it the breakaway torque. Why apart: at rest the friction is
    static and the current the drive measures is the one we command, so no sensorless controller
    can tell which way the hand pushes; the hand must break the joint free itself (the full
    static friction, whatever the mode), and compensation only starts once it slides."""
    sc, model = setup or acceptance_setup()
    hand = drag_to_horizontal(duration_s=9.0, release=False)
    res = _run(sc, model, mode, xi, 9.4, hand)
    tr = res.joint(1)
    breakaway, peak = split_breakaway(res.t, tr.qd, tr.hand_torque)
    return Effort(peak, res, math.nan, breakaway)


def acceptance_figures(setup: tuple | None = None) -> dict[str, float]:
    """The figures of ``firmware-py demo --json``."""
    setup = setup or acceptance_setup()
    drift = max(hold(Mode.GRAVITY, setup=setup).value, hold(Mode.LFZG, setup=setup).value)
    zf = push(Mode.ZFZG, setup=setup)
    lf = push(Mode.LFZG, xi=0.5, setup=setup)
    on = effort(Mode.ZFZG, setup=setup)
    e_off = effort(Mode.OFF, setup=setup).value
    return {
        "hold_drift_deg": drift,
        "off_fall_deg": off_fall(setup=setup).value,
        "glide_variation": zf.value,
        "lfzg_final_speed_dps": final_speed_dps(lf),
        "effort_ratio": on.value / e_off,
        "breakaway_ratio": on.breakaway_Nm / static_friction_Nm(setup[0]),
    }


def static_friction_Nm(sc: Scenario) -> float:
    """The torque that breaks the joint free in the positive direction (Coulomb or Stribeck)."""
    t = sc.truth()
    fs = float(sc.effects["stribeck"]["fs_Nm"]) if "stribeck" in sc.effects else 0.0
    return max(t["coulomb_pos_Nm"], fs)
