"""DRS-BLF law against hand-computed values, barrier handling, saturation, adaptation."""

from __future__ import annotations

import math
import random

import pytest

from emla_controller_fmu import (
    GAIN_NAMES,
    DrsBlfController,
    DrsBlfParameters,
    barrier_phi,
    sat,
    sat_split,
)


def make(**kw):
    base = dict(
        beta_1=2.0,
        beta_2=3.0,
        beta_3=4.0,
        beta_4=5.0,
        kappa_1=0.5,
        kappa_2=1.5,
        kappa_3=2.5,
        kappa_4=3.5,
        zeta_1=0.01,
        zeta_2=0.02,
        zeta_3=0.03,
        zeta_4=0.04,
        epsilon_1=10.0,
        epsilon_2=100.0,
        epsilon_3=5.0,
        epsilon_4=6.0,
        rho_1=0.01,
        rho_2=0.1,
        rho_3=50.0,
        rho_4=20.0,
        theta0_1=1.0,
        theta0_2=2.0,
        theta0_3=3.0,
        theta0_4=4.0,
        k_tau=1.2,
    )
    base.update(kw)
    return DrsBlfController(DrsBlfParameters(**base))


def test_each_subsystem_against_hand_computed_values():
    c = make()
    uq, ud = c.step(x_ref=0.100, v_ref=0.010, x=0.102, v=0.012, i_q=3.0, i_d=0.5)
    # subsystem 1: e1 = 0.002, phi1 = 0.002 / (1e-4 - 4e-6) = 20.833333...
    e1 = 0.002
    phi1 = 0.002 / (0.01**2 - 0.002**2)
    assert c.e[0] == pytest.approx(e1, rel=1e-12)
    assert c.phi[0] == pytest.approx(20.833333333333332, rel=1e-12)
    u1 = -0.5 * (10.0 * 0.002 + 0.01 * 1.0 * phi1)  # = -0.114166...
    assert c.u1 == pytest.approx(-0.11416666666666667, rel=1e-12)
    # subsystem 2: e2 = (0.012 - 0.010) - u1 = 0.1161666..
    e2 = 0.002 - u1
    phi2 = e2 / (0.1**2 - e2**2)
    assert phi2 < 0  # e2 > rho2 = 0.1 here: beyond the barrier -> held, flagged
    c2 = make(rho_2=0.2)
    c2.step(x_ref=0.100, v_ref=0.010, x=0.102, v=0.012, i_q=3.0, i_d=0.5)
    phi2 = e2 / (0.2**2 - e2**2)
    assert c2.e[1] == pytest.approx(0.11616666666666667, rel=1e-12)
    u2 = -0.5 * (100.0 * e2 + 0.02 * 2.0 * phi2)
    assert c2.tau_ref == pytest.approx(u2, rel=1e-12)  # within torque limits
    assert c2.i_q_ref == pytest.approx(u2 / 1.2, rel=1e-12)
    e3 = 3.0 - u2 / 1.2
    phi3 = e3 / (50.0**2 - e3**2)
    assert c2.e[2] == pytest.approx(e3, rel=1e-12)
    assert c2.u_q == pytest.approx(-0.5 * (5.0 * e3 + 0.03 * 3.0 * phi3), rel=1e-12)
    phi4 = 0.5 / (20.0**2 - 0.25)
    assert c2.u_d == pytest.approx(-0.5 * (6.0 * 0.5 + 0.04 * 4.0 * phi4), rel=1e-12)
    # adaptation: exact solution over h = 1 ms with phi held
    a1 = math.exp(-2.0 * 0.5 * 1e-3)
    th1 = a1 * 1.0 + (1 - a1) * 0.01 * phi1**2 / (2 * 0.5)
    assert c2.theta[0] == pytest.approx(th1, rel=1e-12)
    a3 = math.exp(-4.0 * 2.5 * 1e-3)
    assert c2.theta[2] == pytest.approx(a3 * 3.0 + (1 - a3) * 0.03 * phi3**2 / (2 * 2.5), rel=1e-12)
    assert c.violated[1] and c.events[1] == 1 and math.isfinite(uq) and math.isfinite(ud)


def test_adaptation_is_exact_solution_of_eq20():
    """th(t+h) from the closed form equals a fine Euler integration of eq 20."""
    c = make()
    c.step(0.1, 0.0, 0.103, 0.0, 0.0, 0.0)
    phi = c.phi[0]
    beta, kappa, zeta = 2.0, 0.5, 0.01
    th = 1.0
    n = 100000
    dt = 1e-3 / n
    for _ in range(n):
        th += dt * (-beta * kappa * th + 0.5 * zeta * beta * phi * phi)
    assert c.theta[0] == pytest.approx(th, rel=1e-6)


