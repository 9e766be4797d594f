"""Stiction (``EmlaParameters.stiction``): the stick band against hand-computed breakaway
cases and against an independent event-located stick/slip solution (scipy solve_ivp).

The reference is the hard Karnopp model: in stick the rod is exactly still (v = 0) until
tau_m - tau_t leaves the breakaway band [lo, hi] (docs/plant.md, "Stiction"); in slip the
friction is the sliding one with s(v) = sgn v; a slip that reaches v = 0 with the drive
inside the band sticks.  The switching instants are located as solve_ivp events.  The
plant regularises this with the stick band |v| < v_stick and the restoring time constant
t_stick, and integrates it with fixed RK4 sub-steps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from emla_controller_fmu import PidController, PidParameters
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import LoadProfile
from plant_model.model import EmlaModel

H = 1e-3
F = 25e3  # the paper's load, pushing the rod inward


def stick_params(**kw) -> EmlaParameters:
    """Ideal electrics (no ripple, dead time, noise, quantizer), stiction on."""
    return EmlaParameters().ideal().with_(stiction=True, **kw)


def band(P: EmlaParameters, F_load: float) -> tuple[float, float]:
    """Motor torques that hold the rod still under F_load > 0, by hand: back-driven, the
    load's torque F/c less the static mesh loss (1 - eta_back) F/c and the breakaway
    F_s/c; pushing out, F/(eta_drive c) plus F_s/c."""
    c = P.c_RL
    return (F_load * P.eta_back / c - P.F_static / c, F_load / (P.eta_drive * c) + P.F_static / c)


def held_plant(P, tau0, x0=0.1, **kw):
    """A plant at rest under F with the steady current of torque tau0 (v = 0: i_q = u_q/R)."""
    plant = EmlaPlant(P, x0=x0, F_L0=F, **kw)
    y = list(plant.y)
    y[0] = tau0 / P.k_tau
    plant.set_snapshot((tuple(y),) + plant.get_snapshot()[1:])
    return plant


def u_for(P, tau):
    return P.R_s * tau / P.k_tau


def test_breakaway_band_by_hand():
    P = EmlaParameters()
    lo, hi = band(P, F)
    assert lo == pytest.approx(4.2276, abs=1e-4)  # 4.974 - 0.746 N m
    assert hi == pytest.approx(7.6538, abs=1e-4)  # 6.908 + 0.746 N m
    m = EmlaModel(P)
    tau_t = F / P.c_RL
    # at rest, a torque inside the band gives no acceleration, outside it the excess
    assert m.net_torque(5.0, F, 0.0) == 0.0
    assert m.net_torque(4.0, F, 0.0) == pytest.approx(4.0 - lo, rel=1e-12)
    assert m.net_torque(8.0, F, 0.0) == pytest.approx(8.0 - hi, rel=1e-12)
    # the load pulling outward: the roles of the efficiencies swap
    assert m.net_torque(-5.5, -F, 0.0) == 0.0
    assert m.net_torque(-8.0, -F, 0.0) == pytest.approx(-8.0 + hi, rel=1e-12)
    # off: the smooth model has no static friction at v = 0
    assert EmlaModel(P.with_(stiction=False)).net_torque(5.0, F, 0.0) == pytest.approx(
        5.0 - tau_t, rel=1e-12
    )


@pytest.mark.parametrize("tau", [4.3, 5.0, 6.2, 7.6])
def test_torque_inside_the_band_holds_the_rod_still(tau):
    P = stick_params()
    plant = held_plant(P, tau)
    uq = u_for(P, tau)
    for _ in range(2000):
        plant.step(uq, 0.0, F)
    assert plant.x_true == 0.1  # not a creep: not one bit of motion
    assert plant.v_true == 0.0
    assert plant.tau_m == pytest.approx(tau, rel=1e-9)


@pytest.mark.parametrize("tau, sign", [(4.1, -1.0), (7.8, 1.0)])
def test_torque_beyond_the_band_breaks_away_with_the_hand_computed_acceleration(tau, sign):
    P = stick_params()
    lo, hi = band(P, F)
    plant = held_plant(P, tau)
    uq = u_for(P, tau)
    plant.step(uq, 0.0, F)
    # the first step: the excess over the band's edge accelerates the inertia
    a = (tau - (hi if sign > 0 else lo)) / P.I_eq
    assert plant.v_true == pytest.approx(a * H, rel=0.02)
    assert plant.x_true - 0.1 == pytest.approx(0.5 * a * H * H, rel=0.05)
    for _ in range(49):
        plant.step(uq, 0.0, F)
    # it moves on, in the expected direction (slowly: at a fixed voltage the back-EMF
    # takes away about 3e4 N m per m/s of rod speed)
    assert sign * (plant.x_true - 0.1) > 2e-7
    assert sign * plant.v_true > 0.0


def _reference(P, u_steps, y0):
    """Event-located hard stick/slip solution of the ideal model (rigid, k_env = 0),
    sampled at the step ends; the inputs u_steps held over each 1 ms step like the
    plant's."""
    c, R, Ld, Lq, p, psi = P.c_RL, P.R_s, P.L_d, P.L_q, P.p, P.psi_pm
    tau_t = F / c
    Fc_c, dF_c = P.F_coulomb / c, (P.F_static - P.F_coulomb) / c
    Bv = P.b_visc / c + P.B_m * c
    lo, hi = band(P, F)

    def torque(iq, id_):
        return 1.5 * p * (psi * iq + (Ld - Lq) * id_ * iq)

    def f(t, y, uq, mode):
        iq, id_, x, v = y
        we = p * c * v
        diq = (uq - R * iq - we * (Ld * id_ + psi)) / Lq
        did = (-R * id_ + we * Lq * iq) / Ld
        if mode == 0:
            return [diq, did, 0.0, 0.0]
        s = mode
        loss = tau_t * (1 / P.eta_drive - 1) if s > 0 else -tau_t * (1 - P.eta_back)
        fr = (Fc_c + dF_c * math.exp(-((v / P.v_stribeck) ** 2))) * s + Bv * v
        return [diq, did, v, (torque(iq, id_) - tau_t - loss - fr) / P.I_eq]

    def ev_hi(t, y, uq, mode):
        return torque(y[0], y[1]) - tau_t - (hi - tau_t) if mode == 0 else 1.0

    def ev_lo(t, y, uq, mode):
        return torque(y[0], y[1]) - tau_t - (lo - tau_t) if mode == 0 else -1.0

    def ev_stop(t, y, uq, mode):  # s v > 0 while slipping; it starts from v = 0
        return mode * y[3] if mode != 0 else 1.0

    for ev in (ev_hi, ev_lo, ev_stop):
        ev.terminal = True
    ev_hi.direction, ev_lo.direction, ev_stop.direction = 1, -1, -1

    y, mode, out, modes = list(y0), 0, [list(y0)], [0]
    for k, uq in enumerate(u_steps):
        t, t1 = k * H, (k + 1) * H
        while t < t1:
            sol = solve_ivp(
                f,
                (t, t1),
                y,
                args=(uq, mode),
                method="LSODA",
                rtol=1e-11,
                atol=1e-13,
                events=(ev_hi, ev_lo, ev_stop),
            )
            assert sol.success, sol.message
            y, t = list(sol.y[:, -1]), sol.t[-1]
            if sol.status == 1:  # an event: switch the mode there
                tau = torque(y[0], y[1])
                if mode == 0:
                    mode = 1 if tau > 0.5 * (lo + hi) else -1
                else:
                    y[3] = 0.0
                    mode = 0 if lo <= tau <= hi else (1 if tau > hi else -1)
        out.append(y)
        modes.append(mode)
    return np.array(out), np.array(modes)


