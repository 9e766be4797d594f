"""Bring your own FMU (docs/byo.md): SSP archives run by our master (cosim.ssp_import),
scenarios with a user's component (cosim.byo), and the HydraulicLoad example, a plain-C
FMU compiled here with gcc against fmpy's FMI 2.0 headers, with deliberately wrong
variants of it (a missing variable, a wrong causality, a wrong unit)."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.byo import applicable_criteria, paper_metrics
from cosim.errors import CosimError, SimulationAborted
from cosim.experiment import run_one, run_scenario
from cosim.master import Master
from cosim.recording import Recording
from cosim.scenario import ScenarioError, StepLoad, load_scenario
from cosim.ssp import export_ssp
from cosim.ssp_import import SspImportError, load_ssp
from cosim.system import Component, SystemDescription

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "hydraulic_load"
PARAMS = REPO / "cosim" / "params"
A_P, P_SET = 3.117e-3, 8.02e6  # the example's defaults: 25.0 kN at the setpoint


def _builder():
    spec = importlib.util.spec_from_file_location("hydraulic_build", EXAMPLE / "build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


BUILD = _builder()


@pytest.fixture(scope="module")
def hyd_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("hydraulic")


@pytest.fixture(scope="module")
def hydraulic(hyd_dir):
    """The example FMU, compiled with gcc and validated with fmpy (build.build)."""
    return BUILD.build(hyd_dir)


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


# --- the C example on its own --------------------------------------------------------------


def test_c_fmu_builds_validates_and_reaches_the_valve_force(hydraulic):
    """Compiled from C (no Python inside), fmpy-valid, run on its own by fmpy: rod at rest,
    the setpoint ramps from 1 s to 1.5 s and the force settles at p_set * A_p, the
    closed-form equilibrium (no flow: p = p_s; piston at rest: F_L = A_p p)."""
    from fmpy import read_model_description, simulate_fmu
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(hydraulic)) == []
    with zipfile.ZipFile(hydraulic) as zf:
        names = set(zf.namelist())
    assert {
        "modelDescription.xml",
        "binaries/linux64/HydraulicLoad.so",
        "sources/hydraulic_load.c",
    } <= names
    assert not any("resources/" in n for n in names)  # not a pythonfmu FMU
    md = read_model_description(str(hydraulic))
    assert md.generationTool.startswith("emla-cosim examples/hydraulic_load")
    r = simulate_fmu(
        str(hydraulic),
        stop_time=3.0,
        step_size=1e-3,
        output_interval=1e-3,
        start_values={"t_on": 1.0, "t_ramp": 0.5},
        output=["F_L", "p", "p_s"],
    )
    assert r["F_L"][900] == 0.0  # before t_on: no pressure
    assert r["F_L"][-1] == pytest.approx(P_SET * A_P, rel=1e-9)
    assert r["p"][-1] == pytest.approx(P_SET, rel=1e-9)
    assert 0.3 * P_SET < r["p"][1250] < 0.7 * P_SET  # on its way during the ramp


def test_c_fmu_pressure_dynamics_match_an_independent_solution(hydraulic):
    """The FMU (RK4 sub-steps, rod moving at a constant 0.05 m/s) against scipy's Radau of
    the equations of docs/hydraulic-load.md, written again here: force and pressure."""
    from fmpy import simulate_fmu
    from scipy.integrate import solve_ivp

    P = {n: s for n, c, _, s, _ in BUILD.VARIABLES if c == "parameter"}
    P.update(t_on=0.2, t_ramp=0.3)
    v = 0.05

    def ps(t):
        return P["p_tank"] + (P["p_set"] - P["p_tank"]) * min(
            max((t - P["t_on"]) / P["t_ramp"], 0), 1
        )

    def rhs(t, z):
        s, w, y, p = z
        f = max(0.0, P["k_s"] * s + P["c_s"] * (v - w))
        dp = ps(t) - p
        q = (
            P["C_d"]
            * P["A_o"]
            * math.sqrt(2 / P["rho"])
            * dp
            / (dp * dp + P["dp_lam"] ** 2) ** 0.25
        )
        return [
            v - w,
            (f - P["A_p"] * p - P["b_p"] * w) / P["m_p"],
            w,
            P["beta"] / (P["V_0"] - P["A_p"] * y) * (q + P["A_p"] * w),
        ]

    ref = solve_ivp(
        rhs,
        (0, 1.0),
        [0, 0, 0, 0],
        method="Radau",
        rtol=1e-11,
        atol=1e-13,
        dense_output=True,
        max_step=5e-4,
    )
    inputs = np.array([(0.0, v)], dtype=[("time", float), ("v", float)])
    r = simulate_fmu(
        str(hydraulic),
        stop_time=1.0,
        step_size=1e-3,
        output_interval=1e-3,
        start_values={"t_on": 0.2, "t_ramp": 0.3},
        input=inputs,
        output=["F_L", "p"],
    )
    s, w, y, p = ref.sol(r["time"])
    f = P["k_s"] * s + P["c_s"] * (v - w)
    k = r["time"] > 0.05  # after the piston has picked up the rod's speed
    # relative to the value, floors 0.1 MPa and 100 N (docs/hydraulic-load.md: 1.1e-7)
    assert np.max(np.abs(r["p"][k] - p[k]) / np.maximum(np.abs(p[k]), 1e5)) < 1e-6
    assert np.max(np.abs(r["F_L"][k] - f[k]) / np.maximum(np.abs(f[k]), 100.0)) < 1e-6
    assert r["F_L"][-1] > 20000.0 and r["p"][-1] > 0.9 * P["p_set"]


@pytest.mark.parametrize(
    "name, value, why",
    [
        ("k_s", -1.0, "parameter k_s = -1 must be > 0"),
        ("b_p", -5.0, "parameter b_p = -5 must be >= 0"),
        ("beta", math.nan, "parameter beta = nan is not finite"),
    ],
)
def test_c_fmu_refuses_bad_parameters_naming_them(hydraulic, name, value, why):
    sysd = SystemDescription([Component("load", hydraulic, {name: value})], [])
    with Master(sysd) as m, pytest.raises(CosimError) as exc:
        m.run(0.01)
    assert "fmi2ExitInitializationMode" in str(exc.value) and why in str(exc.value)


# --- a scenario with the user's load FMU ---------------------------------------------------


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
    # the safety figures' e2 is the measured v - v_ref (recorded here), not the DRS-BLF's e_2
    assert figs["unavailable"]["constraint_events"] == (
        "controller.e_1, controller.e_3, controller.e_4"
    )
    keep, notes = applicable_criteria(
        figs, {"peak_i_q": 86.6, "peak_current": 86.6, "constraint_events": 0}
    )
    assert keep == {"peak_i_q": 86.6}
    assert notes == [
        "peak_current not applied: needs plant.i_d, not recorded",
        "constraint_events not applied: needs controller.e_1, controller.e_3, "
        "controller.e_4, not recorded",
    ]


# --- SSP archives through our master -------------------------------------------------------


@pytest.fixture(scope="module")
def short2():
    """scenarios/short.toml cut to 2 s with the 25 kN step at 1 s."""
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    return dataclasses.replace(scn, duration=2.0, load=StepLoad(1.0, 25000.0))


@pytest.fixture(scope="module")
def exported(short2, fmu_dir, tmp_path_factory):
    d = tmp_path_factory.mktemp("byo_ssp")
    return {c: export_ssp(short2, c, fmu_dir, d / f"short_{c}.ssp") for c in ("drs-blf", "pid")}


@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
@pytest.mark.parametrize("algorithm", [None, "gauss-seidel"])
def test_exported_ssp_runs_back_bit_identical(short2, exported, fmu_dir, controller, algorithm):
    """export-ssp, then the archive through our master: every recorded channel equals the
    scenario's own run bit for bit (the load FMU's output equals the injected schedule)."""
    ssp = load_ssp(exported[controller], algorithm=algorithm)
    assert ssp.duration == 2.0 and ssp.system.step_size == 1e-3
    assert ssp.system.algorithm == (algorithm or "jacobi")
    assert ssp.system.component("plant").parameters == {"x0": 0.045, "seed": 1}
    with Master(ssp.system, record=ssp.record) as m:
        got = m.run(ssp.duration)
    scn = dataclasses.replace(short2, algorithm=algorithm or "jacobi")
    with Master(
        scn.system(fmu_dir, controller), record=[r for r in ssp.record if not r.startswith("load.")]
    ) as m:
        ours = m.run(scn.duration)
    common = [n for n in ours.names if n in got.names]
    assert len(common) >= 20
    for n in common:
        np.testing.assert_array_equal(got[n], ours[n], err_msg=n)
    np.testing.assert_array_equal(got["load.F_L"], ours["plant.F_L"])


def test_cli_run_and_check_an_ssp(exported, tmp_path):
    out = tmp_path / "o"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "run",
            str(exported["pid"]),
            "--out",
            str(out),
            "-q",
            "--stop-time",
            "0.5",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert "step 0.001 s (emla:Master stepSize) [jacobi]" in r.stdout
    assert "Position error (m)" in r.stdout
    rec = Recording.load(out / "short_pid.npz")
    assert len(rec) == 500 and "load.F_L" in rec.names
    pngs = {p.name for p in out.glob("*.png")}
    assert {
        "short_pid_signals_plant_1.png",
        "short_pid_signals_load.png",
        "short_pid_tracking.png",
    } <= pngs
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "check", str(exported["pid"]), "--stop-time", "0.2"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 0 and r.stdout.startswith("PASS"), r.stdout + r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", str(exported["pid"]), "--gains", "x.json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "--gains and --controller apply to scenarios" in r.stderr


def _rewrite(src: Path, dst: Path, edit) -> Path:
    """A copy of archive ``src`` with its SystemStructure.ssd passed through ``edit``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "SystemStructure.ssd":
                data = edit(data.decode()).encode()
            zout.writestr(info, data)
    return dst


