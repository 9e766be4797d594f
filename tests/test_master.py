"""The fmpy master: equality with the direct loop, scenarios, check, bad input, aborts."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.archive import ArchiveError, safe_extract
from cosim.direct_loop import paper_loop, run_direct
from cosim.errors import CosimError, SimulationAborted
from cosim.master import Master
from cosim.recording import Recording
from cosim.scenario import ScenarioError, load_scenario
from cosim.system import Component, Connection, SystemDescription, closed_loop
from emla_controller_fmu import (
    DrsBlfController,
    DrsBlfParameters,
    PidController,
    PidParameters,
    QuinticTrajectory,
    parse_waypoints,
)
from plant_model import EmlaParameters, EmlaPlant

REPO = Path(__file__).resolve().parents[1]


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
    assert rec.interface == "torque"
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
    assert d.meta["interface"] == "torque"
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


def test_recording_files_round_trip(fmu_dir, tmp_path):
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    with Master(scn.system(fmu_dir, "pid"), record_every=10) as m:
        rec = m.run(0.2, output=tmp_path / "r")
    assert len(rec) == 20
    a = Recording.load(tmp_path / "r.csv")
    b = Recording.load(tmp_path / "r.npz")
    np.testing.assert_array_equal(a.data, rec.data)  # CSV: full precision
    # NPZ (default): float32 channels, the time column exact
    as_float32 = rec.data.astype(np.float32).astype(float)
    assert not np.array_equal(as_float32, rec.data)
    np.testing.assert_array_equal(b.data[:, 1:], as_float32[:, 1:])
    np.testing.assert_array_equal(b["time"], rec["time"])
    assert b.data.dtype == np.float64 and b.meta["npz_precision"] == "float32"
    np.testing.assert_allclose(b.data, rec.data, rtol=6e-8, atol=0)
    assert (tmp_path / "r.csv").read_text().startswith('"time","trajectory.x_ref"')
    assert b.meta["step_size"] == 1e-3
    # npz64 (--full-precision): float64 as the run had it
    rec.save(tmp_path / "full", ("npz64",))
    full = Recording.load(tmp_path / "full.npz")
    np.testing.assert_array_equal(full.data, rec.data)
    assert full.meta["npz_precision"] == "float64"
    with pytest.raises(CosimError, match="npz .float32. or npz64 .float64., not both"):
        rec.save(tmp_path / "both", ("npz", "npz64"))


def test_float32_recording_of_a_long_run_keeps_time_exact(tmp_path):
    """330 s at 1 ms: float32 cannot hold t_k = k * 1 ms (24-bit mantissa); the NPZ keeps
    the time column in float64, every other channel within float32's 6e-8 relative."""
    n = 330_001
    t = np.arange(n) * 1e-3
    data = np.column_stack([t, 0.05 + 0.2 * np.sin(t), 87.0 * np.cos(t)])
    assert not np.array_equal(t.astype(np.float32).astype(float), t)
    rec = Recording(["time", "plant.x", "plant.i_q"], data)
    rec.save(tmp_path / "long", ("npz",))
    got = Recording.load(tmp_path / "long.npz")
    np.testing.assert_array_equal(got["time"], t)
    np.testing.assert_allclose(got.data[:, 1:], data[:, 1:], rtol=6e-8, atol=0)
    size = (tmp_path / "long.npz").stat().st_size
    rec.save(tmp_path / "long64", ("npz64",))
    assert size < 0.75 * (tmp_path / "long64.npz").stat().st_size


@pytest.mark.parametrize(
    "schedule",
    [
        "0:0; 165:0; 166:25000; 330:25000",  # the paper's load
        "0.0005:-300; 0.0123:7.25; 0.02:1e4",  # odd times, before the first point, negative
        "0.3:42",  # one point: constant
    ],
)
def test_precomputed_load_values_equal_schedule_calls_to_the_bit(schedule):
    """The master evaluates every schedule on the whole grid before the loop
    (``cosim.schedules.on_grid``); the scenario loads do it with numpy (their
    ``on_grid``): the same floats as calling them at every t_k = k h."""
    from cosim.scenario import StepLoad, TableLoad
    from cosim.schedules import on_grid
    from plant_model.load import LoadProfile

    n, h = 40000, 1e-3
    table = TableLoad(LoadProfile(schedule).points)
    assert hasattr(table, "on_grid")
    for sched in (LoadProfile(schedule), table):  # plain: called per step; table: numpy
        got = on_grid(sched, n, h)
        assert len(got) == n
        assert list(got) == [sched(k * h) for k in range(n)]
    for other in (StepLoad(12.3456, 2.5e4, -1.0), lambda t: math.sin(t) * 1e3):
        assert list(on_grid(other, n, h)) == [other(k * h) for k in range(n)]


