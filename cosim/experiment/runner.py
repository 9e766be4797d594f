"""Running scenarios through the FMU master: build check, progress, metrics, results."""

from __future__ import annotations

import json
import logging
import sys
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path

from cosim.base.errors import CosimError
from cosim.base.fsio import write_text
from cosim.base.progress import Progress
from cosim.engine.isolation import run_master
from cosim.engine.master import Master
from cosim.experiment.byo import (
    applicable_criteria,
    existing_outputs,
    own_outputs,
    paper_metrics,
)
from cosim.experiment.scenario import Scenario, evaluate_criteria
from cosim.results import metrics as M
from cosim.results.recording import Recording
from cosim.results.staging import Staging
from cosim.results.table import format_table
from cosim.system.description import SystemError_
from emla_spec import registry
from emla_spec.registry import LABELS, Controller, Interface

log = logging.getLogger(__name__)

#: what the FMUs are built from: the build itself and every bundled package
_SOURCE_PACKAGES = ("emla_spec", "fmu_build", "plant_model", "emla_controller_fmu", "fmu_src")


def _newest_source() -> float:
    import fmu_build

    root = fmu_build.REPO
    newest = 0.0
    for pkg in _SOURCE_PACKAGES:
        for f in [*(root / pkg).glob("*.py"), *(root / pkg).glob("*.pxd")]:
            newest = max(newest, f.stat().st_mtime)  # the .pxd: the compiled forms' types
    for f in (root / "fmu_build" / "pythonfmu_export" / "patches").glob("*.patch"):
        newest = max(newest, f.stat().st_mtime)  # the FMU binary's patches
    return newest


def ensure_fmus(fmu_dir: Path, *, force: bool = False, quiet: bool = False) -> Path:
    """Build the FMUs into ``fmu_dir`` when one is missing or older than its sources."""
    fmu_dir = Path(fmu_dir)
    files = [fmu_dir / f"{n}.fmu" for n in registry.MODELS]
    if not force and all(f.exists() for f in files):
        oldest = min(f.stat().st_mtime for f in files)
        if oldest >= _newest_source():
            return fmu_dir
    import fmu_build
    from fmu_build.builder import check_replaceable

    for f in files:  # a user's own FMU of the same name is never replaced
        try:
            check_replaceable(f)
        except fmu_build.FmuBuildError as exc:
            raise CosimError(f"the FMUs in {fmu_dir} need a rebuild, but {exc}") from None
    if not quiet:
        print(f"building FMUs into {fmu_dir} ...", file=sys.stderr, flush=True)
    rc = fmu_build.main(["--dest", str(fmu_dir)])
    if rc:
        raise CosimError(f"FMU build into {fmu_dir} failed (exit {rc})")
    return fmu_dir


def safety_bounds_source(controller: str) -> Controller:
    """The controller whose safety bounds rho_1..rho_4 the run is measured against: its
    own if it has them, else the paper's law's (the user's bounds, the same for every
    controller of a scenario)."""
    spec = registry.of_key(controller)
    return spec if spec is not None and spec.safety_bounds else registry.paper()


def rho_of(scn: Scenario, controller: str | None = None) -> tuple:
    """The safety bounds (rho_1..rho_4) of the scenario for *controller* (None: the
    paper's law's, the bounds the plots draw)."""
    if controller is None:
        controller = registry.paper().key
    spec = safety_bounds_source(controller)
    params = scn.parameters_of(spec.key)
    return tuple(float(getattr(params, n)) for n in spec.safety_bounds)


def barrier_parameters(scn: Scenario, controller: str) -> dict | None:
    """A barrier law's parameters in the scenario (its values over the defaults), for
    the barrier rows of the metrics; None for a controller without safety bounds."""
    spec = registry.of_key(controller)
    if spec is None or not spec.safety_bounds:
        return None
    d = asdict(spec.default_parameters())  # the FMU's defaults, under the scenario's values
    d.update(scn.controller_parameters.get(controller, {}))
    return d


def paper_parameters(scn: Scenario) -> dict | None:
    """The paper's law's parameters in the scenario (the barrier rows of the plots)."""
    return barrier_parameters(scn, registry.paper().key)


#: the servo drive's outputs, recorded in the torque interface (its voltages and limit)
DRIVE_CHANNELS = (
    "plant.drive_u_q",
    "plant.drive_u_d",
    "plant.drive_i_q_ref",
    "plant.drive_limited",
)


def record_channels(controller: str, interface: Interface) -> list:
    """Outputs recorded besides the connected ones: what metrics and plots need in the
    scenario's ``interface`` (no default: the torque interface's metrics read the drive's
    channels, which only the caller's scenario says to record)."""
    record = [
        "plant.x_true",
        "plant.v_true",
        "plant.tau_m",
        "plant.omega_m",
        "controller.tau_ref",
        "controller.i_q_ref",
        "controller.e_1",
        "controller.e_2",
        "controller.e_3",
        "controller.e_4",
        "trajectory.a_ref",
    ]
    if interface.drive:
        record += ["controller.u_q", "controller.u_d", *DRIVE_CHANNELS]
    spec = registry.of_key(controller)
    if spec is not None:
        record += list(spec.record_channels())
    return record


