"""The plant's compiled step (``plant_model/fast.py`` compiled by ``fmu_build.compiled``)
against the same file interpreted: the same numbers to the last bit, in the step's random
cases, in the plant, and in the paper scenario through the FMUs; the guarded import's
fallback; the FMU's log of the step it runs."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_plant_reference import rigid_step_cases

import plant_model.plant as plant_module
from fmu_build import compiled as build
from plant_model import EmlaParameters, EmlaPlant, fast
from plant_model.integrators import rk4_steps
from plant_model.model import EmlaModel

REPO = Path(__file__).resolve().parents[1]
H = 1e-3


@pytest.fixture(scope="module")
def compiled():
    """The compiled module, loaded from the build's binary (not through step_module)."""
    tools, missing = build.compiler()
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must build the compiled step: {missing}")
        pytest.skip(f"the compiled step cannot be built here: {missing}")
    lib = build.build_compiled()
    spec = importlib.util.spec_from_file_location("plant_model._fast_compiled", lib)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def with_compiled(compiled, monkeypatch):
    """Plants built in the test find the compiled step (``fmu_build.compiled.activate``)."""
    monkeypatch.setitem(sys.modules, "plant_model._fast_compiled", compiled)
    monkeypatch.delenv(plant_module.STEP_ENV, raising=False)
    return compiled


def test_the_compiled_module_is_compiled(compiled):
    assert compiled.__file__.endswith(".abi3.so")
    assert hasattr(fast.RigidStep, "rates")
    assert not hasattr(compiled.RigidStep, "rates")  # a C function of the extension type
    with open(fast.__file__, "rb") as fh:
        assert compiled.SOURCE_SHA256 == hashlib.sha256(fh.read()).hexdigest()


@pytest.mark.parametrize("stiction", [False, True])
@pytest.mark.parametrize("harmonics", [False, True])
@pytest.mark.parametrize("supply", [False, True])
@pytest.mark.parametrize("k_env", [0.0, 2e5])
def test_compiled_step_equals_interpreted_step_to_the_bit(
    compiled, harmonics, supply, k_env, stiction
):
    """The random step starts of the bit-equality test of tests/test_plant_reference.py:
    the compiled step, the interpreted step and rk4_steps over EmlaModel.rhs agree to the
    last bit, and so do the compliant model's right-hand side and the flux."""
    P = EmlaParameters(
        flux_harmonics=harmonics, supply_disturbance=supply, k_env=k_env, stiction=stiction
    )
    model = EmlaModel(P)
    c_adv, py_adv = compiled.make_rigid_advance(model), fast.make_rigid_advance(model)
    for iq, lam, xm, vm, uq, ud, FL, t0, n in rigid_step_cases(model, 90):
        for n_max in (n, 32):
            got = c_adv(iq, lam, xm, vm, uq, ud, FL, t0, H, n, n_max)
            assert got == py_adv(iq, lam, xm, vm, uq, ud, FL, t0, H, n, n_max)
            want = rk4_steps(
                lambda t, z, uq=uq, ud=ud, FL=FL: model.rhs(t, z, uq, ud, FL),
                t0,
                (iq, lam, xm, vm),
                H / got[4],
                got[4],
            )
            assert list(got[:4]) == want
    two_mass = EmlaModel(P.with_(compliance=True))
    c_rhs, py_rhs = compiled.make_inline_rhs(two_mass), fast.make_inline_rhs(two_mass)
    c_flux, py_flux = compiled.make_flux(model), fast.make_flux(model)
    rng = np.random.default_rng(9)
    for _ in range(60):
        y = [
            rng.normal(0, 30),
            0.25 + rng.normal(0, 0.02),
            rng.uniform(0, 0.3),
            rng.normal(0, 0.05),
        ]
        y += [y[2] - rng.normal(0, 1e-4), y[3] + rng.normal(0, 1e-3)]
        args = (rng.uniform(0, 10), y, rng.normal(0, 400), rng.normal(0, 200), rng.normal(0, 2e4))
        assert c_rhs(*args) == py_rhs(*args) == two_mass.rhs(*args)
        assert c_flux(y[2]) == py_flux(y[2]) == model.flux(y[2])


