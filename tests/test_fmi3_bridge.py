"""pythonfmu3's FMI 3.0 binary, checked for the defects the FMI 2.0 binary's patches fix
(docs/fmi3.md, "The FMI 3.0 binary"): built from pythonfmu3's hashed sdist with the
project's patches, the FMI 3.0 FMUs take a resource path with escapes, get the start
time, return fmi3Error for a refused call and stay usable, a process that used them
exits cleanly, and a native host without a preloaded libpython runs them as it runs the
FMI 2.0 ones."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from helpers_fmi3 import build_fmi3

pytest.importorskip("pythonfmu3")

from fmu_build import bridge3  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def patched3():
    binary = bridge3.fmi3_binary("patched")
    if binary.kind != "patched":
        pytest.skip("no C++ toolchain or no pythonfmu3 source: the FMUs carry the stock binary")
    return binary


@pytest.fixture(scope="module")
def fmu3_dir(patched3, tmp_path_factory):
    return build_fmi3(tmp_path_factory.mktemp("fmus3"), "patched")


def test_the_binary_is_built_from_the_hashed_sdist_with_every_patch(patched3):
    record = json.loads((patched3.path.parent / "build.json").read_text())
    assert record["sdist_sha256"] == bridge3.SDIST3_SHA256
    assert record["patches"] == [p.name for p in bridge3.patches(bridge3.SOURCE3)]
    assert len(record["patches"]) == 5
    assert patched3.read() != bridge3.stock_binary3().read_bytes()


def test_the_binary_has_no_undefined_python_symbol(patched3):
    """pythonfmu3's binary left 39 Python symbols undefined: a native host that binds at
    load time could not load it (patch 0005)."""
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm (binutils)")

    def undefined(path):
        out = subprocess.run(
            [nm, "-D", "--undefined-only", str(path)], capture_output=True, text=True
        )
        return [ln.split()[-1] for ln in out.stdout.splitlines() if " Py" in ln or " _Py" in ln]

    assert len(undefined(bridge3.stock_binary3())) > 30
    assert undefined(patched3.path) == []


#: one instance of the trajectory FMU from a folder: argv[1] FMU, argv[2] folder
PROBE = textwrap.dedent(
    """
    import os, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave
    fmu, folder = sys.argv[1], sys.argv[2]
    md = read_model_description(fmu)
    os.makedirs(folder)
    s = FMU3Slave(guid=md.guid, unzipDirectory=extract(fmu, folder),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="t")
    s.instantiate()
    s.enterInitializationMode(); s.exitInitializationMode(); s.doStep(0.0, 0.001)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    print(s.getFloat64([vr["x_ref"]])[0])
    s.terminate(); s.freeInstance()
    """
)


@pytest.mark.parametrize("folder", ["a%20b", "sp ace", "p%41q", "caf\u00e9 #1"])
def test_a_resource_path_with_escapes(fmu3_dir, tmp_path, folder):
    """pythonfmu3's binary replaced every %20 of the path with a space: a folder called
    a%20b crashed the host (SIGSEGV) or hung it (patch 0002)."""
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            PROBE,
            str(fmu3_dir / "QuinticTrajectory.fmu"),
            str(tmp_path / folder),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert float(r.stdout.split()[-1]) == 0.05


def _instance(fmu: Path, folder: Path):
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(fmu))
    messages: list = []
    s = FMU3Slave(
        guid=md.guid,
        unzipDirectory=extract(str(fmu), str(folder)),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="x",
    )
    s.instantiate(logMessage=lambda env, status, cat, msg: messages.append((status, msg)))
    return s, {v.name: v.valueReference for v in md.modelVariables}, messages


def test_the_start_time_reaches_the_fmu(fmu_dir, fmu3_dir, tmp_path):
    """fmi3EnterInitializationMode ignored its startTime (patch 0003): the trajectory ran
    from t = 0."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    s, vr, _ = _instance(fmu3_dir / "QuinticTrajectory.fmu", tmp_path / "3")
    s.enterInitializationMode(startTime=5.0)
    s.exitInitializationMode()
    s.doStep(5.0, 0.001)
    got = s.getFloat64([vr["x_ref"], vr["v_ref"], vr["time"]])
    md = read_model_description(str(fmu_dir / "QuinticTrajectory.fmu"))
    s2 = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(fmu_dir / "QuinticTrajectory.fmu"), str(tmp_path / "2")),
        modelIdentifier="QuinticTrajectory",
        instanceName="y",
    )
    s2.instantiate()
    s2.setupExperiment(startTime=5.0)
    s2.enterInitializationMode()
    s2.exitInitializationMode()
    s2.doStep(5.0, 0.001)
    vr2 = {v.name: v.valueReference for v in md.modelVariables}
    assert got[:2] == s2.getReal([vr2["x_ref"], vr2["v_ref"]])
    assert got[2] == 5.0 + 0.001
    for inst in (s, s2):
        inst.terminate()
        inst.freeInstance()


