"""The EMLA plant as a fixed-step, sub-stepped discrete-time component.

``EmlaPlant.step(u_q, u_d, F_L)`` advances the continuous model of ``plant_model.model``
by one communication step (1 ms by default) with ``substeps`` classical Runge-Kutta
(RK4) steps, the inputs held constant over the step (zero-order hold, as an FMU master
applies them), then samples the sensors.  Time is ``n * step_size`` from an integer step
counter, never accumulated.

Randomness (inverter voltage noise, measurement noise) comes from one generator per
stream, each seeded from ``params.seed`` and the stream's name, so switching one
non-ideality off leaves the others' sequences unchanged.
"""

from __future__ import annotations

import math
import random

from .integrators import rk4_steps
from .model import TWO_PI, equilibrium_state, loss_coefficients, make_terms
from .parameters import EmlaParameters

MIN_SUBSTEPS_RIGID = 3
MIN_SUBSTEPS_COMPLIANT = 24
MAX_SUBSTEPS = 32
# largest advance of the highest flux-harmonic phase per RK4 sub-step [rad]; at rated
# speed (3000-3500 rpm) this gives 5-6 sub-steps, which tests/test_plant_reference.py
# shows meets 1e-6 (position) and 1e-4 (currents) against Radau at rtol 1e-10
MAX_RIPPLE_PHASE = 2.0


def _make_fast_rhs(P: EmlaParameters):
    """Inlined RHS in flux-linkage form: f(t, iq, lam_d, xm, vm, uq, ud, FL[, x, v]).

    The electrical states are i_q and the d-axis flux linkage
    lam_d = L_d i_d + psi_pm (1 + h(theta_e)).  This is an exact change of variables of
    ``model.make_terms``: in it the flux-harmonic EMFs (6th and 12th electrical harmonic,
    up to about 2 kHz at rated speed) become algebraic, so RK4 with few sub-steps stays
    accurate (docs/plant.md, "Integration").  Returns a 4-tuple (rigid) or 6-tuple.
    """
    pc = P.p * P.c_RL
    c = P.c_RL
    psi = P.psi_pm
    R = P.R_s
    Ld = P.L_d
    Lq = P.L_q
    inv_Ld = 1.0 / Ld
    inv_Lq = 1.0 / Lq
    k15p = 1.5 * P.p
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
    inv_vs = 1.0 / P.v_smooth
    Fc = P.F_coulomb
    dF = P.F_static - P.F_coulomb
    inv_vst = 1.0 / P.v_stribeck
    b = P.b_visc
    Bmc = P.B_m * c
    k_env = P.k_env
    inv_c = 1.0 / c
    inv_I = 1.0 / P.I_eq
    inv_J1c = 1.0 / (P.J_1 * c)
    inv_M = 1.0 / P.M_rod
    ks = P.k_screw
    ds = P.d_screw
    compliant = P.compliance
    sin = math.sin
    cos = math.cos
    sqrt = math.sqrt
    tanh = math.tanh
    exp = math.exp

    def f(t, iq, lam, xm, vm, u_q, u_d, F_L, x=0.0, v=0.0):
        if harm:
            th = pc * xm
            c6 = cos(6.0 * th)
            s6 = sin(6.0 * th)
            c12 = 2.0 * c6 * c6 - 1.0
            s12 = 2.0 * s6 * c6
            psi_t = psi * (1.0 + r6 * c6 + r12 * c12)
            psi_hp = -psi * (6.0 * r6 * s6 + 12.0 * r12 * s12)
        else:
            psi_t = psi
            psi_hp = 0.0
        id_ = (lam - psi_t) * inv_Ld
        if supply:
            # dead-time error follows the fundamental current (model.make_terms)
            s = 1.0 + a_dc * sin(w_dc * t)
            id0 = (lam - psi) * inv_Ld
            inorm = sqrt(iq * iq + id0 * id0 + i0sq)
            uq = u_q * s - U_dt * iq / inorm
            ud = u_d * s - U_dt * id0 / inorm
            ulim = umax * s
        else:
            uq = u_q
            ud = u_d
            ulim = umax
        mag2 = uq * uq + ud * ud
        if mag2 > ulim * ulim:
            k = ulim / sqrt(mag2)
            uq *= k
            ud *= k
        we = pc * vm
        diq = (uq - R * iq - we * lam) * inv_Lq
        dlam = ud - R * id_ + we * Lq * iq
        tau = k15p * (lam * iq - Lq * iq * id_ + psi_hp * id_)
        sv = tanh(vm * inv_vs)
        if compliant:
            F_t = ks * (xm - x) + ds * (vm - v)
        else:
            F_t = F_L + k_env * xm
        tau_t = F_t * inv_c
        if tau_t >= 0.0:
            loss = tau_t * sv * (c_a + c_b * sv)
        else:
            loss = -tau_t * sv * (c_a - c_b * sv)
        q = vm * inv_vst
        F_f = (Fc + dF * exp(-q * q)) * sv + b * vm
        tau_net = tau - Bmc * vm - tau_t - loss - F_f * inv_c
        if compliant:
            return diq, dlam, vm, tau_net * inv_J1c, v, (F_t - F_L - k_env * x) * inv_M
        return diq, dlam, vm, tau_net * inv_I

    return f


