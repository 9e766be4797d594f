"""SSP export (cosim.ssp.export): schema validity (fmpy), archive contents, connectors,
units and experiment, the parameter sets' round trip and the FMUs' start values, the
packaged scenarios, deterministic output."""

from __future__ import annotations

import dataclasses
import io
import xml.etree.ElementTree as ET
import zipfile

import pytest
from helpers_ssp import (
    DURATION,
    MODELS,
    NS,
    REPO,
    H,
    _ssd,
)

from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.ssp import export as ssp
from cosim.ssp.export import export_ssp, load_profile_text, ssp_system
from cosim.ssp.parameter_sets import PARAMETER_SET, read_parameter_sets
from cosim.system.schedules import StepLoad, TableLoad
from plant_model.load import LoadProfile


def test_fmpy_read_ssd_validates(archive):
    from fmpy.ssp.ssd import read_ssd, read_ssv

    ssd = read_ssd(str(archive), validate=True)  # raises on any schema violation
    assert ssd.version == "1.0"
    comps = ssd.system.elements
    assert [c.name for c in comps] == ["trajectory", "controller", "load", "plant"]
    assert [c.source for c in comps] == [
        "resources/QuinticTrajectory.fmu",
        "resources/DrsBlfController.fmu",
        "resources/LoadProfile.fmu",
        "resources/EmlaPlant.fmu",
    ]
    assert len(ssd.system.connections) == 9
    for c in comps:
        (binding,) = c.parameterBindings
        assert binding.source == f"parameters/{c.name}.ssv"
        (pset,) = binding.parameterValues  # fmpy read (and schema-validated) the .ssv
        assert pset.name == PARAMETER_SET
        read_ssv(str(archive), resource=binding.source, validate=True)


def test_archive_contents(archive, fmu_dir):
    with zipfile.ZipFile(archive) as zf:
        names = set(zf.namelist())
        assert names == {
            "SystemStructure.ssd",
            *(f"parameters/{c}.ssv" for c in ("trajectory", "controller", "load", "plant")),
            *(
                f"resources/{m}.fmu"
                for m in ("QuinticTrajectory", "DrsBlfController", "LoadProfile", "EmlaPlant")
            ),
        }
        for m in ("QuinticTrajectory", "DrsBlfController", "LoadProfile", "EmlaPlant"):
            # the build's FMU, but with the scenario's values as its start values: the
            # same entries in the same order, the model description rewritten, one added
            with (
                zipfile.ZipFile(io.BytesIO(zf.read(f"resources/{m}.fmu"))) as copy,
                zipfile.ZipFile(fmu_dir / f"{m}.fmu") as orig,
            ):
                names = [i.filename for i in orig.infolist()]
                k = names.index("modelDescription.xml") + 1
                assert copy.namelist() == [*names[:k], "resources/start_values.json", *names[k:]]
                for name in names:
                    if name != "modelDescription.xml":
                        assert copy.read(name) == orig.read(name), name
        assert zf.testzip() is None


