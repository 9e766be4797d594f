"""The compiled plant step's guarded import and its fallback, the build without a compiler,
the FMUs that carry it and log which step they run, and the paper and short scenarios
through the FMUs with everything compiled against everything interpreted."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import plant_model.step_choice as plant_module
from fmu_build import compiled as build
from plant_model import EmlaPlant, fast

REPO = Path(__file__).resolve().parents[1]


def test_step_module_falls_back_on_any_import_error(monkeypatch, unimportable):
    """No compiled module: the interpreted step, and why; forced compiled: an error."""
    unimportable("plant_model", "_fast_compiled", "libm.so.6: version `GLIBC_9.99' not found")
    monkeypatch.delenv(plant_module.STEP_ENV, raising=False)
    module, kind = plant_module.step_module()
    assert module is fast
    assert kind == "interpreted (no compiled step: libm.so.6: version `GLIBC_9.99' not found)"
    assert EmlaPlant().step_kind == kind
    monkeypatch.setenv(plant_module.STEP_ENV, "compiled")
    with pytest.raises(ImportError, match="EMLA_COSIM_STEP=compiled: no compiled step"):
        EmlaPlant()


def test_a_compiled_step_of_another_source_is_not_used(with_compiled, monkeypatch):
    monkeypatch.setattr(plant_module, "_SOURCE_SHA256", "0" * 64)
    module, kind = plant_module.step_module()
    assert module is fast
    assert kind.startswith("interpreted (the compiled step ")
    assert kind.endswith("is of another plant_model/fast.py)")


def test_a_bad_step_choice_is_refused(monkeypatch):
    monkeypatch.setenv(plant_module.STEP_ENV, "fastest")
    with pytest.raises(
        ValueError, match="EMLA_COSIM_STEP='fastest' is not one of auto, compiled, interpreted"
    ):
        EmlaPlant()


def test_no_compiler_is_said_in_one_line_and_the_build_goes_on(monkeypatch, capsys):
    monkeypatch.setattr(build, "compiler", lambda: ({}, "no C compiler found (cc, gcc)"))
    monkeypatch.setattr(build, "_said_fallback", set())
    assert build.compiled_module("plant_model") is None
    assert build.fmu_resources([REPO / "plant_model"]) == {}
    err = capsys.readouterr().err
    assert err == (
        "build_fmu: no C compiler found (cc, gcc): the plant runs its interpreted "
        'step instead of the compiled one (docs/fmi-build.md, "The compiled '
        'step")\n'
    )
    with pytest.raises(build.CompilerMissing, match="no C compiler found"):
        build.build_compiled()


def test_the_plant_fmu_carries_the_compiled_step_and_logs_which_it_runs(
    compiled, fmu_dir, fmu_instance, monkeypatch
):
    with zipfile.ZipFile(fmu_dir / "EmlaPlant.fmu") as zf:
        assert (
            zf.read("resources/plant_model/_fast_compiled.abi3.so")
            == Path(compiled.__file__).read_bytes()
        )
    for choice, want in (
        ("auto", "plant step: compiled"),
        ("interpreted", "plant step: interpreted (EMLA_COSIM_STEP="),
    ):
        monkeypatch.setenv(plant_module.STEP_ENV, choice)
        inst = fmu_instance("EmlaPlant", name=f"plant_{choice}")
        try:
            inst.fmu.setupExperiment(startTime=0.0)
            inst.fmu.enterInitializationMode()  # the model is built
            inst.fmu.exitInitializationMode()
            inst.step(0.0)
            said = [m for _, _, m in inst.messages if "plant step" in m]
        finally:
            inst.close()
        assert len(said) == 1 and said[0].startswith(f"plant_{choice}: {want}"), said


def test_plant_fmu_after_a_load_fmu_whose_folder_is_gone(compiled, fmu_dir, tmp_path):
    """A host that ran the LoadProfile FMU first (it imports plant_model from its own
    resources, which carry no compiled step) and deleted its extraction folder: the plant
    FMU still builds its step (the hash of fast.py was taken at import), and it is the
    compiled one, found in the plant FMU's own resources (``EMLA_COSIM_STEP=compiled``
    makes a fallback an error), as fmpy's cross-check runner does it."""
    code = (
        "import sys\nfrom fmpy import simulate_fmu\n"
        f"for m in ('LoadProfile', 'EmlaPlant'):\n"
        f"    simulate_fmu(r'{fmu_dir}/' + m + '.fmu', stop_time=0.01, "
        "output_interval=0.001)\nprint('ok')\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={**os.environ, plant_module.STEP_ENV: "compiled"},
    )
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout + r.stderr


