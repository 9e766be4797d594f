"""Study: fewer RK4 sub-steps per 1 ms by other integrators and rules, against Radau.

Two alternatives to the plant's adaptive RK4 (docs/plant.md, "Integration"), measured
on the accuracy profiles of tests/test_plant_reference.py (rated, loaded, dead-time
zone) and, for the sub-step counts, on the paper's experiment in closed loop:

1. ``lawson``: integrating-factor (Lawson) RK4.  The electrical states decay at
   mu = (R_s + K) / L, K the dead time's conductance at the step's start (up to
   U_dt / i_deadtime = 4 Ohm near zero current), integrated exactly; the DC ripple's
   forcing of the commands, a_dc u sin(w_dc t), integrated exactly (its RK4 quadrature
   replaced by the closed form); RK4 for the rest.  With the decay exact, the rule
   h (R_s + K) / L <= 0.3 is dropped: the step takes 1 sub-step at least, 2 near the
   dead-time zone (the conductance's curvature), the flux-ripple rule and the current
   change rule unchanged.
2. ``dp5``: Dormand-Prince 5(4) with local error control (absolute tolerances on the
   currents, position and speed), the step size carried from step to step.

Both are written over ``EmlaModel.rhs`` (generic, not in line), so this script counts
sub-steps and checks errors; their cost per sub-step was measured separately
(docs/plant.md).  The plant does not use either.

    python benchmarks/study_substep_rules.py [--paper-seconds 330] [--skip-dp5]
"""

from __future__ import annotations

import argparse
import collections
import math
from pathlib import Path

import numpy as np
from _reference import test_module  # benchmarks/_reference.py

from plant_model import EmlaParameters, EmlaPlant, equilibrium_state
from plant_model.fast import (
    DEADTIME_MIN_SUBSTEP,
    DEADTIME_STEP,
    DEADTIME_ZONE,
    flux_ripple_substeps,
)
from plant_model.model import EmlaModel
from plant_model.plant import MAX_SUBSTEPS

H = 1e-3
DEADTIME_SUBSTEPS = 2  # the Lawson rule's sub-steps near the dead-time zone


def lawson_rk4_steps(f, t0: float, y, h: float, n: int, mu, shift, amp, w: float) -> list:
    """``n`` integrating-factor (Lawson) RK4 steps of size ``h`` for dy/dt = f(t, y),
    per component dy_i/dt = -mu_i (y_i - s_i) + N_i(t, y): the decay of z_i = y_i - s_i
    exact, RK4 on N_i = f_i + mu_i z_i in the variable e^(mu_i tau) z_i, and the RK4
    quadrature of the forcing a_i sin(w t) that N_i holds, h/6 (e^(-mu h) g(t) +
    4 e^(-mu h/2) g(t + h/2) + g(t + h)), replaced by its exact value
    P_i(t + h) - e^(-mu_i h) P_i(t), P_i = a_i (mu_i sin wt - w cos wt) / (mu_i^2 + w^2).
    A component with mu_i = 0 is classical RK4."""
    y = list(y)
    m = len(y)
    rng = range(m)
    h2 = 0.5 * h
    h6 = h / 6.0
    lin = [mu[i] != 0.0 for i in rng]
    E = [math.exp(-mu[i] * h2) for i in rng]
    E2 = [e * e for e in E]
    forced = [lin[i] and amp[i] != 0.0 and w != 0.0 for i in rng]
    inv = [1.0 / (mu[i] * mu[i] + w * w) if forced[i] else 0.0 for i in rng]
    for k in range(n):
        t = t0 + k * h
        tm = t + h2
        te = t0 + (k + 1) * h
        z = [y[i] - shift[i] for i in rng]
        k1 = f(t, y)
        n1 = [k1[i] + mu[i] * z[i] for i in rng]
        ya = [(E[i] * (z[i] + h2 * n1[i]) + shift[i]) if lin[i] else y[i] + h2 * k1[i] for i in rng]
        k2 = f(tm, ya)
        n2 = [k2[i] + mu[i] * (ya[i] - shift[i]) for i in rng]
        yb = [(E[i] * z[i] + h2 * n2[i] + shift[i]) if lin[i] else y[i] + h2 * k2[i] for i in rng]
        k3 = f(tm, yb)
        n3 = [k3[i] + mu[i] * (yb[i] - shift[i]) for i in rng]
        yc = [
            (E2[i] * z[i] + h * E[i] * n3[i] + shift[i]) if lin[i] else y[i] + h * k3[i]
            for i in rng
        ]
        k4 = f(te, yc)
        n4 = [k4[i] + mu[i] * (yc[i] - shift[i]) for i in rng]
        new = []
        for i in rng:
            if not lin[i]:
                new.append(y[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]))
                continue
            zi = E2[i] * z[i] + h6 * (E2[i] * n1[i] + 2.0 * E[i] * (n2[i] + n3[i]) + n4[i])
            if forced[i]:
                a, mi = amp[i], mu[i]
                s1, s2, s4 = math.sin(w * t), math.sin(w * tm), math.sin(w * te)
                zi += a * (
                    (mi * s4 - w * math.cos(w * te)) - E2[i] * (mi * s1 - w * math.cos(w * t))
                ) * inv[i] - a * h6 * (E2[i] * s1 + 4.0 * E[i] * s2 + s4)
            new.append(zi + shift[i])
        y = new
    return y


