"""The product FMUs equal the Python cores they wrap (2 s, Gauss-Seidel access pattern):
plant, controllers (tentative reads, command and commit), trajectory and load, and the
closed loop of the FMUs against cosim.engine.direct_loop."""

from __future__ import annotations

import numpy as np
import pytest
from helpers_fmus import (
    BLF_OUT,
    PID_OUT,
    PLANT_ALL_ON,
    PLANT_OUT,
    H,
    _blf_outputs,
    _controller_inputs,
    _pid_outputs,
    synthetic_plant_inputs,
)

import fmu_build
from cosim.engine.direct_loop import run_direct
from emla_controller_fmu import (
    DrsBlfController,
    DrsBlfParameters,
    PidController,
    PidParameters,
    QuinticTrajectory,
    parse_waypoints,
)
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import LoadProfile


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
    cosim.engine.direct_loop.run_direct exactly, plant without feedthrough, trajectory and load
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