def test_fmus_carry_only_the_compiled_modules_they_run(compiled, fmu_dir):
    """Every FMU carries the adapters' compiled hot path; the plant FMU the compiled step,
    the DRS-BLF FMUs the compiled law, the trajectory the planner's compiled evaluation; the
    PID and the load profile bundle those packages but run none of their compiled modules,
    and carry none of them (``emla_spec.registry.FmuEntry.compiled``)."""
    carried = {}
    for fmu in sorted(fmu_dir.glob("*.fmu")):
        with zipfile.ZipFile(fmu) as zf:
            carried[fmu.stem] = sorted(
                n.split("/")[-1]
                for n in zf.namelist()
                if n.startswith("resources/") and n.endswith(".so")
            )
    hot = "_hot_path_compiled.abi3.so"
    assert carried["EmlaPlant"] == ["_fast_compiled.abi3.so", hot]
    assert carried["DrsBlfController"] == ["_drs_blf_law_compiled.abi3.so", hot]
    assert carried["DrsBlfIController"] == ["_drs_blf_law_compiled.abi3.so", hot]
    assert carried["QuinticTrajectory"] == [hot, "_quintic_eval_compiled.abi3.so"]
    for model in ("PidController", "LoadProfile"):
        assert carried[model] == [hot], model


def _both_forms(scn, fmu_dir, record, monkeypatch):
    """The DRS-BLF run of ``scn`` through the FMUs with the compiled plant step and law,
    then with both interpreted: the two recordings.  ("compiled" makes an FMU without its
    compiled form fail to initialize, so neither run falls back unnoticed.)"""
    from cosim.engine.master import Master
    from emla_controller_fmu.drs_blf import LAW_ENV

    recs = {}
    for choice in ("compiled", "interpreted"):
        monkeypatch.setenv(plant_module.STEP_ENV, choice)
        monkeypatch.setenv(LAW_ENV, choice)
        with Master(scn.system(fmu_dir, "drs-blf"), record=record) as m:
            recs[choice] = m.run(scn.duration)
    return recs["compiled"], recs["interpreted"]


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_paper_scenario_through_the_fmus_compiled_equals_interpreted(
    compiled, fmu_dir, monkeypatch, algorithm
):
    """The paper scenario (330 s, every non-ideality on) through the FMUs: the recording
    with the compiled plant step and DRS-BLF law equals the one with both interpreted,
    array by array."""
    from cosim.experiment.scenario import load_scenario

    # the voltage interface: one RK4 advance per ms (the torque interface's drive is held
    # bit-equal over the short scenario below, at a quarter of the cost)
    scn = load_scenario(REPO / "scenarios" / "paper.toml", interface="voltage")
    scn.algorithm = algorithm
    record = [
        "plant.x_true",
        "plant.v_true",
        "plant.tau_m",
        "plant.omega_m",
        "controller.i_q_ref",
        *(f"controller.e_{j}" for j in (1, 2, 3, 4)),
        *(f"controller.theta_hat_{j}" for j in (1, 2, 3, 4)),
    ]
    a, b = _both_forms(scn, fmu_dir, record, monkeypatch)
    assert a.names == b.names and len(a) == round(scn.duration / 1e-3)
    assert "plant.x_true" in a.names and "controller.theta_hat_4" in a.names
    for name in a.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert np.ptp(a["x_true"]) > 0.1  # the stroke was run


