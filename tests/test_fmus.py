"""The five product FMUs: validation, stand-alone runs, cross-check artifacts, equivalence
with the Python cores, other FMI hosts, reset/state, independence, bad input.

The FMUs are built once per module into pytest's tmp dir.  Runs that could take the
interpreter down or need a fresh process (fmpy CLI, ecos, libcosim) are subprocesses.
"""

from __future__ import annotations

import math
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
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    fmi2Discard,
    fmi2Error,
    fmi2OK,
)

import fmu_build
from cosim.cross_check import closed_loop_record, write_cross_check
from cosim.direct_loop import run_direct
from emla_controller_fmu import (
    DrsBlfController,
    DrsBlfParameters,
    PidController,
    PidParameters,
    QuinticTrajectory,
    format_waypoints,
    paper_waypoints,
    parse_waypoints,
)
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import PAPER_LOAD, LoadProfile

REPO = Path(__file__).resolve().parents[1]

H = 0.001
MODELS = ("EmlaPlant", "DrsBlfController", "PidController", "QuinticTrajectory", "LoadProfile")
XC = REPO / "cross-check"

# all non-idealities on, compliance too, position noise on, a seed
PLANT_ALL_ON = dict(
    compliance=True,
    flux_harmonics=True,
    supply_disturbance=True,
    quantize_x=True,
    measurement_noise=True,
    x_noise=2e-6,
    k_env=1e5,
    seed=7,
)


def _skip_or_fail(reason: str) -> None:
    """Skip on a developer machine without the host; in CI (.ci/run installs it) fail."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


# --------------------------------------------------------------------------
# fixtures and helpers
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fmus(fmu_dir) -> Path:
    """The session's product FMUs (conftest.fmu_dir)."""
    return fmu_dir


def expect_discard(inst, t, h=H, status=fmi2Discard):
    with pytest.raises(FMICallException) as exc:
        inst.step(t, h)
    assert exc.value.status == status
    return inst.messages[-1][2]


def read_ref(path):
    header, rows = fmu_build.read_csv_columns(path)
    return header, np.array(rows)


def model_dir(root, model):
    return fmu_build.cross_check_model_dir(root, model)


def case(model):
    return next(c for c in fmu_build.CROSS_CHECK_CASES if c.model == model)


def synthetic_plant_inputs(n):
    """Voltages and load over n steps: a realistic excitation (speeds up to ~20 mm/s,
    currents of tens of amperes, a 6 kN load ramp), deterministic."""
    t = np.arange(n) * H
    u_q = 30.0 * np.sin(2 * np.pi * 1.3 * t) + 12.0 * np.sign(np.sin(2 * np.pi * 4.0 * t))
    u_d = 6.0 * np.cos(2 * np.pi * 2.1 * t)
    F_L = np.clip((t - 0.4) * 20000.0, 0.0, 6000.0)
    return [tuple(map(float, row)) for row in zip(u_q, u_d, F_L, strict=True)]


# --------------------------------------------------------------------------
# build, modelDescription, validation
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# stand-alone runs with the fmpy command line: the documented commands
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# FMI cross-check artifacts
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# equivalence with the Python cores (2 s, Gauss-Seidel access pattern)
# --------------------------------------------------------------------------

PLANT_OUT = ("x", "v", "i_q", "i_d", "x_true", "v_true", "tau_m", "omega_m")


def test_plant_fmu_equals_core(fmu_instance):
    n = 2000
    params = EmlaParameters().with_(**PLANT_ALL_ON)
    core = EmlaPlant(params, x0=0.08, F_L0=1500.0)
    inst = fmu_instance("EmlaPlant").init(x0=0.08, F_L0=1500.0, **PLANT_ALL_ON)
    worst = 0.0
    for k, (u_q, u_d, F_L) in enumerate(synthetic_plant_inputs(n)):
        got = inst.get(*PLANT_OUT)
        want = [getattr(core, name) for name in PLANT_OUT]
        worst = max(worst, max(abs(a - b) for a, b in zip(got, want, strict=True)))
        inst.set(u_q=u_q, u_d=u_d, F_L=F_L)
        inst.step(k * H)
        core.step(u_q, u_d, F_L)
    assert worst <= 1e-12
    assert inst.get(*PLANT_OUT) == [getattr(core, name) for name in PLANT_OUT]
    assert abs(core.v_true) > 1e-3 and core.n == n  # it really moved
    inst.close()