def test_stick_slip_sequence_matches_the_event_located_reference():
    """Held at 5 N m, the torque steps down past the band (the rod slips in), up inside it
    (it stops and sticks), up past it (slips out), back inside (sticks): position and
    speed follow the hard stick/slip solution, and so do the stick/slip intervals.
    The steps are large because at a held voltage the motor's back-EMF damps the rod
    with about 3e4 N m per m/s: a slip of 1 mm/s takes some 30 N m beyond the band."""
    P = stick_params()
    levels = [(0.2, 5.0), (0.5, -30.0), (0.9, 6.0), (1.2, 40.0), (1.6, 5.5)]

    def tau_of_t(t):
        return next(tau for t_end, tau in levels if t < t_end - 1e-12)

    plant = held_plant(P, 5.0)
    got, u_steps = [list(plant.y)], []
    for k in range(1600):
        uq = u_for(P, tau_of_t(k * H))
        u_steps.append(uq)
        plant.step(uq, 0.0, F)
        got.append(list(plant.y))
    got = np.array(got)
    ref, modes = _reference(P, u_steps, got[0])
    # both slip phases happen, both stick phases too
    assert {-1, 0, 1} <= set(modes.tolist())
    assert np.max(np.abs(ref[:, 3])) > 2e-3  # slips of mm/s, far outside the band
    assert np.max(np.abs(got[:, 2] - ref[:, 2])) < 5e-7  # position [m], 1/10 quantum
    assert np.max(np.abs(got[:, 3] - ref[:, 3])) < 1.5e-4  # speed: the band's width
    # i_q [A]: where the rod reverses through the band (t = 0.52 s, 1.21 s) the
    # friction's jump falls inside a sub-step; the speed error of ~4e-5 m/s that leaves
    # feeds the back-EMF, and the current is off by up to 0.14 A (of 24 A) for ~20 ms
    assert np.max(np.abs(got[:, 0] - ref[:, 0])) < 0.2
    assert np.max(np.abs(got[:500, 0] - ref[:500, 0])) < 2e-3
    # where the reference sticks, the plant's speed is inside the band and dies away
    stuck = modes == 0
    assert np.all(np.abs(got[stuck, 3]) < P.v_stick)
    assert abs(got[-1, 3]) < 1e-12 and modes[-1] == 0
    # and the last stick holds the position the reference holds
    assert got[-1, 2] == pytest.approx(ref[-1, 2], abs=5e-7)