def test_compiled_step_refuses_the_compliant_model(compiled):
    with pytest.raises(ValueError, match="rigid"):
        compiled.make_rigid_advance(EmlaModel(EmlaParameters(compliance=True)))


def _plant_run(P, steps=1500):
    """A plant with every non-ideality of ``P`` (noise, quantization) driven through the
    dead-time zone, a speed-up and a load; the sensor outputs and states of every step."""
    plant = EmlaPlant(P, x0=0.1)
    rng = np.random.default_rng(1)
    rows = []
    for k in range(steps):
        u_q = 2.0 * rng.normal() if k < 300 else 150.0 * np.sin(k * 4e-3)
        F_L = 0.0 if k < 700 else 2e4 * np.sin(k * 2e-3)
        tau_ref = 2.0 * np.sin(k * 3e-3) + 0.5 * rng.normal()  # the torque interface's input
        plant.step(float(u_q), float(rng.normal()), float(F_L), float(tau_ref))
        rows.append(
            [
                plant.x,
                plant.v,
                plant.i_q,
                plant.i_d,
                plant.x_true,
                plant.v_true,
                plant.tau_m,
                plant.omega_m,
                plant.last_substeps,
                plant.drive_u_q,
                plant.drive_u_d,
                plant.drive_i_q_ref,
                plant.drive_limited,
                *plant.y,
            ]
        )
    return plant.step_kind, np.array(rows)


@pytest.mark.parametrize(
    "stiction, torque", [(False, False), (True, False), (False, True), (True, True)]
)
def test_the_plant_forced_to_its_fallback_gives_the_same_numbers(
    with_compiled, monkeypatch, stiction, torque
):
    """Also in the torque interface, where the drive calls the step eight times per ms."""
    P = EmlaParameters(stiction=stiction, k_env=2e5 if stiction else 0.0, torque_interface=torque)
    kind_c, compiled_rows = _plant_run(P)
    monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    kind_i, interpreted_rows = _plant_run(P)
    assert kind_c == "compiled"
    assert kind_i == "interpreted (EMLA_COSIM_STEP=interpreted)"
    if not torque:
        assert len(set(compiled_rows[:, 8])) > 1  # the dead-time rule varied the sub-steps
    assert np.ptp(compiled_rows[:, 4]) > 1e-4  # the rod moved
    np.testing.assert_array_equal(compiled_rows, interpreted_rows)


