"""CMA-ES (pycma, PyPI ``cma``) behind the interface of ``cosim.tuning.jaya.Jaya``.

The same ``ask()`` / ``tell(costs)`` / ``checkpoint`` / ``resume`` / ``result()`` as Jaya,
so ``cosim.tuning.tune`` runs either on the same coordinates (u in [0, 1] per gain, the
log-scaled boxes), the same objective and the same margin check (a candidate the margin
check refuses, or that fails, costs +inf).

Choices:
- start at the centre of the box, u = 0.5, with step size ``SIGMA0`` = 0.25 (a quarter of
  the box, pycma's advice for a known range); the box is pycma's ``bounds`` = [0, 1]
  handled by its ``BoundTransform`` (candidates are always inside, never clipped piles);
- ``population`` is CMA's lambda (pycma's default for 16 dimensions is 12; we use the
  population given, 15 by default, so both optimisers spend a generation alike);
- a +inf cost is told to pycma as ``INFEASIBLE_FACTOR`` times the worst finite cost seen
  so far (1e30 before any), which ranks it last and keeps pycma's arithmetic finite; the
  history and the evaluations keep +inf;
- every random draw comes from one numpy PCG64 stream seeded with ``seed`` (pycma's
  ``randn`` option), not numpy's global state, so a seed gives the same run on any
  executor;
- a checkpoint is JSON (the evaluations and the history, as Jaya's); ``resume`` replays
  the recorded generations through a fresh pycma instance and checks that each asked
  generation equals the recorded one bit for bit, so a resumed run equals an
  uninterrupted one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from cosim.base.fsio import write_text
from cosim.tuning.jaya import JayaResult, _num, _safe_costs, problem_signature

#: initial step size in the [0, 1] coordinates
SIGMA0 = 0.25
#: an infeasible candidate is told as this many times the worst finite cost so far
INFEASIBLE_FACTOR = 1e3


class CmaError(ValueError):
    """Bad CMA-ES set-up (bounds, population, checkpoint)."""


def _import_cma():
    try:
        import cma
    except ImportError:  # pragma: no cover - a declared dependency
        raise CmaError("--optimizer cma needs pycma: pip install cma") from None
    return cma


class CmaEs:
    """Step-by-step CMA-ES on the unit box [0, 1]^dim (see the module docstring)."""

    kind = "cma"

    def __init__(
        self, dim: int, *, population: int = 15, seed: int | None = None, signature_extra=None
    ):
        if int(dim) != dim or dim < 1:
            raise CmaError(f"dim={dim!r} must be a positive integer")
        if int(population) != population or population < 2:
            raise CmaError(f"population={population!r} must be an integer >= 2")
        self.dim = int(dim)
        self.population_size = int(population)
        self.seed = seed
        self.signature = problem_signature(
            [(0.0, 1.0)] * self.dim,
            self.population_size,
            seed,
            {"optimizer": "cma", "extra": signature_extra, "sigma0": SIGMA0},
        )
        self._fresh()

    def _fresh(self) -> None:
        cma = _import_cma()
        self.rng = np.random.Generator(np.random.PCG64(self.seed))
        rng = self.rng

        def randn(*shape):
            return rng.standard_normal(shape)

        opts = {
            "bounds": [0.0, 1.0],
            "popsize": self.population_size,
            "randn": randn,
            "seed": math.nan,
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
            "tolfun": 0.0,
            "tolfunhist": 0.0,
            "tolflatfitness": 10**9,
            "maxiter": math.inf,
            "maxfevals": math.inf,
        }
        self.es = cma.CMAEvolutionStrategy([0.5] * self.dim, SIGMA0, opts)
        self.generation = -1
        self.history: list = []
        self.evaluations: list = []
        self._pending: list[np.ndarray] | None = None
        self._worst = 0.0
        self.best_x: np.ndarray | None = None  # None: no generation evaluated yet
        self.best_cost = math.inf
        self.pop: np.ndarray | None = None
        self.costs: np.ndarray | None = None

    def ask(self) -> np.ndarray:
        if self._pending is None:
            self._pending = [np.asarray(x, dtype=float) for x in self.es.ask()]
        return np.array(self._pending)

    def tell(self, costs) -> None:
        cand = self._pending
        if cand is None:
            raise CmaError("tell() without a preceding ask()")
        costs = np.array([float(c) if c is not None else math.inf for c in costs], dtype=float)
        if costs.shape != (self.population_size,):
            raise CmaError(f"tell() got {costs.size} costs for {self.population_size} candidates")
        costs[~np.isfinite(costs)] = math.inf
        finite = costs[np.isfinite(costs)]
        if finite.size:
            self._worst = max(self._worst, float(np.max(np.abs(finite))))
        stand_in = INFEASIBLE_FACTOR * self._worst if self._worst > 0 else 1e30
        self.es.tell(cand, [float(c) if math.isfinite(c) else stand_in for c in costs])
        self.generation += 1
        for x, f in zip(cand, costs, strict=True):
            self.evaluations.append((self.generation, x.tolist(), float(f)))
        b = int(np.argmin(costs))
        if costs[b] < self.best_cost or self.best_x is None:  # all +inf: the first one
            self.best_cost, self.best_x = float(costs[b]), cand[b].copy()
        self.pop, self.costs = np.array(cand), costs
        self._pending = None
        self.history.append(
            {
                "generation": self.generation,
                "evaluations": len(self.evaluations),
                "best_cost": self.best_cost,
                "worst_cost": float(np.max(costs)),
                "mean_cost": float(np.mean(finite)) if finite.size else math.inf,
                "n_failed": int(np.count_nonzero(~np.isfinite(costs))),
                "best_x": self.best_x.tolist(),
                "sigma": float(self.es.sigma),
            }
        )

    def stop(self) -> dict:
        """pycma's own termination criteria met (e.g. the step size collapsed)."""
        return dict(self.es.stop())

    def _evaluated(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(best x, population, costs) of the run so far; CmaError before a generation."""
        if self.best_x is None or self.pop is None or self.costs is None:
            raise CmaError("no generation evaluated yet (ask() and tell() first)")
        return self.best_x, self.pop, self.costs

    @property
    def best(self) -> tuple[np.ndarray, float]:
        return self._evaluated()[0].copy(), self.best_cost

    # --- checkpoints -----------------------------------------------------------
    def state(self) -> dict:
        return {
            "optimizer": "cma",
            "signature": self.signature,
            "generation": self.generation,
            "history": self.history,
            "evaluations": [(g, x, _num(f)) for g, x, f in self.evaluations],
            "population_size": self.population_size,
            "seed": self.seed,
            "dim": self.dim,
        }

    def load_state(self, st: dict) -> None:
        if st.get("signature") != self.signature:
            raise CmaError(
                "checkpoint is from a different problem (optimizer, bounds, "
                "population, seed or objective differ): signature "
                f"{st.get('signature')!r} != {self.signature!r}"
            )
        self._fresh()
        evals = [(int(g), x, math.inf if f is None else float(f)) for g, x, f in st["evaluations"]]
        n = self.population_size
        for g in range(int(st["generation"]) + 1):
            rows = evals[g * n : (g + 1) * n]
            cand = self.ask()
            want = np.array([x for _, x, _ in rows], dtype=float)
            if len(rows) != n or not np.array_equal(cand, want):
                raise CmaError(
                    f"checkpoint generation {g} does not replay (the recorded "
                    "candidates differ from pycma's): pycma version changed?"
                )
            self.tell([f for _, _, f in rows])

    def checkpoint(self, path) -> None:

        write_text(path, json.dumps(self.state()))

    def resume(self, path) -> None:
        try:
            st = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CmaError(f"cannot read checkpoint {path}: {exc}") from None
        if st.get("optimizer") != "cma":
            raise CmaError(
                f"checkpoint {path} is not a CMA-ES checkpoint (a Jaya one?): "
                "resume it with the optimizer that wrote it"
            )
        self.load_state(st)

    def result(self) -> JayaResult:
        best_x, pop, costs = self._evaluated()
        return JayaResult(
            x=best_x.copy(),
            cost=self.best_cost,
            population=pop.copy(),
            costs=costs.copy(),
            history=list(self.history),
            evaluations=list(self.evaluations),
            n_evaluations=len(self.evaluations),
            seed=self.seed,
        )


def minimize(f, dim: int, *, population: int = 15, generations: int = 30, seed=None) -> JayaResult:
    """Minimize ``f(u)`` over [0, 1]^dim with CMA-ES (serially; a failing or non-finite
    evaluation costs +inf).  Budget: population * (generations + 1) evaluations."""

    es = CmaEs(dim, population=population, seed=seed)
    while es.generation < generations:
        cands = es.ask()
        es.tell(_safe_costs(f, [c.copy() for c in cands]))
    return es.result()