def _controller_inputs(controller, n):
    rec = closed_loop_record(controller, n)
    keys = ("x_ref", "v_ref", "x", "v", "i_q", "i_d")
    return [tuple(rec[k][i] for k in keys) for i in range(n)]


BLF_OUT = (
    "u_q", "u_d", "tau_ref", "i_q_ref", "e_1", "e_2", "e_3", "e_4",
    "theta_hat_1", "theta_hat_2", "theta_hat_3", "theta_hat_4", "constraint_events",
)  # fmt: skip
PID_OUT = BLF_OUT[:8]


def _blf_outputs(c):
    return [c.u_q, c.u_d, c.tau_ref, c.i_q_ref, *c.e, *c.theta, c.constraint_events]


def _pid_outputs(c):
    return [c.u_q, c.u_d, c.tau_ref, c.i_q_ref, *c.e]


@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_controller_fmu_equals_core(fmu_instance, controller):
    """Inputs from a closed loop over 2 s; non-default parameters (DRS-BLF: a tight
    velocity bound so constraint events happen).  At every t_k: set the inputs, read the
    command (direct feedthrough: the core's step for those inputs), doStep."""
    n = 2000
    if controller == "drs-blf":
        params = dict(rho_2=0.004, epsilon_1=12.0, theta0_3=2.0, tau_max=80.0)
        model, core, out, names = (
            "DrsBlfController", DrsBlfController(DrsBlfParameters(**params)), _blf_outputs,
            BLF_OUT,
        )  # fmt: skip
    else:
        params = dict(Kp_x=1.5e4, Ki_i=500.0, u_d_max=60.0)
        model, core, out, names = (
            "PidController", PidController(PidParameters(**params)), _pid_outputs, PID_OUT,
        )  # fmt: skip
    inst = fmu_instance(model).init(**params)
    worst = 0.0
    for k, u in enumerate(_controller_inputs(controller, n)):
        inst.set(**dict(zip(("x_ref", "v_ref", "x", "v", "i_q", "i_d"), u, strict=True)))
        got = inst.get(*names)
        core.step(*u)
        want = out(core)
        worst = max(worst, max(abs(a - b) for a, b in zip(got, want, strict=True)))
        assert got == inst.get(*names)  # reading again does not step again
        inst.step(k * H)
    assert worst <= 1e-12
    if controller == "drs-blf":
        assert core.constraint_events > 0  # the event counter was exercised
    inst.close()


@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_controller_inputs_rewritten_after_a_read_undo_the_tentative_step(fmu_instance, controller):
    """Set inputs A, read the command (a tentative step), set inputs B, read again,
    doStep: the FMU equals a core that only ever saw B.  Reads of several outputs in one
    fmi2GetReal, and of outputs mixed with inputs, return what single reads return."""
    model = "DrsBlfController" if controller == "drs-blf" else "PidController"
    params = dict(rho_2=0.004) if controller == "drs-blf" else {}
    core = (
        DrsBlfController(DrsBlfParameters(**params))
        if controller == "drs-blf"
        else PidController(PidParameters(**params))
    )
    out, names = (_blf_outputs, BLF_OUT) if controller == "drs-blf" else (_pid_outputs, PID_OUT)
    real_names = [n for n in names if n != "constraint_events"]
    inst = fmu_instance(model).init(**params)
    vr = {n: inst.vars[n].valueReference for n in inst.vars}
    keys = ("x_ref", "v_ref", "x", "v", "i_q", "i_d")
    inputs = _controller_inputs(controller, 400)
    for k, u in enumerate(inputs):
        decoy = tuple(x + 0.01 * (j + 1) for j, x in enumerate(inputs[-1 - k]))
        inst.fmu.setReal([vr[n] for n in keys], list(decoy))
        inst.fmu.getReal([vr["u_q"], vr["u_d"]])  # tentative step for the decoy
        inst.fmu.setReal([vr[n] for n in keys], list(u))
        if controller == "drs-blf":  # the Integer output read first: it evaluates too
            events = inst.fmu.getInteger([vr["constraint_events"]])
        many = inst.fmu.getReal([vr[n] for n in real_names])
        mixed = inst.fmu.getReal([vr["u_d"], vr["x"], vr["u_q"], vr["x_ref"]])
        core.step(*u)
        want = dict(zip(names, out(core), strict=True))
        assert many == [want[n] for n in real_names]
        assert mixed == [want["u_d"], u[2], want["u_q"], u[0]]
        if controller == "drs-blf":
            assert events == [core.constraint_events]
        assert inst.get(*names) == list(want.values())
        inst.step(k * H)
    inst.close()


