"""Physics cross-checks of the plant against hand-derived results and conservation laws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from emla_controller_fmu import PidController, PidParameters, QuinticTrajectory
from plant_model import EmlaParameters, EmlaPlant, equilibrium_state, make_terms, stored_energy
from plant_model.load import LoadProfile

H = 1e-3


def test_parameter_table_matches_datasheet():
    P = EmlaParameters()
    assert P.Kt_rms == pytest.approx(1.6, rel=1e-12)  # 1.6 N m/A rms
    assert P.p * P.psi_pm == pytest.approx(0.7542, abs=1e-4)  # V s/rad
    assert 37.0 / 23.1 == pytest.approx(P.Kt_rms, rel=0.002)  # nominal point
    assert 77.0 / 48.2 == pytest.approx(P.Kt_rms, rel=0.002)  # continuous point
    assert P.u_max == pytest.approx(310.0, abs=0.5)
    # no-load speed: back-EMF at 3877 rpm within the voltage limit (+-2 %)
    w_nl = P.u_max / (P.p * P.psi_pm) * 60 / (2 * math.pi)
    assert w_nl == pytest.approx(3877, rel=0.02)
    # rated point 37 N m at 3000 rpm fits the inverter with i_d = 0
    we = P.p * 3000 * 2 * math.pi / 60
    iq = 37.0 / P.k_tau
    uq = P.R_s * iq + we * P.psi_pm
    ud = -we * P.L_q * iq
    assert math.hypot(uq, ud) < P.u_max
    # holding 25 kN when back-driven: about 5 N m (paper Section VII)
    assert P.hold_torque_backdriving(25e3) == pytest.approx(5.0, abs=0.1)
    # the paper trajectory's 0.03125 m/s stays under rated speed
    assert 0.03125 * P.c_RL * 60 / (2 * math.pi) < 3000


def test_locked_rotor_current_step_time_constant():
    """Rotor held (huge inertia): i_q(t) = (U/R)(1 - exp(-t R/L_q)) exactly."""
    P = EmlaParameters().ideal().with_(J_m=1e9)
    plant = EmlaPlant(P)
    U = 10.0
    tau_e = P.L_q / P.R_s
    ts, iqs = [], []
    for _ in range(int(5 * tau_e / H)):
        plant.step(U, 0.0, 0.0)
        ts.append(plant.t)
        iqs.append(plant.y[0])
    ts, iqs = np.array(ts), np.array(iqs)
    analytic = U / P.R_s * (1 - np.exp(-ts / tau_e))
    assert np.max(np.abs(iqs - analytic)) < 1e-6 * U / P.R_s
    # fitted time constant from the log of the remaining current
    rem = np.log(1 - iqs[: len(ts) // 2] * P.R_s / U)
    slope = np.polyfit(ts[: len(ts) // 2], rem, 1)[0]
    assert -1 / slope == pytest.approx(tau_e, rel=1e-4)


def test_no_load_speed_is_back_emf_balance():
    """Frictionless: steady speed = u_q / (p psi_pm) with u_d = 0 and i = 0."""
    P = EmlaParameters().ideal().with_(F_coulomb=0.0, F_static=0.0, b_visc=0.0, B_m=0.0)
    plant = EmlaPlant(P)
    U = 150.0
    for _ in range(3000):
        plant.step(U, 0.0, 0.0)
    w_expected = U / (P.p * P.psi_pm)
    assert plant.omega_m == pytest.approx(w_expected, rel=1e-4)
    assert abs(plant.y[0]) < 1e-2 and abs(plant.y[1]) < 1e-2


def test_no_load_speed_with_friction_matches_steady_state_solution():
    """With friction: the plant settles where the independently solved dq balance says."""
    P = EmlaParameters().ideal()
    plant = EmlaPlant(P)
    U = 150.0
    for _ in range(4000):
        plant.step(U, 0.0, 0.0)

    c = P.c_RL

    def balance(z):
        iq, id_, v = z
        we = P.p * c * v
        sv = math.tanh(v / P.v_smooth)
        F_f = (
            P.F_coulomb + (P.F_static - P.F_coulomb) * math.exp(-((v / P.v_stribeck) ** 2))
        ) * sv + P.b_visc * v
        tau = 1.5 * P.p * (P.psi_pm * iq + (P.L_d - P.L_q) * id_ * iq)
        return [
            U - P.R_s * iq - we * (P.L_d * id_ + P.psi_pm),
            0.0 - P.R_s * id_ + we * P.L_q * iq,
            tau - P.B_m * c * v - F_f / c,
        ]

    iq, id_, v = fsolve(balance, [0.5, 1.0, U / (P.p * P.psi_pm) / c], xtol=1e-13)
    assert plant.y[3] == pytest.approx(v, rel=1e-6)
    assert plant.y[0] == pytest.approx(iq, rel=1e-4)
    assert plant.y[1] == pytest.approx(id_, rel=1e-4)


def test_holding_25kN_in_back_driving_needs_the_table_torque():
    """Creeping inward under 25 kN: the motor torque is F eta_back / c_RL minus friction."""
    P = EmlaParameters().ideal()
    g = make_terms(P)
    F = 25e3
    v = -2e-3  # slow descent, well past the smooth-sign band
    c = P.c_RL

    # torque that makes the acceleration zero at this velocity (model is linear in tau)
    def acc(tau_iq):
        iq = tau_iq / P.k_tau
        return g(0.0, (iq, 0.0, 0.1, v), 0.0, 0.0, F)[0][3]

    a0, a1 = acc(0.0), acc(1.0)
    tau_hold = -a0 / (a1 - a0)
    F_f = (
        P.F_coulomb + (P.F_static - P.F_coulomb) * math.exp(-((v / P.v_stribeck) ** 2))
    ) * math.tanh(v / P.v_smooth) + P.b_visc * v
    expected = P.hold_torque_backdriving(F) + F_f / c + P.B_m * c * v
    assert tau_hold == pytest.approx(expected, rel=1e-6)
    assert P.hold_torque_backdriving(F) == pytest.approx(F * 0.8 / c)
    assert 4.0 < tau_hold < 5.0  # the paper's "about 5 N m" residual, friction helps
    # and driving outward against it needs F / (eta_drive c) plus friction
    v = 2e-3

    def acc2(tau_iq):
        return g(0.0, (tau_iq / P.k_tau, 0.0, 0.1, v), 0.0, 0.0, F)[0][3]

    a0, a1 = acc2(0.0), acc2(1.0)
    assert -a0 / (a1 - a0) > P.hold_torque_driving(F)


def test_closed_loop_hold_under_load_settles_in_static_band():
    """A PID holding position under 25 kN ends with a torque inside the static band (the
    static mesh losses and the breakaway)."""
    P = EmlaParameters().ideal()
    plant = EmlaPlant(P, x0=0.1)
    pid = PidController(PidParameters())
    load = LoadProfile("0:0; 0.5:25000")
    for k in range(3000):
        uq, ud = pid.step(0.1, 0.0, plant.x, plant.v, plant.i_q, plant.i_d)
        plant.step(uq, ud, load(k * H))
    F = 25e3
    lo = P.hold_torque_backdriving(F) - P.F_static / P.c_RL
    hi = P.hold_torque_driving(F) + P.F_static / P.c_RL
    assert lo <= plant.tau_m <= hi
    assert abs(plant.x_true - 0.1) < 1e-4


def test_energy_balance_over_loaded_run():
    """Electrical energy in = copper + friction + d(kinetic + magnetic) + work on load."""
    P = EmlaParameters().with_(u_noise=0.0, measurement_noise=False, quantize_x=False)
    # drive a loaded outward stroke with the PID to record realistic voltages
    traj = QuinticTrajectory([(0, 0.1), (1.0, 0.115), (1.2, 0.115)])
    plant = EmlaPlant(P, x0=0.1, F_L0=25e3)
    pid = PidController(PidParameters())
    inputs = []
    for k in range(1200):
        xr, vr, _ = traj.evaluate(k * H)
        uq, ud = pid.step(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d)
        inputs.append((uq, ud, 25e3))
        plant.step(uq, ud, 25e3)
    g = make_terms(P)
    y = np.array(equilibrium_state(P, 0.1, 25e3) + (0.0,) * 4)  # + E_in, E_cu, E_fr, W_L

    def rhs(t, z, uq, ud, FL):
        dy, aux = g(t, z[:4], uq, ud, FL)
        return list(dy) + [aux["P_el"], aux["P_cu"], aux["P_fric"], aux["P_load"]]

    E0 = stored_energy(P, y[:4])
    for k, (uq, ud, FL) in enumerate(inputs):
        sol = solve_ivp(
            rhs, (k * H, (k + 1) * H), y, args=(uq, ud, FL), method="DOP853", rtol=1e-10, atol=1e-12
        )
        y = sol.y[:, -1]
    E1 = stored_energy(P, y[:4])
    E_in, E_cu, E_fr, W_L = y[4:]
    dE = sum(E1.values()) - sum(E0.values())
    residual = E_in - (E_cu + E_fr + W_L + dE)
    scale = abs(E_cu) + abs(E_fr) + abs(W_L) + abs(E_in)
    assert abs(residual) < 0.005 * scale
    assert abs(residual) < 1e-6 * scale  # in fact exact to solver tolerance
    assert W_L == pytest.approx(25e3 * 0.015, rel=0.05)  # the run did real work
    assert E_fr > 0 and E_cu > 0
    # the sub-stepped plant followed the same trajectory
    assert plant.y[2] == pytest.approx(y[2], abs=1e-7)


def test_standard_normals_are_the_draws_of_random_gauss_to_the_bit():
    """The plant draws its noise in blocks with ``_standard_normals``; block by block it
    must give exactly what one ``rng.gauss(0.0, sigma)`` call per value gives, including
    the Box-Muller value ``random.gauss`` keeps for its next call."""
    import random as _random

    from plant_model.normal_streams import _standard_normals

    ours, ref = _random.Random("emla:7:sensors"), _random.Random("emla:7:sensors")
    pick = _random.Random(3)
    for _ in range(3000):
        n = pick.randint(1, 5)
        sigma = pick.choice([1.0, 0.3, 2e-5, 7.5])
        got = [0.0 + z * sigma for z in _standard_normals(ours, n)]
        want = [ref.gauss(0.0, sigma) for _ in range(n)]
        assert got == want
        assert ours.getstate() == ref.getstate()
        assert ours.gauss_next == ref.gauss_next


@pytest.mark.parametrize("x_noise", [0.0, 2e-6])
def test_plant_noise_is_one_random_gauss_call_per_value(x_noise):
    """The plant draws its noise ahead in blocks (``_NormalStream``); what it applies is
    still one ``rng.gauss(0.0, sigma)`` per value of each stream, in the documented order
    (inverter: u_q, u_d; sensors: x if x_noise > 0, v, i_q, i_d), across block ends."""
    import random as _random

    P = EmlaParameters().with_(seed=11, quantize_x=False, x_noise=x_noise)
    plant = EmlaPlant(P, x0=0.05)
    inv = _random.Random("emla:11:inverter")
    sen = _random.Random("emla:11:sensors")

    def expect_sensors():
        iq, id_, x, v = plant.y
        if x_noise:
            assert plant.x == x + sen.gauss(0.0, P.x_noise)
        else:
            assert plant.x == x
        assert plant.v == v + sen.gauss(0.0, P.v_noise)
        assert plant.i_q == iq + sen.gauss(0.0, P.i_noise)
        assert plant.i_d == id_ + sen.gauss(0.0, P.i_noise)

    expect_sensors()  # the samples taken at reset
    twin = EmlaPlant(P.with_(u_noise=0.0), x0=0.05)  # no inverter noise: add it by hand
    for k in range(700):  # > NOISE_BLOCK values of both streams
        u_q, u_d = 40.0 * math.sin(0.01 * k), 3.0
        plant.step(u_q, u_d, 0.0)
        twin.step(u_q + inv.gauss(0.0, P.u_noise), u_d + inv.gauss(0.0, P.u_noise), 0.0)
        assert plant.y == twin.y
        expect_sensors()


def test_plant_snapshot_mid_block_continues_identically():
    """A snapshot holds each noise stream's generator state and the values drawn ahead:
    restoring it (also after a JSON round trip, as FMU state) continues bit for bit."""
    import json

    from fmu_src.base import from_json, to_json

    plant = EmlaPlant(EmlaParameters().with_(seed=4))

    def run(n):
        out = []
        for k in range(n):
            plant.step(25.0 * math.cos(0.003 * k), -1.0, 500.0)
            out.append((plant.x, plant.v, plant.i_q, plant.i_d, plant.tau_m, *plant.y))
        return out

    run(45)  # part of the first block of each stream is read
    assert 0 < plant._noise_m.stream.pos < plant._noise_m.stream.n
    snap = plant.get_snapshot()
    first = run(300)
    plant.set_snapshot(snap)
    assert run(300) == first
    plant.set_snapshot(from_json(json.loads(json.dumps(to_json(snap)))))
    assert run(300) == first


def test_rigid_step_sensors_equal_the_general_sampling():
    """The rigid step computes the sensor outputs inline; without measurement noise they
    equal what ``_sample`` (reset, restore, compliant model) computes from the state."""
    P = EmlaParameters().with_(measurement_noise=False, seed=2)
    plant = EmlaPlant(P, x0=0.3)
    names = ("x", "v", "i_q", "i_d", "x_true", "v_true", "tau_m", "omega_m")
    for k in range(400):
        plant.step(120.0 * math.sin(0.02 * k), 10.0 * math.cos(0.05 * k), 3000.0)
        inline = [getattr(plant, n) for n in names]
        plant._flux_x = None  # recompute the flux terms too
        plant._sample()
        assert [getattr(plant, n) for n in names] == inline


@pytest.mark.parametrize("torque_interface", [False, True])
def test_sensor_outputs_follow_the_reference_model(torque_interface):
    """The step module's sensors (``fast.Sensors``) against the reference model's parts,
    without measurement noise: tau_m is ``EmlaModel.torque`` at the state (flux terms by
    ``EmlaModel.flux``), omega_m = c_RL v, x is ``EmlaModel.quantize`` of x_true, and the
    other readings are the state itself; bit for bit, in both interfaces."""
    P = EmlaParameters().with_(measurement_noise=False, seed=5, torque_interface=torque_interface)
    plant = EmlaPlant(P, x0=0.2)
    m = plant.model
    for k in range(300):
        plant.step(80.0 * math.sin(0.02 * k), 5.0, 2000.0, 4.0 * math.sin(0.01 * k))
        iq, id_, x, v = plant.y
        psi_t, psi_hp = m.flux(x)
        assert plant.tau_m == m.torque(iq, P.L_d * id_ + psi_t, id_, psi_hp)
        assert plant.omega_m == P.c_RL * v
        assert (plant.x_true, plant.v_true) == (x, v)
        assert plant.x == m.quantize(x)
        assert (plant.v, plant.i_q, plant.i_d) == (v, iq, id_)


def test_position_quantizer_by_hand():
    """The position sensor (``EmlaModel.quantize``, 1.5 m over 2^18 quanta): the nearest
    quantum, half a quantum up, clamped to 0 and to the range's top quantum; a NaN
    position reads NaN."""
    m = EmlaPlant(EmlaParameters()).model
    q = 1.5 / 2**18
    assert m.quantize(0.1) == round(0.1 / q) * q
    assert m.quantize(10.4 * q) == 10 * q
    assert m.quantize(10.5 * q) == 11 * q
    assert m.quantize(-0.2) == 0.0
    assert m.quantize(-0.4 * q) == 0.0
    assert m.quantize(2.0) == (2**18 - 1) * q
    assert m.quantize(float("inf")) == (2**18 - 1) * q
    assert math.isnan(m.quantize(float("nan")))


def test_plant_accepts_huge_finite_inputs():
    """The finite check's fast path sums the inputs; a sum that overflows is not an
    error when every input is finite (the voltage limit then applies).  Bad input:
    a command of 1e200 V gets the inverter's limit voltage, not zero."""
    plant = EmlaPlant()
    plant.step(1.5e308, 1.5e308, 0.0)
    assert all(math.isfinite(v) for v in plant.y)
    # any command beyond the inverter gives the limit voltage in its direction: the
    # same motion for 1e6 V and 1e200 V (|u|^2 of the latter would overflow to inf)
    runs = []
    for u in (1e6, 1e200, 1.7e308):
        p = EmlaPlant()
        for _ in range(50):
            p.step(u, 0.0, 0.0)
        runs.append(p.y)
    assert runs[0][0] > 10.0  # the current built up
    for y in runs[1:]:
        assert y == pytest.approx(runs[0], rel=1e-4)
    with pytest.raises(ValueError, match="plant input u_d=nan"):
        plant.step(1.5e308, float("nan"), 0.0)