def test_a_schedules_own_grid_evaluation_is_checked():
    from cosim.schedules import on_grid

    class Short:
        def __call__(self, t):
            return 0.0

        def on_grid(self, n, h):
            return [0.0] * (n - 1)

    with pytest.raises(ValueError, match=r"on_grid\(10, 0\.001\) gave 9 values, not 10"):
        on_grid(Short(), 10, 1e-3)


def test_failing_or_non_numeric_schedule_is_refused_before_any_step(fmu_dir):
    """Schedules are evaluated before the loop: one that raises (or returns no number)
    stops the run before its first step, naming the injection and the time."""
    from cosim.system import SystemError_

    def boom(t):
        if t >= 0.0125:
            raise ZeroDivisionError("bad table")
        return 0.0

    for sched, what in (
        (boom, r"schedule\(t=0\.013\d*\) raised ZeroDivisionError"),
        (lambda t: None, r"schedule\(t=0\.0\) raised TypeError"),
    ):
        sysd = _system(fmu_dir)
        sysd.injections[0] = type(sysd.injections[0])("plant", "F_L", sched)
        with (
            Master(sysd) as m,
            pytest.raises(SystemError_, match="injection into plant.F_L: " + what),
        ):
            m.run(0.1)


def test_pythonfmu_fmus_are_called_holding_the_gil(fmu_dir, tmp_path):
    """A pythonfmu FMU (resources/slavemodule.txt) gets its hot-loop functions through
    ctypes.PyDLL; any other FMU through ctypes.CDLL (the GIL released for the call)."""
    import ctypes

    from cosim.fmi import FmuComponent

    fc = FmuComponent("plant", fmu_dir / "EmlaPlant.fmu")
    assert fc.embeds_python
    fc.instantiate()
    try:
        assert fc.bare["fmi2DoStep"]._flags_ & ctypes._FUNCFLAG_PYTHONAPI
    finally:
        fc.close()
    plain = tmp_path / "NotPython.fmu"
    with zipfile.ZipFile(fmu_dir / "EmlaPlant.fmu") as src, zipfile.ZipFile(plain, "w") as dst:
        for item in src.infolist():
            if item.filename != "resources/slavemodule.txt":
                dst.writestr(item, src.read(item.filename))
    assert not FmuComponent("c", plain).embeds_python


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


# --- bad input: clear errors before any step ------------------------------------------


def _system(fmu_dir, **kw):
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    return scn.system(fmu_dir, kw.pop("controller", "pid"))


def test_missing_fmu(fmu_dir, tmp_path):
    sysd = _system(fmu_dir)
    comps = [
        Component(c.name, tmp_path / "nope.fmu" if c.name == "plant" else c.fmu, c.parameters)
        for c in sysd.components
    ]
    with pytest.raises(CosimError, match=r"component 'plant': .*nope\.fmu: no such file"):
        Master(SystemDescription(comps, sysd.connections, injections=sysd.injections))


def test_corrupt_fmu(fmu_dir, tmp_path):
    bad = tmp_path / "EmlaPlant.fmu"
    bad.write_bytes(b"this is not a zip archive")
    sysd = _system(fmu_dir)
    comps = [
        Component(c.name, bad if c.name == "plant" else c.fmu, c.parameters)
        for c in sysd.components
    ]
    with pytest.raises(CosimError, match="not a readable ZIP archive"):
        Master(SystemDescription(comps, sysd.connections, injections=sysd.injections))


def test_fmu_lacking_a_connected_variable(fmu_dir):
    sysd = _system(fmu_dir)
    cons = list(sysd.connections) + [Connection.parse("plant.w_rotor -> controller.v_ref")]
    cons = [c for c in cons if str(c) != "trajectory.v_ref -> controller.v_ref"]
    with pytest.raises(
        CosimError,
        match=r"'plant' \(EmlaPlant\.fmu\) has no variable "
        r"'w_rotor'",
    ):
        Master(SystemDescription(sysd.components, cons, injections=sysd.injections))


