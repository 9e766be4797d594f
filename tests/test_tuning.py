"""Jaya tuning over FMU parameters: lowers eq 67, feeds `run`, resumes, runs on Dask."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.experiment.gains import GainsFileError, read_gain_file
from cosim.studies.campaign import draw_samples, run_campaign, summarize
from cosim.tuning.outputs import write_outputs
from cosim.tuning.tune import TuningError, tune

REPO = Path(__file__).resolve().parents[1]
HAS_DISTRIBUTED = importlib.util.find_spec("distributed") is not None


@pytest.fixture(scope="module")
def tiny_scenario(tmp_path_factory):
    """1.5 s: the 5 mm offset converging, and the start of a stroke."""
    p = tmp_path_factory.mktemp("scn") / "tiny.toml"
    p.write_text(
        'name = "tiny"\nduration = 1.5\ncontrollers = ["drs-blf", "pid"]\n'
        '[trajectory]\nwaypoints = "0:0.05; 0.5:0.05; 1.5:0.06"\n'
        "[plant]\nx0 = 0.045\nseed = 3\n[criteria]\nmax_abs_e1 = 0.010\n"
    )
    return p


def cli(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], cwd=REPO, capture_output=True, text=True, **kw
    )


@pytest.mark.slow
def test_short_tuning_lowers_the_objective_and_run_uses_the_gains(fmu_dir, tiny_scenario, tmp_path):
    out = tmp_path / "tune"
    r = cli(
        "tune",
        str(tiny_scenario),
        "--controller",
        "drs-blf",
        "--population",
        "4",
        "--generations",
        "3",
        "--seed",
        "3",
        "--workers",
        "1",
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(out),
        "--objective",
        "eq67",
        "--delay-margin",  # the cost of the nominal loop alone, which `run` reproduces below
        "0",
        "-q",
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "drs-blf_gains.json").read_text())
    hist = np.genfromtxt(out / "drs-blf_history.csv", delimiter=",", names=True)
    assert hist["best_cost"][-1] < hist["best_cost"][0]  # it lowered eq 67
    assert doc["cost"] == pytest.approx(hist["best_cost"][-1]) and doc["objective"] == "eq67"
    assert doc["seed"] == 3 and "emla-cosim" in doc["command"]
    assert (out / "drs-blf_gains.ssv").exists() and (out / "drs-blf_objective.png").exists()
    assert dict(read_gain_file(out / "drs-blf_gains.ssv").values) == pytest.approx(
        doc["parameters"]
    )
    # `emla-cosim run --gains` uses them: its recorded eq-67 objective equals the tuning's
    res = tmp_path / "run"
    r = cli(
        "run",
        str(tiny_scenario),
        "--controller",
        "drs-blf",
        "--gains",
        str(out / "drs-blf_gains.json"),
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(res),
        "--no-plots",
        "-q",
    )
    assert r.returncode == 0, r.stderr
    m = json.loads((res / "tiny_metrics.json").read_text())["drs-blf"]["metrics"]
    assert m["objective_eq67"] == pytest.approx(doc["cost"], rel=1e-12)


@pytest.mark.slow
def test_resume_after_a_killed_run_equals_an_uninterrupted_run(fmu_dir, tiny_scenario, tmp_path):
    common = [
        "tune",
        str(tiny_scenario),
        "--controller",
        "pid",
        "--population",
        "3",
        "--generations",
        "5",
        "--seed",
        "5",
        "--workers",
        "1",
        "--fmu-dir",
        str(fmu_dir),
        "-q",
        "--command-line",
        "x",
    ]
    r = cli(*common, "--out", str(tmp_path / "full"))
    assert r.returncode == 0, r.stderr
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", *common, "--out", str(killed)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ck = killed / "pid_checkpoint.json"
    t0 = time.time()
    while time.time() - t0 < 120:
        if ck.exists():
            try:
                if json.loads(ck.read_text())["generation"] >= 2:
                    break
            except ValueError:
                pass
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "pid_gains.json").exists()  # it really died before the end
    r = cli(*common, "--out", str(killed), "--resume")
    assert r.returncode == 0, r.stderr
    a = json.loads((tmp_path / "full" / "pid_gains.json").read_text())
    b = json.loads((killed / "pid_gains.json").read_text())
    assert a["parameters"] == b["parameters"] and a["cost"] == b["cost"]
    assert (tmp_path / "full" / "pid_history.csv").read_text() == (
        killed / "pid_history.csv"
    ).read_text()


@pytest.mark.slow
@pytest.mark.skipif(
    not HAS_DISTRIBUTED,
    reason="distributed is not importable: the dask "
    "extra is not installed (pip install -e '.[dask]')",
)
def test_processes_and_dask_local_cluster_give_the_serial_result(fmu_dir, tiny_scenario):
    import distributed

    kw = dict(population=3, generations=2, seed=11, progress=False)
    serial, _ = tune(tiny_scenario, "drs-blf", fmu_dir, workers=1, **kw)
    procs, _ = tune(tiny_scenario, "drs-blf", fmu_dir, workers=2, **kw)
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    try:
        dask_res, _ = tune(
            tiny_scenario, "drs-blf", fmu_dir, scheduler=cluster.scheduler_address, **kw
        )
    finally:
        cluster.close()
    np.testing.assert_array_equal(serial.x, procs.x)
    np.testing.assert_array_equal(serial.x, dask_res.x)
    assert serial.history == procs.history == dask_res.history


def test_bound_penalty_is_the_relative_excess_over_rho():
    from cosim.tuning.objective import bound_penalty

    rec = {
        "controller.e_1": np.array([0.0, 0.011, -0.005]),  # 10 % over rho_1 = 0.01
        # subsystem 2: the larger of v - v_ref (inside, 0.4 rho_2) and the controller's
        # own e_2 (the DRS-BLF's v - v_ref - u1, its barrier's argument: 20 % over rho_2)
        "plant.v": np.array([0.03, 0.01]),
        "trajectory.v_ref": np.array([0.02, 0.03]),
        "controller.e_2": np.array([0.06, 0.0]),
        "controller.e_3": np.array([-90.0]),  # 50 % over rho_3 = 60
        "controller.e_4": np.array([0.0]),
    }
    assert bound_penalty(rec, (0.01, 0.05, 60.0, 20.0)) == pytest.approx(0.1 + 0.2 + 0.5)
    # with the law's own e_2 inside, v - v_ref decides (here 40 % over)
    rec["controller.e_2"] = np.array([0.0, 0.0])
    rec["trajectory.v_ref"] = np.array([0.1, 0.03])
    assert bound_penalty(rec, (0.01, 0.05, 60.0, 20.0)) == pytest.approx(0.1 + 0.4 + 0.5)
    rec["trajectory.v_ref"] = np.array([0.02, 0.03])
    # plus the fraction of samples with a voltage command at its limit
    rec["controller.u_q"] = np.array([0.0, 300.0, 10.0, -300.0])
    rec["controller.u_d"] = np.array([75.0, 0.0, 0.0, 0.0])
    lim = ((-300.0, 300.0), (-75.0, 75.0))
    assert bound_penalty(rec, (0.01, 0.05, 60.0, 20.0), lim) == pytest.approx(0.6 + 0.75)
    # plus the relative excess of the peak q current over the torque limit's current
    rec["plant.i_q"] = np.array([10.0, -95.26, 50.0])  # 10 % over 86.6 A
    assert bound_penalty(rec, (0.01, 0.05, 60.0, 20.0), lim, 86.6) == pytest.approx(
        0.6 + 0.75 + 0.1
    )
    rec["plant.i_q"] = np.array([86.6])
    assert bound_penalty(rec, (0.01, 0.05, 60.0, 20.0), lim, 86.6) == pytest.approx(1.35)


def test_a_bound_margin_counts_the_excess_over_that_fraction_of_each_bound():
    from cosim.tuning.objective import bound_penalty

    rho = (0.01, 0.05, 60.0, 20.0)
    rec = {
        "controller.e_1": np.array([0.0095]),  # inside rho_1, 5.6 % over 0.9 rho_1
        "plant.v": np.array([0.0]),
        "trajectory.v_ref": np.array([0.0]),
        "controller.e_2": np.array([0.04]),  # inside 0.9 rho_2 = 0.045
        "controller.e_3": np.array([-57.0]),  # inside rho_3, 5.6 % over 0.9 rho_3
        "controller.e_4": np.array([0.0]),
        "plant.i_q": np.array([86.6]),  # the torque limit's current keeps no margin
    }
    assert bound_penalty(rec, rho, None, 86.6) == 0.0
    assert bound_penalty(rec, rho, None, 86.6, margin=0.1) == pytest.approx(2 * (0.95 / 0.9 - 1))


@pytest.mark.parametrize("margin", [1.0, -0.1, float("nan"), True, "0.1"])
def test_a_bound_margin_outside_0_1_is_refused_naming_it(fmu_dir, tiny_scenario, margin):
    with pytest.raises(TuningError, match=r"bound_margin=.* must be a fraction in \[0, 1\)"):
        tune(tiny_scenario, "pid", fmu_dir, bound_margin=margin, progress=False)


def test_cli_refuses_a_bound_margin_of_one():
    r = cli("tune", "--controller", "pid", "--bound-margin", "1")
    assert r.returncode == 2 and "--bound-margin" in r.stderr and "[0, 1)" in r.stderr


def test_bounds_objective_penalizes_a_start_that_leaves_the_bounds(fmu_dir, tiny_scenario):
    """Same gains, both objectives: the penalized cost is larger exactly when a bound is
    left (a 98 N m start against the 5 mm offset exceeds rho_3)."""
    from cosim.design.boxes import Box
    from cosim.tuning.objective import TuningSpec, evaluate

    names = ("epsilon_2",)
    box = Box(10.0, 1e5)
    base = dict(
        scenario=str(tiny_scenario),
        controller="drs-blf",
        gain_names=names,
        fmu_dir=str(fmu_dir),
        boxes=((box.lo, box.hi, box.log),),
    )
    gentle = [box.unit(2000.0)]
    harsh = [box.unit(14000.0)]  # within the gain margin (limit about 29000)
    f_eq = evaluate(TuningSpec(**base, objective="eq67"), harsh)
    f_pen = evaluate(TuningSpec(**base, objective="eq67+bounds"), harsh)
    assert f_pen > f_eq + 0.1
    g_eq = evaluate(TuningSpec(**base, objective="eq67"), gentle)
    g_pen = evaluate(TuningSpec(**base, objective="eq67+bounds"), gentle)
    assert g_pen == g_eq


def test_default_objective_is_eq67_normalised_by_rho_plus_the_constraint_terms(
    fmu_dir, tiny_scenario
):
    """eq67n+bounds of a candidate equals the normalised eq 67 of the same run through
    `run_one` (its metrics), plus 10 times the constraint terms (none left here)."""
    from cosim.design.boxes import Box
    from cosim.experiment.runner import run_one
    from cosim.experiment.scenario import load_scenario
    from cosim.tuning.objective import DEFAULT_OBJECTIVE, TuningSpec, evaluate

    assert DEFAULT_OBJECTIVE == "eq67n+bounds"
    box = Box(10.0, 1e5)
    spec = TuningSpec(
        scenario=str(tiny_scenario),
        controller="drs-blf",
        gain_names=("epsilon_2",),
        fmu_dir=str(fmu_dir),
        boxes=((box.lo, box.hi, box.log),),
    )
    f = evaluate(spec, [box.unit(2000.0)])
    scn = load_scenario(tiny_scenario)
    scn.controller_parameters["drs-blf"]["epsilon_2"] = 2000.0
    rec, figs = run_one(scn, "drs-blf", fmu_dir, progress=False)
    assert figs["constraint_events"] == 0 and figs["peak_e2_over_rho2"] < 1
    assert f == pytest.approx(figs["objective_normalised"], rel=1e-12)
    e1, e2 = rec["x"] - rec["x_ref"], rec["v"] - rec["v_ref"]
    assert f == pytest.approx(
        np.sqrt(np.mean(e1**2) / 0.010**2 + np.mean(e2**2) / 0.05**2), rel=1e-9
    )


def test_the_tracking_term_is_taken_over_the_tracking_windows(fmu_dir, tmp_path):
    """With tracking windows ([metrics]), the tuning's tracking term leaves the start
    segment out: the 5 mm offset in [0, 0.8) s does not count, the constraint terms (none
    left here) still would; the cost is the run's windowed normalised eq 67."""
    from cosim.design.boxes import Box
    from cosim.experiment.runner import run_one
    from cosim.experiment.scenario import load_scenario
    from cosim.results.metrics import objective_normalised
    from cosim.tuning.objective import TuningSpec, evaluate

    p = tmp_path / "win.toml"
    p.write_text(
        'name = "win"\nduration = 1.5\ncontrollers = ["drs-blf"]\n'
        '[trajectory]\nwaypoints = "0:0.05; 0.8:0.05; 1.5:0.06"\n'
        "[plant]\nx0 = 0.045\nseed = 3\n"
        "[metrics]\nconvergence = [0.0, 0.8]\nunloaded = [0.8, 1.5]\n"
    )
    box = Box(10.0, 1e5)
    spec = TuningSpec(
        scenario=str(p),
        controller="drs-blf",
        gain_names=("epsilon_2",),
        fmu_dir=str(fmu_dir),
        boxes=((box.lo, box.hi, box.log),),
    )
    f = evaluate(spec, [box.unit(2000.0)])
    scn = load_scenario(p)
    scn.controller_parameters["drs-blf"]["epsilon_2"] = 2000.0
    rec, figs = run_one(scn, "drs-blf", fmu_dir, progress=False)
    assert figs["constraint_events"] == 0
    assert f == pytest.approx(figs["objective_normalised"], rel=1e-12)
    t = rec["time"]
    on = t >= 0.8
    e1, e2 = rec["x"] - rec["x_ref"], rec["v"] - rec["v_ref"]
    assert f == pytest.approx(objective_normalised(e1[on], e2[on], 0.010, 0.05), rel=1e-12)
    # and it is not the whole-run term
    assert abs(objective_normalised(e1, e2, 0.010, 0.05) - f) > 0.01


