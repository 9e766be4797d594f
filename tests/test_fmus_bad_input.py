"""Bad input to the product FMUs: a non-OK status and a message naming the variable, value
and time, the instance still closable (non-finite inputs, bad parameters, step sizes,
gaps, late parameter changes, steps before initialization)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    fmi2Discard,
    fmi2Error,
    fmi2OK,
)
from helpers_fmus import (
    MODELS,
    H,
    expect_discard,
)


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


def test_finite_inputs_the_law_overflows_on_are_refused_and_named(fmu_instance):
    """Finite inputs whose errors overflow the DRS-BLF's arithmetic: NaN outputs (as a
    non-finite input gives) and a doStep refused with fmi2Error naming every input; the
    instance keeps its state and steps on once the inputs are fixed."""
    inst = fmu_instance("DrsBlfController", name="huge").init()
    inst.step(0.0)
    before = inst.get("theta_hat_1", "constraint_events")
    inst.set(x_ref=0.0, v_ref=-1.797693124862316e308, x=-1.797693134862316e307, v=1e300)
    assert math.isnan(inst.get("u_q")[0]) and math.isnan(inst.get("tau_ref")[0])
    msg = expect_discard(inst, H, status=fmi2Error)
    assert "the command for the current inputs could not be evaluated: DRS-BLF inputs" in msg
    assert "v_ref=-1.797693124862316e+308" in msg and "non-finite command" in msg
    assert "internal error" not in msg
    inst.set(x_ref=0.05, v_ref=0.0, x=0.05, v=0.0)
    inst.step(H)  # fixed inputs: the same communication point works
    assert inst.get("constraint_events")[0] == before[1]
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
