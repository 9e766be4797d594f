"""``emla-cosim export-fmu``: the closed loop as one FMU (cosim.ssp.container, docs/container.md).

Its recording in fmpy bit-identical to ``emla-cosim run`` in both interfaces, with the
load force driven by the host, and with Gauss-Seidel as the container's sequential mode;
the same FMU in libcosim and ecos; its model description (units, DefaultExperiment); the refusals
before any build; fmucontainer on an exported SSP."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers_ssp import PRINT_TOL, REPO, _skip_or_fail

from cosim import cli
from cosim.experiment.runner import run_one
from cosim.experiment.scenario import load_scenario
from cosim.results.recording import Recording
from cosim.ssp import container as C

pytest.importorskip("fmu_manipulation_toolbox")

SHORT = REPO / "scenarios" / "short.toml"
H = 1e-3
#: what the container's runtime library (fmu-manipulation-toolbox 2.0) logs at every
#: instantiation, whatever the model (docs/container.md, "Log")
RUNTIME_LINES = {
    (1, "FMUContainer 'V2.0'"),
    (3, "Solver configure...."),
    (1, "Container use PARALLEL mode with MONO thread."),
}


def _export(tmp_path, *args) -> Path:
    out = tmp_path / "loop.fmu"
    rc = cli.main(["export-fmu", *args, "--out", str(out)])
    assert rc == 0 and out.is_file()
    return out


def _fmpy(fmu, stop, inputs=None):
    """The FMU's outputs in fmpy every step, rows t_0..t_N, and what it logged."""
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(str(fmu), validate=True)
    names = [v.name for v in md.modelVariables if v.causality == "output"]
    log: list[tuple[int, str]] = []

    def logger(env, instance, status, category, message):
        log.append((status, message.decode()))

    res = simulate_fmu(
        str(fmu), stop_time=stop, step_size=H, output_interval=H, output=names, input=inputs,
        logger=logger,
    )  # fmt: skip
    return res, names, log


def _assert_equal(res, names, rec, shift=()):
    """Every output equal, row by row, to the run's channel of that name (``shift``: the
    outputs the container shows one row later)."""
    n = len(rec)
    assert len(res) == n + 1  # fmpy's last row is t_N, the run's t_N-1
    for name in names:
        got = res[name][1 : n + 1] if name in shift else res[name][:n]
        np.testing.assert_array_equal(got, rec[name], err_msg=name)
    assert np.ptp(rec["x_ref"]) > 0.01 and np.ptp(rec["F_L"]) == 25000.0  # a move, the step


@pytest.mark.slow
def test_voltage_fmu_in_fmpy_is_bit_identical_to_emla_cosim_run(fmu_dir, tmp_path, capsys):
    """scenarios/short.toml exported as it is and simulated by fmpy for its 20 s: every
    output (x, x_ref, x_true, currents, torque, F_L, u_q, constraint events...) equals the
    recording of ``emla-cosim run`` bit for bit; the build says what it left unconnected
    and the FMU logs only the runtime library's three lines."""
    fmu = _export(tmp_path, str(SHORT), "--fmu-dir", str(fmu_dir))
    said = capsys.readouterr().out
    assert "plant.tau_ref is not read by the plant" in said and "ERROR" not in said
    out = tmp_path / "run"
    assert cli.main(["run", str(SHORT), "--controller", "drs-blf", "--fmu-dir", str(fmu_dir),
                     "--out", str(out), "--no-plots", "--full-precision", "-q"]) == 0  # fmt: skip
    rec = Recording.load(out / "short_drs-blf.npz")
    res, names, log = _fmpy(fmu, 20.0)
    assert {"x", "x_ref", "v", "x_true", "i_q", "i_d", "tau_m", "F_L", "constraint_events"} <= set(
        names
    )
    _assert_equal(res, names, rec)
    assert set(log) == RUNTIME_LINES


@pytest.mark.slow
def test_torque_fmu_and_a_host_driven_load_are_bit_identical(fmu_dir, tmp_path):
    """The torque interface (tau_ref into the plant's drive, the drive's outputs shown);
    then --load-input: the host feeds F_L (here the run's own load force) and gets the
    same run."""
    fmu = _export(tmp_path, str(SHORT), "--interface", "torque", "--fmu-dir", str(fmu_dir))
    scn = dataclasses.replace(load_scenario(SHORT, interface="torque"), duration=11.0)
    rec, _ = run_one(scn, "drs-blf", fmu_dir, progress=False)
    res, names, _ = _fmpy(fmu, 11.0)
    assert {"tau_ref", "drive_u_q", "drive_i_q_ref"} <= set(names)
    _assert_equal(res, names, rec)

    scn = dataclasses.replace(load_scenario(SHORT), duration=11.0)
    rec, _ = run_one(scn, "drs-blf", fmu_dir, progress=False)
    notes: list[str] = []
    fmu = C.export_fmu(
        scn, "drs-blf", fmu_dir, tmp_path / "driven.fmu", load_input=True, notes=notes
    )
    from fmpy import read_model_description

    assert notes[0].startswith("note: the scenario's load is left out: F_L (N) is the")
    (f_l,) = [v for v in read_model_description(str(fmu)).modelVariables if v.name == "F_L"]
    assert (f_l.causality, f_l.unit) == ("input", "N")
    force = np.array(
        list(zip(rec["time"], rec["plant.F_L"], strict=True)),
        dtype=[("time", float), ("F_L", float)],
    )
    res, names, _ = _fmpy(fmu, 11.0, inputs=force)
    assert "F_L" not in names
    _assert_equal(res, names, rec)