def test_failing_candidates_cost_infinity(fmu_dir, tiny_scenario):
    """Gains so high that the plant FMU errors out (non-finite) or diverges: each such
    candidate is scored +inf (the tuning goes on through all 4 evaluations), and a tuning
    in which none is finite is an error, not a random "best" (tests/test_tuning_refusals.py)."""
    with pytest.raises(TuningError, match="pid: none of the 4 evaluations gave a finite cost"):
        tune(
            tiny_scenario,
            "pid",
            fmu_dir,
            gains=["Kp_x"],
            bounds={"Kp_x": (1e9, 1e12)},
            population=2,
            generations=1,
            seed=0,
            progress=False,
        )


@pytest.mark.slow
def test_bad_tuning_input(fmu_dir, tiny_scenario, tmp_path):
    with pytest.raises(TuningError, match="unknown gain name 'gamma_1'"):
        tune(tiny_scenario, "drs-blf", fmu_dir, gains=["gamma_1"], progress=False)
    with pytest.raises(TuningError, match=r"search box \(2, 1\) must have 0 < lo < hi"):
        tune(
            tiny_scenario,
            "drs-blf",
            fmu_dir,
            gains=["beta_1"],
            bounds={"beta_1": (2, 1)},
            progress=False,
        )
    with pytest.raises(TuningError, match=r"population=1 must be an integer >= 2"):
        tune(tiny_scenario, "drs-blf", fmu_dir, population=1, progress=False)
    with pytest.raises(TuningError, match=r"cannot reach the Dask scheduler.*Hint: start one"):
        tune(
            tiny_scenario,
            "drs-blf",
            fmu_dir,
            scheduler="tcp://127.0.0.1:9",
            population=2,
            generations=0,
            progress=False,
        )
    ck = tmp_path / "ck.json"
    tune(  # seed 2: one of its two candidates has the gain margin (a finite cost)
        tiny_scenario,
        "pid",
        fmu_dir,
        population=2,
        generations=0,
        seed=2,
        checkpoint=ck,
        progress=False,
    )
    with pytest.raises(TuningError, match="different problem"):
        tune(
            tiny_scenario,
            "pid",
            fmu_dir,
            population=3,
            generations=1,
            seed=2,
            checkpoint=ck,
            resume=True,
            progress=False,
        )


