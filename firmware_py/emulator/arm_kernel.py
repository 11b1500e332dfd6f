"""The arm's sub-step loop, compiled (numba): every joint's current loop, winding, Hall sensor,
friction effects, stick/slip and encoder, and the coupled acceleration from the rigid-body terms
of the chunk, (M + diag(N²·Jm + dt·∂F/∂q̇))·q̈ = τ − F − h + τ_ext.

A joint with a compliant gear (``gear_compliance``) is two bodies: the motor side (rotor N²·Jm,
the motor's torque, cogging, ripple, friction, brake, encoder) and the link (in M), joined by a
spring-damper with a dead zone (backlash). The spring acts at the step's start positions
(symplectic, as in ``JointPhysics``: an implicit spring would add numerical damping of
ω²·dt/2), its damper on the step's end velocities (stable on light wrist links); the motor
side's equation is eliminated into the link's row (a diagonal Schur complement), so the coupled
solve stays n×n. ``ArmPhysics`` refuses a gear mode too fast for the sub-step.

Why compiled: the sub-steps are sequential and a joint row is a handful of scalars, so numpy
over six joints spends its time in call overhead; the same arithmetic compiled runs the six
joints of a sub-step in about a microsecond. The equations are those of ``physics.JointPhysics``.
M and h = C(q,q̇)q̇ + g(q) come from Pinocchio once per chunk (1 ms at most) and are held over
its sub-steps; obstacle springs are linearised about the chunk's start (depth and its Jacobian).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# rows of the parameter matrix P (one column per joint)
(
    P_KTN,
    P_KBN,
    P_VBUS,
    P_KP,
    P_KIDT,
    P_INVR,
    P_AEL,
    P_GAIN,
    P_HOFF,
    P_LSB,
    P_CNT,
    P_PLLKP,
    P_PLLKI,
    P_ROTOR,
    P_FCPOS,
    P_FCNEG,
    P_VREG,
    P_BVPOS,
    P_BVNEG,
    P_STRIB,
    P_FS,
    P_VS,
    P_SEXP,
    P_MU,
    P_RCOS,
    P_RSIN,
    P_RORD,
    P_LIFTC,
    P_LIFTB,
    P_HSKNEE,
    P_HSGAIN,
    P_HSEXP,
    P_NVC2,
    P_NVC3,
    P_C1,
    P_C2,
    P_C3,
    P_C4,
    P_CX,
    P_CSP,
    P_CSN,
    P_CVREG,
    P_COULOMB,
    P_BRAKET,
    P_DAHL,
    P_XPRE,
    P_COMP,
    P_KG,
    P_CG,
    P_HB,
    P_ESTUCK,
    P_EVAL,
    P_FILMC,
    P_FILMIV,
    P_FILMP,
    N_P,
) = range(56)

# rows of the state matrix S; (S_Q, S_V) is the link, (S_QM, S_VM) the motor side of the gear
# in link radians (the same numbers unless the joint's gear is compliant)
(
    S_Q,
    S_V,
    S_QDD,
    S_I,
    S_INTEG,
    S_PE,
    S_VE,
    S_U,
    S_IM,
    S_ACCIM,
    S_ACCI2,
    S_F,
    S_NSAT,
    S_Z,
    S_QM,
    S_VM,
    N_S,
) = range(17)


@njit(cache=True, nogil=True)
def _solve(A: np.ndarray, b: np.ndarray, free: np.ndarray) -> np.ndarray:
    """x with x[~free] = 0 and A[free, free]·x[free] = b[free] (Gaussian elimination)."""
    n = b.shape[0]
    idx = np.empty(n, np.int64)
    m = 0
    for k in range(n):
        if free[k]:
            idx[m] = k
            m += 1
    a = np.empty((m, m + 1))
    for r in range(m):
        for c in range(m):
            a[r, c] = A[idx[r], idx[c]]
        a[r, m] = b[idx[r]]
    for c in range(m):
        piv = c
        best = abs(a[c, c])
        for r in range(c + 1, m):
            if abs(a[r, c]) > best:
                best = abs(a[r, c])
                piv = r
        if piv != c:
            for k in range(m + 1):
                tmp = a[c, k]
                a[c, k] = a[piv, k]
                a[piv, k] = tmp
        d = a[c, c]
        for r in range(c + 1, m):
            f = a[r, c] / d
            if f != 0.0:
                for k in range(c, m + 1):
                    a[r, k] -= f * a[c, k]
    x = np.zeros(n)
    for r in range(m - 1, -1, -1):
        s = a[r, m]
        for k in range(r + 1, m):
            s -= a[r, k] * x[idx[k]]
        x[idx[r]] = s / a[r, r]
    return x


@njit(cache=True, nogil=True)
def substeps(
    n: int,
    dt: float,
    S: np.ndarray,
    P: np.ndarray,
    noise: np.ndarray,
    M: np.ndarray,
    h: np.ndarray,
    g: np.ndarray,
    ext: np.ndarray,
    bridge: np.ndarray,
    i_cmd: np.ndarray,
    brake: np.ndarray,
    kc: np.ndarray,
    kv: np.ndarray,
    cog_a: np.ndarray,
    cog_h: np.ndarray,
    cog_ph: np.ndarray,
    obs_j: np.ndarray,
    obs_d0: np.ndarray,
    obs_k: np.ndarray,
    obs_c: np.ndarray,
    q0: np.ndarray,
    flags: np.ndarray,
) -> float:
    """Run n sub-steps in place on S; returns the largest obstacle force [N] on the way."""
    nj = S.shape[1]
    load_on = flags[0] != 0
    ripple_on = flags[1] != 0
    lift_on = flags[2] != 0
    hs_on = flags[3] != 0
    nv_on = flags[4] != 0
    curve_on = flags[5] != 0
    cog_on = flags[6] != 0
    comp_on = flags[7] != 0
    film_on = flags[8] != 0
    n_obs = obs_j.shape[0]
    tau = np.zeros(nj)
    F = np.zeros(nj)
    dF = np.zeros(nj)
    fst = np.zeros(nj)
    stick = np.zeros(nj, np.bool_)
    comp = np.zeros(nj, np.bool_)
    for k in range(nj):
        comp[k] = comp_on and P[P_COMP, k] != 0.0
    sp = np.zeros(nj)  # a compliant gear's torque at the step's start
    kap = np.zeros(nj)  # its damper's change per unit of (motor − link) acceleration
    A = np.empty((nj, nj))
    rhs = np.empty(nj)
    rbase = np.empty(nj)
    free = np.ones(nj, np.bool_)  # a rigid joint, or a compliant joint's motor side, not stuck
    lfree = np.ones(nj, np.bool_)  # rows of the coupled solve
    ext_c = np.zeros(nj)
    f_max = 0.0
    for step in range(n):
        for k in range(nj):
            i = S[S_I, k]
            v = S[S_VM, k]  # the motor side: back-EMF, cogging, friction act there
            im = math.floor((P[P_GAIN, k] * i + P[P_HOFF, k] + noise[step, k]) / P[P_LSB, k] + 0.5)
            im *= P[P_LSB, k]
            S[S_IM, k] = im
            S[S_ACCIM, k] += im
            emf = P[P_KBN, k] * v
            vbus = P[P_VBUS, k]
            b = bridge[k]
            if b == 1:
                err = i_cmd[k] - im
                u = S[S_INTEG, k] + P[P_KP, k] * err
                if u > vbus:
                    u = vbus
                    S[S_NSAT, k] += 1.0
                    if err < 0.0:
                        S[S_INTEG, k] += P[P_KIDT, k] * err
                elif u < -vbus:
                    u = -vbus
                    S[S_NSAT, k] += 1.0
                    if err > 0.0:
                        S[S_INTEG, k] += P[P_KIDT, k] * err
                else:
                    S[S_INTEG, k] += P[P_KIDT, k] * err
                i_inf = (u - emf) * P[P_INVR, k]
                i = i_inf + (i - i_inf) * P[P_AEL, k]
            elif b == 2:
                u = 0.0
                i_inf = -emf * P[P_INVR, k]
                i = i_inf + (i - i_inf) * P[P_AEL, k]
            elif emf > vbus or emf < -vbus:
                u = vbus if emf > 0.0 else -vbus
                i_inf = (u - emf) * P[P_INVR, k]
                i = i_inf + (i - i_inf) * P[P_AEL, k]
                if i * emf > 0.0:
                    i = 0.0
            else:
                u = 0.0
                i = 0.0
            S[S_U, k] = u
            S[S_I, k] = i
            S[S_ACCI2, k] += i * i
            q = S[S_QM, k]
            t = P[P_KTN, k] * i
            if cog_on:
                for c in range(cog_a.shape[1]):
                    t += cog_a[k, c] * math.sin(cog_h[k, c] * q + cog_ph[k, c])
            tau_t = 0.0
            if comp[k]:
                # gear mesh: stiffness and damping outside a dead zone of ± half the backlash
                e = q - S[S_Q, k]
                dv = v - S[S_V, k]
                hb = P[P_HB, k]
                if e > hb or e < -hb:
                    e = e - hb if e > hb else e + hb
                    tau_t = P[P_KG, k] * e + P[P_CG, k] * dv
                    sp[k] = tau_t
                    kap[k] = P[P_CG, k] * dt
                else:
                    sp[k] = 0.0
                    kap[k] = 0.0
            elif load_on or ripple_on:
                tau_t = t - P[P_ROTOR, k] * S[S_QDD, k]
            if ripple_on:
                wq = P[P_RORD, k] * q
                t += tau_t * (P[P_RCOS, k] * math.cos(wq) + P[P_RSIN, k] * math.sin(wq))
            tau[k] = t
            # friction: a kinetic level fc that opposes the motion as a true step (sign(v),
            # stick at v = 0), plus the parts that grow with speed (as JointPhysics)
            moving_pos = v > 0.0 or (v == 0.0 and t >= 0.0)
            if moving_pos:
                fc = P[P_FCPOS, k] * kc[k]
                bv = P[P_BVPOS, k] * kv[k]
                csc = P[P_CSP, k] * kc[k]
            else:
                fc = P[P_FCNEG, k] * kc[k]
                bv = P[P_BVNEG, k] * kv[k]
                csc = P[P_CSN, k] * kc[k]
            if load_on:
                fc += P[P_MU, k] * abs(tau_t)
            f = bv * v
            df = bv
            av = abs(v)
            if lift_on and (g[k] > 0.0 if moving_pos else g[k] < 0.0):
                fc += P[P_LIFTC, k] * kc[k]
                f += P[P_LIFTB, k] * kv[k] * v
                df += P[P_LIFTB, k] * kv[k]
            if hs_on and av > P[P_HSKNEE, k]:
                knee = P[P_HSKNEE, k]
                r = (av - knee) / knee
                extra = P[P_HSGAIN, k] * r ** P[P_HSEXP, k]
                f += extra if v > 0.0 else -extra
                df += P[P_HSGAIN, k] * P[P_HSEXP, k] * r ** (P[P_HSEXP, k] - 1.0) / knee
            if nv_on:
                c2 = P[P_NVC2, k] * kv[k]
                c3 = P[P_NVC3, k] * kv[k]
                f += (c2 * av + c3 * v * v) * v
                df += 2.0 * c2 * av + 3.0 * c3 * v * v
            if film_on and av > 0.0:
                # a lubricant film's drag, (|v|/v_ref)^power; its slope capped near rest
                xf = av * P[P_FILMIV, k]
                c = P[P_FILMC, k] * kv[k]
                extra = c * xf ** P[P_FILMP, k]
                f += extra if v > 0.0 else -extra
                df += P[P_FILMP, k] * c * max(xf, 1e-4) ** (P[P_FILMP, k] - 1.0) * P[P_FILMIV, k]
            if curve_on:
                x = av * P[P_CX, k]
                fc += csc * (((P[P_C1, k] * x + P[P_C2, k]) * x + P[P_C3, k]) * x + P[P_C4, k])
            if P[P_DAHL, k] != 0.0 and not brake[k]:
                # pre-sliding (Dahl): the level is reached over a pre-sliding distance
                z = S[S_Z, k]
                dq = dt * v
                inv_x = 1.0 / P[P_XPRE, k]
                if dq > 0.0:
                    z = 1.0 - (1.0 - z) * math.exp(-dq * inv_x)
                elif dq < 0.0:
                    z = -1.0 + (1.0 + z) * math.exp(dq * inv_x)
                S[S_Z, k] = z
                f += fc * z
                df += fc * (1.0 - (z if v >= 0.0 else -z)) * inv_x * dt
                stick[k] = False
                free[k] = True
            else:
                # stick/slip: Coulomb (stiction at the kinetic level), Stribeck, the brake
                stick[k] = True
                if brake[k]:
                    fst[k] = P[P_BRAKET, k] + fc
                else:
                    fs = P[P_FS, k] * kc[k] if P[P_STRIB, k] != 0.0 else 0.0
                    fst[k] = fs if fs > fc else fc
                free[k] = v != 0.0
                if v != 0.0:
                    if brake[k]:
                        fk = fst[k]
                    elif P[P_STRIB, k] != 0.0:
                        fk = fc + (fst[k] - fc) * math.exp(-((av / P[P_VS, k]) ** P[P_SEXP, k]))
                    else:
                        fk = fc
                    f += fk if v > 0.0 else -fk
            F[k] = f
            dF[k] = df
        # obstacle springs, linearised about the chunk's start
        for k in range(nj):
            ext_c[k] = ext[k]
        for o in range(n_obs):
            depth = obs_d0[o]
            rate = 0.0
            for k in range(nj):
                depth -= obs_j[o, k] * (S[S_Q, k] - q0[k])
                rate -= obs_j[o, k] * S[S_V, k]
            if depth > 0.0:
                fo = obs_k[o] * depth + obs_c[o] * rate
                if fo > 0.0:
                    if fo > f_max:
                        f_max = fo
                    for k in range(nj):
                        ext_c[k] += obs_j[o, k] * fo
        for r in range(nj):
            for c in range(nj):
                A[r, c] = M[r, c]
            if comp[r]:
                rbase[r] = sp[r] - h[r] + ext_c[r]  # the link, driven by the gear's spring
                lfree[r] = True
            else:
                A[r, r] += P[P_ROTOR, r] + dt * dF[r]
                rhs[r] = tau[r] - F[r] - h[r] + ext_c[r]
                lfree[r] = free[r]
        # stuck joints (or stuck motor sides): held while the friction they need stays within
        # the static level; a free motor side of a compliant gear is eliminated into its link
        # row: (Jr + dt·dF + κ)·b = τ − F − s + κ·a
        for _ in range(nj + 1):
            for r in range(nj):
                if comp[r]:
                    if free[r]:
                        jm = P[P_ROTOR, r] + dt * dF[r]
                        d = jm + kap[r]
                        A[r, r] = M[r, r] + kap[r] * jm / d
                        rhs[r] = rbase[r] + kap[r] * (tau[r] - F[r] - sp[r]) / d
                    else:
                        A[r, r] = M[r, r] + kap[r]
                        rhs[r] = rbase[r]
            a = _solve(A, rhs, lfree)
            released = False
            for k in range(nj):
                if free[k]:
                    continue
                if comp[k]:
                    need = tau[k] - F[k] - sp[k] + kap[k] * a[k]
                else:
                    need = rhs[k]
                    for c in range(nj):
                        need -= A[k, c] * a[c]
                if abs(need) > fst[k]:
                    free[k] = True
                    lfree[k] = True
                    sgn = 1.0 if need > 0.0 else -1.0
                    F[k] += sgn * fst[k]
                    if not comp[k]:
                        rhs[k] -= sgn * fst[k]
                    released = True
            if not released:
                for k in range(nj):
                    if not free[k]:
                        if comp[k]:
                            need = tau[k] - F[k] - sp[k] + kap[k] * a[k]
                        else:
                            need = rhs[k]
                            for c in range(nj):
                                need -= A[k, c] * a[c]
                        F[k] += need  # the static friction that holds it
                break
        for k in range(nj):
            v = S[S_V, k]
            v_new = v + dt * a[k]
            if comp[k]:
                # the link follows the solve; the motor side its own equation
                S[S_QDD, k] = a[k]
                S[S_V, k] = v_new
                S[S_Q, k] += dt * v_new
                vm = S[S_VM, k]
                vm_new = 0.0
                if free[k]:
                    jm = P[P_ROTOR, k] + dt * dF[k]
                    bm = (tau[k] - F[k] - sp[k] + kap[k] * a[k]) / (jm + kap[k])
                    vm_new = vm + dt * bm
                    if stick[k] and vm_new * vm < 0.0:
                        vm_new = 0.0  # crossed zero: stuck until the torque breaks it free
                S[S_VM, k] = vm_new
                q = S[S_QM, k] + dt * vm_new
                S[S_QM, k] = q
            else:
                if not free[k]:
                    v_new = 0.0
                elif stick[k] and v_new * v < 0.0:
                    v_new = 0.0  # crossed zero: stuck until the torque breaks it free
                S[S_QDD, k] = (v_new - v) / dt
                S[S_V, k] = v_new
                q = S[S_Q, k] + dt * v_new
                S[S_Q, k] = q
                S[S_VM, k] = v_new
                S[S_QM, k] = q
            # the encoder on the motor shaft (or its stuck reading), the drive's tracking loop
            if P[P_ESTUCK, k] != 0.0:
                pm = P[P_EVAL, k]
            else:
                pm = math.floor(q * P[P_CNT, k]) / P[P_CNT, k]
            pe = S[S_PE, k] + dt * S[S_VE, k]
            d = pm - pe
            S[S_PE, k] = pe + P[P_PLLKP, k] * d
            S[S_VE, k] += P[P_PLLKI, k] * d
            S[S_F, k] = F[k]
    return f_max
