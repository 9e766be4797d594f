"""The second optimiser (CMA-ES, pycma) and the stop rule with the per-gain budget."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.design.boxes import Box
from cosim.tuning.cmaes import CmaError, CmaEs, minimize
from cosim.tuning.convergence import (
    EVALS_PER_GAIN,
    ConvergenceError,
    StopRule,
    curve_of,
    generations_for,
    stop_report,
)
from cosim.tuning.tune import TuningError, tune

REPO = Path(__file__).resolve().parents[1]


def test_cma_finds_a_known_minimum_in_log_scaled_box_coordinates():
    """The tuner's coordinates: u in [0, 1] per gain, gain = lo (hi / lo)^u.  The minimum
    of a function of the gains (spanning decades) is found from u, as the tuner does."""
    boxes = [Box(1e-3, 10.0), Box(1.0, 1e4), Box(0.01, 100.0), Box(2.0, 2700.0)]
    target = np.array([0.05, 300.0, 0.2, 900.0])

    def cost(u):
        g = np.array([b.gain(float(v)) for b, v in zip(boxes, u, strict=True)])
        return float(np.sum(np.log(g / target) ** 2))

    res = minimize(cost, len(boxes), population=12, generations=40, seed=5)
    g = np.array([b.gain(float(v)) for b, v in zip(boxes, res.x, strict=True)])
    np.testing.assert_allclose(g, target, rtol=1e-3)
    assert res.n_evaluations == 12 * 41 and np.all((res.x >= 0) & (res.x <= 1))
    # a minimum on the box's edge is reached without leaving the box
    edge = minimize(
        lambda u: float(np.sum((np.asarray(u) + 0.5) ** 2)), 3, population=8, generations=30, seed=1
    )
    assert np.all(edge.x >= 0.0) and np.max(edge.x) < 1e-3


def test_cma_ranks_infeasible_candidates_last_and_is_reproducible():
    """+inf (a candidate the margin check refuses) is recorded as +inf and never best."""

    def cost(u):
        return math.inf if u[0] > 0.4 else float(np.sum((np.asarray(u) - 0.6) ** 2))

    a = minimize(cost, 4, population=10, generations=25, seed=2)
    b = minimize(cost, 4, population=10, generations=25, seed=2)
    assert a.history == b.history and np.array_equal(a.x, b.x)
    assert a.x[0] <= 0.4 and math.isfinite(a.cost)
    assert any(f == math.inf for _, _, f in a.evaluations)
    assert sum(h["n_failed"] for h in a.history) > 0
    assert minimize(cost, 4, population=10, generations=25, seed=3).history != a.history


def test_cma_checkpoint_resume_equals_an_uninterrupted_run(tmp_path):
    def f(u):
        return float(np.sum((np.asarray(u) - 0.3) ** 2))

    whole = CmaEs(5, population=6, seed=9)
    for _ in range(8):
        whole.tell([f(x) for x in whole.ask()])
    part = CmaEs(5, population=6, seed=9)
    for _ in range(3):
        part.tell([f(x) for x in part.ask()])
    part.checkpoint(tmp_path / "ck.json")
    resumed = CmaEs(5, population=6, seed=9)
    resumed.resume(tmp_path / "ck.json")
    assert resumed.generation == 2
    for _ in range(5):
        resumed.tell([f(x) for x in resumed.ask()])
    assert resumed.history == whole.history
    assert resumed.evaluations == whole.evaluations
    with pytest.raises(CmaError, match="different problem"):
        CmaEs(5, population=6, seed=10).resume(tmp_path / "ck.json")
    doc = json.loads((tmp_path / "ck.json").read_text())
    doc["evaluations"][0][1][0] += 1e-9  # a recorded candidate pycma would not ask
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(CmaError, match="generation 0 does not replay"):
        CmaEs(5, population=6, seed=9).resume(tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(CmaError, match="cannot read checkpoint"):
        CmaEs(5, population=6, seed=9).resume(tmp_path / "broken.json")


def test_cma_bad_set_up():
    with pytest.raises(CmaError, match=r"population=1 must be an integer >= 2"):
        CmaEs(3, population=1)
    with pytest.raises(CmaError, match=r"dim=0 must be a positive integer"):
        CmaEs(0)
    es = CmaEs(2, population=4)
    with pytest.raises(CmaError, match="tell\\(\\) without a preceding ask"):
        es.tell([1.0] * 4)
    es.ask()
    with pytest.raises(CmaError, match="tell\\(\\) got 3 costs for 4 candidates"):
        es.tell([1.0] * 3)


# --------------------------------------------------------------------------
# the stop rule and the budget
# --------------------------------------------------------------------------


def test_budget_scales_with_the_number_of_gains():
    assert EVALS_PER_GAIN == 60
    for n, pop in ((16, 15), (17, 15), (5, 15), (1, 4)):
        g = generations_for(n, pop)
        assert pop * (g + 1) >= 60 * n > pop * g
    assert 15 * (generations_for(16, 15) + 1) == 960 and 15 * (generations_for(5, 15) + 1) == 300
    with pytest.raises(ConvergenceError, match=r"evals_per_gain=0 must be a positive number"):
        generations_for(5, 15, 0)
    with pytest.raises(ConvergenceError, match=r"n_gains=0 must be a positive integer"):
        generations_for(0, 15)


def test_stop_rule_less_than_one_percent_over_the_last_third():
    rule = StopRule(tol=0.01, min_evaluations=30)
    # still improving: 0.20 at 60 evaluations -> 0.15 at 90
    falling = [(15, 1.0), (30, 0.5), (45, 0.3), (60, 0.2), (75, 0.17), (90, 0.15)]
    assert not rule.converged(falling)
    assert rule.improvement(falling) == pytest.approx(0.25)
    # flat over the last third (60..90): 0.5 % better
    flat = falling[:4] + [(75, 0.1995), (90, 0.199)]
    assert rule.converged(flat) and rule.improvement(flat) == pytest.approx(0.005)
    # too early, never with tol = 0, not with an infeasible start of the span
    assert not StopRule(min_evaluations=100).converged(flat)
    assert not StopRule(tol=0.0).converged(flat)
    assert not rule.converged([(15, math.inf), (30, math.inf), (45, 1.0)])
    for bad, needle in (
        (dict(tol=1.5), r"stop tol=1.5 must be in \[0, 1\)"),
        (dict(tol=math.nan), r"stop tol=nan"),
        (dict(fraction=0.0), r"stop fraction=0.0 must be in \(0, 1\)"),
        (dict(min_evaluations=-1), r"min_evaluations=-1"),
    ):
        with pytest.raises(ConvergenceError, match=needle):
            StopRule(**bad)
    hist = [{"evaluations": e, "best_cost": c} for e, c in flat]
    rep = stop_report(hist, rule, 960)
    assert rep["converged"] and rep["evaluations"] == 90 and rep["max_evaluations"] == 960
    assert curve_of(hist) == flat


def test_jaya_history_records_the_evaluation_count():
    from cosim.tuning.jaya import minimize as jaya_minimize

    r = jaya_minimize(
        lambda u: float(np.sum(np.asarray(u) ** 2)),
        [(0.0, 1.0)] * 3,
        population=5,
        generations=4,
        seed=1,
        positive=False,
    )
    assert [h["evaluations"] for h in r.history] == [5, 10, 15, 20, 25]


# --------------------------------------------------------------------------
# through the tuner (the FMU closed loop)
# --------------------------------------------------------------------------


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


def test_cma_tuning_applies_the_margin_check(fmu_dir, tiny_scenario):
    """A box entirely beyond the gain-margin limit: every CMA-ES candidate costs +inf
    without being simulated, as with Jaya, all 6 of them; so the tuning has no gains and
    says so (it returned a random candidate)."""
    from cosim.design.boxes import default_bounds

    top = default_bounds("pid", ["Kp_i"])["Kp_i"].hi  # the limit over the margin 2
    with pytest.raises(
        TuningError, match=r"pid: none of the 6 evaluations gave a finite cost .*gain margin"
    ):
        tune(
            tiny_scenario,
            "pid",
            fmu_dir,
            gains=["Kp_i"],
            bounds={"Kp_i": (top * 1.5, top * 100.0)},
            population=3,
            generations=1,
            seed=0,
            progress=False,
            optimizer="cma",
        )
    with pytest.raises(TuningError, match=r"optimizer='nelder-mead': expected one of jaya, cma"):
        tune(tiny_scenario, "pid", fmu_dir, optimizer="nelder-mead", progress=False)


@pytest.mark.slow
def test_optimizer_option_reaches_the_tuner_and_its_outputs(fmu_dir, tiny_scenario, tmp_path):
    out = tmp_path / "tune"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "tune",
            str(tiny_scenario),
            "--controller",
            "pid",
            "--optimizer",
            "cma",
            "--population",
            "3",
            "--generations",
            "2",
            "--seed",
            "4",
            "--workers",
            "1",
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            str(out),
            "-q",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "(cma; NOT converged: maximum budget" in r.stdout
    doc = json.loads((out / "pid_gains.json").read_text())
    assert doc["optimizer"] == "cma" and doc["evaluations"] == 9
    conv = doc["convergence"]
    assert conv["max_evaluations"] == 9 and conv["converged"] is False
    assert conv["min_evaluations"] == 20 * 5 and conv["tol"] == 0.01
    ck = json.loads((out / "pid_checkpoint.json").read_text())
    assert ck["optimizer"] == "cma" and ck["generation"] == 2
    hist = np.genfromtxt(out / "pid_history.csv", delimiter=",", names=True)
    assert list(hist["evaluations"]) == [3, 6, 9]
    assert np.all(np.diff(hist["best_cost"]) <= 0)
    # a Jaya resume of the CMA-ES checkpoint is refused
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "tune",
            str(tiny_scenario),
            "--controller",
            "pid",
            "--population",
            "3",
            "--generations",
            "3",
            "--seed",
            "4",
            "--workers",
            "1",
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            str(out),
            "--resume",
            "-q",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "different problem" in r.stderr


def test_the_stop_rule_s_window_spans_generations():
    """With few gains the per-gain floor alone would judge a window of about one
    generation: the rule's window spans at least MIN_WINDOW_GENERATIONS generations."""
    from cosim.tuning.convergence import MIN_WINDOW_GENERATIONS, STOP_FRACTION

    rule = StopRule.for_gains(3, population=15)
    assert rule.min_evaluations == round(MIN_WINDOW_GENERATIONS * 15 / STOP_FRACTION) == 225
    assert StopRule.for_gains(16, population=15).min_evaluations == 320  # 20 per gain
    flat = [(15 * (k + 1), 1.0) for k in range(6)]  # 90 evaluations, no improvement
    assert not rule.converged(flat)
    assert rule.converged([(15 * (k + 1), 1.0) for k in range(16)])
