"""The fmpy master (cosim.engine.master) against the direct loop without FMI: both algorithms
and both interfaces, the Jacobi delay, the load as an FMU, repeated runs, Integer outputs,
independent copies of the FMUs."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from helpers_master import REPO

from cosim.base.errors import CosimError
from cosim.engine.direct_loop import paper_loop, run_direct
from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError
from cosim.system.description import closed_loop
from emla_controller_fmu import (
    DrsBlfController,
    DrsBlfParameters,
    PidController,
    PidParameters,
    QuinticTrajectory,
    parse_waypoints,
)
from emla_spec.registry import TORQUE
from plant_model import EmlaParameters, EmlaPlant


def direct_equivalent(scn, controller):
    traj = QuinticTrajectory(parse_waypoints(scn.waypoint_text()))
    cp = scn.controller_parameters.get(controller, {})
    ctrl = (
        DrsBlfController(DrsBlfParameters(**cp))
        if controller == "drs-blf"
        else PidController(PidParameters(**cp))
    )
    plant_kw = {k: v for k, v in scn.plant.items() if k != "x0"}
    plant = EmlaPlant(EmlaParameters(**plant_kw), x0=scn.plant.get("x0", 0.05))
    return run_direct(traj, ctrl, plant, scn.load, scn.duration, algorithm=scn.algorithm)


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_fmu_cosimulation_equals_direct_loop(fmu_dir, controller, algorithm):
    """5 s of the short scenario (offset convergence, start of the stroke), all
    non-idealities on, the committed gains: every recorded signal agrees to 1e-12, for
    both timings of the loop."""
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    scn.duration = 5.0
    scn.algorithm = algorithm
    record = [
        "plant.x_true",
        "plant.v_true",
        "plant.tau_m",
        "controller.tau_ref",
        "controller.i_q_ref",
        "controller.e_1",
        "controller.e_2",
        "controller.e_3",
        "controller.e_4",
    ]
    if controller == "drs-blf":
        record += [f"controller.theta_hat_{j}" for j in (1, 2, 3, 4)]
    with Master(scn.system(fmu_dir, controller), record=record) as m:
        rec = m.run(scn.duration)
    assert rec.meta["algorithm"] == algorithm
    d = direct_equivalent(scn, controller)
    assert len(rec) == len(d["t"]) == 5000
    np.testing.assert_array_equal(rec["time"], d["t"])
    shorts = [
        "x",
        "v",
        "i_q",
        "i_d",
        "x_ref",
        "v_ref",
        "u_q",
        "u_d",
        "x_true",
        "v_true",
        "tau_m",
        "tau_ref",
        "i_q_ref",
        "e_1",
        "e_2",
        "e_3",
        "e_4",
        "F_L",
    ]
    if controller == "drs-blf":
        shorts += [f"theta_hat_{j}" for j in (1, 2, 3, 4)]
    for short in shorts:
        np.testing.assert_allclose(rec[short], d[short], rtol=0, atol=1e-12, err_msg=short)
    assert np.ptp(rec["x_true"]) > 1e-3  # the rod really moved


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_torque_interface_equals_direct_loop(fmu_dir, controller):
    """The torque interface through the FMUs (the controller's tau_ref into the plant's
    servo drive) equals the direct loop with the same switches, signal for signal."""
    from emla_spec import registry

    scn = load_scenario(REPO / "scenarios" / "short.toml", interface="torque")
    scn.duration = 3.0
    itf = registry.interface("torque")
    record = [
        "plant.x_true",
        "plant.v_true",
        "plant.tau_m",
        "controller.tau_ref",
        "controller.e_1",
        "controller.e_2",
        "controller.e_3",
        "controller.e_4",
        "controller.u_q",
        "plant.drive_u_q",
        "plant.drive_u_d",
        "plant.drive_limited",
    ]
    with Master(scn.system(fmu_dir, controller), record=record) as m:
        rec = m.run(scn.duration)
    assert rec.interface == TORQUE
    traj = QuinticTrajectory(parse_waypoints(scn.waypoint_text()))
    spec = registry.controller(controller)
    ctrl = spec.core_class()(
        spec.parameters_class()(
            **{**scn.controller_parameters.get(controller, {}), **dict(itf.controller)}
        )
    )
    plant_kw = {k: v for k, v in scn.plant.items() if k != "x0"}
    plant = EmlaPlant(EmlaParameters(**plant_kw, **dict(itf.plant)), x0=scn.plant.get("x0", 0.05))
    d = run_direct(traj, ctrl, plant, scn.load, scn.duration, algorithm=scn.algorithm)
    assert registry.interface(d.meta["interface"]) == TORQUE
    for short in (
        "x",
        "v",
        "i_q",
        "i_d",
        "x_true",
        "tau_m",
        "tau_ref",
        "e_1",
        "e_2",
        "e_3",
        "e_4",
        "drive_u_q",
        "drive_u_d",
        "drive_limited",
    ):
        np.testing.assert_allclose(rec[short], d[short], rtol=0, atol=1e-12, err_msg=short)
    assert np.all(rec["u_q"] == 0.0)  # the controller writes no voltage
    assert np.ptp(rec["drive_u_q"]) > 1.0  # the drive does
    assert np.ptp(rec["x_true"]) > 1e-3


def test_jacobi_delays_the_command_by_one_sample(fmu_dir):
    """The two timings differ exactly by the delay: with Jacobi the plant's first two
    steps get the command of t_0, then u_q(t_k) = command computed at t_k-1; with the
    same commands fed in zero delay, the plant responds one step later."""
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    scn.duration = 0.05
    runs = {}
    for algorithm in ("jacobi", "gauss-seidel"):
        scn.algorithm = algorithm
        runs[algorithm] = direct_equivalent(scn, "pid")
    j, g = runs["jacobi"], runs["gauss-seidel"]
    # identical up to the plant's first response to a command (both apply command(0) first)
    np.testing.assert_array_equal(j["u_q"][:2], g["u_q"][[0, 0]])
    np.testing.assert_array_equal(j["i_q"][:2], g["i_q"][:2])
    assert j["i_q"][2] != g["i_q"][2]
    # Jacobi's recorded command is the held one: u_q(t_k) was computed from the samples of
    # t_k-1, so it equals a zero-delay command law evaluated on the previous row's inputs
    ctrl = PidController(PidParameters(**scn.controller_parameters["pid"]))
    for k in range(40):
        uq, _ = ctrl.step(
            j["x_ref"][k], j["v_ref"][k], j["x"][k], j["v"][k], j["i_q"][k], j["i_d"][k]
        )
        assert j["u_q"][k + 1] == uq


def test_unknown_algorithm_is_refused(fmu_dir, tmp_path):
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    scn.algorithm = "newton"
    with pytest.raises(
        CosimError,
        match=r"algorithm='newton': expected one of jacobi, "
        r"gauss-seidel",
    ):
        scn.system(fmu_dir, "pid")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "b"\nduration = 1.0\nalgorithm = "seidel"\n')
    with pytest.raises(
        ScenarioError,
        match=r"bad\.toml: algorithm = 'seidel' \(a string\): "
        r"expected one of 'jacobi', 'gauss-seidel'",
    ):
        load_scenario(bad)
    with pytest.raises(CosimError, match="algorithm"):
        run_direct(*paper_loop("pid"), duration=0.01, algorithm="GS")


def test_load_fmu_variant_equals_injected_load(fmu_dir):
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    scn.duration = 0.5
    a = closed_loop(
        fmu_dir,
        "pid",
        plant_parameters=scn.plant,
        trajectory_parameters={"waypoints": scn.waypoint_text()},
        load=lambda t: 1000.0 * t,
    )
    b = closed_loop(
        fmu_dir,
        "pid",
        plant_parameters=scn.plant,
        trajectory_parameters={"waypoints": scn.waypoint_text()},
        load_fmu=True,
        load_parameters={"profile": "0:0; 1:1000"},
    )
    with Master(a) as ma, Master(b) as mb:
        ra, rb = ma.run(0.5), mb.run(0.5)
    np.testing.assert_allclose(ra["plant.x"], rb["plant.x"], atol=1e-12)
    np.testing.assert_allclose(ra["plant.F_L"], rb["load.F_L"], atol=1e-12)


def test_repeated_runs_reset_and_reproduce(fmu_dir):
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    with Master(scn.system(fmu_dir, "drs-blf")) as m:
        r1 = m.run(0.3)
        r2 = m.run(0.3, parameters={"controller": {"epsilon_1": 20.0}})
        r3 = m.run(0.3)
    np.testing.assert_array_equal(r1.data, r3.data)
    assert not np.array_equal(r1["controller.u_q"], r2["controller.u_q"])


def test_recorded_integer_outputs_and_decimation(fmu_dir):
    """Integer outputs (constraint_events) are recorded in the same row buffer as the
    Reals, also with a decimating recorder; rows are t_0, t_every, ..."""
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    scn.duration = 0.3
    # a tight velocity bound: the start from rest off the reference violates it
    scn.controller_parameters.setdefault("drs-blf", {})["rho_2"] = 0.002
    sysd = scn.system(fmu_dir, "drs-blf")
    record = ["controller.constraint_events", "plant.x_true"]
    with Master(sysd, record=record) as m:
        full = m.run(0.3)
    with Master(sysd, record=record, record_every=7) as m:
        dec = m.run(0.3)
    assert full.names[-1] == "controller.constraint_events"
    assert len(full) == 300 and len(dec) == 43
    np.testing.assert_array_equal(dec.data, full.data[::7])
    d = direct_equivalent(scn, "drs-blf")
    np.testing.assert_array_equal(full["controller.constraint_events"], d["constraint_events"])
    np.testing.assert_allclose(full["plant.x_true"], d["x_true"], rtol=0, atol=1e-12)
    assert full["controller.constraint_events"][-1] >= 1


def test_copies_of_fmus_are_independent(fmu_dir, tmp_path):
    """Two masters in one process, different parameters, do not interfere."""
    other = tmp_path / "fmus2"
    shutil.copytree(fmu_dir, other)
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    a = scn.system(fmu_dir, "drs-blf")
    with Master(a) as m1, Master(scn.system(other, "drs-blf")) as m2:
        r1 = m1.run(0.2)
        r2 = m2.run(0.2, parameters={"plant": {"seed": 99}})
        r1b = m1.run(0.2)
    np.testing.assert_array_equal(r1.data, r1b.data)
    assert not np.array_equal(r1["plant.v"], r2["plant.v"])