@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_controller_command_commits_nothing_and_commit_applies_it(controller):
    """``command`` is pure with respect to the committed state (the FMU evaluates it on
    every input write and commits at doStep only); ``step`` = ``command`` + ``commit``,
    bit for bit.  Checked over a closed loop with constraint events (DRS-BLF)."""
    import copy

    def cores():
        if controller == "drs-blf":
            return DrsBlfController(DrsBlfParameters(rho_2=0.004))
        return PidController(PidParameters())

    core, twin = cores(), cores()
    for u in _controller_inputs(controller, 2000):
        before = copy.deepcopy(
            core.get_snapshot()[:6] if controller == "drs-blf" else (core.I_x, core.I_q, core.I_d)
        )
        core.command(*u)
        core.command(*u)  # again: the same committed state, the same command
        after = (
            core.get_snapshot()[:6] if controller == "drs-blf" else (core.I_x, core.I_q, core.I_d)
        )
        if controller == "drs-blf":  # e and phi are outputs; the state is theta, events
            before, after = [before[i] for i in (0, 3, 4, 5)], [after[i] for i in (0, 3, 4, 5)]
        assert after == before
        core.commit()
        assert twin.step(*u) == (core.u_q, core.u_d)
        assert twin.get_snapshot() == core.get_snapshot()
    if controller == "drs-blf":
        assert core.constraint_events > 0


def test_trajectory_and_load_fmus_equal_cores(fmu_instance):
    wps = "0:0.05; 0.3:0.05; 0.9:0.08:0.01:0.02; 1.6:0.06; 2.5:0.06"
    prof = "0:0; 0.2:0; 0.25:12000.5; 1.1:-3000; 1.7:8000"
    traj, load = QuinticTrajectory(parse_waypoints(wps)), LoadProfile(prof)
    it = fmu_instance("QuinticTrajectory").init(waypoints=wps)
    il = fmu_instance("LoadProfile").init(profile=prof)
    worst = 0.0
    for k in range(2001):
        got = it.get("x_ref", "v_ref", "a_ref") + il.get("F_L")
        want = [*traj.evaluate(k * H), load(k * H)]
        worst = max(worst, max(abs(a - b) for a, b in zip(got, want, strict=True)))
        if k < 2000:
            it.step(k * H)
            il.step(k * H)
    assert worst <= 1e-12
    it.close()
    il.close()


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_fmu_closed_loop_equals_direct_loop(fmu_instance, controller, algorithm):
    """The four FMUs in a minimal master (the convention of docs/fmus) reproduce
    cosim.direct_loop.run_direct exactly, plant without feedthrough, trajectory and load
    at the current time.  Gauss-Seidel: the controller's inputs are set first and its
    outputs read after, no delay.  Jacobi: every output is read before any input is set,
    so the plant gets the command the controller holds from its previous step."""
    n = 2000
    wps, prof = fmu_build.XC_WAYPOINTS, fmu_build.XC_LOAD
    ctrl_model = "DrsBlfController" if controller == "drs-blf" else "PidController"
    ctrl_core = DrsBlfController() if controller == "drs-blf" else PidController()
    ref = run_direct(QuinticTrajectory(parse_waypoints(wps)), ctrl_core,
                     EmlaPlant(EmlaParameters().with_(seed=3), x0=0.045), LoadProfile(prof),
                     n * H, algorithm=algorithm)  # fmt: skip
    tr = fmu_instance("QuinticTrajectory").init(waypoints=wps)
    lo = fmu_instance("LoadProfile").init(profile=prof)
    pl = fmu_instance("EmlaPlant").init(x0=0.045, seed=3)
    co = fmu_instance(ctrl_model).init()
    rec = {k: [] for k in ("x", "u_q", "u_d", "tau_ref", "e_1", "F_L", "x_ref")}
    for k in range(n):
        t = k * H
        x_ref, v_ref = tr.get("x_ref", "v_ref")
        x, v, i_q, i_d = pl.get("x", "v", "i_q", "i_d")
        if algorithm == "jacobi" and k > 0:  # the held outputs of the previous step
            u_q, u_d, tau_ref, e_1 = co.get("u_q", "u_d", "tau_ref", "e_1")
            co.set(x_ref=x_ref, v_ref=v_ref, x=x, v=v, i_q=i_q, i_d=i_d)
        else:
            co.set(x_ref=x_ref, v_ref=v_ref, x=x, v=v, i_q=i_q, i_d=i_d)
            u_q, u_d, tau_ref, e_1 = co.get("u_q", "u_d", "tau_ref", "e_1")
        (F_L,) = lo.get("F_L")
        pl.set(u_q=u_q, u_d=u_d, F_L=F_L)
        for name, value in zip(rec, (x, u_q, u_d, tau_ref, e_1, F_L, x_ref), strict=True):
            rec[name].append(value)
        for inst in (tr, lo, co, pl):
            inst.step(t)
    for name, values in rec.items():
        np.testing.assert_array_equal(values, ref[name], err_msg=name)
    assert np.ptp(ref["x"]) > 0.005 and np.ptp(ref["F_L"]) == 5000.0
    for inst in (tr, lo, pl, co):
        inst.close()