def run_one(
    scn: Scenario,
    controller: str,
    fmu_dir: Path,
    out_dir: Path | None = None,
    *,
    progress: bool = True,
    formats=("npz",),
    supervision=None,
) -> tuple[Recording, dict]:
    """Run one controller through the scenario; save the recording if ``out_dir``.

    A scenario with a user's FMU ([components]) steps in a supervised child process
    (``cosim.engine.isolation``); ``supervision`` sets the wall-clock limit and isolation."""
    system = scn.system(fmu_dir, controller)
    label = LABELS.get(controller, controller)  # a user's controller: its FMU's name
    stem = None
    if out_dir is not None:
        stem = Path(out_dir) / f"{scn.name}_{controller}"
        Recording.check_writable(stem)
    record = record_channels(controller, scn.interface)
    if scn.components:  # a user's FMUs: what they have, and all they output (cosim.experiment.byo)
        record = existing_outputs(system, record) + own_outputs(system, scn.components)
    cb = Progress(label, scn.duration) if progress else None
    try:
        master = Master(system, record=record, record_every=scn.record_every)
    except SystemError_ as exc:  # connections checked by name, causality, type, unit
        raise SystemError_(f"scenario {scn.path or scn.name}: {exc}; no step was taken") from None

    with master:
        rec = run_master(
            master,
            scn.duration,
            foreign=bool(scn.components),
            supervision=supervision,
            progress=cb,
            progress_every=max(1, int(1.0 / scn.step_size)),
            output=stem,
            formats=formats,
        )
    if scn.components:
        figures = paper_metrics(rec, rho=rho_of(scn, controller), windows=scn.windows)
    else:
        figures = M.compute(
            rec,
            rho=rho_of(scn, controller),
            windows=scn.windows,
            drs_blf=barrier_parameters(scn, controller),
        )
    spec = registry.of_key(controller)
    events = f"controller.{spec.events}" if spec is not None and spec.events else None
    if events is not None and events in rec.names:
        figures["constraint_events_reported"] = int(rec[events][-1])
    figures["real_time_factor"] = scn.duration / rec.meta["wall_time_s"]
    return rec, figures


def run_scenario(
    scn: Scenario,
    fmu_dir: Path,
    out_dir: Path | None = None,
    *,
    controllers=None,
    progress: bool = True,
    formats=("npz",),
    supervision=None,
) -> dict:
    """Run the scenario for each controller -> {controller: (recording, metrics, failures)}.

    With ``out_dir`` the run replaces the whole set of its outputs or none of it
    (``cosim.results.staging``): the controllers' recordings are staged and renamed into
    place when every controller has finished, then the metrics are written; a controller
    that aborts leaves an earlier complete set as it was, the finished controllers' new
    recordings beside it (``<stem>.aborted.npz``)."""
    out = {}
    stage = Staging() if out_dir is not None else None
    with stage or nullcontext():
        try:
            for c in controllers or scn.controllers:
                rec, figs = run_one(
                    scn,
                    c,
                    fmu_dir,
                    out_dir,
                    progress=progress,
                    formats=formats,
                    supervision=supervision,
                )
                criteria = scn.criteria_for(c)
                if "unavailable" in figs:  # signals a user's FMU does not give (byo)
                    criteria, figs["criteria_not_applied"] = applicable_criteria(figs, criteria)
                out[c] = (rec, figs, evaluate_criteria(figs, criteria))
        except BaseException as exc:
            if stage is not None:
                _set_aside(stage, getattr(exc, "result", None))
            raise
    if stage is not None:
        stage.commit()
    if out_dir is not None:
        summary = {c: {"metrics": f, "failed_criteria": fail} for c, (_, f, fail) in out.items()}
        write_text(
            Path(out_dir) / f"{scn.name}_metrics.json", json.dumps(summary, indent=2, default=float)
        )
    return out


def _set_aside(stage: Staging, failed) -> None:
    """A controller stopped the set: the staged recordings of those that finished go beside
    the earlier set, said on stderr (the stopped one's are said by the command)."""
    for rec in stage.set_aside():
        if rec is failed or not rec.saved:
            continue
        kept = f"; the earlier recording is kept: {rec.kept_whole}" if rec.kept_whole else ""
        print(
            "emla-cosim: a later controller's run did not finish: this run's whole recording "
            f"was saved as {', '.join(str(p) for p in rec.saved)}{kept}",
            file=sys.stderr,
        )


def table(results: dict, scn: Scenario | None = None) -> str:
    """The windowed table of ``run_scenario``'s results (the windows of ``scn`` below it)."""
    return format_table(
        {LABELS.get(c, c): figs for c, (_, figs, _) in results.items()},
        windows=scn.windows if scn is not None else None,
    )
