"""The functions and the result type of ``emla_cosim`` (docs/api.md).

Each function checks what it is given before any FMU is built or run, and raises a
``ValueError`` (or the project's own subclass of it, or of ``RuntimeError`` for a run that
could not finish) naming the argument and its value.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cosim.base.fsio import check_output_dir
from cosim.experiment.gains import GainsFileError, check_values, read_gain_file
from cosim.experiment.runner import ensure_fmus, run_scenario
from cosim.experiment.scenario import Scenario
from cosim.experiment.scenario import load_scenario as _load_scenario
from cosim.results.recording import Recording
from cosim.ssp.export import export_ssp as _export_ssp
from cosim.system.description import ALGORITHMS
from emla_spec import registry
from emla_spec.registry import Interface

if TYPE_CHECKING:  # pandas is optional: only Result.to_dataframe needs it
    import numpy as np
    import pandas

#: where the FMUs are built and found (as ``emla-cosim --fmu-dir``'s default)
DEFAULT_FMU_DIR = Path("build") / "fmus"

#: a gains file (a tuning's JSON or an SSP .ssv), or {parameter: value}
GainsLike = str | Path | Mapping[str, Any]


@dataclass(frozen=True)
class Result:
    """One controller's run of a scenario.

    controller  the controller's key (``"drs-blf"``, ``"pid"``, ``"drs-blf-i"``)
    label       its name in tables and plots
    scenario    the scenario as it ran (gains and overrides applied)
    metrics     the figures of docs/metrics.md: ``position_error_unloaded``,
                ``position_error_loaded``, ``max_abs_e1``, ``constraint_events``,
                ``real_time_factor``, ...
    recording   the recorded channels by name (``recording["plant.x"]``; ``"time"``)
    failed      the scenario's criteria this run failed (empty: it passed them all)
    """

    controller: str
    label: str
    scenario: Scenario
    metrics: dict[str, Any]
    recording: Recording
    failed: tuple[str, ...] = field(default_factory=tuple)

    @property
    def passed(self) -> bool:
        """True when the run met every criterion of its scenario."""
        return not self.failed

    @property
    def channels(self) -> tuple[str, ...]:
        """The recorded channel names (``time`` first)."""
        return tuple(self.recording.names)

    def channel(self, name: str) -> np.ndarray:
        """One recorded channel (KeyError naming the recorded ones otherwise)."""
        return self.recording[name]

    def to_dataframe(self) -> pandas.DataFrame:
        """The recording as a pandas DataFrame indexed by time (pandas is not a
        dependency of emla-cosim: ImportError saying so where it is not installed)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError(
                "Result.to_dataframe needs pandas, which emla-cosim does not install: "
                "pip install pandas"
            ) from None
        names = [n for n in self.recording.names if n != "time"]
        frame = pd.DataFrame({n: self.recording[n] for n in names})
        frame.index = pd.Index(self.recording["time"], name="time")
        return frame


def load_scenario(
    scenario: str | Path | Scenario = "paper", *, interface: str | Interface | None = None
) -> Scenario:
    """A scenario: a TOML file, or the name of a packaged one (``"paper"``, ``"short"``,
    ``"safety"``, ...: cosim/scenarios/), checked (docs/scenarios.md).  A Scenario object is
    returned as a copy; ``interface`` (``"voltage"`` or ``"torque"``) overrides the file's."""
    if isinstance(scenario, Scenario):
        if interface is not None and _interface(interface) != scenario.interface:
            raise ValueError(
                f"interface={interface!r} for a loaded scenario of the {scenario.interface} "
                "interface: give the interface when the scenario is loaded (its "
                "[<controller>.<interface>] tables are applied then)"
            )
        return copy.deepcopy(scenario)
    if not isinstance(scenario, (str, Path)):
        raise TypeError(f"scenario={scenario!r}: expected a path, a scenario name or a Scenario")
    if interface is not None:
        interface = _interface(interface)
    return _load_scenario(scenario, interface=interface)


def _interface(value: str | Interface) -> Interface:
    try:
        return registry.interface(value)
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None


def _controller(key: str | None) -> str:
    key = key if key is not None else registry.paper().key
    try:
        return registry.controller(key).key
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None


