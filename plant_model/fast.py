"""The rigid plant's RK4 step with the model's parts written out in line.

DERIVED FROM ``plant_model/model.py``: every line below restates an ``EmlaModel`` part
(named in the comments) with the same floating-point operations in the same order, so
that ``make_rigid_advance(model)`` gives, for the count it returns, exactly the result of
``integrators.rk4_steps`` over ``EmlaModel.rhs`` (``tests/test_plant_reference.py``
holds the two equal to the last bit).  It exists only for speed (no function calls, no
tuples inside the four stages); a change of the equations is made in ``model.py`` first,
then here, and the test says whether the two still agree.
"""

from __future__ import annotations

import math

# the adaptive sub-step rule's constants (docs/plant.md, "Integration")
# the inverter dead time's U_dt i / sqrt(|i|^2 + i_deadtime^2) bends within a few
# i_deadtime of zero current; a step that may reach that zone (radius DEADTIME_ZONE
# i_deadtime) takes sub-steps that move the current by at most DEADTIME_STEP i_deadtime
DEADTIME_ZONE = 3.0
DEADTIME_STEP = 2.0
# ... but not shorter than this [s]: a zone crossed faster than that is a kink whose
# error is set by the sub-step length, not by resolving the crossing
DEADTIME_MIN_SUBSTEP = 1.0e-3 / 3.0
# ... and keeps h (R_s + U_dt / sqrt(|i|^2 + i_deadtime^2)) / min(L_d, L_q) at most this
# (near zero current the dead time acts like a resistance of up to U_dt / i_deadtime)
MAX_ELECTRICAL_HL = 0.3


