"""The five product FMUs as built: the FMU list, fmpy validation, the model descriptions,
the documented fmpy and ecos commands, the cross-check artifacts, and other FMI hosts
(ecos, libcosim) against the fmpy reference."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
from helpers_fmus import (
    MODELS,
    REPO,
    XC,
    _skip_or_fail,
    case,
    model_dir,
    read_ref,
)

import fmu_build
from cosim.engine.cross_check_loop import closed_loop_record, write_cross_check
from emla_controller_fmu import (
    DrsBlfParameters,
    format_waypoints,
    paper_waypoints,
    parse_waypoints,
)
from plant_model import EmlaParameters
from plant_model.load import PAPER_LOAD

# --- build, modelDescription, validation ------------------------------------------


def test_product_fmu_list():
    names = [s.name for s in fmu_build.FMUS]
    assert names == [
        "emla_plant_fmu",
        "drs_blf_fmu",
        "drs_blf_i_fmu",
        "pid_fmu",
        "quintic_trajectory_fmu",
        "load_profile_fmu",
    ]
    assert len({s.name for s in fmu_build.all_specs()}) == len(fmu_build.all_specs())


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validate_cli_reports_no_problem(fmus, model):
    r = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(fmus / f"{model}.fmu")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "No problems found" in r.stdout


def _md_root(fmu):
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml")), z.namelist()


def test_model_descriptions(fmus):
    for model in MODELS:
        root, names = _md_root(fmus / f"{model}.fmu")
        assert root.get("modelName") == model
        assert f"binaries/linux64/{model}.so" in names
        assert "resources/fmu_src/base.py" in names
        de = root.find("DefaultExperiment").attrib
        assert float(de["stepSize"]) == 0.001
        cs = root.find("CoSimulation").attrib
        assert cs["canHandleVariableCommunicationStepSize"] == "false"
        assert cs["canGetAndSetFMUstate"] == "true" and cs["canSerializeFMUstate"] == "true"
        units = {u.get("name") for u in root.iter("Unit")}
        for sv in root.find("ModelVariables"):
            assert sv.get("description"), (model, sv.get("name"))
            typ = sv[0]
            if typ.tag == "Real":
                assert typ.get("unit") in units, (model, sv.get("name"))
    # the plant: every EmlaParameters field is a parameter with the dataclass default
    root, names = _md_root(fmus / "EmlaPlant.fmu")
    assert "resources/plant_model/plant.py" in names
    svs = {sv.get("name"): sv for sv in root.find("ModelVariables")}
    for f in fields(EmlaParameters):
        sv = svs[f.name]
        assert sv.get("causality") == "parameter" and sv.get("variability") == "fixed"
        start = sv[0].get("start")
        if isinstance(f.default, bool):
            assert start == ("true" if f.default else "false")
        else:
            assert float(start) == f.default, f.name
    # "> 0" is declared as the smallest positive double (FMI min is inclusive)
    assert svs["R_s"][0].attrib["unit"] == "Ohm" and svs["R_s"][0].attrib["min"] == "5e-324"
    assert svs["eta_back"][0].attrib["max"] == "1.0"
    assert svs["x_bits"][0].tag == "Integer" and svs["compliance"][0].tag == "Boolean"
    for name in ("x0", "F_L0", "substeps"):
        assert svs[name].get("causality") == "parameter"
    # DRS-BLF: all DrsBlfParameters fields but the sample time; direct feedthrough declared
    root, _ = _md_root(fmus / "DrsBlfController.fmu")
    svs = {sv.get("name"): sv for sv in root.find("ModelVariables")}
    expected = {f.name for f in fields(DrsBlfParameters)} - {"step_size"}
    assert {n for n, sv in svs.items() if sv.get("causality") == "parameter"} == expected
    assert svs["constraint_events"][0].tag == "Integer"
    index = {n: str(i + 1) for i, n in enumerate(svs)}
    deps = {u.get("index"): u.get("dependencies") for u in root.find("ModelStructure/Outputs")}
    assert deps[index["u_d"]] == index["i_d"]
    assert set(deps[index["u_q"]].split()) == {
        index[n] for n in ("x_ref", "v_ref", "x", "v", "i_q")
    }
    root, _ = _md_root(fmus / "EmlaPlant.fmu")
    assert {u.get("dependencies") for u in root.find("ModelStructure/Outputs")} == {""}
    # String parameters with the documented defaults
    root, _ = _md_root(fmus / "QuinticTrajectory.fmu")
    sv = {sv.get("name"): sv for sv in root.find("ModelVariables")}["waypoints"]
    assert sv[0].tag == "String"
    assert parse_waypoints(sv[0].get("start")) == paper_waypoints()
    root, _ = _md_root(fmus / "LoadProfile.fmu")
    sv = {sv.get("name"): sv for sv in root.find("ModelVariables")}["profile"]
    assert sv[0].get("start") == PAPER_LOAD


def test_build_times_recorded(build_times):
    """Every FMU's build time is recorded (a figure, not a bound: the first build also
    compiles the FMU binary, which takes minutes on a busy machine)."""
    from emla_spec import registry

    assert set(build_times) == set(registry.MODELS)
    assert all(t > 0.0 for t in build_times.values())


def test_docs_tables_up_to_date():
    r = subprocess.run(
        [sys.executable, str(REPO / "tools" / "gen_fmu_docs.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_format_waypoints_default_is_the_paper_profile():
    from fmu_src.quintic_trajectory_fmu import PAPER_WAYPOINTS

    assert PAPER_WAYPOINTS == format_waypoints(paper_waypoints())


# --- stand-alone runs with the fmpy command line: the documented commands -------


def documented_commands(tag: str = "fmpy-cli") -> list[str]:
    """The shell lines of the ``<!-- test: TAG -->`` code blocks of docs/fmus/*.md."""
    fence = re.compile(rf"<!-- test: {tag} -->\s*```(?:sh|bash)\n(.*?)```", re.S)
    pages = sorted((REPO / "docs" / "fmus").glob("*.md"))
    blocks = [b for page in pages for b in fence.findall(page.read_text())]
    assert blocks, f"docs/fmus/README.md has no <!-- test: {tag} --> block"
    cmds, cur = [], ""
    for line in "\n".join(blocks).splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        cur += line[:-1] + " " if line.endswith("\\") else line
        if not line.endswith("\\"):
            cmds.append(cur)
            cur = ""
    return cmds


def _workdir(tmp_path, fmus):
    """A working dir laid out like the repository: build/fmus -> the test build,
    cross-check -> the committed artifacts."""
    (tmp_path / "build").mkdir()
    (tmp_path / "build" / "fmus").symlink_to(fmus, target_is_directory=True)
    (tmp_path / "cross-check").symlink_to(XC, target_is_directory=True)
    (tmp_path / "tools").symlink_to(REPO / "tools", target_is_directory=True)
    return tmp_path


def test_documented_fmpy_commands_run_every_fmu_on_its_input_csv(fmus, tmp_path):
    """The commands of docs/fmus/README.md, as written, in a copy of the repo layout:
    every FMU alone in `fmpy simulate --output-interval <StepSize>` on its shipped input
    CSV; the result equals the cross-check reference."""
    work = _workdir(tmp_path, fmus)
    cmds = documented_commands()
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    seen = set()
    for cmd in cmds:
        argv = shlex.split(cmd)
        assert argv[:4] == ["python", "-m", "fmpy", "simulate"], cmd
        model = Path(argv[4]).stem
        assert "--output-interval" in argv
        assert float(argv[argv.index("--output-interval") + 1]) == case(model).step_size
        argv[0] = sys.executable
        r = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, cmd + "\n" + r.stdout + r.stderr
        out = work / argv[argv.index("--output-file") + 1]
        in_csv = argv[argv.index("--input-file") + 1]
        assert in_csv == str(model_dir("cross-check", model) / f"{model}_in.csv")
        got = np.genfromtxt(out, delimiter=",", names=True)
        header, ref = read_ref(model_dir(XC, model) / f"{model}_ref.csv")
        assert len(got) == len(ref), (model, len(got))
        if "--start-values" in argv:  # an example with other parameters: it ran through
            assert not np.allclose(got[header[1]], ref[:, 1], rtol=0, atol=0)
            continue
        for i, name in enumerate(header):
            np.testing.assert_allclose(
                got[name], ref[:, i], rtol=1e-12, atol=1e-12, err_msg=f"{model}.{name}"
            )
        seen.add(model)
    assert seen == set(MODELS)


@pytest.mark.slow
def test_documented_ecos_commands_work_as_written(fmus, tmp_path, native_tool):
    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        _skip_or_fail(f"native FMI host unavailable: {exc}")
    work = _workdir(tmp_path, fmus)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    cmds = documented_commands("ecos-cli")
    for cmd in cmds:
        r = subprocess.run(
            ["bash", "-c", cmd], cwd=work, env=env, capture_output=True, text=True, timeout=300
        )
        assert r.returncode == 0, cmd + "\n" + r.stdout + r.stderr
    got = np.genfromtxt(work / "EmlaPlant_ecos.csv", delimiter=",", names=True)
    header, ref = read_ref(model_dir(XC, "EmlaPlant") / "EmlaPlant_ref.csv")
    for i, name in enumerate(header[1:], start=1):
        np.testing.assert_allclose(got[name], ref[:, i], rtol=0, atol=5.1e-7, err_msg=name)


# --- FMI cross-check artifacts ------------------------------------------------------


@pytest.mark.slow
def test_cross_check_artifacts_regenerate_identically(fmus, tmp_path):
    out = tmp_path / "xc"
    write_cross_check(fmus, out, copy_fmus=True)
    for model in MODELS:
        new, old = model_dir(out, model), model_dir(XC, model)
        assert validate_test_fmu(str(new)) == [], model
        for suffix in ("_in.csv", "_ref.opt"):
            assert (new / f"{model}{suffix}").read_text() == (old / f"{model}{suffix}").read_text()
        assert (new / "README.md").read_text() == (old / "README.md").read_text()
        h_new, r_new = read_ref(new / f"{model}_ref.csv")
        h_old, r_old = read_ref(old / f"{model}_ref.csv")
        assert h_new == h_old
        np.testing.assert_allclose(r_new, r_old, rtol=1e-12, atol=1e-12, err_msg=model)
        opts = dict(ln.split(",") for ln in (old / f"{model}_ref.opt").read_text().split())
        assert float(opts["StepSize"]) == case(model).step_size
        assert float(opts["StartTime"]) == 0.0  # the rules' (and DefaultExperiment's) start
        assert set(opts) == {"StartTime", "StopTime", "StepSize", "RelTol"}
        assert (
            h_old[0] == "time"
            and len(r_old) == round(float(opts["StopTime"]) / float(opts["StepSize"])) + 1
        )


def test_plant_reference_reproduces_the_closed_loop_it_came_from():
    """The plant's input file holds the commands of a direct closed loop; driven with them
    (same default parameters and seed) the FMU's outputs are that loop's plant signals."""
    rec = closed_loop_record("drs-blf", 1000)
    header, ref = read_ref(model_dir(XC, "EmlaPlant") / "EmlaPlant_ref.csv")
    for name in ("x", "v", "i_q", "i_d"):
        np.testing.assert_array_equal(ref[:, header.index(name)], rec[name])


# --- other FMI hosts: ecos (native process), libcosim --------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_ecos_native_host_matches_fmpy_reference(fmus, model, tmp_path, native_tool):
    """Each FMU in the ecos CLI (C++ process, libpython preloaded) on its shipped input
    CSV gives the cross-check reference (fmpy) within ecos' 6-decimal output, at the
    reference's communication step (every entry starts at t = 0, as ecos 0.7.2 does)."""
    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        _skip_or_fail(
            f"native FMI host (ecos from PyPI ecospy + Debian libtbb12) unavailable: {exc}"
        )
    c = case(model)
    in_csv = model_dir(XC, model) / f"{model}_in.csv"
    out = tmp_path / "ecos.csv"
    run_native.run(fmus / f"{model}.fmu", in_csv, out, stop_time=c.stop_time, step=c.step_size)
    nat = np.genfromtxt(out, delimiter=",", names=True)
    header, ref = read_ref(model_dir(XC, model) / f"{model}_ref.csv")
    assert len(nat) == len(ref)
    np.testing.assert_allclose(nat["time"], ref[:, 0], rtol=0, atol=1e-9)
    for i, name in enumerate(header[1:], start=1):
        np.testing.assert_allclose(
            nat[name], ref[:, i], rtol=0, atol=5.1e-7, err_msg=f"{model}.{name}"
        )
        # not trivial (the plant's drive outputs are 0 with the voltage interface the
        # cross-check runs, its default)
        assert np.ptp(ref[:, i]) > 0 or name == "constraint_events" or name.startswith("drive_"), (
            name
        )


@pytest.mark.slow
@pytest.mark.parametrize("model", ["EmlaPlant", "DrsBlfController", "PidController"])
def test_libcosim_host_matches_fmpy_reference_exactly(fmus, model, tmp_path):
    """Second host: libcosim (OSP, C++ with FMI Library), full double precision."""
    script = REPO / "tools" / "native_host" / "run_libcosim.py"
    out = tmp_path / "libcosim.csv"
    in_csv = model_dir(XC, model) / f"{model}_in.csv"
    r = subprocess.run(
        [sys.executable, str(script), str(fmus / f"{model}.fmu"), "-i", str(in_csv),
         "-o", str(out), "--stop-time", "1.0"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    if r.returncode != 0 and "libcosimpy" in r.stderr and "install" in r.stderr:
        _skip_or_fail(f"libcosimpy (PyPI) unavailable: {r.stderr[-500:]}")
    assert r.returncode == 0, r.stdout + r.stderr
    lc = np.genfromtxt(out, delimiter=",", names=True)
    header, ref = read_ref(model_dir(XC, model) / f"{model}_ref.csv")
    assert len(lc) == len(ref) - 1  # libcosim has no t=0 row
    for i, name in enumerate(header[1:], start=1):
        if name in lc.dtype.names:  # libcosim's runner records Reals
            np.testing.assert_array_equal(lc[name], ref[1:, i], err_msg=f"{model}.{name}")