# --------------------------------------------------------------------------
# other FMI hosts: ecos (native process), libcosim
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# reset, FMU state, independence
# --------------------------------------------------------------------------


def _run_plant(inst, inputs, k0=0):
    out = []
    for k, (u_q, u_d, F_L) in enumerate(inputs, start=k0):
        inst.set(u_q=u_q, u_d=u_d, F_L=F_L)
        inst.step(k * H)
        out.append(inst.get(*PLANT_OUT))
    return out


def _run_ctrl(inst, names, inputs, k0=0):
    out = []
    for k, u in enumerate(inputs, start=k0):
        inst.set(**dict(zip(("x_ref", "v_ref", "x", "v", "i_q", "i_d"), u, strict=True)))
        out.append(inst.get(*names))
        inst.step(k * H)
        out.append(inst.get(*names))  # after the step, before new inputs
    return out


def test_plant_reset_and_fmu_state_roundtrip_exact(fmu_instance):
    inputs = synthetic_plant_inputs(600)
    params = dict(PLANT_ALL_ON, x0=0.07)
    inst = fmu_instance("EmlaPlant").init(**params)
    first = _run_plant(inst, inputs)
    inst.fmu.reset()
    assert inst.get("x0", "seed", "compliance") == [0.05, 0, False]  # start values back
    inst.init(**params)
    assert _run_plant(inst, inputs) == first
    # state mid-run: noise RNG, sub-stepped states and step bookkeeping all come back
    inst.fmu.reset()
    inst.init(**params)
    _run_plant(inst, inputs[:300])
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    tail = _run_plant(inst, inputs[300:], k0=300)
    assert tail == first[300:]
    inst.fmu.setFMUstate(state)
    assert _run_plant(inst, inputs[300:], k0=300) == tail
    restored = inst.fmu.deSerializeFMUstate(blob)
    inst.fmu.setFMUstate(restored)
    assert _run_plant(inst, inputs[300:], k0=300) == tail
    inst.fmu.freeFMUstate(state)
    inst.fmu.freeFMUstate(restored)
    # a serialized state restores into a *fresh* instance with default parameters
    other = fmu_instance("EmlaPlant", name="other").init()
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    assert other.get("seed", "compliance") == [7, True]
    assert _run_plant(other, inputs[300:], k0=300) == tail
    inst.close()
    other.close()


@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_controller_reset_and_fmu_state_roundtrip_exact(fmu_instance, controller):
    inputs = _controller_inputs(controller, 500)
    if controller == "drs-blf":
        model, names, params = "DrsBlfController", BLF_OUT, dict(rho_2=0.004)
    else:
        model, names, params = "PidController", PID_OUT, dict(Ki_x=2e5)
    inst = fmu_instance(model).init(**params)
    first = _run_ctrl(inst, names, inputs)
    inst.fmu.reset()
    inst.init(**params)
    assert _run_ctrl(inst, names, inputs) == first
    inst.fmu.reset()
    inst.init(**params)
    _run_ctrl(inst, names, inputs[:250])
    # a tentative (read but not stepped) command must not leak into the saved state
    inst.set(x=0.2, i_q=30.0)
    inst.get(*names)
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    tail = _run_ctrl(inst, names, inputs[250:], k0=250)
    assert tail == first[500:]
    inst.fmu.setFMUstate(state)
    assert _run_ctrl(inst, names, inputs[250:], k0=250) == tail
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
    assert _run_ctrl(inst, names, inputs[250:], k0=250) == tail
    if controller == "drs-blf":
        assert first[-1][-1] > 0  # constraint events are part of the state
    inst.close()