def make_rigid_advance(model):
    """advance(iq, lam, x, v, u_q, u_d, F_L, t0, H, n, n_max) -> (iq, lam, x, v, n):
    RK4 sub-steps of the rigid model (flux-linkage form, ``model.EmlaModel``) over
    [t0, t0 + H], at least ``n`` and at most ``n_max`` of them.

    The dead-time rule (with dead time on): after the first stage, when the current
    change it predicts over the step, dI = (|di_q/dt| + |dlam_d/dt| / L_d) H, could reach
    the dead-time zone (|(i_q, i_d0)| < DEADTIME_ZONE i_deadtime + dI), the step takes
    enough sub-steps that each moves the current by at most DEADTIME_STEP i_deadtime and
    that h (R_s + U_dt / |i|_s) / min(L_d, L_q) <= MAX_ELECTRICAL_HL, with |i|_s the
    dead time's smoothed current magnitude.  The first stage does not depend on the
    sub-step size, so it is computed once either way.
    """
    m = model
    if m.compliant:
        raise ValueError("the inlined RK4 step is for the rigid model")
    cos, sin, sqrt, tanh, exp = math.cos, math.sin, math.sqrt, math.tanh, math.exp
    harm = m.harmonics
    pc6, h0, h1, h2c, g1, g2 = m.pc6, m.h0, m.h1, m.h2, m.g1, m.g2
    psi = m.psi
    Ld, Lq, R, pc, k15p = m.L_d, m.L_q, m.R, m.pc, m.k15p
    supply_on = m.supply_on
    a_dc, w_dc, u_max = m.a_dc, m.w_dc, m.u_max
    U_dt, i0sq = m.U_dt, m.i0sq
    inv_vs, c, c_a, c_b = m.inv_vs, m.c, m.c_a, m.c_b
    Fc_c, dF_c, m_inv_vst2, Bv = m.Fc_c, m.dF_c, m.m_inv_vst2, m.Bv
    stick, v_stick, Fs_c, Jk = m.stiction, m.v_stick, m.Fs_c, m.Jk
    k_env, I_eq = m.k_env, m.I_eq
    rule = supply_on and U_dt > 0.0
    i0 = m.P.i_deadtime
    zone = DEADTIME_ZONE * i0
    inv_step = 1.0 / (DEADTIME_STEP * i0) if rule else 0.0
    inv_min = 1.0 / DEADTIME_MIN_SUBSTEP
    inv_hl = 1.0 / (min(Ld, Lq) * MAX_ELECTRICAL_HL)

    def advance(iq, lam, x, v, u_q, u_d, F_L, t0, H, n, n_max, harm=harm, pc6=pc6, h0=h0,
                h1=h1, h2c=h2c, g1=g1, g2=g2, psi=psi, Ld=Ld, Lq=Lq, R=R, pc=pc, k15p=k15p,
                supply_on=supply_on, a_dc=a_dc, w_dc=w_dc, u_max=u_max, U_dt=U_dt,
                i0sq=i0sq, inv_vs=inv_vs, c=c, c_a=c_a, c_b=c_b, Fc_c=Fc_c, dF_c=dF_c,
                m_inv_vst2=m_inv_vst2, Bv=Bv, k_env=k_env, I_eq=I_eq, cos=cos, sin=sin,
                sqrt=sqrt, tanh=tanh, exp=exp, load_const=not k_env, stick=stick,
                smooth=not stick, v_stick=v_stick, Fs_c=Fs_c, Jk=Jk):
        # (the constants are bound as defaults: local-variable access)
        t = t0
        if load_const:
            # rigid without an environment spring: the screw carries F_L all step, and
            # (-tau_t) sv (c_a - c_b sv) = tau_abs sv (c_a + c_bs sv), the same floats
            tau_t0 = F_L / c
            if tau_t0 >= 0.0:
                tau_abs = tau_t0
                c_bs = c_b
            else:
                tau_abs = -tau_t0
                c_bs = -c_b
            # EmlaModel.stuck's breakaway band, constant over the step
            hi0 = tau_abs * (c_a + c_bs) + Fs_c
            lo0 = -(tau_abs * (c_a - c_bs) + Fs_c)
        else:
            tau_t0 = tau_abs = c_bs = hi0 = lo0 = 0.0
        # EmlaModel.supply: s(t) = 1 + a_dc sin(w_dc t) at the stage times
        s1 = 1.0 + a_dc * sin(w_dc * t) if supply_on else 1.0
        # stage 1: EmlaModel.rates at (t, iq, lam, x, v)
        # flux
        if harm:
            a6_1 = pc6 * x
            c6_1 = cos(a6_1)
            s6_1 = sin(a6_1)
            psi_t_1 = h0 + c6_1 * (h1 + h2c * c6_1)
            psi_hp_1 = s6_1 * (g1 + g2 * c6_1)
        else:
            psi_t_1 = psi
            psi_hp_1 = 0.0
        # currents
        i_d_1 = (lam - psi_t_1) / Ld
        id0_1 = (lam - psi) / Ld
        # inverter (deadtime)
        if supply_on:
            K_1 = U_dt / sqrt(iq * iq + id0_1 * id0_1 + i0sq)
            uq_1 = u_q * s1 - K_1 * iq
            ud_1 = u_d * s1 - K_1 * id0_1
            ulim_1 = u_max * s1
        else:
            K_1 = 0.0
            uq_1 = u_q
            ud_1 = u_d
            ulim_1 = u_max
        mag2_1 = uq_1 * uq_1 + ud_1 * ud_1
        if mag2_1 > ulim_1 * ulim_1:
            kq_1 = ulim_1 / sqrt(mag2_1)
            uq_1 *= kq_1
            ud_1 *= kq_1
        # electrical
        we_1 = pc * v
        a1 = (uq_1 - R * iq - we_1 * lam) / Lq
        b1 = ud_1 - R * i_d_1 + we_1 * Lq * iq
        # torque
        tau_1 = k15p * (lam * iq + (psi_hp_1 - Lq * iq) * i_d_1)
        # screw_force (rigid), net_torque with screw_loss and friction
        if stick and -v_stick < v < v_stick:
            # EmlaModel.stuck: the static torque, limited to the breakaway band
            if load_const:
                tau_t_1 = tau_t0
                hi_1 = hi0
                lo_1 = lo0
            else:
                tau_t_1 = (F_L + k_env * x) / c
                if tau_t_1 >= 0.0:
                    hi_1 = tau_t_1 * (c_a + c_b) + Fs_c
                    lo_1 = -(tau_t_1 * (c_a - c_b) + Fs_c)
                else:
                    hi_1 = -tau_t_1 * (c_a - c_b) + Fs_c
                    lo_1 = -(-tau_t_1 * (c_a + c_b) + Fs_c)
            drv_1 = tau_1 - tau_t_1
            need_1 = drv_1 + Jk * v
            if need_1 > hi_1:
                tau_net_1 = drv_1 - hi_1
            elif need_1 < lo_1:
                tau_net_1 = drv_1 - lo_1
            else:
                tau_net_1 = -Jk * v
        else:
            sv_1 = tanh(v * inv_vs) if smooth else (1.0 if v > 0.0 else -1.0)
            if load_const:  # tau_t and its sign split from the step's start
                tau_t_1 = tau_t0
                loss_1 = tau_abs * sv_1 * (c_a + c_bs * sv_1)
            else:
                tau_t_1 = (F_L + k_env * x) / c
                if tau_t_1 >= 0.0:
                    loss_1 = tau_t_1 * sv_1 * (c_a + c_b * sv_1)
                else:
                    loss_1 = -tau_t_1 * sv_1 * (c_a - c_b * sv_1)
            tau_net_1 = tau_1 - tau_t_1 - loss_1 - (
                (Fc_c + dF_c * exp(m_inv_vst2 * v * v)) * sv_1 + Bv * v)
        # mechanics (rigid)
        d1 = tau_net_1 / I_eq
        if rule:
            dI = (abs(a1) + abs(b1) / Ld) * H
            r = zone + dI
            if iq * iq + id0_1 * id0_1 < r * r:
                # the current change per sub-step, for sub-steps down to the floor
                k = int(dI * inv_step) + 1
                k_max = int(H * inv_min + 0.5)
                if k > k_max:
                    k = k_max
                # h (R_s + the dead time's resistance K) / L per sub-step
                k2 = int((R + K_1) * H * inv_hl) + 1
                if k2 > k:
                    k = k2
                if k > n:
                    n = k if k < n_max else n_max
        h = H / n
        h2 = 0.5 * h
        h6 = h / 6.0
        j = 0
        while True:
            th = t + h2
            s2 = 1.0 + a_dc * sin(w_dc * th) if supply_on else 1.0
            iq2 = iq + h2 * a1
            lam2 = lam + h2 * b1
            x2 = x + h2 * v
            v2 = v + h2 * d1
            # stage 2
            # flux
            if harm:
                a6_2 = pc6 * x2
                c6_2 = cos(a6_2)
                s6_2 = sin(a6_2)
                psi_t_2 = h0 + c6_2 * (h1 + h2c * c6_2)
                psi_hp_2 = s6_2 * (g1 + g2 * c6_2)
            else:
                psi_t_2 = psi
                psi_hp_2 = 0.0
            # currents
            i_d_2 = (lam2 - psi_t_2) / Ld
            id0_2 = (lam2 - psi) / Ld
            # inverter (deadtime)
            if supply_on:
                K_2 = U_dt / sqrt(iq2 * iq2 + id0_2 * id0_2 + i0sq)
                uq_2 = u_q * s2 - K_2 * iq2
                ud_2 = u_d * s2 - K_2 * id0_2
                ulim_2 = u_max * s2
            else:
                K_2 = 0.0
                uq_2 = u_q
                ud_2 = u_d
                ulim_2 = u_max
            mag2_2 = uq_2 * uq_2 + ud_2 * ud_2
            if mag2_2 > ulim_2 * ulim_2:
                kq_2 = ulim_2 / sqrt(mag2_2)
                uq_2 *= kq_2
                ud_2 *= kq_2
            # electrical
            we_2 = pc * v2
            a2 = (uq_2 - R * iq2 - we_2 * lam2) / Lq
            b2 = ud_2 - R * i_d_2 + we_2 * Lq * iq2
            # torque
            tau_2 = k15p * (lam2 * iq2 + (psi_hp_2 - Lq * iq2) * i_d_2)
            # screw_force (rigid), net_torque with screw_loss and friction
            if stick and -v_stick < v2 < v_stick:
                # EmlaModel.stuck: the static torque, limited to the breakaway band
                if load_const:
                    tau_t_2 = tau_t0
                    hi_2 = hi0
                    lo_2 = lo0
                else:
                    tau_t_2 = (F_L + k_env * x2) / c
                    if tau_t_2 >= 0.0:
                        hi_2 = tau_t_2 * (c_a + c_b) + Fs_c
                        lo_2 = -(tau_t_2 * (c_a - c_b) + Fs_c)
                    else:
                        hi_2 = -tau_t_2 * (c_a - c_b) + Fs_c
                        lo_2 = -(-tau_t_2 * (c_a + c_b) + Fs_c)
                drv_2 = tau_2 - tau_t_2
                need_2 = drv_2 + Jk * v2
                if need_2 > hi_2:
                    tau_net_2 = drv_2 - hi_2
                elif need_2 < lo_2:
                    tau_net_2 = drv_2 - lo_2
                else:
                    tau_net_2 = -Jk * v2
            else:
                sv_2 = tanh(v2 * inv_vs) if smooth else (1.0 if v2 > 0.0 else -1.0)
                if load_const:  # tau_t and its sign split from the step's start
                    tau_t_2 = tau_t0
                    loss_2 = tau_abs * sv_2 * (c_a + c_bs * sv_2)
                else:
                    tau_t_2 = (F_L + k_env * x2) / c
                    if tau_t_2 >= 0.0:
                        loss_2 = tau_t_2 * sv_2 * (c_a + c_b * sv_2)
                    else:
                        loss_2 = -tau_t_2 * sv_2 * (c_a - c_b * sv_2)
                tau_net_2 = tau_2 - tau_t_2 - loss_2 - (
                    (Fc_c + dF_c * exp(m_inv_vst2 * v2 * v2)) * sv_2 + Bv * v2)
            # mechanics (rigid)
            d2 = tau_net_2 / I_eq
            iq3 = iq + h2 * a2
            lam3 = lam + h2 * b2
            x3 = x + h2 * v2
            v3 = v + h2 * d2
            # stage 3 (the time of stage 2)
            # flux
            if harm:
                a6_3 = pc6 * x3
                c6_3 = cos(a6_3)
                s6_3 = sin(a6_3)
                psi_t_3 = h0 + c6_3 * (h1 + h2c * c6_3)
                psi_hp_3 = s6_3 * (g1 + g2 * c6_3)
            else:
                psi_t_3 = psi
                psi_hp_3 = 0.0
            # currents
            i_d_3 = (lam3 - psi_t_3) / Ld
            id0_3 = (lam3 - psi) / Ld
            # inverter (deadtime)
            if supply_on:
                K_3 = U_dt / sqrt(iq3 * iq3 + id0_3 * id0_3 + i0sq)
                uq_3 = u_q * s2 - K_3 * iq3
                ud_3 = u_d * s2 - K_3 * id0_3
                ulim_3 = u_max * s2
            else:
                K_3 = 0.0
                uq_3 = u_q
                ud_3 = u_d
                ulim_3 = u_max
            mag2_3 = uq_3 * uq_3 + ud_3 * ud_3
            if mag2_3 > ulim_3 * ulim_3:
                kq_3 = ulim_3 / sqrt(mag2_3)
                uq_3 *= kq_3
                ud_3 *= kq_3
            # electrical
            we_3 = pc * v3
            a3 = (uq_3 - R * iq3 - we_3 * lam3) / Lq
            b3 = ud_3 - R * i_d_3 + we_3 * Lq * iq3
            # torque
            tau_3 = k15p * (lam3 * iq3 + (psi_hp_3 - Lq * iq3) * i_d_3)
            # screw_force (rigid), net_torque with screw_loss and friction
            if stick and -v_stick < v3 < v_stick:
                # EmlaModel.stuck: the static torque, limited to the breakaway band
                if load_const:
                    tau_t_3 = tau_t0
                    hi_3 = hi0
                    lo_3 = lo0
                else:
                    tau_t_3 = (F_L + k_env * x3) / c
                    if tau_t_3 >= 0.0:
                        hi_3 = tau_t_3 * (c_a + c_b) + Fs_c
                        lo_3 = -(tau_t_3 * (c_a - c_b) + Fs_c)
                    else:
                        hi_3 = -tau_t_3 * (c_a - c_b) + Fs_c
                        lo_3 = -(-tau_t_3 * (c_a + c_b) + Fs_c)
                drv_3 = tau_3 - tau_t_3
                need_3 = drv_3 + Jk * v3
                if need_3 > hi_3:
                    tau_net_3 = drv_3 - hi_3
                elif need_3 < lo_3:
                    tau_net_3 = drv_3 - lo_3
                else:
                    tau_net_3 = -Jk * v3
            else:
                sv_3 = tanh(v3 * inv_vs) if smooth else (1.0 if v3 > 0.0 else -1.0)
                if load_const:  # tau_t and its sign split from the step's start
                    tau_t_3 = tau_t0
                    loss_3 = tau_abs * sv_3 * (c_a + c_bs * sv_3)
                else:
                    tau_t_3 = (F_L + k_env * x3) / c
                    if tau_t_3 >= 0.0:
                        loss_3 = tau_t_3 * sv_3 * (c_a + c_b * sv_3)
                    else:
                        loss_3 = -tau_t_3 * sv_3 * (c_a - c_b * sv_3)
                tau_net_3 = tau_3 - tau_t_3 - loss_3 - (
                    (Fc_c + dF_c * exp(m_inv_vst2 * v3 * v3)) * sv_3 + Bv * v3)
            # mechanics (rigid)
            d3 = tau_net_3 / I_eq
            iq4 = iq + h * a3
            lam4 = lam + h * b3
            x4 = x + h * v3
            v4 = v + h * d3
            t4 = t + h
            s4 = 1.0 + a_dc * sin(w_dc * t4) if supply_on else 1.0
            # stage 4
            # flux
            if harm:
                a6_4 = pc6 * x4
                c6_4 = cos(a6_4)
                s6_4 = sin(a6_4)
                psi_t_4 = h0 + c6_4 * (h1 + h2c * c6_4)
                psi_hp_4 = s6_4 * (g1 + g2 * c6_4)
            else:
                psi_t_4 = psi
                psi_hp_4 = 0.0
            # currents
            i_d_4 = (lam4 - psi_t_4) / Ld
            id0_4 = (lam4 - psi) / Ld
            # inverter (deadtime)
            if supply_on:
                K_4 = U_dt / sqrt(iq4 * iq4 + id0_4 * id0_4 + i0sq)
                uq_4 = u_q * s4 - K_4 * iq4
                ud_4 = u_d * s4 - K_4 * id0_4
                ulim_4 = u_max * s4
            else:
                K_4 = 0.0
                uq_4 = u_q
                ud_4 = u_d
                ulim_4 = u_max
            mag2_4 = uq_4 * uq_4 + ud_4 * ud_4
            if mag2_4 > ulim_4 * ulim_4:
                kq_4 = ulim_4 / sqrt(mag2_4)
                uq_4 *= kq_4
                ud_4 *= kq_4
            # electrical
            we_4 = pc * v4
            a4 = (uq_4 - R * iq4 - we_4 * lam4) / Lq
            b4 = ud_4 - R * i_d_4 + we_4 * Lq * iq4
            # torque
            tau_4 = k15p * (lam4 * iq4 + (psi_hp_4 - Lq * iq4) * i_d_4)
            # screw_force (rigid), net_torque with screw_loss and friction
            if stick and -v_stick < v4 < v_stick:
                # EmlaModel.stuck: the static torque, limited to the breakaway band
                if load_const:
                    tau_t_4 = tau_t0
                    hi_4 = hi0
                    lo_4 = lo0
                else:
                    tau_t_4 = (F_L + k_env * x4) / c
                    if tau_t_4 >= 0.0:
                        hi_4 = tau_t_4 * (c_a + c_b) + Fs_c
                        lo_4 = -(tau_t_4 * (c_a - c_b) + Fs_c)
                    else:
                        hi_4 = -tau_t_4 * (c_a - c_b) + Fs_c
                        lo_4 = -(-tau_t_4 * (c_a + c_b) + Fs_c)
                drv_4 = tau_4 - tau_t_4
                need_4 = drv_4 + Jk * v4
                if need_4 > hi_4:
                    tau_net_4 = drv_4 - hi_4
                elif need_4 < lo_4:
                    tau_net_4 = drv_4 - lo_4
                else:
                    tau_net_4 = -Jk * v4
            else:
                sv_4 = tanh(v4 * inv_vs) if smooth else (1.0 if v4 > 0.0 else -1.0)
                if load_const:  # tau_t and its sign split from the step's start
                    tau_t_4 = tau_t0
                    loss_4 = tau_abs * sv_4 * (c_a + c_bs * sv_4)
                else:
                    tau_t_4 = (F_L + k_env * x4) / c
                    if tau_t_4 >= 0.0:
                        loss_4 = tau_t_4 * sv_4 * (c_a + c_b * sv_4)
                    else:
                        loss_4 = -tau_t_4 * sv_4 * (c_a - c_b * sv_4)
                tau_net_4 = tau_4 - tau_t_4 - loss_4 - (
                    (Fc_c + dF_c * exp(m_inv_vst2 * v4 * v4)) * sv_4 + Bv * v4)
            # mechanics (rigid)
            d4 = tau_net_4 / I_eq
            iq += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            lam += h6 * (b1 + 2.0 * (b2 + b3) + b4)
            x += h6 * (v + 2.0 * (v2 + v3) + v4)
            v += h6 * (d1 + 2.0 * (d2 + d3) + d4)
            j += 1
            if j == n:
                return iq, lam, x, v, n
            t = t0 + j * h
            s1 = 1.0 + a_dc * sin(w_dc * t) if supply_on else 1.0
            # stage 1 of the next sub-step
            # flux
            if harm:
                a6_1 = pc6 * x
                c6_1 = cos(a6_1)
                s6_1 = sin(a6_1)
                psi_t_1 = h0 + c6_1 * (h1 + h2c * c6_1)
                psi_hp_1 = s6_1 * (g1 + g2 * c6_1)
            else:
                psi_t_1 = psi
                psi_hp_1 = 0.0
            # currents
            i_d_1 = (lam - psi_t_1) / Ld
            id0_1 = (lam - psi) / Ld
            # inverter (deadtime)
            if supply_on:
                K_1 = U_dt / sqrt(iq * iq + id0_1 * id0_1 + i0sq)
                uq_1 = u_q * s1 - K_1 * iq
                ud_1 = u_d * s1 - K_1 * id0_1
                ulim_1 = u_max * s1
            else:
                K_1 = 0.0
                uq_1 = u_q
                ud_1 = u_d
                ulim_1 = u_max
            mag2_1 = uq_1 * uq_1 + ud_1 * ud_1
            if mag2_1 > ulim_1 * ulim_1:
                kq_1 = ulim_1 / sqrt(mag2_1)
                uq_1 *= kq_1
                ud_1 *= kq_1
            # electrical
            we_1 = pc * v
            a1 = (uq_1 - R * iq - we_1 * lam) / Lq
            b1 = ud_1 - R * i_d_1 + we_1 * Lq * iq
            # torque
            tau_1 = k15p * (lam * iq + (psi_hp_1 - Lq * iq) * i_d_1)
            # screw_force (rigid), net_torque with screw_loss and friction
            if stick and -v_stick < v < v_stick:
                # EmlaModel.stuck: the static torque, limited to the breakaway band
                tau_t_1 = (F_L + k_env * x) / c
                if tau_t_1 >= 0.0:
                    hi_1 = tau_t_1 * (c_a + c_b) + Fs_c
                    lo_1 = -(tau_t_1 * (c_a - c_b) + Fs_c)
                else:
                    hi_1 = -tau_t_1 * (c_a - c_b) + Fs_c
                    lo_1 = -(-tau_t_1 * (c_a + c_b) + Fs_c)
                drv_1 = tau_1 - tau_t_1
                need_1 = drv_1 + Jk * v
                if need_1 > hi_1:
                    tau_net_1 = drv_1 - hi_1
                elif need_1 < lo_1:
                    tau_net_1 = drv_1 - lo_1
                else:
                    tau_net_1 = -Jk * v
            else:
                F_t_1 = F_L + k_env * x
                sv_1 = tanh(v * inv_vs) if smooth else (1.0 if v > 0.0 else -1.0)
                tau_t_1 = F_t_1 / c
                if tau_t_1 >= 0.0:
                    loss_1 = tau_t_1 * sv_1 * (c_a + c_b * sv_1)
                else:
                    loss_1 = -tau_t_1 * sv_1 * (c_a - c_b * sv_1)
                tau_net_1 = tau_1 - tau_t_1 - loss_1 - (
                    (Fc_c + dF_c * exp(m_inv_vst2 * v * v)) * sv_1 + Bv * v)
            # mechanics (rigid)
            d1 = tau_net_1 / I_eq

    return advance