def integrating_factor(m: EmlaModel, iq: float, lam: float, u_q: float, u_d: float):
    """(mu_q, mu_d, a_q, a_d, w): decay rates (R_s + K) / L_q, (R_s + K) / L_d of i_q and
    lam_d - psi_pm, K the dead-time conductance now; the DC ripple's forcing amplitudes
    a_dc u_q / L_q, a_dc u_d at w_dc (zero with the ripple off)."""
    K = m.deadtime(iq, (lam - m.psi) / m.L_d) if m.supply_on else 0.0
    mu_q, mu_d = (m.R + K) / m.L_q, (m.R + K) / m.L_d
    if m.supply_on and m.a_dc != 0.0 and m.w_dc != 0.0:
        return mu_q, mu_d, m.a_dc * u_q / m.L_q, m.a_dc * u_d, m.w_dc
    return mu_q, mu_d, 0.0, 0.0, 0.0


def lawson_advance(m: EmlaModel, used: list):
    """An ``EmlaPlant._advance`` for the rigid model: Lawson RK4 with the rule above."""
    i0 = m.P.i_deadtime
    rule = m.supply_on and m.U_dt > 0.0

    def advance(iq, lam, x, v, u_q, u_d, F_L, t0, Hs, n, n_max):
        y = (iq, lam, x, v)
        if rule:
            k1 = m.rhs(t0, y, u_q, u_d, F_L)
            id0 = (lam - m.psi) / m.L_d
            dI = (abs(k1[0]) + abs(k1[1]) / m.L_d) * Hs
            r = DEADTIME_ZONE * i0 + dI
            if iq * iq + id0 * id0 < r * r:
                k = max(int(dI / (DEADTIME_STEP * i0)) + 1, DEADTIME_SUBSTEPS)
                k = min(k, int(Hs / DEADTIME_MIN_SUBSTEP + 0.5))
                n = min(max(n, k), n_max)
        mu_q, mu_d, a_q, a_d, w = integrating_factor(m, iq, lam, u_q, u_d)
        z = lawson_rk4_steps(
            lambda t, s: m.rhs(t, s, u_q, u_d, F_L),
            t0,
            y,
            Hs / n,
            n,
            (mu_q, mu_d, 0.0, 0.0),
            (0.0, m.psi, 0.0, 0.0),
            (a_q, a_d, 0.0, 0.0),
            w,
        )
        used.append(n)
        return z[0], z[1], z[2], z[3], n

    return advance


# Dormand-Prince 5(4): nodes, stages, 5th-order weights, error weights (b - b_hat)
_DP_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_DP_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_DP_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)


class Dp5:
    """Dormand-Prince 5(4) over one communication step with local error control:
    max_i |err_i| / atol_i <= 1, step size carried over between calls."""

    def __init__(self, m: EmlaModel, atol):
        self.f = m.rhs
        self.atol = atol
        self.h = H
        self.stages = 0

    def advance(self, t0, y, u_q, u_d, F_L, Hs):
        f, t, t_end = self.f, t0, t0 + Hs
        y = list(y)
        k1 = None
        h = min(self.h, Hs)
        while t < t_end - 1e-12 * Hs:
            h = min(h, t_end - t)
            if k1 is None:
                k1 = f(t, y, u_q, u_d, F_L)
                self.stages += 1
            K = [k1]
            for i in range(1, 7):
                yi = [
                    y[j] + h * sum(_DP_A[i][q] * K[q][j] for q in range(i)) for j in range(len(y))
                ]
                K.append(f(t + _DP_C[i] * h, yi, u_q, u_d, F_L))
                self.stages += 1
            err = max(
                abs(h * sum(_DP_E[q] * K[q][j] for q in range(7))) / self.atol[j]
                for j in range(len(y))
            )
            fac = 0.9 * err**-0.2 if err > 0.0 else 5.0
            if err <= 1.0:
                t += h
                y = yi
                k1 = K[6]  # first same as last
                h *= min(5.0, fac)
            else:
                h *= max(0.2, fac)
        self.h = min(h, Hs)
        return y