def test_trajectory_and_load_state_roundtrip(fmu_instance):
    for model, out, t0 in (("QuinticTrajectory", ("x_ref", "v_ref", "a_ref"), 4.0),
                           ("LoadProfile", ("F_L",), 164.0)):  # fmt: skip
        inst = fmu_instance(model).init(start_time=t0)
        for k in range(500):
            inst.step(t0 + k * H)
        state = inst.fmu.getFMUstate()
        blob = inst.fmu.serializeFMUstate(state)
        tail = []
        for k in range(500, 2500):
            inst.step(t0 + k * H)
            tail.append(inst.get(*out))
        inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
        again = []
        for k in range(500, 2500):
            inst.step(t0 + k * H)
            again.append(inst.get(*out))
        assert again == tail and tail[0] != tail[-1]
        inst.close()


def test_two_instances_with_different_parameters_stay_independent(fmu_instance):
    inputs = synthetic_plant_inputs(400)
    ca = EmlaPlant(EmlaParameters().with_(seed=1), x0=0.05)
    cb = EmlaPlant(EmlaParameters().with_(seed=2, R_s=0.4, compliance=True), x0=0.1)
    a = fmu_instance("EmlaPlant", name="a").init(seed=1)
    b = fmu_instance("EmlaPlant", name="b").init(seed=2, R_s=0.4, compliance=True, x0=0.1)
    blf_a = fmu_instance("DrsBlfController", name="ca").init()
    blf_b = fmu_instance("DrsBlfController", name="cb").init(rho_1=0.02, zeta_1=2e-4)
    ka = DrsBlfController()
    kb = DrsBlfController(DrsBlfParameters(rho_1=0.02, zeta_1=2e-4))
    for k, (u_q, u_d, F_L) in enumerate(inputs):  # interleaved
        for inst, core in ((a, ca), (b, cb)):
            inst.set(u_q=u_q, u_d=u_d, F_L=F_L)
            inst.step(k * H)
            core.step(u_q, u_d, F_L)
            assert inst.get(*PLANT_OUT) == [getattr(core, n) for n in PLANT_OUT]
        meas = (0.06, 0.0, ca.x, ca.v, ca.i_q, ca.i_d)
        for inst, core in ((blf_a, ka), (blf_b, kb)):
            inst.set(**dict(zip(("x_ref", "v_ref", "x", "v", "i_q", "i_d"), meas, strict=True)))
            got = inst.get(*BLF_OUT)
            core.step(*meas)
            assert got == _blf_outputs(core)
            inst.step(k * H)
    assert a.get("x") != b.get("x")
    for inst in (a, b, blf_a, blf_b):
        inst.close()


# --------------------------------------------------------------------------
# bad input: non-OK status, message with variable, value and time; still closable
# --------------------------------------------------------------------------


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(
    "model,name",
    [("EmlaPlant", "u_q"), ("EmlaPlant", "F_L"), ("DrsBlfController", "x"),
     ("PidController", "i_d")],
)  # fmt: skip
def test_nonfinite_input_is_discarded_and_named(fmu_instance, model, name, value):
    inst = fmu_instance(model, name="bad").init()
    for k in range(3):
        inst.step(k * H)
    outs = inst.outputs()
    before = inst.get(*outs)
    inst.set(**{name: value})
    if model != "EmlaPlant":  # direct feedthrough: the command is NaN, no exception
        assert all(
            math.isnan(x)
            for x, o in zip(inst.get(*outs), outs, strict=True)
            if o != "constraint_events"
        )
    msg = expect_discard(inst, 3 * H)
    assert f"non-finite input {name}={value!r} at t=0.003" in msg and "bad" in msg
    inst.set(**{name: 0.0})
    if model == "EmlaPlant":
        assert inst.get(*outs) == before  # the discarded step did not advance
    inst.step(3 * H)  # fixed input: the same communication point works
    inst.close()


