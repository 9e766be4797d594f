"""The Jaya algorithm (Rao 2016; the paper's Algorithm 3), usable on any objective.

Population of ``population`` candidates in ``bounds``; each generation every candidate c
gets a new candidate, element by element with fresh uniform r1, r2 in [0, 1]:

    c_new = c + r1 (c_best - |c|) - r2 (c_worst - |c|)

where c_best and c_worst are the population's best and worst at the start of the
generation (Rao's generation-wise form, which lets a whole generation be evaluated in
parallel).  Greedy replacement: c_new replaces c only if its cost is lower.

Bounds handling (documented choice): an element that comes out non-positive (when
``positive``) or outside [lo, hi] is *redrawn* with new r1, r2 (the paper: "repeat"), not
clipped; after ``max_redraw`` failed redraws it keeps its parent's value, which is valid.
A candidate whose cost is NaN, infinite or whose evaluation raised gets cost +inf: it is
recorded and can never replace anything.

Only ``population`` and ``generations`` are algorithm parameters; ``seed`` fixes every
random draw (numpy PCG64), so a run is reproducible whatever evaluates the costs.  The
whole state after each generation (population, costs, RNG state, history) is a
JSON-serialisable dict: ``checkpoint`` and ``resume`` continue a run with nothing lost.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.base.fsio import write_text


class JayaError(ValueError):
    """Bad Jaya set-up (bounds, population, checkpoint)."""


@dataclass
class JayaResult:
    x: np.ndarray
    cost: float
    population: np.ndarray
    costs: np.ndarray
    history: list = field(default_factory=list)  # one dict per generation (0 = initial)
    evaluations: list = field(default_factory=list)  # every (generation, x, cost)
    n_evaluations: int = 0
    seed: int | None = None
    stop: dict = field(default_factory=dict)  # the tuner's convergence report (cosim.tuning.tune)
    search: dict = field(default_factory=dict)  # the boxes and the winner's cost split (tune)


def _check_bounds(bounds, positive: bool) -> np.ndarray:
    try:
        b = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError):
        raise JayaError(f"bounds {bounds!r} are not numeric (lo, hi) pairs") from None
    if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] == 0:
        raise JayaError(
            f"bounds must be a non-empty sequence of (lo, hi) pairs, got shape {b.shape}"
        )
    for i, (lo, hi) in enumerate(b):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise JayaError(f"bounds[{i}] = ({lo}, {hi}) is not finite")
        if not hi > lo:
            raise JayaError(f"bounds[{i}] = ({lo}, {hi}) is inverted or empty (hi <= lo)")
        if positive and lo < 0:
            raise JayaError(f"bounds[{i}] = ({lo}, {hi}): lower bound below 0 with positive=True")
    return b


def problem_signature(bounds, population: int, seed, extra=None) -> str:
    blob = json.dumps(
        {
            "bounds": np.asarray(bounds, float).tolist(),
            "population": population,
            "seed": seed,
            "extra": extra,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class Jaya:
    """Step-by-step Jaya: ``ask`` for a generation's candidates, ``tell`` their costs."""

    kind = "jaya"

    def __init__(
        self,
        bounds,
        *,
        population: int = 15,
        seed: int | None = None,
        positive: bool = True,
        max_redraw: int = 100,
        signature_extra=None,
    ):
        if int(population) != population or population < 2:
            raise JayaError(f"population={population!r} must be an integer >= 2")
        self.bounds = _check_bounds(bounds, positive)
        self.population_size = int(population)
        self.seed = seed
        self.positive = positive
        self.max_redraw = int(max_redraw)
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.signature = problem_signature(self.bounds, self.population_size, seed, signature_extra)
        self.generation = -1  # -1: initial population not evaluated yet
        self.pop: np.ndarray | None = None  # None: no generation evaluated yet
        self.costs: np.ndarray | None = None
        self.history: list = []
        self.evaluations: list = []
        self._pending: np.ndarray | None = None

    @property
    def dim(self) -> int:
        return self.bounds.shape[0]

    def _valid(self, v: np.ndarray, j: int) -> bool:
        lo, hi = self.bounds[j]
        return (v > 0.0 or not self.positive) and lo <= v <= hi

    def ask(self) -> np.ndarray:
        """Candidates to evaluate next: the initial population, then each generation's."""
        if self._pending is not None:
            return self._pending.copy()
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        n, d = self.population_size, self.dim
        if self.pop is None:
            cand = lo + (hi - lo) * self.rng.random((n, d))
            if self.positive:  # "random positive candidates": redraw exact zeros
                for i, j in zip(*np.nonzero(cand <= 0.0), strict=True):
                    while cand[i, j] <= 0.0:
                        cand[i, j] = lo[j] + (hi[j] - lo[j]) * self.rng.random()
        else:
            assert self.costs is not None  # set with self.pop (tell, load_state)
            best = self.pop[int(np.argmin(self.costs))]
            worst = self.pop[int(np.argmax(self.costs))]  # a failed (+inf) one if any
            r1 = self.rng.random((n, d))
            r2 = self.rng.random((n, d))
            c = self.pop
            cand = c + r1 * (best - np.abs(c)) - r2 * (worst - np.abs(c))
            for i in range(n):
                for j in range(d):
                    k = 0
                    while not self._valid(cand[i, j], j):
                        if k == self.max_redraw:
                            cand[i, j] = c[i, j]
                            break
                        a, b = self.rng.random(2)
                        cand[i, j] = (
                            c[i, j] + a * (best[j] - abs(c[i, j])) - b * (worst[j] - abs(c[i, j]))
                        )
                        k += 1
        self._pending = cand
        return cand.copy()

    def tell(self, costs) -> None:
        cand = self._pending
        if cand is None:
            raise JayaError("tell() without a preceding ask()")
        costs = np.array([float(c) if c is not None else math.inf for c in costs], dtype=float)
        if costs.shape != (self.population_size,):
            raise JayaError(f"tell() got {costs.size} costs for {self.population_size} candidates")
        costs[~np.isfinite(costs)] = math.inf
        self.generation += 1
        for x, f in zip(cand, costs, strict=True):
            self.evaluations.append((self.generation, x.tolist(), float(f)))
        if self.pop is None:
            self.pop, self.costs = cand, costs
        else:
            assert self.costs is not None  # set with self.pop
            better = costs < self.costs
            self.pop = np.where(better[:, None], cand, self.pop)
            self.costs = np.where(better, costs, self.costs)
        self._pending = None
        b = int(np.argmin(self.costs))
        finite = self.costs[np.isfinite(self.costs)]
        self.history.append(
            {
                "generation": self.generation,
                "evaluations": len(self.evaluations),
                "best_cost": float(self.costs[b]),
                "worst_cost": float(np.max(self.costs)),
                "mean_cost": float(np.mean(finite)) if finite.size else math.inf,
                "n_failed": int(np.count_nonzero(~np.isfinite(costs))),
                "best_x": self.pop[b].tolist(),
            }
        )

    def stop(self) -> dict:
        """Jaya has no termination criteria of its own (the tuner's stop rule decides)."""
        return {}

    def _evaluated(self) -> tuple[np.ndarray, np.ndarray]:
        """(population, costs) of the last generation; JayaError before the first."""
        if self.pop is None or self.costs is None:
            raise JayaError("no generation evaluated yet (ask() and tell() first)")
        return self.pop, self.costs

    @property
    def best(self) -> tuple[np.ndarray, float]:
        pop, costs = self._evaluated()
        b = int(np.argmin(costs))
        return pop[b].copy(), float(costs[b])

    # --- checkpoints -----------------------------------------------------------
    def state(self) -> dict:
        return {
            "optimizer": "jaya",
            "signature": self.signature,
            "generation": self.generation,
            "population": None if self.pop is None else self.pop.tolist(),
            "costs": None if self.costs is None else [_num(c) for c in self.costs],
            "rng": self.rng.bit_generator.state,
            "history": self.history,
            "evaluations": [(g, x, _num(f)) for g, x, f in self.evaluations],
            "bounds": self.bounds.tolist(),
            "population_size": self.population_size,
            "seed": self.seed,
            "positive": self.positive,
            "max_redraw": self.max_redraw,
        }

    def load_state(self, st: dict) -> None:
        if st.get("signature") != self.signature:
            raise JayaError(
                "checkpoint is from a different problem (bounds, population, "
                "seed or objective differ): signature "
                f"{st.get('signature')!r} != {self.signature!r}"
            )
        self.generation = int(st["generation"])
        self.pop = None if st["population"] is None else np.array(st["population"], float)
        self.costs = (
            None
            if st["costs"] is None
            else np.array([math.inf if c is None else c for c in st["costs"]], float)
        )
        self.rng.bit_generator.state = st["rng"]
        self.history = list(st["history"])
        pop = self.population_size
        for h in self.history:  # checkpoints written before the count was recorded
            h.setdefault("evaluations", pop * (int(h["generation"]) + 1))
        self.evaluations = [(g, x, math.inf if f is None else f) for g, x, f in st["evaluations"]]
        self._pending = None

    def checkpoint(self, path) -> None:
        """Write the state to ``path`` atomically (a temporary file renamed into place:
        a checkpoint is always a whole generation, also if the process is killed)."""

        write_text(path, json.dumps(self.state()))

    def resume(self, path) -> None:
        try:
            st = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise JayaError(f"cannot read checkpoint {path}: {exc}") from None
        if not isinstance(st, dict):
            raise JayaError(
                f"checkpoint {path}: holds a JSON {type(st).__name__}, not the "
                "object 'emla-cosim tune' writes"
            )
        try:
            self.load_state(st)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise JayaError(
                f"checkpoint {path}: malformed ({type(exc).__name__}: {exc}); "
                "not a checkpoint of 'emla-cosim tune'"
            ) from None

    def result(self) -> JayaResult:
        x, f = self.best
        pop, costs = self._evaluated()
        return JayaResult(
            x=x,
            cost=f,
            population=pop.copy(),
            costs=costs.copy(),
            history=list(self.history),
            evaluations=list(self.evaluations),
            n_evaluations=len(self.evaluations),
            seed=self.seed,
        )