def test_ssd_connectors_connections_units_and_experiment(archive, fmu_dir, scenario):
    from fmpy import read_model_description

    root = _ssd(archive)
    system = ssp_system(scenario, "drs-blf", fmu_dir)
    units = {u.get("name") for u in root.iterfind("ssd:Units/ssc:Unit", NS)}
    for comp, c in zip(
        root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS), system.components, strict=True
    ):
        md = read_model_description(str(c.fmu))
        expected = [
            (v.name, v.causality, v.type, getattr(v, "unit", None))
            for v in md.modelVariables
            if v.causality in ("input", "output", "parameter")
        ]
        got = []
        for con in comp.iterfind("ssd:Connectors/ssd:Connector", NS):
            (typ,) = list(con)
            got.append(
                (con.get("name"), con.get("kind"), typ.tag.rpartition("}")[2], typ.get("unit"))
            )
        assert got == expected
        for _, _, _, unit in got:
            assert unit is None or unit in units
    plant = root.find("ssd:System/ssd:Elements/ssd:Component[@name='plant']", NS)
    x = plant.find("ssd:Connectors/ssd:Connector[@name='x']", NS)
    assert (x.get("kind"), x.find("ssc:Real", NS).get("unit")) == ("output", "m")
    metre = root.find("ssd:Units/ssc:Unit[@name='m']/ssc:BaseUnit", NS)
    assert metre.attrib == {"m": "1"}
    cons = [
        (c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
        for c in root.iterfind("ssd:System/ssd:Connections/ssd:Connection", NS)
    ]
    assert cons == [(c.src, c.src_var, c.dst, c.dst_var) for c in system.connections]
    assert ("load", "F_L", "plant", "F_L") in cons
    de = root.find("ssd:DefaultExperiment", NS)
    assert float(de.get("startTime")) == 0.0 and float(de.get("stopTime")) == DURATION
    fs = de.find(
        "ssd:Annotations/ssc:Annotation[@type='com.opensimulationplatform']/"
        "osp:Algorithm/osp:FixedStepAlgorithm",
        NS,
    )
    assert float(fs.get("baseStepSize")) == H
    master = de.find("ssd:Annotations/ssc:Annotation/emla:Master", NS)
    assert master.get("algorithm") == "jacobi"
    assert [c.get("name") for c in master] == ["trajectory", "controller", "load", "plant"]


def test_ssv_values_round_trip(archive, scenario, fmu_dir):
    got = read_parameter_sets(archive)
    assert got == {
        "trajectory": {"waypoints": scenario.waypoint_text()},
        "controller": scenario.controller_parameters["drs-blf"],
        "load": {"profile": LoadProfile(scenario.load.points()).text()},
        "plant": scenario.plant,
    }
    assert got["plant"]["quantize_x"] is True and type(got["plant"]["seed"]) is int
    # exactly what our master sets
    system = ssp_system(scenario, "drs-blf", fmu_dir)
    assert got == {c.name: c.parameters for c in system.components}
    # the .ssv units name the FMU's units
    with zipfile.ZipFile(archive) as zf:
        ps = ET.fromstring(zf.read("parameters/plant.ssv"))
    x0 = ps.find("ssv:Parameters/ssv:Parameter[@name='x0']/ssv:Real", NS)
    assert x0.get("unit") == "m"
    assert ps.find("ssv:Units/ssc:Unit[@name='m']", NS) is not None


def test_fmus_in_the_archive_start_with_the_scenario_values(archive, scenario, fmu_dir, tmp_path):
    """Every value of the parameter sets is also the start value of the archive's FMU, in
    its model description and in resources/start_values.json, and an instance of that FMU
    that is given no parameter has it (fmpy, every FMI type)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from cosim.ssp.defaults import read_start_values

    sets = read_parameter_sets(archive)
    root = _ssd(archive)
    with zipfile.ZipFile(archive) as zf:
        for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
            name = comp.get("name")
            data = zf.read(comp.get("source"))
            assert read_start_values(data) == sets[name]
            fmu = tmp_path / f"{name}.fmu"
            fmu.write_bytes(data)
            md = read_model_description(str(fmu), validate=True)
            typed = {v.name: v for v in md.modelVariables}
            for pname, value in sets[name].items():
                start = typed[pname].start
                assert ssp.parse_value(typed[pname].type, start) == value, (name, pname)
            inst = FMU2Slave(
                guid=md.guid,
                unzipDirectory=extract(str(fmu)),
                modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName=name,
            )
            inst.instantiate()
            try:
                inst.setupExperiment(startTime=0.0)
                inst.enterInitializationMode()
                inst.exitInitializationMode()
                for pname, value in sets[name].items():
                    vr = [typed[pname].valueReference]
                    got = {
                        "Real": inst.getReal,
                        "Integer": inst.getInteger,
                        "Boolean": inst.getBoolean,
                        "String": inst.getString,
                    }[typed[pname].type](vr)[0]
                    if isinstance(got, bytes):
                        got = got.decode()
                    assert got == value, (name, pname, got, value)
            finally:
                inst.terminate()
                inst.freeInstance()
    assert sets["plant"]["quantize_x"] is True and sets["plant"]["seed"] == 3


def test_bad_start_values_file_fails_initialization(fmu_dir, tmp_path):
    """A start_values.json naming no parameter, or with a value of the wrong type, makes
    fmi2ExitInitializationMode fail with a message naming it."""
    from cosim.engine.fmi import FmuCallError
    from cosim.ssp.defaults import START_VALUES_MEMBER
    from cosim.system.description import Component, SystemDescription

    src = fmu_dir / "LoadProfile.fmu"
    for k, (text, needle) in enumerate(
        (
            ('{"nope": 1.0}', "'nope' is not a parameter of LoadProfile"),
            ('{"profile": 3}', "profile=3 is not a String"),
            ("[1, 2]", "expected a JSON object"),
        )
    ):
        bad = tmp_path / f"bad{k}.fmu"
        with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
            for info in zin.infolist():
                zout.writestr(info, zin.read(info))
            zout.writestr(START_VALUES_MEMBER, text)
        sysd = SystemDescription(components=[Component("load", bad)], connections=[], step_size=H)
        with Master(sysd) as m, pytest.raises(FmuCallError, match=needle):
            m.run(0.01)


@pytest.mark.parametrize("name", ["paper", "short"])
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_packaged_scenarios_export_and_validate(name, controller, fmu_dir, tmp_path):
    from fmpy.ssp.ssd import read_ssd

    scn = load_scenario(REPO / "scenarios" / f"{name}.toml")
    path = export_ssp(scn, controller, fmu_dir, tmp_path / f"{name}.ssp")
    ssd = read_ssd(str(path), validate=True)
    assert ssd.system.elements[1].source == f"resources/{MODELS[controller]}.fmu"
    values = read_parameter_sets(path)
    system = scn.system(fmu_dir, controller)  # the scenario's values and the interface's
    assert values["controller"] == system.component("controller").parameters
    assert values["load"]["profile"] == load_profile_text(scn.load)
    de = _ssd(path).find("ssd:DefaultExperiment", NS)
    assert float(de.get("stopTime")) == scn.duration


def test_load_profile_text():
    assert load_profile_text(None) == "0:0"
    step = StepLoad(10.0, 25000.0)
    assert LoadProfile(load_profile_text(step)).points == tuple(step.points())
    prof = LoadProfile(load_profile_text(step))
    for t in (0.0, 9.999, 10.0, 10.001, 20.0):
        assert prof(t) == step(t)
    table = TableLoad([(0, 0), (165, 0), (166, 25000)])
    assert load_profile_text(table) == "0.0:0.0; 165.0:0.0; 166.0:25000.0"
    assert LoadProfile(load_profile_text(StepLoad(0.0, 5.0, before=1.0)))(0.0) == 5.0


def test_export_is_deterministic_and_overwrites(fmu_dir, scenario, tmp_path):
    out = tmp_path / "a.ssp"
    export_ssp(scenario, "pid", fmu_dir, out)
    first = out.read_bytes()
    assert export_ssp(scenario, "pid", fmu_dir, tmp_path / "b.ssp").read_bytes() == first
    longer = dataclasses.replace(scenario, duration=8.0)
    assert export_ssp(longer, "pid", fmu_dir, out) == out  # replaced, not refused
    assert out.read_bytes() != first
    assert float(_ssd(out).find("ssd:DefaultExperiment", NS).get("stopTime")) == 8.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.ssp", "b.ssp"]  # no temp files
    assert out.stat().st_mode & 0o777 == 0o644