_CON = (
    '<ssd:Connection startElement="trajectory" startConnector="x_ref" '
    'endElement="controller" endConnector="x_ref"'
)


@pytest.mark.parametrize(
    "case, edit, message",
    [
        (
            "nested system",
            lambda s: s.replace("</ssd:Elements>", '<ssd:System name="inner"/></ssd:Elements>', 1),
            r"<System name='inner'> is not supported",
        ),
        (
            "enumeration mapping",
            lambda s: s.replace(
                _CON + " />", _CON + "><ssc:EnumerationMappingTransformation/></ssd:Connection>"
            ),
            r"Connection trajectory.x_ref -> controller.x_ref: <EnumerationMappingTransformation> "
            r"is not supported",
        ),
        (
            "boolean mapping on a Real",
            lambda s: s.replace(
                _CON + " />",
                _CON + '><ssc:BooleanMappingTransformation><ssc:MapEntry source="true"'
                ' target="false"/></ssc:BooleanMappingTransformation></ssd:Connection>',
            ),
            r"<BooleanMappingTransformation> on a Real connection \(it applies to Boolean\)",
        ),
        (
            "start time",
            lambda s: s.replace('startTime="0.0"', 'startTime="1.5"'),
            r"DefaultExperiment startTime=1.5: only a start at 0 is supported",
        ),
        (
            "system connector",
            lambda s: s.replace(
                'startElement="trajectory" startConnector="x_ref"', 'startConnector="x_ref"'
            ),
            r"a connection to a system connector \(no startElement\) is not supported",
        ),
        (
            "mapping",
            lambda s: s.replace(
                'type="application/x-ssp-parameter-set" />',
                'type="application/x-ssp-parameter-set">'
                "<ssd:ParameterMapping/></ssd:ParameterBinding>",
                1,
            ),
            r"ParameterMapping is not supported",
        ),
        (
            "outside fmu",
            lambda s: s.replace(
                'source="resources/EmlaPlant.fmu"', 'source="file:///opt/EmlaPlant.fmu"'
            ),
            r"Component 'plant' source='file:///opt/EmlaPlant.fmu': only files inside the archive",
        ),
        (
            "wrong kind",
            lambda s: s.replace(
                '<ssd:Connector name="x_ref" kind="output"',
                '<ssd:Connector name="x_ref" kind="input"',
                1,
            ),
            r"Connector 'x_ref': kind='input', but QuinticTrajectory.fmu declares 'x_ref' as "
            r"output",
        ),
        (
            "version",
            lambda s: s.replace('version="1.0"', 'version="2.0"', 1),
            r"version='2.0': only SSP 1.0 is supported",
        ),
        (
            "component name",
            lambda s: s.replace('name="plant"', 'name="the plant"').replace(
                'Element="plant"', 'Element="the plant"'
            ),
            r"Component 'the plant': the master needs component names of letters, digits and",
        ),
    ],
)
def test_unsupported_ssp_elements_are_refused_by_name(exported, tmp_path, case, edit, message):
    bad = _rewrite(exported["pid"], tmp_path / "bad.ssp", edit)
    with pytest.raises(SspImportError, match=message):
        load_ssp(bad)


