"""The sub-stepped plant against an independent tight-tolerance solution (scipy Radau).

The reference integrates the readable model (``plant_model.make_rhs``, current form) one
communication step at a time with the same zero-order-hold inputs; the plant integrates
the flux-linkage form of the same parts (``EmlaModel.rhs``; the rigid model through its
typed RK4 step ``plant_model.fast``) with fixed RK4 sub-steps.  Friction is the model's
smooth tanh form (stiction off), so the reference problem is well-posed; the stick band
has its own event-located reference in tests/test_stiction.py.  The bit-equality tests
cover both friction forms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers_rigid_step import rigid_step_cases
from scipy.integrate import solve_ivp

from plant_model import EmlaParameters, EmlaPlant, equilibrium_state, make_rhs
from plant_model.fast import make_flux, make_inline_rhs, make_rigid_advance
from plant_model.integrators import rk4_steps
from plant_model.model import EmlaModel

H = 1e-3


def deterministic(P: EmlaParameters) -> EmlaParameters:
    """All deterministic non-idealities on but stiction (the smooth friction); the random
    ones (noise) off."""
    return P.with_(
        flux_harmonics=True,
        supply_disturbance=True,
        u_noise=0.0,
        measurement_noise=False,
        quantize_x=False,
        stiction=False,
    )


def run_pair(P, profile, n_steps, x0=0.05):
    plant = EmlaPlant(P, x0=x0, F_L0=profile(0)[2])
    f = make_rhs(P)
    y = np.array(equilibrium_state(P, x0, profile(0)[2]), dtype=float)
    got, ref = [list(plant.y)], [y.copy()]
    for k in range(n_steps):
        uq, ud, FL = profile(k)
        sol = solve_ivp(
            lambda t, z, uq=uq, ud=ud, FL=FL: f(t, z, uq, ud, FL),
            (k * H, (k + 1) * H),
            y,
            method="Radau",
            rtol=1e-10,
            atol=1e-12,
        )
        assert sol.success, sol.message
        y = sol.y[:, -1]
        ref.append(y.copy())
        plant.step(uq, ud, FL)
        got.append(list(plant.y))
    return np.array(got), np.array(ref)


def rel_errors(got, ref):
    ex = np.max(np.abs(got[:, 2] - ref[:, 2])) / np.max(np.abs(ref[:, 2]))
    ei = np.max(np.abs(got[:, :2] - ref[:, :2])) / np.max(np.abs(ref[:, :2]))
    return ex, ei


def rated_profile(k):
    """Voltage ramp to about rated speed (3000-3500 rpm)."""
    t = k * H
    ramp = min(1.0, t / 0.1)
    return (
        270.0 * ramp + 10.0 * math.sin(2 * math.pi * 4 * t),
        -12.0 * ramp + 4.0 * math.sin(2 * math.pi * 7 * t),
        0.0,
    )


def loaded_profile(k):
    """25 kN pushing inward while the voltages drive the rod out and let it back."""
    t = k * H
    return (60.0 + 120.0 * math.sin(2 * math.pi * 1.5 * t), -5.0, 25e3)


_DITHER = np.random.default_rng(5).normal(0.0, 1.0, (400, 2))


def dither_profile(k):
    """A few volts of step-to-step chatter at standstill, as a controller's noisy action
    holds the rod: the currents wander through the dead-time zone (|i| of a few
    i_deadtime) at a few tenths of an ampere per step."""
    return (2.0 * _DITHER[k, 0] + 0.5 * math.sin(2 * math.pi * 3 * k * H), 1.0 * _DITHER[k, 1], 0.0)


PROFILES = {"rated": rated_profile, "loaded": loaded_profile, "dither": dither_profile}


@pytest.mark.slow
def test_rated_speed_profile_matches_radau():
    """Voltage ramp to about rated speed, flux harmonics and supply ripple on."""
    P = deterministic(EmlaParameters())
    got, ref = run_pair(P, rated_profile, 450)
    rpm = np.max(ref[:, 3]) * P.c_RL * 60 / (2 * math.pi)
    assert 3000 < rpm < 3600, rpm  # the profile does reach rated speed
    ex, ei = rel_errors(got, ref)
    assert ex < 1e-6, ex
    assert ei < 1e-4, ei


@pytest.mark.slow
def test_loaded_profile_matches_radau():
    """25 kN pushing inward while the voltages drive the rod out and let it back."""
    P = deterministic(EmlaParameters())
    got, ref = run_pair(P, loaded_profile, 450, x0=0.15)
    assert np.max(ref[:, 3]) > 0.005 and np.min(ref[:, 3]) < -0.005  # out and back
    ex, ei = rel_errors(got, ref)
    assert ex < 1e-6, ex
    assert ei < 1e-4, ei


@pytest.mark.slow
def test_currents_through_the_dead_time_zone_match_radau():
    """Small currents at standstill wandering through the dead-time zone, where the
    dead time's U_dt / |i| is up to 16 R_s: the sub-step rule keeps the error as small as
    in the profiles above, and in absolute terms far below the current sensor's noise."""
    P = deterministic(EmlaParameters())
    used = []
    real_step = EmlaPlant.step

    def step(plant, *args):
        real_step(plant, *args)
        used.append(plant.last_substeps)

    EmlaPlant.step = step
    try:
        got, ref = run_pair(P, dither_profile, 400, x0=0.1)
    finally:
        EmlaPlant.step = real_step
    mag = np.hypot(ref[:, 0], ref[:, 1])
    assert np.mean(mag < 2 * P.i_deadtime) > 0.9  # in the zone
    assert set(used) == {2, 3}  # the rule added a sub-step near zero current only
    ex, ei = rel_errors(got, ref)
    assert ex < 1e-6, ex
    assert ei < 1e-4, ei
    assert np.max(np.abs(got[:, :2] - ref[:, :2])) < 0.1 * P.i_noise


