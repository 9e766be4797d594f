"""Sampled-data stability limits (cosim.design.stability): closed forms, the delay, the design
rules, the committed gains' margins, and the nonlinear plant crossing the predicted limit."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cosim.design.boxes import default_bounds, margin_ok
from cosim.design.stability import (
    GAIN_MARGIN,
    closed_loop_matrix,
    current_loop_limit,
    drs_blf_design,
    gain_limit,
    gains_of,
    margins,
    pid_design,
    spectral_radius,
)
from cosim.engine.direct_loop import run_direct
from emla_controller_fmu import (
    DrsBlfController,
    DrsBlfParameters,
    PidParameters,
    QuinticTrajectory,
    parse_waypoints,
)
from emla_spec.registry import DEFAULT_INTERFACE, TORQUE
from plant_model import EmlaParameters, EmlaPlant

REPO = Path(__file__).resolve().parents[1]
P = EmlaParameters()
H = 1e-3


def test_current_loop_limit_closed_form_by_hand():
    # L = 6 mH, R = 0.25 Ohm, h = 1 ms: a = exp(-1/24), b = (1 - a) / R
    a = math.exp(-0.25e-3 / 6e-3)
    b = (1 - a) / 0.25
    assert current_loop_limit(6e-3, 0.25, H, "jacobi") == pytest.approx(1 / b, rel=1e-12)
    assert current_loop_limit(6e-3, 0.25, H, "gauss-seidel") == pytest.approx(
        (1 + a) / b, rel=1e-12
    )
    assert 1 / b == pytest.approx(6.126, abs=1e-3)  # about L / h
    assert (1 + a) / b == pytest.approx(12.002, abs=1e-3)  # about 2 L / h


def test_current_loop_limit_with_extra_delay_against_a_simulated_loop():
    """One more sample of delay lowers the q loop's limit from 6.13 to 3.86 V/A (epsilon_3
    = 2 K: 12.3 to 7.7 Ohm); checked by stepping i+ = a i + b u[k - d] just below and just
    above the limit, and the closed form at extra = 0."""
    L, R = 6e-3, 0.25
    a = math.exp(-R * H / L)
    b = (1 - a) / R
    assert current_loop_limit(L, R, H, "jacobi", extra=0) == pytest.approx(1 / b, rel=1e-12)
    k1 = current_loop_limit(L, R, H, "gauss-seidel", extra=1)  # one sample in all
    assert k1 == pytest.approx(1 / b, rel=1e-9)
    k2 = current_loop_limit(L, R, H, "jacobi", extra=1)
    assert k2 == pytest.approx(3.856, abs=1e-3)

    def grows(k: float, d: int = 2, n: int = 40000) -> bool:
        i, u = [1.0], [0.0] * d
        for _ in range(n):
            u.append(-k * i[-1])
            i.append(a * i[-1] + b * u[-1 - d])
        return abs(i[-1]) > 1.0

    assert not grows(0.995 * k2) and grows(1.005 * k2)
    with pytest.raises(ValueError, match=r"extra=-1: expected a whole number"):
        current_loop_limit(L, R, H, extra=-1)


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_bisection_finds_the_d_axis_closed_form(algorithm):
    """The d-axis loop is decoupled in the linear model: u_d = -K_4 i_d with
    K_4 = (epsilon_4 + zeta_4 theta0_4 / rho_4^2) / 2, so the epsilon_4 limit is twice the
    closed form less the barrier's initial gain."""
    d = DrsBlfParameters()
    g = gains_of("drs-blf", d)
    lim = gain_limit("drs-blf", g, "epsilon_4", P, H, algorithm)
    barrier = d.zeta_4 * d.theta0_4 / d.rho_4**2
    assert lim == pytest.approx(
        2 * current_loop_limit(P.L_d, P.R_s, H, algorithm) - barrier, rel=1e-5
    )


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("extra", [1, 2])
def test_extra_delay_in_the_loop_is_the_d_axis_closed_form_with_it(algorithm, extra):
    """``extra`` samples of command delay in the whole linearised loop: the d-axis limit
    is the closed loop's polynomial z^d (z - a) + b K (``current_loop_limit(extra=)``,
    itself held to a stepped loop above), the barrier's initial gain off it as before."""
    d = DrsBlfParameters()
    g = gains_of("drs-blf", d)
    lim = gain_limit("drs-blf", g, "epsilon_4", P, H, algorithm, extra=extra)
    barrier = d.zeta_4 * d.theta0_4 / d.rho_4**2
    closed = current_loop_limit(P.L_d, P.R_s, H, algorithm, extra=extra)
    assert lim == pytest.approx(2 * closed - barrier, rel=1e-5)
    assert lim < gain_limit("drs-blf", g, "epsilon_4", P, H, algorithm)