def _apply_gains(
    scn: Scenario,
    controllers: list[str],
    gains: GainsLike | Iterable[GainsLike],
    any_interface: bool,
) -> None:
    """Gains files or {name: value} mappings over the scenario's values, in order: a file
    to the controller it is for (read and checked by the one reader of gain files, which
    refuses another interface's gains unless ``any_interface``), a mapping to every
    controller of ``controllers`` (checked against each)."""
    items = [gains] if isinstance(gains, (str, Path, Mapping)) else list(gains)
    for g in items:
        if isinstance(g, Mapping):
            for key in controllers:
                try:
                    values = check_values("mapping", key, dict(g), what="gains")
                except GainsFileError as exc:
                    raise ValueError(str(exc)) from None
                scn.controller_parameters.setdefault(key, {}).update(values)
        else:
            scn.apply_gains(
                read_gain_file(
                    g,
                    controllers,
                    what="gains=",
                    interface=scn.interface,
                    any_interface=any_interface,
                )
            )


def _prepared(
    scenario: str | Path | Scenario,
    interface: str | Interface | None,
    algorithm: str | None,
) -> Scenario:
    scn = load_scenario(scenario, interface=interface)
    if algorithm is not None:
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm={algorithm!r}: expected one of {', '.join(ALGORITHMS)}")
        scn.algorithm = algorithm
    return scn


def build_fmus(fmu_dir: str | Path = DEFAULT_FMU_DIR, *, force: bool = False) -> Path:
    """Build the FMUs into *fmu_dir* where one is missing or older than its sources (as
    ``emla-cosim build``); the folder."""
    return ensure_fmus(Path(fmu_dir), force=force, quiet=True)


def run(
    scenario: str | Path | Scenario = "paper",
    *,
    controller: str | None = None,
    interface: str | Interface | None = None,
    gains: GainsLike | Iterable[GainsLike] = (),
    any_interface: bool = False,
    algorithm: str | None = None,
    fmu_dir: str | Path = DEFAULT_FMU_DIR,
    out_dir: str | Path | None = None,
    progress: bool = False,
) -> Result:
    """Run one controller through a scenario, through the FMUs (as ``emla-cosim run``).

    ``controller``: a registry key (None: the paper's DRS-BLF); ``interface``: ``"voltage"``
    or ``"torque"`` (None: the scenario's); ``gains``: gains files or {parameter: value}
    mappings applied over the scenario's values, in order (a file tuned for another
    interface than the run's is refused unless ``any_interface``); ``algorithm``: ``"jacobi"`` or
    ``"gauss-seidel"`` (None: the scenario's); ``out_dir``: where the recording and the
    metrics are saved (None: nothing is written but the FMUs)."""
    return run_all(
        scenario,
        controllers=[_controller(controller)],
        interface=interface,
        gains=gains,
        any_interface=any_interface,
        algorithm=algorithm,
        fmu_dir=fmu_dir,
        out_dir=out_dir,
        progress=progress,
    )[_controller(controller)]


def run_all(
    scenario: str | Path | Scenario = "paper",
    *,
    controllers: Iterable[str] | None = None,
    interface: str | Interface | None = None,
    gains: GainsLike | Iterable[GainsLike] = (),
    any_interface: bool = False,
    algorithm: str | None = None,
    fmu_dir: str | Path = DEFAULT_FMU_DIR,
    out_dir: str | Path | None = None,
    progress: bool = False,
) -> dict[str, Result]:
    """Run several controllers (None: the scenario's ``controllers``) through a scenario:
    {controller: Result}.  ``gains`` files are applied to the controller each is for (a
    mapping: to every controller run, and it must fit each)."""
    scn = _prepared(scenario, interface, algorithm)
    keys = [_controller(c) for c in (controllers if controllers is not None else scn.controllers)]
    if not keys:
        raise ValueError("controllers=[]: no controller to run")
    for key in keys:
        registry.controller(key).check_interface(scn.interface)
    _apply_gains(scn, keys, gains, any_interface)
    out = None
    if out_dir is not None:
        out = check_output_dir(Path(out_dir), "out_dir")
    fmus = build_fmus(fmu_dir)
    raw = run_scenario(scn, fmus, out, controllers=keys, progress=progress)
    return {
        c: Result(c, registry.LABELS.get(c, c), scn, figs, rec, tuple(failed))
        for c, (rec, figs, failed) in raw.items()
    }


def export_ssp(
    scenario: str | Path | Scenario,
    path: str | Path,
    *,
    controller: str | None = None,
    interface: str | Interface | None = None,
    gains: GainsLike | Iterable[GainsLike] = (),
    any_interface: bool = False,
    fmu_dir: str | Path = DEFAULT_FMU_DIR,
) -> Path:
    """Write the scenario's closed loop of *controller* as an SSP 1.0 archive at *path*
    (as ``emla-cosim export-ssp``: docs/ssp.md); the archive's path."""
    scn = _prepared(scenario, interface, None)
    key = _controller(controller)
    _apply_gains(scn, [key], gains, any_interface)
    return _export_ssp(scn, key, build_fmus(fmu_dir), Path(path))