@pytest.mark.parametrize("step_size", [1e-4, 1e-3, 4e-3, 2e-2])
def test_hold_for_any_communication_step(step_size):
    """A torque inside the band holds the rod at every step size (the sub-step rule keeps
    h <= 2 t_stick); a torque below it lets it slip in at every step size."""
    P = stick_params()
    for tau, moves in ((5.0, False), (3.5, True)):
        plant = held_plant(P, tau, step_size=step_size)
        uq = u_for(P, tau)
        for _ in range(int(round(0.5 / step_size))):
            plant.step(uq, 0.0, F)
        assert plant.last_substeps * 2 * P.t_stick >= step_size - 1e-15
        if moves:
            assert plant.x_true < 0.1 - 1e-5
        else:
            assert plant.x_true == 0.1


def test_fixed_substeps_too_long_for_the_stick_band_are_refused():
    P = stick_params()
    with pytest.raises(ValueError, match=r"substeps=2.*2\.0 t_stick"):
        EmlaPlant(P, step_size=4e-3, substeps=2)
    EmlaPlant(P, step_size=4e-3, substeps=4)  # h = 1 ms = 2 t_stick: accepted
    EmlaPlant(P.with_(stiction=False), step_size=4e-3, substeps=2)


@pytest.mark.parametrize(
    "name, value, match",
    [
        ("v_stick", 0.0, "v_stick=0.0 must be > 0"),
        ("v_stick", -1e-4, "v_stick=-0.0001 must be > 0"),
        ("t_stick", float("nan"), "t_stick=nan"),
        ("t_stick", 0.0, "t_stick=0.0 must be > 0"),
    ],
)
def test_bad_stiction_parameters_are_refused(name, value, match):
    with pytest.raises(ValueError, match=match):
        EmlaParameters(**{name: value})


def test_compliant_model_holds_the_motor_side_and_the_rod_settles():
    P = stick_params(compliance=True)
    plant = held_plant(P, 5.0)
    uq = u_for(P, 5.0)
    for _ in range(300):
        plant.step(uq, 0.0, F)
    y1 = list(plant.y)
    for _ in range(1000):
        plant.step(uq, 0.0, F)
    assert plant.y[2] == y1[2]  # motor side: stuck, still
    assert abs(plant.y[4] - y1[4]) < 1e-12  # the rod on the screw spring: settled
    assert abs(plant.v_true) < 1e-9
    # below the band it slips in, as the rigid model
    plant = held_plant(P, 3.5)
    for _ in range(500):
        plant.step(u_for(P, 3.5), 0.0, F)
    assert plant.x_true < 0.1 - 1e-5


def test_snapshot_restores_a_stuck_and_a_slipping_plant_exactly():
    """The stick band has no state of its own: the snapshot of (i_q, i_d, x, v) and the
    streams continues identically, stuck or slipping (all non-idealities on)."""
    P = EmlaParameters()
    for tau in (5.0, 3.8):
        plant = held_plant(P, tau)
        uq = u_for(P, tau)
        for _ in range(100):
            plant.step(uq, 0.0, F)
        snap = plant.get_snapshot()
        run1 = []
        for _ in range(200):
            plant.step(uq, 0.0, F)
            run1.append((plant.x, plant.v, plant.x_true, plant.v_true, plant.tau_m))
        plant.set_snapshot(snap)
        run2 = []
        for _ in range(200):
            plant.step(uq, 0.0, F)
            run2.append((plant.x, plant.v, plant.x_true, plant.v_true, plant.tau_m))
        assert run1 == run2


def test_pid_hold_under_25kN_stops_creeping():
    """The full default plant (stiction and every non-ideality on) under a PID: after the
    load step the rod stops (no creep), with a holding torque inside the band."""
    P = EmlaParameters()
    lo, hi = band(P, F)
    plant = EmlaPlant(P, x0=0.1)
    pid = PidController(PidParameters())
    load = LoadProfile("0:0; 0.5:25000")
    xs, taus = [], []
    for k in range(4000):
        uq, ud = pid.step(0.1, 0.0, plant.x, plant.v, plant.i_q, plant.i_d)
        plant.step(uq, ud, load(k * H))
        xs.append(plant.x_true)
        taus.append(plant.tau_m)
    tail = np.array(taus[-1000:])
    assert lo <= tail.mean() <= hi
    assert abs(xs[-1] - 0.1) < 1e-4
    creep = (xs[-1] - xs[-1001]) / 1.0  # m/s over the last second
    assert abs(creep) < 1e-7
