"""The adapters' compiled hot path (``fmu_src/hot_path.py`` compiled by
``fmu_build.compiled``) against the same file interpreted: every FMU carries it, the
guarded import falls back (and ``compiled`` makes a missing form an error), and closed
loops through the FMUs -- both interfaces, the DRS-BLF and the PID, the load step, every
recorded channel -- give the same recording to the last bit with either form, as do the
refusals of a careless host (a non-finite input, a changed step, a point off the grid,
an unknown value reference, a step after terminate).  Each form runs in its own process:
the adapters' base class is chosen when ``fmu_src.base`` is first imported."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import load_compiled_form

import fmu_src.base as base
from fmu_build import compiled as build
from fmu_src import hot_path

REPO = Path(__file__).resolve().parents[1]
MODULE = "fmu_src._hot_path_compiled"


@pytest.fixture(scope="module")
def compiled():
    """The compiled hot path, loaded from the build's binary (not through
    ``hot_path_module``)."""
    return load_compiled_form(MODULE, "the compiled hot path")


def test_the_compiled_module_is_compiled_from_this_source(compiled):
    assert compiled.__file__.endswith("_hot_path_compiled.abi3.so")
    with open(hot_path.__file__, "rb") as fh:
        assert compiled.SOURCE_SHA256 == hashlib.sha256(fh.read()).hexdigest()
    # an extension type: the bookkeeping is C fields (descriptors on the type), the
    # interpreted class keeps it in the instance's dictionary
    assert type(compiled.HotPath.__dict__["_n"]).__name__ == "getset_descriptor"
    assert "_n" not in hot_path.HotPath.__dict__


def test_every_fmu_carries_the_compiled_hot_path(compiled, fmu_dir):
    want = Path(compiled.__file__).read_bytes()
    for fmu in sorted(fmu_dir.glob("*.fmu")):
        with zipfile.ZipFile(fmu) as zf:
            assert zf.read("resources/fmu_src/_hot_path_compiled.abi3.so") == want, fmu.name


def test_the_hot_path_falls_back_on_any_import_error(monkeypatch, unimportable):
    unimportable("fmu_src", "_hot_path_compiled", "libm.so.6: version `GLIBC_9.99' not found")
    monkeypatch.delenv(base.HOT_PATH_ENV, raising=False)
    module, kind = base.hot_path_module()
    assert module is hot_path
    assert kind == ("interpreted (no compiled hot path: libm.so.6: version `GLIBC_9.99' not found)")
    monkeypatch.setenv(base.HOT_PATH_ENV, "compiled")
    with pytest.raises(ImportError, match="EMLA_COSIM_HOT_PATH=compiled: no compiled hot path"):
        base.hot_path_module()


def test_a_compiled_hot_path_of_another_source_is_not_used(compiled, monkeypatch):
    monkeypatch.setitem(sys.modules, MODULE, compiled)
    monkeypatch.delenv(base.HOT_PATH_ENV, raising=False)
    assert base.hot_path_module() == (compiled, "compiled")
    monkeypatch.setattr(base, "_HOT_PATH_SHA256", "0" * 64)
    module, kind = base.hot_path_module()
    assert module is hot_path
    assert kind.startswith("interpreted (the compiled hot path ")
    assert kind.endswith("is of another fmu_src/hot_path.py)")


def test_a_bad_hot_path_choice_is_refused(monkeypatch):
    monkeypatch.setenv(base.HOT_PATH_ENV, "fastest")
    with pytest.raises(ValueError, match="EMLA_COSIM_HOT_PATH='fastest' is not one of"):
        base.hot_path_module()


_INF = float("inf")


@pytest.mark.parametrize(
    ("values", "finite"),
    [
        ([], True),
        ([20.0, 1.0, 100.0], True),
        ([1e308, 1e308, -0.0], True),  # finite, though their sum overflows
        ([0, 3], True),  # integers, as a host may pass them
        ([1.0, float("nan"), 2.0], False),
        ([_INF], False),
        ([-_INF, 0.0], False),
    ],
)
def test_all_finite_is_the_same_in_either_form(compiled, values, finite):
    """fmi2SetReal's check of a written list (a non-finite value flags the scan that
    names it at doStep): the same verdict compiled and interpreted."""
    assert hot_path.all_finite(values) is finite
    assert compiled.all_finite(values) is finite


def test_all_finite_refuses_what_is_not_a_number_in_either_form(compiled):
    for form in (hot_path, compiled):
        with pytest.raises(TypeError):
            form.all_finite([1.0, "2.0"])


def test_no_compiler_is_said_in_one_line(monkeypatch, capsys):
    monkeypatch.setattr(build, "compiler", lambda: ({}, "no C compiler found (cc, gcc)"))
    monkeypatch.setattr(build, "_said_fallback", set())
    assert build.compiled_module(MODULE) is None
    assert capsys.readouterr().err == (
        "build_fmu: no C compiler found (cc, gcc): the FMU adapters run their interpreted "
        'hot path instead of the compiled one (docs/fmi-build.md, "The compiled hot path")\n'
    )


# one process per form: the loops, then a careless host's calls on a plant FMU
_RUN = """
import json, sys
import numpy as np
sys.path.insert(0, "tests")
from conftest import FmuInstance
from fmpy import extract, read_model_description
from cosim.engine.master import Master
from cosim.experiment.loads import make_load
from cosim.experiment.runner import record_channels
from cosim.experiment.scenario import load_scenario