@pytest.mark.parametrize(
    "model,params,needle",
    [
        ("DrsBlfController", {"rho_1": 0.0}, "rho_1=0.0 must be > 0"),
        ("DrsBlfController", {"rho_3": -2.0}, "rho_3=-2.0 must be > 0"),
        (
            "DrsBlfController",
            {"tau_max": -98.0},
            "tau_max=-98.0 must be greater than tau_min=-98.0",
        ),
        ("PidController", {"tau_min": 99.0}, "tau_max=98.0 must be greater than tau_min=99.0"),
        ("PidController", {"Kp_i": 0.0}, "Kp_i=0.0 must be > 0"),
        ("EmlaPlant", {"R_s": 0.0}, "R_s=0.0 must be > 0"),
        ("EmlaPlant", {"R_s": -0.1}, "R_s=-0.1 must be > 0"),
        ("EmlaPlant", {"L_q": math.nan}, "L_q=nan"),
        ("EmlaPlant", {"eta_back": 1.2}, "eta_back=1.2 must be in (0, 1]"),
        ("EmlaPlant", {"x_bits": 0}, "x_bits=0"),
        ("EmlaPlant", {"substeps": -3}, "substeps=-3"),
        ("QuinticTrajectory", {"waypoints": "0:0.05; 1:abc"}, "waypoints='0:0.05; 1:abc'"),
        ("QuinticTrajectory", {"waypoints": "0:0.05; 0:0.06"}, "not greater than"),
        ("LoadProfile", {"profile": "0:0; 5"}, "profile='0:0; 5'"),
        ("LoadProfile", {"profile": ""}, "profile=''"),
    ],
)
def test_bad_parameters_at_initialization(fmu_instance, fmu_bridge, model, params, needle, capfd):
    inst = fmu_instance(model, name="cfg")
    if fmu_bridge == "patched":  # fmi2ExitInitializationMode returns fmi2Error
        with pytest.raises(FMICallException) as exc:
            inst.init(start_time=2.5, **params)
        assert exc.value.status == fmi2Error
    else:  # pythonfmu's stock bridge cannot return fmi2Error here: fmi2OK
        inst.init(start_time=2.5, **params)
    status, category, msg = inst.messages[-1]
    assert status == fmi2Error and category == "logStatusError"
    assert needle in msg and "t=2.5" in msg and "cfg" in msg, msg
    name = next(iter(params))
    assert name in msg
    # the same message on standard error, whether or not the host turned logging on
    assert f"[fmi2Error] {msg}" in capfd.readouterr().err
    # every step is refused
    msg = expect_discard(inst, 2.5)
    assert needle in msg and "doStep at t=2.5 refused" in msg
    inst.close()  # terminate + free work


