"""Bring your own FMU, what is run and measured: the outputs of a user's components, the
paper's figures from whatever was recorded, and SSP archives through the master.  (The
component swap itself, ``[components.<role>]``, is ``cosim.system.components``.)

``paper_metrics`` computes the paper's figures (``cosim.results.metrics.compute``) from whatever
was recorded: a figure whose signals are missing (a plant FMU without ``i_q``, a
controller without ``e_1``...) is NaN and listed in ``figures["unavailable"]`` with the
channels it needs, and a criterion on it is not applied and said so
(``applicable_criteria``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cosim.base.errors import CosimError, RunInterrupted, SimulationAborted
from cosim.base.fsio import write_text
from cosim.base.progress import Progress
from cosim.base.values import steps_of
from cosim.engine.fmi import FmuComponent, unit_of
from cosim.engine.isolation import run_master
from cosim.engine.master import Master
from cosim.experiment.toml_values import check_name
from cosim.results import metrics as M
from cosim.results.recording import ALIASES, Recording
from cosim.system.description import SystemDescription
from emla_spec import registry


def existing_outputs(system: SystemDescription, wanted) -> list:
    """``wanted`` ("component.variable") restricted to outputs the system's FMUs have
    (the closed loop's extra channels, which a user's FMU may lack)."""

    fcs = {c.name: FmuComponent(c.name, c.fmu) for c in system.components}
    out = []
    for item in wanted:
        cname, _, vname = item.partition(".")
        fc = fcs.get(cname)
        v = fc.vars.get(vname) if fc is not None else None
        if v is not None and v.causality == "output":
            out.append(item)
    return out


def own_outputs(system: SystemDescription, roles) -> list:
    """Every Real, Integer, Enumeration and Boolean output of the components ``roles``
    (a user's FMUs)."""

    out = []
    for c in system.components:
        if c.name not in roles:
            continue
        fc = FmuComponent(c.name, c.fmu)
        out += [
            f"{c.name}.{v.name}"
            for v in fc.md.modelVariables
            if v.causality == "output" and v.type in ("Real", "Integer", "Enumeration", "Boolean")
        ]
    return out


# --- metrics of what was recorded --------------------------------------------------

#: the signals (short names, cosim.results.recording.ALIASES) each figure needs
NEEDS = {
    "position_error": ("x", "x_ref"),
    "max_abs_e1": ("x", "x_ref"),
    "convergence_time": ("x", "x_ref"),
    "velocity_error": ("v", "v_ref"),
    "objective_eq67": ("x", "x_ref", "v", "v_ref"),
    "objective_normalised": ("x", "x_ref", "v", "v_ref"),
    "torque_effort": ("tau_m",),
    "torque_command": ("tau_ref",),
    "saturation_time_torque": ("tau_ref",),
    "peak_i_q": ("i_q",),
    "peak_current": ("i_q", "i_d"),
    "peak_voltage": ("u_q", "u_d"),
    "saturation_time_u_q": ("u_q",),
    "saturation_time_u_d": ("u_d",),
    "rms_step_change_u_q": ("u_q",),
    "share_u_q_at_limit": ("u_q",),
    # e2 of the safety figures is the measured v - v_ref (cosim.results.metrics.compute)
    **{f"peak_e{j}_over_rho{j}": (f"e_{j}",) for j in (1, 3, 4)},
    **{f"excursions_{j}": (f"e_{j}",) for j in (1, 2, 3, 4)},
    **{f"tracking_excursions_{j}": (f"e_{j}",) for j in (1, 3, 4)},
    "peak_e2_over_rho2": ("v", "v_ref"),
    "tracking_excursions_2": ("v", "v_ref"),
    "tracking_events": ("e_1", "v", "v_ref", "e_3", "e_4"),
    "constraint_events": ("e_1", "e_2", "e_3", "e_4"),
    "peak_law_e2_over_rho2": ("e_2",),
}
# the windowed rows (cosim.results.metrics.Windows) need what their whole-run row needs
_WINDOWED = ("position_error", "velocity_error", "torque_effort", "torque_command")


def _needs(key: str) -> tuple:
    for base in _WINDOWED:
        if key.startswith(base + "_"):
            return NEEDS[base]
    return NEEDS.get(key, ())


_SIGNALS = (
    "x",
    "x_ref",
    "v",
    "v_ref",
    "i_q",
    "i_d",
    "u_q",
    "u_d",
    "tau_ref",
    "tau_m",
    "e_1",
    "e_2",
    "e_3",
    "e_4",
)


class _Filled:
    """A recording with NaN columns for the signals it lacks (metrics see every name)."""

    def __init__(self, rec, missing):
        self._rec = rec
        self._missing = set(missing)
        self._nan = np.full(len(rec), math.nan)
        self.names = list(rec.names) + [m for m in missing if m not in rec.names]

    def __len__(self):
        return len(self._rec)

    def __contains__(self, name):
        return name in self._rec or name in self._missing

    def __getitem__(self, name):
        if name in self._missing:
            return self._nan
        return self._rec[name]


def _channel(name: str) -> str:

    return ALIASES.get(name, name)


def paper_metrics(rec, *, rho, windows=None) -> dict:
    """``cosim.results.metrics.compute`` of ``rec``; figures that need signals ``rec`` lacks are
    NaN and listed in ``["unavailable"]`` ({figure: "channels it needs"})."""

    missing = [s for s in _SIGNALS if s not in rec]
    if "time" not in rec.names:
        raise CosimError("recording has no time column")
    if not missing:
        return M.compute(rec, rho=rho, windows=windows)
    figs: dict[str, Any] = M.compute(_Filled(rec, missing), rho=rho, windows=windows)
    unavailable = {}
    for key, val in figs.items():
        needs = [s for s in _needs(key) if s in missing]
        if needs or (not _needs(key) and isinstance(val, float) and math.isnan(val)):
            unavailable[key] = ", ".join(_channel(s) for s in (needs or missing))
            figs[key] = math.nan
    figs["unavailable"] = unavailable
    return figs


def applicable_criteria(figures: dict, criteria: dict) -> tuple[dict, list]:
    """(criteria whose figure is available, notes on those that are not)."""
    unavailable = figures.get("unavailable", {})
    keep = {k: v for k, v in criteria.items() if k not in unavailable}
    notes = [
        f"{k} not applied: needs {unavailable[k]}, not recorded"
        for k in criteria
        if k in unavailable
    ]
    return keep, notes


# --- running an SSP archive ---------------------------------------------------------


def run_ssp(
    ssp,
    out_dir=None,
    *,
    duration=None,
    progress: bool = True,
    formats=("npz",),
    plots: bool = True,
    rho=None,
    supervision=None,
) -> tuple:
    """Run an ``SspSystem`` (``cosim.ssp.reader.load_ssp``) through the master.

    Returns (recording, figures, plot paths): the recording of every Real and Integer
    output (saved as ``<out_dir>/<name>.npz`` and the figures as ``<name>_metrics.json``
    when ``out_dir`` is given), the paper's figures of what was recorded
    (``paper_metrics``), and the plots: every recorded signal per component, plus the
    closed-loop plots when the recording has the closed loop's signals.

    The archive's FMUs are foreign: they step in a supervised child process
    (``cosim.engine.isolation``), which streams the rows into ``out_dir`` as they are recorded;
    an aborted run keeps them there (``SimulationAborted.result``) and its message names
    the archive.
    """
    import json

    duration = ssp.duration if duration is None else float(duration)
    if rho is None:
        rho = ssp_rho(ssp.system)
    if duration is None:
        raise CosimError(f"{ssp.path}: the SSD has no DefaultExperiment stopTime: give --stop-time")
    h = ssp.system.step_size

    n = steps_of(str(ssp.path), duration, h)
    if abs(n * h - duration) > 1e-9 * max(1.0, duration):
        raise CosimError(
            f"{ssp.path}: stop time {duration!r} s is not a whole number of "
            f"{h!r} s steps ({ssp.step_source})"
        )
    name = ssp.path.stem if _safe(ssp.path.stem) else "system"
    check_name(str(ssp.path), name)
    stem = None
    if out_dir is not None:
        stem = Path(out_dir) / name
        Recording.check_writable(stem)
    cb = Progress(name[:8], duration) if progress else None

    try:
        master = Master(ssp.system, record=ssp.record)
    except CosimError as exc:
        raise CosimError(f"{ssp.path}: {exc}") from None
    with master:
        units = {
            f"{fc.name}.{n}": _unit(fc.vars[n])
            for fc in master.components
            for n in fc.vars
            if _unit(fc.vars[n])
        }
        try:
            rec = run_master(
                master,
                duration,
                foreign=True,
                supervision=supervision,
                progress=cb,
                progress_every=max(1, int(round(1.0 / h))),
                output=stem,
                formats=formats,
            )
        except SimulationAborted as exc:
            if exc.result is not None:
                exc.result.meta.update(ssp=str(ssp.path), units=units, step_source=ssp.step_source)
                if stem is not None:
                    exc.result.save(stem, formats)
            if isinstance(exc, RunInterrupted):  # the signal kept: the exit status
                raise RunInterrupted(f"{ssp.path}: {exc}", exc.result, exc.signum) from None
            raise type(exc)(f"{ssp.path}: {exc}", exc.result) from None
        except CosimError as exc:
            raise type(exc)(f"{ssp.path}: {exc}") from None
    rec.meta.update(ssp=str(ssp.path), units=units, step_source=ssp.step_source)
    if stem is not None:
        rec.save(stem, formats)
    figures = paper_metrics(rec, rho=rho)
    figures["real_time_factor"] = duration / rec.meta["wall_time_s"]
    paths = []
    if out_dir is not None:
        write_text(
            Path(out_dir) / f"{name}_metrics.json", json.dumps(figures, indent=2, default=float)
        )
        if plots:
            from cosim.results.plots import (  # matplotlib: only when plotting
                plot_experiment,
                plot_signals,
            )

            paths = plot_signals(rec, out_dir, prefix=name)
            closed = (
                "time",
                "x_ref",
                "v_ref",
                "x",
                "v",
                "e_1",
                "e_2",
                "e_3",
                "e_4",
                "tau_ref",
                "tau_m",
                "i_q",
                "i_d",
                "u_q",
                "u_d",
            )
            if all(c in rec for c in closed):
                paths += plot_experiment(
                    {"DRS-BLF" if "controller.theta_hat_1" in rec.names else "PID": rec},
                    out_dir,
                    rho=rho,
                    prefix=name,
                )
    return rec, figures, paths


def _safe(stem: str) -> bool:
    import re

    return bool(re.match(r"^[A-Za-z0-9][A-Za-z0-9._-]*$", stem)) and ".." not in stem


def _unit(var):

    return unit_of(var)


def ssp_rho(system) -> tuple:
    """The safety bounds rho_1..rho_4 of the system's ``controller`` component (its bound
    values, else the paper's law's defaults): the bounds its error metrics are measured to."""
    spec = registry.paper()
    d = spec.default_parameters()
    names = [c.name for c in system.components]
    p = system.component("controller").parameters if "controller" in names else {}
    return tuple(float(p.get(n, getattr(d, n))) for n in spec.safety_bounds)