def test_outputs_and_gain_files(fmu_dir, tiny_scenario, tmp_path):
    res, names = tune(
        tiny_scenario, "pid", fmu_dir, population=2, generations=1, seed=2, progress=False
    )
    paths = write_outputs(
        res, names, "pid", tmp_path, command="test", seed=2, scenario=str(tiny_scenario)
    )
    assert set(paths) == {"gains", "ssv", "history", "plot"}
    gains = read_gain_file(paths["gains"])
    assert gains.controller == "pid" and dict(gains.values) == pytest.approx(
        dict(zip(names, map(float, res.x), strict=True))
    )
    # the parameter object is made once, from the defaults and the file's values
    assert gains.parameters().Kp_x == pytest.approx(gains.values["Kp_x"])
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(GainsFileError, match=r"--gains .*bad\.json"):
        read_gain_file(bad)


@pytest.mark.parametrize("interface", ["voltage", "torque"])
def test_robustness_campaign_small(fmu_dir, tiny_scenario, interface):
    """Also in the torque interface, whose metrics read the drive's recorded voltages."""
    s1, s2 = draw_samples(4, seed=1), draw_samples(4, seed=1)
    assert s1 == s2 and draw_samples(4, seed=2) != s1
    res = run_campaign(tiny_scenario, fmu_dir, samples=3, seed=1, workers=1, interface=interface)
    summ = summarize(res)
    for c in ("drs-blf", "pid"):
        assert summ[c]["n"] == 3 and summ[c]["failed_runs"] == 0
        assert summ[c]["position_error"]["median"] > 0
    # the samples really differ: different plants give different errors
    pe = [r["position_error"] for r in res["drs-blf"]]
    assert len(set(pe)) == 3