def _num(c: float):
    return None if not math.isfinite(c) else float(c)


def _safe_costs(f, cands) -> list:
    out = []
    for x in cands:
        try:
            out.append(float(f(x)))
        except Exception:  # a failing candidate costs +inf, never stops the run
            out.append(math.inf)
    return out


def minimize(
    f,
    bounds,
    *,
    population: int = 15,
    generations: int = 30,
    seed=None,
    positive: bool = True,
    evaluate=None,
    callback=None,
    checkpoint=None,
    resume: bool = False,
    max_redraw: int = 100,
    signature_extra=None,
) -> JayaResult:
    """Minimize ``f(x)`` over ``bounds`` with Jaya.

    ``evaluate(candidates) -> costs`` replaces the serial loop (e.g. a process pool or a
    Dask cluster); ``callback(jaya)`` runs after every generation; ``checkpoint`` is a JSON
    path written after every generation and, with ``resume=True``, continued from.
    ``generations`` counts the generations after the initial population, so the budget is
    population * (generations + 1) evaluations.
    """
    if int(generations) != generations or generations < 0:
        raise JayaError(f"generations={generations!r} must be an integer >= 0")
    jaya = Jaya(
        bounds,
        population=population,
        seed=seed,
        positive=positive,
        max_redraw=max_redraw,
        signature_extra=signature_extra,
    )
    if resume and checkpoint is not None and Path(checkpoint).exists():
        jaya.resume(checkpoint)
    evaluate = evaluate or (lambda cands: _safe_costs(f, cands))
    while jaya.generation < generations:
        cands = jaya.ask()
        jaya.tell(evaluate([c.copy() for c in cands]))
        if checkpoint is not None:
            jaya.checkpoint(checkpoint)
        if callback is not None:
            callback(jaya)
    return jaya.result()
