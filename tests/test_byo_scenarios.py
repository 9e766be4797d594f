"""Scenarios with a user's component (cosim.experiment.byo, docs/byo.md): the HydraulicLoad
C FMU as the load, deliberately wrong variants of it (a missing variable, a wrong
causality, a wrong unit), a user's controller or plant, and what the metrics can say."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers_byo import (
    A_P,
    BUILD,
    EXAMPLE,
    P_SET,
    PARAMS,
    REPO,
)

from cosim.base.errors import CosimError
from cosim.engine.master import Master
from cosim.experiment.byo import applicable_criteria, paper_metrics
from cosim.experiment.runner import run_one, run_scenario
from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError
from cosim.results.recording import Recording
from cosim.ssp.export import export_ssp
from cosim.ssp.reader import load_ssp


def _variant(hyd_dir, name, change, defines=()):
    return BUILD.build(hyd_dir / name, variables=BUILD.variant(change), defines=defines)


def _rename(vs, old, **kw):
    i = next(i for i, v in enumerate(vs) if v[0] == old)
    name, causality, unit, start, desc = vs[i]
    vs[i] = (
        kw.get("name", name),
        kw.get("causality", causality),
        kw.get("unit", unit),
        kw.get("start", start),
        desc,
    )


def _scenario(tmp_path, fmu, duration=3.0, extra="", load_table=None):
    """examples/hydraulic_load/hydraulic.toml cut to ``duration`` with the load at 1-1.5 s
    and the FMU ``fmu``; every path absolute."""
    text = (EXAMPLE / "hydraulic.toml").read_text()
    text = text.replace("duration = 20.0", f"duration = {duration}")
    text = text.replace('"../../cosim/params/', f'"{PARAMS}/')
    text = text.replace('"../../build/hydraulic/HydraulicLoad.fmu"', f'"{fmu}"')
    text = text.replace("t_on = 10.0, t_ramp = 1.0", "t_on = 1.0, t_ramp = 0.5")
    text = text.replace(
        'waypoints = "0:0.05; 5:0.05; 17:0.25; 20:0.25"',
        'waypoints = "0:0.05; 0.5:0.05; 2.5:0.08; 3:0.08"',
    )
    if load_table is not None:
        text = text.replace("[components.load]", load_table + "\n[components.load]")
    path = tmp_path / "hyd.toml"
    path.write_text(text + extra)
    return path


def test_hydraulic_scenario_replaces_the_load_profile(hydraulic, fmu_dir, tmp_path):
    """The C load in the closed loop: the master schedule is gone (no injection), the
    cylinder's force reaches 25 kN and pushes the rod, the paper's metrics and criteria
    apply (every signal they need is recorded)."""
    scn = load_scenario(_scenario(tmp_path, hydraulic))
    system = scn.system(fmu_dir, "drs-blf")
    assert [c.name for c in system.components] == ["trajectory", "controller", "load", "plant"]
    assert system.injections == []
    assert "plant.v_true -> load.v" in map(str, system.connections)
    assert "load.F_L -> plant.F_L" in map(str, system.connections)
    results = run_scenario(scn, fmu_dir, tmp_path / "out", controllers=["drs-blf"], progress=False)
    rec, figs, failed = results["drs-blf"]
    assert "unavailable" not in figs and "criteria_not_applied" not in figs
    assert failed == []
    assert {"load.F_L", "load.p", "load.y", "load.Q", "load.p_s"} <= set(rec.names)
    f = rec["F_L"]
    assert f[:900].max() < 500.0  # back-pressure only, unloaded
    assert f[-1] == pytest.approx(P_SET * A_P, rel=0.01)  # 25 kN, the rod at rest
    assert figs["max_abs_e1"] < 0.010
    assert (tmp_path / "out" / "hydraulic_drs-blf.npz").is_file()


def test_unit_conversion_kn_variant_gives_the_same_run(hydraulic, hyd_dir, fmu_dir, tmp_path):
    """The same C code compiled to output kN, declared in kN (a UnitDefinition with
    factor 1000): the master converts kN -> N and the loop runs as with the N build."""
    kn = _variant(
        hyd_dir, "kn", lambda vs: _rename(vs, "F_L", unit="kN"), defines=("FORCE_SCALE=1e-3",)
    )
    recs = {}
    for key, fmu in (("N", hydraulic), ("kN", kn)):
        (tmp_path / key).mkdir()
        scn = load_scenario(_scenario(tmp_path / key, fmu, duration=2.0))
        recs[key], _ = run_one(scn, "pid", fmu_dir, progress=False)
    assert recs["kN"]["load.F_L"][-1] == pytest.approx(recs["N"]["load.F_L"][-1] / 1000, rel=1e-12)
    np.testing.assert_allclose(
        recs["kN"]["plant.x_true"], recs["N"]["plant.x_true"], rtol=0, atol=1e-9
    )


@pytest.mark.parametrize(
    "case, change, message",
    [
        (
            "missing variable",
            lambda vs: _rename(vs, "F_L", name="F_rod"),
            r"connection load.F_L -> plant.F_L: component 'load' \(HydraulicLoad.fmu\) has no "
            r"variable 'F_L'",
        ),
        (
            "wrong causality",
            lambda vs: _rename(vs, "v", causality="output", start=None),
            r"connection plant.v_true -> load.v: load.v is an output, not an input",
        ),
        (
            "wrong unit",
            lambda vs: _rename(vs, "F_L", unit="Pa"),
            r"connection load.F_L -> plant.F_L: incompatible units 'Pa' -> 'N' \(unit 'Pa' "
            r"\(kg m\^-1 s\^-2\) -> 'N' \(kg m s\^-2\): different dimensions\)",
        ),
    ],
)
def test_wrong_user_fmu_is_refused_before_the_first_step(
    hyd_dir, fmu_dir, tmp_path, case, change, message
):
    bad = _variant(hyd_dir, case.replace(" ", "_"), change)
    path = _scenario(tmp_path, bad)
    scn = load_scenario(path)
    with pytest.raises(CosimError, match=message) as exc:
        run_one(scn, "pid", fmu_dir, tmp_path / "out", progress=False)
    assert str(path) in str(exc.value) and "no step was taken" in str(exc.value)
    out = tmp_path / "out"
    assert not out.exists() or not list(out.iterdir())  # nothing ran, nothing written


@pytest.mark.parametrize(
    "table, message",
    [
        ('[components.load]\nfmu = "nowhere.fmu"\n', r"nowhere.fmu.*does not exist"),
        ('[components.motor]\nfmu = "x.fmu"\n', r"unknown role 'motor'"),
        (
            '[components.load]\nfmu = "{fmu}"\ninputs = {{ v = "plant" }}\n',
            r"inputs.v = 'plant': expected \"component.variable\"",
        ),
        ('[components.load]\nfmu = "{fmu}"\nspeed = 3\n', r"unknown keys \['speed'\]"),
    ],
)
def test_bad_components_table_is_a_scenario_error(hydraulic, tmp_path, table, message):
    text = (REPO / "scenarios" / "short.toml").read_text().replace('"../params/', f'"{PARAMS}/')
    text = re.sub(r"\[load\]\nkind = \"step\"\ntime = 10.0\nvalue = 25000.0\n", "", text)
    path = tmp_path / "bad.toml"
    path.write_text(text + "\n" + table.format(fmu=hydraulic))
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)


def test_load_fmu_and_load_schedule_together_are_refused(hydraulic, tmp_path):
    path = _scenario(
        tmp_path, hydraulic, load_table='[load]\nkind = "step"\ntime = 1.0\nvalue = 1.0\n'
    )
    with pytest.raises(ScenarioError, match=r"\[load\] and \[components.load\] both give"):
        load_scenario(path)


def test_metrics_say_which_signals_are_missing():
    """A recording without i_d and the DRS-BLF's errors (a user's plant and controller
    would give such): the figures needing them are NaN and named, criteria on them are
    not applied and say why; the others are computed as usual."""
    t = np.arange(2000) * 1e-3
    names = [
        "time",
        "trajectory.x_ref",
        "trajectory.v_ref",
        "plant.x",
        "plant.v",
        "plant.i_q",
        "controller.u_q",
        "controller.u_d",
        "controller.tau_ref",
    ]
    data = np.column_stack(
        [
            t,
            0.05 + 0 * t,
            0 * t,
            0.05 + 1e-4 * np.sin(t),
            0 * t,
            np.cos(t),
            10 + 0 * t,
            0 * t,
            2 + 0 * t,
        ]
    )
    figs = paper_metrics(Recording(names, data), rho=(0.01, 0.05, 60.0, 20.0))
    assert figs["position_error"] == pytest.approx(1e-4 * np.sqrt(np.mean(np.sin(t) ** 2)))
    assert figs["peak_i_q"] == pytest.approx(1.0)
    assert math.isnan(figs["peak_current"])
    assert figs["unavailable"]["peak_current"] == "plant.i_d"
    # the tracking events' e2 is the measured v - v_ref (recorded here); the constraint
    # events count the controller's own e_j, e_2 included (docs/metrics.md)
    assert figs["unavailable"]["tracking_events"] == (
        "controller.e_1, controller.e_3, controller.e_4"
    )
    assert figs["unavailable"]["constraint_events"] == (
        "controller.e_1, controller.e_2, controller.e_3, controller.e_4"
    )
    keep, notes = applicable_criteria(
        figs, {"peak_i_q": 86.6, "peak_current": 86.6, "constraint_events": 0}
    )
    assert keep == {"peak_i_q": 86.6}
    assert notes == [
        "peak_current not applied: needs plant.i_d, not recorded",
        "constraint_events not applied: needs controller.e_1, controller.e_2, "
        "controller.e_3, controller.e_4, not recorded",
    ]


def test_scenario_with_user_load_exports_and_runs_back(hydraulic, fmu_dir, tmp_path):
    """export-ssp of the hydraulic scenario puts the C FMU in the archive with its values
    and connections; the archive through our master equals the scenario's run bit for bit."""
    scn = load_scenario(_scenario(tmp_path, hydraulic, duration=1.5))
    path = export_ssp(scn, "pid", fmu_dir, tmp_path / "hyd.ssp")
    with zipfile.ZipFile(path) as zf:
        assert "resources/HydraulicLoad.fmu" in zf.namelist()
    from fmpy.ssp.ssd import read_ssd

    read_ssd(str(path), validate=True)  # the SSP 1.0 schema
    ssp = load_ssp(path)
    assert ssp.system.component("load").parameters == {"p_set": 8.02e6, "t_on": 1.0, "t_ramp": 0.5}
    with Master(ssp.system, record=ssp.record) as m:
        got = m.run(ssp.duration)
    ours, _ = run_one(scn, "pid", fmu_dir, progress=False)
    for n in ("plant.x", "plant.i_q", "controller.u_q", "load.F_L", "load.p"):
        np.testing.assert_array_equal(got[n], ours[n], err_msg=n)