def test_substep_rule():
    """2 sub-steps by default; more when the step may reach the dead-time zone quickly
    (a current change of more than 2 i_deadtime per sub-step, sub-steps down to 1/3 ms)
    or sits near zero current; more at speed (the flux ripple); exactly ``substeps``
    when that is set."""
    # no flux ripple: the dead time's current is then i_d itself, and 0 at rest
    P = deterministic(EmlaParameters()).with_(flux_harmonics=False)
    plant = EmlaPlant(P, x0=0.1)
    plant.step(0.0, 0.0, 0.0)
    assert plant.last_substeps == 3  # zero current: U_dt / i_deadtime = 4 Ohm
    plant.reset(x0=0.1)
    plant.step(60.0, 0.0, 0.0)  # 60 V on a resting motor: about 10 A within the step,
    # 11 sub-steps by the 2 i_deadtime rule, held to the shortest sub-step, 1/3 ms
    assert plant.last_substeps == 3
    plant.reset(x0=0.1)
    plant.substeps = 1  # the floor of a fixed count is the count itself
    plant.step(60.0, 0.0, 0.0)
    assert plant.last_substeps == 1
    plant.substeps = None
    slow = EmlaPlant(P, x0=0.1, step_size=2e-3)  # 2 ms steps: 20 A within the step
    slow.step(60.0, 0.0, 0.0)
    assert slow.last_substeps == 6  # 6 sub-steps of 1/3 ms
    for _ in range(30):  # the current settles well outside the zone
        plant.step(60.0, 0.0, 25e3)
    assert abs(plant.y[0]) > 10 * P.i_deadtime
    assert plant.last_substeps == plant.substeps_for(plant.y[3]) == 2
    fast = 300.0 / P.c_RL  # about 2900 rpm: the 12th flux harmonic turns fast
    assert EmlaPlant(deterministic(EmlaParameters())).substeps_for(fast) > 2
    fixed = EmlaPlant(P, x0=0.1, substeps=2)
    fixed.step(60.0, 0.0, 0.0)
    assert fixed.last_substeps == 2  # a set count is kept
    plain = EmlaPlant(P.with_(u_deadtime=0.0), x0=0.1)
    plain.step(60.0, 0.0, 0.0)
    assert plain.last_substeps == 2  # no dead time, no zone


def test_compliant_two_mass_matches_radau():
    P = deterministic(EmlaParameters(compliance=True))

    def profile(k):
        t = k * H
        return (40.0 + 60.0 * math.sin(2 * math.pi * 2 * t), 0.0, 25e3 * min(1.0, t / 0.1))

    got, ref = run_pair(P, profile, 250, x0=0.1)
    ex = np.max(np.abs(got[:, 4] - ref[:, 4])) / np.max(np.abs(ref[:, 4]))
    ei = np.max(np.abs(got[:, :2] - ref[:, :2])) / np.max(np.abs(ref[:, :2]))
    assert ex < 1e-6, ex
    assert ei < 1e-4, ei
    # the screw really deflects under the load: about F / k_screw
    defl = ref[-1, 2] - ref[-1, 4]
    assert defl == pytest.approx(25e3 / P.k_screw, rel=0.2)