def test_barrier_inside_at_and_beyond_rho():
    rho, m = 0.01, 0.01
    phi, viol = barrier_phi(0.005, rho, m)
    assert phi == pytest.approx(0.005 / (1e-4 - 2.5e-5)) and not viol
    edge = 0.99 * rho / (rho**2 - (0.99 * rho) ** 2)
    for e in (0.995 * rho, rho, 1.5 * rho, 1e6):
        phi, viol = barrier_phi(e, rho, m)
        assert phi == pytest.approx(edge) and math.isfinite(phi)
        assert viol == (e >= rho)
        phi_n, viol_n = barrier_phi(-e, rho, m)
        assert phi_n == pytest.approx(-edge) and viol_n == viol
    # sign is never flipped by the pole of e/(rho^2 - e^2)
    assert barrier_phi(2 * rho, rho, m)[0] > 0


def test_constraint_events_counted_once_per_excursion_and_law_pushes_back():
    c = make()
    c.step(0.1, 0.0, 0.1 + 0.02, 0.0, 0.0, 0.0)  # e1 = 2 rho1: violated
    assert c.violated[0] and c.events[0] == 1 and c.constraint_events >= 1
    assert c.u1 < 0 and math.isfinite(c.u_q) and math.isfinite(c.u_d)
    n = c.constraint_events
    c.step(0.1, 0.0, 0.1 + 0.03, 0.0, 0.0, 0.0)  # still outside: same excursion
    assert c.events[0] == 1
    c.step(0.1, 0.0, 0.1, 0.0, 0.0, 0.0)  # back inside
    assert not c.violated[0]
    c.step(0.1, 0.0, 0.1 - 0.02, 0.0, 0.0, 0.0)  # new excursion on the other side
    assert c.events[0] == 2 and c.u1 > 0
    assert c.constraint_events > n


def test_saturation_of_torque_and_voltages():
    c = make(epsilon_2=1e6, epsilon_3=1e6, epsilon_4=1e6, rho_2=1e3, rho_3=1e6, rho_4=1e6)
    c.step(0.1, 0.0, 0.105, 0.0, 0.0, 50.0)
    P = c.params
    assert c.tau_ref == P.tau_min and c.saturated[0]
    assert c.u_q == P.u_q_min and c.saturated[1]  # i_q* = tau_min / k_tau far below i_q
    assert c.u_d == P.u_d_min and c.saturated[2]
    # eq 8: Sat(u) = S1 u + S2 with eqs 9-10
    for u in (-500.0, -98.0, -3.0, 0.0, 7.0, 98.0, 1e4):
        s1, s2 = sat_split(u, -98.0, 98.0)
        assert s1 * u + s2 == pytest.approx(sat(u, -98.0, 98.0), abs=1e-12)
        assert 0 < s1 <= 1


def test_theta_stays_positive_with_paper_gains():
    """Paper gains (eq 100): beta_1 kappa_1 h = 1.098 > 1 would flip Euler's sign."""
    paper = dict(
        beta_1=11.2,
        beta_2=19.8,
        beta_3=4.75,
        beta_4=7.1,
        kappa_1=98,
        kappa_2=76,
        kappa_3=24,
        kappa_4=48,
        zeta_1=0.002,
        zeta_2=0.001,
        zeta_3=0.0001,
        zeta_4=0.0021,
        epsilon_1=0.005,
        epsilon_2=0.008,
        epsilon_3=0.001,
        epsilon_4=0.003,
    )
    c = DrsBlfController(DrsBlfParameters(**paper))
    rng = random.Random(1)
    for _ in range(5000):
        c.step(
            0.1,
            0.0,
            0.1 + rng.uniform(-0.02, 0.02),
            rng.uniform(-0.1, 0.1),
            rng.uniform(-80, 80),
            rng.uniform(-30, 30),
        )
        assert all(t > 0 for t in c.theta)
        assert all(math.isfinite(u) for u in (c.u_q, c.u_d, c.tau_ref))


def test_gain_vector_round_trip_and_names():
    assert len(GAIN_NAMES) == 16 and GAIN_NAMES[0] == "beta_1" and GAIN_NAMES[-1] == "epsilon_4"
    P = DrsBlfParameters()
    vec = [float(i + 1) for i in range(16)]
    Q = P.with_gains(vec)
    assert [Q.gains()[n] for n in GAIN_NAMES] == vec
    with pytest.raises(ValueError, match="16"):
        P.with_gains(vec[:-1])


