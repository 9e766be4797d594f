"""The plant FMU's torque interface: the input tau_ref, the drive's parameters and outputs
(docs/plant.md, "Drive"; the core is tested in tests/test_drive.py)."""

from __future__ import annotations

import math

import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Discard, fmi2Error

from plant_model import EmlaParameters, EmlaPlant

H = 0.001
OUT = (
    "x",
    "v",
    "i_q",
    "i_d",
    "x_true",
    "v_true",
    "tau_m",
    "omega_m",
    "drive_u_q",
    "drive_u_d",
    "drive_i_q_ref",
    "drive_limited",
)


def tau_profile(n):
    """A torque reference with a saturating step, a sine and a reversal; a load ramp."""
    out = []
    for k in range(n):
        tau = (
            80.0 if k < 5 else 20.0 * math.sin(2 * math.pi * k / 150.0) - (5.0 if k > 300 else 0.0)
        )
        out.append((tau, min(3000.0, 10.0 * k)))
    return out


def run_fmu(inst, inputs, k0=0):
    rows = []
    for k, (tau, F) in enumerate(inputs, start=k0):
        inst.set(tau_ref=tau, F_L=F, u_q=123.0, u_d=-45.0)  # u_q, u_d are not read
        inst.step(k * H)
        rows.append(inst.get(*OUT))
    return rows


def test_torque_interface_fmu_equals_core(fmu_instance):
    n = 400
    core = EmlaPlant(EmlaParameters(torque_interface=True, seed=3), x0=0.3)
    inst = fmu_instance("EmlaPlant").init(torque_interface=True, seed=3, x0=0.3)
    rows = run_fmu(inst, tau_profile(n))
    for k, (tau, F) in enumerate(tau_profile(n)):
        core.step(0.0, 0.0, F, tau)
        assert rows[k] == [getattr(core, name) for name in OUT], k
    assert rows[0][-1] > 0  # the first step's 80 N m met the voltage limit
    assert abs(core.v_true) > 1e-3  # it moved
    inst.close()


def test_torque_interface_fmu_state_roundtrip(fmu_instance):
    inputs = tau_profile(200)
    inst = fmu_instance("EmlaPlant").init(torque_interface=True)
    run_fmu(inst, inputs[:100])
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    tail = run_fmu(inst, inputs[100:], k0=100)
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
    assert run_fmu(inst, inputs[100:], k0=100) == tail
    inst.fmu.freeFMUstate(state)
    inst.close()


@pytest.mark.parametrize(
    "params, needle",
    [
        ({"f_current": 3500.0}, "f_current=3500.0 Hz with step_size=0.001 s"),
        ({"kp_q": 0.0}, "kp_q=0.0 must be > 0"),
        ({"ki_d": -1.0}, "ki_d=-1.0 must be > 0"),
    ],
)
def test_bad_drive_parameters_at_initialization(fmu_instance, params, needle):
    """A refused drive parameter fails fmi2ExitInitializationMode with fmi2Error, the
    message naming the instance, the parameter and its value; a later step is refused."""
    inst = fmu_instance("EmlaPlant", name="cfg")
    with pytest.raises(FMICallException) as exc:
        inst.init(torque_interface=True, **params)
    assert exc.value.status == fmi2Error
    status, category, msg = inst.messages[-1]
    assert status == fmi2Error and category == "logStatusError"
    assert needle in msg and "cfg" in msg, msg
    with pytest.raises(FMICallException) as exc:
        inst.step(0.0)
    assert exc.value.status == fmi2Discard
    inst.close()


def test_nan_tau_ref_is_discarded_and_named(fmu_instance):
    inst = fmu_instance("EmlaPlant", name="bad").init(torque_interface=True)
    for k in range(3):
        inst.set(tau_ref=5.0)
        inst.step(k * H)
    before = inst.get(*OUT)
    inst.set(tau_ref=math.nan)
    with pytest.raises(FMICallException) as exc:
        inst.step(3 * H)
    assert exc.value.status == fmi2Discard
    assert "tau_ref=nan" in inst.messages[-1][2]
    assert inst.get(*OUT) == before
    inst.set(tau_ref=5.0)
    inst.step(3 * H)
    inst.close()