@pytest.mark.parametrize("debug_logging", [False, True])
def test_fmpy_command_line_with_a_bad_parameter_fails_and_names_it(
    fmu_dir, fmu_bridge, tmp_path, debug_logging
):
    """``fmpy simulate QuinticTrajectory.fmu --start-values waypoints garbage``: a nonzero
    exit, the refused value named on stderr (also without --debug-logging), no CSV."""
    if fmu_bridge != "patched":
        pytest.skip("pythonfmu's stock bridge returns fmi2OK from a refused initialization")
    out = tmp_path / "q.csv"
    cmd = [
        sys.executable,
        "-m",
        "fmpy",
        "simulate",
        str(fmu_dir / "QuinticTrajectory.fmu"),
        "--start-values",
        "waypoints",
        "garbage",
        "--output-file",
        str(out),
    ]
    r = subprocess.run(
        cmd + (["--debug-logging"] if debug_logging else []),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode != 0, r.stdout
    assert "[fmi2Error] QuinticTrajectory: invalid parameters: waypoints='garbage'" in r.stderr
    assert "fmi2ExitInitializationMode failed with status 3 (error)" in r.stderr
    assert not out.exists()
    good = subprocess.run(
        cmd[:-5] + ["--output-file", str(out)], capture_output=True, text=True, timeout=300
    )
    assert good.returncode == 0 and "[fmi2Error]" not in good.stderr, good.stderr
    assert out.exists()


def test_bad_step_size_and_gaps_are_discarded(fmu_instance, fmu_bridge):
    """A step size that is no step is fmi2Error (the stock binary returns Discard for any
    refused doStep; the log says Error); another step size or a gap is fmi2Discard."""
    refused = fmi2Error if fmu_bridge == "patched" else fmi2Discard
    for model in MODELS:
        inst = fmu_instance(model, name="s").init()
        for bad in (0.0, -0.001, math.nan, math.inf):
            msg = expect_discard(inst, 0.0, bad, status=refused)
            assert inst.messages[-1][0] == fmi2Error
            assert f"communicationStepSize={bad!r} at t=0.0 must be a positive" in msg
        inst.step(0.0)
        msg = expect_discard(inst, 0.001, 0.002)  # the first doStep fixed the step
        assert "communicationStepSize=0.002 at t=0.001 differs" in msg and "0.001 s" in msg
        inst.step(0.001)
        msg = expect_discard(inst, 0.004)
        assert "currentCommunicationPoint=0.004" in msg and "t=0.002" in msg
        inst.step(0.002)  # the right point still works
        inst.close()


def test_parameter_change_after_initialization_is_logged_and_ignored(fmu_instance, fmu_bridge):
    inst = fmu_instance("DrsBlfController", name="late").init()
    inst.step(0.0)
    if fmu_bridge == "patched":  # fmi2Error; the stock binary cannot say so: fmi2OK
        with pytest.raises(FMICallException) as exc:
            inst.set(rho_1=0.5)
        assert exc.value.status == fmi2Error
    else:
        inst.set(rho_1=0.5)
    status, _, msg = inst.messages[-1]
    assert status == fmi2Error and "rho_1 is fixed" in msg and "rho_1=0.5" in msg
    assert inst.get("rho_1") == [0.01]
    inst.step(0.001)
    assert inst.fmu.fmi2DoStep(inst.fmu.component, 0.002, H, 1) == fmi2OK
    inst.close()


def test_step_before_initialization_is_refused(fmu_instance):
    inst = fmu_instance("EmlaPlant", name="early")
    inst.fmu.setupExperiment(startTime=0.0)
    msg = expect_discard(inst, 0.0)
    assert "not initialized" in msg
    inst.fmu.freeInstance()


def test_format_waypoints_default_is_the_paper_profile():
    from fmu_src.quintic_trajectory_fmu import PAPER_WAYPOINTS

    assert PAPER_WAYPOINTS == format_waypoints(paper_waypoints())


def test_initial_outputs_readable_in_initialization_mode(fmu_instance):
    """InitialUnknowns: outputs read between fmi2EnterInitializationMode and
    fmi2ExitInitializationMode already reflect the parameters and inputs set so far,
    and reading them there does not change what happens afterwards."""
    plant = fmu_instance("EmlaPlant", name="p")
    plant.fmu.setupExperiment(startTime=0.0)
    plant.fmu.enterInitializationMode()
    plant.set(x0=0.1, seed=4)
    assert plant.get("x_true", "v_true") == [0.1, 0.0]
    plant.set(x0=0.12)
    core = EmlaPlant(EmlaParameters().with_(seed=4), x0=0.12)
    assert plant.get(*PLANT_OUT) == [getattr(core, n) for n in PLANT_OUT]
    plant.fmu.exitInitializationMode()
    assert plant.get(*PLANT_OUT) == [getattr(core, n) for n in PLANT_OUT]
    plant.close()

    meas = dict(x_ref=0.06, v_ref=0.001, x=0.05, v=0.0, i_q=1.0, i_d=0.2)
    ctrl = fmu_instance("DrsBlfController", name="c")
    ctrl.fmu.setupExperiment(startTime=0.0)
    ctrl.fmu.enterInitializationMode()
    ctrl.set(rho_1=0.02)
    ctrl.set(**meas)
    early = ctrl.get(*BLF_OUT)
    ctrl.get(*BLF_OUT)
    ctrl.fmu.exitInitializationMode()
    core = DrsBlfController(DrsBlfParameters(rho_1=0.02))
    core.step(*meas.values())
    assert early == ctrl.get(*BLF_OUT) == _blf_outputs(core)
    ctrl.step(0.0)
    ctrl.set(x=0.051)
    core.step(0.06, 0.001, 0.051, 0.0, 1.0, 0.2)
    assert ctrl.get(*BLF_OUT) == _blf_outputs(core)
    ctrl.close()
