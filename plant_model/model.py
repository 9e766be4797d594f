"""Model equations of the EMLA, written once, as the parts of the machine.

Pure functions of (time, state, inputs); no integration, no randomness.  The stepping
object (``plant_model.plant``) integrates exactly these parts with the integrator of
``plant_model.integrators``; the scipy reference of the tests integrates them too.

Parts (``EmlaModel`` methods; equations and derivations in docs/plant.md):

  inverter     ``supply``, ``deadtime``, ``inverter``: DC-link ripple
               s(t) = 1 + a_dc sin(2 pi f_dc t), dead-time error U_dt i0 / |i0|_s
               (i0 the fundamental current vector, |i0|_s = sqrt(|i0|^2 + i_deadtime^2)),
               limit |u_dq| <= s(t) U_dc / sqrt 3 (docs/plant.md, "Equations", Inverter).
               The per-step random voltage error is added by the plant before the step.
  PMSM         ``flux``: psi(theta_e) = psi_pm (1 + h(theta_e)),
               h = r6 cos 6 theta_e + r12 cos 12 theta_e, theta_e = p c_RL x_m;
               ``currents``: i_d from the d-axis flux linkage lam_d = L_d i_d + psi(theta_e);
               ``electrical``: the dq voltage equations (paper eq 1/3 with its errata
               corrected, docs/plant.md) in flux-linkage form,
                 L_q di_q/dt  = u_q - R_s i_q - omega_e lam_d
                 dlam_d/dt    = u_d - R_s i_d + omega_e L_q i_q,
               which is L_d di_d/dt = u_d - R_s i_d + omega_e L_q i_q - omega_e psi_pm h';
               ``torque``: tau_m = 1.5 p (psi i_q + (L_d - L_q) i_d i_q + psi_pm h' i_d)
               (paper eq 1 plus the harmonic terms).
  transmission ``screw_loss``: gearbox + ball-screw efficiency, direction dependent,
               loss = |tau_t| s(v) (c_a + c_b sgn(tau_t) s(v)), s(v) = tanh(v / v_smooth);
               ``friction``: rod friction F_f = (F_c + (F_s - F_c) exp(-(v/v_st)^2)) s(v)
               + b v; ``net_torque``: tau_m - B_m c v - tau_t - loss - F_f / c
               (paper eq 2/5, its signs corrected: docs/plant.md).  With ``stiction`` on, s(v) is
               sgn(v) outside the stick band |v| < v_stick, and inside it ``stuck``
               gives the net torque: the resistive torque that brings v to zero with
               time constant t_stick, limited to the static breakaway band
               [loss(tau_t, -1) - F_s / c, loss(tau_t, +1) + F_s / c] (a Karnopp stick
               band with a restoring term; docs/plant.md, "Stiction").
  compliance   ``screw_force``: F_t = k_s (x_m - x) + d_s (v_m - v) (two-mass option), or
               F_L + k_env x (rigid); ``mechanics``: the accelerations.
  sensors      ``quantize``: the 18-bit position sensor (noise is added by the plant).
  drive        ``fast.CurrentLoop`` (torque interface): the servo drive's discrete current
               controller at f_current, a PI per axis (i_d* = 0) with back-EMF and dq
               decoupling feedforward, the U_dc / sqrt 3 voltage limit (proportional
               scaling) and back-calculation anti-windup; ``current_gains``: the technical optimum
               Kp = L / (2 T_sum), Ki = R_s / (2 T_sum), T_sum = 1.5 / f_current
               (docs/plant.md, "Drive").  The plant applies each sample's voltage one
               period later.

State vector (flux-linkage form, what the plant integrates)
  rigid     (i_q, lam_d, x_m, v_m)          x_m: rod position implied by the motor angle
  compliant (i_q, lam_d, x_m, v_m, x, v)    x, v: rod position and velocity behind the screw
``make_rhs``/``make_terms`` give the same model in current form (i_q, i_d, ...), as the
reference tests and the energy balance use it.

Inputs: commanded voltages u_q, u_d [V] (the per-step inverter noise already added) and the
load force F_L [N], positive pushing the rod inward (opposing positive x).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from .fast import air_gap_torque, quantize
from .parameters import EmlaParameters

TWO_PI = 2.0 * math.pi

#: a right-hand side f(t, y, u_q, u_d, F_L) -> dy/dt
Rhs = Callable[[float, Sequence[float], float, float, float], tuple[float, ...]]
#: the applied voltages, the d-axis current, the air-gap torque, the screw force and
#: psi_pm h' that ``EmlaModel.rates`` forms on the way: (uq, ud, i_d, tau_m, F_t, psi_hp)
Signals = tuple[float, float, float, float, float, float]
#: g(t, y, u_q, u_d, F_L) -> (dy/dt, physical signals) of ``make_terms``
Terms = Callable[
    [float, Sequence[float], float, float, float], tuple[tuple[float, ...], dict[str, float]]
]

_cos = math.cos
_sin = math.sin
_sqrt = math.sqrt
_tanh = math.tanh
_exp = math.exp


def loss_coefficients(P: EmlaParameters) -> tuple[float, float]:
    """(c_a, c_b) of the direction-dependent mesh loss (docs/plant.md, Transmission)."""
    c_drive = 1.0 / P.eta_drive - 1.0
    c_back = 1.0 - P.eta_back
    return 0.5 * (c_drive + c_back), 0.5 * (c_drive - c_back)


class EmlaModel:
    """The EMLA's equations as named parts, with the parameter products formed once.

    Every method is a pure function of its arguments; ``rhs`` composes them into the
    right-hand side in flux-linkage form.
    """

    def __init__(self, P: EmlaParameters):
        self.P = P
        c = P.c_RL
        psi = P.psi_pm
        self.pc = P.p * c  # electrical rad per metre of rod
        self.psi = psi
        self.R = P.R_s
        self.L_d = P.L_d
        self.L_q = P.L_q
        self.k15p = 1.5 * P.p
        self.harmonics = bool(P.flux_harmonics)
        # psi_pm (1 + r6 cos 6th + r12 cos 12th) and its theta_e-derivative psi_pm h', with
        # cos 12th = 2 c6^2 - 1 and sin 12th = 2 s6 c6
        r6, r12 = P.ripple_6, P.ripple_12
        self.pc6 = 6.0 * self.pc
        self.h0 = psi * (1.0 - r12)
        self.h1 = psi * r6
        self.h2 = 2.0 * psi * r12
        self.g1 = -6.0 * psi * r6
        self.g2 = -24.0 * psi * r12
        self.supply_on = bool(P.supply_disturbance)
        self.a_dc = P.dc_ripple
        self.w_dc = TWO_PI * P.dc_ripple_freq
        self.u_max = P.u_max
        self.U_dt = P.u_deadtime
        self.i0sq = P.i_deadtime**2
        self.c_a, self.c_b = loss_coefficients(P)
        self.inv_vs = 1.0 / P.v_smooth
        self.c = c
        # rod friction and viscous terms as motor-side torques: F_f / c_RL + B_m c_RL v
        self.Fc_c = P.F_coulomb / c
        self.dF_c = (P.F_static - P.F_coulomb) / c
        self.m_inv_vst2 = -1.0 / (P.v_stribeck * P.v_stribeck)
        self.Bv = P.b_visc / c + P.B_m * c
        # stiction: the stick band |v| < v_stick, the breakaway F_s / c, and the restoring
        # torque per unit speed (motor-side inertia / t_stick) that stops a stuck rod
        self.stiction = bool(P.stiction)
        self.v_stick = P.v_stick
        self.Fs_c = P.F_static / c
        self.Jk = (P.J_1 * c if P.compliance else P.I_eq) / P.t_stick
        self.k_env = P.k_env
        self.I_eq = P.I_eq
        self.J1c = P.J_1 * c
        self.M = P.M_rod
        self.k_s = P.k_screw
        self.d_s = P.d_screw
        self.compliant = bool(P.compliance)
        self.gap = 0.5 * P.backlash  # half the play: the dead zone is |x_m - x| <= gap
        self.x_quantum = P.x_quantum
        self.x_kmax = (1 << int(P.x_bits)) - 1

    # --- PMSM ---------------------------------------------------------------
    def flux(self, x_m: float) -> tuple[float, float]:
        """(psi(theta_e), psi_pm h'(theta_e)) at motor-implied rod position x_m [Wb]
        (docs/plant.md, "Equations": the 6th and 12th flux harmonics)."""
        if not self.harmonics:
            return self.psi, 0.0
        a6 = self.pc6 * x_m
        c6 = _cos(a6)
        s6 = _sin(a6)
        return self.h0 + c6 * (self.h1 + self.h2 * c6), s6 * (self.g1 + self.g2 * c6)

    def currents(self, lam: float, psi_t: float) -> tuple[float, float]:
        """(i_d, i_d0): the d-axis current from lam_d = L_d i_d + psi(theta_e), and the
        fundamental current i_d0 = (lam_d - psi_pm) / L_d the dead time follows."""
        return (lam - psi_t) / self.L_d, (lam - self.psi) / self.L_d

    def electrical(
        self, uq: float, ud: float, iq: float, lam: float, id_: float, we: float
    ) -> tuple[float, float]:
        """(di_q/dt, dlam_d/dt) of the dq voltage equations at applied voltages uq, ud and
        electrical speed we = p c_RL v_m (paper eq 1/3, flux-linkage form)."""
        return ((uq - self.R * iq - we * lam) / self.L_q, ud - self.R * id_ + we * self.L_q * iq)

    def torque(self, iq: float, lam: float, id_: float, psi_hp: float) -> float:
        """Air-gap torque tau_m [N m]: 1.5 p (psi i_q + (L_d - L_q) i_d i_q + psi_pm h' i_d),
        written with lam_d = L_d i_d + psi."""
        return air_gap_torque(self.k15p, self.L_q, iq, lam, id_, psi_hp)

    # --- inverter -----------------------------------------------------------
    def supply(self, t: float) -> float:
        """DC-link ripple factor s(t) = 1 + a_dc sin(2 pi f_dc t)."""
        return 1.0 + self.a_dc * _sin(self.w_dc * t)

    def deadtime(self, iq: float, id0: float) -> float:
        """Dead-time conductance K = U_dt / |i0|_s [Ohm]: the voltage error is K i0."""
        return self.U_dt / _sqrt(iq * iq + id0 * id0 + self.i0sq)

    def inverter(
        self, u_q: float, u_d: float, s: float, iq: float, id0: float
    ) -> tuple[float, float]:
        """Applied voltages: commands scaled by s(t), less the dead-time error, limited
        to s(t) U_dc / sqrt 3 (direction kept)."""
        if self.supply_on:
            K = self.deadtime(iq, id0)
            uq = u_q * s - K * iq
            ud = u_d * s - K * id0
            ulim = self.u_max * s
        else:
            uq = u_q
            ud = u_d
            ulim = self.u_max
        mag2 = uq * uq + ud * ud
        if mag2 > ulim * ulim:
            k = ulim / _sqrt(mag2)
            uq *= k
            ud *= k
        return uq, ud

    # --- transmission -------------------------------------------------------
    def screw_loss(self, tau_t: float, sv: float) -> float:
        """Mesh loss of gearbox + screw [N m] at transmitted torque tau_t, s(v) = sv:
        tau_t / eta_drive needed when driving, tau_t eta_back when back-driven."""
        if tau_t >= 0.0:
            return tau_t * sv * (self.c_a + self.c_b * sv)
        return -tau_t * sv * (self.c_a - self.c_b * sv)

    def friction(self, vm: float, sv: float) -> float:
        """Rod friction and viscous losses as a motor-side torque [N m]:
        F_f(v) / c_RL + B_m c_RL v (Coulomb, Stribeck, viscous)."""
        return (self.Fc_c + self.dF_c * _exp(self.m_inv_vst2 * vm * vm)) * sv + self.Bv * vm

    def stuck(self, tau: float, tau_t: float, vm: float) -> float:
        """Net torque [N m] in the stick band |v| < v_stick (``stiction`` on).

        The friction and mesh loss together act as one static torque f: the value that
        gives dv/dt = -v / t_stick, f = tau_m - tau_t + (inertia / t_stick) v, as long as
        it lies in the breakaway band [lo, hi] = [loss(tau_t, -1) - F_s / c,
        loss(tau_t, +1) + F_s / c] (the sliding losses at s(v) = -+1 with the Stribeck
        peak); beyond it the rod breaks away with f at the band's edge."""
        if tau_t >= 0.0:
            ta = tau_t
            cbs = self.c_b
        else:
            ta = -tau_t
            cbs = -self.c_b
        hi = ta * (self.c_a + cbs) + self.Fs_c
        lo = -(ta * (self.c_a - cbs) + self.Fs_c)
        drive = tau - tau_t
        need = drive + self.Jk * vm
        if need > hi:
            return drive - hi
        if need < lo:
            return drive - lo
        return -self.Jk * vm

    def net_torque(self, tau: float, F_t: float, vm: float) -> float:
        """tau_m - tau_t - loss - friction [N m], tau_t = F_t / c_RL the load's torque."""
        tau_t = F_t / self.c
        if self.stiction:
            if -self.v_stick < vm < self.v_stick:
                return self.stuck(tau, tau_t, vm)
            sv = 1.0 if vm > 0.0 else -1.0
        else:
            sv = _tanh(vm * self.inv_vs)
        return tau - tau_t - self.screw_loss(tau_t, sv) - self.friction(vm, sv)

    # --- compliance and mechanics -------------------------------------------
    def screw_force(self, xm: float, vm: float, x: float, v: float, F_L: float) -> float:
        """Force the screw carries [N]: the spring-damper of the two-mass model (with
        backlash a dead zone: none within |x_m - x| <= gap, the spring's deflection beyond
        it), or (rigid) the load plus the environment spring."""
        if self.compliant:
            d = xm - x
            if self.gap:
                if d > self.gap:
                    d -= self.gap
                elif d < -self.gap:
                    d += self.gap
                else:
                    return 0.0
            return self.k_s * d + self.d_s * (vm - v)
        return F_L + self.k_env * xm if self.k_env else F_L

    def mechanics(self, tau_net: float, F_t: float, F_L: float, x: float) -> tuple[float, ...]:
        """(dv_m/dt,) rigid: I_eq dv/dt = tau_net; compliant: (dv_m/dt, dv/dt) with
        J_1 c dv_m/dt = tau_net, M dv/dt = F_t - F_L - k_env x."""
        if self.compliant:
            return tau_net / self.J1c, (F_t - F_L - self.k_env * x) / self.M
        return (tau_net / self.I_eq,)

    # --- the right-hand side ------------------------------------------------
    def rhs(
        self, t: float, y: Sequence[float], u_q: float, u_d: float, F_L: float
    ) -> tuple[float, ...]:
        """dy/dt in flux-linkage form, y = (i_q, lam_d, x_m, v_m[, x, v])."""
        return self.rates(t, y, u_q, u_d, F_L)[0]

    def rates(
        self, t: float, y: Sequence[float], u_q: float, u_d: float, F_L: float
    ) -> tuple[tuple[float, ...], Signals]:
        """(dy/dt, (uq, ud, i_d, tau_m, F_t, psi_hp)): the RHS and the signals on the way."""
        iq = y[0]
        lam = y[1]
        xm = y[2]
        vm = y[3]
        psi_t, psi_hp = self.flux(xm)
        id_, id0 = self.currents(lam, psi_t)
        s = self.supply(t) if self.supply_on else 1.0
        uq, ud = self.inverter(u_q, u_d, s, iq, id0)
        we = self.pc * vm
        diq, dlam = self.electrical(uq, ud, iq, lam, id_, we)
        tau = self.torque(iq, lam, id_, psi_hp)
        if self.compliant:
            x, v = y[4], y[5]
        else:
            x, v = xm, vm
        F_t = self.screw_force(xm, vm, x, v, F_L)
        acc = self.mechanics(self.net_torque(tau, F_t, vm), F_t, F_L, x)
        dy: tuple[float, ...]
        if self.compliant:
            dy = (diq, dlam, vm, acc[0], v, acc[1])
        else:
            dy = (diq, dlam, vm, acc[0])
        return dy, (uq, ud, id_, tau, F_t, psi_hp)

    # --- state forms --------------------------------------------------------
    def to_flux_form(self, y: Sequence[float]) -> list[float]:
        """(i_q, i_d, ...) -> (i_q, lam_d, ...)."""
        z = list(y)
        z[1] = self.L_d * y[1] + self.flux(y[2])[0]
        return z

    def to_current_form(self, z: Sequence[float]) -> list[float]:
        """(i_q, lam_d, ...) -> (i_q, i_d, ...)."""
        y = list(z)
        y[1] = self.currents(z[1], self.flux(z[2])[0])[0]
        return y

    # --- sensors ------------------------------------------------------------
    def quantize(self, x: float) -> float:
        """The position sensor's reading: round to x_range / 2^x_bits, clamped to range."""
        return quantize(x, self.x_quantum, self.x_kmax)


def current_gains(P: EmlaParameters) -> tuple[float, float, float, float]:
    """(kp_q, ki_q, kp_d, ki_d) of the drive's current PIs [V/A, V/(A s)].

    With ``current_gains_auto`` the technical optimum over the plant's own parameters
    (docs/plant.md, "Drive"): the PI zero Ki / Kp = R_s / L cancels the winding's pole, and
    Kp = L / (2 T_sum) with T_sum = 1.5 / f_current (one sample of computation delay plus
    half a sample of zero-order hold); otherwise the declared kp_q, ki_q, kp_d, ki_d."""
    if not P.current_gains_auto:
        return P.kp_q, P.ki_q, P.kp_d, P.ki_d
    t_sum = 1.5 / P.f_current
    return (
        P.L_q / (2.0 * t_sum),
        P.R_s / (2.0 * t_sum),
        P.L_d / (2.0 * t_sum),
        P.R_s / (2.0 * t_sum),
    )


def make_rhs(P: EmlaParameters) -> Rhs:
    """Right-hand side f(t, y, u_q, u_d, F_L) -> dy/dt (tuple) in current form,
    y = (i_q, i_d, x_m, v_m[, x, v]): ``EmlaModel.rhs`` with di_d/dt from dlam_d/dt."""
    terms = make_terms(P)

    def f(t: float, y: Sequence[float], u_q: float, u_d: float, F_L: float) -> tuple[float, ...]:
        return terms(t, y, u_q, u_d, F_L)[0]

    return f


def make_terms(P: EmlaParameters) -> Terms:
    """Function g(t, y, u_q, u_d, F_L) -> (dy, aux), current form, aux a dict of physical
    signals (powers for the energy balance).  Built on ``EmlaModel.rates``."""
    m = EmlaModel(P)
    c = P.c_RL
    R = P.R_s
    ds = P.d_screw
    compliant = m.compliant

    def g(
        t: float, y: Sequence[float], u_q: float, u_d: float, F_L: float
    ) -> tuple[tuple[float, ...], dict[str, float]]:
        iq, id_, xm, vm = y[0], y[1], y[2], y[3]
        psi_t, psi_hp = m.flux(xm)
        z = [iq, P.L_d * id_ + psi_t, xm, vm] + ([y[4], y[5]] if compliant else [])
        dz, (uq, ud, _, tau, F_t, _) = m.rates(t, z, u_q, u_d, F_L)
        # lam_d = L_d i_d + psi(theta_e): L_d di_d/dt = dlam_d/dt - psi_pm h' omega_e
        did = (dz[1] - psi_hp * m.pc * vm) / P.L_d
        dy = (dz[0], did) + tuple(dz[2:])
        x, v = (y[4], y[5]) if compliant else (xm, vm)
        tau_t = F_t / c
        aux = {
            "u_q": uq,
            "u_d": ud,
            "tau_m": tau,
            "F_t": F_t,
            "tau_t": tau_t,
            "x": x,
            "v": v,
            # powers [W]
            "P_el": 1.5 * (uq * iq + ud * id_),
            "P_cu": 1.5 * R * (iq * iq + id_ * id_),
            # friction and mesh loss: what the net torque lacks of tau_m - tau_t
            "P_fric": (tau - tau_t - m.net_torque(tau, F_t, vm)) * c * vm
            + (ds * (vm - v) ** 2 if compliant and abs(xm - x) > m.gap else 0.0),
            "P_load": F_L * v,
            "P_mech": tau * c * vm,
        }
        return dy, aux

    return g


def stored_energy(P: EmlaParameters, y: Sequence[float]) -> dict[str, float]:
    """Energies stored in the state [J]: kinetic, magnetic (dq inductances), springs."""
    c = P.c_RL
    iq, id_, xm, vm = y[0], y[1], y[2], y[3]
    W_mag = 0.75 * (P.L_d * id_ * id_ + P.L_q * iq * iq)
    if P.compliance:
        x, v = y[4], y[5]
        KE = 0.5 * P.J_1 * (c * vm) ** 2 + 0.5 * P.M_rod * v * v
        d = max(abs(xm - x) - 0.5 * P.backlash, 0.0)  # the spring's deflection (backlash)
        E_spring = 0.5 * P.k_screw * d * d + 0.5 * P.k_env * x * x
    else:
        KE = 0.5 * P.I_eq * c * vm * vm
        E_spring = 0.5 * P.k_env * xm * xm
    return {"KE": KE, "W_mag": W_mag, "E_spring": E_spring}


def equilibrium_state(P: EmlaParameters, x0: float, F_L: float = 0.0) -> tuple[float, ...]:
    """A state at rest at rod position x0, with the screw pre-deflected by the load."""
    if not P.compliance:
        return (0.0, 0.0, float(x0), 0.0)
    F = F_L + P.k_env * x0
    defl = F / P.k_screw + math.copysign(0.5 * P.backlash, F) if F else 0.0
    return (0.0, 0.0, float(x0) + defl, 0.0, float(x0), 0.0)
