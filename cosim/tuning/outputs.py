"""What a tuning leaves behind: the gains (JSON and SSP parameter set), the history CSV,
the objective's curve and the convergence plot.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from cosim.base.errors import TuningError
from cosim.base.fsio import atomic_write, save_figure, write_text
from cosim.ssp.parameter_sets import write_parameter_set
from cosim.tuning.objective import DEFAULT_OBJECTIVE


def output_paths(controller: str, out_dir, prefix: str | None = None) -> list[Path]:
    """The files :func:`write_outputs` writes for *controller* (or *prefix*) in *out_dir*:
    the gains JSON and .ssv, the history CSV, the objective's plot."""
    out = Path(out_dir)
    stem = prefix or f"{controller}_gains"
    hstem = prefix or controller
    return [
        out / f"{stem}.json",
        out / f"{stem}.ssv",
        out / f"{hstem}_history.csv",
        out / f"{hstem}_objective.png",
    ]


def check_replaceable(paths, *, overwrite: bool, what: str) -> None:
    """Before any work: TuningError naming the files of *paths* that exist, unless
    *overwrite* (``--overwrite``); a tuning never replaces gains silently (the committed
    ones of ``cosim/params`` among them)."""
    there = [Path(p) for p in paths if Path(p).exists()]
    if there and not overwrite:
        shown = ", ".join(p.name for p in there[:6]) + (
            f" and {len(there) - 6} more" if len(there) > 6 else ""
        )
        raise TuningError(
            f"{what} {there[0].parent} already holds {shown}: give --overwrite to replace "
            "them, or another folder"
        )


def write_outputs(
    result,
    names,
    controller: str,
    out_dir,
    *,
    command: str,
    seed: int,
    scenario: str,
    base_parameters=None,
    objective: str = DEFAULT_OBJECTIVE,
    prefix: str | None = None,
    extra: dict | None = None,
) -> dict:
    """Best gains (JSON + SSP .ssv), objective history (CSV + plot). Returns the paths.

    Files: ``<controller>_gains.json``, ``<controller>_gains.ssv``,
    ``<controller>_history.csv``, ``<controller>_objective.png``; with ``prefix`` (a seed's
    outputs, ``cosim.studies.study``) ``<prefix>.json``, ``<prefix>.ssv``, ``<prefix>_history.csv``,
    ``<prefix>_objective.png``.  ``extra``: more keys for the gains JSON.
    """

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = dict(base_parameters or {})
    params.update({n: float(v) for n, v in zip(names, result.x, strict=True)})
    gains_json, ssv_path, hist_csv, png = output_paths(controller, out, prefix)
    write_text(
        gains_json,
        json.dumps(
            {
                "controller": controller,
                "parameters": params,
                "cost": result.cost,
                "objective": objective,
                "scenario": scenario,
                "seed": seed,
                "command": command,
                "evaluations": result.n_evaluations,
                "generations": len(result.history) - 1,
                "population": int(result.population.shape[0]),
                **(
                    {"optimizer": result.stop["optimizer"], "convergence": result.stop}
                    if getattr(result, "stop", None)
                    else {}
                ),
                # the boxes, the gains on their ends, the winner's cost split (tune)
                **({"search": result.search} if getattr(result, "search", None) else {}),
                **(extra or {}),
            },
            indent=2,
        ),
    )
    ssv = write_parameter_set(ssv_path, "controller", params)
    with atomic_write(hist_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "generation",
                "evaluations",
                "best_cost",
                "worst_cost",
                "mean_cost",
                "n_failed",
                *names,
            ]
        )
        pop = int(result.population.shape[0])
        for h in result.history:
            w.writerow(
                [
                    h["generation"],
                    h.get("evaluations", pop * (h["generation"] + 1)),
                    repr(h["best_cost"]),
                    repr(h["worst_cost"]),
                    repr(h["mean_cost"]),
                    h["n_failed"],
                    *[repr(v) for v in h["best_x"]],
                ]
            )
    plot_history([result], [controller], png)
    return {"gains": gains_json, "ssv": ssv, "history": hist_csv, "plot": png}


def plot_history(results, labels, path, *, title: str | None = None) -> Path:
    """The best cost against the evaluations, one line per result (the paper's Fig. 6a
    has it against the generation); a run's stop is marked with its point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    _draw_curves(ax, results, labels)
    opt = {getattr(r, "stop", {}).get("optimizer", "jaya") for r in results}
    ax.set_title(
        title
        or ("CMA-ES" if opt == {"cma"} else "Jaya" if opt == {"jaya"} else "tuning")
        + ": best objective against evaluations"
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def _draw_curves(ax, results, labels) -> None:
    for r, lab in zip(results, labels, strict=True):
        pop = int(r.population.shape[0])
        ev = [h.get("evaluations", pop * (h["generation"] + 1)) for h in r.history]
        best = [h["best_cost"] for h in r.history]
        stop = getattr(r, "stop", {}) or {}
        if stop:
            lab = f"{lab} ({'converged' if stop.get('converged') else 'not converged'})"
        winner = (getattr(r, "search", {}) or {}).get("winner")
        if winner and winner["constraint_dominated"]:  # a stall, whatever the rule says
            lab = f"{lab}, outside the bounds"
        (line,) = ax.semilogy(ev, best, marker="o", ms=2, label=lab)
        if stop.get("converged"):
            ax.plot(ev[-1], best[-1], marker="s", ms=6, color=line.get_color())
    ax.set_xlabel("evaluations")
    ax.set_ylabel("objective (best so far)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


def plot_convergence(curves: dict, path) -> Path:
    """The seed study's tuning curves: one panel per controller, one line per seed
    (``curves``: controller label -> {seed: result})."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(curves)
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4), squeeze=False)
    for ax, (label, by_seed) in zip(axes[0], curves.items(), strict=True):
        _draw_curves(ax, list(by_seed.values()), [f"seed {k}" for k in by_seed])
        ax.set_title(label)
    fig.suptitle("Tuning: best objective against evaluations (square: the stop rule met)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)
