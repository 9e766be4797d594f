"""Study: an exponential Rosenbrock-Lawson integrator for the plant, against Radau.

The integrator made for this system, as docs/plant.md ("Integration", "An exponential
integrator, measured") describes it.  Per step h, from (t0, y) with the inputs held, the
electrical states z = (i_q, lam_d) obey

    dz/dt = A z + c0 + sum_j Re(beta_j e^(i w_j tau)) + g(t, y)

with A the Jacobian of the dq equations at the step's start (speed held, the dead time's
conductance K (I - i0 i0^T / |i0|_s^2) linearised), c0 making g vanish at the start, and
the sinusoidal forcings solved exactly: the DC-link ripple a_dc sin(w_dc t) times the
command, and the flux harmonics' R_s psi(theta_e) / L_d in dlam_d/dt along
theta_e = theta_e0 + omega_e0 tau.  The linear part is solved in closed form (2x2 matrix
exponential; the response to a sinusoid as (i w I - A)^-1 (e^(i w tau) I - e^(A tau))).
The air-gap torque's flux-harmonic ripple (first and second order in r6, r12, at the
step's currents) is integrated exactly into the velocity and position.  The remainder g
and the mechanics go through classical RK4 in integrating-factor (Lawson) form.

It meets the accuracy bars of tests/test_plant_reference.py at 3 steps per ms, not at
1-2, and costs several times an RK4 step of ``plant_model.fast`` in pure Python, so the
plant does not use it; this script prints the figures behind that decision.

    python benchmarks/study_exp_integrator.py [--steps 1 2 3]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from _reference import test_module  # benchmarks/_reference.py

from plant_model import EmlaParameters, equilibrium_state
from plant_model.model import EmlaModel

_cos = math.cos
_sin = math.sin
_exp = math.exp
_sqrt = math.sqrt
_cosh = math.cosh
_sinh = math.sinh


def expm2(a11: float, a12: float, a21: float, a22: float, h: float) -> tuple:
    """exp(A h) of the real 2x2 matrix A = [[a11, a12], [a21, a22]], closed form.

    With m = tr(A) / 2 and N = A - m I, N^2 = -q I (q = det N), so
    exp(A h) = e^(m h) (C I + S N) with C = cos(sqrt(q) h), S = sin(sqrt(q) h) / sqrt(q)
    for q > 0, cosh/sinh of sqrt(-q) h for q < 0, and C = 1, S = h for q = 0.
    Returns (e11, e12, e21, e22).
    """
    m = 0.5 * (a11 + a22)
    n11 = a11 - m
    q = -n11 * n11 - a12 * a21  # det(N), N = [[n11, a12], [a21, -n11]]
    if q > 0.0:
        w = _sqrt(q)
        C = _cos(w * h)
        S = _sin(w * h) / w
    elif q < 0.0:
        w = _sqrt(-q)
        C = _cosh(w * h)
        S = _sinh(w * h) / w
    else:
        C = 1.0
        S = h
    e = _exp(m * h)
    C *= e
    S *= e
    return C + S * n11, S * a12, S * a21, C - S * n11


def electrical_jacobian(model, iq: float, id0: float, we: float, clamped: bool) -> tuple:
    """d(di_q/dt, dlam_d/dt) / d(i_q, lam_d) of ``model.electrical`` with the applied
    voltages of ``model.inverter`` (speed and rotor position held): resistance, speed
    coupling and the dead-time error K i0 (K = U_dt / |i0|_s), whose derivative is
    K (I - i0 i0^T / |i0|_s^2).  With the voltage limit active the applied voltage does
    not depend on the currents."""
    R = model.R
    Lq = model.L_q
    Ld = model.L_d
    a11 = -R / Lq
    a12 = -we / Lq
    a21 = we * Lq
    a22 = -R / Ld
    if model.supply_on and not clamped:
        n2 = iq * iq + id0 * id0 + model.i0sq
        K = model.U_dt / _sqrt(n2)
        kq = K * iq / n2
        a11 -= (K - kq * iq) / Lq
        a12 += kq * id0 / (Ld * Lq)
        a21 += kq * id0
        a22 -= (K - K * id0 * id0 / n2) / Ld
    return a11, a12, a21, a22


def sinusoid_response(A: tuple, e: tuple, E: tuple, beta: tuple, w: float, h: float) -> tuple:
    """Response at h/2 and h, from zero, of dz/dt = A z + Re(beta e^(i w tau)):
    zp(tau) = Re(e^(i w tau) v) - exp(A tau) Re(v), v = (i w I - A)^-1 beta
    (e, E: exp(A h/2), exp(A h); beta a complex 2-vector).  Returns (zp(h/2), zp(h))."""
    a11, a12, a21, a22 = A
    m11 = complex(-a11, w)
    m22 = complex(-a22, w)
    dm = m11 * m22 - a12 * a21
    b1, b2 = beta
    v1 = (m22 * b1 + a12 * b2) / dm
    v2 = (a21 * b1 + m11 * b2) / dm
    r1, r2 = v1.real, v2.real
    rh = complex(_cos(0.5 * w * h), _sin(0.5 * w * h))
    rf = rh * rh
    return (
        ((rh * v1).real - (e[0] * r1 + e[1] * r2), (rh * v2).real - (e[2] * r1 + e[3] * r2)),
        ((rf * v1).real - (E[0] * r1 + E[1] * r2), (rf * v2).real - (E[2] * r1 + E[3] * r2)),
    )


class ExpStepper:
    """``step(t0, y, u_q, u_d, F_L, h)`` -> the state after h, for ``model.EmlaModel``
    (rigid or two-mass; y in flux-linkage form).

    The sinusoidal forcings solved exactly: the DC-link ripple a_dc sin(w_dc t) times the
    command (in i_q and lam_d), and the flux harmonics' R_s psi(theta_e) / L_d in
    dlam_d/dt along theta_e = theta_e0 + omega_e0 tau (6th and 12th harmonic).
    """

    def __init__(self, model):
        self.model = model
        self.ripple = bool(model.supply_on and model.a_dc != 0.0 and model.w_dc != 0.0)
        P = model.P
        self.harmonics = []
        if model.harmonics:
            for order, r in ((6.0, P.ripple_6), (12.0, P.ripple_12)):
                if r != 0.0:
                    self.harmonics.append((order, r))
        r6 = P.ripple_6 if model.harmonics else 0.0
        r12 = P.ripple_12 if model.harmonics else 0.0
        k2 = model.k15p * model.psi * model.psi / model.L_d
        self.second_order = [
            (o, k2 * c)
            for o, c in (
                (6.0, 3.0 * r6 * r12),
                (12.0, 3.0 * r6 * r6),
                (18.0, 9.0 * r6 * r12),
                (24.0, 6.0 * r12 * r12),
            )
            if c != 0.0
        ]
        # the mechanics' inertia the air-gap torque drives [N m s^2/m]
        self.inertia = model.J1c if model.compliant else model.I_eq

    def forcings(
        self,
        t0: float,
        y,
        u_q: float,
        u_d: float,
        uq_app: float,
        ud_app: float,
        s0: float,
        clamped: bool,
    ) -> list:
        """[(beta, w)]: the forcings Re(beta e^(i w tau)) of the step from t0."""
        m = self.model
        out = []
        if self.ripple:
            # (s - 1) times the command, or, on the voltage limit, the applied voltage / s
            if clamped:
                bq, bd = uq_app / (s0 * m.L_q), ud_app / s0
            else:
                bq, bd = u_q / m.L_q, u_d
            # a sin(w (t0 + tau)) = Re(-i a e^(i w t0) e^(i w tau))
            w = m.w_dc
            ph = complex(_sin(w * t0), -_cos(w * t0)) * m.a_dc
            out.append(((ph * bq, ph * bd), w))
        if self.harmonics:
            th = m.pc * y[2]
            we = m.pc * y[3]
            k = m.R * m.psi / m.L_d
            for order, r in self.harmonics:
                a = order * th
                out.append(((0j, complex(_cos(a), _sin(a)) * (k * r)), order * we))
        return out

    def torque_ripple(self, y) -> list:
        """[(Gamma, w)]: the flux harmonics' air-gap torque along
        theta_e = theta_e0 + omega_e0 tau with the currents of the step's start,
        Re(Gamma e^(i w tau)) [N m]: from tau_m = 1.5 p (lam i_q + (psi_pm h' - L_q i_q) i_d),
        i_d = (lam - psi) / L_d, to first order in the harmonics,
        1.5 p psi_pm r_k / L_d (L_q i_q cos k theta - k (lam - psi_pm) sin k theta)."""
        m = self.model
        out = []
        th = m.pc * y[2]
        we = m.pc * y[3]
        k = m.k15p * m.psi / m.L_d
        A = m.L_q * y[0]
        B = y[1] - m.psi
        for order, r in self.harmonics:
            a = order * th
            out.append((complex(A, order * B) * complex(_cos(a), _sin(a)) * (k * r), order * we))
        # second order: -1.5 p psi_pm h' (psi - psi_pm) / L_d, a sum of sines of
        # 6, 12, 18 and 24 theta_e (product formulas of the two harmonics)
        for order, amp in self.second_order:
            a = order * th
            out.append((complex(_sin(a), -_cos(a)) * amp, order * we))
        return out

    def step(self, t0: float, y, u_q: float, u_d: float, F_L: float, h: float) -> list:
        m = self.model
        iq, lam = y[0], y[1]
        mech0 = list(y[2:])
        nm = len(mech0)
        dy1, sig = m.rates(t0, y, u_q, u_d, F_L)
        uq_app, ud_app = sig[0], sig[1]
        psi_t = m.flux(y[2])[0]
        id0 = m.currents(lam, psi_t)[1]
        s0 = m.supply(t0) if m.supply_on else 1.0
        ulim = m.u_max * s0
        clamped = uq_app * uq_app + ud_app * ud_app >= ulim * ulim * (1.0 - 1e-12)
        we0 = m.pc * y[3]
        A = electrical_jacobian(m, iq, id0, we0, clamped)
        a11, a12, a21, a22 = A
        forc = self.forcings(t0, y, u_q, u_d, uq_app, ud_app, s0, clamped)

        def forcing(tau):
            fq = fl = 0.0
            for (b1, b2), w in forc:
                r = complex(_cos(w * tau), _sin(w * tau))
                fq += (b1 * r).real
                fl += (b2 * r).real
            return fq, fl

        f0 = forcing(0.0)
        c1 = dy1[0] - (a11 * iq + a12 * lam) - f0[0]
        c2 = dy1[1] - (a21 * iq + a22 * lam) - f0[1]
        det = a11 * a22 - a12 * a21
        zs1 = -(a22 * c1 - a12 * c2) / det  # z* = -A^-1 c0
        zs2 = -(-a21 * c1 + a11 * c2) / det
        e = expm2(a11, a12, a21, a22, 0.5 * h)  # exp(A h/2)
        E = (
            e[0] * e[0] + e[1] * e[2],
            e[0] * e[1] + e[1] * e[3],
            e[2] * e[0] + e[3] * e[2],
            e[2] * e[1] + e[3] * e[3],
        )  # exp(A h)
        zph = [zs1, zs2]
        zp1 = [zs1, zs2]
        for beta, w in forc:
            ph, pf = sinusoid_response(A, e, E, beta, w, h)
            zph[0] += ph[0]
            zph[1] += ph[1]
            zp1[0] += pf[0]
            zp1[1] += pf[1]
        w1 = iq - zs1
        w2 = lam - zs2
        ew1 = e[0] * w1 + e[1] * w2
        ew2 = e[2] * w1 + e[3] * w2
        Ew1 = E[0] * w1 + E[1] * w2
        Ew2 = E[2] * w1 + E[3] * w2
        h2 = 0.5 * h
        th = t0 + h2
        t1 = t0 + h

        def remainder(tau, zq, zl, dy):
            fq, fl = forcing(tau)
            return (
                dy[0] - (a11 * zq + a12 * zl) - c1 - fq,
                dy[1] - (a21 * zq + a22 * zl) - c2 - fl,
            )

        # the torque ripple's velocity and position, integrated exactly over the step:
        # V(tau) = Re(G (e^(i w tau) - 1) / (i w)) / I, X(tau) = int_0^tau V
        rip = self.torque_ripple(y) if self.harmonics else ()
        Ih = self.inertia

        def ripple_motion(tau):
            V = X = 0.0
            for G, w in rip:
                x = w * tau
                if abs(x) < 1e-3:
                    p1 = complex(1.0 - x * x / 6.0, 0.5 * x) * tau
                    p2 = complex(0.5 - x * x / 24.0, x / 6.0) * (tau * tau)
                else:
                    iw = complex(0.0, w)
                    p1 = (complex(_cos(x), _sin(x)) - 1.0) / iw
                    p2 = (p1 - tau) / iw
                V += (G * p1).real
                X += (G * p2).real
            return X / Ih, V / Ih

        def ripple_acc(tau):
            a = 0.0
            for G, w in rip:
                a += (G * complex(_cos(w * tau), _sin(w * tau))).real
            return a / Ih

        Xh, Vh = ripple_motion(h2)
        X1, V1 = ripple_motion(h)
        k1m = list(dy1[2:])
        k1m[0] -= 0.0  # x' = v: the ripple velocity is in V
        k1m[1] -= ripple_acc(0.0)
        z2q = zph[0] + ew1
        z2l = zph[1] + ew2
        mech2 = [mech0[i] + h2 * k1m[i] for i in range(nm)]
        dy2 = m.rhs(th, [z2q, z2l] + self._add(mech2, Xh, Vh), u_q, u_d, F_L)
        g2 = remainder(h2, z2q, z2l, dy2)
        k2m = self._sub(dy2[2:], Vh, ripple_acc(h2))
        z3q = zph[0] + ew1 + h2 * g2[0]
        z3l = zph[1] + ew2 + h2 * g2[1]
        mech3 = [mech0[i] + h2 * k2m[i] for i in range(nm)]
        dy3 = m.rhs(th, [z3q, z3l] + self._add(mech3, Xh, Vh), u_q, u_d, F_L)
        g3 = remainder(h2, z3q, z3l, dy3)
        k3m = self._sub(dy3[2:], Vh, ripple_acc(h2))
        z4q = zp1[0] + Ew1 + h * (e[0] * g3[0] + e[1] * g3[1])
        z4l = zp1[1] + Ew2 + h * (e[2] * g3[0] + e[3] * g3[1])
        mech4 = [mech0[i] + h * k3m[i] for i in range(nm)]
        dy4 = m.rhs(t1, [z4q, z4l] + self._add(mech4, X1, V1), u_q, u_d, F_L)
        g4 = remainder(h, z4q, z4l, dy4)
        k4m = self._sub(dy4[2:], V1, ripple_acc(h))
        # g at the start is zero by construction of c0
        s1 = g2[0] + g3[0]
        s2 = g2[1] + g3[1]
        h6 = h / 6.0
        iq1 = zp1[0] + Ew1 + h6 * (2.0 * (e[0] * s1 + e[1] * s2) + g4[0])
        lam1 = zp1[1] + Ew2 + h6 * (2.0 * (e[2] * s1 + e[3] * s2) + g4[1])
        mech1 = [mech0[i] + h6 * (k1m[i] + 2.0 * (k2m[i] + k3m[i]) + k4m[i]) for i in range(nm)]
        return [iq1, lam1] + self._add(mech1, X1, V1)

    @staticmethod
    def _add(mech, X, V):
        """The motor side's state with the ripple motion added: (x_m + X, v_m + V, ...)."""
        out = list(mech)
        out[0] += X
        out[1] += V
        return out

    @staticmethod
    def _sub(dmech, V, a):
        """Rates of the smooth part: (dx_m/dt - V, dv_m/dt - a, ...)."""
        out = list(dmech)
        out[0] -= V
        out[1] -= a
        return out


def _check_expm2() -> float:
    """Largest difference of ``expm2`` from scipy's expm over random matrices (real and
    complex eigenvalues)."""
    from scipy.linalg import expm

    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        M = rng.normal(0.0, 1.0, (2, 2)) * rng.choice([1.0, 30.0, 1000.0])
        h = 1e-3
        got = np.array(expm2(M[0, 0], M[0, 1], M[1, 0], M[1, 1], h)).reshape(2, 2)
        want = expm(M * h)
        worst = max(worst, float(np.max(np.abs(got - want)) / np.max(np.abs(want))))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--steps", type=int, nargs="+", default=[1, 2, 3], help="integrator steps per 1 ms"
    )
    args = ap.parse_args()
    print(f"expm2 against scipy.linalg.expm: max rel. difference {_check_expm2():.1e}")
    tr = test_module("test_plant_reference")
    P = tr.deterministic(EmlaParameters())
    model = EmlaModel(P)
    stepper = ExpStepper(model)
    H = tr.H
    for name, n_steps, x0 in (("rated", 450, 0.05), ("loaded", 450, 0.15), ("dither", 400, 0.1)):
        profile = tr.PROFILES[name]
        _, ref = tr.run_pair(P, profile, n_steps, x0=x0)
        for n in args.steps:
            y = model.to_flux_form(equilibrium_state(P, x0, profile(0)[2]))
            got = [model.to_current_form(y)]
            t_wall = time.perf_counter()
            for k in range(n_steps):
                uq, ud, FL = profile(k)
                for j in range(n):
                    y = stepper.step(k * H + j * H / n, y, uq, ud, FL, H / n)
                got.append(model.to_current_form(y))
            us = (time.perf_counter() - t_wall) / n_steps * 1e6
            ex, ei = tr.rel_errors(np.array(got), ref)
            print(
                f"{name:7s} {n} step(s)/ms: position {ex:.2e} rel (limit 1e-6), currents "
                f"{ei:.2e} rel (limit 1e-4); {us:6.1f} us per 1 ms"
            )


if __name__ == "__main__":
    main()
