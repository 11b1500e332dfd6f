"""One joint's physics at the sub-step: motor electrics, PI current loop, link mechanics,
friction effects, Hall sensor, encoder with a velocity tracking loop, and winding heat.

Everything is written physically and at the link, in N·m: the motor gives Kt·N·i, gravity
takes m·g·l·sin(q − zero), friction opposes the motion. The loop in ``advance`` is the hot path
of every emulator test, so it reads parameters into locals once per call and effects that are
off cost one boolean test. The electrical state is integrated exactly (first-order exponential
per sub-step); friction enters the velocity update semi-implicitly (linearised about the current
velocity). Coulomb friction is the physical step: a stick/slip rule (as for Stribeck friction
and the holding brake), so a stuck joint really stays stuck and breakaway takes the full Fc; it
shares no smoothing constant with the controller's anti-chatter shaping. With ``presliding`` the
step becomes Dahl's law: friction builds up over a pre-sliding distance after each reversal.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from firmware_py.emulator.scenario import JointParams

# bridge modes the drive firmware asks for
BRIDGE_OFF = 0  # all switches open: no current (coast)
BRIDGE_CURRENT = 1  # PI current loop on the measured current
BRIDGE_SHORT = 2  # low-side switches closed: windings shorted, back-EMF brakes (damp)

HandFn = Callable[[float, float, float], float]
NORMAL_BLOCK = 4096  # Hall noise samples drawn at a time


class JointPhysics:
    """State and parameters of one joint; ``advance(n, ...)`` runs n sub-steps."""

    def __init__(
        self,
        p: JointParams,
        effects: Mapping[str, Mapping[str, Any]],
        substep_hz: float,
        seed: int = 0,
    ) -> None:
        self.p = p
        self.dt = 1.0 / substep_hz
        self.rng = np.random.default_rng(seed)
        self._normal_buf: list[float] = []  # drawn ahead in blocks (see _normals)
        self._normal_pos = 0
        self._consts_for: JointParams | None = None
        self._consts: tuple[float, ...] = ()
        # state
        self.q = p.zero_angle_rad if p.q_init_rad is None else p.q_init_rad
        self.qd = 0.0
        self.qdd = 0.0
        # motor side of the gear, in link radians (θm / N); equals q unless the gear is compliant
        self.qm = self.q
        self.vm = 0.0
        self.compliance_on = False
        self.i = 0.0  # true winding current [A]
        self.i_meas = 0.0  # last Hall sample [A]
        self.voltage = 0.0  # bridge voltage last sub-step [V]
        self.integ = 0.0  # PI integrator [V]
        self.temperature = p.ambient_C if p.temperature_init_C is None else p.temperature_init_C
        self.pos_est = self.q
        self.vel_est = 0.0
        self.hand: HandFn | None = None
        self.hand_t0 = 0.0
        self.hand_torque = 0.0
        self.hand_peak = 0.0
        self.friction_torque = 0.0  # last friction torque [N·m], opposing motion when positive
        self.z_pre = 0.0  # pre-sliding state (Dahl), -1..1: the share of the Coulomb level built up
        # feedback accumulators (mean Hall current over a feedback period)
        self.acc_i_meas = 0.0
        self.acc_n = 0
        self.saturated_substeps = 0  # sub-steps with the bridge voltage at the bus limit
        # Bridge frame accumulators (sums of the bridge voltage and the Hall samples since the
        # last Bridge frame: the drive knows the voltage it applies, duty times bus voltage)
        self.acc_u_bridge = 0.0
        self.acc_i_bridge = 0.0
        self.acc_n_bridge = 0
        # a stuck encoder (a slipped coupling, a read-out that keeps its last value): the
        # drive reads this position whatever the motor does; None while the encoder works
        self.encoder_stuck_at: float | None = None
        self.set_effects(effects)
        self._resistance()

    # --- configuration ---------------------------------------------------------------------
    def set_effects(self, effects: Mapping[str, Mapping[str, Any]]) -> None:
        """Compile the enabled effects into flat attributes for the sub-step loop."""
        p = self.p
        e = effects
        self.gravity_on = "gravity" in e
        c = e.get("coulomb")
        self.coulomb_on = c is not None
        self.fc_pos = float(c["pos_Nm"]) if c else 0.0
        self.fc_neg = float(c["neg_Nm"]) if c else 0.0
        v = e.get("viscous")
        self.bv_pos = float(v["pos_Nms"]) if v else 0.0
        self.bv_neg = float(v["neg_Nms"]) if v else 0.0
        s = e.get("stribeck")
        self.stribeck_on = s is not None
        self.fs = float(s["fs_Nm"]) if s else 0.0
        self.vs = float(s["vs_rad_s"]) if s else 1.0
        self.s_exp = float(s["exponent"]) if s else 2.0
        lf = e.get("load_friction")
        self.load_on = lf is not None
        self.mu = float(lf["mu"]) if lf else 0.0
        gr = e.get("gear_ripple")
        self.ripple_on = gr is not None
        self.ripple_cos = float(gr["cos"]) if gr else 0.0
        self.ripple_sin = float(gr["sin"]) if gr else 0.0
        self.ripple_order = float(gr["order"]) if gr else 2.0
        lift = e.get("lifting_friction")
        self.lift_on = lift is not None
        self.lift_c = float(lift["coulomb_Nm"]) if lift else 0.0
        self.lift_b = float(lift["viscous_Nms"]) if lift else 0.0
        gc = e.get("gear_compliance")
        was_on = self.compliance_on
        self.compliance_on = gc is not None
        self.k_gear = float(gc["stiffness_Nm_rad"]) if gc else 0.0
        self.c_gear = float(gc["damping_Nms_rad"]) if gc else 0.0
        self.half_backlash = 0.5 * float(gc["backlash_rad"]) if gc else 0.0
        if self.compliance_on and not was_on:
            # start at static equilibrium: the gear wound up by the gravity load
            tg = p.mgl * math.sin(self.q - p.zero_angle_rad) if "gravity" in e else 0.0
            side = math.copysign(self.half_backlash, tg) if tg else 0.0
            self.qm = self.q + tg / self.k_gear + side
            self.vm = self.qd
        elif not self.compliance_on:
            self.qm = self.q
            self.vm = self.qd
        cg = e.get("cogging")
        self.cogging_on = cg is not None and len(cg["amplitudes_Nm"]) > 0
        # link torque = N · motor cogging torque
        self.cogging = (
            [
                (p.gear_ratio * a, h, ph)
                for a, h, ph in zip(
                    cg["amplitudes_Nm"], cg["harmonics"], cg["phases_rad"], strict=True
                )
            ]
            if cg
            else []
        )
        tp = e.get("temperature")
        self.temperature_on = tp is not None
        self.k_coulomb = float(tp["k_coulomb_per_K"]) if tp else 0.0
        self.k_viscous = float(tp["k_viscous_per_K"]) if tp else 0.0
        self.t_ref = float(tp["reference_C"]) if tp else p.ambient_C
        hs = e.get("high_speed")
        self.hs_on = hs is not None
        self.hs_knee = float(hs["knee_rad_s"]) if hs else 1.0
        self.hs_gain = float(hs["gain_Nm"]) if hs else 0.0
        self.hs_exp = float(hs["exponent"]) if hs else 2.0
        nv = e.get("nonlinear_viscous")
        self.nv_on = nv is not None
        self.nv_c2 = float(nv["quadratic_Nms2_rad2"]) if nv else 0.0
        self.nv_c3 = float(nv["cubic_Nms3_rad3"]) if nv else 0.0
        film = e.get("lubricant_film")
        self.film_on = film is not None
        self.film_drag = float(film["drag_Nm"]) if film else 0.0
        self.film_vref = float(film["reference_rad_s"]) if film else 1.0
        self.film_power = 1.0 - float(film["thickness_exponent"]) if film else 1.0
        fcv = e.get("friction_curve")
        self.curve_on = fcv is not None
        self.curve = [float(x) for x in fcv["coefs_A"]] if fcv else [0.0, 0.0, 0.0, 0.0]
        # x = |v| [rad/s] · 60/(2π) / speed_unit_rpm
        self.curve_x_per_rad_s = (60.0 / (2 * math.pi) / float(fcv["speed_unit_rpm"])) if fcv else 0
        self.curve_scale_pos = float(fcv["scale_pos"]) if fcv else 0.0
        self.curve_scale_neg = float(fcv["scale_neg"]) if fcv else 0.0
        pre = e.get("presliding")
        self.presliding_on = pre is not None
        self.x_pre = float(pre["distance_rad"]) if pre else 1.0

    def _resistance(self) -> None:
        """Winding resistance at the present temperature, and the electrical pole per sub-step."""
        p = self.p
        self.R = p.resistance_ohm * (1.0 + p.copper_alpha_per_K * (self.temperature - p.ambient_C))
        self.a_el = math.exp(-self.R * self.dt / p.inductance_H)

    def stick_encoder(self, stuck: bool = True) -> None:
        """Fault injection: the encoder keeps its present reading (or works again)."""
        self.encoder_stuck_at = None
        if stuck:
            self.encoder_stuck_at = self.position_measured

    def set_hand(self, fn: HandFn | None, t0: float) -> None:
        self.hand = fn
        self.hand_t0 = t0
        self.hand_peak = 0.0
        if fn is None:
            self.hand_torque = 0.0

    def friction_factors(self) -> tuple[float, float]:
        """Coulomb and viscous multipliers at the present temperature (1 when the effect is off)."""
        if not self.temperature_on:
            return 1.0, 1.0
        dT = self.temperature - self.t_ref
        return max(0.1, 1.0 - self.k_coulomb * dT), max(0.1, 1.0 - self.k_viscous * dT)

    def _derive(self, p: JointParams) -> tuple[float, ...]:
        """The constants ``advance`` reads from the parameters (properties and products that
        cost more than the short chunks of real time between frames, when done per call)."""
        dt = self.dt
        wc = 2.0 * math.pi * p.current_loop_hz
        cnt_per_rad = p.encoder_cpr * p.gear_ratio / (2.0 * math.pi)
        wb = p.velocity_bandwidth_rad_s
        return (
            p.kt_link,
            p.kb_Vs_rad * p.gear_ratio,
            p.link_inertia,
            p.gear_ratio**2 * p.rotor_inertia_kgm2,
            p.inertia,
            p.bus_voltage_V,
            p.inductance_H * wc,
            p.resistance_ohm * wc * dt,
            1.0 + p.hall_gain_error,
            p.hall_offset_A,
            p.hall_lsb_A,
            1.0 / p.hall_lsb_A,
            cnt_per_rad,
            1.0 / cnt_per_rad,
            2.0 * wb * dt,
            wb * wb * dt,
            p.mgl,
            p.zero_angle_rad,
            p.gear_ratio,
            p.brake_torque_Nm,
            p.hall_noise_A,
        )

    def _normals(self, n: int) -> list[float]:
        """The next n standard normals of the joint's generator, drawn in blocks: the same
        sequence as one ``standard_normal(n)`` per call, without numpy's cost per call."""
        buf, pos = self._normal_buf, self._normal_pos
        if pos + n > len(buf):
            buf = buf[pos:] + self.rng.standard_normal(max(NORMAL_BLOCK, n)).tolist()
            pos = 0
            self._normal_buf = buf
        self._normal_pos = pos + n
        return buf[pos : pos + n]

    # --- the sub-step loop -----------------------------------------------------------------
    def advance(self, n: int, bridge: int, i_cmd: float, brake: bool, t_start: float) -> None:
        """Run n sub-steps with the bridge in mode ``bridge`` (``i_cmd`` for the current loop)
        and the holding brake engaged or not. ``t_start`` is the emulator time now."""
        if n <= 0:
            return
        p = self.p
        dt = self.dt
        comp_on = self.compliance_on
        if self._consts_for is not p:  # the parameters' derived constants, once per JointParams
            self._consts = self._derive(p)
            self._consts_for = p
        (
            ktn,
            kbn,
            j_link,
            j_motor,
            j_total,
            vbus,
            kp,
            ki_dt,
            gain,
            off,
            lsb,
            inv_lsb,
            cnt_per_rad,
            rad_per_cnt,
            pll_kp,
            pll_ki,
            mgl,
            zero,
            ratio,
            brake_t,
            sigma,
        ) = self._consts
        # the body friction acts on: the whole joint, or the motor side of a compliant gear
        J = j_motor if comp_on else j_total
        k_gear = self.k_gear
        c_gear = self.c_gear
        half_b = self.half_backlash
        inv_jl = 1.0 / j_link if comp_on else 0.0
        inv_r = 1.0 / self.R
        a_el = self.a_el
        floor = math.floor
        sin = math.sin
        exp = math.exp
        # sensors
        stuck_at = self.encoder_stuck_at
        # effects
        gravity_on = self.gravity_on
        kc, kv = self.friction_factors()
        fc_pos = self.fc_pos * kc
        fc_neg = self.fc_neg * kc
        bv_pos = self.bv_pos * kv
        bv_neg = self.bv_neg * kv
        dahl_on = self.presliding_on and not brake
        inv_xpre = 1.0 / self.x_pre
        z = self.z_pre
        fs = self.fs * kc
        inv_vs = 1.0 / self.vs
        s_exp = self.s_exp
        stribeck_on = self.stribeck_on
        load_on = self.load_on
        ripple_on = self.ripple_on
        r_cos = self.ripple_cos
        r_sin = self.ripple_sin
        r_order = self.ripple_order * ratio  # per link radian
        cos = math.cos
        need_trans = load_on or ripple_on
        lift_on = self.lift_on
        lift_c = self.lift_c * kc
        lift_b = self.lift_b * kv
        mu = self.mu
        cogging_on = self.cogging_on
        cogging = self.cogging
        hs_on = self.hs_on
        hs_knee = self.hs_knee
        hs_gain = self.hs_gain
        hs_exp = self.hs_exp
        inv_knee = 1.0 / hs_knee
        nv_on = self.nv_on
        nv_c2 = self.nv_c2 * kv
        nv_c3 = self.nv_c3 * kv
        film_on = self.film_on
        film_drag = self.film_drag * kv  # the film's viscosity thins with the grease
        film_power = self.film_power
        inv_vref = 1.0 / self.film_vref
        curve_on = self.curve_on
        c1, c2, c3, c4 = self.curve
        cx = self.curve_x_per_rad_s
        csp = self.curve_scale_pos * ktn * kc
        csn = self.curve_scale_neg * ktn * kc
        hand = self.hand
        t_hand = t_start - self.hand_t0
        hand_peak = self.hand_peak
        tau_h = self.hand_torque if hand is not None else 0.0
        # state: (q, v) is the body friction acts on; (ql, vl) the link of a compliant gear
        ql = self.q
        vl = self.qd
        q = self.qm if comp_on else ql
        v = self.vm if comp_on else vl
        qdd = self.qdd
        tau_s = 0.0
        i = self.i
        integ = self.integ
        pe = self.pos_est
        ve = self.vel_est
        u = self.voltage
        im = self.i_meas
        acc_im = 0.0
        acc_u = 0.0
        acc_i2 = 0.0
        n_sat = 0
        F = 0.0
        tau_t = 0.0
        noise = [w * sigma for w in self._normals(n)] if sigma > 0 else [0.0] * n

        for w in noise:
            # --- Hall sensor: offset, gain error, noise, quantisation
            im = floor((gain * i + off + w) * inv_lsb + 0.5) * lsb
            acc_im += im
            # --- bridge and winding: L di/dt = u − R·i − Kb·N·v, exact over the sub-step
            emf = kbn * v
            if bridge == 1:
                err = i_cmd - im
                u = integ + kp * err
                if u > vbus:
                    u = vbus
                    n_sat += 1
                    if err < 0.0:
                        integ += ki_dt * err
                elif u < -vbus:
                    u = -vbus
                    n_sat += 1
                    if err > 0.0:
                        integ += ki_dt * err
                else:
                    integ += ki_dt * err
                i_inf = (u - emf) * inv_r
                i = i_inf + (i - i_inf) * a_el
            elif bridge == 2:
                u = 0.0
                i_inf = -emf * inv_r
                i = i_inf + (i - i_inf) * a_el
            elif emf > vbus or emf < -vbus:
                # bridge off but the motor outruns the bus: the freewheel diodes conduct
                u = vbus if emf > 0.0 else -vbus
                i_inf = (u - emf) * inv_r
                i = i_inf + (i - i_inf) * a_el
                if i * emf > 0.0:
                    i = 0.0
            else:
                u = 0.0
                i = 0.0
            acc_u += u
            acc_i2 += i * i
            # --- torques at the link, other than friction
            tau = ktn * i
            if comp_on:
                # gear mesh: a stiff spring with a dead zone (backlash) between motor and link
                dq = q - ql
                if dq > half_b:
                    tau_s = k_gear * (dq - half_b) + c_gear * (v - vl)
                elif dq < -half_b:
                    tau_s = k_gear * (dq + half_b) + c_gear * (v - vl)
                else:
                    tau_s = 0.0
                qx = ql
                vx = vl
            else:
                qx = q
                vx = v
            tau_g = mgl * sin(qx - zero) if gravity_on else 0.0
            if hand is not None:
                tau_h = hand(t_hand, qx, vx)
                t_hand += dt
                if tau_h > hand_peak:
                    hand_peak = tau_h
                elif -tau_h > hand_peak:
                    hand_peak = -tau_h
            if comp_on:
                tau -= tau_s
                vl += dt * (tau_s - tau_g + tau_h) * inv_jl
                ql += dt * vl
            else:
                tau += tau_h - tau_g
            if cogging_on:
                thm = ratio * q
                for a, h, ph in cogging:
                    tau += a * sin(h * thm + ph)
            if need_trans:
                # torque carried by the gear teeth: what the link needs beyond the hand's share
                tau_t = tau_s if comp_on else j_link * qdd + tau_g - tau_h
                if ripple_on:
                    wq = r_order * q
                    tau += tau_t * (r_cos * cos(wq) + r_sin * sin(wq))
            # --- friction: a kinetic level fc that opposes the motion as a true step
            # (sign(v), stick at v = 0), plus the parts that grow with speed, F(v)
            moving_pos = v > 0.0 or (v == 0.0 and tau >= 0.0)
            if moving_pos:
                fc = fc_pos
                bv = bv_pos
                csc = csp
            else:
                fc = fc_neg
                bv = bv_neg
                csc = csn
            if load_on:
                fc += mu * (tau_t if tau_t >= 0.0 else -tau_t)
            F = bv * v
            dF = bv
            if lift_on and (tau_g > 0.0 if moving_pos else tau_g < 0.0):
                # lifting: extra friction while moving against gravity (seed 001's tau_fg)
                fc += lift_c
                F += lift_b * v
                dF += lift_b
            av = v if v >= 0.0 else -v
            if hs_on and av > hs_knee:
                r = (av - hs_knee) * inv_knee
                extra = hs_gain * r**hs_exp
                F += extra if v > 0.0 else -extra
                dF += hs_gain * hs_exp * r ** (hs_exp - 1.0) * inv_knee
            if nv_on:
                # odd powers only: |v|·v and v³ (v² would be even, not friction)
                F += (nv_c2 * av + nv_c3 * v * v) * v
                dF += 2.0 * nv_c2 * av + 3.0 * nv_c3 * v * v
            if film_on and av > 0.0:
                # (its slope, infinite at rest, capped below 1e-4·v_ref for the implicit step)
                xf = av * inv_vref
                extra = film_drag * xf**film_power
                F += extra if v > 0.0 else -extra
                dF += film_power * film_drag * max(xf, 1e-4) ** (film_power - 1.0) * inv_vref
            if curve_on:
                x = av * cx
                fc += csc * (((c1 * x + c2) * x + c3) * x + c4)
            if dahl_on:
                # pre-sliding (Dahl): the Coulomb level is reached only after a pre-sliding
                # distance; z in [-1, 1] follows the path, exactly per sub-step
                dq = dt * v
                if dq > 0.0:
                    z = 1.0 - (1.0 - z) * exp(-dq * inv_xpre)
                elif dq < 0.0:
                    z = -1.0 + (1.0 + z) * exp(dq * inv_xpre)
                F += fc * z
                dF += fc * (1.0 - (z if v >= 0.0 else -z)) * inv_xpre * dt
                v_new = v + dt * (tau - F) / (J + dt * dF)
            else:
                # stick/slip: Coulomb (true stiction at the kinetic level), Stribeck (a higher
                # breakaway) or the holding brake
                f_static = brake_t + fc if brake else (fs if fs > fc else fc)
                if v == 0.0:
                    if -f_static <= tau - F <= f_static:
                        v_new = 0.0
                        F = tau
                    else:
                        F += f_static if tau > 0.0 else -f_static
                        v_new = dt * (tau - F) / J
                else:
                    if brake:
                        fk = f_static
                    elif stribeck_on:
                        fk = fc + (f_static - fc) * exp(-((av * inv_vs) ** s_exp))
                    else:
                        fk = fc
                    F += fk if v > 0.0 else -fk
                    v_new = v + dt * (tau - F) / (J + dt * dF)
                    if v_new * v < 0.0:
                        v_new = 0.0  # crossed zero: stuck until the torque breaks it free
            qdd = (v_new - v) / dt
            v = v_new
            q += dt * v
            # --- encoder counts and the drive's velocity tracking loop
            pm = floor(q * cnt_per_rad) * rad_per_cnt if stuck_at is None else stuck_at
            pe += dt * ve
            d = pm - pe
            pe += pll_kp * d
            ve += pll_ki * d

        if comp_on:
            self.q = ql
            self.qd = vl
        else:
            self.q = q
            self.qd = v
        self.qm = q
        self.vm = v
        self.qdd = qdd
        self.i = i
        self.integ = integ if bridge == 1 else 0.0
        self.voltage = u
        self.i_meas = im
        self.pos_est = pe
        self.vel_est = ve
        self.hand_torque = tau_h if hand is not None else 0.0
        self.hand_peak = hand_peak
        self.friction_torque = F
        self.z_pre = z
        self.acc_i_meas += acc_im
        self.acc_n += n
        self.acc_u_bridge += acc_u
        self.acc_i_bridge += acc_im
        self.acc_n_bridge += n
        self.saturated_substeps += n_sat
        # winding heat: C·dT/dt = i²·R − (T − T_amb)/R_th, over the chunk
        tn = n * dt
        heat = acc_i2 * dt * self.R
        loss = (self.temperature - p.ambient_C) / p.thermal_resistance_K_W * tn
        self.temperature += (heat - loss) / p.heat_capacity_J_K
        self._resistance()

    # --- what the drive reads ----------------------------------------------------------------
    @property
    def position_measured(self) -> float:
        """Encoder position [rad at the link], quantised to counts. The encoder sits on the
        motor, so a compliant gear's wind-up and backlash are invisible to it."""
        if self.encoder_stuck_at is not None:
            return self.encoder_stuck_at
        cnt = self.p.encoder_cpr * self.p.gear_ratio / (2.0 * math.pi)
        return math.floor(self.qm * cnt) / cnt

    def take_bridge_means(self) -> tuple[float, float]:
        """Mean bridge voltage [V] and Hall current [A] since the last call (the Bridge frame)."""
        n = self.acc_n_bridge
        if n == 0:
            return self.voltage, self.i_meas
        out = (self.acc_u_bridge / n, self.acc_i_bridge / n)
        self.acc_u_bridge = self.acc_i_bridge = 0.0
        self.acc_n_bridge = 0
        return out

    def take_mean_current(self) -> float:
        """Mean Hall current since the last call (the drive's reported current)."""
        if self.acc_n == 0:
            return self.i_meas
        m = self.acc_i_meas / self.acc_n
        self.acc_i_meas = 0.0
        self.acc_n = 0
        return m