def test_ssp_linear_transformation_and_parameter_unit(exported, tmp_path):
    """ssc:LinearTransformation offset 0.01 m on the reference into the controller, and
    the plant's x0 given in mm in its .ssv: the loop tracks the shifted reference from the
    converted start (the controller's e_1 = x - received x_ref, one step held)."""

    def edit(s):
        return s.replace(
            _CON + " />", _CON + '><ssc:LinearTransformation offset="0.01"/></ssd:Connection>'
        )

    path = _rewrite(exported["pid"], tmp_path / "lt.ssp", edit)
    with zipfile.ZipFile(path) as zf:
        ssv = zf.read("parameters/plant.ssv").decode()
    ssv2 = ssv.replace(
        '<ssv:Real value="0.045" unit="m" />', '<ssv:Real value="45.0" unit="mm" />'
    ).replace(
        "</ssv:ParameterSet>",
        '<ssv:Units><ssc:Unit name="mm"><ssc:BaseUnit m="1" '
        'factor="0.001" /></ssc:Unit></ssv:Units></ssv:ParameterSet>',
    )
    assert ssv2 != ssv
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(tmp_path / "lt2.ssp", "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            zout.writestr(info, ssv2.encode() if info.filename == "parameters/plant.ssv" else data)
    ssp = load_ssp(tmp_path / "lt2.ssp")
    assert ssp.system.component("plant").parameters["x0"] == pytest.approx(0.045, rel=1e-15)
    with Master(ssp.system, record=ssp.record) as m:
        rec = m.run(1.0)
    x, xr, e1 = rec["plant.x"], rec["trajectory.x_ref"], rec["controller.e_1"]
    np.testing.assert_allclose(e1[1:], (x - (xr + 0.01))[:-1], rtol=0, atol=1e-12)
    assert xr[-1] == 0.05 and x[-1] > 0.055  # the loop left x_ref for x_ref + 0.01


def test_foreign_fmu_alone_in_an_ssp(hydraulic, tmp_path):
    """An SSP of one FMU that is not ours (no closed loop): it runs, its outputs are
    recorded and plotted, and the paper's figures are reported as missing."""
    ssd = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
  version="1.0" name="cyl">
  <ssd:System name="rig">
    <ssd:Elements>
      <ssd:Component name="cyl" source="resources/{hydraulic.name}">
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
            <ssv:Parameter name="t_on"><ssv:Real value="0.1"/></ssv:Parameter>
            <ssv:Parameter name="p_set"><ssv:Real value="40" unit="bar"/></ssv:Parameter>
          </ssv:Parameters><ssv:Units><ssc:Unit name="bar"><ssc:BaseUnit kg="1" m="-1"
            s="-2" factor="100000"/></ssc:Unit></ssv:Units></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="2.0"/>
</ssd:SystemStructureDescription>
"""
    path = tmp_path / "cyl.ssp"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(hydraulic, f"resources/{hydraulic.name}")
    ssp = load_ssp(path)
    assert ssp.step_source == "the FMUs' DefaultExperiment stepSize"
    assert ssp.system.component("cyl").parameters == {"t_on": 0.1, "p_set": 4.0e6}
    from cosim.byo import run_ssp

    rec, figs, plots = run_ssp(ssp, tmp_path / "o", progress=False)
    assert rec["cyl.F_L"][-1] == pytest.approx(4.0e6 * A_P, rel=1e-9)
    assert "position_error" in figs["unavailable"]
    assert [p.name for p in plots] == ["cyl_signals_cyl.png"]


def test_aborted_foreign_fmu_in_check(hydraulic, tmp_path):
    """check of an SSP whose FMU fails mid-run (piston driven to the end of its stroke
    by a chamber too small): ERROR (the run did not finish) with the FMU's own message,
    exit status 2."""
    ssd = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="c">
  <ssd:System name="rig"><ssd:Elements>
    <ssd:Component name="cyl" source="resources/{hydraulic.name}">
      <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
        <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
          <ssv:Parameter name="t_on"><ssv:Real value="0.0"/></ssv:Parameter>
          <ssv:Parameter name="V_0"><ssv:Real value="1e-6"/></ssv:Parameter>
          <ssv:Parameter name="k_s"><ssv:Real value="1e3"/></ssv:Parameter>
        </ssv:Parameters></ssv:ParameterSet>
      </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
    </ssd:Component></ssd:Elements></ssd:System>
  <ssd:DefaultExperiment stopTime="1.0"/>
</ssd:SystemStructureDescription>
"""
    path = tmp_path / "c.ssp"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(hydraulic, f"resources/{hydraulic.name}")
    ssp = load_ssp(path)
    from cosim.byo import run_ssp

    with pytest.raises(SimulationAborted, match=r"piston at the end of its stroke"):
        run_ssp(ssp, None, progress=False)
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "check", str(path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "ERROR" in r.stdout and "end of its stroke" in r.stdout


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
    text = re.sub(r"\[drs-blf\]\nfile = .*\n\n\[pid\]\nfile = .*\n", "", base)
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
    bit for bit, tests/test_ssp.py).  Observed: at most 6e-14 relative over 1.5 s."""
    from test_ssp import _libcosim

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


def test_unit_conversion_factors_offsets_and_refusals():
    """cosim.units.conversion against hand values: kN -> N, degC -> K (an offset), mm/s
    -> m/s, and the refusals (dimensions, a unit on one side, no definition)."""
    from fmpy.model_description import BaseUnit, Unit

    from cosim.units import UnitMismatch, conversion

    def unit(name, **kw):
        u = Unit(name=name)
        u.baseUnit = BaseUnit(**kw)
        return u

    defs = {
        u.name: u
        for u in (
            unit("N", kg=1, m=1, s=-2),
            unit("kN", kg=1, m=1, s=-2, factor=1000.0),
            unit("K", K=1),
            unit("degC", K=1, offset=273.15),
            unit("m/s", m=1, s=-1),
            unit("mm/s", m=1, s=-1, factor=1e-3),
            unit("Pa", kg=1, m=-1, s=-2),
        )
    }
    assert conversion("kN", defs, "N", defs) == (1000.0, 0.0)
    assert conversion("degC", defs, "K", defs) == (1.0, 273.15)
    a, b = conversion("K", defs, "degC", defs)
    assert a * 300.0 + b == pytest.approx(26.85, abs=1e-12)
    assert conversion("mm/s", defs, "m/s", defs) == (1e-3, 0.0)
    assert conversion("N", defs, "N", {}) == (1.0, 0.0)  # same name: same unit
    for src, dst, why in (
        ("Pa", "N", "different dimensions"),
        ("N", None, "only one side declares a unit"),
        ("lbf", "N", "'lbf' has no UnitDefinition"),
    ):
        with pytest.raises(UnitMismatch, match=why):
            conversion(src, defs, dst, defs)


def test_ssp_system_level_binding_with_prefix(hydraulic, tmp_path):
    """A parameter set bound to the System (names 'component.variable' under a prefix), as
    other tools write them, and a connector list checked against the FMU."""
    ssd = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0" name="two">
  <ssd:System name="rig">
    <ssd:Elements>
      <ssd:Component name="a" source="resources/Hyd%20Load.fmu">
        <ssd:Connectors>
          <ssd:Connector name="F_L" kind="output"><ssc:Real unit="N"/></ssd:Connector>
          <ssd:Connector name="v" kind="input"><ssc:Real unit="m/s"/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="b" source="resources/Hyd%20Load.fmu"/>
    </ssd:Elements>
    <ssd:ParameterBindings>
      <ssd:ParameterBinding source="values.ssv" prefix="rig."/>
    </ssd:ParameterBindings>
  </ssd:System>
  <ssd:DefaultExperiment stopTime="1.5">
    <ssd:Annotations><ssc:Annotation type="com.opensimulationplatform">
      <osp:Algorithm xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations">
        <osp:FixedStepAlgorithm baseStepSize="0.002"/></osp:Algorithm>
    </ssc:Annotation></ssd:Annotations>
  </ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
"""
    ssv = """<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
  version="1.0" name="v"><ssv:Parameters>
  <ssv:Parameter name="rig.a.t_on"><ssv:Real value="0.0"/></ssv:Parameter>
  <ssv:Parameter name="rig.b.p_set"><ssv:Real value="1e6"/></ssv:Parameter>
  <ssv:Parameter name="rig.b.t_on"><ssv:Real value="0.0"/></ssv:Parameter>
</ssv:Parameters></ssv:ParameterSet>
"""
    path = tmp_path / "two.ssp"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.writestr("values.ssv", ssv)
        zf.write(hydraulic, "resources/Hyd Load.fmu")
    ssp = load_ssp(path)
    assert ssp.system.step_size == 0.002
    assert ssp.step_source == "osp:FixedStepAlgorithm baseStepSize"
    assert ssp.system.component("a").parameters == {"t_on": 0.0}
    assert ssp.system.component("b").parameters == {"p_set": 1e6, "t_on": 0.0}
    with Master(ssp.system, record=ssp.record) as m:
        rec = m.run(ssp.duration)
    assert len(rec) == 750
    assert rec["a.F_L"][-1] == pytest.approx(8.02e6 * A_P, rel=1e-6)
    assert rec["b.F_L"][-1] == pytest.approx(1e6 * A_P, rel=1e-6)
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(bad, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "SystemStructure.ssd":
                data = data.replace(b'<ssc:Real unit="N"/>', b'<ssc:Real unit="kN"/>')
            zout.writestr(info, data)
    with pytest.raises(
        SspImportError,
        match=r"Component 'a' Connector 'F_L': unit 'kN', but "
        r"Hyd Load.fmu declares 'F_L' in 'N'",
    ):
        load_ssp(bad)


# --- Integer and Boolean connections (tests/fixtures/counter: a C FMU with such ports) ----


@pytest.fixture(scope="module")
def counter(tmp_path_factory):
    import shutil as sh

    folder = REPO / "tests" / "fixtures" / "counter"
    d = tmp_path_factory.mktemp("counter")
    lib = d / "Counter.so"
    subprocess.run(
        [
            sh.which("gcc"),
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-shared",
            "-fPIC",
            "-fvisibility=hidden",
            f"-I{BUILD.fmi_headers()}",
            str(folder / "counter.c"),
            "-o",
            str(lib),
        ],
        check=True,
    )
    fmu = d / "Counter.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.write(folder / "modelDescription.xml", "modelDescription.xml")
        zf.write(lib, "binaries/linux64/Counter.so")
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu)) == []
    return fmu