@pytest.mark.slow
def test_gauss_seidel_is_the_sequential_container(fmu_dir, tmp_path):
    """--algorithm gauss-seidel: the container's sequential mode, the controller first and
    the plant before the load profile: the plant's signals equal our Gauss-Seidel run bit
    for bit; the controller's outputs show the command of t_k at t_k+1 (read after its
    step, ours before the plant's)."""
    scn = dataclasses.replace(load_scenario(SHORT), duration=11.0, algorithm="gauss-seidel")
    system = C.ssp_system(scn, "drs-blf", fmu_dir)
    from fmpy import read_model_description

    feed = {c.name: C._feedthrough(read_model_description(str(c.fmu))) for c in system.components}
    assert C.sequential_order(system, feed) == ["controller", "trajectory", "plant", "load"]
    notes: list[str] = []
    fmu = C.export_fmu(scn, "drs-blf", fmu_dir, tmp_path / "gs.fmu", notes=notes)
    assert "stepped in the order controller, trajectory, plant, load" in notes[-1]
    rec, _ = run_one(scn, "drs-blf", fmu_dir, progress=False)
    res, names, log = _fmpy(fmu, 11.0)
    late = {n for n in names if n in ("u_q", "u_d", "tau_ref", "i_q_ref", "e_1", "e_2")}
    late.add("constraint_events")
    _assert_equal(res, names, rec, shift=late)
    assert (1, "Container use SEQUENTIAL mode.") in log


