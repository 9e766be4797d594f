"""SSP export (cosim.ssp): schema validity (fmpy), archive contents, parameter round trip,
error handling, and the archive run by third-party masters (ecos CLI, libcosim) against
our master.  Tolerances and their reasons: docs/ssp.md."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim import fsio, ssp
from cosim.master import Master
from cosim.scenario import StepLoad, TableLoad, load_scenario
from cosim.ssp import (
    PARAMETER_SET,
    SspExportError,
    export_ssp,
    load_profile_text,
    read_parameter_sets,
    ssp_system,
)
from plant_model.load import LoadProfile

REPO = Path(__file__).resolve().parents[1]

H = 1e-3
DURATION = 4.0
NS = {
    "ssd": ssp.SSD_NS,
    "ssc": ssp.SSC_NS,
    "ssv": ssp.SSV_NS,
    "osp": ssp.OSP_NS,
    "emla": ssp.EMLA_NS,
}
MODELS = {"drs-blf": "DrsBlfController", "pid": "PidController"}

# ecos 0.7.2 prints values with std::to_string: 6 decimals, so |error| <= 5e-7
PRINT_TOL = 5.1e-7


def _skip_or_fail(reason: str) -> None:
    """Skip on a developer machine without the host; in CI (.ci/run installs it) fail."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture(scope="module")
def scenario():
    """scenarios/short.toml cut to 4 s with a 5 cm move from 1 s to 3 s, the 25 kN load
    step at 2 s, and parameters of every FMU type set away from their defaults (Real,
    Integer, Boolean, String)."""
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    cparams = {c: dict(v) for c, v in scn.controller_parameters.items()}
    cparams["drs-blf"].update({"rho_1": 0.012})
    cparams["pid"].update({"Kp_x": 22000.0})
    return dataclasses.replace(
        scn,
        duration=DURATION,
        load=StepLoad(2.0, 25000.0),
        waypoints="0:0.05; 1:0.05; 3:0.1; 4:0.1",
        plant={**scn.plant, "seed": 3, "x_bits": 16, "quantize_x": True, "x_noise": 2e-6},
        controller_parameters=cparams,
    )


@pytest.fixture(scope="module")
def archive(fmu_dir, scenario, tmp_path_factory):
    return export_ssp(
        scenario, "drs-blf", fmu_dir, tmp_path_factory.mktemp("ssp") / "closed_loop.ssp"
    )


def _ssd(path) -> ET.Element:
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("SystemStructure.ssd"))


# --- validity and contents ------------------------------------------------------------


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

    from cosim.ssp_defaults import read_start_values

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
    from cosim.fmi import FmuCallError
    from cosim.ssp_defaults import START_VALUES_MEMBER
    from cosim.system import Component, SystemDescription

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


# --- errors -----------------------------------------------------------------------------


def test_export_to_unwritable_folder_is_a_clear_error(fmu_dir, scenario, tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SspExportError, match=r"is not a folder"):
        export_ssp(scenario, "pid", fmu_dir, blocker / "out.ssp")
    with pytest.raises(SspExportError, match=r"it is a directory"):
        export_ssp(scenario, "pid", fmu_dir, tmp_path)
    ro = tmp_path / "readonly"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.geteuid() == 0:  # root writes anywhere: make the temp file creation fail

            def denied(*a, **k):
                raise PermissionError(13, "Permission denied")

            monkeypatch.setattr(fsio.tempfile, "mkstemp", denied)
        with pytest.raises(
            SspExportError, match=r"folder .*readonly is not writable: Permission denied"
        ):
            export_ssp(scenario, "pid", fmu_dir, ro / "out.ssp")
    finally:
        ro.chmod(0o755)
    assert not (ro / "out.ssp").exists()


def test_failed_write_keeps_the_old_archive(fmu_dir, scenario, tmp_path, monkeypatch):
    out = tmp_path / "keep.ssp"
    export_ssp(scenario, "pid", fmu_dir, out)
    before = out.read_bytes()
    real = zipfile.ZipFile.writestr

    def full_disk(self, zinfo, data, *a, **k):
        if str(getattr(zinfo, "filename", zinfo)).endswith("EmlaPlant.fmu"):
            raise OSError(28, "No space left on device")
        return real(self, zinfo, data, *a, **k)

    monkeypatch.setattr(zipfile.ZipFile, "writestr", full_disk)
    with pytest.raises(SspExportError, match="No space left on device"):
        export_ssp(dataclasses.replace(scenario, duration=8.0), "pid", fmu_dir, out)
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.ssp"]


def test_unknown_parameter_and_missing_fmu(fmu_dir, scenario, tmp_path):
    bad = dataclasses.replace(scenario, plant={"x0": 0.045, "no_such_parameter": 1.0})
    with pytest.raises(SspExportError, match=r"'plant'.*no parameter 'no_such_parameter'"):
        export_ssp(bad, "pid", fmu_dir, tmp_path / "x.ssp")
    with pytest.raises(SspExportError, match=r"p=1\.5: expected an integer"):
        export_ssp(
            dataclasses.replace(scenario, plant={"p": 1.5}), "pid", fmu_dir, tmp_path / "x.ssp"
        )
    with pytest.raises(SspExportError, match=r"EmlaPlant\.fmu not found .*build_fmu\.py"):
        export_ssp(scenario, "pid", tmp_path / "empty", tmp_path / "x.ssp")
    assert not (tmp_path / "x.ssp").exists()


