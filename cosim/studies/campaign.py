"""Monte-Carlo robustness campaign over plant uncertainty, every controller alike.

Each sample draws the plant's uncertain parameters (relative spreads below, uniform) and a
load scale, from one seeded generator in the driving process; every controller runs the
same samples (common random numbers) through the FMU master on the same executor as
tuning (serial, local processes, or Dask).  Per sample the metrics of ``cosim.results.metrics``
are recorded; the report gives their distributions and the constraint events.

Sample count (docs/robustness.md): with N = 60 samples and no sample showing a constraint
event, the probability of an event is below 5 % with 95 % confidence (0.95^59 < 0.05); the
empirical 10-90 % quantiles of a metric then have a standard error of about 4 % of the
spread (binomial, sqrt(0.1 * 0.9 / 60)).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from cosim.base.errors import CosimError, SimulationAborted
from cosim.base.fsio import AppendLog, atomic_write, check_output_dir, save_figure, write_text
from cosim.engine import workers as worker_cache
from cosim.engine.master import Master
from cosim.experiment.runner import record_channels, rho_of
from cosim.experiment.scenario import load_scenario
from cosim.results import metrics as M
from cosim.system.description import closed_loop
from cosim.tuning.executor import Executor
from emla_spec import registry
from emla_spec.registry import Interface
from plant_model import EmlaParameters

# relative half-widths of the uniform spreads around the nominal plant
SPREADS = {
    "R_s": 0.20,
    "L_d": 0.20,
    "L_q": 0.20,
    "psi_pm": 0.05,
    "F_coulomb": 0.30,
    "F_static": 0.30,
    "b_visc": 0.30,
    "J_m": 0.20,
    "J_g": 0.20,
    "M_rod": 0.20,
}
EFFICIENCY_SPREAD = 0.05  # absolute, on eta_drive and eta_back
LOAD_SPREAD = 0.20  # relative, on the load profile's forces


def draw_samples(n: int, seed: int) -> list[dict]:
    """n plant parameter sets (FMU parameter overrides) plus a 'load_scale' entry."""
    if int(n) != n or n < 1:
        raise CosimError(f"samples={n!r} must be a positive integer")
    rng = np.random.Generator(np.random.PCG64(seed))
    P = EmlaParameters()
    out = []
    for k in range(int(n)):
        s = {}
        for name, w in SPREADS.items():
            s[name] = float(getattr(P, name) * (1.0 + w * (2.0 * rng.random() - 1.0)))
        s["F_static"] = max(s["F_static"], s["F_coulomb"])
        for name in ("eta_drive", "eta_back"):
            s[name] = float(
                min(1.0, getattr(P, name) + EFFICIENCY_SPREAD * (2.0 * rng.random() - 1.0))
            )
        s["seed"] = 1000 + k
        s["load_scale"] = float(1.0 + LOAD_SPREAD * (2.0 * rng.random() - 1.0))
        out.append(s)
    return out


@dataclass(frozen=True)
class CampaignSpec:
    scenario: str
    controller: str
    fmu_dir: str
    controller_parameters: tuple = ()
    algorithm: str | None = None  # None: the scenario's
    interface: Interface | None = None  # None: the scenario's
    extra_delay: float | None = None  # the loop's extra command delay [s] (None: the scenario's)

    def key(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, default=str)


def _load_points(scn) -> list:
    if scn.load is None:
        return [(0.0, 0.0)]
    pts = scn.load.points() if callable(getattr(scn.load, "points", None)) else scn.load.points
    return [(float(t), float(F)) for t, F in pts]


def _master_for(spec: CampaignSpec):
    def build():

        scn = load_scenario(spec.scenario, interface=spec.interface)
        if spec.extra_delay is not None:
            scn.set_extra_delay(spec.extra_delay, "extra_delay")
        cp = dict(scn.controller_parameters.get(spec.controller, {}))
        cp.update(dict(spec.controller_parameters))
        system = closed_loop(
            Path(spec.fmu_dir),
            spec.controller,
            plant_parameters=scn.plant,
            controller_parameters=cp,
            trajectory_parameters={"waypoints": scn.waypoint_text()},
            load_fmu=True,
            load_parameters={"profile": "0:0"},
            step_size=scn.step_size,
            algorithm=spec.algorithm or scn.algorithm,
            interface=scn.interface,
        )
        return Master(system, record=record_channels(spec.controller, scn.interface)), scn, cp

    return worker_cache.cached(spec.key(), build)


def evaluate_sample(spec: CampaignSpec, sample: dict) -> dict:
    """Metrics of one sample (``failed`` holds the reason if the run did not finish)."""

    master, scn, cp = _master_for(spec)
    sample = dict(sample)
    scale = sample.pop("load_scale", 1.0)
    profile = "; ".join(f"{t!r}:{F * scale!r}" for t, F in _load_points(scn))
    try:
        rec = master.run(scn.duration, parameters={"plant": sample, "load": {"profile": profile}})
    except (SimulationAborted, CosimError) as exc:
        worker_cache.drop(spec.key())
        return {"failed": str(exc)[:500]}
    rho = tuple(
        float(cp.get(f"rho_{j}", d)) for j, d in zip((1, 2, 3, 4), rho_of(scn), strict=True)
    )
    figs = M.compute(rec, rho=rho, windows=scn.windows)
    return {k: (float(v) if isinstance(v, (int, float)) else v) for k, v in figs.items()}


#: per-sample results, one JSON object a line, appended as each sample finishes
SAMPLES_LOG = "robustness_samples.jsonl"


def run_campaign(
    scenario,
    fmu_dir,
    *,
    controllers=None,
    samples: int = 60,
    seed: int = 7,
    workers: int = 1,
    scheduler=None,
    parameters=None,
    algorithm: str | None = None,
    out_dir=None,
    interface=None,
    extra_delay: float | None = None,
) -> dict:
    """{controller: [metrics per sample]} and the drawn samples under 'samples'.

    With ``out_dir`` (checked writable before the first sample), every finished sample is
    appended at once to ``out_dir/robustness_samples.jsonl`` (``cosim.base.fsio.AppendLog``: one
    flushed line per sample: the campaign, its seed, controller, sample index, the drawn
    parameters, the metrics), so a campaign stopped or failing later keeps every sample it
    finished.  A later campaign into the same folder appends to the log, its lines told
    apart by ``"campaign"`` (its start time, process id and a random part): no
    campaign's samples are lost.
    """
    draws = draw_samples(samples, seed)
    out = {"samples": draws}
    log = None
    if out_dir is not None:
        folder = check_output_dir(out_dir, "--out")
        log = AppendLog(folder / SAMPLES_LOG)  # appended to: an earlier campaign's lines stay
    campaign = (  # its start, process and a random part: two campaigns never share it
        f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}-{os.getpid()}-{os.urandom(3).hex()}"
    )
    try:
        with Executor(workers=workers, scheduler=scheduler) as ex:
            for c in controllers or registry.CONTROLLER_KEYS:
                cp = tuple(sorted(((parameters or {}).get(c) or {}).items()))
                spec = CampaignSpec(
                    str(Path(scenario).resolve()),
                    c,
                    str(fmu_dir),
                    cp,
                    algorithm,
                    interface,
                    extra_delay,
                )
                rows = out[c] = []
                for i, r in enumerate(ex.imap(partial(evaluate_sample, spec), draws)):
                    rows.append(r)
                    if log is not None:
                        log.write_line(
                            json.dumps(
                                {
                                    "campaign": campaign,
                                    "seed": seed,
                                    "controller": c,
                                    "sample": i,
                                    "parameters": draws[i],
                                    "metrics": r,
                                },
                                default=float,
                            )
                        )
    finally:
        worker_cache.close_all()
        if log is not None:
            log.close()
    return out


SUMMARY_KEYS = (
    "position_error",
    "velocity_error",
    "torque_effort",
    "convergence_time",
    "max_abs_e1",
    "peak_current",
    "constraint_events",
    "tracking_events",
    "objective_eq67",
)


def summarize(results: dict) -> dict:
    summ = {}
    for c, rows in results.items():
        if c == "samples":
            continue
        ok = [r for r in rows if "failed" not in r]
        s: dict[str, Any] = {"n": len(rows), "failed_runs": len(rows) - len(ok)}
        for k in SUMMARY_KEYS:
            v = np.array([r.get(k, math.nan) for r in ok], dtype=float)
            if v.size:
                # "nearest": no interpolation, so an infinite value (e.g. a convergence
                # time that never came) stays inf instead of becoming NaN
                q = partial(np.quantile, v, method="nearest")
                s[k] = {
                    "median": float(q(0.5)),
                    "p10": float(q(0.1)),
                    "p90": float(q(0.9)),
                    "max": float(np.max(v)),
                }
        s["samples_with_events"] = int(sum(1 for r in ok if r["constraint_events"] > 0))
        summ[c] = s
    return summ


def write_report(results: dict, out_dir, *, command: str) -> dict:
    out = check_output_dir(out_dir, "--out")
    summ = summarize(results)
    write_text(
        out / "robustness_summary.json", json.dumps({"command": command, "summary": summ}, indent=2)
    )
    samples = results["samples"]
    with atomic_write(out / "robustness_samples.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        pnames = list(samples[0])
        ctrls = [c for c in results if c != "samples"]
        w.writerow(["sample", *pnames, *[f"{c}.{k}" for c in ctrls for k in SUMMARY_KEYS]])
        for i, s in enumerate(samples):
            row = [i, *[s[p] for p in pnames]]
            for c in ctrls:
                r = results[c][i]
                row += [r.get(k, math.nan) for k in SUMMARY_KEYS]
            w.writerow(row)
    png = plot_distributions(results, out / "robustness.png")
    return {
        "summary": out / "robustness_summary.json",
        "samples": out / "robustness_samples.csv",
        "plot": png,
        "table": format_summary(summ),
    }


def format_summary(summ: dict) -> str:
    lines = [f"{'metric':<20}" + "".join(f"{c + ' median [p10, p90]':>34}" for c in summ)]
    for k in SUMMARY_KEYS:
        cells = []
        for c in summ:
            d = summ[c].get(k)
            cells.append(
                f"{d['median']:>12.4g} [{d['p10']:.3g}, {d['p90']:.3g}]".rjust(34)
                if d
                else f"{'-':>34}"
            )
        lines.append(f"{k:<20}" + "".join(cells))
    lines.append(
        f"{'samples with events':<20}"
        + "".join(f"{summ[c]['samples_with_events']:>34d}" for c in summ)
    )
    lines.append(f"{'failed runs':<20}" + "".join(f"{summ[c]['failed_runs']:>34d}" for c in summ))
    return "\n".join(lines)


def plot_distributions(results: dict, path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = (
        "position_error",
        "velocity_error",
        "torque_effort",
        "max_abs_e1",
        "peak_current",
        "constraint_events",
    )
    ctrls = [c for c in results if c != "samples"]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, k in zip(axes.ravel(), keys, strict=True):
        data = [[r[k] for r in results[c] if "failed" not in r] for c in ctrls]
        ax.boxplot(data, tick_labels=[c.upper() for c in ctrls])
        ax.set_title(k)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"Robustness over {len(results['samples'])} plant samples")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)
