"""The seed study: each controller tuned with several seeds at the same budget, the paper
scenario run with every seed's gains, the table as the median and range over the seeds.

    emla-cosim study --seeds 1,2,3,4,5 --population 15 --generations 30 --workers 2

Per controller and seed k, the tuning (``cosim.tuning.tune``, same scenario, objective
and budget for every controller) writes ``<params>/seeds/<controller>_seed<k>.json``
(with its ``.ssv``, history and plot). The committed gains
``<params>/<controller>_gains.json`` are those of the seed with the lowest tuning cost
(``pick="best"``: the seeds are restarts of one tuning) or the median one
(``pick="median"``, the lower middle one for an even number of seeds); the tuning cost
alone chooses. The paper scenario then runs with every seed's gains; the chosen seed's
runs are saved in ``--out`` (recordings, the plots of ``emla-cosim run``), and
``<out>/<scenario>_metrics.json`` holds, beside each controller's chosen-seed metrics
(the layout of ``emla-cosim run``): the top-level ``"seeds"`` list, every seed's
metrics, and per table row the median, the range over the seeds and whether the same
controller wins on every seed (seed k of one controller against seed k of the other).
docs/tuning.md, "Seeds".
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cosim.base.errors import CosimError
from cosim.base.fsio import check_output_dir, write_text
from cosim.experiment.runner import paper_parameters, rho_of, run_scenario
from cosim.experiment.scenario import load_scenario
from cosim.results.table import PAPER_COLUMNS, PAPER_TABLE, TABLE_ROWS
from cosim.tuning.convergence import EVALS_PER_GAIN, STOP_TOL, convergence_note
from cosim.tuning.objective import DEFAULT_BOUND_MARGIN, DEFAULT_DELAY_MARGIN, DEFAULT_OBJECTIVE
from cosim.tuning.outputs import (
    check_replaceable,
    output_paths,
    plot_convergence,
    write_outputs,
)
from cosim.tuning.tune import check_checkpoint, tune
from emla_spec.registry import CONTROLLER_KEYS

#: fewest seeds a study accepts (a spread needs several; the issue asks for at least 5)
MIN_SEEDS = 2


def parse_seeds(text: str) -> list[int]:
    """``"1,2,3,4,5"`` -> [1, 2, 3, 4, 5]; each a non-negative integer, no repeats."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            k = int(part)
        except ValueError:
            raise CosimError(f"--seeds {text!r}: {part!r} is not an integer") from None
        if k < 0:
            raise CosimError(f"--seeds {text!r}: seed {k} must be >= 0")
        if k in seeds:
            raise CosimError(f"--seeds {text!r}: seed {k} is given twice")
        seeds.append(k)
    if len(seeds) < MIN_SEEDS:
        raise CosimError(f"--seeds {text!r}: a study needs at least {MIN_SEEDS} seeds")
    return seeds


def seed_prefix(controller: str, seed: int) -> str:
    return f"{controller}_seed{seed}"