@pytest.mark.slow
def test_torque_interface_through_the_fmus_compiled_equals_interpreted(
    compiled, fmu_dir, monkeypatch
):
    """The short scenario (20 s) in the torque interface, where the servo drive calls the
    step eight times per ms: the recordings of both forms (plant step and law) are equal,
    array by array."""
    from cosim.experiment.scenario import load_scenario

    scn = load_scenario(REPO / "scenarios" / "short.toml", interface="torque")
    record = [
        "plant.x_true",
        "plant.v_true",
        "plant.tau_m",
        "plant.drive_u_q",
        "plant.drive_u_d",
        "plant.drive_limited",
        "controller.e_1",
        "controller.e_2",
    ]
    a, b = _both_forms(scn, fmu_dir, record, monkeypatch)
    assert a.names == b.names and len(a) == 20000
    for name in a.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert np.ptp(a["plant.drive_u_q"]) > 1.0


_NO_COMPILER_RUN = """
import json, sys
from pathlib import Path
import numpy as np
import fmu_build
from fmu_build import compiled
if sys.argv[3] == "no-compiler":  # as on a machine without Cython or a C compiler
    compiled.compiler = lambda: ({}, "no C compiler found (cc, gcc)")
out = Path(sys.argv[1])
for spec in fmu_build.FMUS:
    fmu_build.build_spec(spec, out)
from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
scn = load_scenario("scenarios/short.toml", interface="torque")
with Master(scn.system(out, "drs-blf"),
            record=["plant.x_true", "plant.drive_u_q", "controller.e_1"]) as m:
    rec = m.run(2.0)
    messages = {fc.name: fc.messages for fc in m.components}
np.save(sys.argv[2], rec.data)
print(json.dumps({"loop": rec.meta["loop"], "messages": messages, "names": rec.names}))
"""


@pytest.mark.slow
def test_a_machine_without_a_compiler_runs_everything_interpreted_with_the_same_numbers(
    compiled, tmp_path
):
    """FMUs built and run where the compiled forms cannot be built (each in a fresh
    process, so that nothing compiled is loaded already): the build says so, the FMUs
    carry no compiled module, the plant and the DRS-BLF run their interpreted forms, the
    master its Python loop, and the recording equals the one with everything compiled."""
    script = tmp_path / "run.py"
    script.write_text(_NO_COMPILER_RUN)
    runs = {}
    for kind in ("compiled", "no-compiler"):
        out = tmp_path / kind
        r = subprocess.run(
            [sys.executable, str(script), str(out), str(out / "rec.npy"), kind],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
            env={k: v for k, v in os.environ.items() if not k.startswith("EMLA_COSIM_")},
        )
        assert r.returncode == 0, r.stderr[-3000:]
        runs[kind] = (
            json.loads(r.stdout.strip().splitlines()[-1]),
            r.stderr,
            np.load(out / "rec.npy"),
        )
        for fmu in ("EmlaPlant.fmu", "QuinticTrajectory.fmu"):
            with zipfile.ZipFile(out / fmu) as zf:
                has = any(n.endswith(".abi3.so") for n in zf.namelist())
            assert has == (kind == "compiled"), fmu
    meta, err, rec = runs["no-compiler"]
    assert meta["loop"].startswith("interpreted (")
    said = " ".join(sum(meta["messages"].values(), []))
    assert "plant step: interpreted (no compiled step" in said
    assert "controller law: interpreted (no compiled law" in said
    assert "trajectory evaluation: interpreted" in said
    assert "the plant runs its interpreted step instead of the compiled one" in err
    assert "the DRS-BLF controllers run their interpreted law" in err
    c_meta, _, c_rec = runs["compiled"]
    assert c_meta["loop"] == "compiled"
    c_said = " ".join(sum(c_meta["messages"].values(), []))
    assert "plant step: compiled" in c_said and "controller law: compiled" in c_said
    assert "trajectory evaluation: compiled" in c_said
    np.testing.assert_array_equal(rec, c_rec)
    names = list(meta["names"])
    assert np.ptp(rec[:, names.index("plant.drive_u_q")]) > 1.0  # the drive worked
