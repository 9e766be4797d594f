"""When a tuning has converged: the stop rule, and the budget that scales with the gains.

Every tuning records, after each generation, the best cost against the number of
evaluations so far (the history's ``evaluations`` and ``best_cost``; the checkpoint holds
every evaluation).  From that curve:

* **Budget.** At most ``EVALS_PER_GAIN`` evaluations per tuned gain (60: 960 for the
  DRS-BLF's 16 gains, 1020 for DRS-BLF-I's 17, 300 for the PID's 5), rounded up to whole
  generations, so each controller gets the same share per gain.
* **Stop rule.** Once at least ``MIN_EVALS_PER_GAIN`` evaluations per gain are done (20),
  and the last third spans at least ``MIN_WINDOW_GENERATIONS`` generations (5: 225
  evaluations at population 15), the tuning stops after the first generation at which the
  best cost improved by less than ``STOP_TOL`` (1 %) over the last ``STOP_FRACTION`` (a
  third) of the evaluations so far: best(n) > (1 - STOP_TOL) best(n (1 - STOP_FRACTION)).
  A tuning that reaches its maximum budget before that has *not* converged, and its
  outputs say so.  (The window's floor in generations: with 20 per gain alone, a 3-gain
  tuning was declared converged after 4 generations, a window of about one generation in
  which Jaya often finds nothing better, while its seeds still differed by 2x.)

Stdlib only.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

#: most evaluations per tuned gain (the maximum budget)
EVALS_PER_GAIN = 60
#: fewest evaluations per tuned gain before the stop rule is applied
MIN_EVALS_PER_GAIN = 20
#: fewest generations the rule's window (the last STOP_FRACTION) spans
MIN_WINDOW_GENERATIONS = 5
#: relative improvement of the best cost below which the tuning has converged ...
STOP_TOL = 0.01
#: ... over this share of the evaluations so far (the last third)
STOP_FRACTION = 1.0 / 3.0


class ConvergenceError(ValueError):
    """A bad budget or stop-rule setting."""


def generations_for(n_gains: int, population: int, evals_per_gain: float = EVALS_PER_GAIN) -> int:
    """Generations after the initial one for at least ``evals_per_gain * n_gains``
    evaluations: population * (generations + 1) >= evals_per_gain * n_gains."""
    if int(n_gains) != n_gains or n_gains < 1:
        raise ConvergenceError(f"n_gains={n_gains!r} must be a positive integer")
    if int(population) != population or population < 1:
        raise ConvergenceError(f"population={population!r} must be a positive integer")
    if not (
        isinstance(evals_per_gain, (int, float))
        and math.isfinite(evals_per_gain)
        and evals_per_gain > 0
    ):
        raise ConvergenceError(f"evals_per_gain={evals_per_gain!r} must be a positive number")
    return max(0, math.ceil(evals_per_gain * n_gains / population) - 1)


@dataclass(frozen=True)
class StopRule:
    """Stop once the best cost improved by less than ``tol`` over the last ``fraction`` of
    the evaluations, after at least ``min_evaluations`` (``tol = 0``: never stop early)."""

    tol: float = STOP_TOL
    fraction: float = STOP_FRACTION
    min_evaluations: int = 0

    def __post_init__(self):
        if not (
            isinstance(self.tol, (int, float)) and math.isfinite(self.tol) and 0.0 <= self.tol < 1.0
        ):
            raise ConvergenceError(f"stop tol={self.tol!r} must be in [0, 1)")
        if not (isinstance(self.fraction, (int, float)) and 0.0 < self.fraction < 1.0):
            raise ConvergenceError(f"stop fraction={self.fraction!r} must be in (0, 1)")
        if int(self.min_evaluations) != self.min_evaluations or self.min_evaluations < 0:
            raise ConvergenceError(
                f"min_evaluations={self.min_evaluations!r} must be an integer >= 0"
            )

    @classmethod
    def for_gains(
        cls,
        n_gains: int,
        tol: float = STOP_TOL,
        min_per_gain: float = MIN_EVALS_PER_GAIN,
        population: int = 1,
        min_window_generations: int = MIN_WINDOW_GENERATIONS,
    ) -> StopRule:
        """The rule for a tuning of ``n_gains`` gains at ``population``: at least
        ``min_per_gain`` evaluations per gain, and a window of at least
        ``min_window_generations`` generations."""
        window = math.ceil(min_window_generations * population / STOP_FRACTION)
        return cls(
            tol=tol, min_evaluations=max(int(math.ceil(min_per_gain * n_gains)), int(window))
        )

    def improvement(self, curve) -> float:
        """Relative improvement of the best cost over the last ``fraction`` of the
        evaluations of ``curve`` ((evaluations, best_cost) pairs, in order); inf when the
        best cost at the start of that span is not finite, nan for an empty curve."""
        if not curve:
            return math.nan
        n, now = curve[-1]
        cut = n * (1.0 - self.fraction)
        then = math.inf
        for ev, best in curve:
            if ev <= cut:
                then = best
        if not math.isfinite(then):
            return math.inf
        if then == 0.0:
            return 0.0
        return (then - now) / abs(then)

    def converged(self, curve) -> bool:
        if self.tol == 0.0 or not curve or curve[-1][0] < self.min_evaluations:
            return False
        return self.improvement(curve) < self.tol

    def describe(self) -> str:
        return (
            f"best cost improved by less than {100 * self.tol:g} % over the last "
            f"{self.fraction:.3g} of the evaluations (after at least "
            f"{self.min_evaluations})"
        )


def curve_of(history) -> list[tuple[int, float]]:
    """(evaluations, best_cost) per generation of an optimiser's history."""
    return [(int(h["evaluations"]), float(h["best_cost"])) for h in history]


def stop_report(history, rule: StopRule, max_evaluations: int) -> dict:
    """What the outputs record about convergence: the rule, the budget, whether the rule
    was met, and the improvement over the last ``rule.fraction`` of the evaluations."""
    curve = curve_of(history)
    done = curve[-1][0] if curve else 0
    imp = rule.improvement(curve)
    return {
        "rule": rule.describe(),
        **asdict(rule),
        "max_evaluations": int(max_evaluations),
        "evaluations": done,
        "converged": rule.converged(curve),
        "improvement_last_fraction": None if not math.isfinite(imp) else imp,
    }


def convergence_note(stop: dict, search: dict | None = None) -> str:
    """One line on how a tuning ended, for ``tune`` and ``study``: whether the stop rule
    was met, the last third's improvement, and -- from ``search`` (``tune``'s
    ``search_report``) -- the winner's constraint terms where it has any.  A winner whose
    cost is mostly constraint terms "converged" only in the rule's sense: the search
    stalled outside the bounds, and the note says so."""
    imp = stop.get("improvement_last_fraction")
    last = "" if imp is None else f", {100 * imp:.2g} % better over the last third"
    note = ("converged" if stop["converged"] else "NOT converged: " + stop["stopped_by"]) + last
    w = (search or {}).get("winner")
    if w and w["constraint_terms"] > 0.0:
        split = (
            f"constraint terms {w['constraint_terms']:.4g} of the cost {w['cost']:.4g} "
            f"(set by {w['set_by']})"
        )
        if w["constraint_dominated"]:
            note += f"; STALLED OUTSIDE THE BOUNDS: {split}, not a result"
        else:
            note += f"; {split}"
    return note
