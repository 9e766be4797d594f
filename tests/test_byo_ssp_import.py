"""SSP archives through our master (cosim.ssp.reader): exported archives run back bit for
bit, the command line on an archive, unsupported SSP elements refused by name, linear
transformations, parameter units, archives of foreign FMUs, system-level bindings."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers_byo import (
    A_P,
    REPO,
)

from cosim.base.errors import SimulationAborted
from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.results.recording import Recording
from cosim.ssp.elements import SspImportError
from cosim.ssp.export import export_ssp
from cosim.ssp.reader import load_ssp
from cosim.system.schedules import StepLoad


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
    from cosim.experiment.byo import run_ssp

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
    from cosim.experiment.byo import run_ssp

    with pytest.raises(SimulationAborted, match=r"piston at the end of its stroke"):
        run_ssp(ssp, None, progress=False)
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "check", str(path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "ERROR" in r.stdout and "end of its stroke" in r.stdout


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