def _counters_ssp(counter, path, connections, algorithm="jacobi"):
    ssd = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0" name="counters">
  <ssd:System name="pair">
    <ssd:Elements>
      <ssd:Component name="a" source="resources/Counter.fmu"/>
      <ssd:Component name="b" source="resources/Counter.fmu"/>
    </ssd:Elements>
    <ssd:Connections>{connections}</ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment stopTime="0.012"/>
</ssd:SystemStructureDescription>
"""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(counter, "resources/Counter.fmu")
    return load_ssp(path, algorithm=algorithm)


_PAIR = """
  <ssd:Connection startElement="a" startConnector="count" endElement="b" endConnector="inc">
    <ssc:IntegerMappingTransformation><ssc:MapEntry source="2" target="100"/>
    </ssc:IntegerMappingTransformation></ssd:Connection>
  <ssd:Connection startElement="a" startConnector="odd" endElement="b" endConnector="enable">
    <ssc:BooleanMappingTransformation><ssc:MapEntry source="true" target="false"/>
      <ssc:MapEntry source="false" target="true"/></ssc:BooleanMappingTransformation>
  </ssd:Connection>"""


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_integer_and_boolean_connections_with_mappings(counter, tmp_path, algorithm):
    """a counts 0, 1, 2, ...; b adds a's count (2 mapped to 100) at the steps where a's
    count is even (odd mapped to not odd): values exchanged at the start of each step from
    the outputs after the previous one, in both algorithms; Integer, Boolean and Real
    outputs recorded."""
    ssp = _counters_ssp(counter, tmp_path / "c.ssp", _PAIR, algorithm)
    assert {"a.count", "a.odd", "a.x", "b.count"} <= set(ssp.record)
    with Master(ssp.system, record=ssp.record) as m:
        rec = m.run(ssp.duration)
    n = len(rec)
    assert n == 12
    k = np.arange(n)
    np.testing.assert_array_equal(rec["a.count"], k)
    np.testing.assert_array_equal(rec["a.odd"], k % 2)
    np.testing.assert_array_equal(rec["a.x"], k)
    expected = np.concatenate(
        [[0], np.cumsum([(100 if j == 2 else j) if j % 2 == 0 else 0 for j in range(n - 1)])]
    )
    np.testing.assert_array_equal(rec["b.count"], expected)


@pytest.mark.parametrize(
    "connection, message",
    [
        (
            '<ssd:Connection startElement="a" startConnector="count" endElement="b" '
            'endConnector="enable"/>',
            r"types Integer and Boolean differ",
        ),
        (
            '<ssd:Connection startElement="a" startConnector="x" endElement="b" '
            'endConnector="inc"/>',
            r"types Real and Integer differ",
        ),
    ],
)
def test_wrong_discrete_connections_are_refused(counter, tmp_path, connection, message):
    ssp = _counters_ssp(counter, tmp_path / "c.ssp", connection)
    with pytest.raises(CosimError, match=message):
        Master(ssp.system, record=ssp.record)


def test_linear_transformation_on_an_integer_connection_is_refused(counter, tmp_path):
    con = (
        '<ssd:Connection startElement="a" startConnector="count" endElement="b" '
        'endConnector="inc"><ssc:LinearTransformation factor="2"/></ssd:Connection>'
    )
    with pytest.raises(
        SspImportError,
        match=r"Connection a.count -> b.inc: "
        r"<LinearTransformation> on an Integer connection",
    ):
        _counters_ssp(counter, tmp_path / "c.ssp", con)
    from cosim.system import Connection

    sysd = SystemDescription(
        [Component("a", counter), Component("b", counter)],
        [Connection("a", "count", "b", "inc", factor=2.0)],
    )
    with pytest.raises(
        CosimError,
        match=r"a linear transformation applies to Real "
        r"connections, this one is Integer",
    ):
        Master(sysd)


# --- hostile FMUs (tests/fixtures/hostile: a C FMU that misbehaves in fmi2DoStep) ---------

HOSTILE = REPO / "tests" / "fixtures" / "hostile"
MODES = {"fine": 0, "segfault": 1, "exit": 2, "hang": 3, "fatal": 4, "nan": 5, "abort": 6}


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    import shutil as sh

    d = tmp_path_factory.mktemp("hostile")
    lib = d / "Hostile.so"
    subprocess.run(
        [
            sh.which("gcc"),
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-shared",
            "-fPIC",
            "-fvisibility=hidden",
            f"-I{BUILD.fmi_headers()}",
            str(HOSTILE / "hostile.c"),
            "-o",
            str(lib),
        ],
        check=True,
    )
    fmu = d / "Hostile.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.write(HOSTILE / "modelDescription.xml", "modelDescription.xml")
        zf.write(lib, "binaries/linux64/Hostile.so")
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu)) == []
    return fmu


def _hostile_ssp(hostile, path: Path, mode: str, stop="0.1") -> Path:
    ssd = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="h">
  <ssd:System name="rig"><ssd:Elements>
    <ssd:Component name="bad" source="resources/Hostile.fmu">
      <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
        <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
          <ssv:Parameter name="mode"><ssv:Integer value="{MODES[mode]}"/></ssv:Parameter>
        </ssv:Parameters></ssv:ParameterSet>
      </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
    </ssd:Component></ssd:Elements></ssd:System>
  <ssd:DefaultExperiment stopTime="{stop}"/>
</ssd:SystemStructureDescription>"""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(hostile, "resources/Hostile.fmu")
    return path