def documented_rhs(P, t, y, u_q, u_d, F_L):
    """The equations of docs/plant.md ("Equations"), current form, written out here
    independently of ``plant_model.model``."""
    iq, id_, xm, vm = y[:4]
    p, c, psi = P.p, P.c_RL, P.psi_pm
    th = p * c * xm
    we = p * c * vm
    h = P.ripple_6 * math.cos(6 * th) + P.ripple_12 * math.cos(12 * th)
    hp = -6 * P.ripple_6 * math.sin(6 * th) - 12 * P.ripple_12 * math.sin(12 * th)
    if not P.flux_harmonics:
        h = hp = 0.0
    uq, ud, ulim = u_q, u_d, P.u_max
    if P.supply_disturbance:
        s = 1 + P.dc_ripple * math.sin(2 * math.pi * P.dc_ripple_freq * t)
        id0 = id_ + psi * h / P.L_d  # the fundamental current
        n = math.sqrt(iq**2 + id0**2 + P.i_deadtime**2)
        uq, ud, ulim = (
            u_q * s - P.u_deadtime * iq / n,
            u_d * s - P.u_deadtime * id0 / n,
            P.u_max * s,
        )
    if math.hypot(uq, ud) > ulim:
        k = ulim / math.hypot(uq, ud)
        uq, ud = uq * k, ud * k
    diq = (uq - P.R_s * iq - we * (P.L_d * id_ + psi * (1 + h))) / P.L_q
    did = (ud - P.R_s * id_ + we * P.L_q * iq - we * psi * hp) / P.L_d
    tau = 1.5 * p * (psi * (1 + h) * iq + (P.L_d - P.L_q) * id_ * iq + psi * hp * id_)
    if P.compliance:
        x, v = y[4], y[5]
        F_t = P.k_screw * (xm - x) + P.d_screw * (vm - v)
    else:
        x, v = xm, vm
        F_t = F_L + P.k_env * xm
    tau_t = F_t / c
    if P.stiction and abs(vm) < P.v_stick:
        # stick band: the static torque that stops the motor side with time constant
        # t_stick, inside [static loss backward - F_s/c, static loss forward + F_s/c]
        J = P.J_1 * c if P.compliance else P.I_eq
        if tau_t >= 0:  # the load pushes inward: forward = driving, backward = back-driven
            hi = tau_t * (1 / P.eta_drive - 1) + P.F_static / c
            lo = -(tau_t * (1 - P.eta_back) + P.F_static / c)
        else:
            hi = -tau_t * (1 - P.eta_back) + P.F_static / c
            lo = -(-tau_t * (1 / P.eta_drive - 1) + P.F_static / c)
        f = min(max(tau - tau_t + J * vm / P.t_stick, lo), hi)
        tau_net = tau - tau_t - f
    else:
        sv = math.copysign(1.0, vm) if P.stiction else math.tanh(vm / P.v_smooth)
        c_a = ((1 / P.eta_drive - 1) + (1 - P.eta_back)) / 2
        c_b = ((1 / P.eta_drive - 1) - (1 - P.eta_back)) / 2
        loss = abs(tau_t) * sv * (c_a + c_b * math.copysign(1.0, tau_t) * sv)
        F_f = (
            P.F_coulomb + (P.F_static - P.F_coulomb) * math.exp(-((vm / P.v_stribeck) ** 2))
        ) * sv + P.b_visc * vm
        tau_net = tau - P.B_m * c * vm - tau_t - loss - F_f / c
    if P.compliance:
        return (diq, did, vm, tau_net / (P.J_1 * c), v, (F_t - F_L - P.k_env * x) / P.M_rod)
    return (diq, did, vm, tau_net / P.I_eq)


