"""The torque interface: the servo drive's current loop inside the plant (docs/plant.md,
"Drive"), against independent references.

* the sampled-data loop against scipy (Radau, rtol 1e-10) of the continuous model between
  the fast samples, the drive's law written out again here (``ReferenceDrive``);
* the current-step response against the z-domain closed form of the sampled loop (exact)
  and the technical optimum's continuous closed form (overshoot 4.3 %, t_r = 4.7 T_sum);
* steady state: the commanded torque at standstill and at speed, and what the back-EMF
  feedforward does;
* the voltage limit and the anti-windup, against the same law without it;
* bad input; snapshots; the voltage interface unchanged.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

from fmu_src.base import from_json, to_json
from plant_model import EmlaParameters, EmlaPlant, make_rhs
from plant_model.model import EmlaModel, current_gains

T8 = 1.0 / 8000.0  # the default current-loop period


class ReferenceDrive:
    """The drive's law as docs/plant.md states it, written independently of
    ``plant_model.fast.CurrentLoop``: PI per axis (i_d* = 0), feedforward from the
    measured currents and speed, |u| <= U_dc / sqrt 3 by proportional scaling, and (with
    ``anti_windup``) back-calculation I += Ki T (e + (u_lim - u) / Kp)."""

    def __init__(self, P: EmlaParameters, anti_windup: bool = True):
        t_sum = 1.5 / P.f_current
        self.kp = (P.L_q / (2 * t_sum), P.L_d / (2 * t_sum))
        self.ki = (P.R_s / (2 * t_sum), P.R_s / (2 * t_sum))
        self.T = 1.0 / P.f_current
        self.P = P
        self.aw = anti_windup
        self.I = [0.0, 0.0]

    def __call__(self, tau_ref, iq, id_, v):
        P = self.P
        k_tau = 1.5 * P.p * P.psi_pm
        iq_ref = max(-P.i_max_drive, min(P.i_max_drive, tau_ref / k_tau))
        we = P.p * P.c_RL * v
        ff = (we * (P.L_d * id_ + P.psi_pm), -we * P.L_q * iq) if P.current_ff else (0.0, 0.0)
        e = [iq_ref - iq, 0.0 - id_]
        u = [ff[a] + self.kp[a] * e[a] + self.I[a] for a in (0, 1)]
        mag = math.hypot(*u)
        umax = P.U_dc / math.sqrt(3.0)
        ul = [x * umax / mag for x in u] if mag > umax else list(u)
        for a in (0, 1):
            ea = e[a] + ((ul[a] - u[a]) / self.kp[a] if self.aw else 0.0)
            self.I[a] += self.ki[a] * self.T * ea
        return ul, mag > umax


def reference_run(P, profile, n_steps, x0=0.5, v0=0.0, anti_windup=True, every_sample=False):
    """The drive (``ReferenceDrive``) on the continuous model (``make_rhs``) integrated
    by scipy between the fast samples: per 1 ms step (or per fast sample) the rows
    (i_q, i_d, x, v), and how many samples met the voltage limit."""
    f = make_rhs(P)
    drive = ReferenceDrive(P, anti_windup)
    N = round(1e-3 * P.f_current)
    H = 1e-3 / N
    y = np.array([0.0, 0.0, x0, v0])
    u_applied = [0.0, 0.0]
    rows, limited = [y.copy()], 0
    for k in range(n_steps):
        tau, FL = profile(k)
        for j in range(N):
            u_next, lim = drive(tau, y[0], y[1], y[3])
            limited += lim
            uq, ud = u_applied
            t0 = k * 1e-3 + j * H
            sol = solve_ivp(
                lambda t, z, uq=uq, ud=ud, FL=FL: f(t, z, uq, ud, FL),
                (t0, t0 + H),
                y,
                method="Radau",
                rtol=1e-10,
                atol=1e-12,
            )
            assert sol.success, sol.message
            y = sol.y[:, -1]
            u_applied = u_next
            if every_sample:
                rows.append(y.copy())
        if not every_sample:
            rows.append(y.copy())
    return np.array(rows), limited


def plant_run(P, profile, n_steps, x0=0.5, v0=0.0, **kw):
    plant = EmlaPlant(P, x0=x0, **kw)
    plant.reset(x0=x0, v0=v0)
    rows, limited = [list(plant.y)], 0
    for k in range(n_steps):
        tau, FL = profile(k)
        plant.step(0.0, 0.0, FL, tau)
        rows.append(list(plant.y))
        limited += plant.drive_limited
    return np.array(rows), limited


def deterministic(**changes) -> EmlaParameters:
    """The torque interface with the deterministic non-idealities on (flux harmonics,
    dead time, DC ripple), the random ones off, smooth friction (a well-posed ODE)."""
    return EmlaParameters(
        torque_interface=True,
        u_noise=0.0,
        measurement_noise=False,
        quantize_x=False,
        stiction=False,
        **changes,
    )


def balancing_load(P, tau, v):
    """Load force [N] whose torque, with losses and friction, balances tau at speed v."""
    m = EmlaModel(P)
    lo, hi = -1e6, 1e6
    for _ in range(200):
        F = 0.5 * (lo + hi)
        if m.net_torque(tau, F, v) > 0.0:
            lo = F
        else:
            hi = F
    return 0.5 * (lo + hi)


# --- (a) the sampled-data loop against scipy between the fast samples ------------------


@pytest.mark.slow
def test_sampled_loop_matches_scipy_between_fast_samples():
    """A torque profile through acceleration and a reversal, all deterministic
    non-idealities on: the plant's RK4 periods against Radau (rtol 1e-10) with the same
    law computing the same delayed voltage sequence; 30 ms, 240 fast samples."""
    P = deterministic()

    def profile(k):
        return 30.0 * math.sin(2 * math.pi * k / 20.0) + (10.0 if k < 15 else -5.0), 2000.0

    got, _ = plant_run(P, profile, 30, v0=0.02)
    ref, _ = reference_run(P, profile, 30, v0=0.02)
    scale_i = np.max(np.abs(ref[:, 0]))
    assert scale_i > 10.0  # a real excursion
    assert np.max(np.abs(got[:, :2] - ref[:, :2])) / scale_i < 1e-5
    assert np.max(np.abs(got[:, 2] - ref[:, 2])) < 1e-9  # metres
    # m/s: 3e-6 of the speed; one step's error at the start, where the current crosses
    # the dead time's zone (the kink the sub-step rule resolves to its floor)
    assert np.max(np.abs(got[:, 3] - ref[:, 3])) < 1e-7


def test_compliant_model_runs_the_drive_too():
    """The two-mass model in the torque interface: ceil(24 / 8) sub-steps per fast
    period, the current at its reference after 10 ms, snapshots continue bit for bit."""
    P = deterministic(compliance=True)

    def profile(k):
        return 20.0, 1000.0

    plant = EmlaPlant(P, x0=0.5)
    for _ in range(10):
        plant.step(0.0, 0.0, 1000.0, 20.0)
    assert plant.last_substeps == 8 * 3  # ceil(24 / 8) RK4 sub-steps per fast period
    assert abs(plant.y[0] - 20.0 / P.k_tau) < 0.01 * 20.0 / P.k_tau
    snap = plant.get_snapshot()
    a = [plant.step(0.0, 0.0, 1000.0, 20.0) or tuple(plant.y) for _ in range(3)]
    plant.set_snapshot(snap)
    b = [plant.step(0.0, 0.0, 1000.0, 20.0) or tuple(plant.y) for _ in range(3)]
    assert a == b


# --- (b) the current-step response --------------------------------------------------


def z_domain_step(P, n):
    """The sampled loop's step response at standstill (omega_e = 0, the d axis idle),
    exactly: i_k+1 = a i_k + b u_k-1 (the winding R_s, L_q with zero-order hold),
    u_k = Kp e_k + I_k, I_k+1 = I_k + Ki T e_k; unit reference."""
    T = 1.0 / P.f_current
    kp, ki, _, _ = current_gains(P)
    a = math.exp(-P.R_s * T / P.L_q)
    b = (1.0 - a) / P.R_s
    i = integ = u_prev = 0.0
    out = []
    for _ in range(n):
        e = 1.0 - i
        u = kp * e + integ
        integ += ki * T * e
        i = a * i + b * u_prev
        u_prev = u
        out.append(i)
    return np.array(out)


def test_current_step_matches_the_sampled_closed_form_and_the_technical_optimum():
    """i_q step at standstill (a torque inside the stick band: the rod stays still),
    sampled every fast period (step_size = 1 / f_current)."""
    P = EmlaParameters(torque_interface=True).ideal().with_(stiction=True)
    tau = 0.7  # N m: inside the breakaway band F_static / c_RL = 0.746 N m
    iq_ref = tau / P.k_tau
    plant = EmlaPlant(P, step_size=T8, x0=0.5)
    y = []
    for _ in range(60):
        plant.step(0.0, 0.0, 0.0, tau)
        y.append(plant.y[0] / iq_ref)
    y = np.array(y)
    assert plant.v_true == 0.0
    # the sampled loop's exact response (z domain): to rounding
    np.testing.assert_allclose(y, z_domain_step(P, 60), rtol=0, atol=1e-9)
    # the technical optimum's closed form: second order with zeta = 1/sqrt 2,
    # overshoot exp(-pi) = 4.3 %, first reaching the reference at t_r = 4.7 T_sum
    t_sum = 1.5 * T8
    overshoot = y.max() - 1.0
    assert abs(overshoot - math.exp(-math.pi)) < 0.015  # 3.6 % measured
    k_reach = int(np.argmax(y >= 1.0)) + 1  # samples until y >= 1 (y[j] is at (j+1) T)
    assert abs(k_reach * T8 / t_sum - 4.7) < 0.2 * 4.7  # 4.0 T_sum measured
    settled = np.nonzero(np.abs(y - 1.0) > 0.02)[0][-1] + 2  # first sample inside 2 %
    assert settled * T8 <= 8.4 * t_sum  # the closed form's 2 % settling time
    # and the continuous closed form itself, for the numbers the docs state
    t = np.linspace(0.0, 20 * t_sum, 20001)
    _, yc = signal.step(signal.lti([1.0], [2 * t_sum**2, 2 * t_sum, 1.0]), T=t)
    assert abs(yc.max() - 1.0 - math.exp(-math.pi)) < 1e-4
    assert abs(t[np.argmax(yc >= 1.0)] / t_sum - 4.71) < 0.01


def test_default_gains_are_the_technical_optimum_of_the_plant():
    P = EmlaParameters(torque_interface=True)
    kp_q, ki_q, kp_d, ki_d = current_gains(P)
    assert kp_q == pytest.approx(P.L_q / (3.0 / 8000.0))
    assert ki_q / kp_q == pytest.approx(P.R_s / P.L_q)  # the zero cancels the winding pole
    assert kp_d == pytest.approx(P.L_d / (3.0 / 8000.0))
    # the declared defaults are the same numbers for the default motor
    assert (P.kp_q, P.ki_q, P.kp_d, P.ki_d) == pytest.approx((kp_q, ki_q, kp_d, ki_d))
    # they follow the plant's parameters and the rate
    Q = P.with_(L_q=8e-3, f_current=16000.0)
    assert current_gains(Q)[0] == pytest.approx(8e-3 / (3.0 / 16000.0))
    # and are replaced by the declared ones with current_gains_auto off
    Q = P.with_(current_gains_auto=False, kp_q=5.0, ki_q=100.0, kp_d=4.0, ki_d=90.0)
    assert current_gains(Q) == (5.0, 100.0, 4.0, 90.0)


# --- (c) steady state: the commanded torque ----------------------------------------


@pytest.mark.parametrize("harmonics", [False, True])
def test_commanded_torque_at_standstill(harmonics):
    """Every other non-ideality on (noise, dead time, ripple, stiction): a 20 N m
    reference against a load that holds the rod: the mean of i_q within 0.2 % of
    i_q* = tau_ref / k_tau, the mean tau_m within 0.5 % of tau_ref.  With the flux
    harmonics the torque constant at a standing angle is k_tau psi(theta_e) / psi_pm (the
    drive, like one without ripple compensation, commands the nominal k_tau): the torque
    is that within 0.5 %."""
    P = EmlaParameters(torque_interface=True, flux_harmonics=harmonics)
    tau = 20.0
    F = tau * P.c_RL  # the load's torque equals the reference: the rod is held
    plant = EmlaPlant(P, x0=0.5)
    taus, iqs = [], []
    for k in range(80):
        plant.step(0.0, 0.0, F, tau)
        if k >= 20:
            taus.append(plant.tau_m)
            iqs.append(plant.y[0])
    assert abs(plant.v_true) < 1e-4
    assert plant.drive_i_q_ref == pytest.approx(tau / P.k_tau)
    assert abs(np.mean(iqs) - tau / P.k_tau) < 0.002 * tau / P.k_tau
    psi_t = EmlaModel(P).flux(plant.y[2])[0]
    if harmonics:
        assert abs(psi_t / P.psi_pm - 1.0) > 0.005  # a real difference at this angle
    assert abs(np.mean(taus) - tau * psi_t / P.psi_pm) < 0.005 * tau


@pytest.mark.parametrize("v0", [0.03, -0.05])
def test_commanded_torque_at_constant_speed_and_the_feedforward(v0):
    """At speed (the load balances the torque, so the speed stays), every non-ideality
    on: mean tau_m within 1 % of tau_ref.  The back-EMF feedforward is what makes the
    first milliseconds right: without it the integrator has to build the back-EMF
    (omega_e psi_pm = 64-107 V) at Ki = 667 V/(A s), and the current lags by amperes."""
    tau = 10.0 if v0 > 0 else -10.0
    errs = {}
    for ff in (True, False):
        P = EmlaParameters(torque_interface=True, current_ff=ff)
        F = balancing_load(P, tau, v0)
        plant = EmlaPlant(P, x0=0.5)
        plant.reset(x0=0.5, v0=v0)
        taus, early = [], []
        for k in range(60):
            plant.step(0.0, 0.0, F, tau)
            (early if 1 <= k < 5 else taus if k >= 20 else []).append(plant.tau_m)
        errs[ff] = max(abs(np.array(early) - tau))
        if ff:
            assert abs(plant.v_true - v0) < 0.05 * abs(v0)  # about constant speed
            assert abs(np.mean(taus) - tau) < 0.01 * abs(tau)
    assert errs[True] < 0.05 * abs(tau)
    assert errs[False] > 5 * errs[True]


# --- (d) the voltage limit and the anti-windup ---------------------------------------


@pytest.mark.parametrize("v0, tau", [(0.0, 80.0), (0.04, 80.0)])
def test_voltage_limit_and_anti_windup(v0, tau):
    """A step to 80 N m (70.7 A), at standstill and at 40 mm/s: the command meets
    U_dc / sqrt 3 for 9-19 fast samples.  With back-calculation the current then settles
    without windup overshoot (< 1.5 %, below the unsaturated design's 3.6 %) and is within
    0.2 % after 8 ms.  The same law with plain integration (the scipy reference)
    overshoots by 3-5 % and is still more than 1 % off after 6 ms (the wound-up integral
    decays with L_q / R_s = 24 ms)."""
    P = deterministic().with_(flux_harmonics=False, supply_disturbance=False)
    F = balancing_load(P, tau, v0)
    iq_ref = tau / P.k_tau
    plant = EmlaPlant(P, step_size=T8, x0=0.5)
    plant.reset(x0=0.5, v0=v0)
    y, lim = [], 0
    for _ in range(80):
        plant.step(0.0, 0.0, F, tau)
        y.append(plant.y[0] / iq_ref)
        lim += plant.drive_limited
        mag = math.hypot(plant.drive_u_q, plant.drive_u_d)
        assert mag <= P.u_max * (1 + 1e-12)
    assert lim >= 8
    y = np.array(y)
    assert y.max() - 1.0 < 0.015
    assert abs(y[-20:] - 1.0).max() < 0.002
    # the same law on the continuous model, with and without the anti-windup
    ref = {}
    for aw in (True, False):
        rows, lim_ref = reference_run(
            P, lambda k: (tau, F), 6, v0=v0, anti_windup=aw, every_sample=True
        )
        assert lim_ref >= 8
        ref[aw] = rows[1:, 0] / iq_ref
    np.testing.assert_allclose(y[:48], ref[True], rtol=0, atol=1e-5)
    assert ref[False].max() - 1.0 > 0.025
    assert ref[False][-1] - 1.0 > 0.01


def test_current_limit():
    P = EmlaParameters(torque_interface=True)
    plant = EmlaPlant(P)
    plant.step(0.0, 0.0, 0.0, 500.0)
    assert plant.drive_i_q_ref == P.i_max_drive == pytest.approx(98.0 / P.k_tau)
    plant.step(0.0, 0.0, 0.0, -500.0)
    assert plant.drive_i_q_ref == -P.i_max_drive


# --- (e) bad input -------------------------------------------------------------------


def test_nan_torque_reference_is_refused_and_nothing_changes():
    plant = EmlaPlant(EmlaParameters(torque_interface=True))
    plant.step(0.0, 0.0, 0.0, 5.0)
    snap = plant.get_snapshot()
    with pytest.raises(ValueError, match=r"tau_ref=nan is not finite at t=0\.001000 s"):
        plant.step(0.0, 0.0, 0.0, float("nan"))
    with pytest.raises(ValueError, match=r"F_L=inf"):
        plant.step(0.0, 0.0, float("inf"), 1.0)
    assert plant.get_snapshot() == snap


@pytest.mark.parametrize("f, step", [(3500.0, 1e-3), (8000.0, 1e-4), (8000.0, 1.5e-4)])
def test_rate_that_does_not_divide_the_step(f, step):
    with pytest.raises(ValueError, match=rf"f_current={f!r} Hz with step_size={step!r} s"):
        EmlaPlant(EmlaParameters(torque_interface=True, f_current=f), step_size=step)
    # the voltage interface does not run the drive and does not mind
    EmlaPlant(EmlaParameters(f_current=f), step_size=step)


@pytest.mark.parametrize(
    "name, value, says",
    [
        ("kp_q", 0.0, "must be > 0"),
        ("ki_q", -1.0, "must be > 0"),
        ("kp_d", -16.0, "must be > 0"),
        ("ki_d", float("nan"), "must be a finite number"),
        ("f_current", 0.0, "must be > 0"),
        ("i_max_drive", -5.0, "must be > 0"),
    ],
)
def test_non_positive_drive_parameters(name, value, says):
    with pytest.raises(ValueError, match=rf"EMLA parameter {name}={value!r} {says}"):
        EmlaParameters(torque_interface=True, **{name: value})


# --- snapshots, noise streams, the voltage interface ---------------------------------


def test_snapshot_continues_bit_for_bit_through_json():
    plant = EmlaPlant(EmlaParameters(torque_interface=True))
    for k in range(5):
        plant.step(0.0, 0.0, 0.0, 10.0 + k)
    snap = plant.get_snapshot()
    a = []
    for k in range(5):
        plant.step(0.0, 0.0, 100.0, -3.0 * k)
        a.append((tuple(plant.y), plant.i_q, plant.drive_u_q, plant.drive_limited))
    plant.set_snapshot(from_json(json.loads(json.dumps(to_json(snap)))))
    b = []
    for k in range(5):
        plant.step(0.0, 0.0, 100.0, -3.0 * k)
        b.append((tuple(plant.y), plant.i_q, plant.drive_u_q, plant.drive_limited))
    assert a == b


def test_inverter_and_sensor_streams_are_those_of_the_voltage_interface():
    """The drive reads its currents and speed from its own stream: the inverter's and the
    sensors' draws are the voltage interface's, value for value."""
    pt = EmlaPlant(EmlaParameters(torque_interface=True))
    pv = EmlaPlant(EmlaParameters())
    for _ in range(300):  # across noise blocks
        pt.step(0.0, 0.0, 0.0, 1.0)
        pv.step(1.0, 0.0, 0.0)
    assert pt._noise_u.state() == pv._noise_u.state()
    assert pt._noise_m.state() == pv._noise_m.state()


def test_voltage_interface_ignores_tau_ref_and_the_drive_parameters():
    """Bit for bit: tau_ref and the drive's parameters leave the voltage interface as it
    was (its own tests, tests/test_plant_*.py, hold it to the reference)."""
    a = EmlaPlant(EmlaParameters())
    b = EmlaPlant(EmlaParameters(f_current=3500.0, kp_q=1.0, current_ff=False))
    for k in range(50):
        a.step(20.0, -3.0, 100.0)
        b.step(20.0, -3.0, 100.0, 55.0 * k)
        assert a.y == b.y and (a.x, a.v, a.i_q, a.i_d) == (b.x, b.v, b.i_q, b.i_d)
    assert a.get_snapshot() == b.get_snapshot()
    assert (b.drive_u_q, b.drive_u_d, b.drive_i_q_ref, b.drive_limited) == (0.0, 0.0, 0.0, 0)
