"""FMU build infrastructure: build_fmu.py + fmu_src.vartable on the lag test FMU.

The FMUs are built once per module (into pytest's tmp dir).  Everything that
could take the interpreter down (pythonfmu exceptions, fresh-process imports,
the native host) runs in a subprocess.
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    fmi2Discard,
    fmi2Fatal,
    fmi2OK,
)

import fmu_build
from fmu_src.registration import check_communication_point
from fmu_src.vartable import UNITS, TableError, Var, validate_table

REPO = Path(__file__).resolve().parents[1]

LAG_SCRIPT = REPO / "tests" / "fixtures" / "lag_fmu.py"
H = 0.001
T0, K0 = 0.05, 1.0  # start values of the lag FMU
VR = {"u": 0, "y": 1, "T": 2, "K": 3}
BUILD_TIMES: dict[str, float] = {}  # filled by the fixtures (inspect with --pdb etc.)


# --------------------------------------------------------------------------
# fixtures
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lag_fmu(tmp_path_factory) -> Path:
    dest = tmp_path_factory.mktemp("fmus")
    t0 = time.perf_counter()
    fmu = fmu_build.build_fmu(LAG_SCRIPT, dest)
    BUILD_TIMES["LagFmu"] = time.perf_counter() - t0
    return fmu


@pytest.fixture(scope="module")
def lag_dir(lag_fmu, tmp_path_factory) -> str:
    return extract(str(lag_fmu), unzipdir=str(tmp_path_factory.mktemp("lag_unzipped")))


@pytest.fixture(scope="module")
def lag_md(lag_fmu):
    return read_model_description(str(lag_fmu))


@pytest.fixture(scope="module")
def probe_fmu(tmp_path_factory) -> Path:
    """A second FMU built from a script outside the repo that imports a bundled
    package (probe_pkg) and raises in do_step when u > 0.5."""
    src = tmp_path_factory.mktemp("probe_src")
    pkg = src / "probe_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("MAGIC = 42.0\n")
    (src / "probe_fmu.py").write_text(
        textwrap.dedent(
            """
            import probe_pkg
            from pythonfmu import Fmi2Slave

            from fmu_src.vartable import Var
            from fmu_src.registration import register_table

            TABLE = (
                Var("u", "input", "continuous", start=0.0, unit="1", description="trigger"),
                Var("magic", "output", "continuous", unit="1",
                    description="probe_pkg.MAGIC read inside the FMU"),
                Var("origin", "output", "discrete", type="String",
                    description="probe_pkg.__file__ inside the FMU"),
            )


            class ProbeFmu(Fmi2Slave):
                description = "probe"

                def __init__(self, **kwargs):
                    super().__init__(**kwargs)
                    self.magic = probe_pkg.MAGIC
                    self.origin = probe_pkg.__file__
                    register_table(self, TABLE)

                def do_step(self, current_time, step_size):
                    if self.u > 0.5:
                        raise RuntimeError(f"probe raised at t={current_time}")
                    return True
            """
        )
    )
    sys.path.insert(0, str(src))  # pythonfmu's builder imports the script's deps
    try:
        return fmu_build.build_fmu(
            src / "probe_fmu.py", tmp_path_factory.mktemp("probe_fmu"), project_files=[pkg]
        )
    finally:
        sys.path.remove(str(src))


def lag_analytic(t, T=T0, K=K0, u=1.0):
    return K * u * (1.0 - np.exp(-np.asarray(t) / T))


# --------------------------------------------------------------------------
# vartable
# --------------------------------------------------------------------------


def test_var_validation_rules():
    with pytest.raises(TableError, match="description"):
        Var("a", "input", "continuous", start=0.0, description="")
    with pytest.raises(TableError, match="outside"):
        Var("a", "parameter", "fixed", start=5.0, min=0.0, max=1.0, description="x")
    with pytest.raises(TableError, match="unit"):
        Var("a", "parameter", "fixed", start=1.0, unit="furlong", description="x")
    with pytest.raises(TableError, match="start value is required"):
        Var("a", "parameter", "fixed", description="x")
    with pytest.raises(TableError, match="calculated"):
        Var("a", "output", "continuous", start=1.0, initial="calculated", description="x")
    with pytest.raises(TableError, match="continuous"):
        Var("n", "input", "continuous", type="Integer", start=0, description="x")
    ok = Var("a", "input", "continuous", start=0.0, unit="N.m", description="x")
    dup = validate_table([ok, ok])
    assert any("duplicate" in p for p in dup)
    bad_dep = Var("y", "output", "continuous", description="y", depends_on=("nope",))
    assert any("unknown variable" in p for p in validate_table([ok, bad_dep]))


def test_unit_table_complete():
    required = (
        "m m/s m/s2 m/s3 A V N N.m rad rad/s Ohm H Wb kg kg.m2 N.m.s/rad N.s/m N/m s 1 Hz W J"
    )
    for unit in required.split():
        assert unit in UNITS, unit
    assert UNITS["V"] == {"kg": 1, "m": 2, "s": -3, "A": -1}
    assert UNITS["N.m.s/rad"] == {"kg": 1, "m": 2, "s": -1, "rad": -1}
    assert UNITS["1"] == {}


def test_check_communication_point():
    assert check_communication_point(0.0, 0.001, 0.0) is None
    assert check_communication_point(1000.0, 1000.001 - 1000.0, 1000.0) is None
    assert "communicationStepSize=0.002" in check_communication_point(0.0, 0.002, 0.0)
    assert "gap" in check_communication_point(0.003, 0.001, 0.002)
    assert check_communication_point(0.0, float("nan"), None) is not None


def test_vartable_import_is_cheap():
    code = "import sys, fmu_src.vartable; print('pythonfmu' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"


# --------------------------------------------------------------------------
# build + modelDescription.xml
# --------------------------------------------------------------------------


def test_fmpy_validate_reports_no_problems(lag_fmu):
    assert fmu_build.validate(lag_fmu) == []
    r = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(lag_fmu)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "No problems found" in r.stdout


def test_model_description_post_processing(lag_fmu):
    with zipfile.ZipFile(lag_fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        names = z.namelist()
    assert "resources/fmu_src/vartable.py" in names
    assert "binaries/linux64/LagFmu.so" in names

    cs = root.find("CoSimulation").attrib
    assert cs["canHandleVariableCommunicationStepSize"] == "false"
    assert cs["canGetAndSetFMUstate"] == "true"
    assert cs["canSerializeFMUstate"] == "true"
    assert cs["needsExecutionTool"] == "true"

    units = {u.get("name"): u.find("BaseUnit").attrib for u in root.iter("Unit")}
    assert units == {"1": {}, "s": {"s": "1"}}

    svs = {sv.get("name"): sv for sv in root.find("ModelVariables")}
    assert list(svs) == ["u", "y", "T", "K"]
    for sv in svs.values():
        assert sv.get("description")
        assert sv.find("Real").get("unit") in units
    t = svs["T"].find("Real").attrib
    assert (t["unit"], float(t["min"]), float(t["max"]), float(t["start"])) == ("s", 1e-6, 1e3, T0)

    de = root.find("DefaultExperiment").attrib
    assert float(de["startTime"]) == 0.0 and float(de["stepSize"]) == 0.001

    ms = root.find("ModelStructure")
    outs = [u.attrib for u in ms.find("Outputs")]
    inits = [u.attrib for u in ms.find("InitialUnknowns")]
    assert outs == [{"index": "2", "dependencies": ""}]
    assert inits == [{"index": "2", "dependencies": ""}]
    # schema order of the top-level elements
    tags = [c.tag for c in root]
    assert tags == [
        "CoSimulation",
        "UnitDefinitions",
        "LogCategories",
        "DefaultExperiment",
        "ModelVariables",
        "ModelStructure",
    ]


def test_postprocess_rejects_table_mismatch(lag_fmu):
    with zipfile.ZipFile(lag_fmu) as z:
        xml = z.read("modelDescription.xml")
    extra = Var("z", "local", "continuous", start=0.0, description="not in the FMU")
    table = fmu_build.load_table(LAG_SCRIPT)
    with pytest.raises(fmu_build.FmuBuildError, match="not registered"):
        fmu_build.postprocess_model_description(xml, table + (extra,))
    # post-processing is idempotent on its own output
    again = fmu_build.postprocess_model_description(xml, table)
    assert again == fmu_build.postprocess_model_description(again, table)


def test_fmu_list_builds_into_dest(tmp_path):
    names = [s.name for s in fmu_build.all_specs()]
    assert "lag_fmu" in names and len(set(names)) == len(names)
    assert "lag_fmu" not in [s.name for s in fmu_build.FMUS]  # a test FMU, built by name
    r = subprocess.run(
        [sys.executable, str(REPO / "build_fmu.py"), "--dest", str(tmp_path), "lag_fmu"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "LagFmu.fmu").is_file()


# --------------------------------------------------------------------------
# simulation with fmpy
# --------------------------------------------------------------------------


def test_simulate_fmu_matches_analytic(lag_fmu):
    T, K = 0.02, 2.5
    inp = np.array([(0.0, 1.0), (1.0, 1.0)], dtype=[("time", float), ("u", float)])
    res = simulate_fmu(
        str(lag_fmu),
        stop_time=0.3,
        output_interval=0.001,
        input=inp,
        start_values={"T": T, "K": K},
        output=["y"],
    )
    assert len(res) == 301
    np.testing.assert_allclose(res["time"], np.arange(301) * H, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["y"], lag_analytic(res["time"], T, K), rtol=0, atol=1e-12)


def test_simulate_fmu_with_wrong_interval_stops_early(lag_fmu):
    """fmpy treats pythonfmu's Discard as 'terminated' (pythonfmu reports
    fmi2Terminated=true) and returns a truncated result without raising."""
    res = simulate_fmu(str(lag_fmu), stop_time=0.1, output_interval=0.002)
    assert res["time"][-1] == 0.0


def test_fmpy_command_line_simulate(lag_fmu, tmp_path):
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "u"])
        w.writerows([(0.0, 1.0), (0.05, 1.0)])
    out = tmp_path / "out.csv"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "fmpy",
            "simulate",
            str(lag_fmu),
            "--input-file",
            str(inp),
            "--output-file",
            str(out),
            "--stop-time",
            "0.05",
            "--output-interval",
            "0.001",
            "--start-values",
            "T",
            "0.01",
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert len(data) == 51
    np.testing.assert_allclose(data["y"], lag_analytic(data["time"], T=0.01), atol=1e-9)


def test_bundled_packages_import_in_fresh_process(probe_fmu, tmp_path):
    """`python -I` from an empty dir: fmu_src and probe_pkg can only come from
    the FMU's resources/ folder."""
    code = textwrap.dedent(
        f"""
        import sys
        from fmpy import simulate_fmu
        res = simulate_fmu({str(probe_fmu)!r}, stop_time=0.01, output_interval=0.001,
                           output=['magic'])
        print(res['magic'][-1])
        print(sys.modules['probe_pkg'].__file__)
        print(sys.modules['fmu_src'].__file__)
        """
    )
    r = subprocess.run(
        [sys.executable, "-I", "-c", code], cwd=tmp_path, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stdout + r.stderr
    magic, origin, fmu_src_file = r.stdout.split()[-3:]
    assert float(magic) == 42.0
    assert origin.endswith("resources/probe_pkg/__init__.py")
    assert fmu_src_file.endswith("resources/fmu_src/__init__.py")
    assert str(REPO) not in fmu_src_file


def _fmpy_script(fmu, instance: str, body: str) -> str:
    """A Python script that instantiates *fmu* through fmpy's raw ``FMU2Slave`` as ``f``
    (instance name *instance*, logging on), initializes it at t = 0 and then runs *body*;
    ``FMICallException`` is imported."""
    head = textwrap.dedent(
        f"""
        from fmpy import read_model_description, extract
        from fmpy.fmi1 import FMICallException
        from fmpy.fmi2 import FMU2Slave
        md = read_model_description({str(fmu)!r})
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract({str(fmu)!r}),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName={instance!r})
        f.instantiate(loggingOn=True)
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode(); f.exitInitializationMode()
        """
    )
    return head + textwrap.dedent(body)


def test_exception_in_do_step_is_fatal(probe_fmu, tmp_path):
    """A Python exception in a pythonfmu callback -> fmi2Fatal (documented)."""
    code = _fmpy_script(
        probe_fmu,
        "p",
        """
        f.doStep(0.0, 0.001)
        f.setReal([0], [1.0])
        try:
            f.doStep(0.001, 0.001)
            print('STATUS 0')
        except FMICallException as e:
            print('STATUS', e.status)
        """,
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert f"STATUS {fmi2Fatal}" in r.stdout, r.stdout + r.stderr
    assert "probe raised at t=0.001" in r.stdout


# --------------------------------------------------------------------------
# FMI calls on instances
# --------------------------------------------------------------------------


def test_reset_restores_start_values(lag_dir, lag_md, fmu_instance):
    inst = fmu_instance((lag_dir, lag_md)).init(T=0.2, K=3.0)
    first = inst.run(0, 20, "y", u=0.7)
    inst.fmu.reset()
    assert inst.fmu.getReal([0, 1, 2, 3]) == [0.0, 0.0, T0, K0]
    inst.init(T=0.2, K=3.0)
    assert inst.run(0, 20, "y", u=0.7) == first
    inst.close()


def test_fmu_state_roundtrip_is_exact(lag_dir, lag_md, fmu_instance):
    inst = fmu_instance((lag_dir, lag_md)).init(T=0.03)
    inst.run(0, 50, "y", u=1.0)
    state = inst.fmu.getFMUstate()
    serialized = inst.fmu.serializeFMUstate(state)
    ref = inst.run(50, 30, "y", u=-0.4)
    inst.run(80, 7, "y", u=5.0)  # move on, then rewind
    inst.fmu.setFMUstate(state)
    assert inst.run(50, 30, "y", u=-0.4) == ref
    restored = inst.fmu.deSerializeFMUstate(serialized)
    inst.fmu.setFMUstate(restored)
    assert inst.run(50, 30, "y", u=-0.4) == ref
    # the communication-point bookkeeping is part of the state: rewinding to
    # t=0.05 and continuing at t=0.08 is a gap
    inst.fmu.setFMUstate(state)
    with pytest.raises(FMICallException) as exc:
        inst.step(0.08)
    assert exc.value.status == fmi2Discard
    inst.fmu.freeFMUstate(state)
    inst.fmu.freeFMUstate(restored)
    inst.close()


def test_two_instances_are_independent(lag_dir, lag_md, fmu_instance):
    a = fmu_instance((lag_dir, lag_md), "a").init(T=0.01, K=1.0)
    b = fmu_instance((lag_dir, lag_md), "b").init(T=0.1, K=-2.0)
    ya, yb = [], []
    for k in range(100):  # interleaved stepping
        ya += a.run(k, 1, "y", u=1.0)
        yb += b.run(k, 1, "y", u=1.0)
    t = (np.arange(100) + 1) * H
    np.testing.assert_allclose(ya, lag_analytic(t, 0.01, 1.0), atol=1e-12)
    np.testing.assert_allclose(yb, lag_analytic(t, 0.1, -2.0), atol=1e-12)
    a.close()
    b.close()


def _expect_discard(inst, t, h):
    with pytest.raises(FMICallException) as exc:
        inst.step(t, h)
    assert exc.value.status == fmi2Discard
    return inst.messages[-1]


def test_bad_step_size_is_discarded_and_logged(lag_dir, lag_md, fmu_instance):
    inst = fmu_instance((lag_dir, lag_md), "bad").init()
    status, category, msg = _expect_discard(inst, 0.0, 0.002)
    assert status == fmi2Discard and category == "logStatusDiscard"
    assert "communicationStepSize=0.002" in msg and "t=0.0" in msg and "bad" in msg
    assert inst.get("y")[0] == 0.0  # state did not advance
    # pythonfmu reports the discarded step as the last successful time
    assert inst.fmu.getRealStatus(2) == 0.0  # fmi2LastSuccessfulTime
    inst.close()  # terminate + free still work


def test_gap_in_communication_points_is_discarded(lag_dir, lag_md, fmu_instance):
    inst = fmu_instance((lag_dir, lag_md), "gap").init()
    inst.run(0, 3, "y", u=1.0)
    _, _, msg = _expect_discard(inst, 0.004, H)  # 0.003 skipped
    assert "currentCommunicationPoint=0.004" in msg and "t=0.003" in msg
    # pythonfmu reports the discarded step's start, not the end of the last good step
    assert inst.fmu.getRealStatus(2) == 0.004
    _expect_discard(inst, 0.002, H)  # overlap too
    inst.run(3, 2, "y", u=1.0)  # the correct point still works
    inst.close()


def test_first_step_must_start_at_start_time(lag_dir, lag_md, fmu_instance):
    """pythonfmu 0.7.0 calls Fmi2Slave.setup_experiment(start_time, ...) (from
    fmi2EnterInitializationMode), so the slave knows the first communication point."""
    inst = fmu_instance((lag_dir, lag_md), "late").init(start_time=1.0)
    _, _, msg = _expect_discard(inst, 0.0, H)
    assert "t=1.0" in msg
    inst.fmu.setReal([VR["u"]], [1.0])
    inst.step(1.0)
    inst.step(1.001)
    assert inst.get("y")[0] == pytest.approx(lag_analytic(0.002), abs=1e-15)
    inst.close()


def test_nan_input_is_discarded_and_logged(lag_dir, lag_md, fmu_instance):
    inst = fmu_instance((lag_dir, lag_md), "nan").init()
    inst.run(0, 2, "y", u=1.0)
    y = inst.get("y")[0]
    inst.fmu.setReal([VR["u"]], [math.nan])
    _, _, msg = _expect_discard(inst, 0.002, H)
    assert "u=nan" in msg and "t=0.002" in msg
    assert inst.get("y")[0] == y
    inst.fmu.setReal([VR["u"]], [1.0])
    inst.run(2, 1, "y", u=1.0)
    inst.close()


def test_percent_in_log_message_is_escaped(lag_fmu, tmp_path):
    """The instance name ends up in the log message; pythonfmu passes messages
    as printf format strings, so fmi_log escapes '%' (a bare '%s' segfaults
    fmpy's formatting logger)."""
    code = _fmpy_script(
        lag_fmu,
        "p%s%d%n",
        """
        try:
            f.doStep(0.0, 0.002)
        except FMICallException as e:
            print('STATUS', e.status)
        f.terminate()
        # free the instance but keep the library, and end without interpreter
        # finalization, as the emla-cosim command does (docs/cosim.md, "FMU libraries in
        # one process"): pythonfmu's teardown at exit intermittently corrupts the heap
        f.fmi2FreeInstance(f.component)
        import os, sys
        sys.stdout.flush()
        os._exit(0)
        """,
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"STATUS {fmi2Discard}" in r.stdout
    assert "[DISCARD] p%s%d%n: communicationStepSize=0.002" in r.stdout


def test_logging_off_passes_only_error_messages(lag_dir, lag_md, fmu_instance, fmu_bridge):
    """With loggingOn=false the host's logger gets no Discard (or lower) message; the
    patched bridge (patch 0008) still passes Error and Fatal ones, pythonfmu's stock
    bridge none."""
    inst = fmu_instance((lag_dir, lag_md), "quiet", logging_on=False).init()
    with pytest.raises(FMICallException):
        inst.step(0.0, 0.002)  # the lag FMU refuses it with a Discard message
    assert inst.messages == []
    inst.close()
    ctrl = fmu_instance("DrsBlfController", "quiet", logging_on=False)
    if fmu_bridge == "patched":
        with pytest.raises(FMICallException):
            ctrl.init(rho_1=0.0)  # refused at fmi2ExitInitializationMode: an Error
        ((status, category, msg),) = ctrl.messages
        assert status == 3 and category == "logStatusError"  # fmi2Error
        assert "rho_1=0.0 must be > 0" in msg
    else:
        ctrl.init(rho_1=0.0)
        assert ctrl.messages == []
    ctrl.close()


def test_ok_steps_return_ok(lag_dir, lag_md, fmu_instance):
    inst = fmu_instance((lag_dir, lag_md)).init()
    status = inst.fmu.fmi2DoStep(inst.fmu.component, 0.0, H, 1)
    assert status == fmi2OK
    inst.close()


# --------------------------------------------------------------------------
# native host (ecos CLI, C++)
# --------------------------------------------------------------------------


def _skip_or_fail(reason: str) -> None:
    """Skip on a developer machine without the host; in CI (.ci/run installs it) fail."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.mark.slow
def test_native_host_matches_fmpy(lag_fmu, tmp_path, native_tool):
    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        _skip_or_fail(
            f"native FMI host (ecos from PyPI ecospy + Debian libtbb12) unavailable: {exc}"
        )
    # piecewise-constant input on the 1 ms grid
    t = np.arange(201) * H
    u = np.where(t < 0.05, 1.0, np.where(t < 0.12, -0.5, 0.25))
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "u"])
        w.writerows((repr(float(a)), repr(float(b))) for a, b in zip(t, u, strict=True))
    out = tmp_path / "native.csv"
    run_native.run(lag_fmu, inp, out, stop_time=0.2, params={"T": 0.03, "K": 1.5})
    nat = np.genfromtxt(out, delimiter=",", names=True)

    ref = simulate_fmu(
        str(lag_fmu),
        stop_time=0.2,
        output_interval=H,
        input=np.genfromtxt(inp, delimiter=",", names=True),
        start_values={"T": 0.03, "K": 1.5},
        output=["y", "u"],
    )
    assert len(nat) == len(ref) == 201
    np.testing.assert_allclose(nat["time"], ref["time"], atol=1e-12)
    # ecos 0.7.2 prints values with 6 decimals
    np.testing.assert_allclose(nat["y"], ref["y"], rtol=0, atol=5.1e-7)
    np.testing.assert_allclose(nat["T"], 0.03, atol=5.1e-7)
    assert abs(ref["y"]).max() > 0.5  # the comparison is not trivial


@pytest.mark.slow
def test_libcosim_host_matches_fmpy_exactly(lag_fmu, tmp_path):
    """Second independent host: libcosim (C++, FMI Library) from PyPI libcosimpy,
    run in a subprocess; full double precision, so the match must be exact."""
    script = REPO / "tools" / "native_host" / "run_libcosim.py"
    inst = subprocess.run(
        [sys.executable, "-c", f"import runpy; runpy.run_path({str(script)!r})['install']()"],
        capture_output=True,
        text=True,
    )
    if inst.returncode != 0:
        _skip_or_fail(f"libcosimpy (PyPI) cannot be installed: {inst.stderr.strip()[-500:]}")
    t = np.arange(151) * H
    u = np.where(t < 0.04, 0.5, -1.0) + np.where(t >= 0.1, 3.0, 0.0)
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "u"])
        w.writerows((repr(float(a)), repr(float(b))) for a, b in zip(t, u, strict=True))
    out = tmp_path / "libcosim.csv"
    r = subprocess.run(
        [
            sys.executable,
            str(script),
            str(lag_fmu),
            "-i",
            str(inp),
            "-o",
            str(out),
            "--stop-time",
            "0.15",
            "--param",
            "T=0.015",
            "--param",
            "K=-0.8",
        ],  # fmt: skip
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    lc = np.genfromtxt(out, delimiter=",", names=True)
    ref = simulate_fmu(
        str(lag_fmu),
        stop_time=0.15,
        output_interval=H,
        input=np.genfromtxt(inp, delimiter=",", names=True),
        start_values={"T": 0.015, "K": -0.8},
        output=["y"],
    )
    assert len(lc) == 150
    np.testing.assert_allclose(lc["time"], ref["time"][1:], atol=1e-12)
    np.testing.assert_array_equal(lc["y"], ref["y"][1:])


@pytest.mark.slow
def test_native_host_fails_on_discarded_step(lag_fmu, tmp_path, native_tool):
    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"native FMI host unavailable: {exc}")
    inp = tmp_path / "in.csv"
    inp.write_text("time,u\n0.0,1.0\n0.01,1.0\n")
    with pytest.raises(run_native.NativeHostError) as exc:
        run_native.run(lag_fmu, inp, tmp_path / "out.csv", stop_time=0.01, step=0.002)
    assert "communicationStepSize=0.002" in str(exc.value)


@pytest.mark.slow
def test_native_host_needs_libpython_preload(lag_fmu, native_tool):
    run_native = native_tool("run_native")
    assert run_native.libpython().name.startswith("libpython3")
    env = run_native.host_env()
    assert str(run_native.libpython()) in env["LD_PRELOAD"]
    assert os.path.isfile(run_native.libpython())


def test_value_reference_list_plans_stay_bounded_and_exact(tmp_path):
    """The adapters cache a fast-path plan per value-reference list a host uses; a host
    sending ever new lists (here: 400 random subsets, inputs, outputs and parameters
    mixed) gets the same values as one-by-one reads, and the caches stay bounded."""
    import random

    from fmu_src import access
    from fmu_src.drs_blf_fmu import DrsBlfController

    s = DrsBlfController(instance_name="c", resources=str(tmp_path))
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    vr = {v.name: k for k, v in s.vars.items()}
    reals = [k for k, v in s.vars.items() if type(v).__name__ == "Real"]
    inputs = [vr[n] for n in ("x_ref", "v_ref", "x", "v", "i_q", "i_d")]
    rng = random.Random(2)
    for k in range(400):
        values = [
            0.05,
            0.0,
            0.05 + rng.gauss(0, 0.002),
            rng.gauss(0, 0.01),
            rng.gauss(0, 5),
            rng.gauss(0, 2),
        ]
        order = rng.sample(range(6), rng.randint(1, 6))
        s.set_real([inputs[i] for i in order], [values[i] for i in order])
        subset = rng.sample(reals, rng.randint(1, len(reals)))
        got = s.get_real(subset)
        assert got == [s.get_real([r])[0] for r in subset]
        assert s.do_step(k * 1e-3, 1e-3)
    assert len(s._get_plans) <= access._MAX_PLANS
    assert len(s._set_plans) <= access._MAX_PLANS


@pytest.mark.parametrize("start", [0.0, 12.345])
def test_communication_points_counted_or_accumulated_are_accepted(tmp_path, start):
    """doStep's fast path accepts t_k = t0 + k h exactly and the end of the previous step
    exactly; a host accumulating t += h (drifting from k h) goes through the tolerant
    check and is accepted too; a gap is refused (Discard) and the right point still works."""
    from fmu_src.quintic_trajectory_fmu import QuinticTrajectory

    def fresh():
        s = QuinticTrajectory(instance_name="q", resources=str(tmp_path))
        s.setup_experiment(start)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        return s

    h = 1e-3
    counted, accumulated = fresh(), fresh()
    t = start
    for k in range(5000):
        assert counted.do_step(start + k * h, h)
        assert accumulated.do_step(t, h)
        t += h
    assert counted.x_ref == accumulated.x_ref
    assert not counted.do_step(start + 5001 * h, h)  # a gap of one step
    assert counted.do_step(start + 5000 * h, h)


def test_generated_accessors_equal_their_readable_forms():
    """fmu_src.accessors: the generated reader and writer give what attrgetter and setattr
    give, for plain, dotted and indexed specs; names and indices are checked first."""
    from types import SimpleNamespace

    from fmu_src import accessors as A

    def obj():
        return SimpleNamespace(a=1.5, b=[0.25, -2.0, 7.0], c=SimpleNamespace(d=3.0), e=-0.0)

    specs = [("a", None), ("b", 2), ("c.d", None), ("b", 0), ("e", None)]
    o = obj()
    assert A.reader(specs)(o) == A.plain_reader(specs)(o) == [1.5, 7.0, 3.0, 0.25, -0.0]
    for names, values in ((("a", "e"), (4.0, float("nan"))), (("a",), (1e308,))):
        p, q = obj(), obj()
        A.writer(names)(p, values)
        A.plain_writer(names)(q, values)
        assert repr(vars(p)) == repr(vars(q))
    for bad in ((("a b", None),), (("a", "1"),), (("a", True),), (("__import__('os')", None),)):
        with pytest.raises(ValueError, match="not an"):
            A.reader(list(bad))
    with pytest.raises(ValueError, match="not an attribute path"):
        A.writer(("a;b",))
    with pytest.raises(ValueError):  # a wrong number of values: both refuse
        A.writer(("a", "e"))(obj(), (1.0,))
    with pytest.raises(ValueError):
        A.plain_writer(("a", "e"))(obj(), (1.0,))


def test_calls_after_a_fatal_error_get_fatal_not_a_crash(probe_fmu, tmp_path, fmu_bridge):
    """With the patched binary (fmu_build/pythonfmu_export, patch 0005), every call on an
    instance after its fmi2Fatal gets fmi2Fatal with a message, 100 times, and the process
    exits 0.  pythonfmu's stock binary released the instance's objects without clearing
    its pointers: such calls were a use-after-free (the host segfaulted)."""
    if fmu_bridge != "patched":
        pytest.skip("the FMUs carry pythonfmu's stock binary (no C++ compiler here)")
    code = _fmpy_script(
        probe_fmu,
        "p",
        """
        f.doStep(0.0, 0.001)
        f.setReal([0], [1.0])
        statuses = set()
        for call in [lambda: f.doStep(0.001, 0.001)] + 100 * [
                lambda: f.getReal([0]), lambda: f.setReal([0], [2.0]),
                lambda: f.doStep(0.001, 0.001), lambda: f.terminate()]:
            try:
                call()
                statuses.add(0)
            except FMICallException as e:
                statuses.add(e.status)
        f.fmi2FreeInstance(f.component)
        print('STATUSES', sorted(statuses))
        """,
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"STATUSES [{fmi2Fatal}]" in r.stdout, r.stdout + r.stderr
    assert "the instance was lost in an earlier fatal error" in r.stdout + r.stderr
