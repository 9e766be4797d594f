"""The seed study: each controller tuned with 5 seeds at a tiny budget, the scenario run
with every seed's gains, median and range over the seeds, the committed lowest-cost gains."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.base.errors import CosimError
from cosim.studies.study import best_seed, median_seed, parse_seeds, run_study, spread

REPO = Path(__file__).resolve().parents[1]
#: five seeds each of whose tiny tunings (3 x 3 evaluations) has a finite evaluation for
#: every controller: a tuning with none is an error (tests/test_tuning_refusals.py), and
#: seeds 4 and 5 have none for the PID and the DRS-BLF in this scenario
SEEDS = [1, 2, 3, 7, 9]


def test_seed_lists_and_the_median_seed():
    assert parse_seeds("1, 2,3,4,5") == [1, 2, 3, 4, 5]
    for bad, msg in (
        ("1,1,2", "seed 1 is given twice"),
        ("1,x", "'x' is not an integer"),
        ("4", "at least 2 seeds"),
        ("1,-2", "seed -2 must be >= 0"),
    ):
        with pytest.raises(CosimError, match=msg):
            parse_seeds(bad)
    assert median_seed({1: 0.3, 2: 0.1, 3: 0.2, 4: math.inf, 5: 0.25}) == 5
    assert median_seed({7: 2.0, 8: 1.0}) == 8  # even count: the lower middle one
    assert best_seed({1: 0.3, 2: 0.1, 3: 0.2, 4: math.inf, 5: 0.25}) == 2
    assert best_seed({4: 1.0, 2: 1.0, 9: 3.0}) == 2  # a tie: the lowest seed


def test_an_unknown_pick_is_refused_before_anything_runs(tmp_path):
    with pytest.raises(CosimError, match="--pick 'worst': expected one of best, median"):
        run_study(
            seeds=[1, 2],
            tuning_scenario=tmp_path / "none.toml",
            paper_scenario=tmp_path / "none.toml",
            fmu_dir=tmp_path,
            params_dir=tmp_path / "params",
            out_dir=tmp_path / "out",
            pick="worst",
        )
    assert not (tmp_path / "params").exists() and not (tmp_path / "out").exists()
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "study", "--pick", "worst"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "--pick: invalid choice: 'worst'" in r.stderr


def test_spread_reports_median_range_and_whether_one_controller_wins_every_seed():
    a = {
        str(k): {"position_error_unloaded": v, "convergence_time": t}
        for k, v, t in ((1, 1.0, 0.5), (2, 3.0, math.inf), (3, 2.0, 0.7))
    }
    b = {
        str(k): {"position_error_unloaded": v, "convergence_time": t}
        for k, v, t in ((1, 4.0, 0.6), (2, 5.0, 0.1), (3, 6.0, 0.8))
    }
    s = spread({"drs-blf": a, "pid": b}, [1, 2, 3])
    row = s["position_error_unloaded"]
    assert row["drs-blf"] == {"median": 2.0, "min": 1.0, "max": 3.0}
    assert row["winner_per_seed"] == ["drs-blf"] * 3 and row["same_winner"] is True
    conv = s["convergence_time"]
    assert conv["drs-blf"]["median"] == 0.7 and conv["drs-blf"]["max"] == math.inf
    assert conv["winner_per_seed"] == ["drs-blf", "pid", "drs-blf"]
    assert conv["same_winner"] is False
    assert "velocity_error_loaded" not in s  # a row no seed has is left out


@pytest.mark.slow
def test_study_at_a_tiny_budget_writes_every_seed_and_the_best_gains(fmu_dir, tmp_path):
    scn = tmp_path / "tiny.toml"
    scn.write_text(
        'name = "tiny"\nduration = 1.5\ncontrollers = ["drs-blf", "pid", "drs-blf-i"]\n'
        '[trajectory]\nwaypoints = "0:0.05; 0.3:0.05; 1.5:0.07"\n'
        "[plant]\nx0 = 0.049\nseed = 3\n"
        "[metrics]\nconvergence = [0.0, 0.3]\nsettling_band = 0.0005\n"
        "unloaded = [0.3, 1.5]\n"
    )
    params, out = tmp_path / "params", tmp_path / "study"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "study",
            str(scn),
            "--tuning-scenario",
            str(scn),
            "--seeds",
            ",".join(map(str, SEEDS)),
            "--population",
            "3",
            "--generations",
            "2",
            "--workers",
            "1",
            "--fmu-dir",
            str(fmu_dir),
            "--params",
            str(params),
            "--out",
            str(out),
            "-q",
            "--command-line",
            "study-test",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "median [min, max]" in r.stdout and "same winner" in r.stdout
    assert "DRS-BLF: committed seed " in r.stdout and " (lowest tuning cost)" in r.stdout
    doc = json.loads((out / "tiny_metrics.json").read_text())
    assert doc["seeds"] == SEEDS
    for c in ("drs-blf", "pid", "drs-blf-i"):
        costs = {}
        for k in SEEDS:
            seed_doc = json.loads((params / "seeds" / f"{c}_seed{k}.json").read_text())
            assert seed_doc["seed"] == k and seed_doc["evaluations"] == 9
            assert seed_doc["command"] == "study-test"
            assert (params / "seeds" / f"{c}_seed{k}.ssv").exists()
            costs[k] = seed_doc["cost"]
        committed = json.loads((params / f"{c}_gains.json").read_text())
        k = best_seed(costs)
        assert committed["seed"] == k == doc[c]["chosen_seed"]
        assert committed["seeds"] == SEEDS and committed["chosen"] == "lowest tuning cost"
        # the objective's margins, as its seed's file says them
        for key in ("delay_margin", "bound_margin", "extra_delay"):
            assert committed[key] == seed_doc[key], key
        passing = [s for s in SEEDS if not doc[c]["per_seed"][str(s)]["failed_criteria"]]
        assert doc[c]["seeds_passing_criteria"] == passing
        assert (
            committed["parameters"]
            == json.loads((params / "seeds" / f"{c}_seed{k}.json").read_text())["parameters"]
        )
        assert set(doc[c]["per_seed"]) == {str(s) for s in SEEDS}
        chosen = doc[c]["per_seed"][str(k)]
        assert doc[c]["metrics"]["position_error_unloaded"] == chosen["position_error_unloaded"]
        vals = sorted(doc[c]["per_seed"][str(s)]["position_error_unloaded"] for s in SEEDS)
        row = doc["spread"]["position_error_unloaded"]
        assert row[c] == {"median": vals[2], "min": vals[0], "max": vals[-1]}
    row = doc["spread"]["position_error_unloaded"]
    ctrls = ("drs-blf", "pid", "drs-blf-i")  # the scenario's: the paper's two and ours
    for s, w in zip(SEEDS, row["winner_per_seed"], strict=True):
        v = {c: doc[c]["per_seed"][str(s)]["position_error_unloaded"] for c in ctrls}
        assert w == min(v, key=v.get)  # the lowest of the three on seed s
    assert row["same_winner"] == (len(set(row["winner_per_seed"])) == 1)
    # every seed's tuning curve and its convergence report
    assert (out / "tuning_convergence.png").exists()
    for c in ctrls:
        conv = doc[c]["tuning_convergence"]
        assert set(conv) == {str(s) for s in SEEDS}
        assert all(st["evaluations"] == 9 and st["converged"] is False for st in conv.values())
    assert (out / "tiny_drs-blf.npz").exists() and (out / "tiny_pid.npz").exists()
    assert (out / "tiny_tracking.png").exists() and (out / "tiny_barrier.png").exists()


@pytest.mark.slow
def test_a_study_tunes_the_scenarios_controllers_and_records_the_tunings_delay(fmu_dir, tmp_path):
    # a scenario of one controller is a study of that one; the gains files record the delay
    # the tuning ran at (its tuning scenario's), not the run's (the scenario's extra_delay)
    text = (
        'name = "one"\nduration = 1.0\ncontrollers = ["pid"]\n'
        '[trajectory]\nwaypoints = "0:0.05; 0.3:0.05; 1.0:0.06"\n'
        "[plant]\nx0 = 0.049\nseed = 3\n"
        "[metrics]\nconvergence = [0.0, 0.3]\nsettling_band = 0.0005\nunloaded = [0.3, 1.0]\n"
    )
    tuning, scn = tmp_path / "tuning.toml", tmp_path / "one.toml"
    tuning.write_text(text)
    scn.write_text(
        text.replace('controllers = ["pid"]', 'controllers = ["pid"]\nextra_delay = 0.001')
    )
    params = tmp_path / "params"
    doc = run_study(
        seeds=[1, 2],
        tuning_scenario=tuning,
        paper_scenario=scn,
        fmu_dir=fmu_dir,
        params_dir=params,
        out_dir=tmp_path / "study",
        population=3,
        generations=1,
        progress=False,
        log=lambda *_: None,
        plots=False,
    )
    assert "pid" in doc and "drs-blf" not in doc and "drs-blf-i" not in doc
    assert sorted(p.name for p in params.glob("*_gains.json")) == ["pid_gains.json"]
    committed = json.loads((params / "pid_gains.json").read_text())
    assert committed["extra_delay"] == 0.0  # the tuning scenario's, not the run's 0.001
