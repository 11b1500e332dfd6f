"""The daemon's guards: stale feedback, velocity and position limits, drive faults, the e-stop
latch, and the per-joint current and slew limits every setpoint passes through.

All checks count in daemon cycles (the loop's own clock), so a slow machine changes how late in
wall time a trip happens but never how many cycles it takes.
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

from firmware_py.control.config import JointLimits, RobotConfig
from firmware_py.control.feedback import NEVER, JointFeedback
from firmware_py.protocol import DriveState, EStopReason

ACTIVE = (DriveState.DISABLED, DriveState.ENABLED)  # states a setpoint can drive
# A position change between two encoder frames faster than JUMP_FACTOR × the velocity limit
# plus JUMP_MARGIN_RAD_S is no joint's (the velocity limit trips long before): an encoder jump,
# a corrupted or forged frame. At 1 kHz a 1 rad jump reads as 1000 rad/s.
JUMP_FACTOR = 2.0
JUMP_MARGIN_RAD_S = 2.0
# A command beyond this multiple of the joint's current limit is no saturation but a broken
# model or source: a fault (COMMAND_INVALID), as a non-finite command is; never a silent 0 A.
COMMAND_FAULT_FACTOR = 2.0
PASSIVE = (DriveState.TIMEOUT, DriveState.ESTOP, DriveState.FAULT)  # latched in the drive
# A stuck encoder: the position stays bit for bit the same while the measured current misses
# the commanded one by more than STUCK_MARGIN × the current limit plus one slew step. A healthy
# current loop delivers its command at a standstill whatever holds the joint (a hand, an
# obstacle, friction: u = R·i needs a few volts); it misses it only when the bridge saturates,
# i.e. when back-EMF says the motor turns fast (or the loop itself is broken). For STUCK_S in a
# row, with the position frozen: the encoder does not show a motion the motor makes.
STUCK_MARGIN = 0.1
STUCK_S = 0.02
# The same fault at any speed, from the Bridge frame: over a heartbeat period the drive's mean
# bridge voltage V and Hall current i give the back-EMF V − R·i = Kb·N·q̇ (the mean of L·di/dt
# over a period is a fraction of a volt). While every encoder frame of that period repeated its
# position (the encoder says q̇ = 0), a back-EMF beyond the band says the motor turns. The band:
# EMF_V0 (the drive's voltage error: dead time, sampling, L·di/dt), EMF_R_TOL of R·i (the
# winding resistance's tolerance; EMF_R_TOL_NO_T when no temperature is reported, as in the
# packed layouts; it covers the Hall gain error too) and R × EMF_HALL_SHARE × the current
# limit (the Hall offset: 2 % of full scale is a common sensor's worst case). R follows the
# reported winding temperature with copper's coefficient. EMF_PERIODS in a row trip.
EMF_V0 = 0.5
EMF_HALL_SHARE = 0.02
EMF_R_TOL = 0.15
EMF_R_TOL_NO_T = 0.4
EMF_PERIODS = 2
COPPER_ALPHA_PER_K = 0.0039


@dataclass(frozen=True)
class Trip:
    """Why and when the latch closed. ``source`` is 0 for this daemon, else the EStop sender."""

    cycle: int
    reason: EStopReason
    detail: str
    source: int = 0


@dataclass
class Safety:
    config: RobotConfig
    latched: Trip | None = None
    trips: list[Trip] = field(default_factory=list)
    armed: set[int] = field(default_factory=set)  # joints with fresh feedback since (re)start
    clamped: Counter[int] = field(default_factory=Counter)  # node -> cycles the limit capped
    slewed: Counter[int] = field(default_factory=Counter)
    nonfinite: Counter[int] = field(default_factory=Counter)
    stuck: Counter[int] = field(default_factory=Counter)  # node -> cycles frozen, current off
    emf: Counter[int] = field(default_factory=Counter)  # node -> Bridge periods still, EMF off
    emf_still: Counter[int] = field(default_factory=Counter)  # node -> still periods judged
    emf_worst: dict[int, float] = field(default_factory=dict)  # node -> max |EMF| / band, still

    def __post_init__(self) -> None:
        self.limits: dict[int, JointLimits] = {j.node: j.limits for j in self.config.joints}
        self.stale_cycles = self.config.stale_cycles
        self._dt = 1.0 / self.config.rate_hz
        self.prev: dict[int, float] = dict.fromkeys(self.limits, 0.0)
        # per joint for the feedback checks: (node, limits, the position-jump threshold, and
        # the common case's bounds as plain floats: accel, -velocity, velocity, q_min, q_max)
        self._plan = [
            (
                n,
                lim,
                JUMP_FACTOR * lim.velocity + JUMP_MARGIN_RAD_S,
                lim.accel,
                -lim.velocity,
                lim.velocity,
                lim.q_min,
                lim.q_max,
            )
            for n, lim in self.limits.items()
        ]
        # per joint, where a command is a fault (check_commands); an infinite current limit
        # as the largest float, so that ±inf still fail the one comparison there
        self._fault_at = {
            n: min(COMMAND_FAULT_FACTOR * lim.current, sys.float_info.max)
            for n, lim in self.limits.items()
        }
        # per joint for limit_into: (the clamp, the slew step per cycle as ``limit`` computes
        # it, the clamp as a finite float for the common case's one comparison)
        self._limit_plan = {
            n: (lim.current, lim.slew_A_per_s * self._dt, min(lim.current, sys.float_info.max))
            for n, lim in self.limits.items()
        }
        self.startup_cycles = max(1, round(self.config.startup_timeout_s * self.config.rate_hz))
        self.waiting_since = 0  # the cycle of the start-up or of the last clear
        self.stuck_cycles = max(1, round(STUCK_S * self.config.rate_hz))
        # per joint with motor data, for the back-EMF check: node -> (R0, T_ref, Kb·N, the
        # current limit)
        self.emf_plan: dict[int, tuple[float, float, float, float]] = {
            j.node: (
                float(j.resistance_ohm),  # type: ignore[arg-type]
                j.resistance_ref_C,
                float(j.kb_Vs_rad) * float(j.gear_ratio),  # type: ignore[arg-type]
                j.limits.current,
            )
            for j in self.config.joints
            if j.has_motor_data
        }
        self.emf_last: dict[int, tuple[float, float, float]] = {}  # node -> (emf, band, R)

    # --- the latch ------------------------------------------------------------------------
    def trip(self, cycle: int, reason: EStopReason, detail: str, source: int = 0) -> bool:
        """Close the latch; True when it was open (a new trip the loop must broadcast)."""
        t = Trip(cycle, reason, detail, source)
        self.trips.append(t)
        if self.latched is not None:
            return False
        self.latched = t
        return True

    def clear(self, cycle: int) -> None:
        """The operator's clear: open the latch; joints must show fresh feedback again."""
        self.latched = None
        self.armed.clear()
        self.waiting_since = cycle
        for n in self.prev:
            self.prev[n] = 0.0
        self.stuck.clear()
        self.emf.clear()

    @property
    def estopped(self) -> bool:
        return self.latched is not None

    # --- feedback checks ------------------------------------------------------------------
    def check(
        self, fb: Mapping[int, JointFeedback], cycle: int, running: bool = True
    ) -> Trip | None:
        """Run every feedback check for this cycle; returns the trip if one happened now.
        ``running``: the drives were enabled, so a drive that went passive is a fault."""
        before = self.latched
        armed, stale = self.armed, self.stale_cycles
        for node, lim, jump, accel, v_lo, v_hi, q_lo, q_hi in self._plan:
            j = fb[node]
            q_rate, qd_rate = j.q_rate, j.qd_rate
            j.q_rate = j.qd_rate = 0.0
            e, c = j.encoder_cycle, j.current_cycle  # JointFeedback.seen and .age, inline
            fresh = e != NEVER and c != NEVER and cycle - (e if e < c else c) <= stale
            if node not in armed:
                if fresh:
                    armed.add(node)
                continue
            if fresh and (
                q_rate <= jump
                and qd_rate <= accel
                and v_lo <= j.qd <= v_hi
                and q_lo <= j.q <= q_hi
                and (not running or j.drive_state not in PASSIVE)
            ):
                continue  # the common case: nothing to say (each test below again, in order)
            if not fresh:
                self.trip(
                    cycle,
                    EStopReason.FEEDBACK_LOSS,
                    f"joint {node}: no encoder and current feedback for {j.age(cycle)} cycles "
                    f"(limit {self.stale_cycles})",
                )
                continue
            if q_rate > jump:
                self.trip(
                    cycle,
                    EStopReason.FEEDBACK_IMPLAUSIBLE,
                    f"joint {node}: the position moved at {q_rate:.1f} rad/s between two "
                    f"encoder frames (implausible over {JUMP_FACTOR:g} × {lim.velocity} + "
                    f"{JUMP_MARGIN_RAD_S:g} rad/s)",
                )
            if qd_rate > lim.accel:
                self.trip(
                    cycle,
                    EStopReason.FEEDBACK_IMPLAUSIBLE,
                    f"joint {node}: the velocity changed at {qd_rate:.0f} rad/s² between two "
                    f"encoder frames (implausible over limits.accel = {lim.accel})",
                )
            if abs(j.qd) > lim.velocity:
                self.trip(
                    cycle,
                    EStopReason.VELOCITY_LIMIT,
                    f"joint {node}: |q̇| = {abs(j.qd):.3f} rad/s over the limit {lim.velocity}",
                )
            if not lim.q_min <= j.q <= lim.q_max:
                self.trip(
                    cycle,
                    EStopReason.POSITION_LIMIT,
                    f"joint {node}: q = {j.q:.3f} rad outside [{lim.q_min}, {lim.q_max}]",
                )
            if running and j.drive_state in PASSIVE:
                self.trip(
                    cycle,
                    EStopReason.DRIVE_FAULT,
                    f"joint {node}: drive went to {j.drive_state.name} (fault {j.fault.name})",
                )
        return self.latched if self.latched is not before else None

    def check_startup(self, fb: Mapping[int, JointFeedback], cycle: int) -> Trip | None:
        """While waiting to run: a joint with no fresh feedback or no drive status within the
        start-up timeout (from the start or the operator's clear) is a fault naming it."""
        if self.latched is not None or cycle - self.waiting_since <= self.startup_cycles:
            return None
        silent = [n for n in self.limits if n not in self.armed or fb[n].drive_state is None]
        if not silent:
            return None
        what = [
            f"{n} ({'no status' if n in self.armed else 'no encoder and current feedback'})"
            for n in silent
        ]
        self.trip(
            cycle,
            EStopReason.STARTUP_TIMEOUT,
            f"joint {', '.join(what)} within the start-up timeout "
            f"{self.config.startup_timeout_s:g} s: is the drive powered, on this bus, with this "
            "node number?",
        )
        return self.latched

    def ready(self, fb: Mapping[int, JointFeedback]) -> bool:
        """The latch is open, every joint has fresh feedback and its drive last reported
        disabled or enabled: setpoints may enable the drives."""
        if self.latched is not None or len(self.armed) != len(self.limits):
            return False
        for n in self.limits:  # noqa: SIM110 - a loop, not all(generator): it runs every cycle
            if fb[n].drive_state not in ACTIVE:
                return False
        return True

    def stuck_band(self, node: int) -> float:
        """How far the measured current may miss the command at a standstill [A]: Hall offset,
        gain error and noise (STUCK_MARGIN × the limit) and a command still slewing."""
        lim = self.limits[node]
        return STUCK_MARGIN * lim.current + lim.slew_A_per_s * self._dt

    def check_stuck(
        self, cycle: int, fb: Mapping[int, JointFeedback], sent: Mapping[int, float]
    ) -> Trip | None:
        """Each cycle while running: ``sent`` has the current last commanded to each joint
        whose encoder is frozen and drive enabled; a frozen joint whose measured current misses
        it beyond its band for ``stuck_cycles`` cycles is an e-stop ENCODER_STUCK."""
        before = self.latched
        for node in self.limits:
            j = fb[node]
            i_cmd = sent.get(node)
            if i_cmd is None or j.frozen == 0:
                self.stuck[node] = 0
                continue
            off = j.current - i_cmd
            band = self.stuck_band(node)
            if not abs(off) > band:  # (a NaN current counts as no evidence)
                self.stuck[node] = 0
                continue
            self.stuck[node] += 1
            if self.stuck[node] >= self.stuck_cycles:
                self.trip(
                    cycle,
                    EStopReason.ENCODER_STUCK,
                    f"joint {node}: the encoder read q = {j.q:.6f} rad for {j.frozen} frames "
                    f"while the drive measured {j.current:.3f} A against {i_cmd:.3f} A "
                    f"commanded ({off:+.3f} A, beyond {band:.3f} A) for {self.stuck[node]} "
                    "cycles: at a standstill a drive delivers its command, so the motor turns "
                    "and the encoder does not show it",
                )
        return self.latched if self.latched is not before else None

    def emf_band(self, node: int, current: float, temp: float) -> tuple[float, float]:
        """(R, band): the winding resistance at ``temp`` and how far V − R·i may stray from 0
        at a standstill with ``current`` flowing [V]."""
        r0, t_ref, _, i_lim = self.emf_plan[node]
        known = math.isfinite(temp)
        r = r0 * (1.0 + COPPER_ALPHA_PER_K * (temp - t_ref)) if known else r0
        tol = EMF_R_TOL if known else EMF_R_TOL_NO_T
        return r, EMF_V0 + tol * r * abs(current) + r * EMF_HALL_SHARE * i_lim

    def check_emf(self, cycle: int, fb: Mapping[int, JointFeedback]) -> Trip | None:
        """Each cycle while running: for every new Bridge frame of a joint with motor data,
        the back-EMF V − R·i of its period against the encoder; a motor that turns (EMF beyond
        the band) while every encoder frame of the period repeated its position, for
        EMF_PERIODS periods in a row, is an e-stop ENCODER_STUCK. Works at any speed, also
        where the current still meets its command (slow motion: the other check is blind)."""
        before = self.latched
        for node, (_, _, kbn, _) in self.emf_plan.items():
            j = fb[node]
            if not j.bridge_new:
                continue
            j.bridge_new = False
            r, band = self.emf_band(node, j.bridge_current, j.temp)
            emf = j.bridge_voltage - r * j.bridge_current
            self.emf_last[node] = (emf, band, r)
            if j.bridge_still:
                self.emf_still[node] += 1
                if abs(emf) / band > self.emf_worst.get(node, 0.0):
                    self.emf_worst[node] = abs(emf) / band
            if not (j.bridge_still and abs(emf) > band):  # (NaN: no evidence)
                self.emf[node] = 0
                continue
            self.emf[node] += 1
            if self.emf[node] >= EMF_PERIODS:
                self.trip(
                    cycle,
                    EStopReason.ENCODER_STUCK,
                    f"joint {node}: the encoder read q = {j.q:.6f} rad unchanged for {j.frozen} "
                    f"frames while the back-EMF V − R·i = {j.bridge_voltage:.3f} V − "
                    f"{r:.3f} Ω × {j.bridge_current:.3f} A = {emf:+.3f} V (beyond {band:.3f} V) "
                    f"says the motor turns at {emf / kbn:+.3f} rad/s, for {self.emf[node]} "
                    "Bridge periods: the encoder does not show the motion",
                )
        return self.latched if self.latched is not before else None

    # --- commands ---------------------------------------------------------------------------
    def check_commands(self, cycle: int, cmds: Mapping[int, float]) -> bool:
        """True when a command is non-finite or beyond COMMAND_FAULT_FACTOR × the current
        limit; the latch closes with COMMAND_INVALID (the caller sends disable, not 0 A)."""
        bad = False
        fault_at = self._fault_at
        for node, i in cmds.items():
            top = fault_at.get(node)
            # within ±top is finite and not beyond (NaN fails it; top is finite: see _fault_at)
            if top is None or -top <= i <= top:
                continue
            lim = self.limits[node]
            if not math.isfinite(i):
                self.nonfinite[node] += 1
            bad = True
            self.trip(
                cycle,
                EStopReason.COMMAND_INVALID,
                f"joint {node}: the command source gave {i} A "
                f"(current limit {lim.current} A, a fault beyond {COMMAND_FAULT_FACTOR:g}×)",
            )
        return bad

    # --- output limits --------------------------------------------------------------------
    def limit(self, node: int, current: float) -> float:
        """The command after the current clamp and the slew limit (a non-finite command never
        gets here: ``check_commands`` made it a fault; this guard is the last resort)."""
        lim = self.limits[node]
        if not math.isfinite(current):
            self.nonfinite[node] += 1
            current = 0.0
        if current > lim.current:
            current = lim.current
            self.clamped[node] += 1
        elif current < -lim.current:
            current = -lim.current
            self.clamped[node] += 1
        prev = self.prev[node]
        step = lim.slew_A_per_s * self._dt
        if current > prev + step:
            current = prev + step
            self.slewed[node] += 1
        elif current < prev - step:
            current = prev - step
            self.slewed[node] += 1
        self.prev[node] = current
        return current

    def limit_into(
        self,
        nodes: tuple[int, ...],
        cmds: Mapping[int, float],
        scale: float,
        out: dict[int, float],
        also: dict[int, float],
    ) -> None:
        """``out[n] = also[n] = limit(n, scale * cmds.get(n, 0.0))`` for every node, in one
        loop (the packed layouts' cycle; a test checks it against ``limit`` node by node)."""
        get, prev, plan, isfinite = cmds.get, self.prev, self._limit_plan, math.isfinite
        for node in nodes:
            top, step, inside = plan[node]
            current = scale * get(node, 0.0)
            p = prev[node]
            # the common case: within the clamp (so finite: ``inside`` is) and the slew step
            if -inside <= current <= inside and p - step <= current <= p + step:
                prev[node] = out[node] = also[node] = current
                continue
            if not isfinite(current):
                self.nonfinite[node] += 1
                current = 0.0
            if current > top:
                current = top
                self.clamped[node] += 1
            elif current < -top:
                current = -top
                self.clamped[node] += 1
            if current > p + step:
                current = p + step
                self.slewed[node] += 1
            elif current < p - step:
                current = p - step
                self.slewed[node] += 1
            prev[node] = out[node] = also[node] = current

    def zero(self, node: int) -> None:
        """The drive is disabled: the next enable starts slewing from 0 A."""
        self.prev[node] = 0.0
        self.stuck[node] = 0