@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_one_more_sample_of_delay_is_the_next_algorithm(controller):
    """Gauss-Seidel with one sample of extra delay is the Jacobi loop, Jacobi with one
    the Gauss-Seidel loop with two: the same matrix, entry for entry."""
    g = gains_of(controller, {})
    for itf in (DEFAULT_INTERFACE, TORQUE):
        gs1 = closed_loop_matrix(controller, g, P, H, "gauss-seidel", itf, extra=1)
        assert np.array_equal(gs1, closed_loop_matrix(controller, g, P, H, "jacobi", itf))
        j1 = closed_loop_matrix(controller, g, P, H, "jacobi", itf, extra=1)
        assert np.array_equal(j1, closed_loop_matrix(controller, g, P, H, "gauss-seidel", itf, 2))
    with pytest.raises(ValueError, match=r"extra=-1: expected a whole number of samples >= 0"):
        closed_loop_matrix(controller, g, P, H, "jacobi", extra=-1)
    with pytest.raises(ValueError, match=r"extra=0.5"):
        closed_loop_matrix(controller, g, P, H, "jacobi", extra=0.5)


def test_the_delay_halves_the_current_limits():
    for L in (P.L_q, P.L_d):
        ratio = current_loop_limit(L, P.R_s, H, "jacobi") / current_loop_limit(
            L, P.R_s, H, "gauss-seidel"
        )
        assert 0.5 < ratio < 0.52
    g = {
        **gains_of("pid", PidParameters()),
        "Kp_x": 1.0,
        "Ki_x": 1.0,
        "Kd_x": 1.0,
        "Ki_i": 1e-3,
    }  # mechanics almost open: the PID's Kp_i limit is the d-axis one
    lim = {a: gain_limit("pid", g, "Kp_i", P, H, a) for a in ("jacobi", "gauss-seidel")}
    assert lim["jacobi"] == pytest.approx(current_loop_limit(P.L_d, P.R_s, H, "jacobi"), rel=1e-3)
    assert lim["jacobi"] / lim["gauss-seidel"] == pytest.approx(0.51, abs=0.01)


def test_barrier_gain_is_the_larger_of_start_and_adaptive_steady_state():
    """By hand: zeta = 2, kappa = 0.5, rho = 0.1, theta0 = 1.  At the start
    zeta theta0 / rho^2 = 200.  With e held at rho / 2: phi = 0.05 / 0.0075 = 20/3,
    theta_ss = zeta phi^2 / (2 kappa) = 800/9, phi' = (0.01 + 0.0025) / 0.0075^2 = 2000/9,
    so zeta theta_ss phi' = 2 * 800/9 * 2000/9 = 39506.2."""
    from cosim.design.stability import barrier_gain

    g = {"zeta_2": 2.0, "kappa_2": 0.5, "rho_2": 0.1, "theta0_2": 1.0}
    assert barrier_gain(g, 2) == pytest.approx(2 * (800 / 9) * (2000 / 9), rel=1e-12)
    g["kappa_2"] = 1e6  # a fast leak: the start dominates
    assert barrier_gain(g, 2) == pytest.approx(200.0, rel=1e-12)


def test_the_adaptive_gain_growth_under_load_is_what_the_margin_check_rejects():
    """A DRS-BLF whose velocity adaptation can grow without bound (slow leak, large zeta)
    passes the margin check at its start values but is rejected once the adaptation's
    steady state is counted; under a sustained load it does grow and slam the inverter."""
    g = {"zeta_2": 1.7, "kappa_2": 0.014, "beta_2": 2.8}
    assert not margin_ok("drs-blf", g, "jacobi")
    start_only = gains_of("drs-blf", {**g, "kappa_2": 1e9})  # the same start gains
    assert spectral_radius(closed_loop_matrix("drs-blf", start_only, P, H, "jacobi")) < 1
    plant = EmlaPlant(P, x0=0.05)
    traj = QuinticTrajectory(parse_waypoints("0:0.05; 2:0.05; 9:0.25; 12:0.25"))
    r = run_direct(
        traj,
        DrsBlfController(DrsBlfParameters(**g)),
        plant,
        lambda t: 25e3 if t >= 1.0 else 0.0,
        12.0,
    )
    late = r["t"] > 8.0
    assert r["theta_hat_2"][late].max() > 10.0  # the adaptation grew ...
    assert np.sqrt(np.mean(np.diff(r["u_q"][late]) ** 2)) > 20.0  # ... into chatter