def _cli(*args, cwd, env=None, timeout=120):
    import os

    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def _rows_kept(out: Path, stem="h") -> int:
    return len(Recording.load(out / f"{stem}.npz"))


@pytest.mark.parametrize(
    "mode,how",
    [
        ("segfault", "killed by a segmentation fault"),
        ("abort", "killed by abort()"),
        ("exit", "ended with exit status 0 inside the FMU"),
    ],
)
def test_crashing_fmu_in_run_is_named_and_its_rows_kept(hostile, tmp_path, mode, how):
    """The child dies inside fmi2DoStep at t = 0.05 s: the message names the component, the
    call and the time; the 51 rows before (t = 0 ... 0.05) are in --out; exit 2."""
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", mode)
    r = _cli("run", ssp, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert (
        "h.ssp: component 'bad' (Hostile.fmu) in fmi2DoStep at t=0.050000 s: the "
        f"process {'was ' if mode != 'exit' else ''}{how}" in r.stderr
    ), r.stderr
    assert "Traceback" not in r.stderr and "51 recorded rows were saved" in r.stderr
    assert _rows_kept(tmp_path / "o") == 51
    assert not list((tmp_path / "o").glob("*.partial*"))


def test_exit_inside_an_fmu_never_passes_check(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "exit")
    r = _cli("check", ssp, cwd=tmp_path)
    assert r.returncode == 2 and "PASS" not in r.stdout
    assert re.search(
        r"ERROR .*h.ssp: the run did not finish: .*fmi2DoStep at t=0.050000 s: "
        r"the process ended with exit status 0",
        r.stdout,
    ), r.stdout
    assert "not saved (no --out)" in r.stdout


def test_hanging_fmu_is_stopped_at_the_timeout(hostile, tmp_path):
    import time as _t

    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "hang")
    t0 = _t.perf_counter()
    r = _cli("check", ssp, "--timeout", "2", "--out", tmp_path / "o", cwd=tmp_path)
    assert _t.perf_counter() - t0 < 30
    assert r.returncode == 2
    assert re.search(
        r"no end within --timeout 2 s \(wall clock\): component 'bad' "
        r"\(Hostile.fmu\) was in fmi2DoStep at t=0.050000 s",
        r.stdout,
    ), r.stdout
    assert _rows_kept(tmp_path / "o") == 51


