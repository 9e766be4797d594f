"""Jaya (Rao 2016 / paper Algorithm 3): standard functions, reproducibility, rules, errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cosim.tuning.jaya import Jaya, JayaError, minimize


def sphere(x):
    return float(np.sum(np.asarray(x) ** 2))


def rosenbrock(x):
    x = np.asarray(x)
    return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2))


@pytest.mark.parametrize("f,lim", [(sphere, 5.12), (rosenbrock, 2.048)])
def test_as_good_as_established_implementation_at_same_budget(f, lim):
    """Median best cost over 7 seeds, 10 dimensions, same number of evaluations as the
    PyPI package rao-algorithms (which evaluates 2 x population per iteration)."""
    ra = pytest.importorskip("rao_algorithms")
    D, pop, iters = 10, 20, 40
    budget = 2 * pop * iters
    bounds = [(-lim, lim)] * D
    ours, theirs = [], []
    for s in range(7):
        r = minimize(
            f, bounds, population=pop, generations=budget // pop - 1, seed=s, positive=False
        )
        assert r.n_evaluations == budget
        ours.append(r.cost)
        np.random.seed(s)
        best, _, _ = ra.Jaya_algorithm(np.array(bounds), iters, pop, D, f)
        theirs.append(f(best))
    assert np.median(ours) <= np.median(theirs)


def test_reproducible_for_a_seed_and_different_for_another():
    b = [(0.1, 10.0)] * 5
    a1 = minimize(sphere, b, population=8, generations=10, seed=4)
    a2 = minimize(sphere, b, population=8, generations=10, seed=4)
    a3 = minimize(sphere, b, population=8, generations=10, seed=5)
    assert np.array_equal(a1.x, a2.x) and a1.cost == a2.cost
    assert a1.history == a2.history
    assert not np.array_equal(a1.x, a3.x)


def test_update_rule_and_greedy_replacement_by_hand():
    """One generation reproduced with the same random stream."""
    b = [(0.5, 4.0)] * 3
    j = Jaya(b, population=4, seed=11)
    pop0 = j.ask()
    costs0 = [sphere(x) for x in pop0]
    j.tell(costs0)
    rng = np.random.Generator(np.random.PCG64(11))
    rng.random((4, 3))  # the initial population draw
    r1, r2 = rng.random((4, 3)), rng.random((4, 3))
    best = pop0[int(np.argmin(costs0))]
    worst = pop0[int(np.argmax(costs0))]
    expected = pop0 + r1 * (best - np.abs(pop0)) - r2 * (worst - np.abs(pop0))
    cand = j.ask()
    ok = np.array([[0.5 <= v <= 4.0 for v in row] for row in expected])
    np.testing.assert_allclose(cand[ok], expected[ok], rtol=1e-15)
    costs1 = [sphere(x) for x in cand]
    j.tell(costs1)
    for i in range(4):
        keep = costs1[i] < costs0[i]
        np.testing.assert_array_equal(j.pop[i], cand[i] if keep else pop0[i])


def test_nonpositive_and_out_of_bounds_elements_are_redrawn_not_clipped():
    b = [(1e-6, 1.0)] * 4
    j = Jaya(b, population=10, seed=0)
    for _ in range(30):
        c = j.ask()
        assert np.all(c > 0) and np.all(c <= 1.0)
        # no element sits exactly on a bound (clipping would put many there)
        assert not np.any(c == 1.0) and not np.any(c == 1e-6)
        j.tell([sphere(x - 0.9) for x in c])


def test_failing_candidates_cost_infinity_and_do_not_stop_the_run():
    calls = {"n": 0}

    def flaky(x):
        calls["n"] += 1
        if calls["n"] % 3 == 0:
            raise RuntimeError("diverged")
        if calls["n"] % 5 == 0:
            return float("nan")
        return sphere(x)

    r = minimize(flaky, [(0.1, 5)] * 3, population=6, generations=5, seed=1)
    assert math.isfinite(r.cost)
    assert any(not math.isfinite(f) for _, _, f in r.evaluations)
    assert sum(h["n_failed"] for h in r.history) > 0
    assert r.n_evaluations == 36


def test_resume_gives_the_same_result_as_uninterrupted(tmp_path):
    b = [(0.1, 3.0)] * 4
    full = minimize(rosenbrock, b, population=6, generations=12, seed=9)
    ck = tmp_path / "ck.json"

    class Stop(Exception):
        pass

    def stop_at_5(jaya):
        if jaya.generation == 5:
            raise Stop

    with pytest.raises(Stop):
        minimize(
            rosenbrock, b, population=6, generations=12, seed=9, checkpoint=ck, callback=stop_at_5
        )
    assert json.loads(ck.read_text())["generation"] == 5
    resumed = minimize(
        rosenbrock, b, population=6, generations=12, seed=9, checkpoint=ck, resume=True
    )
    assert np.array_equal(resumed.x, full.x) and resumed.cost == full.cost
    assert resumed.history == full.history
    assert resumed.n_evaluations == full.n_evaluations


def test_checkpoint_from_a_different_problem_is_refused(tmp_path):
    ck = tmp_path / "ck.json"
    minimize(sphere, [(0.1, 1)] * 3, population=4, generations=1, seed=1, checkpoint=ck)
    with pytest.raises(JayaError, match="different problem"):
        minimize(
            sphere, [(0.1, 2)] * 3, population=4, generations=2, seed=1, checkpoint=ck, resume=True
        )
    ck.write_text("{not json")
    with pytest.raises(JayaError, match="cannot read checkpoint"):
        minimize(
            sphere, [(0.1, 1)] * 3, population=4, generations=2, seed=1, checkpoint=ck, resume=True
        )


@pytest.mark.parametrize(
    "bounds,match",
    [
        ([(1.0, 0.5)], r"bounds\[0\] = \(1\.0, 0\.5\) is inverted or empty"),
        ([(1.0, 1.0)], r"inverted or empty"),
        ([], r"non-empty"),
        ([(0.0, float("inf"))], r"not finite"),
        ([(-1.0, 1.0)], r"lower bound below 0 with positive=True"),
    ],
)
def test_bad_bounds(bounds, match):
    with pytest.raises(JayaError, match=match):
        Jaya(bounds)


def test_population_under_two_and_bad_generations():
    with pytest.raises(JayaError, match=r"population=1 must be an integer >= 2"):
        Jaya([(0.1, 1.0)], population=1)
    with pytest.raises(JayaError, match=r"generations=-1"):
        minimize(sphere, [(0.1, 1.0)], generations=-1)
