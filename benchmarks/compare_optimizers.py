"""Jaya against CMA-ES at equal budgets over several seeds on the tuning scenario.

Each optimiser tunes the controller's gains once per seed with the same budget (the
per-gain budget of ``cosim.tuning.convergence``, the stop rule off so that both spend all of it),
the same boxes, objective and margin check (``cosim.tuning.tune``).  Printed per
optimiser, over the seeds: the cost reached (median [min, max]), the evaluations it took
to come within 1 % of its final cost, and the spread (max / min of the costs reached).
Written to ``--out``: ``optimizers.json`` (every seed's curve and figures),
``optimizers.md`` (the table of docs/tuning.md) and ``optimizers.png`` (the curves, one
line per seed and optimiser).  Checkpoints in ``--out/checkpoints``: ``--resume``
continues an interrupted comparison.

    python benchmarks/compare_optimizers.py --controller drs-blf --seeds 1,2,3,4,5 \\
        --evals-per-gain 60 --workers 2 --out results/optimizers
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from cosim.experiment.runner import ensure_fmus
from cosim.studies.study import parse_seeds
from cosim.tuning.convergence import EVALS_PER_GAIN, curve_of
from cosim.tuning.outputs import plot_convergence
from cosim.tuning.tune import OPTIMIZERS, tune

REPO = Path(__file__).resolve().parents[1]
#: "reached": within this share of the run's final best cost
REACHED_WITHIN = 0.01


def evaluations_to_reach(curve, within: float = REACHED_WITHIN) -> int:
    """The first evaluation count at which the best cost is within ``within`` of the
    final best (the curve's last point)."""
    final = curve[-1][1]
    for ev, best in curve:
        if math.isfinite(best) and best <= final * (1.0 + within):
            return ev
    return curve[-1][0]


def summary(runs: dict) -> dict:
    """Per optimiser: the cost reached, evaluations to reach it, spread over the seeds."""
    out = {}
    for opt, by_seed in runs.items():
        costs = np.array([r["cost"] for r in by_seed.values()])
        evals = np.array([r["evaluations_to_reach"] for r in by_seed.values()])
        out[opt] = {
            "cost": {
                "median": float(np.median(costs)),
                "min": float(costs.min()),
                "max": float(costs.max()),
            },
            "evaluations_to_reach": {
                "median": float(np.median(evals)),
                "min": int(evals.min()),
                "max": int(evals.max()),
            },
            "spread": float(costs.max() / costs.min()) if costs.min() > 0 else math.inf,
            "budget": int(next(iter(by_seed.values()))["evaluations"]),
        }
    return out


def table(doc: dict) -> str:
    s = doc["summary"]
    lines = [
        "| optimiser | cost reached, median [min, max] | evaluations to within 1 % of "
        "it, median [min, max] | spread (max / min) | budget |",
        "| --- | --- | --- | --- | --- |",
    ]
    for opt, r in s.items():
        c, e = r["cost"], r["evaluations_to_reach"]
        lines.append(
            f"| {opt} | {c['median']:.4g} [{c['min']:.4g}, {c['max']:.4g}] | "
            f"{e['median']:.0f} [{e['min']}, {e['max']}] | {r['spread']:.2f} | "
            f"{r['budget']} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", type=Path, default=REPO / "scenarios" / "tuning.toml")
    ap.add_argument("--controller", default="drs-blf")
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--optimizers", default=",".join(OPTIMIZERS))
    ap.add_argument("--population", type=int, default=15)
    ap.add_argument("--evals-per-gain", type=float, default=EVALS_PER_GAIN)
    ap.add_argument(
        "--generations",
        type=int,
        default=None,
        help="override the per-gain budget (generations after the initial one)",
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fmu-dir", type=Path, default=REPO / "build" / "fmus")
    ap.add_argument("--out", type=Path, default=REPO / "results" / "optimizers")
    ap.add_argument("--resume", action="store_true", help="continue the checkpoints")
    ap.add_argument("--overwrite", action="store_true", help="replace existing checkpoints")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    opts = [o.strip() for o in args.optimizers.split(",")]
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    ck_dir = args.out / "checkpoints"
    ck_dir.mkdir(parents=True, exist_ok=True)
    runs = {o: {} for o in opts}
    results = {o: {} for o in opts}
    t_all = time.perf_counter()
    for opt in opts:
        for k in seeds:
            ck = ck_dir / f"{args.controller}_{opt}_seed{k}.json"
            t0 = time.perf_counter()
            res, _ = tune(
                args.scenario,
                args.controller,
                fmu_dir,
                population=args.population,
                generations=args.generations,
                evals_per_gain=args.evals_per_gain,
                stop_tol=0.0,
                seed=k,
                workers=args.workers,
                checkpoint=ck,
                resume=args.resume and ck.exists(),
                overwrite=args.overwrite,
                progress=False,
                optimizer=opt,
            )
            wall = time.perf_counter() - t0
            curve = curve_of(res.history)
            runs[opt][str(k)] = {
                "cost": float(res.cost),
                "evaluations": res.n_evaluations,
                "evaluations_to_reach": evaluations_to_reach(curve),
                "curve": curve,
                "wall_s": wall,
                "stop_rule_met": bool(res.stop["converged"]),
            }
            results[opt][k] = res
            print(
                f"{opt:5s} seed {k}: cost {res.cost:.6g} after {res.n_evaluations} "
                f"evaluations (within 1 % of it from {runs[opt][str(k)]['evaluations_to_reach']}"
                f"), {wall:.0f} s",
                flush=True,
            )
    doc = {
        "controller": args.controller,
        "scenario": str(args.scenario),
        "seeds": seeds,
        "population": args.population,
        "evals_per_gain": args.evals_per_gain,
        "generations": args.generations,
        "workers": args.workers,
        "runs": runs,
        "summary": summary(runs),
        "wall_s": time.perf_counter() - t_all,
    }
    (args.out / "optimizers.json").write_text(json.dumps(doc, indent=2))
    md = table(doc)
    (args.out / "optimizers.md").write_text(md + "\n")
    plot_convergence(
        {f"{args.controller}, {o}": results[o] for o in opts}, args.out / "optimizers.png"
    )
    print()
    print(md)
    print(f"\n{doc['wall_s']:.0f} s in all; files in {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