def test_shipped_default_gains_come_from_a_recorded_tuning_run():
    for c in ("drs-blf", "pid"):
        doc = json.loads((REPO / "cosim" / "params" / f"{c}_gains.json").read_text())
        # from `emla-cosim tune`, or from `emla-cosim study` (the seed its --pick chose)
        assert doc["command"].startswith(("emla-cosim tune", "emla-cosim study"))
        assert "seed" in doc
        assert (REPO / "cosim" / "params" / f"{c}_history.csv").exists()
        assert doc["evaluations"] == doc["population"] * (doc["generations"] + 1)


def test_a_gains_parameter_set_has_the_ssp_prefixes_ecos_needs(tmp_path):
    """ecos (pugixml) matches element names literally: a tuning's .ssv, written by a
    process that never loaded the SSP export, still says ``ssv:``, not ElementTree's
    ``ns0:``; so does every committed one."""
    out = tmp_path / "g.ssv"
    code = (
        "import sys; from cosim.ssp.parameter_sets import write_parameter_set; "
        "write_parameter_set(sys.argv[1], 'controller', {'Kp_x': 1.0}); "
        "assert 'cosim.ssp.export' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code, str(out)], cwd=REPO, check=True)
    assert out.read_text().splitlines()[1].startswith("<ssv:ParameterSet ")
    committed = sorted((REPO / "cosim" / "params").rglob("*.ssv"))
    assert committed and [p.name for p in committed if b"<ns0:" in p.read_bytes()] == []


@pytest.mark.skipif(os.environ.get("EMLA_SKIP_SLOW") == "1", reason="slow")
def test_cli_tune_unknown_gain_exit_code(fmu_dir, tiny_scenario):
    r = cli("tune", str(tiny_scenario), "--gains", "beta_9", "--fmu-dir", str(fmu_dir))
    assert r.returncode == 2 and "unknown gain name 'beta_9'" in r.stderr