def test_a_refused_parameter_returns_fmi3error_and_the_instance_stays_usable(fmu3_dir, tmp_path):
    """Without patch 0004 fmi3ExitInitializationMode returned fmi3OK for a parameter the
    plant refuses (only the message said so)."""
    from fmpy.fmi1 import FMICallException

    s, vr, messages = _instance(fmu3_dir / "EmlaPlant.fmu", tmp_path / "p")
    s.enterInitializationMode()
    s.setFloat64([vr["x0"]], [float("nan")])
    with pytest.raises(FMICallException) as exc:
        s.exitInitializationMode()
    assert exc.value.status == 3
    why = b"non-finite parameter x0=nan (fmi3ExitInitializationMode"
    assert any(st == 3 and why in m for st, m in messages), messages
    with pytest.raises(FMICallException) as exc:  # a write of an output: fmi3Error
        s.setFloat64([vr["x_true"]], [1.0])
    assert exc.value.status == 3
    with pytest.raises(FMICallException) as exc:  # every doStep refused: fmi3Discard
        s.doStep(0.0, 0.001)
    assert exc.value.status == 2
    assert math.isnan(s.getFloat64([vr["x0"]])[0])  # it still answers
    s.terminate()
    s.freeInstance()


#: what a user's script does with the FMI 3.0 FMUs, then exits (argv[1]: their folder)
ONE_PROCESS = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from fmpy import read_model_description, simulate_fmu
    for fmu in sorted(Path(sys.argv[1]).glob("*.fmu")):
        simulate_fmu(str(fmu), stop_time=0.1)
        simulate_fmu(str(fmu), step_size=0.002, stop_time=0.1, output_interval=0.002)
        md = read_model_description(str(fmu))
        par = next(v for v in md.modelVariables if v.causality == "parameter")
        bad = {"Float64": float("nan"), "Int32": -1, "String": "not a value"}[par.type]
        try:
            simulate_fmu(str(fmu), stop_time=0.01, start_values={par.name: bad})
        except Exception:
            pass
    """
)


@pytest.mark.slow
def test_repeated_one_process_runs_exit_cleanly(fmu3_dir):
    """The exit abort of pythonfmu3's binary ("corrupted double-linked list", SIGABRT: 4
    of 70 runs with its prebuilt binary, 0 of 100 with the patched one, docs/fmi3.md)."""
    codes = [
        subprocess.run(
            [sys.executable, "-c", ONE_PROCESS, str(fmu3_dir)], capture_output=True, timeout=300
        ).returncode
        for _ in range(4)
    ]
    assert codes == [0] * 4


def _ecos_csv(ecos: Path, fmu: Path, out: Path, env: dict) -> subprocess.CompletedProcess:
    out.mkdir()
    return subprocess.run(
        [str(ecos), "simulate", "--path", str(fmu), "--stopTime", "0.5", "--stepSize", "0.001"],
        cwd=out,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow
def test_ecos_runs_the_fmi3_plant_as_the_fmi2_one_without_ld_preload(
    fmu_dir, fmu3_dir, native_tool, tmp_path
):
    """ecos 0.7.2 (fmi4c) takes FMI 3.0: with no libpython preloaded (pythonfmu3's binary
    crashed it, SIGSEGV) the plant's columns equal the FMI 2.0 plant's (6 decimals)."""
    run_native = native_tool("run_native")
    try:
        ecos = run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"native FMI host unavailable: {exc}")
    env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"}
    tables = []
    for name, folder in (("3", fmu3_dir), ("2", fmu_dir)):
        r = _ecos_csv(ecos, folder / "EmlaPlant.fmu", tmp_path / name, env)
        assert r.returncode == 0, r.stderr[-2000:]
        with open(tmp_path / name / "EmlaPlant.csv") as fh:
            rows = list(csv.reader(fh, skipinitialspace=True))
        tables.append({h: [row[i] for row in rows[1:]] for i, h in enumerate(rows[0])})
    t3, t2 = tables
    common = [k for k in t2 if k in t3]
    assert len(common) > 70 and len(t3["time"]) == 500
    assert {k: t3[k] for k in common} == {k: t2[k] for k in common}


def test_fmu_state_rewinds_exactly_also_serialized(fmu3_dir, tmp_path):
    """canGetAndSetFMUState / canSerializeFMUState: the FMI 2.0 FMUs' state, through FMI 3.0."""
    s, vr, _ = _instance(fmu3_dir / "EmlaPlant.fmu", tmp_path / "s")
    s.enterInitializationMode()
    s.exitInitializationMode()
    out = [vr[n] for n in ("x_true", "v_true", "i_q", "time")]
    s.setFloat64([vr["u_q"]], [20.0])
    for k in range(50):
        s.doStep(k * 0.001, 0.001)
    state = s.getFMUState()
    blob = s.serializeFMUState(state)
    for k in range(50, 100):
        s.doStep(k * 0.001, 0.001)
    first = s.getFloat64(out)
    for restored in (state, s.deserializeFMUState(blob)):
        s.setFMUState(restored)
        for k in range(50, 100):
            s.doStep(k * 0.001, 0.001)
        assert s.getFloat64(out) == first
    assert first[3] == 0.1
    s.terminate()
    s.freeInstance()


def test_a_message_with_percent_reaches_the_host_as_it_is(fmu3_dir, tmp_path):
    """FMI 3.0's logger takes the message as text: no %% escaping (FMI 2.0's is a format)."""
    s, vr, messages = _instance(fmu3_dir / "QuinticTrajectory.fmu", tmp_path / "m")
    s.enterInitializationMode()
    s.setString([vr["waypoints"]], ["0:0 %s 100%"])
    with pytest.raises(Exception):  # noqa: B017 - fmpy's FMICallException, status Error
        s.exitInitializationMode()
    text = b" ".join(m for _, m in messages)
    assert b"'0:0 %s 100%'" in text and b"%%" not in text
    s.terminate()
    s.freeInstance()
