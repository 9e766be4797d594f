"""The exported SSP run by libcosim (bit for bit) and fmpy's simulate_ssp against our master,
at other step sizes too; what a host cannot apply (docs/ssp.md)."""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers_ssp import (
    DURATION,
    PLANT,
    H,
    _chatter,
    _fmpy_ssp,
    _libcosim,
    _ours,
    _short,
)

from cosim.ssp.export import export_ssp
from cosim.ssp.parameter_sets import read_parameter_sets


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_libcosim_runs_the_ssp_bit_identical_to_our_default_run(
    controller, fmu_dir, scenario, tmp_path
):
    """Second third-party master, full precision: libcosim (PyPI libcosimpy) loads the
    .ssp itself (parameter sets, connections, OSP step annotation) and gives our default
    run to the last bit."""
    path = export_ssp(scenario, controller, fmu_dir, tmp_path / "loop.ssp")
    n = round(DURATION / H)
    got = _libcosim(path, n, [*PLANT, "plant.u_q"])
    ours = _ours(scenario, controller, fmu_dir, ["plant.x_true", "plant.v_true"])
    for j, v in enumerate(PLANT):
        np.testing.assert_array_equal(got[:-1, j], ours[v][1:], err_msg=v)
    # libcosim's row of t_k+1 shows the input of the step that ended there: the voltage
    # the plant received over [t_k, t_k+1], our row k
    np.testing.assert_array_equal(got[:, len(PLANT)], ours["controller.u_q"])


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_short_scenario_in_libcosim_bit_identical_without_chatter(controller, fmu_dir, tmp_path):
    scn = _short()
    path = export_ssp(scn, controller, fmu_dir, tmp_path / "short.ssp")
    n = round(scn.duration / H)
    got = _libcosim(path, n, ["plant.x", "plant.i_q", "plant.u_q"])
    ours = _ours(scn, controller, fmu_dir)
    np.testing.assert_array_equal(got[:-1, 0], ours["plant.x"][1:])
    np.testing.assert_array_equal(got[:-1, 1], ours["plant.i_q"][1:])
    np.testing.assert_array_equal(got[:, 2], ours["controller.u_q"])  # see above
    crit = scn.criteria_for(controller)
    figs = _chatter(got[:, 2], got[:, 1])
    print(f"\n{controller} libcosim: {figs}")
    for key, value in figs.items():
        assert value <= crit[key], (key, value)