def _pm_flux(P: EmlaParameters, xm: float) -> float:
    """psi_pm (1 + h(theta_e)) at motor-implied rod position xm [Wb]."""
    return _flux_terms(P, xm)[0]


def _flux_terms(P: EmlaParameters, xm: float) -> tuple[float, float]:
    """(psi_pm (1 + h), psi_pm h') at motor-implied rod position xm."""
    if not P.flux_harmonics:
        return P.psi_pm, 0.0
    th = P.p * P.c_RL * xm
    c6 = math.cos(6.0 * th)
    s6 = math.sin(6.0 * th)
    psi = P.psi_pm
    return (psi * (1.0 + P.ripple_6 * c6 + P.ripple_12 * (2.0 * c6 * c6 - 1.0)),
            -psi * (6.0 * P.ripple_6 * s6 + 24.0 * P.ripple_12 * s6 * c6))


class EmlaPlant:
    """Discrete-time EMLA: ``step`` one communication interval, then read the sensors.

    Attributes after each step (and after ``reset``):
      x, v, i_q, i_d     sensor outputs (quantized / noisy as configured)
      x_true, v_true     noise-free rod position and velocity
      tau_m, omega_m     motor air-gap torque [N m] and shaft speed [rad/s]
      t                  time [s] = n_steps * step_size
    """

    def __init__(self, params: EmlaParameters | None = None, *, step_size: float = 1e-3,
                 substeps: int | None = None, x0: float = 0.05, F_L0: float = 0.0):
        self.params = params if params is not None else EmlaParameters()
        if not (isinstance(step_size, (int, float)) and math.isfinite(step_size)
                and step_size > 0):
            raise ValueError(f"plant step_size={step_size!r} must be a positive finite number")
        if substeps is not None and (int(substeps) != substeps or substeps < 1):
            raise ValueError(f"plant substeps={substeps!r} must be a positive integer")
        self.step_size = float(step_size)
        # None: adaptive (at least the minimum, more when the flux ripple turns fast)
        self.substeps = None if substeps is None else int(substeps)
        P = self.params
        self._n_min = MIN_SUBSTEPS_COMPLIANT if P.compliance else MIN_SUBSTEPS_RIGID
        k_top = 12.0 if P.ripple_12 > 0.0 else 6.0
        self._phase_rate = (k_top * P.p * P.c_RL * self.step_size / MAX_RIPPLE_PHASE
                            if P.flux_harmonics else 0.0)
        self._terms = make_terms(self.params)
        self._f = _make_fast_rhs(self.params)
        self._c_RL = P.c_RL
        self._k15p = 1.5 * P.p
        self._dL = P.L_d - P.L_q
        self._xq = P.x_quantum
        self._kmax = (1 << int(P.x_bits)) - 1
        self._flux_x = None
        self._flux = (P.psi_pm, 0.0)
        self.reset(x0=x0, F_L0=F_L0)

    # --- lifecycle --------------------------------------------------------
    def reset(self, x0: float = 0.05, v0: float = 0.0, F_L0: float = 0.0) -> None:
        """Back to rest at rod position ``x0`` (screw pre-loaded by ``F_L0``), t = 0."""
        for name, val in (("x0", x0), ("v0", v0), ("F_L0", F_L0)):
            if not math.isfinite(val):
                raise ValueError(f"plant {name}={val!r} is not finite")
        P = self.params
        y = list(equilibrium_state(P, x0, F_L0))
        y[3] = float(v0)
        if P.compliance:
            y[5] = float(v0)
        self.y = y
        self.n = 0
        seed = P.seed
        self._rng_u = random.Random(f"emla:{seed}:inverter")
        self._rng_m = random.Random(f"emla:{seed}:sensors")
        self._sample()

    @property
    def t(self) -> float:
        return self.n * self.step_size

    # --- stepping ---------------------------------------------------------
    def step(self, u_q: float, u_d: float, F_L: float) -> None:
        """Advance one step with voltages ``u_q``, ``u_d`` [V] and load ``F_L`` [N] held."""
        if not (math.isfinite(u_q) and math.isfinite(u_d) and math.isfinite(F_L)):
            for name, val in (("u_q", u_q), ("u_d", u_d), ("F_L", F_L)):
                if not math.isfinite(val):
                    raise ValueError(f"plant input {name}={val!r} is not finite at "
                                     f"t={self.t:.6f} s")
        P = self.params
        if P.supply_disturbance and P.u_noise > 0.0:
            g = self._rng_u.gauss
            sig = P.u_noise
            u_q = u_q + g(0.0, sig)
            u_d = u_d + g(0.0, sig)
        t0 = self.n * self.step_size
        n = self.substeps
        if n is None:
            n = self.substeps_for(self.y[3])
        h = self.step_size / n
        f = self._f
        y = self.y
        # currents -> flux-linkage form (exact change of variables)
        iq = y[0]
        if self._flux_x != y[2]:
            self._flux_x = y[2]
            self._flux = _flux_terms(P, y[2])
        lam = P.L_d * y[1] + self._flux[0]
        if P.compliance:
            z = rk4_steps(lambda t, z: f(t, z[0], z[1], z[2], z[3], u_q, u_d, F_L, z[4], z[5]),
                          t0, (iq, lam, y[2], y[3], y[4], y[5]), h, n)
            iq, lam, x = z[0], z[1], z[2]
            y = [iq, 0.0, x, z[3], z[4], z[5]]
        else:
            x = y[2]
            v = y[3]
            h2 = 0.5 * h
            h6 = h / 6.0
            for k in range(n):
                t = t0 + k * h
                a1, b1, c1, d1 = f(t, iq, lam, x, v, u_q, u_d, F_L)
                th = t + h2
                a2, b2, c2, d2 = f(th, iq + h2 * a1, lam + h2 * b1, x + h2 * c1, v + h2 * d1,
                                   u_q, u_d, F_L)
                a3, b3, c3, d3 = f(th, iq + h2 * a2, lam + h2 * b2, x + h2 * c2, v + h2 * d2,
                                   u_q, u_d, F_L)
                a4, b4, c4, d4 = f(t + h, iq + h * a3, lam + h * b3, x + h * c3, v + h * d3,
                                   u_q, u_d, F_L)
                iq += h6 * (a1 + 2.0 * (a2 + a3) + a4)
                lam += h6 * (b1 + 2.0 * (b2 + b3) + b4)
                x += h6 * (c1 + 2.0 * (c2 + c3) + c4)
                v += h6 * (d1 + 2.0 * (d2 + d3) + d4)
            y = [iq, 0.0, x, v]
        self._flux_x = x
        self._flux = _flux_terms(P, x)
        y[1] = (lam - self._flux[0]) / P.L_d
        self.y = y
        self.n += 1
        self._sample()

    def substeps_for(self, v: float) -> int:
        """Sub-steps used for a step starting at motor-side rod speed v (adaptive mode)."""
        need = abs(v) * self._phase_rate
        n = self._n_min
        if need > n:
            n = min(MAX_SUBSTEPS, int(need) + 1)
        return n

    # --- sensors ----------------------------------------------------------
    def _sample(self) -> None:
        P = self.params
        y = self.y
        iq, id_ = y[0], y[1]
        vm = y[3]
        if P.compliance:
            x, v = y[4], y[5]
        else:
            x, v = y[2], vm
        self.x_true = x
        self.v_true = v
        self.omega_m = self._c_RL * vm
        if self._flux_x != y[2]:
            self._flux_x = y[2]
            self._flux = _flux_terms(P, y[2])
        psi_t, psi_hp = self._flux
        self.tau_m = self._k15p * (psi_t * iq + self._dL * id_ * iq + psi_hp * id_)
        xm = x
        if P.measurement_noise:
            g = self._rng_m.gauss
            if P.x_noise > 0.0:
                xm = x + g(0.0, P.x_noise)
            vm = vm + g(0.0, P.v_noise)
            iq = iq + g(0.0, P.i_noise)
            id_ = id_ + g(0.0, P.i_noise)
        if P.quantize_x:
            q = self._xq
            k = math.floor(xm / q + 0.5)
            xm = (0 if k < 0 else self._kmax if k > self._kmax else k) * q
        self.x = xm
        self.v = vm
        self.i_q = iq
        self.i_d = id_

    # --- state snapshot (FMU get/set state) --------------------------------
    def get_snapshot(self) -> tuple:
        """Everything needed to continue identically: state, step counter, RNG states."""
        return (tuple(self.y), self.n, self._rng_u.getstate(), self._rng_m.getstate(),
                (self.x, self.v, self.i_q, self.i_d, self.x_true, self.v_true,
                 self.tau_m, self.omega_m))

    def set_snapshot(self, snap: tuple) -> None:
        y, n, su, sm, outs = snap
        self.y = list(y)
        self.n = int(n)
        self._rng_u.setstate(su)
        self._rng_m.setstate(sm)
        (self.x, self.v, self.i_q, self.i_d, self.x_true, self.v_true,
         self.tau_m, self.omega_m) = outs

    def aux(self, u_q: float = 0.0, u_d: float = 0.0, F_L: float = 0.0) -> dict:
        """Physical signals of the reference model at the current state (for analysis)."""
        return self._terms(self.t, self.y, u_q, u_d, F_L)[1]