class _AdvanceStep:
    """The plant's voltage-interface step (``fast.VoltageStep``) with another ``advance``:
    the plant's own inverter command, sub-step rule (from ``n_min``), flux and current
    forms and sensors around it."""

    def __init__(self, plant: EmlaPlant, advance, n_min: int):
        if plant._vstep is None:
            raise ValueError("the study replaces the rigid model's voltage-interface step")
        self.plant = plant
        self.advance = advance
        self.n_min = n_min
        self.flux = plant._flux_fn

    def step(self, iq, id_, x, v, u_q, u_d, F_L, t0):
        p = self.plant
        u_q, u_d = p._inverter.apply(u_q, u_d)
        if p.substeps:
            n = n_max = p.substeps
        else:
            n = flux_ripple_substeps(v, p._phase_rate, self.n_min, MAX_SUBSTEPS)
            n_max = max(n, MAX_SUBSTEPS)
        Ld = p._Ld
        iq, lam, x, v, n = self.advance(
            iq, Ld * id_ + self.flux(x)[0], x, v, u_q, u_d, F_L, t0, p.step_size, n, n_max
        )
        psi_t, psi_hp = self.flux(x)
        id_ = (lam - psi_t) / Ld
        return (iq, id_, x, v, n, *p._sense.read(x, v, iq, id_, Ld * id_ + psi_t, psi_hp))


def use_advance(plant: EmlaPlant, advance, n_min: int) -> None:
    """Make ``plant`` step with ``advance`` (and the sub-step floor ``n_min``)."""
    plant._n_min = n_min
    plant._vstep = _AdvanceStep(plant, advance, n_min)


def _lawson_plant(P, x0, F_L0, used):
    plant = EmlaPlant(P, x0=x0, F_L0=F_L0)
    if not P.compliance:
        use_advance(plant, lawson_advance(plant.model, used), max(1, plant._n_min - 1))
    return plant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--paper-seconds",
        type=float,
        default=330.0,
        help="closed-loop paper experiment for the sub-step counts (0: skip)",
    )
    ap.add_argument("--skip-dp5", action="store_true")
    args = ap.parse_args()
    tr = test_module("test_plant_reference")
    P = tr.deterministic(EmlaParameters())
    model = EmlaModel(P)
    for name, n_steps, x0 in (("rated", 450, 0.05), ("loaded", 450, 0.15), ("dither", 400, 0.1)):
        profile = tr.PROFILES[name]
        used_rk4 = []
        real = EmlaPlant.step

        def counted(plant, *a, used=used_rk4, real=real):
            real(plant, *a)
            used.append(plant.last_substeps)

        EmlaPlant.step = counted
        try:
            got, ref = tr.run_pair(P, profile, n_steps, x0=x0)
        finally:
            EmlaPlant.step = real
        ex, ei = tr.rel_errors(got, ref)
        print(
            f"{name:7s} plant (RK4, its rule):   position {ex:.2e}, currents {ei:.2e} rel; "
            f"{np.mean(used_rk4):.2f} sub-steps per ms"
        )
        used = []
        plant = _lawson_plant(P, x0, profile(0)[2], used)
        rows = [list(plant.y)]
        for k in range(n_steps):
            plant.step(*profile(k))
            rows.append(list(plant.y))
        ex, ei = tr.rel_errors(np.array(rows), ref)
        print(
            f"{name:7s} Lawson RK4, DC ripple exact: position {ex:.2e}, currents {ei:.2e} "
            f"rel; {np.mean(used):.2f} sub-steps per ms"
        )
        if args.skip_dp5:
            continue
        for atol_i in (1e-4, 1e-5):
            dp = Dp5(model, (atol_i, atol_i * P.L_d, 1e-9, 1e-7))
            y = model.to_flux_form(equilibrium_state(P, x0, profile(0)[2]))
            rows = [model.to_current_form(y)]
            for k in range(n_steps):
                y = dp.advance(k * H, y, *profile(k), H)
                rows.append(model.to_current_form(y))
            ex, ei = tr.rel_errors(np.array(rows), ref)
            print(
                f"{name:7s} DP5(4), atol {atol_i:.0e} A: position {ex:.2e}, currents "
                f"{ei:.2e} rel; {dp.stages / n_steps:.1f} RHS evaluations per ms "
                f"(RK4: 4 per sub-step)"
            )
    if args.paper_seconds > 0:
        from cosim.engine.direct_loop import paper_loop, run_direct
        from cosim.experiment.gains import read_gain_file
        from emla_spec.registry import VOLTAGE

        gains = read_gain_file(
            Path(__file__).resolve().parents[1] / "cosim" / "params" / "drs-blf_gains.json"
        )
        for label in ("plant (RK4, its rule)", "Lawson RK4, DC ripple exact"):
            traj, ctrl, plant, load = paper_loop(
                "drs-blf", params=gains.parameters(), interface=VOLTAGE
            )
            used = []
            if label.startswith("Lawson"):
                use_advance(plant, lawson_advance(plant.model, used), 1)
            else:
                real = plant.step

                def counted(*a, used=used, real=real, plant=plant):
                    real(*a)
                    used.append(plant.last_substeps)

                plant.step = counted
            run_direct(traj, ctrl, plant, load, args.paper_seconds)
            hist = sorted(collections.Counter(used).items())
            print(
                f"paper experiment, DRS-BLF, first {args.paper_seconds:.0f} s, {label}: "
                f"{np.mean(used):.2f} sub-steps per ms (count: steps) {hist}"
            )


if __name__ == "__main__":
    main()