def test_jacobi_matrix_is_the_zero_delay_one_with_a_held_command():
    """The Jacobi matrix has two more states (the held u_q, u_d); with the command fed
    back at once its plant block equals the Gauss-Seidel matrix."""
    g = gains_of("pid", PidParameters())
    gs = closed_loop_matrix("pid", g, P, H, "gauss-seidel")
    ja = closed_loop_matrix("pid", g, P, H, "jacobi")
    n = gs.shape[0]
    assert ja.shape == (n + 2, n + 2)
    np.testing.assert_allclose(ja[:n, :n] + ja[:n, n:] @ ja[n:, :n], gs, rtol=0, atol=1e-12)


def test_defaults_are_the_cascade_design_for_the_drives_timing():
    for name, value in pid_design(P, H, "jacobi").items():
        assert getattr(PidParameters(), name) == pytest.approx(value, rel=0.02), name
    for name, value in drs_blf_design(P, H, "jacobi").items():
        assert getattr(DrsBlfParameters(), name) == pytest.approx(value, rel=0.02), name
    for c in ("drs-blf", "pid"):
        assert margin_ok(c, {}, "jacobi")
        assert margin_ok(c, {}, "gauss-seidel")


@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_committed_gains_keep_the_gain_margin_in_both_timings(controller):
    """The committed tunings (cosim/params) keep every loop gain at most 1 / GAIN_MARGIN
    of its sampled-data limit with the delay, hence also without it."""
    gains = json.loads((REPO / "cosim" / "params" / f"{controller}_gains.json").read_text())
    for algorithm in ("jacobi", "gauss-seidel"):
        assert margin_ok(controller, gains["parameters"], algorithm), algorithm
        for m in margins(controller, gains["parameters"], P, H, algorithm):
            assert m.ratio <= 1 / GAIN_MARGIN + 1e-9, (algorithm, m)


@pytest.mark.slow
def test_search_boxes_end_at_the_margin_and_are_log_scaled():
    for c in ("drs-blf", "pid"):
        for algorithm in ("jacobi", "gauss-seidel"):
            boxes = default_bounds(c, algorithm=algorithm)
            assert all(b.log and 0 < b.lo < b.hi for b in boxes.values())
    b = default_bounds("drs-blf", algorithm="jacobi")["epsilon_4"]
    # (less the barrier's initial gain, 0.0025 of 10.25: see the d-axis test above)
    assert b.hi == pytest.approx(2 * current_loop_limit(P.L_d, P.R_s, H) / GAIN_MARGIN, rel=1e-3)
    # the DRS-BLF's outer gains end at the barrier's feasibility caps (rho of the defaults)
    d = DrsBlfParameters()
    boxes = default_bounds("drs-blf", algorithm="jacobi")
    assert boxes["epsilon_1"].hi == pytest.approx(2 * d.rho_2 / d.rho_1)
    assert boxes["epsilon_2"].hi == pytest.approx(2 * d.rho_3 * d.k_tau / d.rho_2)
    # zeta_1's box: the barrier's initial gain zeta_1 theta0_1 / rho_1^2 up to BARRIER_SHARE's
    # top share of epsilon_1's top (10 /s)
    from cosim.design.boxes import BARRIER_SHARE

    assert boxes["zeta_1"].hi == pytest.approx(BARRIER_SHARE[1] * 10.0 * d.rho_1**2 / d.theta0_1)
    # the box's mapping: u = 0 and 1 are its ends, geometric in between
    assert b.gain(0.0) == pytest.approx(b.lo) and b.gain(1.0) == pytest.approx(b.hi)
    assert b.gain(0.5) == pytest.approx(math.sqrt(b.lo * b.hi))
    assert b.unit(b.gain(0.3)) == pytest.approx(0.3)


def _chatter(eps3: float, algorithm: str) -> float:
    """RMS per-step change of u_q over 0.5 s holding position (ideal plant)."""
    params = DrsBlfParameters(epsilon_3=eps3)
    plant = EmlaPlant(P.ideal().with_(u_deadtime=0.0, u_noise=0.0), x0=0.05)
    traj = QuinticTrajectory(parse_waypoints("0:0.05; 1:0.05"))
    r = run_direct(
        traj, DrsBlfController(params), plant, lambda t: 2000.0, 0.5, algorithm=algorithm
    )
    return float(np.sqrt(np.mean(np.diff(r["u_q"][100:]) ** 2)))


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_nonlinear_plant_chatters_just_beyond_the_predicted_limit(algorithm):
    """Independent check of the linear analysis on the full plant model: the current
    loop at 0.8 of its predicted epsilon_3 limit is quiet, at 1.15 of it the voltage
    command oscillates and grows into the inverter limits."""
    g = gains_of("drs-blf", DrsBlfParameters())
    lim = gain_limit("drs-blf", g, "epsilon_3", P, H, algorithm)
    quiet, loud = _chatter(0.8 * lim, algorithm), _chatter(1.15 * lim, algorithm)
    assert quiet < 1.0
    assert loud > 50.0
    assert (
        spectral_radius(
            closed_loop_matrix("drs-blf", {**g, "epsilon_3": 0.8 * lim}, P, H, algorithm)
        )
        < 1.0
    )


