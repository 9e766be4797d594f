"""The exported SSP run by the ecos CLI (a third-party Jacobi master) against our master,
to ecos's 6-decimal print (docs/ssp.md); the torque interface in libcosim and ecos."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest
from helpers_ssp import (
    DURATION,
    ECOS_VARS,
    PLANT,
    PRINT_TOL,
    REPO,
    H,
    _chatter,
    _compare_ecos,
    _ecos,
    _libcosim,
    _ours,
    _short,
)

from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.ssp.export import export_ssp, ssp_system
from cosim.ssp.parameter_sets import PARAMETER_SET, read_parameter_sets


@pytest.mark.slow
@pytest.mark.parametrize("controller,parameter_set", [("drs-blf", None), ("pid", PARAMETER_SET)])
def test_ecos_runs_the_ssp_like_our_default_run(
    controller, parameter_set, fmu_dir, scenario, tmp_path, native_tool
):
    """Every parameter type, connections and the load FMU read from the archive exactly
    as exported; ecos (a Jacobi master) equals our default run to its print precision,
    run plain (the FMUs' start values) and with the parameter set named."""
    run_ssp_ecos = _ecos(native_tool)
    path = export_ssp(scenario, controller, fmu_dir, tmp_path / "loop.ssp")
    out = run_ssp_ecos.run(
        path, tmp_path / "ecos.csv", variables=ECOS_VARS, parameter_set=parameter_set
    )
    # stop time and step come from the archive (DefaultExperiment + OSP annotation)
    e = np.genfromtxt(out, delimiter=",", names=True, deletechars="")
    n = round(DURATION / H)
    assert len(e) == n + 1
    np.testing.assert_allclose(e["time"], np.arange(n + 1) * H, rtol=0, atol=1e-12)
    ours = _ours(scenario, controller, fmu_dir, ["plant.x_true", "plant.v_true"])
    assert len(ours) == n  # rows t_0 .. t_{N-1}
    _compare_ecos(e, ours, n)
    assert e["load.F_L"][-1] == 25000.0 and e["load.F_L"][0] == 0.0
    assert np.ptp(e["trajectory.x_ref"]) > 0.01
    # our master on the archive's own system (load as an FMU) is the same run
    with Master(ssp_system(scenario, controller, fmu_dir), record=PLANT) as m:
        same = m.run(DURATION)
    for v in PLANT:
        np.testing.assert_array_equal(same[v], ours[v], err_msg=v)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_short_scenario_in_ecos_equals_ours_without_chatter(
    controller, fmu_dir, tmp_path, native_tool
):
    """scenarios/short.toml (20 s, committed gains, the 25 kN step) exported and run in a
    plain ``ecos simulate`` (no parameter set named): equal to our default run (within
    ecos's 6-decimal print, below 2e-6 m in x), and in both no chatter of the voltage
    command and the peak current within the scenario's criterion."""
    run_ssp_ecos = _ecos(native_tool)
    scn = _short()
    path = export_ssp(scn, controller, fmu_dir, tmp_path / "short.ssp")
    e = np.genfromtxt(
        run_ssp_ecos.run(path, tmp_path / "ecos.csv", variables=ECOS_VARS),
        delimiter=",",
        names=True,
        deletechars="",
    )
    n = round(scn.duration / H)
    ours = _ours(scn, controller, fmu_dir, ["plant.x_true", "plant.v_true"])
    _compare_ecos(e, ours, n)
    crit = scn.criteria_for(controller)
    for where, figs in (
        ("ours", _chatter(ours["controller.u_q"], ours["plant.i_q"])),
        ("ecos", _chatter(e["plant.u_q"], e["plant.i_q"])),
    ):
        print(f"\n{controller} {where}: {figs}")
        for key, value in figs.items():
            assert value <= crit[key], (where, key, value)


@pytest.mark.slow
def test_ecos_runner_short_run_and_bad_variable(archive, tmp_path, native_tool):
    """ecos 0.7.2 dies with SIGFPE on runs under 10 steps: the runner runs 10 and cuts."""
    run_ssp_ecos = _ecos(native_tool)
    out = run_ssp_ecos.run(
        archive, tmp_path / "short.csv", stop_time=0.003, variables=["plant.x", "load.profile"]
    )
    rows = list(csv.reader(open(out, newline="")))
    assert rows[0] == ["time", "plant.x", "load.profile"]
    assert [r[0] for r in rows[1:]] == ["0", "0.001", "0.002", "0.003"]
    assert rows[1][2] == "0.0:0.0; 1.999999:0.0; 2.0:25000.0"  # the String parameter
    assert (
        run_ssp_ecos.main([str(archive), "-o", str(tmp_path / "x.csv"), "--var", "plant.nope"]) == 1
    )
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_torque_interface_ssp_in_libcosim_and_ecos(controller, fmu_dir, tmp_path, native_tool):
    """The torque interface exported (the controller's tau_ref into the plant's servo
    drive, the switches in the archive's values): libcosim gives our default run to the
    last bit, a plain ``ecos simulate`` to its print precision."""
    scn = dataclasses.replace(
        load_scenario(REPO / "scenarios" / "short.toml", interface="torque"), duration=DURATION
    )
    path = export_ssp(scn, controller, fmu_dir, tmp_path / "torque.ssp")
    assert read_parameter_sets(path)["plant"]["torque_interface"] is True
    n = round(DURATION / H)
    ours = _ours(scn, controller, fmu_dir, ["plant.x_true", "plant.v_true", "plant.drive_u_q"])
    assert np.ptp(ours["controller.tau_ref"]) > 1.0  # the drive is driven
    got = _libcosim(path, n, [*PLANT, "plant.tau_ref", "plant.drive_u_q"])
    for j, v in enumerate(PLANT):
        np.testing.assert_array_equal(got[:-1, j], ours[v][1:], err_msg=v)
    np.testing.assert_array_equal(got[:, len(PLANT)], ours["controller.tau_ref"])
    np.testing.assert_array_equal(got[:-1, len(PLANT) + 1], ours["plant.drive_u_q"][1:])
    run_ssp_ecos = _ecos(native_tool)
    e = np.genfromtxt(
        run_ssp_ecos.run(
            path, tmp_path / "ecos.csv", variables=[*PLANT, "plant.tau_ref", "trajectory.x_ref"]
        ),
        delimiter=",",
        names=True,
        deletechars="",
    )
    for v in (*PLANT, "trajectory.x_ref"):
        np.testing.assert_allclose(e[v][:n], ours[v], rtol=0, atol=PRINT_TOL, err_msg=v)
    np.testing.assert_allclose(
        e["plant.tau_ref"][:n],
        ours["controller.tau_ref"],
        rtol=0,
        atol=PRINT_TOL,
        err_msg="plant.tau_ref",
    )
    assert np.ptp(ours["plant.x_true"]) > 1e-3