def test_scenario_replaces_the_controller(fmu_dir, tmp_path):
    """Our PID FMU, copied under another name and given as the user's controller with the
    committed gains inline: the run is the PID run of the same scenario, bit for bit, and
    is named after the FMU."""
    import json
    import shutil

    own = shutil.copy(fmu_dir / "PidController.fmu", tmp_path / "MyPid.fmu")
    gains = json.loads((PARAMS / "pid_gains.json").read_text())
    gains = gains.get("parameters", gains)
    base = (
        (REPO / "scenarios" / "short.toml")
        .read_text()
        .replace("duration = 20.0", "duration = 1.0")
        .replace('"../params/', f'"{PARAMS}/')
    )
    (tmp_path / "ref.toml").write_text(
        base.replace('controllers = ["drs-blf", "pid"]', 'controllers = ["pid"]')
    )
    # the committed gains' tables ([drs-blf], [pid] and their [<controller>.torque] tables)
    text = re.sub(r"\[(drs-blf|pid)(\.torque)?\]\nfile = .*\n\n?", "", base)
    text = re.sub(r'controllers = \["drs-blf", "pid"\]\n', "", text)
    text = re.sub(r"\[criteria.drs-blf\]\nconstraint_events = 0\n", "", text)
    inline = ", ".join(f"{k} = {float(v)!r}" for k, v in gains.items())
    text += f'\n[components.controller]\nfmu = "{own}"\nparameters = {{ {inline} }}\n'
    (tmp_path / "own.toml").write_text(text)
    scn = load_scenario(tmp_path / "own.toml")
    assert scn.controllers == ["MyPid"]
    res = run_scenario(scn, fmu_dir, progress=False)
    rec, figs, failed = res["MyPid"]
    assert failed == []
    ref = run_scenario(load_scenario(tmp_path / "ref.toml"), fmu_dir, progress=False)["pid"][0]
    for n in ref.names:
        np.testing.assert_array_equal(rec[n], ref[n], err_msg=n)


