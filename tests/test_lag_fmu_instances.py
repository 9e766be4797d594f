"""FMI calls on instances of the lag test FMU: reset, FMU state, independent instances,
refused steps (step size, gaps, start time, NaN) discarded and logged, log messages."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    fmi2Discard,
    fmi2OK,
)
from helpers_lag import K0, T0, VR, H, _fmpy_script, lag_analytic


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