@pytest.mark.parametrize(
    "controller, name, base",
    [
        ("drs-blf", "epsilon_2", {"zeta_1": 1e-12, "zeta_2": 1e-12, "epsilon_1": 1e-3}),
        ("pid", "Kd_x", {"Kp_x": 100.0, "Ki_x": 1e-2}),
    ],
)
def test_torque_interface_velocity_limit_has_its_closed_form(controller, name, base):
    """The torque interface's linear loop (cosim.design.stability.torque_plant_matrices): with a
    drive far faster than the exchange and no damping, the velocity loop is the inertia
    behind a pure gain, I dv/dt = tau.  tau = -K v through the Jacobi exchange's one
    sample of delay is z^2 - z + h K / I: stable for K < I / h; without the delay
    (Gauss-Seidel) |1 - h K / I| < 1: K < 2 I / h (the drive's 3 us lag takes 0.6 %)."""
    from cosim.design.stability import gain_limit, gains_of

    P = EmlaParameters().with_(B_m=0.0, b_visc=0.0)
    # a 1 MHz drive: beyond the range a drive is declared in (100 kHz), here only to take
    # the limit of a drive far faster than the exchange (the linear model reads it)
    object.__setattr__(P, "f_current", 1e6)
    g = gains_of(controller, {**base, name: 10.0})
    scale = 0.5 if controller == "drs-blf" else 1.0  # epsilon_2 / 2 is the DRS-BLF's K2
    jacobi = scale * gain_limit(controller, g, name, P, 1e-3, "jacobi", interface=TORQUE)
    gauss = scale * gain_limit(controller, g, name, P, 1e-3, "gauss-seidel", interface=TORQUE)
    assert jacobi == pytest.approx(P.I_eq / 1e-3, rel=1e-4)
    assert gauss == pytest.approx(2.0 * P.I_eq / 1e-3, rel=0.01)
    # the drive at its default 8 kHz and the plant's damping: the lag lowers the limit
    slower = scale * gain_limit(
        controller, g, name, EmlaParameters(), 1e-3, "jacobi", interface=TORQUE
    )
    assert 0.5 * jacobi < slower < jacobi


def test_torque_interface_tunes_no_current_loop_gain():
    from cosim.design.boxes import default_bounds
    from cosim.design.stability import limited

    assert limited("drs-blf", TORQUE) == ("epsilon_1", "epsilon_2")
    assert limited("pid", TORQUE) == ("Kp_x", "Ki_x", "Kd_x")
    assert set(default_bounds("pid", interface=TORQUE)) == {"Kp_x", "Ki_x", "Kd_x"}
    boxes = default_bounds("drs-blf", interface=TORQUE)
    assert not any(n.endswith(("_3", "_4")) for n in boxes) and len(boxes) == 8
    # the barrier cap of epsilon_2 is the torque limit's: an error at rho_2 commands at
    # most tau_max (98 N m / 0.05 m/s * 2 = 3920 N s)
    assert boxes["epsilon_2"].hi == pytest.approx(2 * 98.0 / 0.05)


def test_one_more_ms_leaves_the_voltage_drs_blf_current_gain_stable_but_short_of_its_margin():
    """The committed voltage DRS-BLF with 1 ms more delay in the linearised loop (the
    results page's "+1 ms" columns): every limit falls, epsilon_3 keeps less than the gain
    margin of 2 but stays stable, so the limit cycle the simulation shows at +1 ms is not
    the standstill loop's (docs/tuning.md, "Delay margin": the dq cross-coupling at speed)."""
    gains = json.loads((REPO / "cosim" / "params" / "drs-blf_gains.json").read_text())
    now = {m.name: m for m in margins("drs-blf", gains["parameters"], P, H, "jacobi")}
    later = {m.name: m for m in margins("drs-blf", gains["parameters"], P, H, "jacobi", extra=1)}
    assert all(later[n].limit < now[n].limit for n in now)
    assert now["epsilon_3"].ratio < 1 / GAIN_MARGIN < later["epsilon_3"].ratio < 1.0