def test_ctrl_c_stops_a_spinning_native_fmu_at_once(hostile, tmp_path):
    import signal
    import time as _t

    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "hang")
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "run",
            str(ssp),
            "--out",
            str(tmp_path / "o"),
            "-q",
            "--no-plots",
        ],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = _t.monotonic() + 60
    while not (tmp_path / "o" / "h.partial.f64").exists() and _t.monotonic() < deadline:
        _t.sleep(0.1)
    _t.sleep(1.5)  # the FMU is spinning by now (it starts at t = 0.05 s of simulation)
    t0 = _t.monotonic()
    p.send_signal(signal.SIGINT)
    _out, err = p.communicate(timeout=30)
    assert _t.monotonic() - t0 < 2.0
    assert p.returncode == 130, err
    assert "component 'bad' (Hostile.fmu) was in fmi2DoStep at t=0.050000 s" in err
    assert _rows_kept(tmp_path / "o") == 51


def test_fatal_in_dostep_keeps_the_rows_of_an_ssp_run(hostile, tmp_path):
    """run SYSTEM.ssp passes its output to the run: the rows of an aborted run are saved
    (before, the message said so and nothing was written)."""
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fatal")
    r = _cli("run", ssp, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 2
    assert "h.ssp: component 'bad': fmi2DoStep(t=0.050000, h=0.001) returned Fatal" in r.stderr
    assert "the model's state is corrupt" in r.stderr
    rec = Recording.load(tmp_path / "o" / "h.npz")
    assert len(rec) == 51 and "returned Fatal" in rec.meta["aborted"]


def test_nan_outputs_warn_in_run_and_fail_check(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "nan")
    r = _cli("run", ssp, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 0
    assert "warning: " in r.stderr and "non-finite values (NaN or inf) in bad.y, bad.F" in r.stderr
    r = _cli("check", ssp, cwd=tmp_path)
    assert r.returncode == 1 and "FAIL" in r.stdout and "bad.y, bad.F" in r.stdout


def test_crashing_user_fmu_in_a_scenario_is_isolated(hostile, fmu_dir, tmp_path):
    """A scenario's own FMU ([components.load]) steps in the child process too."""
    import shutil as sh

    fmu = tmp_path / "Hostile.fmu"
    sh.copy(hostile, fmu)
    scn = tmp_path / "s.toml"
    scn.write_text(
        'name = "s"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n'
        f'[components.load]\nfmu = "{fmu}"\nparameters = {{ mode = 1 }}\n'
        'inputs = {}\noutputs = { F = "plant.F_L" }\n'
    )
    r = _cli(
        "run", scn, "--fmu-dir", fmu_dir, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path
    )
    assert r.returncode == 2, r.stderr
    assert (
        "component 'load' (Hostile.fmu) in fmi2DoStep at t=0.050000 s: the process was "
        "killed by a segmentation fault" in r.stderr
    )
    assert len(Recording.load(tmp_path / "o" / "s_pid.npz")) == 51


def _fmu_of(path: Path, md: str, binary: str) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", md)
        zf.writestr(binary, b"\x7fELF not really")
    return path


_FMI3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="F3" instantiationToken="{1}">
  <CoSimulation modelIdentifier="F3"/>
  <ModelVariables>
    <Float64 name="y" valueReference="1" causality="output" variability="continuous"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="1"/></ModelStructure>
</fmiModelDescription>"""
_ME = (
    (HOSTILE / "modelDescription.xml")
    .read_text()
    .replace(
        '<CoSimulation modelIdentifier="Hostile" canHandleVariableCommunicationStepSize="true"/>',
        '<ModelExchange modelIdentifier="Hostile"/>',
    )
)


@pytest.mark.parametrize(
    "md,binary,why",
    [
        (
            _FMI3,
            "binaries/x86_64-linux/F3.so",
            "is an FMI 3.0 FMU: only FMI 2.0 Co-Simulation FMUs are supported",
        ),
        (
            _ME,
            "binaries/linux64/Hostile.so",
            "is not a co-simulation FMU (model exchange only): only FMI 2.0 Co-Simulation",
        ),
    ],
)
def test_fmi3_and_model_exchange_fmus_get_their_reason(fmu_dir, tmp_path, md, binary, why):
    fmu = _fmu_of(tmp_path / "Other.fmu", md, binary)
    ssp = tmp_path / "o.ssp"
    with zipfile.ZipFile(ssp, "w") as zf:
        zf.writestr("SystemStructure.ssd", _hostile_ssd_plain("resources/Other.fmu"))
        zf.write(fmu, "resources/Other.fmu")
    with pytest.raises(SspImportError, match=re.escape(why)):
        load_ssp(ssp)
    scn = tmp_path / "s.toml"
    scn.write_text(
        'name = "s"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n'
        f'[components.load]\nfmu = "{fmu}"\n'
    )
    r = _cli("run", scn, "--fmu-dir", fmu_dir, "--out", tmp_path / "o", "-q", cwd=tmp_path)
    assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "no binary for this platform" not in r.stderr and "Float64" not in r.stderr


def _hostile_ssd_plain(source: str) -> str:
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  version="1.0" name="o"><ssd:System name="s"><ssd:Elements>
  <ssd:Component name="c" source="{source}"/></ssd:Elements></ssd:System>
  <ssd:DefaultExperiment stopTime="0.01"/></ssd:SystemStructureDescription>"""


def test_check_runs_every_scenario_and_writes_junit(hostile, tmp_path):
    """A broken file, a crashing archive and a good one: all three reported, the worst
    verdict is the exit status, the JUnit report parses (junitparser) with the counts,
    and under GITHUB_ACTIONS every failure is an ::error annotation naming its file."""
    from junitparser import Error, Failure, JUnitXml

    bad = tmp_path / "bad.toml"
    bad.write_text("duration = 'x'\n")
    crash = _hostile_ssp(hostile, tmp_path / "crash.ssp", "segfault")
    nan = _hostile_ssp(hostile, tmp_path / "nan.ssp", "nan")
    good = _hostile_ssp(hostile, tmp_path / "good.ssp", "fine")
    report = tmp_path / "reports" / "check.xml"
    r = _cli(
        "check",
        bad,
        crash,
        nan,
        good,
        "--junit-xml",
        report,
        cwd=tmp_path,
        env={"GITHUB_ACTIONS": "true"},
    )
    assert r.returncode == 2
    lines = r.stdout.splitlines()
    assert any(ln.startswith(f"ERROR {bad}") and "cannot be loaded" in ln for ln in lines)
    assert any(ln.startswith(f"ERROR {crash}") and "segmentation fault" in ln for ln in lines)
    assert any(ln.startswith(f"FAIL {nan}") for ln in lines)
    assert any(ln.startswith(f"PASS {good}") for ln in lines)
    notes = [ln for ln in lines if ln.startswith("::error ")]
    assert len(notes) == 3 and all(f"file={p}" in "".join(notes) for p in (bad, crash, nan))
    xml = JUnitXml.fromfile(str(report))
    suites = {s.name: s for s in xml}
    assert set(suites) == {str(p) for p in (bad, crash, nan, good)}
    assert (xml.tests, xml.failures, xml.errors) == (6, 1, 2)
    results = {(s.name, c.name): c.result for s in xml for c in s}
    assert isinstance(results[(str(crash), "run")][0], Error)
    fail = results[(str(nan), "finite_signals")][0]
    assert isinstance(fail, Failure) and "bad.y" in fail.message
    assert results[(str(good), "finite_signals")] == []
    import xml.etree.ElementTree as ET

    props = {
        p.get("name"): p.get("value")
        for p in ET.parse(report).iter("property")
        if p.get("name") in ("measured", "limit")
    }
    assert set(props) == {"measured", "limit"}


def test_check_junit_has_measured_value_and_limit_per_criterion(fmu_dir, tmp_path):
    """Our own scenario: a testcase per controller and criterion, measured and limit."""
    from junitparser import JUnitXml

    scn = tmp_path / "c.toml"
    scn.write_text(
        'name = "c"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n[criteria]\n'
        "max_abs_e1 = 1.0\npeak_i_q = 1e-9\n"
    )
    report = tmp_path / "j.xml"
    r = _cli("check", scn, "--fmu-dir", fmu_dir, "--junit-xml", report, cwd=tmp_path)
    assert r.returncode == 1 and "peak_i_q" in r.stdout
    xml = JUnitXml.fromfile(str(report))
    cases = {c.name: c for s in xml for c in s}
    assert set(cases) == {"run", "max_abs_e1", "peak_i_q"}
    assert all(c.classname == "c.pid" and c.time > 0 for c in cases.values())
    assert cases["max_abs_e1"].is_passed and not cases["peak_i_q"].is_passed
    import xml.etree.ElementTree as ET

    tc = next(t for t in ET.parse(report).iter("testcase") if t.get("name") == "peak_i_q")
    props = {p.get("name"): float(p.get("value")) for p in tc.iter("property")}
    assert props["limit"] == 1e-9 and props["measured"] > 1e-9


def _pair_ssp(hostile, path: Path, algorithm: str):
    ssd = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  version="1.0" name="loop"><ssd:System name="s"><ssd:Elements>
  <ssd:Component name="a" source="resources/Hostile.fmu"/>
  <ssd:Component name="b" source="resources/Hostile.fmu"/></ssd:Elements>
  <ssd:Connections>
    <ssd:Connection startElement="a" startConnector="y" endElement="b" endConnector="u"/>
    <ssd:Connection startElement="b" startConnector="y" endElement="a" endConnector="u"/>
  </ssd:Connections></ssd:System>
  <ssd:DefaultExperiment stopTime="1.0"/></ssd:SystemStructureDescription>"""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(hostile, "resources/Hostile.fmu")
    return load_ssp(path, algorithm=algorithm)


def test_algebraic_loop_refused_under_gauss_seidel_naming_the_cycle(hostile, tmp_path):
    """y = u + 1 in both, each direct feedthrough (ModelStructure), connected in a ring."""
    ssp = _pair_ssp(hostile, tmp_path / "loop.ssp", "gauss-seidel")
    with pytest.raises(
        CosimError,
        match=re.escape(
            "algebraic loop of direct-feedthrough connections: a.y -> b.u -> b.y -> a.u -> "
            "a.y; Gauss-Seidel cannot run it"
        ),
    ):
        Master(ssp.system)
    r = _cli(
        "run",
        tmp_path / "loop.ssp",
        "--algorithm",
        "gauss-seidel",
        "-q",
        "--no-plots",
        "--out",
        tmp_path / "o",
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "loop.ssp: algebraic loop" in r.stderr, r.stderr


def test_algebraic_loop_under_jacobi_runs_with_a_warning(hostile, tmp_path, caplog):
    import logging

    ssp = _pair_ssp(hostile, tmp_path / "loop.ssp", "jacobi")
    with caplog.at_level(logging.WARNING, logger="cosim.loops"):
        with Master(ssp.system, record=["a.y"]) as m:
            rec = m.run(1.0)
    assert "a.y -> b.u -> b.y -> a.u -> a.y; Jacobi delays each connection" in caplog.text
    assert rec["a.y"][-1] == pytest.approx(1000.0)  # one step's delay per pass of the ring


def test_ssp_integer_outside_32_bits_is_refused(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fine")
    text = (
        zipfile.ZipFile(ssp)
        .read("SystemStructure.ssd")
        .decode()
        .replace('value="0"', 'value="1099511627783"')
    )
    with zipfile.ZipFile(tmp_path / "w.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", text)
        zf.write(hostile, "resources/Hostile.fmu")
    with pytest.raises(
        SspImportError,
        match=r"parameter 'mode': value = 1099511627783 is "
        r"outside the 32-bit range of an FMI Integer",
    ):
        load_ssp(tmp_path / "w.ssp")


def test_scenario_integer_outside_32_bits_is_refused(hostile, fmu_dir, tmp_path):
    scn = tmp_path / "s.toml"
    scn.write_text(
        'name = "s"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n'
        f'[components.load]\nfmu = "{hostile}"\n'
        "parameters = { mode = 1099511627783 }\n"
        'inputs = {}\noutputs = { F = "plant.F_L" }\n'
    )
    r = _cli("run", scn, "--fmu-dir", fmu_dir, "--out", tmp_path / "o", "-q", cwd=tmp_path)
    assert r.returncode == 2
    assert (
        "component 'load': parameter mode = 1099511627783 is outside the 32-bit range" in r.stderr
        and "Traceback" not in r.stderr
    )


def test_ssd_unit_exponent_that_is_not_an_integer(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fine")
    text = (
        zipfile.ZipFile(ssp)
        .read("SystemStructure.ssd")
        .decode()
        .replace(
            "<ssd:System ",
            '<ssd:Units xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructure'
            'Common"><ssc:Unit name="bar"><ssc:BaseUnit m="abc"/></ssc:Unit></ssd:Units>'
            "<ssd:System ",
        )
    )
    with zipfile.ZipFile(tmp_path / "u.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", text)
        zf.write(hostile, "resources/Hostile.fmu")
    with pytest.raises(
        SspImportError,
        match=r"u.ssp: unit 'bar' BaseUnit m='abc': expected an "
        "integer exponent",
    ):
        load_ssp(tmp_path / "u.ssp")


def test_component_names_are_ascii_letters_digits_underscore(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fine")
    text = (
        zipfile.ZipFile(ssp)
        .read("SystemStructure.ssd")
        .decode()
        .replace('name="bad"', 'name="bäd٣"')
    )
    with zipfile.ZipFile(tmp_path / "n.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", text)
        zf.write(hostile, "resources/Hostile.fmu")
    with pytest.raises(SspImportError, match=r"component names of letters, digits and '_'"):
        load_ssp(tmp_path / "n.ssp")


def test_xml_entry_over_the_limit_gives_its_real_size(tmp_path):
    from cosim.archive import ArchiveError, open_archive

    z = tmp_path / "big.ssp"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("SystemStructure.ssd", "<a/>")
        zf.writestr("big.ssv", b"<a>" + b" " * (60 * 1024**2) + b"</a>")
    with pytest.raises(
        ArchiveError,
        match=r"big.ssv: 60.0 MiB of XML is over the limit of "
        r"16.0 MiB",
    ):
        open_archive(z)