def test_cli_export_ssp(fmu_dir, tmp_path, capsys):
    from cosim.cli import main

    out = tmp_path / "cli.ssp"
    assert (
        main(
            [
                "export-ssp",
                str(REPO / "scenarios" / "short.toml"),
                "--controller",
                "pid",
                "--fmu-dir",
                str(fmu_dir),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    assert f"wrote {out}" in capsys.readouterr().out
    assert read_parameter_sets(out)["plant"] == {"x0": 0.045, "seed": 1}


# --- third-party masters ---------------------------------------------------------------


def _ecos(native_tool):
    run_ssp_ecos = native_tool("run_ssp_ecos")
    try:
        run_ssp_ecos.run_native.install()
    except (run_ssp_ecos.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        _skip_or_fail(
            f"native FMI host (ecos from PyPI ecospy + Debian libtbb12) unavailable: {exc}"
        )
    return run_ssp_ecos


PLANT = ["plant.x", "plant.x_true", "plant.v_true", "plant.i_q"]
ECOS_VARS = [*PLANT, "plant.u_q", "plant.F_L", "controller.u_q", "trajectory.x_ref", "load.F_L"]


def _ours(scn, controller, fmu_dir, record=()):
    """Our default run of the scenario (``emla-cosim run``: Jacobi, load injected)."""
    with Master(scn.system(fmu_dir, controller), record=list(record)) as m:
        return m.run(scn.duration)


def _compare_ecos(e, ours, n):
    """ecos's CSV (rows t_0..t_N, values after its transfer) against our run's rows
    t_0..t_N-1, to ecos's 6 decimals: the plant, the voltage the plant received (our
    recorded controller.u_q), the reference; ecos's controller.u_q is re-read after the
    transfer, i.e. the command computed at t_k that our row k+1 shows as held."""
    for v in (*PLANT, "trajectory.x_ref"):
        np.testing.assert_allclose(e[v][:n], ours[v], rtol=0, atol=PRINT_TOL, err_msg=v)
    np.testing.assert_allclose(
        e["plant.u_q"][:n], ours["controller.u_q"], rtol=0, atol=PRINT_TOL, err_msg="plant.u_q"
    )
    np.testing.assert_allclose(
        e["controller.u_q"][: n - 1],
        ours["controller.u_q"][1:],
        rtol=0,
        atol=PRINT_TOL,
        err_msg="controller.u_q",
    )
    np.testing.assert_allclose(e["plant.F_L"][:n], ours["plant.F_L"], rtol=0, atol=PRINT_TOL)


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


def _chatter(u_q, i_q) -> dict:
    from cosim import metrics as M

    return {
        "rms_step_change_u_q": M.rms_step_change(u_q),
        "share_u_q_at_limit": M.share_at_limit(u_q, -300.0, 300.0),
        "peak_i_q": float(np.max(np.abs(i_q))),
    }


def _short():
    return load_scenario(REPO / "scenarios" / "short.toml")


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


_LIBCOSIM = textwrap.dedent("""
    import json, sys
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    ssp, n, names = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
    ex = CosimExecution.from_ssp_file(ssp, step_size=int(sys.argv[4]))  # step in ns
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    refs = []
    for name in names:
        comp, var = name.split(".")
        (vr,) = [v.reference for v in ex.slave_variables(idx[comp]) if v.name.decode() == var]
        refs.append((idx[comp], vr))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    rows = []
    for k in range(n):
        assert ex.step(), f"libcosim step {k} failed"
        rows.append([obs.last_real_values(i, [vr])[0] for i, vr in refs])
    json.dump(rows, sys.stdout)
""")


def _libcosim(path, n, names, step_ns=1_000_000):
    script = REPO / "tools" / "native_host" / "run_libcosim.py"
    inst = subprocess.run(
        [sys.executable, "-c", f"import runpy; runpy.run_path({str(script)!r})['install']()"],
        capture_output=True,
        text=True,
    )
    if inst.returncode != 0:
        _skip_or_fail(f"libcosimpy (PyPI) cannot be installed: {inst.stderr.strip()[-500:]}")
    r = subprocess.run(
        [sys.executable, "-c", _LIBCOSIM, str(path), str(n), json.dumps(names), str(step_ns)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return np.array(json.loads(r.stdout))  # rows t_1 .. t_N (libcosim initialises in step 1)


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


def _fmpy_ssp(path, duration):
    from fmpy.ssp.simulation import simulate_ssp

    return simulate_ssp(str(path), stop_time=duration, step_size=H)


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
    from cosim.ssp_defaults import host_notes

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