def test_tune_refuses_a_scenario_with_own_components(hydraulic, tmp_path):
    path = _scenario(tmp_path, hydraulic)
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "tune", str(path), "--out", str(tmp_path / "t")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 2
    assert "replaces the load by its own FMU ([components])" in r.stderr


@pytest.mark.slow
def test_hydraulic_archive_in_libcosim_equals_our_run(hydraulic, fmu_dir, tmp_path):
    """A third-party master with the C FMU in the loop: libcosim (PyPI libcosimpy) runs the
    hydraulic scenario's exported archive as our master does, to 1e-11 relative.  Not bit
    for bit: from the ninth step on libcosim passes step sizes that are differences of its
    communication points (0.0009999999999999992, 0.0010000000000000009, ..., the FMU's
    h_last output shows them), and the C FMU integrates with the step it is given (our
    pythonfmu FMUs count their steps, which is why the closed loop of our own FMUs agrees
    bit for bit, tests/test_ssp_in_libcosim.py).  Observed: at most 6e-14 relative over 1.5 s."""
    from helpers_ssp import _libcosim

    scn = load_scenario(_scenario(tmp_path, hydraulic, duration=1.5))
    path = export_ssp(scn, "pid", fmu_dir, tmp_path / "hyd.ssp")
    names = ["plant.x_true", "plant.i_q", "load.F_L", "load.p", "load.h_last"]
    got = _libcosim(path, 1500, names)
    ours, _ = run_one(scn, "pid", fmu_dir, progress=False)
    assert ours["load.F_L"][-1] > 20000.0
    assert set(ours["load.h_last"][1:]) == {1e-3}
    assert got[8, -1] == 0.0009999999999999992  # libcosim's ninth step
    for j, v in enumerate(names):  # libcosim's rows are t_1 .. t_N, ours t_0 .. t_N-1
        np.testing.assert_allclose(
            got[:-1, j], ours[v][1:], rtol=1e-11, atol=1e-12 * np.max(np.abs(ours[v])), err_msg=v
        )


