"""The Reals-only forms of the String and Integer parameters (docs/parameters.md, "Hosts
that set only Reals"): the trajectory's ``n_waypoints`` + ``waypoint_{t,x,v,a}_i``, the
load's ``n_points`` + ``point_{t,F}_i``, the plant's ``seed_real``; the rule that decides
which form is used; and the closed loop run by a master that calls only fmi2SetReal /
fmi2GetReal / fmi2DoStep, equal to our master's run of the scenario."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error

from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.ssp.export import load_profile_text
from cosim.system.schedules import StepLoad
from emla_controller_fmu import parse_waypoints
from plant_model.load import LoadProfile

REPO = Path(__file__).resolve().parents[1]
H = 1e-3


def _real_waypoints(text: str) -> dict:
    wps = parse_waypoints(text)
    out = {"n_waypoints": float(len(wps))}
    for i, w in enumerate(wps, start=1):
        for key in ("t", "x", "v", "a"):
            out[f"waypoint_{key}_{i}"] = float(getattr(w, key))
    return out


def _real_profile(text: str) -> dict:
    points = LoadProfile(text).points
    out = {"n_points": float(len(points))}
    for i, (t, F) in enumerate(points, start=1):
        out[f"point_t_{i}"], out[f"point_F_{i}"] = t, F
    return out


def _outputs(inst, names, t_end, h=H):
    rows = []
    for k in range(round(t_end / h)):
        inst.step(k * h, h)
        rows.append(inst.get(*names))
    return np.array(rows)


@pytest.mark.parametrize("form", ["string", "reals", "both"])
def test_trajectory_real_form_equals_the_string(fmu_instance, form):
    text = "0:0.05; 1:0.05; 2.5:0.12:0.01:0.02; 4:0.1"
    params = {
        "string": {"waypoints": text},
        "reals": _real_waypoints(text),
        # both given: the Real form wins (n_waypoints > 0), the String is ignored
        "both": {"waypoints": "0:0.3; 9:0.3", **_real_waypoints(text)},
    }[form]
    inst = fmu_instance("QuinticTrajectory", name=form).init(**params)
    got = _outputs(inst, ("x_ref", "v_ref", "a_ref"), 4.0)
    inst.close()
    ref = fmu_instance("QuinticTrajectory", name="ref").init(waypoints=text)
    want = _outputs(ref, ("x_ref", "v_ref", "a_ref"), 4.0)
    ref.close()
    np.testing.assert_array_equal(got, want)
    assert np.ptp(got[:, 0]) > 0.05


@pytest.mark.parametrize("form", ["string", "reals", "both"])
def test_load_real_form_equals_the_string(fmu_instance, form):
    text = "0:0; 1:0; 1.5:25000; 3:-1000"
    params = {
        "string": {"profile": text},
        "reals": _real_profile(text),
        "both": {"profile": "0:7", **_real_profile(text)},
    }[form]
    inst = fmu_instance("LoadProfile", name=form).init(**params)
    got = _outputs(inst, ("F_L",), 3.5)
    inst.close()
    want = [LoadProfile(text)((k + 1) * H) for k in range(len(got))]
    np.testing.assert_array_equal(got[:, 0], want)


def test_plant_seed_real_wins_over_seed(fmu_instance):
    noisy = {"i_noise": 0.5, "x_noise": 1e-5}

    def run(**params):
        inst = fmu_instance("EmlaPlant", name="p").init(**noisy, **params)
        inst.set(u_q=20.0)
        got = _outputs(inst, ("x", "i_q"), 0.05)
        inst.close()
        return got

    seven = run(seed=7)
    np.testing.assert_array_equal(run(seed_real=7.0), seven)
    np.testing.assert_array_equal(run(seed=3, seed_real=7.0), seven)  # the Real form wins
    assert not np.array_equal(run(seed=3), seven)
    np.testing.assert_array_equal(run(seed=7, seed_real=-1.0), seven)  # -1: seed is used


@pytest.mark.parametrize(
    "model,params,needle",
    [
        ("QuinticTrajectory", {"n_waypoints": 2.5}, "n_waypoints=2.5 must be a whole number"),
        ("QuinticTrajectory", {"n_waypoints": 41.0}, "n_waypoints=41.0 must be a whole"),
        (
            "QuinticTrajectory",
            {"n_waypoints": 2.0, "waypoint_t_1": 1.0, "waypoint_t_2": 1.0},
            "waypoints from waypoint_t_1..waypoint_a_2 (n_waypoints=2.0)",
        ),
        (
            "QuinticTrajectory",
            {"n_waypoints": 1.0, "waypoint_x_1": float("nan")},
            "waypoint_x_1=nan",
        ),
        ("LoadProfile", {"n_points": -1.0}, "n_points=-1.0 must be a whole number"),
        (
            "LoadProfile",
            {"n_points": 2.0, "point_t_1": 5.0, "point_t_2": 4.0},
            "profile from point_t_1..point_F_2 (n_points=2.0)",
        ),
        ("EmlaPlant", {"seed_real": 1.5}, "seed_real=1.5 must be -1 (use seed)"),
        ("EmlaPlant", {"seed_real": -2.0}, "seed_real=-2.0 must be -1"),
    ],
)
def test_bad_real_forms_are_refused_by_name(fmu_instance, fmu_bridge, model, params, needle):
    inst = fmu_instance(model, name="bad")
    if fmu_bridge == "patched":
        with pytest.raises(FMICallException) as exc:
            inst.init(**params)
        assert exc.value.status == fmi2Error
    else:
        inst.init(**params)
    assert needle in inst.messages[-1][2], inst.messages[-1]
    inst.close()


# --- a master that sets only Reals ---------------------------------------------------


class RealsOnlyMaster:
    """A Jacobi co-simulation master that uses only fmi2SetReal, fmi2GetReal and
    fmi2DoStep on the variables (as cofmupy does): every parameter a Real.  Initial
    values are propagated in initialization mode (rounds of read outputs / set inputs,
    as ecos and libcosim do); then each step: every FMU steps with the inputs it holds,
    then the outputs are read and transferred."""

    def __init__(self, system, fmu_instance, params_as_reals):
        self.insts = {}
        self.system = system
        for c in system.components:
            model = Path(c.fmu).stem
            inst = fmu_instance(model, name=c.name)
            real = params_as_reals(c.name, c.parameters)
            for name in real:
                assert inst.vars[name].type == "Real", (c.name, name)
            self.insts[c.name] = (inst, real)

    def _vr(self, comp, name):
        v = self.insts[comp][0].vars[name]
        assert v.type == "Real", (comp, name)
        return v.valueReference

    def _transfer(self):
        """Read every connected output, then set every input (Jacobi)."""
        cons = self.system.connections
        values = [self.insts[c.src][0].fmu.getReal([self._vr(c.src, c.src_var)]) for c in cons]
        for con, value in zip(cons, values, strict=True):
            self.insts[con.dst][0].fmu.setReal([self._vr(con.dst, con.dst_var)], value)

    def run(self, n_steps, record):
        for inst, real in self.insts.values():
            inst.fmu.setupExperiment(startTime=0.0)
            names = list(real)
            inst.fmu.setReal([inst.vars[n].valueReference for n in names], [real[n] for n in names])
            inst.fmu.enterInitializationMode()
        for _ in range(3):
            self._transfer()
        for inst, _ in self.insts.values():
            inst.fmu.exitInitializationMode()
        self._transfer()
        rows = []
        for k in range(n_steps):
            for inst, _ in self.insts.values():
                inst.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            self._transfer()
            rows.append(
                [
                    self.insts[c][0].fmu.getReal([self._vr(c, v)])[0]
                    for c, v in (r.split(".") for r in record)
                ]
            )
        for inst, _ in self.insts.values():
            inst.close()
        return np.array(rows)


def _as_reals(comp, params):
    out = {}
    for name, value in params.items():
        if name == "waypoints":
            out.update(_real_waypoints(value))
        elif name == "profile":
            out.update(_real_profile(value))
        elif name == "seed":
            out["seed_real"] = float(value)
        elif isinstance(value, bool):
            raise AssertionError(f"{comp}.{name}={value!r}: a Boolean has no Real form")
        else:
            out[name] = float(value)
    return out


@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_closed_loop_in_a_reals_only_master_equals_our_run(controller, fmu_dir, fmu_instance):
    """scenarios/short.toml cut to 3 s (a move, the 25 kN step at 2 s, seed 5) with every
    parameter given as a Real: the plant's outputs bit-identical to ``emla-cosim run``."""
    from cosim.ssp.export import ssp_system

    scn = load_scenario(REPO / "scenarios" / "short.toml")
    scn = dataclasses.replace(
        scn,
        duration=3.0,
        load=StepLoad(2.0, 25000.0),
        waypoints="0:0.05; 0.5:0.05; 2:0.09; 3:0.09",
        plant={**scn.plant, "seed": 5, "x_noise": 2e-6},
    )
    system = ssp_system(scn, controller, fmu_dir)  # the load as the LoadProfile FMU
    assert {c.name: sorted(c.parameters) for c in system.components}["load"] == ["profile"]
    record = ["plant.x", "plant.x_true", "plant.i_q", "controller.u_q"]
    got = RealsOnlyMaster(system, fmu_instance, _as_reals).run(round(scn.duration / H), record)
    with Master(scn.system(fmu_dir, controller), record=["plant.x_true"]) as m:
        ours = m.run(scn.duration)
    # row k of the Reals-only master is after the step from t_k and the transfer: the
    # plant at t_k+1, our row k + 1; the controller's command is then already the one
    # computed from the samples of t_k+1, which our row k + 2 shows as held (Jacobi)
    for j, name in enumerate(record[:-1]):
        np.testing.assert_array_equal(got[:-1, j], ours[name][1:], err_msg=name)
    np.testing.assert_array_equal(got[:-2, -1], ours["controller.u_q"][2:])
    assert load_profile_text(scn.load) != "0:0"