def test_snapshot_round_trip():
    c = make()
    for k in range(10):
        c.step(0.1, 0.0, 0.1 + 0.001 * k, 0.0, 1.0, 0.1)
    snap = c.get_snapshot()
    a = [c.step(0.1, 0.0, 0.104, 0.0, 1.0, 0.1) for _ in range(5)]
    c.set_snapshot(snap)
    b = [c.step(0.1, 0.0, 0.104, 0.0, 1.0, 0.1) for _ in range(5)]
    assert a == b


@pytest.mark.parametrize(
    "name,value,match",
    [
        ("rho_1", 0.0, r"rho_1=0\.0 must be > 0"),
        ("rho_3", -1.0, r"rho_3=-1\.0 must be > 0"),
        ("beta_2", -0.5, r"beta_2=-0\.5 must be > 0"),
        ("kappa_4", float("nan"), r"kappa_4=nan must be a finite number"),
        ("theta0_1", 0.0, r"theta0_1=0\.0 must be > 0"),
        ("tau_max", -100.0, r"tau_max=-100\.0 must be greater than tau_min"),
        ("u_q_min", 300.0, r"u_q_max=300\.0 must be greater than u_q_min=300\.0"),
        ("barrier_margin", 1.5, r"barrier_margin=1\.5"),
        ("epsilon_1", float("inf"), r"epsilon_1=inf must be a finite number"),
    ],
)
def test_bad_parameters_raise_naming_the_parameter(name, value, match):
    with pytest.raises(ValueError, match=match):
        DrsBlfParameters(**{name: value})


def test_unknown_parameter_and_nonfinite_inputs():
    with pytest.raises(ValueError, match="unknown DRS-BLF parameter 'rho_5'"):
        DrsBlfParameters().with_(rho_5=1.0)
    c = DrsBlfController()
    before = c.get_snapshot()
    for kw in (
        dict(x=float("nan")),
        dict(v=float("inf")),
        dict(i_d=float("-inf")),
        dict(x_ref=float("nan")),
    ):
        args = dict(x_ref=0.1, v_ref=0.0, x=0.1, v=0.0, i_q=0.0, i_d=0.0)
        args.update(kw)
        (name,) = kw
        with pytest.raises(ValueError, match=f"DRS-BLF input {name}="):
            c.step(**args)
    assert c.get_snapshot() == before  # a rejected input changes nothing
    # the finite check sums the inputs first: an overflowing sum of finite inputs is
    # not an error (the barriers hold, the commands saturate)
    uq, ud = c.step(x_ref=0.1, v_ref=0.0, x=1.7e308, v=1.7e308, i_q=0.0, i_d=0.0)
    assert c.tau_ref == c.params.tau_min and c.violated[0]
    assert math.isfinite(uq) and math.isfinite(ud)


#: finite inputs whose errors overflow the law's arithmetic (inf - inf in e_2: a NaN
#: command; found by tests/test_properties.py)
OVERFLOWING_INPUTS = (0.0, -1.797693124862316e308, -1.797693134862316e307, 1e300, 0.0, 0.0)
OVERFLOW_MESSAGE = (
    r"DRS-BLF inputs x_ref=0\.0, v_ref=-1\.797693124862316e\+308, x=.* give a "
    r"non-finite command"
)


def test_finite_inputs_the_arithmetic_overflows_on_are_named():
    """A ValueError naming every input, and nothing changed (the compiled form:
    tests/test_compiled_law.py)."""
    c = DrsBlfController()
    c.step(0.05, 0.0, 0.0501, 0.0, 1.0, 0.0)
    before = c.get_snapshot()
    with pytest.raises(ValueError, match=OVERFLOW_MESSAGE):
        c.command(*OVERFLOWING_INPUTS)
    assert c.get_snapshot() == before


def test_step_barrier_equals_barrier_phi_to_the_bit():
    """``step`` applies ``barrier_phi`` to each subsystem: the same phi and violation
    flags for errors inside, at the held band and beyond rho_j."""
    P = DrsBlfParameters(rho_1=0.004, rho_2=0.01, rho_3=20.0, rho_4=10.0)
    rhos = (P.rho_1, P.rho_2, P.rho_3, P.rho_4)
    rng = random.Random(5)
    c = DrsBlfController(P)
    for _ in range(3000):
        x_ref, v_ref = 0.1, rng.gauss(0, 0.01)
        x = x_ref + rng.gauss(0, 0.004)
        v = rng.gauss(0, 0.02)
        i_q, i_d = rng.gauss(0, 25), rng.gauss(0, 12)
        c.step(x_ref, v_ref, x, v, i_q, i_d)
        for j in range(4):
            phi, viol = barrier_phi(c.e[j], rhos[j], P.barrier_margin)
            assert c.phi[j] == phi
            assert c.violated[j] == viol
    assert all(c.events)  # every subsystem went beyond its bound at some point