@pytest.mark.slow
def test_libcosim_and_ecos_run_the_fmu(fmu_dir, tmp_path, native_tool):
    """The same FMU in libcosim (OSP's C++ master through FMI Library): rows t_1..t_N equal
    our run's bit for bit, FMI Library reports no problem with the model description; in
    the ecos CLI (a native process): rows t_0..t_N-1 equal to its 6-decimal print."""
    scn = dataclasses.replace(load_scenario(SHORT), duration=2.0)
    fmu = C.export_fmu(scn, "drs-blf", fmu_dir, tmp_path / "loop.fmu")
    rec, _ = run_one(scn, "drs-blf", fmu_dir, progress=False)
    (tmp_path / "in.csv").write_text("time\n0\n")
    out = tmp_path / "libcosim.csv"
    script = REPO / "tools" / "native_host" / "run_libcosim.py"
    r = subprocess.run(
        [sys.executable, str(script), str(fmu), "-i", str(tmp_path / "in.csv"), "-o", str(out),
         "--stop-time", "2.0"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    if r.returncode != 0 and "libcosimpy" in r.stderr and "install" in r.stderr:
        _skip_or_fail(f"libcosimpy (PyPI) unavailable: {r.stderr[-500:]}")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "FMI Library" not in r.stderr, r.stderr
    lc = np.genfromtxt(out, delimiter=",", names=True)
    assert len(lc) == len(rec)
    signals = ("x", "x_true", "x_ref", "i_q", "tau_m", "u_q", "constraint_events")
    for name in signals:
        np.testing.assert_array_equal(lc[name][:-1], rec[name][1:], err_msg=name)

    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        _skip_or_fail(f"native FMI host (ecos from PyPI ecospy + Debian libtbb12): {exc}")
    csv = run_native.run(fmu, tmp_path / "in.csv", tmp_path / "ecos.csv", stop_time=2.0)
    e = np.genfromtxt(csv, delimiter=",", names=True, deletechars="")
    assert len(e) == len(rec) + 1
    for name in signals:
        np.testing.assert_allclose(e[name][:-1], rec[name], rtol=0, atol=PRINT_TOL, err_msg=name)


def test_model_description_units_experiment_and_notes(fmu_dir, tmp_path):
    """Outputs with their units and descriptions, the scenario's duration and step as the
    DefaultExperiment, valid for fmpy; the build's notes say what is intended, no line of
    the toolbox's ERROR kind."""
    from fmpy import read_model_description

    scn = dataclasses.replace(load_scenario(SHORT), duration=3.5, step_size=0.002)
    notes: list[str] = []
    fmu = C.export_fmu(scn, "pid", fmu_dir, tmp_path / "pid.fmu", notes=notes)
    md = read_model_description(str(fmu), validate=True)
    de = md.defaultExperiment
    assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (0.0, 3.5, 0.002)
    outs = {v.name: v for v in md.modelVariables if v.causality == "output"}
    units = {n: v.unit for n, v in outs.items()}
    assert units["x"] == "m" and units["v"] == "m/s" and units["i_q"] == "A"
    assert units["tau_m"] == "N.m" and units["F_L"] == "N" and units["u_q"] == "V"
    assert "constraint_events" not in outs  # the PID has none
    assert outs["x_true"].description == "True (noise-free) rod position"
    assert {u.name for u in md.unitDefinitions} >= {"m", "m/s", "A", "N.m", "N", "V"}
    assert "time" not in {v.name for v in md.modelVariables}
    assert "pid" in md.description and "short" in md.description
    assert notes == [
        "note: plant.tau_ref is not read by the plant with this interface; it keeps its start "
        "value (voltage interface)",
        "note: the controller and the plant feed each other; the container propagates their "
        "initial values once, as our master does",
    ]
    with zipfile.ZipFile(fmu) as zf:  # the start values the scenario gives
        start = json.loads(zf.read("resources/03/resources/start_values.json"))
    assert start["x0"] == 0.045 and start["seed"] == 1


# --- refusals, before anything is built -------------------------------------------------


@pytest.mark.parametrize(
    "args, message",
    [
        (["--controller", "nope"], r"--controller 'nope': not one of ours"),
        (["--out", "{tmp}/folder"], r"--out .*folder: is a folder"),
        (["--out", "{tmp}/afile/loop.fmu"], r"--out folder .*afile is not a folder"),
        (["--out", "{tmp}/loop.zip"], r"--out .*loop.zip: the file name must end in .fmu"),
    ],
)
def test_bad_input_is_refused_before_any_build(tmp_path, capsys, args, message):
    import re

    (tmp_path / "folder").mkdir()
    (tmp_path / "afile").write_text("x")
    never = tmp_path / "fmus"  # ensure_fmus would build here
    argv = [a.format(tmp=tmp_path) for a in args]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "loop.fmu")]
    assert cli.main(["export-fmu", str(SHORT), "--fmu-dir", str(never), *argv]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert not never.exists() and not (tmp_path / "loop.fmu").exists()


def test_a_scenario_with_a_users_fmu_is_refused(hydraulic, tmp_path):
    text = (REPO / "examples" / "hydraulic_load" / "hydraulic.toml").read_text()
    text = text.replace("../../build/hydraulic/HydraulicLoad.fmu", str(hydraulic))
    text = text.replace("../../cosim/params/", str(REPO / "cosim" / "params") + "/")
    (tmp_path / "hyd.toml").write_text(text)
    scn = load_scenario(tmp_path / "hyd.toml")
    with pytest.raises(C.ContainerError, match=r"load is the user's FMU HydraulicLoad.fmu"):
        C.check_request(scn, "drs-blf", tmp_path / "loop.fmu")


def test_a_failed_build_leaves_no_file(fmu_dir, tmp_path, monkeypatch):
    """The toolbox failing half-way: no FMU, no temporary file, the earlier FMU kept."""
    from fmu_manipulation_toolbox.container import FMUContainer, FMUContainerError

    def broken(self, *a, **k):
        (self.fmu_directory / "loop.fmu").write_bytes(b"half")
        raise FMUContainerError("disk full")

    monkeypatch.setattr(FMUContainer, "make_fmu", broken)
    out = tmp_path / "loop.fmu"
    out.write_bytes(b"earlier")
    with pytest.raises(C.ContainerError, match=r"could not build loop.fmu: disk full"):
        C.export_fmu(load_scenario(SHORT), "drs-blf", fmu_dir, out)
    assert out.read_bytes() == b"earlier" and sorted(tmp_path.iterdir()) == [out]


# --- fmucontainer on the exported SSP -------------------------------------------------------


def test_fmucontainer_takes_an_exported_ssp_with_its_outputs(fmu_dir, tmp_path):
    """export-ssp --system-outputs, then fmucontainer's own SSP path (the Assembly API
    the fmucontainer command runs): a container whose outputs are the loop's signals."""
    from fmpy import read_model_description
    from fmu_manipulation_toolbox.assembly import Assembly

    ssp = tmp_path / "short.ssp"
    assert cli.main(["export-ssp", str(SHORT), "--fmu-dir", str(fmu_dir), "-o", str(ssp),
                     "--system-outputs"]) == 0  # fmt: skip
    from fmpy.ssp.ssd import read_ssd

    from cosim.ssp.reader import load_ssp

    ssd = read_ssd(str(ssp), validate=True)  # the SSP 1.0 schema
    assert [c.name for c in ssd.system.connectors][:3] == ["x_ref", "v_ref", "x"]
    assert len(load_ssp(ssp).system.connections) == 9  # ours runs it as before
    Assembly("short.ssp", fmu_directory=tmp_path).make_fmu()
    md = read_model_description(str(tmp_path / "short.fmu"), validate=True)
    outs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert {"x", "x_ref", "v", "i_q", "i_d", "tau_m", "F_L", "u_q", "constraint_events"} <= set(
        outs
    )