fmu_dir, out = sys.argv[1], sys.argv[2]
arrays, said = {}, {}
for interface, controller in (("voltage", "drs-blf"), ("torque", "drs-blf"), ("torque", "pid")):
    scn = load_scenario("scenarios/short.toml", interface=interface)
    scn.load = make_load({"kind": "step", "time": 1.5, "value": 8000.0}, "load")  # in the 3 s
    record = record_channels(controller, scn.interface)
    with Master(scn.system(fmu_dir, controller), record=record) as m:
        rec = m.run(3.0)
    for name in rec.names:
        arrays[f"{interface}/{controller}/{name}"] = rec[name]
fmu = fmu_dir + "/EmlaPlant.fmu"
inst = FmuInstance(extract(fmu), read_model_description(fmu), "plant")
vr = {v.name: v.valueReference for v in inst.md.modelVariables}
calls = []

def call(what, f, *a, **k):
    try:
        calls.append([what, repr(f(*a, **k))])
    except Exception as exc:
        calls.append([what, type(exc).__name__, str(exc)])

inst.init()
for k in range(3):
    call("set", inst.fmu.setReal, [vr["u_q"], vr["u_d"], vr["F_L"]], [20.0, 1.0, 100.0])
    call("step", inst.step, k * 1e-3)
    call("get", inst.get, "x", "v", "i_q", "tau_m")
call("nan", inst.fmu.setReal, [vr["u_q"], vr["u_d"], vr["F_L"]], [float("nan"), 1.0, 0.0])
call("step nan", inst.step, 3e-3)
call("fix", inst.fmu.setReal, [vr["u_q"], vr["u_d"], vr["F_L"]], [20.0, 1.0, 0.0])
call("step h", inst.step, 3e-3, 2e-3)
call("off grid", inst.step, 3.5e-3)
call("step", inst.step, 3e-3)
call("unknown vr", inst.fmu.getReal, [99999])
call("integer", inst.get, "drive_limited")
inst.fmu.terminate()
call("after terminate", inst.fmu.doStep, 4e-3, 1e-3)
base = sys.modules["fmu_src.base"]
np.savez(out, **arrays)
print(json.dumps({"kind": base.HOT_PATH_KIND, "calls": calls,
                  "messages": [list(m) for m in inst.messages]}))
"""


@pytest.mark.slow
def test_closed_loops_and_refusals_are_the_same_with_either_form(compiled, fmu_dir, tmp_path):
    script = tmp_path / "run.py"
    script.write_text(_RUN)
    runs = {}
    for choice in ("compiled", "interpreted"):
        out = tmp_path / f"{choice}.npz"
        env = {k: v for k, v in os.environ.items() if not k.startswith("EMLA_COSIM_")}
        r = subprocess.run(
            [sys.executable, str(script), str(fmu_dir), str(out)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
            env={**env, base.HOT_PATH_ENV: choice},
        )
        assert r.returncode == 0, r.stderr[-3000:]
        said = json.loads(r.stdout.strip().splitlines()[-1])
        with np.load(out) as z:
            runs[choice] = (said, {name: z[name] for name in z.files})
    (fast, a), (slow, b) = runs["compiled"], runs["interpreted"]
    assert fast["kind"] == "compiled"
    assert slow["kind"] == "interpreted (EMLA_COSIM_HOT_PATH=interpreted)"
    assert sorted(a) == sorted(b) and len(a) > 60
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
        assert a[name].dtype == b[name].dtype, name
    assert np.ptp(a["torque/pid/plant.F_L"]) == 8000.0  # the load step was applied
    assert fast["calls"] == slow["calls"]
    assert fast["messages"] == slow["messages"]
    said = " ".join(m for _, _, m in fast["messages"])
    for refusal in (
        "non-finite input u_q=nan",
        "differs from the step of this run",
        "currentCommunicationPoint=0.0035",
        "unknown value reference 99999",
        "after fmi2Terminate refused",
    ):
        assert refusal in said, refusal