@pytest.mark.parametrize("stiction", [False, True])
@pytest.mark.parametrize("compliance", [False, True])
@pytest.mark.parametrize("k_env", [0.0, 2e5])
def test_model_parts_are_the_documented_equations(compliance, k_env, stiction):
    """``EmlaModel.rhs`` (flux-linkage form, composed of the named parts) is the exact
    change of variables of the documented current-form equations, and ``make_rhs`` gives
    them in current form."""
    P = EmlaParameters(compliance=compliance, k_env=k_env, stiction=stiction)
    model = EmlaModel(P)
    g = make_rhs(P)
    rng = np.random.default_rng(3)
    for k in range(90):
        iq, id_, xm, vm = (
            rng.normal(0, 20),
            rng.normal(0, 5),
            rng.uniform(0, 0.3),
            rng.normal(0, 0.05),
        )
        if k % 3 == 1:  # in and around the stick band, torques in and past breakaway
            iq, vm = rng.normal(0, 3), rng.normal(0, P.v_stick)
        x, v = xm - rng.normal(0, 1e-4), vm + rng.normal(0, 1e-3)
        uq, ud, FL, t = (
            rng.normal(0, 200),
            rng.normal(0, 50),
            rng.normal(0, 2e4),
            rng.uniform(0, 10),
        )
        if k % 3 == 1:  # screw deflections of a few kN
            x, v = xm - rng.normal(0, 1e-5), vm + rng.normal(0, 1e-5)
        y = (iq, id_, xm, vm, x, v) if compliance else (iq, id_, xm, vm)
        want = documented_rhs(P, t, y, uq, ud, FL)
        for a, b in zip(g(t, y, uq, ud, FL), want, strict=True):
            assert a == pytest.approx(b, rel=1e-9, abs=1e-9)
        lam = P.L_d * id_ + model.flux(xm)[0]
        dfast = model.rhs(t, (iq, lam) + y[2:], uq, ud, FL)
        # d(lam)/dt = L_d di_d/dt + psi h'(theta) omega_e
        dlam_ref = P.L_d * want[1] + model.flux(xm)[1] * P.p * P.c_RL * vm
        assert dfast[0] == pytest.approx(want[0], rel=1e-9, abs=1e-9)
        assert dfast[1] == pytest.approx(dlam_ref, rel=1e-9, abs=1e-9)
        for a, b in zip(dfast[2:], want[2:], strict=True):
            assert a == pytest.approx(b, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("stiction", [False, True])
@pytest.mark.parametrize("harmonics", [False, True])
@pytest.mark.parametrize("supply", [False, True])
@pytest.mark.parametrize("k_env", [0.0, 2e5])
def test_inlined_rk4_step_equals_rk4_over_the_model_to_the_bit(harmonics, supply, k_env, stiction):
    """The rigid plant's RK4 step over its typed right-hand side (``plant_model.fast``,
    derived from ``plant_model.model``) is the generic ``rk4_steps`` over
    ``EmlaModel.rhs``, operation for operation: the results are equal, not just close."""
    P = EmlaParameters(
        flux_harmonics=harmonics, supply_disturbance=supply, k_env=k_env, stiction=stiction
    )
    model = EmlaModel(P)
    advance = make_rigid_advance(model)
    for iq, lam, xm, vm, uq, ud, FL, t0, n in rigid_step_cases(model, 90):
        for n_max in (n, 32):  # a fixed count, and the adaptive rule's
            *got, used = advance(iq, lam, xm, vm, uq, ud, FL, t0, H, n, n_max)
            assert n <= used <= n_max
            want = rk4_steps(
                lambda t, z, uq=uq, ud=ud, FL=FL: model.rhs(t, z, uq, ud, FL),
                t0,
                (iq, lam, xm, vm),
                H / used,
                used,
            )
            assert got == want


@pytest.mark.parametrize("stiction", [False, True])
@pytest.mark.parametrize("compliance", [False, True])
@pytest.mark.parametrize("supply", [False, True])
@pytest.mark.parametrize("k_env", [0.0, 2e5])
def test_inlined_rhs_equals_the_model_to_the_bit(compliance, supply, k_env, stiction):
    P = EmlaParameters(
        compliance=compliance, supply_disturbance=supply, k_env=k_env, stiction=stiction
    )
    model = EmlaModel(P)
    f = make_inline_rhs(model)
    rng = np.random.default_rng(4)
    for k in range(300):
        y = [
            rng.normal(0, 30),
            0.25 + rng.normal(0, 0.02),
            rng.uniform(0, 0.3),
            rng.normal(0, 0.05),
        ]
        if k % 3 == 1:  # in and around the stick band, torques in and past breakaway
            y[0], y[3] = rng.normal(0, 3), rng.normal(0, P.v_stick)
        if compliance:
            y += [y[2] - rng.normal(0, 1e-4 if k % 3 != 1 else 1e-5), y[3] + rng.normal(0, 1e-3)]
        uq, ud, FL, t = (
            rng.normal(0, 400),
            rng.normal(0, 200),
            rng.normal(0, 2e4),
            rng.uniform(0, 10),
        )
        FL = (0.0, -0.0, FL, -abs(FL))[k % 4]
        assert f(t, y, uq, ud, FL) == model.rhs(t, y, uq, ud, FL)


@pytest.mark.parametrize("harmonics", [False, True])
def test_inlined_flux_equals_the_model_to_the_bit(harmonics):
    model = EmlaModel(EmlaParameters(flux_harmonics=harmonics))
    flux = make_flux(model)
    for x in np.random.default_rng(2).uniform(-0.1, 1.6, 200):
        assert flux(float(x)) == model.flux(float(x))


def test_inlined_rk4_step_is_for_the_rigid_model_only():
    with pytest.raises(ValueError, match="rigid"):
        make_rigid_advance(EmlaModel(EmlaParameters(compliance=True)))
