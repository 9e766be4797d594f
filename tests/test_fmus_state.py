"""The product FMUs' reset, FMU state (get, set, serialize) and independence of instances,
and the outputs they give in initialization mode."""

from __future__ import annotations

import pytest
from helpers_fmus import (
    BLF_OUT,
    PID_OUT,
    PLANT_ALL_ON,
    PLANT_OUT,
    H,
    _blf_outputs,
    _controller_inputs,
    synthetic_plant_inputs,
)

from emla_controller_fmu import (
    DrsBlfController,
    DrsBlfParameters,
)
from plant_model import EmlaParameters, EmlaPlant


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