@pytest.mark.slow
def test_scenario_at_other_steps_end_to_end(fmu_dir, tmp_path):
    """scenarios/short.toml with step_size 2 ms and 0.5 ms (PID; the DRS-BLF's gains are
    tuned for 1 ms and lose accuracy at 2 ms, docs/fmus/README.md): our master runs it and
    tracks as at 1 ms; the exported archive carries the step and libcosim runs it to the
    last bit like our master."""
    scn = _short()
    errors = {}
    for h in (0.001, 0.002, 0.0005):
        run = dataclasses.replace(scn, step_size=h)
        ours = _ours(run, "pid", fmu_dir, ["plant.x_true", "trajectory.x_ref"])
        assert len(ours) == round(scn.duration / h)
        errors[h] = float(
            np.max(np.abs(ours["plant.x_true"] - ours["trajectory.x_ref"])[round(2.0 / h) :])
        )
        if h == 0.002:
            path = export_ssp(run, "pid", fmu_dir, tmp_path / "h2.ssp")
            with zipfile.ZipFile(path) as z:
                ssd = z.read("SystemStructure.ssd").decode()
            assert 'baseStepSize="0.002"' in ssd
            n = round(scn.duration / h)
            got = _libcosim(path, n, PLANT, step_ns=2_000_000)
            for j, v in enumerate(PLANT):
                np.testing.assert_array_equal(
                    got[:-1, j], _ours(run, "pid", fmu_dir, PLANT)[v][1:], err_msg=v
                )
    print(f"\nmax |x_true - x_ref| after 2 s: {errors}")
    bound = scn.criteria_for("pid")["max_abs_e1"]  # the scenario's own: 10 mm
    for h in (0.002, 0.0005):
        assert errors[h] < 1.5 * errors[0.001] < bound


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_fmpy_simulate_ssp_runs_the_scenario_without_options(
    controller, fmu_dir, scenario, tmp_path, monkeypatch
):
    """fmpy's ``simulate_ssp`` applies no parameter set and cannot set a String; on the
    exported archive it still runs the scenario, because the FMUs start with its values:

    * bit-identical to fmpy on the same archive with the build's FMUs (no start values)
      and every value set by the host through fmi2Set* before initialization (fmpy's own
      parameter path, given String support), so the start values are exactly the
      scenario's, of every type;
    * the references and the load bit-identical to our default run (no inputs); the plant
      within 1e-4 m of it: fmpy starts every input at 0.0 instead of the outputs'
      initial values (its first controller step sees x = 0), a start transient whose size
      is the gains' (2.5e-5 m with the previous tunings, 5e-5 m with this round's) and
      which decays (within 5e-6 m after 1 s), not a parameter (without the values x is
      5 mm off)."""
    import fmpy.ssp.simulation as fs

    path = export_ssp(scenario, controller, fmu_dir, tmp_path / "loop.ssp")
    plain = _fmpy_ssp(path, DURATION)
    # the reference: the build's FMUs, the values set by the host
    ref_path = tmp_path / "unparameterised.ssp"
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(ref_path, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename.startswith("resources/"):
                data = (fmu_dir / Path(info.filename).name).read_bytes()
            zout.writestr(info, data)
    sets = read_parameter_sets(path)

    class Value:
        def __init__(self, name, value):
            self.name, self.value = name, value

    class Set:
        parameters = [
            Value(f"{comp}.{n}", v) for comp, vals in sets.items() for n, v in vals.items()
        ]

    real_set_value = fs.set_value

    def set_value(component, name, value):
        if component.variables[name].type == "String":
            component.fmu.setString([component.variables[name].valueReference], [value])
        else:
            real_set_value(component, name, value)

    monkeypatch.setattr(fs, "set_value", set_value)
    ref = fs.simulate_ssp(str(ref_path), stop_time=DURATION, step_size=H, parameter_set=Set())
    monkeypatch.undo()
    unset = _fmpy_ssp(ref_path, DURATION)  # what a plain run gave before: FMU defaults
    for name in plain.dtype.names:
        np.testing.assert_array_equal(plain[name], ref[name], err_msg=name)
    n = round(DURATION / H)
    assert len(plain) in (n, n + 1)  # fmpy accumulates t += H: one more step may fit
    plain, unset = plain[:n], unset[:n]
    ours = _ours(scenario, controller, fmu_dir, ["plant.x_true"])
    # fmpy's row k holds the outputs after the step from t_k: our row k + 1
    np.testing.assert_array_equal(plain["trajectory.x_ref"][:-1], ours["trajectory.x_ref"][1:])
    np.testing.assert_array_equal(plain["load.F_L"][:-1], ours["plant.F_L"][1:])
    dx = np.abs(plain["plant.x_true"][:-1] - ours["plant.x_true"][1:])
    print(
        f"\n{controller}: fmpy simulate_ssp vs ours, max |x_true| difference {dx.max():.3g} m "
        f"(after 1 s {dx[1000:].max():.3g} m); without the values "
        f"{np.abs(unset['plant.x_true'][:-1] - ours['plant.x_true'][1:]).max():.3g} m"
    )
    assert dx.max() < 1e-4 and dx[1000:].max() < 5e-6
    assert np.abs(unset["plant.x_true"][:-1] - ours["plant.x_true"][1:]).max() > 1e-3


def test_host_notes_name_what_a_host_cannot_apply():
    from cosim.ssp.defaults import host_notes

    values = {
        "trajectory": {"waypoints": ("String", "0:0.05")},
        "plant": {"x0": ("Real", 0.045)},
        "mine": {"gain": ("Real", 2.0), "label": ("String", "a")},
    }
    ours = host_notes({k: v for k, v in values.items() if k != "mine"}, set())
    assert ours == [
        "note: String values trajectory.waypoints: the FMUs start with them, so "
        "a plain run has them; fmpy's simulate_ssp cannot set a String from a "
        "parameter set ('Unsupported type: String')"
    ]
    notes = host_notes(values, {"mine"})
    assert notes[0] == (
        "note: mine.gain, mine.label reach 'mine' (not an emla-cosim FMU) "
        "only through its parameter set: libcosim applies it, ecos only with "
        "--parameterSet scenario, fmpy's simulate_ssp not at all"
    )
    assert notes[1].startswith("note: String values trajectory.waypoints, mine.label: fmpy's")
    assert host_notes({"plant": {"x0": ("Real", 0.045)}}, set()) == []