def test_scenario_replaces_the_plant(fmu_dir, tmp_path):
    """Our plant FMU copied as a user's plant, its values in [components.plant]: the loop's
    connections are kept by name, the master's load still goes into its F_L, and the run
    is the scenario's own, bit for bit."""
    import shutil

    own = shutil.copy(fmu_dir / "EmlaPlant.fmu", tmp_path / "TheirEmla.fmu")
    base = (
        (REPO / "scenarios" / "short.toml")
        .read_text()
        .replace("duration = 20.0", "duration = 1.0")
        .replace('"../params/', f'"{PARAMS}/')
    )
    (tmp_path / "ref.toml").write_text(base)
    text = base.replace("[plant]\nx0 = 0.045\nseed = 1\n", "")
    text += f'\n[components.plant]\nfmu = "{own}"\nparameters = {{ x0 = 0.045, seed = 1 }}\n'
    (tmp_path / "own.toml").write_text(text)
    scn = load_scenario(tmp_path / "own.toml")
    assert scn.system(fmu_dir, "pid").component("plant").fmu == Path(own)
    assert [(i.component, i.variable) for i in scn.system(fmu_dir, "pid").injections] == [
        ("plant", "F_L")
    ]
    rec, _ = run_one(scn, "pid", fmu_dir, progress=False)
    ref, _ = run_one(load_scenario(tmp_path / "ref.toml"), "pid", fmu_dir, progress=False)
    for n in ref.names:
        np.testing.assert_array_equal(rec[n], ref[n], err_msg=n)