@pytest.mark.parametrize("harmonics", [False, True])
@pytest.mark.parametrize("noise", [False, True])
@pytest.mark.parametrize("feedforward", [False, True])
@pytest.mark.parametrize("substeps", [None, 4])
def test_the_drives_periods_compiled_equal_interpreted(
    with_compiled, monkeypatch, harmonics, noise, feedforward, substeps
):
    """The torque interface's step (``fast.DriveStep.step``: the current loop's eight
    samples per ms and their RK4 periods in one call) over the drive's switches, through
    the voltage limit (a 60 N m reference at speed) and back: compiled and interpreted
    agree to the last bit, the drive's outputs included."""
    P = EmlaParameters(
        torque_interface=True,
        flux_harmonics=harmonics,
        measurement_noise=noise,
        current_ff=feedforward,
    )
    if not noise:
        P = P.with_(u_noise=0.0)

    def run():
        plant = EmlaPlant(P, substeps=substeps, x0=0.1)
        rows = []
        for k in range(1200):
            tau_ref = 60.0 if 200 <= k < 260 else 3.0 * np.sin(k * 7e-3)
            plant.step(0.0, 0.0, 1.5e4 if k > 600 else 0.0, float(tau_ref))
            rows.append(
                [
                    plant.x,
                    plant.v,
                    plant.i_q,
                    plant.i_d,
                    plant.tau_m,
                    plant.last_substeps,
                    plant.drive_u_q,
                    plant.drive_u_d,
                    plant.drive_i_q_ref,
                    plant.drive_limited,
                    *plant.y,
                ]
            )
        return plant.step_kind, np.array(rows)

    kind_c, compiled_rows = run()
    monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    kind_i, interpreted_rows = run()
    assert (kind_c, kind_i[:11]) == ("compiled", "interpreted")
    assert compiled_rows[:, 9].max() > 0  # the voltage limit was met
    np.testing.assert_array_equal(compiled_rows, interpreted_rows)


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"x_noise": 2e-6},
        {"quantize_x": False, "flux_harmonics": False},
        {"measurement_noise": False},
        {"supply_disturbance": False},
        {"stiction": True, "k_env": 2e5},
    ],
)
@pytest.mark.parametrize("substeps", [None, 3])
def test_the_voltage_step_compiled_equals_interpreted(
    with_compiled, monkeypatch, changes, substeps
):
    """The voltage interface's step (``fast.VoltageStep.step``: the inverter's command, the
    sub-step rule, the RK4 step, the currents and the sensors in one call) over its
    switches: x noise, the quantizer, the measurement and supply noise, stiction, a fixed
    count and a count set on the running plant; through a command beyond
    ``U_COMMAND_MAX`` and a snapshot; compiled and interpreted agree to the last bit."""
    P = EmlaParameters(**changes)

    def run():
        plant = EmlaPlant(P, substeps=substeps, x0=0.1)
        rows = []
        for k in range(900):
            if k == 300:
                snap = plant.get_snapshot()
            if k == 450:
                plant.set_snapshot(snap)
            if k == 600:
                plant.substeps = 5 if substeps is None else None
            u_q = 1e200 if k == 20 else 120.0 * np.sin(k * 9e-3)
            plant.step(float(u_q), 4.0 * np.cos(k * 0.02), 1.5e4 if k > 500 else 0.0)
            rows.append(
                [
                    plant.x,
                    plant.v,
                    plant.i_q,
                    plant.i_d,
                    plant.x_true,
                    plant.v_true,
                    plant.tau_m,
                    plant.omega_m,
                    plant.last_substeps,
                    *plant.y,
                ]
            )
        return plant.step_kind, np.array(rows)

    kind_c, compiled_rows = run()
    monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    kind_i, interpreted_rows = run()
    assert (kind_c, kind_i[:11]) == ("compiled", "interpreted")
    assert np.ptp(compiled_rows[:, 4]) > 1e-3  # the rod moved
    counts = compiled_rows[:, 8]
    if substeps is None:  # adaptive, then 5 set on the running plant
        assert (counts[600:] == 5).all() and (counts[:600] != 5).any()
    else:  # 3, then the adaptive rule
        assert (counts[:600] == 3).all() and (counts[600:] != 3).any()
    np.testing.assert_array_equal(compiled_rows, interpreted_rows)


@pytest.mark.parametrize("seed", ["emla:1:drive", "emla:7:sensors", 12345])
@pytest.mark.parametrize("drawn", [0, 3])
def test_normals_are_those_of_random_gauss_compiled_and_interpreted(compiled, seed, drawn):
    """``fast.Normals`` (CPython's MT19937 and ``gauss``), compiled and interpreted, from a
    ``random.Random``'s state (an odd number of draws leaves a value pending): the same
    values as ``rng.gauss(0.0, 1.0)`` over more than one refill of the 624 words, and the
    same state after."""
    import random

    for module in (compiled, fast):
        rng = random.Random(seed)
        for _ in range(drawn):
            rng.gauss(0.0, 1.0)
        gen = module.Normals(rng.getstate())
        got = gen.fill(700) + gen.fill(1) + gen.fill(0) + gen.fill(999)
        assert got == [rng.gauss(0.0, 1.0) for _ in range(1700)]
        assert gen.state() == rng.getstate()


