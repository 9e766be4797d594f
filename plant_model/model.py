"""Model equations of the EMLA: PMSM dq electrics, transmission, friction, inverter.

Pure functions of (time, state, inputs); no integration, no randomness.  The solver
(``plant_model.integrators``) and the stepping object (``plant_model.plant``) are separate.

State vector
  rigid     (i_q, i_d, x_m, v_m)          x_m: rod position implied by the motor angle
  compliant (i_q, i_d, x_m, v_m, x, v)    x, v: rod position and velocity behind the screw

Inputs: commanded voltages u_q, u_d [V] (the per-step inverter noise already added) and the
load force F_L [N], positive pushing the rod inward (opposing positive x).

Equations (documented in docs/plant.md):
  theta_e = p c_RL x_m,  omega_e = p c_RL v_m
  inverter: u = Sat_circle(u_cmd * s(t) - U_dt i/|i|_s, s(t) U_dc/sqrt 3),
            s(t) = 1 + a_dc sin(2 pi f_dc t)
  flux:     psi(theta_e) = psi_pm (1 + h(theta_e)), h = r6 cos 6theta_e + r12 cos 12theta_e
  L_q di_q/dt = u_q - R_s i_q - omega_e (L_d i_d + psi(theta_e))
  L_d di_d/dt = u_d - R_s i_d + omega_e L_q i_q - omega_e psi_pm h'(theta_e)
  tau_m = 1.5 p (psi(theta_e) i_q + (L_d - L_q) i_d i_q + psi_pm h'(theta_e) i_d)
  transmitted torque tau_t = F_t / c_RL (F_t: force carried by the screw)
  mesh loss = |tau_t| s(v) (c_a + c_b sgn(tau_t) s(v)),   s(v) = tanh(v / v_smooth)
      -> tau_t / eta_drive needed when driving, tau_t * eta_back when back-driven
  rod friction F_f = (F_c + (F_s - F_c) exp(-(v/v_st)^2)) s(v) + b v
  rigid:     I_eq dv/dt = tau_m - B_m c v - tau_t - loss - F_f / c,  F_t = F_L + k_env x
  compliant: J_1 c dv_m/dt = tau_m - B_m c v_m - tau_t - loss - F_f(v_m)/c,
             F_t = k_s (x_m - x) + d_s (v_m - v);  M dv/dt = F_t - F_L - k_env x
"""

from __future__ import annotations

import math

from .parameters import EmlaParameters

TWO_PI = 2.0 * math.pi


def loss_coefficients(P: EmlaParameters) -> tuple[float, float]:
    """(c_a, c_b) of the direction-dependent mesh loss (see module docstring)."""
    c_drive = 1.0 / P.eta_drive - 1.0
    c_back = 1.0 - P.eta_back
    return 0.5 * (c_drive + c_back), 0.5 * (c_drive - c_back)


def make_rhs(P: EmlaParameters):
    """Right-hand side f(t, y, u_q, u_d, F_L) -> dy/dt (tuple) of the reference model.

    ``y`` is a sequence of 4 (rigid) or 6 (compliant) floats.  This is the readable
    reference implementation; ``plant_model.plant`` inlines the same algebra for speed and
    the tests hold the two against each other.
    """
    terms = make_terms(P)

    def f(t, y, u_q, u_d, F_L):
        return terms(t, y, u_q, u_d, F_L)[0]

    return f