def make_flux(model):
    """x_m -> (psi, psi_pm h'): ``EmlaModel.flux`` with its constants bound as locals
    (the plant evaluates it once per step)."""
    if not model.harmonics:
        const = (model.psi, 0.0)
        return lambda x_m: const
    pc6, h0, h1, h2, g1, g2 = model.pc6, model.h0, model.h1, model.h2, model.g1, model.g2
    cos, sin = math.cos, math.sin

    def flux(x_m):
        a6 = pc6 * x_m
        c6 = cos(a6)
        s6 = sin(a6)
        return h0 + c6 * (h1 + h2 * c6), s6 * (g1 + g2 * c6)

    return flux


def make_inline_rhs(model):
    """f(t, y, u_q, u_d, F_L) -> dy/dt: ``EmlaModel.rhs`` written out in one function
    (no calls to the parts; the same operations in the same order), for the two-mass
    model's ``rk4_steps``.  ``tests/test_plant_reference.py`` holds it equal to
    ``EmlaModel.rhs`` to the bit."""
    m = model
    cos, sin, sqrt, tanh, exp = math.cos, math.sin, math.sqrt, math.tanh, math.exp
    harm = m.harmonics
    pc6, h0, h1, h2c, g1, g2 = m.pc6, m.h0, m.h1, m.h2, m.g1, m.g2
    psi, Ld, Lq, R, pc, k15p = m.psi, m.L_d, m.L_q, m.R, m.pc, m.k15p
    supply_on, a_dc, w_dc, u_max, U_dt, i0sq = (m.supply_on, m.a_dc, m.w_dc, m.u_max,
                                                m.U_dt, m.i0sq)
    inv_vs, c, c_a, c_b = m.inv_vs, m.c, m.c_a, m.c_b
    Fc_c, dF_c, m_inv_vst2, Bv = m.Fc_c, m.dF_c, m.m_inv_vst2, m.Bv
    k_env, I_eq, J1c, M, k_s, d_s = m.k_env, m.I_eq, m.J1c, m.M, m.k_s, m.d_s
    compliant = m.compliant
    stick, v_stick, Fs_c, Jk = m.stiction, m.v_stick, m.Fs_c, m.Jk
    smooth = not stick

    def f(t, y, u_q, u_d, F_L):
        iq = y[0]
        lam = y[1]
        xm = y[2]
        vm = y[3]
        # flux
        if harm:
            a6 = pc6 * xm
            c6 = cos(a6)
            s6 = sin(a6)
            psi_t = h0 + c6 * (h1 + h2c * c6)
            psi_hp = s6 * (g1 + g2 * c6)
        else:
            psi_t = psi
            psi_hp = 0.0
        # currents
        id_ = (lam - psi_t) / Ld
        id0 = (lam - psi) / Ld
        # supply, inverter (deadtime)
        if supply_on:
            s = 1.0 + a_dc * sin(w_dc * t)
            K = U_dt / sqrt(iq * iq + id0 * id0 + i0sq)
            uq = u_q * s - K * iq
            ud = u_d * s - K * id0
            ulim = u_max * s
        else:
            uq = u_q
            ud = u_d
            ulim = u_max
        mag2 = uq * uq + ud * ud
        if mag2 > ulim * ulim:
            kq = ulim / sqrt(mag2)
            uq *= kq
            ud *= kq
        # electrical
        we = pc * vm
        diq = (uq - R * iq - we * lam) / Lq
        dlam = ud - R * id_ + we * Lq * iq
        # torque
        tau = k15p * (lam * iq + (psi_hp - Lq * iq) * id_)
        # screw_force
        if compliant:
            x = y[4]
            v = y[5]
            F_t = k_s * (xm - x) + d_s * (vm - v)
        else:
            x = xm
            F_t = F_L + k_env * xm if k_env else F_L
        # net_torque with screw_loss and friction (stuck in the stick band)
        tau_t = F_t / c
        if stick and -v_stick < vm < v_stick:
            if tau_t >= 0.0:
                hi = tau_t * (c_a + c_b) + Fs_c
                lo = -(tau_t * (c_a - c_b) + Fs_c)
            else:
                hi = -tau_t * (c_a - c_b) + Fs_c
                lo = -(-tau_t * (c_a + c_b) + Fs_c)
            drv = tau - tau_t
            need = drv + Jk * vm
            if need > hi:
                tau_net = drv - hi
            elif need < lo:
                tau_net = drv - lo
            else:
                tau_net = -Jk * vm
        else:
            sv = tanh(vm * inv_vs) if smooth else (1.0 if vm > 0.0 else -1.0)
            if tau_t >= 0.0:
                loss = tau_t * sv * (c_a + c_b * sv)
            else:
                loss = -tau_t * sv * (c_a - c_b * sv)
            tau_net = tau - tau_t - loss - ((Fc_c + dF_c * exp(m_inv_vst2 * vm * vm)) * sv
                                            + Bv * vm)
        # mechanics
        if compliant:
            return (diq, dlam, vm, tau_net / J1c, v, (F_t - F_L - k_env * x) / M)
        return (diq, dlam, vm, tau_net / I_eq)

    return f
