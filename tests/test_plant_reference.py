"""The sub-stepped plant against an independent tight-tolerance solution (scipy Radau).

The reference integrates the readable model (``plant_model.make_rhs``, current form) one
communication step at a time with the same zero-order-hold inputs; the plant integrates
its own inlined flux-linkage form with fixed RK4 sub-steps.  Friction is the model's
smooth tanh form, so the reference problem is well-posed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_model import EmlaParameters, EmlaPlant, equilibrium_state, make_rhs
from plant_model.integrators import rk4_steps
from plant_model.plant import _make_fast_rhs, _make_rigid_advance, _pm_flux

H = 1e-3


def deterministic(P: EmlaParameters) -> EmlaParameters:
    """All deterministic non-idealities on; the random ones (noise) off."""
    return P.with_(flux_harmonics=True, supply_disturbance=True, u_noise=0.0,
                   measurement_noise=False, quantize_x=False)


def run_pair(P, profile, n_steps, x0=0.05):
    plant = EmlaPlant(P, x0=x0, F_L0=profile(0)[2])
    f = make_rhs(P)
    y = np.array(equilibrium_state(P, x0, profile(0)[2]), dtype=float)
    got, ref = [list(plant.y)], [y.copy()]
    for k in range(n_steps):
        uq, ud, FL = profile(k)
        sol = solve_ivp(lambda t, z, uq=uq, ud=ud, FL=FL: f(t, z, uq, ud, FL),
                        (k * H, (k + 1) * H), y, method="Radau", rtol=1e-10, atol=1e-12)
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
    return (270.0 * ramp + 10.0 * math.sin(2 * math.pi * 4 * t),
            -12.0 * ramp + 4.0 * math.sin(2 * math.pi * 7 * t), 0.0)


def loaded_profile(k):
    """25 kN pushing inward while the voltages drive the rod out and let it back."""
    t = k * H
    return (60.0 + 120.0 * math.sin(2 * math.pi * 1.5 * t), -5.0, 25e3)


_DITHER = np.random.default_rng(5).normal(0.0, 1.0, (400, 2))


def dither_profile(k):
    """A few volts of step-to-step chatter at standstill, as a controller's noisy action
    holds the rod: the currents wander through the dead-time zone (|i| of a few
    i_deadtime) at a few tenths of an ampere per step."""
    return (2.0 * _DITHER[k, 0] + 0.5 * math.sin(2 * math.pi * 3 * k * H),
            1.0 * _DITHER[k, 1], 0.0)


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


@pytest.mark.parametrize("compliance", [False, True])
def test_fast_rhs_equals_reference_model(compliance):
    """The inlined flux-linkage RHS is an exact change of variables of the reference."""
    P = EmlaParameters(compliance=compliance)
    g = make_rhs(P)
    f = _make_fast_rhs(P)
    rng = np.random.default_rng(3)
    for _ in range(50):
        iq, id_, xm, vm = rng.normal(0, 20), rng.normal(0, 5), rng.uniform(0, 0.3), \
            rng.normal(0, 0.05)
        x, v = xm - rng.normal(0, 1e-4), vm + rng.normal(0, 1e-3)
        uq, ud, FL, t = rng.normal(0, 200), rng.normal(0, 50), rng.normal(0, 2e4), \
            rng.uniform(0, 10)
        y = (iq, id_, xm, vm, x, v) if compliance else (iq, id_, xm, vm)
        dref = g(t, y, uq, ud, FL)
        lam = P.L_d * id_ + _pm_flux(P, xm)
        dfast = f(t, iq, lam, xm, vm, uq, ud, FL, x, v) if compliance else \
            f(t, iq, lam, xm, vm, uq, ud, FL)
        # d(lam)/dt = L_d di_d/dt + psi h'(theta) omega_e
        th = P.p * P.c_RL * xm
        hp = -6 * P.ripple_6 * math.sin(6 * th) - 12 * P.ripple_12 * math.sin(12 * th)
        dlam_ref = P.L_d * dref[1] + P.psi_pm * hp * P.p * P.c_RL * vm
        assert dfast[0] == pytest.approx(dref[0], rel=1e-9, abs=1e-9)
        assert dfast[1] == pytest.approx(dlam_ref, rel=1e-9, abs=1e-9)
        for a, b in zip(dfast[2:], dref[2:], strict=True):
            assert a == pytest.approx(b, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("harmonics", [False, True])
@pytest.mark.parametrize("supply", [False, True])
@pytest.mark.parametrize("k_env", [0.0, 2e5])
def test_inlined_rk4_step_equals_generic_rk4_to_the_bit(harmonics, supply, k_env):
    """The rigid plant's RK4 step with the four stages inlined (generated from the same
    RHS text; without an environment spring the screw-loss sign split done once per
    step) is the generic ``rk4_steps`` over ``_make_fast_rhs``, operation for
    operation: the results are equal, not just close."""
    P = EmlaParameters(flux_harmonics=harmonics, supply_disturbance=supply, k_env=k_env)
    f = _make_fast_rhs(P)
    advance = _make_rigid_advance(P)
    rng = np.random.default_rng(11)
    for k in range(60):
        iq, lam, xm, vm = (rng.normal(0, 30), 0.25 + rng.normal(0, 0.02),
                           rng.uniform(0, 0.3), rng.normal(0, 0.05))
        uq, ud, FL, t0 = (rng.normal(0, 200), rng.normal(0, 50), rng.normal(0, 2e4),
                          rng.uniform(0, 10))
        FL = (0.0, -0.0, FL, -abs(FL))[k % 4]  # both signs of the load, and both zeros
        n = int(rng.integers(1, 7))
        for n_max in (n, 32):  # a fixed count, and the adaptive rule's
            *got, used = advance(iq, lam, xm, vm, uq, ud, FL, t0, H, n, n_max)
            assert n <= used <= n_max
            want = rk4_steps(lambda t, z, uq=uq, ud=ud, FL=FL: f(t, *z, uq, ud, FL),
                             t0, (iq, lam, xm, vm), H / used, used)
            assert got == want


def test_inlined_rk4_step_is_for_the_rigid_model_only():
    with pytest.raises(ValueError, match="rigid"):
        _make_rigid_advance(EmlaParameters(compliance=True))
