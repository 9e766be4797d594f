"""Tuning evaluations through the direct loop (cosim.tuning.direct): the same recording and
the same cost as through the FMUs, to the last bit; a user's component tunes through the
FMUs; the winning gains are checked through the FMUs."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.tuning import direct as direct_tuning
from cosim.tuning.objective import TuningSpec, evaluate
from cosim.tuning.tune import TuningError, check_through_fmus, tune
from emla_spec.registry import TORQUE, VOLTAGE

REPO = Path(__file__).resolve().parents[1]
PARAMS = (REPO / "cosim" / "params").as_posix()


def _short(tmp_path, duration=2.0, extra="", top="") -> Path:
    """scenarios/short.toml cut to ``duration`` (its tracking windows too); ``top``: more
    top-level keys ("step_size = 0.0005\n")."""
    text = (
        (REPO / "scenarios" / "short.toml")
        .read_text()
        .replace("duration = 20.0\n", f"duration = {duration}\n{top}")
        .replace('"../params/', f'"{PARAMS}/')
    )
    text = text.replace("unloaded = [5.0, 10.0]", f"unloaded = [0.5, {duration / 2}]").replace(
        "loaded = [10.0, 20.0]", f"loaded = [{duration / 2}, {duration}]"
    )
    path = tmp_path / "short.toml"
    path.write_text(text + extra)
    return path


@pytest.mark.parametrize(
    ("loaded", "interface"), [(True, VOLTAGE), (False, VOLTAGE), (True, TORQUE)]
)
@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_direct_loop_records_what_the_fmus_record(
    fmu_dir, tmp_path, controller, algorithm, loaded, interface
):
    path = _short(tmp_path)
    if not loaded:
        path.write_text(
            path.read_text().replace('[load]\nkind = "step"\ntime = 10.0\nvalue = 25000.0\n', "")
        )
    scn = load_scenario(path, interface=interface)
    assert (scn.load is None) is not loaded
    scn.algorithm = algorithm
    record = [f"controller.e_{j}" for j in (1, 2, 3, 4)]
    if interface.drive:
        record.append("plant.drive_limited")
    with Master(scn.system(fmu_dir, controller), record=record) as m:
        rec = m.run(scn.duration)
    got = direct_tuning.run(scn, controller)
    assert got.meta["plant_step"] == (
        "compiled" if direct_tuning.use_compiled_step() else got.meta["plant_step"]
    )
    assert sorted(got.names) == sorted(rec.names)
    for name in rec.names:
        np.testing.assert_array_equal(got[name], rec[name], err_msg=name)


@pytest.mark.parametrize("delay", ["0.0", "0.0005"])
@pytest.mark.parametrize("interface", [VOLTAGE, TORQUE])
@pytest.mark.parametrize("controller", ["drs-blf", "pid"])
def test_direct_loop_at_another_step_records_what_the_fmus_record(
    fmu_dir, tmp_path, controller, interface, delay
):
    # a 0.5 ms step: the controller FMU runs its law at its doStep's step, the direct loop
    # (the tuner's) must too (it once built the law at 1 ms, and every candidate failed);
    # an extra delay of one 0.5 ms sample (the tuner's delay margin there) runs through the
    # plant FMU too (it was refused at initialization, against the provisional 1 ms step)
    path = _short(tmp_path, duration=1.2, top=f"step_size = 0.0005\nextra_delay = {delay}\n")
    scn = load_scenario(path, interface=interface)
    assert scn.step_size == 0.0005
    with Master(scn.system(fmu_dir, controller), record=["controller.e_1"]) as m:
        rec = m.run(scn.duration)
    got = direct_tuning.run(scn, controller)
    assert len(got["controller.e_1"]) == 2400
    for name in rec.names:
        np.testing.assert_array_equal(got[name], rec[name], err_msg=name)


def _spec(scenario: Path, fmu_dir, controller="drs-blf", loop="direct") -> TuningSpec:
    from cosim.design.boxes import default_bounds

    names = ("beta_1", "kappa_2") if controller == "drs-blf" else ("Kp_x", "Kd_x")
    box = default_bounds(controller, names)
    return TuningSpec(
        str(scenario),
        controller,
        names,
        str(fmu_dir),
        boxes=tuple((box[n].lo, box[n].hi, box[n].log) for n in names),
        loop=loop,
    )


@pytest.mark.slow
def test_one_tuning_evaluation_is_the_same_both_ways(fmu_dir):
    """The tuning scenario (23 s), three candidates: the cost through the direct loop
    with the compiled step is the cost through the FMUs, to the last bit."""
    spec = _spec(REPO / "scenarios" / "tuning.toml", fmu_dir)
    fmus = dataclasses.replace(spec, loop="fmus")
    for u in ([0.5, 0.5], [0.2, 0.9], [0.95, 0.05]):
        a, b = evaluate(spec, u), evaluate(fmus, u)
        assert a == b or (math.isinf(a) and math.isinf(b)), (u, a, b)
        assert math.isfinite(a) or u != [0.5, 0.5]


def _torque_spec(scenario: Path, fmu_dir) -> TuningSpec:
    """The DRS-BLF's outer loop gains in the torque interface's boxes, its other gains at
    their defaults (the committed voltage-interface gains lack the torque loop's margin)."""
    from cosim.design.boxes import default_bounds
    from emla_controller_fmu import GAIN_NAMES, DrsBlfParameters

    names = ("epsilon_1", "epsilon_2")
    box = default_bounds("drs-blf", names, interface=TORQUE)
    base = tuple((n, getattr(DrsBlfParameters(), n)) for n in GAIN_NAMES if n not in names)
    return TuningSpec(
        str(scenario),
        "drs-blf",
        names,
        str(fmu_dir),
        base_parameters=base,
        interface=TORQUE,
        boxes=tuple((box[n].lo, box[n].hi, box[n].log) for n in names),
        loop="direct",
    )


@pytest.mark.parametrize("interface", [VOLTAGE, TORQUE], ids=str)
def test_a_short_tuning_evaluation_is_the_same_both_ways(fmu_dir, tmp_path, interface):
    path = _short(tmp_path, 3.0)
    spec = _torque_spec(path, fmu_dir) if interface.drive else _spec(path, fmu_dir)
    for u in ([0.5, 0.5], [0.3, 0.7]):
        a = evaluate(spec, u)
        assert math.isfinite(a)
        assert a == evaluate(dataclasses.replace(spec, loop="fmus"), u)


def test_the_gain_margin_is_judged_at_the_loops_own_step(fmu_dir, tmp_path):
    # epsilon_3 = 8 Ohm lacks the gain margin of 2 at 1 kHz (the q loop's limit is 6.1 V/A
    # with the drive's sample of delay) and has it at 2 kHz: a 0.5 ms tuning scenario
    # evaluates it, a 1 ms one refuses it unsimulated (inf); the check once took 1 ms always
    costs = {}
    for step in ("0.001", "0.0005"):
        folder = tmp_path / step  # one file per step (the evaluations cache by path)
        folder.mkdir()
        path = _short(folder, duration=1.2, top=f"step_size = {step}\n")
        spec = TuningSpec(
            str(path),
            "drs-blf",
            ("epsilon_3",),
            str(fmu_dir),
            interface=VOLTAGE,
            boxes=((7.0, 9.0, False),),  # u = 0.5: 8 Ohm
            loop="direct",
        )
        costs[step] = evaluate(spec, [0.5])
    assert math.isinf(costs["0.001"]) and math.isfinite(costs["0.0005"]), costs


def test_winning_gains_that_differ_through_the_fmus_are_refused(fmu_dir, tmp_path):
    spec = _spec(_short(tmp_path, 2.0), fmu_dir)
    u = [0.5, 0.5]
    cost = evaluate(spec, u)
    assert math.isfinite(cost)
    assert check_through_fmus(spec, SimpleNamespace(x=np.array(u), cost=cost)) == cost
    with pytest.raises(
        TuningError,
        match=r"through the direct loop and .* through the FMUs: "
        r"the two loops differ",
    ):
        check_through_fmus(spec, SimpleNamespace(x=np.array(u), cost=cost * (1 + 1e-15)))


def test_a_users_component_tunes_through_the_fmus(fmu_dir, tmp_path):
    own = shutil.copy(fmu_dir / "EmlaPlant.fmu", tmp_path / "TheirEmla.fmu")
    text = _short(tmp_path, 2.0).read_text().replace("[plant]\nx0 = 0.045\nseed = 1\n", "")
    path = tmp_path / "own.toml"
    path.write_text(
        text + f'\n[components.plant]\nfmu = "{own}"\nparameters = {{ x0 = 0.045, seed = 1 }}\n'
    )
    scn = load_scenario(path)
    assert not direct_tuning.all_ours(scn)
    assert direct_tuning.all_ours(load_scenario(_short(tmp_path, 2.0)))
    with pytest.raises(
        ValueError,
        match="the direct loop runs the project's own components "
        "only; this scenario replaces plant",
    ):
        direct_tuning.run(scn, "pid")
    with pytest.raises(
        TuningError,
        match=r"loop='direct': own.toml has a user's component "
        r"\(plant\); it tunes through the FMUs",
    ):
        tune(
            path,
            "pid",
            fmu_dir,
            gains=["Kp_x"],
            population=2,
            generations=1,
            progress=False,
            loop="direct",
        )
    with pytest.raises(TuningError, match="loop='fastest': expected one of auto, fmus, direct"):
        tune(
            path,
            "pid",
            fmu_dir,
            gains=["Kp_x"],
            population=2,
            generations=1,
            progress=False,
            loop="fastest",
        )