def make_terms(P: EmlaParameters):
    """Function g(t, y, u_q, u_d, F_L) -> (dy, aux) with aux a dict of physical signals.

    Used by tests (energy balance) and outputs; the plant's hot loop uses the same
    algebra inlined in ``plant_model.plant``.
    """
    p = P.p
    c = P.c_RL
    pc = p * c
    psi = P.psi_pm
    R = P.R_s
    Ld = P.L_d
    Lq = P.L_q
    k15p = 1.5 * p
    umax = P.u_max
    harm = P.flux_harmonics
    r6 = P.ripple_6
    r12 = P.ripple_12
    supply = P.supply_disturbance
    a_dc = P.dc_ripple
    w_dc = TWO_PI * P.dc_ripple_freq
    U_dt = P.u_deadtime
    i0sq = P.i_deadtime ** 2
    c_a, c_b = loss_coefficients(P)
    vs = P.v_smooth
    Fc = P.F_coulomb
    dF = P.F_static - P.F_coulomb
    vst = P.v_stribeck
    b = P.b_visc
    Bm = P.B_m
    k_env = P.k_env
    I_eq = P.I_eq
    J1c = P.J_1 * c
    M = P.M_rod
    ks = P.k_screw
    ds = P.d_screw
    compliant = P.compliance

    def g(t, y, u_q, u_d, F_L):
        iq = y[0]
        id_ = y[1]
        xm = y[2]
        vm = y[3]
        if harm:
            th = pc * xm
            h = r6 * math.cos(6.0 * th) + r12 * math.cos(12.0 * th)
            hp = -6.0 * r6 * math.sin(6.0 * th) - 12.0 * r12 * math.sin(12.0 * th)
        else:
            h = 0.0
            hp = 0.0
        # inverter and supply; the dead-time error follows the fundamental current
        # (i_d without the flux-harmonic ripple psi h / L_d), whose sign sets the phases'
        if supply:
            s = 1.0 + a_dc * math.sin(w_dc * t)
            id0 = id_ + psi * h / Ld
            inorm = math.sqrt(iq * iq + id0 * id0 + i0sq)
            uq = u_q * s - U_dt * iq / inorm
            ud = u_d * s - U_dt * id0 / inorm
            ulim = umax * s
        else:
            uq = u_q
            ud = u_d
            ulim = umax
        mag2 = uq * uq + ud * ud
        if mag2 > ulim * ulim:
            k = ulim / math.sqrt(mag2)
            uq *= k
            ud *= k
        # PMSM electrics
        we = pc * vm
        psi_t = psi * (1.0 + h)
        diq = (uq - R * iq - we * (Ld * id_ + psi_t)) / Lq
        did = (ud - R * id_ + we * Lq * iq - we * psi * hp) / Ld
        tau = k15p * (psi_t * iq + (Ld - Lq) * id_ * iq + psi * hp * id_)
        # transmission
        sv = math.tanh(vm / vs)
        if compliant:
            x = y[4]
            v = y[5]
            F_t = ks * (xm - x) + ds * (vm - v)
        else:
            x = xm
            v = vm
            F_t = F_L + k_env * xm
        tau_t = F_t / c
        loss = abs(tau_t) * sv * (c_a + c_b * sv * (1.0 if tau_t >= 0.0 else -1.0))
        q = vm / vst
        F_f = (Fc + dF * math.exp(-q * q)) * sv + b * vm
        tau_net = tau - Bm * c * vm - tau_t - loss - F_f / c
        if compliant:
            dvm = tau_net / J1c
            dv = (F_t - F_L - k_env * x) / M
            dy = (diq, did, vm, dvm, v, dv)
        else:
            dy = (diq, did, vm, tau_net / I_eq)
        aux = {
            "u_q": uq, "u_d": ud, "tau_m": tau, "F_t": F_t, "tau_t": tau_t, "x": x, "v": v,
            # powers [W]
            "P_el": 1.5 * (uq * iq + ud * id_),
            "P_cu": 1.5 * R * (iq * iq + id_ * id_),
            "P_fric": (Bm * c * vm + loss + F_f / c) * c * vm
            + (ds * (vm - v) ** 2 if compliant else 0.0),
            "P_load": F_L * v,
            "P_mech": tau * c * vm,
        }
        return dy, aux

    return g


def stored_energy(P: EmlaParameters, y) -> dict:
    """Energies stored in the state [J]: kinetic, magnetic (dq inductances), springs."""
    c = P.c_RL
    iq, id_, xm, vm = y[0], y[1], y[2], y[3]
    W_mag = 0.75 * (P.L_d * id_ * id_ + P.L_q * iq * iq)
    if P.compliance:
        x, v = y[4], y[5]
        KE = 0.5 * P.J_1 * (c * vm) ** 2 + 0.5 * P.M_rod * v * v
        E_spring = 0.5 * P.k_screw * (xm - x) ** 2 + 0.5 * P.k_env * x * x
    else:
        KE = 0.5 * P.I_eq * c * vm * vm
        E_spring = 0.5 * P.k_env * xm * xm
    return {"KE": KE, "W_mag": W_mag, "E_spring": E_spring}


def equilibrium_state(P: EmlaParameters, x0: float, F_L: float = 0.0) -> tuple:
    """A state at rest at rod position x0, with the screw pre-deflected by the load."""
    if not P.compliance:
        return (0.0, 0.0, float(x0), 0.0)
    defl = (F_L + P.k_env * x0) / P.k_screw
    return (0.0, 0.0, float(x0) + defl, 0.0, float(x0), 0.0)
