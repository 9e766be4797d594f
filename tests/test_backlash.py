"""Backlash: a dead zone of the two-mass model's screw spring (docs/plant.md, "Backlash"),
against the equations by hand and an event-located tight-tolerance reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_model import EmlaParameters, EmlaPlant, equilibrium_state, stored_energy
from plant_model.model import EmlaModel

H = 1e-3
PLAY = 50e-6  # 50 um of total play: +-25 um of dead zone


def params(**kw) -> EmlaParameters:
    # deterministic and smooth friction, so the reference problem is well-posed between the
    # contact events (the stick band has its own reference in tests/test_stiction.py)
    return EmlaParameters(compliance=True, backlash=PLAY, **kw).ideal()


def test_the_screw_force_is_the_dead_zone_of_the_spring_damper_by_hand():
    m = EmlaModel(params())
    k, d, g = m.k_s, m.d_s, PLAY / 2
    assert m.screw_force(0.1 + 10e-6, 0.01, 0.1, 0.0, 0.0) == 0.0  # inside the play
    assert m.screw_force(0.1 - 24e-6, -0.01, 0.1, 0.0, 0.0) == 0.0
    got = m.screw_force(0.1 + 40e-6, 0.002, 0.1, 0.001, 0.0)
    assert got == pytest.approx(k * (40e-6 - g) + d * 0.001, rel=1e-12)
    got = m.screw_force(0.1 - 40e-6, -0.002, 0.1, 0.0, 0.0)
    assert got == pytest.approx(k * (-40e-6 + g) + d * -0.002, rel=1e-12)
    # without backlash the spring-damper of the two-mass model
    m0 = EmlaModel(EmlaParameters(compliance=True))
    assert m0.screw_force(0.1 + 10e-6, 0.0, 0.1, 0.0, 0.0) == pytest.approx(m0.k_s * 10e-6)


def test_a_preloaded_screw_takes_up_the_play_and_its_energy_is_the_springs():
    P = params()
    y = equilibrium_state(P, 0.1, 25e3)
    assert y[2] - y[4] == pytest.approx(25e3 / P.k_screw + PLAY / 2, rel=1e-12)
    assert EmlaModel(P).screw_force(y[2], 0.0, y[4], 0.0, 25e3) == pytest.approx(25e3)
    assert stored_energy(P, y)["E_spring"] == pytest.approx(0.5 * 25e3**2 / P.k_screw)
    y = equilibrium_state(P, 0.1, -1e3)
    assert y[2] - y[4] == pytest.approx(-1e3 / P.k_screw - PLAY / 2, rel=1e-12)


def _reference(P, u_steps, y0):
    """The flux-linkage form of the model (``EmlaModel``'s parts) with the contact mode held
    between events: mode 0 inside the play (no screw force), +1 / -1 in contact on either
    side; the integration stops at each |x_m - x| = play/2 crossing and goes on in the new
    mode (LSODA, rtol 1e-11), sampled at the 1 ms step ends."""
    m = EmlaModel(P)
    g = P.backlash / 2

    def force(y, mode):
        dx, dv = y[2] - y[4], y[3] - y[5]
        return 0.0 if mode == 0 else m.k_s * (dx - mode * g) + m.d_s * dv

    def f(t, y, uq, mode):
        iq, lam, xm, vm, x, v = y
        psi_t, psi_hp = m.flux(xm)
        id_, id0 = m.currents(lam, psi_t)
        uq_, ud_ = m.inverter(uq, 0.0, 1.0, iq, id0)
        diq, dlam = m.electrical(uq_, ud_, iq, lam, id_, m.pc * vm)
        F_t = force(y, mode)
        tau_net = m.net_torque(m.torque(iq, lam, id_, psi_hp), F_t, vm)
        return [diq, dlam, vm, tau_net / m.J1c, v, F_t / m.M]

    def enter_hi(t, y, uq, mode):
        return (y[2] - y[4]) - g if mode == 0 else 1.0

    def enter_lo(t, y, uq, mode):
        return (y[2] - y[4]) + g if mode == 0 else -1.0

    def leave(t, y, uq, mode):
        return mode * ((y[2] - y[4]) - mode * g) if mode != 0 else 1.0

    for ev in (enter_hi, enter_lo, leave):
        ev.terminal = True
    enter_hi.direction, enter_lo.direction, leave.direction = 1, -1, -1
    # current form -> flux form: lam_d = L_d i_d + psi(theta_e)
    y = list(y0)
    y[1] = P.L_d * y0[1] + m.flux(y0[2])[0]
    dx = y[2] - y[4]
    mode = 0 if abs(dx) <= g else (1 if dx > 0 else -1)
    out, modes = [list(y0)], [mode]
    for k, uq in enumerate(u_steps):
        t, t1 = k * H, (k + 1) * H
        while t < t1:
            sol = solve_ivp(
                f, (t, t1), y, args=(uq, mode), method="LSODA", rtol=1e-11, atol=1e-14,
                events=(enter_hi, enter_lo, leave),
            )  # fmt: skip
            assert sol.success, sol.message
            y, t = list(sol.y[:, -1]), sol.t[-1]
            if sol.status == 1:
                mode = (1 if sol.t_events[0].size else -1) if mode == 0 else 0
        yc = list(y)
        yc[1] = (y[1] - m.flux(y[2])[0]) / P.L_d
        out.append(yc)
        modes.append(mode)
    return np.array(out), np.array(modes)


def _run(P, u_steps, substeps=None):
    plant = EmlaPlant(P, x0=0.1, substeps=substeps)
    got = [list(plant.y)]
    for uq in u_steps:
        plant.step(uq, 0.0, 0.0)
        got.append(list(plant.y))
    return np.array(got)


def test_a_reversing_drive_crosses_the_play_as_the_event_located_reference():
    """The motor reverses twice: the screw leaves contact, the motor side crosses the play
    while the rod coasts, and contact is taken up on the other side; the plant (RK4
    sub-steps over the model's dead zone) follows the event-located reference.  Contact
    makes the screw force jump by d_screw (v_m - v), which a fixed sub-step integrates to
    first order: the error shrinks in proportion to the sub-step (measured: 4x the
    sub-steps, about 4x smaller), and at the default 24 per ms the rod is within 1.2 um (a
    fifth of the position sensor's quantum) of the reference."""
    P = params()
    u_steps = [25.0 * math.sin(2 * math.pi * 5 * k * H) for k in range(300)]
    got = _run(P, u_steps)
    ref, modes = _reference(P, u_steps, got[0])
    # the play is crossed: contact on both sides and free flight in between
    assert {-1, 0, 1} <= set(modes.tolist())
    assert np.max(np.abs(ref[:, 3])) > 5e-3
    dx = got[:, 2] - got[:, 4]
    assert np.max(dx) > PLAY / 2 and np.min(dx) < -PLAY / 2
    err = np.max(np.abs(got - ref), axis=0)
    assert err[4] < 1.5e-6  # rod position [m]
    assert err[2] < 5e-9  # motor side [m]
    assert err[0] < 1e-3  # i_q [A]
    # first order in the sub-step: 4x the sub-steps, the rod's error 3-5x smaller
    fine = np.max(np.abs(_run(P, u_steps, substeps=96) - ref), axis=0)
    assert 3.0 < err[4] / fine[4] < 5.0
    assert fine[4] < 4e-7


def test_backlash_needs_the_two_mass_model_and_a_bounded_play():
    with pytest.raises(ValueError, match=r"backlash=2e-05 needs compliance = true"):
        EmlaParameters(backlash=20e-6)
    with pytest.raises(ValueError, match=r"backlash=-1e-06 must be >= 0"):
        EmlaParameters(compliance=True, backlash=-1e-6)
    with pytest.raises(ValueError, match=r"backlash=0.01 must be <= 0.001"):
        EmlaParameters(compliance=True, backlash=0.01)


@pytest.mark.parametrize("supply", [False, True])
def test_the_dead_zone_is_the_same_in_every_form_to_the_bit(compiled, supply):
    """The two-mass right-hand side with backlash: EmlaModel.rhs, the inlined one of
    plant_model/fast.py interpreted and compiled agree to the last bit, inside the play
    and in contact on either side."""
    from plant_model import fast

    P = EmlaParameters(compliance=True, backlash=1e-4, supply_disturbance=supply)
    m = EmlaModel(P)
    c_rhs, py_rhs = compiled.make_inline_rhs(m), fast.make_inline_rhs(m)
    rng = np.random.default_rng(3)
    inside = 0
    for _ in range(80):
        y = [
            rng.normal(0, 30),
            0.25 + rng.normal(0, 0.02),
            rng.uniform(0, 0.3),
            rng.normal(0, 0.05),
        ]
        y += [y[2] - rng.normal(0, 1e-4), y[3] + rng.normal(0, 1e-3)]
        inside += abs(y[2] - y[4]) <= 5e-5
        args = (rng.uniform(0, 10), y, rng.normal(0, 400), rng.normal(0, 200), rng.normal(0, 2e4))
        assert c_rhs(*args) == py_rhs(*args) == m.rhs(*args)
    assert 10 < inside < 70  # both sides of the dead zone's edge were taken