def test_connection_between_incompatible_units(fmu_dir):
    sysd = _system(fmu_dir)
    cons = [c for c in sysd.connections if str(c) != "plant.v -> controller.v"]
    cons.append(Connection.parse("plant.omega_m -> controller.v"))
    with pytest.raises(CosimError, match=r"incompatible units 'rad/s' -> 'm/s'"):
        Master(SystemDescription(sysd.components, cons, injections=sysd.injections))


def test_unknown_parameter_name(fmu_dir):
    sysd = _system(fmu_dir)
    comps = [
        Component(c.name, c.fmu, {**c.parameters, "R_stator": 1.0}) if c.name == "plant" else c
        for c in sysd.components
    ]
    with pytest.raises(CosimError, match=r"'plant': unknown parameter name 'R_stator'"):
        Master(SystemDescription(comps, sysd.connections, injections=sysd.injections))


def test_unwritable_output_folder(fmu_dir, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores permission bits: use a file as "folder"
            ro = tmp_path / "a_file"
            ro.write_text("x")
        with (
            Master(_system(fmu_dir)) as m,
            pytest.raises(CosimError, match="is not writable|a file is in the way"),
        ):
            m.run(0.01, output=ro / "sub" / "rec")
    finally:
        (tmp_path / "ro").chmod(0o700)


def test_fmu_error_mid_run_names_fmu_call_time_and_keeps_results(fmu_dir, tmp_path):
    sysd = _system(fmu_dir)
    sysd.injections[0] = type(sysd.injections[0])(
        "plant", "F_L", lambda t: float("nan") if t >= 0.25 else 0.0
    )
    with Master(sysd) as m, pytest.raises(SimulationAborted) as ei:
        m.run(0.5, output=tmp_path / "partial")
    msg = str(ei.value)
    assert "component 'plant'" in msg and "fmi2DoStep" in msg and "t=0.250000" in msg
    assert "F_L=nan" in msg  # the FMU's own log line
    rec = ei.value.result
    assert len(rec) == 251 and rec["time"][-1] == pytest.approx(0.25)
    assert Recording.load(tmp_path / "partial.npz").data.shape == rec.data.shape


def test_ctrl_c_keeps_results(fmu_dir, tmp_path):
    def interrupt(k, n):
        if k >= 200:
            raise KeyboardInterrupt

    with Master(_system(fmu_dir)) as m, pytest.raises(SimulationAborted, match="interrupted"):
        m.run(1.0, progress=interrupt, progress_every=100, output=tmp_path / "ctrlc")
    assert len(Recording.load(tmp_path / "ctrlc.npz")) == 200


def test_python_error_mid_run_keeps_results(fmu_dir, tmp_path):
    """Any Python exception out of the loop (here a failing progress callback) stops the
    run with its type, message and time, and keeps the rows recorded so far."""

    def broken(k, n):
        if k >= 300:
            raise RuntimeError("display gone")

    with Master(_system(fmu_dir)) as m, pytest.raises(SimulationAborted) as ei:
        m.run(1.0, progress=broken, progress_every=100, output=tmp_path / "err")
    assert "RuntimeError: display gone" in str(ei.value) and "t=0.299000" in str(ei.value)
    assert isinstance(ei.value.__cause__, RuntimeError)
    assert len(ei.value.result) == 300
    assert len(Recording.load(tmp_path / "err.npz")) == 300


def test_archive_entries_that_escape_are_refused(tmp_path):
    evil = tmp_path / "evil.fmu"
    with zipfile.ZipFile(evil, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
        z.writestr("../../outside.txt", "gotcha")
    with pytest.raises(ArchiveError, match="escapes the extraction folder"):
        safe_extract(evil, tmp_path / "x")
    assert not (tmp_path / "outside.txt").exists()
    absolute = tmp_path / "abs.fmu"
    with zipfile.ZipFile(absolute, "w") as z:
        z.writestr("/etc/passwd_copy", "x")
    with pytest.raises(ArchiveError, match="absolute path"):
        safe_extract(absolute, tmp_path / "y")


def test_xml_entities_are_not_expanded(fmu_dir, tmp_path):
    bomb = tmp_path / "EmlaPlant.fmu"
    with zipfile.ZipFile(fmu_dir / "EmlaPlant.fmu") as src, zipfile.ZipFile(bomb, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(
                    b"<fmiModelDescription",
                    b'<!DOCTYPE x [<!ENTITY a "aaaaaaaaaa">'
                    b'<!ENTITY b "&a;&a;&a;&a;&a;">]>\n<fmiModelDescription',
                    1,
                )
            dst.writestr(item, data)
    with pytest.raises(ArchiveError, match="DOCTYPE/ENTITY"):
        safe_extract(bomb, tmp_path / "z")


# --- scenarios and `emla-cosim check` ----------------------------------------------------


def run_cli(*args, cwd=REPO):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], cwd=cwd, capture_output=True, text=True
    )


@pytest.mark.slow
def test_check_passes_on_shipped_scenarios_and_fails_on_violation(fmu_dir, tmp_path):
    shipped = sorted((REPO / "scenarios").glob("*.toml"))
    assert {p.name for p in shipped} >= {"paper.toml", "short.toml", "tuning.toml"}
    r = run_cli("check", *map(str, shipped), "--fmu-dir", str(fmu_dir))
    assert r.returncode == 0, r.stdout + r.stderr
    runs = sum(len(load_scenario(p).controllers) for p in shipped)  # a verdict a run
    assert sum(line.startswith("PASS ") for line in r.stdout.splitlines()) == runs
    strict = tmp_path / "strict.toml"
    text = (
        (REPO / "scenarios" / "short.toml")
        .read_text()
        .replace('"../params/', f'"{REPO / "cosim" / "params"}/')
    )  # the committed gains, from tmp
    strict.write_text(text.replace("max_abs_e1 = 0.010", "max_abs_e1 = 0.0001"))
    r = run_cli("check", str(strict), "--fmu-dir", str(fmu_dir))
    assert r.returncode == 1
    assert (
        "FAIL" in r.stdout and "max_abs_e1 =" in r.stdout and "exceeds the bound 0.0001" in r.stdout
    )


def test_cli_algorithm_option_overrides_the_scenario(fmu_dir, tmp_path):
    """--algorithm on run (and the other commands): the recording says which was run, and
    the zero-delay run differs from the default (Jacobi) one."""
    scn = tmp_path / "a.toml"
    scn.write_text(
        (REPO / "scenarios" / "short.toml")
        .read_text()
        .replace("duration = 20.0", "duration = 0.5")
        .replace('"../params/', f'"{REPO / "cosim" / "params"}/')
    )
    recs = {}
    for alg in ("gauss-seidel", None):
        out = tmp_path / (alg or "default")
        extra = ["--algorithm", alg] if alg else []
        r = run_cli(
            "run",
            str(scn),
            "--controller",
            "pid",
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            str(out),
            "--no-plots",
            "-q",
            *extra,
        )
        assert r.returncode == 0, r.stderr
        assert f"[{alg or 'jacobi'}]" in r.stdout
        recs[alg] = Recording.load(out / "short_pid.npz")
        assert recs[alg].meta["algorithm"] == (alg or "jacobi")
    assert not np.array_equal(recs[None]["plant.i_q"], recs["gauss-seidel"]["plant.i_q"])
    r = run_cli("check", str(scn), "--fmu-dir", str(fmu_dir), "--algorithm", "seidel")
    assert r.returncode == 2 and "invalid choice: 'seidel'" in r.stderr


@pytest.mark.parametrize(
    "text,match",
    [
        (
            "duration = 1.0\n[load]\nkind = 'sine'\n",
            r"kind = 'sine': expected one of none, step, ramp, table",
        ),
        ("duration = -1.0\n", r"duration = -1.0 \(a float\): expected a finite number > 0"),
        ("duration = 1.0\ncontrollers = ['lqr']\n", "unknown controller 'lqr'"),
        ("duration = 1.0\n[criteria]\nspeed = 1\n", "unknown criterion 'speed'"),
        ("duration = 1.0\n[trajectory]\nwaypoints = '0:0; 1:x'\n", "waypoints"),
        ("duration = [\n", "not valid TOML"),
        ("duration = 1.0005\n", "not a whole number of step_size = 0.001 steps"),
    ],
)
def test_bad_scenarios(tmp_path, text, match):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)


def test_cli_reports_errors_without_traceback(tmp_path):
    r = run_cli("run", str(tmp_path / "missing.toml"))
    assert r.returncode == 2
    assert "does not exist" in r.stderr and "Traceback" not in r.stderr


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
