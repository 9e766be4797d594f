"""FMI status of misuse (docs/fmi-build.md, "Misuse: what a host gets back").

Each product FMU is driven in a fresh Python process through fmpy's raw FMI calls:
unknown value references, the wrong type, an output or a constant written, corrupt and
foreign serialized states, a hand-made state, and calls out of order (setup/initialization
twice, doStep after fmi2Terminate), each repeated 100 times.  Every call must come back
without fmi2Fatal, log an fmi2Error message naming the call and the value, leave the
instance working (the same outputs, bit for bit, as an instance that saw no misuse) and
leave the host process alive.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from emla_spec.registry import MODELS

REPEATS = 100

SCRIPT = textwrap.dedent(
    r"""
    import ctypes, json, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, defaultCallbacks, fmi2Byte, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE, fmi2FMUstate, fmi2Integer, fmi2Real,
                           fmi2ValueReference)

    path, foreign_path, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
    messages = []

    def log(env, name, status, category, message):
        messages.append((status, message.decode()))

    logger = fmi2CallbackLoggerTYPE(log)
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = logger
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory

    def load(p, name):
        md = read_model_description(p)
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(p), instanceName=name,
                      modelIdentifier=md.coSimulation.modelIdentifier)
        f.instantiate(callbacks=callbacks, loggingOn=True)
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        return md, f

    def status(call, *args):
        try:
            return call(*args)
        except FMICallException as exc:
            return exc.status

    md, f = load(path, "m")
    _, clean = load(path, "clean")
    _, other = load(foreign_path, "other")
    by_type = {}
    for v in md.modelVariables:
        by_type.setdefault(v.type, []).append(v)
    real_out = [v.valueReference for v in md.modelVariables
                if v.type == "Real" and v.causality == "output"]
    real_in = [v.valueReference for v in md.modelVariables
               if v.type == "Real" and v.causality == "input"]
    unknown = max(v.valueReference for v in md.modelVariables) + 1000
    other_type = [v.valueReference for v in md.modelVariables if v.type != "Real"]
    foreign = other.serializeFMUstate(other.getFMUstate())
    c = f.component

    def vrs(*refs):
        return (fmi2ValueReference * len(refs))(*refs)

    def deserialize_and_set(data):
        state = fmi2FMUstate()
        buf = (fmi2Byte * len(data)).from_buffer_copy(data)
        s1 = status(f.fmi2DeSerializeFMUstate, c, buf, len(data), ctypes.byref(state))
        s2 = status(f.fmi2SetFMUstate, c, state)
        s3 = status(f.fmi2FreeFMUstate, c, ctypes.byref(state))
        return [s1, s2, s3]

    reals = (fmi2Real * 1)()
    ints = (fmi2Integer * 1)()
    statuses = {}
    for _ in range(repeats):
        got = statuses.setdefault
        got("getReal unknown", []).append(status(f.fmi2GetReal, c, vrs(unknown), 1, reals))
        got("getReal value", []).append(reals[0])
        if other_type:
            got("getReal non-Real", []).append(
                status(f.fmi2GetReal, c, vrs(other_type[0]), 1, reals))
        got("getInteger Real", []).append(
            status(f.fmi2GetInteger, c, vrs(real_out[0]), 1, ints))
        got("setReal unknown", []).append(
            status(f.fmi2SetReal, c, vrs(unknown), 1, (fmi2Real * 1)(1.0)))
        got("setReal output", []).append(
            status(f.fmi2SetReal, c, vrs(real_out[0]), 1, (fmi2Real * 1)(1.0)))
        got("corrupt state", []).extend(deserialize_and_set(b"\x00\xffnot a state"))
        got("truncated state", []).extend(
            deserialize_and_set(f.serializeFMUstate(f.getFMUstate())[:-7]))
        got("foreign state", []).extend(deserialize_and_set(foreign))
        got("hand-made state", []).extend(deserialize_and_set(json.dumps(
            {"model": md.modelName, "format": 1, "vars": {}, "fmu": {}}).encode()))
        got("setupExperiment again", []).append(
            status(f.fmi2SetupExperiment, c, 0, 0.0, 5.0, 0, 0.0))
        got("enterInitializationMode again", []).append(
            status(f.fmi2EnterInitializationMode, c))

    # the instance still works: the same outputs as an instance that saw no misuse
    same = True
    for k in range(20):
        for inst in (f, clean):
            if real_in:
                inst.setReal(real_in, [0.01 * (k + 1)] * len(real_in))
            inst.doStep(k * 0.001, 0.001)
        same = same and f.getReal(real_out) == clean.getReal(real_out)
    f.terminate()
    for _ in range(repeats):
        statuses.setdefault("doStep after terminate", []).append(
            status(f.fmi2DoStep, c, 0.02, 0.001, 1))
    after = f.getReal(real_out)  # reads stay allowed after fmi2Terminate
    for inst in (f, clean, other):
        inst.fmi2FreeInstance(inst.component)
    print(json.dumps({"statuses": {k: sorted(set(v)) if "value" not in k else
                                   sorted(set(map(repr, v))) for k, v in statuses.items()},
                      "same": same, "after": len(after), "has_other": bool(other_type),
                      "messages": sorted({m for s, m in messages if s == 3}),
                      "fatal": [m for s, m in messages if s == 4]}))
    # pythonfmu 0.7.0: collect the slave instances (reference cycles) before the shared
    # library is unloaded, see docs/fmi-build.md
    import gc
    gc.collect()
    for inst in (f, clean, other):
        inst.freeLibrary()
    print("ALIVE")
    """
)


@pytest.fixture(scope="module")
def misuse(fmu_dir, tmp_path_factory):
    """model -> the JSON report of SCRIPT run on it (and the process's exit code)."""
    out = {}
    for model in MODELS:
        foreign = "LoadProfile" if model == "EmlaPlant" else "EmlaPlant"
        r = subprocess.run(
            [
                sys.executable,
                "-c",
                SCRIPT,
                str(fmu_dir / f"{model}.fmu"),
                str(fmu_dir / f"{foreign}.fmu"),
                str(REPEATS),
            ],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path_factory.mktemp(f"misuse_{model}"),
        )
        lines = r.stdout.splitlines()
        assert r.returncode == 0 and lines[-1:] == ["ALIVE"], (
            model,
            r.returncode,
            r.stdout[-3000:],
            r.stderr[-3000:],
        )
        out[model] = json.loads(lines[-2])
    return out


#: the serialized-state cases give [fmi2DeSerializeFMUstate, fmi2SetFMUstate,
#: fmi2FreeFMUstate]: the bytes are taken (a marker), the state is refused at the set
STATE_CASES = ("corrupt state", "truncated state", "foreign state", "hand-made state")


@pytest.mark.parametrize("model", MODELS)
def test_misuse_is_never_fatal_and_the_instance_keeps_working(misuse, model, fmu_bridge):
    """With the patched bridge every misuse gets fmi2Error; with pythonfmu's stock binary
    (no fmi2Error possible) fmi2OK and the same message, doStep after terminate
    fmi2Discard."""
    rep = misuse[model]
    st = rep["statuses"]
    assert rep["fatal"] == []
    patched = fmu_bridge == "patched"
    for call, got in st.items():
        if call == "getReal value":
            if not patched:  # with fmi2Error the values are undefined (FMI 2.0)
                assert got == ["nan"], got  # a refused read is NaN, never a stale value
        elif call == "doStep after terminate":
            assert got == ([3] if patched else [2]), (call, got)
        elif call in STATE_CASES:
            assert got == ([0, 3] if patched else [0]), (call, got)
        else:
            assert got == ([3] if patched else [0]), (call, got)
    assert rep["same"], "the misuse changed the instance's results"
    assert rep["after"] > 0


@pytest.mark.parametrize("model", MODELS)
def test_misuse_messages_name_the_call_and_the_value(misuse, model):
    text = "\n".join(misuse[model]["messages"])
    expected = [
        "m: fmi2GetReal(valueReferences=[",
        "unknown value reference",
        "m: fmi2GetInteger(valueReferences=[",
        "not Integer",
        "m: fmi2SetReal(valueReferences=[",
        "values=[1.0]): ",
        "it cannot be set",
        "fmi2SetFMUstate: fmi2DeSerializeFMUstate got 13 bytes that are not a serialized",
        "fmi2SetFMUstate: the state belongs to model",
        "the state's variables differ",
        "the instance keeps its own",
        "fmi2SetupExperiment(startTime=5.0) is not allowed after fmi2ExitInitializationMode",
        "fmi2EnterInitializationMode is not allowed after fmi2ExitInitializationMode",
        "fmi2DoStep(currentCommunicationPoint=0.02, communicationStepSize=0.001) after "
        "fmi2Terminate refused",
    ]
    if misuse[model]["has_other"]:  # a variable of another type than Real
        expected.append("not Real")
    for part in expected:
        assert part in text, (part, text)