def test_normals_refuse_what_is_not_a_random_state(compiled):
    import random

    for module in (compiled, fast):
        with pytest.raises(ValueError, match="not a random.Random state"):
            module.Normals((2, random.Random(1).getstate()[1], None))
        with pytest.raises(ValueError, match="not a random.Random state"):
            module.Normals((3, (1, 2, 3), None))


def test_a_snapshot_moves_between_the_compiled_and_the_interpreted_plant(
    with_compiled, monkeypatch
):
    """The noise streams' state has one form (``random.Random.getstate()``'s): a snapshot
    of a compiled plant continues bit for bit in an interpreted one, and back."""
    P = EmlaParameters(torque_interface=True)

    def steps(plant, n):
        out = []
        for k in range(n):
            plant.step(0.0, 0.0, 1e3, 0.5 + 0.1 * k)
            out.append((plant.x, plant.v, plant.i_q, plant.i_d, *plant.y))
        return out

    a = EmlaPlant(P)
    steps(a, 57)
    snap = a.get_snapshot()
    want = steps(a, 200)
    monkeypatch.setenv(plant_module.STEP_ENV, "interpreted")
    b = EmlaPlant(P)
    assert b.step_kind.startswith("interpreted")
    b.set_snapshot(snap)
    assert steps(b, 200) == want
    snap_b = b.get_snapshot()
    monkeypatch.delenv(plant_module.STEP_ENV)
    c = EmlaPlant(P)
    assert c.step_kind == "compiled"
    c.set_snapshot(snap_b)
    assert steps(c, 50) == steps(b, 50)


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


def _both_forms(scn, fmu_dir, record, monkeypatch):
    """The DRS-BLF run of ``scn`` through the FMUs with the compiled plant step and law,
    then with both interpreted: the two recordings.  ("compiled" makes an FMU without its
    compiled form fail to initialize, so neither run falls back unnoticed.)"""
    from cosim.master import Master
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
    from cosim.scenario import load_scenario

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
    from cosim.scenario import load_scenario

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
    """The plant FMU carries the compiled step, the DRS-BLF FMUs the compiled law; the PID,
    the trajectory and the load profile bundle those packages but run neither, and carry
    no compiled module (``emla_spec.registry.FmuEntry.compiled``)."""
    carried = {}
    for fmu in sorted(fmu_dir.glob("*.fmu")):
        with zipfile.ZipFile(fmu) as zf:
            carried[fmu.stem] = sorted(
                n.split("/")[-1]
                for n in zf.namelist()
                if n.startswith("resources/") and n.endswith(".so")
            )
    assert carried["EmlaPlant"] == ["_fast_compiled.abi3.so"]
    assert carried["DrsBlfController"] == ["_drs_blf_law_compiled.abi3.so"]
    assert carried["DrsBlfIController"] == ["_drs_blf_law_compiled.abi3.so"]
    for model in ("PidController", "QuinticTrajectory", "LoadProfile"):
        assert carried[model] == [], model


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
from cosim.master import Master
from cosim.scenario import load_scenario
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
        with zipfile.ZipFile(out / "EmlaPlant.fmu") as zf:
            has = any(n.endswith(".abi3.so") for n in zf.namelist())
        assert has == (kind == "compiled")
    meta, err, rec = runs["no-compiler"]
    assert meta["loop"].startswith("interpreted (")
    said = " ".join(sum(meta["messages"].values(), []))
    assert "plant step: interpreted (no compiled step" in said
    assert "controller law: interpreted (no compiled law" in said
    assert "the plant runs its interpreted step instead of the compiled one" in err
    assert "the DRS-BLF controllers run their interpreted law" in err
    c_meta, _, c_rec = runs["compiled"]
    assert c_meta["loop"] == "compiled"
    c_said = " ".join(sum(c_meta["messages"].values(), []))
    assert "plant step: compiled" in c_said and "controller law: compiled" in c_said
    np.testing.assert_array_equal(rec, c_rec)
    names = list(meta["names"])
    assert np.ptp(rec[:, names.index("plant.drive_u_q")]) > 1.0  # the drive worked