def median_seed(costs: dict) -> int:
    """The seed whose cost is the median (the lower middle one for an even count)."""
    order = sorted(costs, key=lambda k: (costs[k], k))
    return order[(len(order) - 1) // 2]


def best_seed(costs: dict) -> int:
    """The seed with the lowest cost (the lowest seed of a tie)."""
    return min(costs, key=lambda k: (costs[k], k))


#: ``--pick``: which seed's gains are committed, chosen on the tuning cost alone (the
#: paper scenario's figures never choose); ``best``: the seeds are restarts of one tuning
#: and the lowest cost is kept; ``median``: a typical restart's
PICKS = {"best": (best_seed, "lowest tuning cost"), "median": (median_seed, "median tuning cost")}


def spread(per_seed: dict, seeds: list) -> dict:
    """Per table row (and the safety figures): median, min, max over the seeds for each
    controller, the winner (lower value) per seed and whether it is the same on all."""
    keys = [k for k, _, _ in TABLE_ROWS] + [
        "constraint_events",
        "tracking_events",
        "peak_e1_over_rho1",
        "peak_law_e2_over_rho2",
        "peak_e2_over_rho2",
        "max_abs_e1",
    ]
    out = {}
    ctrls = list(per_seed)
    for key in keys:
        row: dict[str, Any] = {}  # per controller, then the winners
        for c in ctrls:
            v = np.array([per_seed[c][str(k)].get(key, math.nan) for k in seeds], dtype=float)
            if np.all(np.isnan(v)):
                break
            # "nearest" keeps an infinite settling time infinite instead of NaN
            row[c] = {
                "median": float(np.quantile(v, 0.5, method="nearest")),
                "min": float(np.min(v)),
                "max": float(np.max(v)),
            }
        else:
            if len(ctrls) >= 2:
                winners = []
                for k in seeds:  # the lowest of all controllers on seed k ("tie": shared)
                    vals = {c: per_seed[c][str(k)].get(key) for c in ctrls}
                    low = min(vals.values())
                    best = [c for c, v in vals.items() if v == low]
                    winners.append(best[0] if len(best) == 1 else "tie")
                row["winner_per_seed"] = winners
                row["same_winner"] = len(set(winners)) == 1 and winners[0] != "tie"
            out[key] = row
    return out


def run_study(
    *,
    seeds,
    tuning_scenario,
    paper_scenario,
    fmu_dir,
    params_dir,
    out_dir,
    population: int = 15,
    generations: int | None = None,
    workers: int = 1,
    scheduler=None,
    objective=None,
    algorithm=None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    command: str = "emla-cosim study",
    controllers=None,
    log=print,
    plots: bool = True,
    interface=None,
    optimizer: str = "jaya",
    evals_per_gain=None,
    stop_tol=None,
    extra_delay: float | None = None,
    delay_margin: int = DEFAULT_DELAY_MARGIN,
    caps: bool = True,
    bound_margin: float = DEFAULT_BOUND_MARGIN,
    pick: str = "best",
) -> dict:
    """Tune every controller with every seed, run the paper scenario with each seed's gains,
    write the files of the module docstring; returns the study's metrics document."""

    if pick not in PICKS:
        raise CosimError(f"--pick {pick!r}: expected one of {', '.join(PICKS)}")
    choose, rule = PICKS[pick]
    evals_per_gain = EVALS_PER_GAIN if evals_per_gain is None else evals_per_gain
    stop_tol = STOP_TOL if stop_tol is None else stop_tol

    objective = objective or DEFAULT_OBJECTIVE
    params_dir = check_output_dir(params_dir, "--params")
    seeds_dir = check_output_dir(Path(params_dir) / "seeds", "--params seeds folder")
    out_dir = check_output_dir(out_dir, "--out")
    ck_dir = check_output_dir(Path(out_dir) / "checkpoints", "--out checkpoints folder")
    tuning_scn = load_scenario(tuning_scenario, interface=interface)
    scn = load_scenario(paper_scenario, interface=interface)
    controllers = list(controllers or scn.controllers)  # default: the scenario's
    interface = scn.interface
    if algorithm is not None:
        scn.algorithm = algorithm
    if extra_delay is not None:
        scn.set_extra_delay(extra_delay)
        tuning_scn.set_extra_delay(extra_delay)
    if resume and overwrite:
        raise CosimError("--resume and --overwrite exclude each other")
    if not resume:  # every checkpoint rule checked before the first evaluation
        for c in controllers:
            for k in seeds:
                check_checkpoint(
                    ck_dir / f"{seed_prefix(c, k)}_checkpoint.json",
                    resume=False,
                    overwrite=overwrite,
                )
    checkpoints = [
        ck_dir / f"{seed_prefix(c, k)}_checkpoint.json" for c in controllers for k in seeds
    ]
    if not (resume and any(ck.exists() for ck in checkpoints)):
        # a study that starts (not one that continues its checkpoints) replaces no gains
        # file of --params, the committed ones above all, without --overwrite
        check_replaceable(
            [p for c in controllers for p in output_paths(c, params_dir)],
            overwrite=overwrite,
            what="--params",
        )
        check_replaceable(
            [
                p
                for c in controllers
                for k in seeds
                for p in output_paths(c, seeds_dir, seed_prefix(c, k))
            ],
            overwrite=overwrite,
            what="--params seeds folder",
        )
    tuned: dict[str, dict[int, tuple[Any, list[str]]]] = {c: {} for c in controllers}
    costs: dict[str, dict[int, float]] = {c: {} for c in controllers}
    for c in controllers:
        for k in seeds:
            ck = ck_dir / f"{seed_prefix(c, k)}_checkpoint.json"
            result, names = tune(
                tuning_scenario,
                c,
                fmu_dir,
                population=population,
                generations=generations,
                seed=k,
                workers=workers,
                scheduler=scheduler,
                checkpoint=ck,
                resume=resume and ck.exists(),
                overwrite=overwrite,
                progress=progress,
                objective=objective,
                algorithm=algorithm,
                interface=interface,
                optimizer=optimizer,
                evals_per_gain=evals_per_gain,
                stop_tol=stop_tol,
                extra_delay=extra_delay,
                delay_margin=delay_margin,
                caps=caps,
                bound_margin=bound_margin,
            )
            write_outputs(
                result,
                names,
                c,
                seeds_dir,
                command=command,
                seed=k,
                scenario=str(tuning_scenario),
                objective=objective,
                prefix=seed_prefix(c, k),
                extra={
                    "interface": interface.key,
                    "extra_delay": tuning_scn.extra_delay,  # the tuning's, not the run's
                    "delay_margin": delay_margin,
                    "bound_margin": bound_margin,
                },
            )
            tuned[c][k] = (result, names)
            costs[c][k] = float(result.cost)
            log(
                f"{c} seed {k}: {objective} = {result.cost:.6g} after "
                f"{result.n_evaluations} evaluations ("
                + convergence_note(result.stop, result.search)
                + ")"
            )
    from emla_spec.registry import LABELS as _LABELS

    conv_png = plot_convergence(
        {_LABELS[c]: {k: tuned[c][k][0] for k in seeds} for c in controllers},
        Path(out_dir) / "tuning_convergence.png",
    )
    log(f"tuning curves (one line per seed): {conv_png}")
    chosen = {}
    for c in controllers:
        chosen[c] = choose(costs[c])
        result, names = tuned[c][chosen[c]]
        write_outputs(
            result,
            names,
            c,
            params_dir,
            command=command,
            seed=chosen[c],
            scenario=str(tuning_scenario),
            objective=objective,
            extra={
                "interface": interface.key,
                "extra_delay": tuning_scn.extra_delay,  # the tuning's, not the run's
                "delay_margin": delay_margin,
                "bound_margin": bound_margin,
                "seeds": list(seeds),
                "chosen": rule,
                "seed_costs": {str(k): costs[c][k] for k in seeds},
            },
        )
        log(
            f"{c}: committed gains of seed {chosen[c]} ({rule}) in "
            f"{Path(params_dir) / f'{c}_gains.json'}"
        )
    per_seed: dict[str, dict[str, dict[str, Any]]] = {c: {} for c in controllers}
    chosen_runs = {}
    base = {c: dict(scn.controller_parameters.get(c, {})) for c in controllers}
    for k in seeds:
        for c in controllers:
            result, names = tuned[c][k]
            scn.controller_parameters[c] = {
                **base[c],
                **{n: float(v) for n, v in zip(names, result.x, strict=True)},
            }
        keep = [c for c in controllers if chosen[c] == k]
        if keep:
            res = run_scenario(scn, fmu_dir, out_dir, controllers=keep, progress=progress)
            chosen_runs.update(res)
            rest = [c for c in controllers if c not in keep]
            if rest:
                res.update(run_scenario(scn, fmu_dir, None, controllers=rest, progress=progress))
        else:
            res = run_scenario(scn, fmu_dir, None, controllers=list(controllers), progress=progress)
        for c, (_, figs, failed) in res.items():
            per_seed[c][str(k)] = {**figs, "failed_criteria": failed}
        log(
            f"{scn.name} with seed {k}: "
            + "; ".join(
                f"{c} " + ("passed" if not res[c][2] else "FAILED " + "; ".join(res[c][2]))
                for c in controllers
            )
        )
    if plots:  # the chosen seeds' runs, as `emla-cosim run` plots them
        from cosim.results.plots import plot_experiment  # matplotlib: only when plotting
        from emla_spec.registry import LABELS

        for c in controllers:
            result, names = tuned[c][chosen[c]]
            scn.controller_parameters[c] = {
                **base[c],
                **{n: float(v) for n, v in zip(names, result.x, strict=True)},
            }
        doc_plots = plot_experiment(
            {LABELS[c]: chosen_runs[c][0] for c in controllers},
            out_dir,
            rho=rho_of(scn),
            prefix=scn.name,
            drs_blf=paper_parameters(scn),
        )
        log("plots: " + ", ".join(str(p) for p in doc_plots))
    doc = {
        "seeds": list(seeds),
        "command": command,
        "tuning_scenario": str(tuning_scenario),
        "objective": objective,
        "population": population,
        "generations": generations,
        "optimizer": optimizer,
        "evals_per_gain": evals_per_gain,
        "stop_tol": stop_tol,
        "convergence_plot": str(conv_png),
        "pick": pick,
        "chosen_by": rule,
    }
    for c in controllers:
        _, figs, failed = chosen_runs[c]
        doc[c] = {
            "metrics": figs,
            "failed_criteria": failed,
            "chosen_seed": chosen[c],
            "seeds_passing_criteria": [
                k for k in seeds if not per_seed[c][str(k)]["failed_criteria"]
            ],
            "tuning_costs": {str(k): costs[c][k] for k in seeds},
            "tuning_convergence": {str(k): tuned[c][k][0].stop for k in seeds},
            "per_seed": per_seed[c],
        }
    doc["spread"] = spread(per_seed, seeds)
    path = Path(out_dir) / f"{scn.name}_metrics.json"
    write_text(path, json.dumps(doc, indent=2, default=float))
    doc["_path"] = str(path)
    doc["_chosen_runs"] = chosen_runs
    return doc


def format_spread(doc: dict) -> str:
    """The table as median [min, max] over the seeds, and whether one controller wins on
    every seed."""
    from emla_spec.registry import LABELS

    ctrls = [c for c in CONTROLLER_KEYS if c in doc]
    head = (
        f"{'criterion (seeds ' + ','.join(map(str, doc['seeds'])) + ')':<34}"
        + "".join(
            f"{'paper ' + LABELS[c]:>12}{'ours ' + LABELS[c] + ' median [min, max]':>36}"
            for c in ctrls
        )
        + f"{'same winner':>14}"
    )
    lines = [head, "-" * len(head)]
    labels = {k: (lab, pk) for k, lab, pk in TABLE_ROWS}
    for key, row in doc["spread"].items():
        lab, pk = labels.get(key, (key, None))
        cells = ""
        for c in ctrls:
            col = PAPER_COLUMNS.get(LABELS[c])  # the paper reports its two controllers only
            paper = PAPER_TABLE[pk][col] if pk and col is not None else math.nan
            d = row[c]
            cells += (f"{paper:>12.4g}" if pk and col is not None else f"{'':>12}") + (
                f"{d['median']:.4g} [{d['min']:.3g}, {d['max']:.3g}]"
            ).rjust(36)
        same = row.get("same_winner")
        win = (LABELS[row["winner_per_seed"][0]] if same else "no") if same is not None else "-"
        lines.append(f"{lab:<34}{cells}{win:>14}")
    for c in ctrls:
        passing = doc[c].get("seeds_passing_criteria")
        if passing is not None:
            lines.append(
                f"{LABELS[c]}: committed seed {doc[c]['chosen_seed']} "
                f"({doc['chosen_by']}); the paper scenario's "
                f"criteria passed on {len(passing)} of {len(doc['seeds'])} seeds"
                + (f" ({', '.join(map(str, passing))})" if passing else "")
            )
    return "\n".join(lines)
