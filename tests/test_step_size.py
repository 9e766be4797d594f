"""Communication steps other than 1 ms (docs/fmus/README.md, "Communication step").

The plant, trajectory and load FMUs cover a step H with internal steps
(``fmu_src.vartable.internal_step``): 1 ms where H is a whole number of milliseconds, so
their outputs at the communication points equal a 1 ms run's bit for bit; H / ceil(H/1 ms)
otherwise, checked against a fine reference.  The controllers run their discrete law at
H and log a Warning naming H and the 1 ms their gains were tuned for.  ``fmpy simulate``
with its default options (an output interval of its own choice) gives a complete result
for every FMU.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi2 import fmi2Warning

from emla_controller_fmu import (
    DrsBlfController,
    DrsBlfParameters,
    PidController,
    PidParameters,
    QuinticTrajectory,
    paper_waypoints,
)
from fmu_src.vartable import internal_step
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import PAPER_LOAD, LoadProfile

MODELS = ("EmlaPlant", "DrsBlfController", "PidController", "QuinticTrajectory", "LoadProfile")
#: stop times of the default-options runs: long enough for fmpy to pick an output interval
#: of several ms, and covering something that moves (the trajectory's first move at 5 s,
#: the load ramp at 165 s)
STOP = {
    "EmlaPlant": 5.0,
    "DrsBlfController": 5.0,
    "PidController": 5.0,
    "QuinticTrajectory": 8.0,
    "LoadProfile": 170.0,
}
CONTROLLERS = {
    "DrsBlfController": (DrsBlfController, DrsBlfParameters),
    "PidController": (PidController, PidParameters),
}
PLANT_OUTPUTS = ("x", "v", "i_q", "i_d", "x_true", "v_true", "tau_m", "omega_m")
# noise-free plant under constant inputs: its outputs do not depend on where the
# communication points are, only on the integration
QUIET = dict(measurement_noise=False, supply_disturbance=False, quantize_x=False)
HELD = dict(u_q=20.0, u_d=1.0, F_L=2000.0)


def test_internal_step():
    assert internal_step(0.001) == (1, 0.001)
    assert internal_step(0.008) == (8, 0.001)
    assert internal_step(0.001 * 2**19) == (2**19, 0.001)
    assert internal_step(0.0005) == (1, 0.0005)
    assert internal_step(0.0015) == (2, 0.00075)
    m, h = internal_step(0.0125)
    assert m == 13 and h == 0.0125 / 13 and h <= 0.001


def expected_rows(model, output_interval):
    """Rows the FMU's outputs must have at the communication points k * output_interval,
    from the Python cores (zero inputs, default parameters: fmpy's defaults)."""
    T = STOP[model]
    n = math.floor(T / output_interval + 1e-9)
    m, h = internal_step(output_interval)
    if model in CONTROLLERS:
        core_cls, params_cls = CONTROLLERS[model]
        core = core_cls(params_cls(step_size=output_interval))
        rows = []
        for _ in range(n + 1):  # fmpy reads the outputs, then steps with zero inputs
            core.command(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            rows.append((core.u_q, core.u_d, core.tau_ref, core.i_q_ref))
            core.commit()
        return ("u_q", "u_d", "tau_ref", "i_q_ref"), rows
    if model == "EmlaPlant":
        plant = EmlaPlant(EmlaParameters(), step_size=0.001)
        rows = []
        for k in range(n + 1):
            if k:
                for _ in range(m):
                    plant.step(0.0, 0.0, 0.0)
            rows.append(tuple(getattr(plant, o) for o in PLANT_OUTPUTS))
        return PLANT_OUTPUTS, rows
    if model == "QuinticTrajectory":
        traj = QuinticTrajectory(paper_waypoints())
        return ("x_ref", "v_ref", "a_ref"), [traj.evaluate(k * m * h) for k in range(n + 1)]
    load = LoadProfile(PAPER_LOAD)
    return ("F_L",), [(load(k * m * h),) for k in range(n + 1)]


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_fmpy_simulate_with_default_options_is_complete_and_correct(fmu_dir, model):
    """``simulate_fmu(fmu, stop_time=T)``: fmpy's own output interval (a multiple of the
    DefaultExperiment's 1 ms), every row up to the stop time, the values of the cores."""
    T = STOP[model]
    result = simulate_fmu(str(fmu_dir / f"{model}.fmu"), stop_time=T)
    dt = float(result["time"][1] - result["time"][0])
    assert dt > 0.001  # fmpy chose a coarser interval: the case that used to fail
    n = math.floor(T / dt + 1e-9)  # fmpy takes no partial last step
    assert len(result) == n + 1 and result["time"][-1] == pytest.approx(n * dt, abs=1e-9)
    assert T - dt < result["time"][-1] <= T
    names, rows = expected_rows(model, dt)
    got = [tuple(float(result[c][k]) for c in names) for k in range(n + 1)]
    assert got == rows  # bit for bit


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_fmpy_simulate_cli_default_options(fmu_dir, model, tmp_path):
    """The command line of the issue, ``fmpy simulate X.fmu --stop-time T``: exit 0, a
    complete result (it was 2 rows), the values of the cores (to the CSV's digits)."""
    out = tmp_path / f"{model}.csv"
    T = STOP[model]
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "fmpy",
            "simulate",
            str(fmu_dir / f"{model}.fmu"),
            "--stop-time",
            repr(T),
            "--output-file",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    with open(out, newline="") as fh:
        table = list(csv.reader(fh))
    header = [h.strip('"') for h in table[0]]
    data = np.array(table[1:], dtype=float)
    dt = data[1, 0] - data[0, 0]
    n = math.floor(T / dt + 1e-9)
    assert len(data) == n + 1 > 500 and T - dt < data[-1, 0] <= T
    names, rows = expected_rows(model, round(dt, 9))
    for j, name in enumerate(names):
        np.testing.assert_allclose(
            data[:, header.index(name)], [row[j] for row in rows], rtol=1e-12, atol=1e-300
        )


def plant_run(fmu_dir, H, T=0.3, **start):
    return simulate_fmu(
        str(fmu_dir / "EmlaPlant.fmu"),
        stop_time=T,
        output_interval=H,
        start_values={**QUIET, **HELD, **start},
    )


@pytest.mark.parametrize("H", [0.002, 0.005, 0.01])
def test_plant_multiple_of_1ms_equals_the_1ms_run(fmu_dir, H):
    ref = plant_run(fmu_dir, 0.001)
    res = plant_run(fmu_dir, H)
    m = round(H / 0.001)
    assert len(res) == round(0.3 / H) + 1
    for name in PLANT_OUTPUTS:
        assert res[name].tolist() == ref[name][::m].tolist()


@pytest.mark.parametrize("stiction", [False, True])
@pytest.mark.parametrize("H", [0.0005, 0.0007, 0.0015, 0.0125])
def test_plant_other_steps_match_a_fine_reference(fmu_dir, H, stiction):
    """H / ceil(H/1 ms) internal steps: the noise-free response to held inputs agrees with
    a 0.25 ms run (and the 1 ms run) to the integration error.  With stiction the rod
    breaks away from rest: the acceleration's kink there (zero, then growing) is met
    inside a sub-step, an error of low order in the sub-step, so position and speed get
    the looser bounds (observed: 1.5e-9 m, 2.2e-7 m/s, 6.1e-4 A, against 6e-11 m,
    5e-9 m/s, 1.6e-5 A without stiction)."""
    tol_x, tol_v, tol_i = (5e-9, 5e-7, 1.5e-3) if stiction else (1e-9, 1e-7, 1e-4)
    fine = plant_run(fmu_dir, 0.00025, stiction=stiction)
    res = plant_run(fmu_dir, H, stiction=stiction)
    n = len(res) - 1
    assert res["time"][-1] > 0.3 - H - 1e-12 and n == math.floor(0.3 / H + 1e-9)
    checked = 0
    for k in range(1, n + 1):
        j = round(res["time"][k] / 0.00025)
        if abs(j * 0.00025 - res["time"][k]) > 1e-9:
            continue  # not a point of the reference
        checked += 1
        assert res["x_true"][k] == pytest.approx(fine["x_true"][j], abs=tol_x)
        assert res["v_true"][k] == pytest.approx(fine["v_true"][j], abs=tol_v)
        assert res["i_q"][k] == pytest.approx(fine["i_q"][j], abs=tol_i)
        assert res["i_d"][k] == pytest.approx(fine["i_d"][j], abs=tol_i)
    assert checked >= 20
    # the rod really moved and the current settled (the comparison is not of zeros)
    assert fine["x_true"][-1] - fine["x_true"][0] > 1e-3 and abs(fine["i_q"][-1]) > 0.5


@pytest.mark.parametrize("model", ["DrsBlfController", "PidController"])
@pytest.mark.parametrize("H", [0.002, 0.0005])
def test_controller_runs_its_law_at_the_given_step_and_warns(fmu_instance, model, H):
    core_cls, params_cls = CONTROLLERS[model]
    core = core_cls(params_cls(step_size=H))
    inst = fmu_instance(model, name="c").init()
    rng = np.random.default_rng(3)
    outs = ("u_q", "u_d", "tau_ref", "i_q_ref", "e_1", "e_2", "e_3", "e_4")
    for k in range(200):
        inputs = dict(
            x_ref=0.05 + 1e-3 * math.sin(k * H * 20),
            v_ref=0.0,
            x=0.05 + rng.normal(0, 1e-4),
            v=rng.normal(0, 1e-3),
            i_q=rng.normal(0, 2.0),
            i_d=rng.normal(0, 1.0),
        )
        inst.set(**inputs)
        got = inst.get(*outs)
        core.command(*inputs.values())
        assert got == [core.u_q, core.u_d, core.tau_ref, core.i_q_ref, *core.e]
        inst.step(k * H, H)
        core.commit()
    if model == "DrsBlfController":
        assert inst.get(*(f"theta_hat_{j}" for j in (1, 2, 3, 4))) == core.theta
    else:
        assert (core.I_x, core.I_q, core.I_d) != (0.0, 0.0, 0.0)
    warnings = [m for s, _, m in inst.messages if s == fmi2Warning]
    assert len(warnings) == 1
    assert f"communicationStepSize = {H!r} s" in warnings[0] and "0.001 s" in warnings[0]
    inst.close()


def test_controller_at_1ms_logs_no_warning(fmu_instance):
    for model in CONTROLLERS:
        inst = fmu_instance(model, name="c").init()
        for k in range(3):
            inst.step(k * 0.001, 0.001)
        assert not [m for s, _, m in inst.messages if s == fmi2Warning]
        inst.close()


@pytest.mark.parametrize("H", [0.0007, 0.004])
def test_trajectory_and_load_at_other_steps(fmu_instance, H):
    m, h = internal_step(H)
    traj = QuinticTrajectory(paper_waypoints())
    load = LoadProfile(PAPER_LOAD)
    t0 = 164.9
    a = fmu_instance("QuinticTrajectory", name="q").init(start_time=t0)
    b = fmu_instance("LoadProfile", name="l").init(start_time=t0)
    for k in range(400):
        a.step(t0 + k * H, H)
        b.step(t0 + k * H, H)
        t = t0 + (k + 1) * m * h
        assert tuple(a.get("x_ref", "v_ref", "a_ref")) == traj.evaluate(t)
        assert b.get("F_L") == [load(t)]
    assert b.get("F_L")[0] > 0.0  # into the ramp from 165 s
    a.close()
    b.close()


def test_fmu_state_at_another_step_restores_exactly(fmu_instance):
    """The run's step and internal step are part of the FMU state."""
    for model, H in (("EmlaPlant", 0.0015), ("DrsBlfController", 0.002)):
        inst = fmu_instance(model, name="st").init()
        if model == "EmlaPlant":
            inst.set(**HELD)
        outs = inst.outputs()
        for k in range(5):
            inst.step(k * H, H)
        state = inst.fmu.getFMUstate()
        first = []
        for k in range(5, 10):
            inst.step(k * H, H)
            first.append(inst.get(*outs))
        inst.fmu.setFMUstate(state)
        again = []
        for k in range(5, 10):
            inst.step(k * H, H)
            again.append(inst.get(*outs))
        assert again == first
        inst.fmu.freeFMUstate(state)
        inst.close()


def _plant_at_init(**reals):
    """The plant FMU's class past fmi2ExitInitializationMode with ``reals`` set, and the
    messages it logs."""
    from fmu_src.emla_plant_fmu import EmlaPlant as PlantFmu

    p = PlantFmu(instance_name="p", resources="")
    logged: list[str] = []
    p.log = lambda msg, *args, **kw: logged.append(msg)
    vr = {v.name: k for k, v in p.vars.items()}
    p.set_real([vr[n] for n in reals], list(reals.values()))
    p.setup_experiment(0.0)
    p.enter_initialization_mode()
    p.exit_initialization_mode()
    return p, logged


@pytest.mark.parametrize("name", ["extra_delay", "x_latency"])
def test_a_delay_of_a_sub_millisecond_step_waits_for_the_step(name):
    # before the first doStep the step is not known: a 0.5 ms delay is not refused against
    # the provisional 1 ms step, but checked against the step the first doStep brings
    p, logged = _plant_at_init(**{name: 0.0005})
    assert p._init_error is None and not [m for m in logged if "whole number" in m]
    assert p.do_step(0.0, 0.0005) and p.do_step(0.0005, 0.0005)
    q, logged = _plant_at_init(**{name: 0.0005})
    assert q.do_step(0.0, 0.001) is False  # a 1 ms step: refused, naming the value
    assert any(
        f"communicationStepSize=0.001: EMLA parameter {name}=0.0005 s is not a whole number "
        "of the plant's 0.001 s steps" in m
        for m in logged
    ), logged
    assert q.do_step(0.0, 0.001) is False  # and every later one
    r, logged = _plant_at_init(**{name: -0.001})  # refused at once, as before
    assert r._init_error and f"{name}=-0.001" in r._init_error


def test_a_state_restored_at_a_sub_millisecond_step_keeps_its_delay():
    # after the first doStep the step is known: a state set then (which rebuilds the core
    # when the parameters differ) keeps the 0.5 ms delay and its held commands
    p, _ = _plant_at_init(extra_delay=0.0005)
    vr = {v.name: k for k, v in p.vars.items()}
    h, t = 0.0005, 0.0
    for k in range(40):
        p.set_real([vr["u_q"]], [20.0 if k % 2 else -5.0])
        assert p.do_step(t, h)
        t += h
    state = p._get_fmu_state()
    p._built_from = None  # as a state of other parameter values: the core is rebuilt
    p._set_fmu_state(state)
    assert p._core.step_size == h
    after = []
    for k in range(5):
        p.set_real([vr["u_q"]], [float(k)])
        assert p.do_step(t + k * h, h)
        after.append(p.get_real([vr["i_q"], vr["x_true"]]))
    q, _ = _plant_at_init(extra_delay=0.0005)  # the same run without the restore
    t = 0.0
    for k in range(40):
        q.set_real([vr["u_q"]], [20.0 if k % 2 else -5.0])
        assert q.do_step(t, h)
        t += h
    ref = []
    for k in range(5):
        q.set_real([vr["u_q"]], [float(k)])
        assert q.do_step(t + k * h, h)
        ref.append(q.get_real([vr["i_q"], vr["x_true"]]))
    assert after == ref
