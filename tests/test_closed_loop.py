"""Closed loop on the paper's trajectory (direct loop), PID behaviour, seeding."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.base.errors import SimulationAborted
from cosim.engine.direct_loop import paper_loop, run_direct
from emla_controller_fmu import PidController, PidParameters, QuinticTrajectory
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import LoadProfile

H = 1e-3


@pytest.fixture(scope="module")
def paper_runs():
    out = {}
    for name in ("drs-blf", "pid"):
        out[name] = run_direct(*paper_loop(name), duration=330.0, record_every=1)
    return out


def windows(r):
    t = r["t"]
    settle = 10.0  # after the initial 5 mm offset has been taken out
    return {"unloaded": (t >= settle) & (t < 165.0), "loaded": t >= 167.0}


@pytest.mark.slow
def test_drs_blf_default_gains_keep_position_within_rho1_with_zero_events(paper_runs):
    r = paper_runs["drs-blf"]
    rho1 = 0.010
    e1 = r["x_true"] - r["x_ref"]
    assert np.max(np.abs(e1)) < rho1  # the whole run, start offset included
    # the design defaults' proportional current loop (delayed-loop gains) lets the
    # back-EMF cost position accuracy during the strokes: 6.9 mm at most after the start
    for name, m in windows(r).items():
        assert np.max(np.abs(e1[m])) < 0.8 * rho1, name
    assert r["constraint_events"][-1] == 0
    assert np.max(np.abs(r["e_1"])) < rho1
    # the load was really there and the actuator really moved
    assert r["F_L"][-1] == 25e3 and np.ptp(r["x_true"]) > 0.19
    # back-driven under 25 kN: on the inward stroke 0.25 -> 0.05 m (195-207 s) the load
    # drives the rod and the motor brakes it, about the paper's residual 5 N m
    t = r["t"]
    inward = (t > 200) & (t < 205)
    assert np.ptp(r["x_true"][inward]) > 0.1  # the rod is moving in
    assert 3.5 < np.mean(r["tau_m"][inward]) < 7.5


def test_drs_blf_tighter_rho1_still_respected():
    from emla_controller_fmu import DrsBlfParameters

    traj, ctrl, plant, load = paper_loop("drs-blf", params=DrsBlfParameters(rho_1=0.008), x0=0.047)
    r = run_direct(traj, ctrl, plant, load, duration=110.0)
    assert np.max(np.abs(r["x_true"] - r["x_ref"])) < 0.008
    assert ctrl.constraint_events == 0


@pytest.mark.slow
def test_pid_tracks_the_same_trajectory(paper_runs):
    r = paper_runs["pid"]
    e1 = r["x_true"] - r["x_ref"]
    for name, m in windows(r).items():
        assert np.max(np.abs(e1[m])) < 1e-3, name
    assert np.max(np.abs(r["tau_ref"])) <= 98.0
    assert np.max(np.abs(r["u_q"])) <= 300.0 and np.max(np.abs(r["u_d"])) <= 75.0


def test_pid_anti_windup_under_long_saturation():
    """A 0.1 m reference step saturates torque for a long time; the integrator is held."""
    P = EmlaParameters().ideal()
    plant = EmlaPlant(P, x0=0.05)
    pid = PidController(PidParameters())
    ix, sat_steps, frozen_ok = [], 0, True
    xs, plain_integral = [], 0.0
    for _ in range(4000):
        before = pid.I_x
        uq, ud = pid.step(0.15, 0.0, plant.x, plant.v, plant.i_q, plant.i_d)
        e = 0.15 - plant.x
        plain_integral += H * e  # what an integrator without anti-windup sums
        if pid.saturated[0] and e * pid.tau_ref > 0:
            frozen_ok &= pid.I_x == before  # held while winding further into the limit
        sat_steps += pid.saturated[0]
        ix.append(pid.I_x)
        plant.step(uq, ud, 0.0)
        xs.append(plant.x_true)
    assert sat_steps > 200  # it did saturate for a long while
    assert frozen_ok
    assert max(abs(v) for v in ix) < 0.05 * plain_integral
    overshoot = max(xs) - 0.15
    assert overshoot < 0.005 and abs(xs[-1] - 0.15) < 1e-4


def test_seeding_reproduces_and_another_seed_differs():
    def run(seed):
        P = EmlaParameters(seed=seed)
        traj, ctrl, plant, load = paper_loop("drs-blf", plant_params=P)
        return run_direct(traj, ctrl, plant, load, duration=2.0)

    a, b, c = run(7), run(7), run(8)
    for ch in ("x", "v", "i_q", "i_d", "u_q", "x_true"):
        assert np.array_equal(a[ch], b[ch]), ch
    assert not np.array_equal(a["v"], c["v"])
    assert not np.array_equal(a["i_q"], c["i_q"])
    # noise actually has the configured statistics
    P = EmlaParameters()
    noise = a["v"] - a["v_true"]
    assert np.std(noise) == pytest.approx(P.v_noise, rel=0.1)


def test_switching_one_noise_off_keeps_the_other_stream():
    """Inverter noise and sensor noise come from separate seeded streams."""
    P = EmlaParameters(seed=3)
    p1 = EmlaPlant(P)
    p2 = EmlaPlant(P.with_(supply_disturbance=False))
    s1 = []
    s2 = []
    for _ in range(50):
        p1.step(0.0, 0.0, 0.0)
        p2.step(0.0, 0.0, 0.0)
        s1.append(p1.i_q - p1.y[0])
        s2.append(p2.i_q - p2.y[0])
    assert s1 == pytest.approx(s2, abs=1e-12)


def test_quantization_is_18_bit_over_1_5_m():
    P = EmlaParameters(measurement_noise=False)
    plant = EmlaPlant(P, x0=0.1234567)
    q = 1.5 / 2**18
    assert plant.x == pytest.approx(round(0.1234567 / q) * q, abs=1e-15)
    assert abs(plant.x - plant.x_true) <= q / 2


def test_nonfinite_input_mid_run_keeps_the_recorded_result():
    traj = QuinticTrajectory([(0, 0.05), (1, 0.06)])
    plant = EmlaPlant()
    ctrl = PidController()

    def load(t):
        return float("nan") if t >= 0.5 else 0.0

    with pytest.raises(SimulationAborted, match=r"F_L=nan is not finite at t=0\.500") as ei:
        run_direct(traj, ctrl, plant, load, duration=1.0)
    res = ei.value.result
    assert len(res["t"]) == 501 and res["t"][-1] == pytest.approx(0.5)
    assert np.all(np.isfinite(res["x"]))


def test_load_profile_interpolates_and_rejects_bad_text():
    L = LoadProfile("0:0; 165:0; 166:25000; 330:25000")
    assert L(100) == 0 and L(165.5) == pytest.approx(12500) and L(400) == 25000
    for bad, match in (
        ("", "empty"),
        ("0:0; 1:x", "entry 1"),
        ("0:0; 0:5", "not greater"),
        ("0:0;;1:2", "entry 1"),
        ("1:nan", "F=nan"),
    ):
        with pytest.raises(ValueError, match=match):
            LoadProfile(bad)
