"""Scenarios as TOML files: what to run, with which parameters, and the pass/fail criteria.

Format (docs/scenarios.md; example: scenarios/paper.toml):

    name = "paper"
    duration = 330.0                 # s, a whole number of steps
    step_size = 0.001
    controllers = ["drs-blf", "pid"]
    record_every = 1
    algorithm = "jacobi"             # or "gauss-seidel" (zero delay), docs/cosim.md "Timing"

    [trajectory]
    waypoints = "paper"              # "paper" or "t:x[:v[:a]]; ..."

    [load]                           # injected by the master into plant.F_L
    kind = "table"                   # "none" | "step" | "ramp" | "table"
    points = [[0, 0], [165, 0], [166, 25000], [330, 25000]]   # table: [t, F] pairs
    # step:  time = 165.0, value = 25000.0
    # ramp:  start = 165.0, end = 166.0, value = 25000.0

    [plant]                          # EmlaPlant FMU parameters (any of them)
    x0 = 0.045
    seed = 0

    [drs-blf]                        # DrsBlfController FMU parameters
    file = "../params/drs_blf.json"  # optional JSON of parameter values, relative to this file
    rho_1 = 0.010

    [pid]                            # PidController FMU parameters
    Kp_x = 20000.0

    [criteria]                       # upper bounds on metrics (cosim.results.metrics)
    max_abs_e1 = 0.010
    [criteria.pid]                   # per-controller bounds, override the common ones
    constraint_events = 5
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10
    import tomli as tomllib

from cosim.base.fsio import InputTooLarge, read_input
from cosim.base.values import MAX_SCENARIO_BYTES, MAX_STEPS, ValueRefused
from cosim.experiment.gains import Gains, GainsFileError, read_gain_file
from cosim.experiment.loads import Load, make_load
from cosim.experiment.plant_table import check_plant, model_parameters
from cosim.experiment.toml_values import (
    ScenarioError,
    _expect,
    _integer,
    _number,
    _string,
    _table,
    _typed_parameters,
    check_name,
    velocity_source,
    whole_steps,
)
from cosim.results.metrics import (
    CRITERIA,  # the metrics a criterion may bound
    Windows,
)
from cosim.system.components import (
    ComponentSpec,
    ComponentSpecError,
    apply_components,
    parse_components,
)
from cosim.system.description import (
    ALGORITHMS,
    CONTROLLER_FMUS,
    DEFAULT_ALGORITHM,
    SystemDescription,
    closed_loop,
)
from emla_controller_fmu import format_waypoints, paper_waypoints, parse_waypoints
from emla_spec import registry
from emla_spec.registry import DEFAULT_INTERFACE, Interface

PACKAGE_SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
_TOP_KEYS = {
    "name",
    "description",
    "duration",
    "step_size",
    "controllers",
    "record_every",
    "algorithm",
    "interface",
    "trajectory",
    "load",
    "plant",
    "criteria",
    "components",
    "metrics",
    "extra_delay",
}  # and a table per controller key, read from the registry at each load


@dataclass
class Scenario:
    name: str
    path: Path | None
    duration: float
    step_size: float = 1e-3
    controllers: list[str] = field(default_factory=lambda: list(CONTROLLER_FMUS))
    record_every: int = 1
    waypoints: str = "paper"
    load: Load | None = None  # F_L(t) of the [load] table (None: no load)
    plant: dict[str, Any] = field(default_factory=dict)
    #: controller key -> its values over its parameter dataclass's defaults (the gain files'
    #: values, read and checked by ``cosim.experiment.gains.read_gain_file``, then the table's)
    controller_parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    criteria: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    algorithm: str = DEFAULT_ALGORITHM
    interface: Interface = DEFAULT_INTERFACE  # emla_spec.registry.INTERFACES
    components: dict[str, ComponentSpec] = field(default_factory=dict)  # role -> its FMU
    windows: Windows | None = None  # the [metrics] table's windows (None: the whole run)
    #: controller key -> the gain files applied to it, in order (the scenario's, then
    #: ``--gains``): what the results page names as the source of the gains
    gain_sources: dict[str, list[Gains]] = field(default_factory=dict)

    def apply_gains(self, gains: Gains) -> None:
        """A gains file's values over its controller's (``--gains``, the API's ``gains``):
        they win over the scenario's, and the file is named among its gains' sources."""
        self.controller_parameters.setdefault(gains.controller, {}).update(gains.values)
        self.gain_sources.setdefault(gains.controller, []).append(gains)

    def parameters_of(self, controller: str, extra: dict[str, Any] | None = None) -> Any:
        """The parameter object of one of our controllers in this scenario: its defaults,
        the interface's switches (as the closed loop sets them on the FMU), the scenario's
        values, then *extra*; the dataclass checks the whole set.  The one place that
        merges a scenario's values with a controller's defaults.  A value the dataclass
        does not know is an FMU-only parameter (the FMU's variable table checks it)."""
        spec = registry.controller(controller)
        names = set(spec.parameters_class().__dataclass_fields__)
        values = dict(self.interface.controller)
        values.update(self.controller_parameters.get(controller, {}))
        values.update(extra or {})
        values = {k: v for k, v in values.items() if k in names}
        return spec.default_parameters(**values)

    @property
    def extra_delay(self) -> float:
        """The command's extra transport delay [s] (the plant's ``extra_delay``; 0: none)."""
        return float(self.plant.get("extra_delay", 0.0))

    def set_extra_delay(self, seconds: float, what: str = "--extra-delay") -> None:
        """Set the extra delay (``--extra-delay``): a whole number of steps >= 0, and only
        on our plant (a user's plant FMU has no such parameter)."""
        value = whole_steps(str(self.path or self.name), what, seconds, self.step_size)
        if "plant" in self.components and value:
            raise ScenarioError(
                f"{what} {seconds!r}: the scenario's plant is a user's FMU "
                "([components.plant]); the extra delay is a parameter of our EmlaPlant"
            )
        self.plant["extra_delay"] = value

    def plant_parameters(self, **switches: Any) -> Any:
        """The scenario's plant as ``EmlaParameters``: its defaults, ``switches`` (an
        interface's, as the closed loop sets them), then the [plant] values but the start
        position ``x0`` (not a model parameter).  What the tuner's search boxes and gain-margin
        check linearise (``cosim.design.boxes``) and the direct loop runs: a [plant] with
        another actuator's values is tuned for that actuator, not for the default one."""
        return model_parameters({**switches, **self.plant})

    def waypoint_text(self) -> str:
        return format_waypoints(paper_waypoints()) if self.waypoints == "paper" else self.waypoints

    def system(self, fmu_dir: Path, controller: str) -> SystemDescription:
        """The closed loop of ``controller``, with the scenario's own components
        (``[components.<role>]``, ``cosim.experiment.byo``) in place of ours."""
        if "controller" in self.components:
            controller = next(iter(CONTROLLER_FMUS))  # replaced below
        system = closed_loop(
            fmu_dir,
            controller,
            plant_parameters=self.plant,
            controller_parameters=self.controller_parameters.get(controller, {}),
            trajectory_parameters={"waypoints": self.waypoint_text()},
            load=self.load,
            step_size=self.step_size,
            algorithm=self.algorithm,
            interface=self.interface,
        )
        if self.components:
            system = apply_components(system, self.components)
        return system

    def criteria_for(self, controller: str) -> dict:
        common = {k: v for k, v in self.criteria.items() if not isinstance(v, dict)}
        common.update(self.criteria.get(controller, {}))
        return common


def load_scenario(
    path, *, interface: Interface | str | None = None, any_interface: bool = False
) -> Scenario:
    """Read and check a scenario file.  Every error is a ``ScenarioError`` naming the file,
    the key, the value and what was expected (docs/scenarios.md, "What is refused").
    A gains file tuned for another interface than the run's is refused unless
    ``any_interface`` (``--any-interface``; ``cosim.experiment.gains.read_gain_file``).

    ``interface`` ("voltage" | "torque"; ``--interface``) overrides the file's
    ``interface`` key; a controller's ``[<controller>.<interface>]`` table (its gains for
    that interface) applies over its ``[<controller>]`` table when that interface runs."""
    path = Path(path)
    if not path.exists() and not path.is_absolute():  # a packaged scenario, by file or name
        name = path.name if path.suffix else f"{path.name}.toml"
        if (PACKAGE_SCENARIOS / name).exists():
            path = PACKAGE_SCENARIOS / name
    try:  # read up to its limit, the nesting checked before parsing (docs/scenarios.md)
        raw = tomllib.loads(read_input(path, MAX_SCENARIO_BYTES, "toml"))
    except (InputTooLarge, ValueRefused, RecursionError) as exc:
        raise ScenarioError(f"scenario file {path}: {exc}") from None
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {path} does not exist") from None
    except IsADirectoryError:
        raise ScenarioError(f"scenario file {path} is a folder") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"scenario file {path} is not UTF-8 text: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"scenario file {path} cannot be read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file {path} is not valid TOML: {exc}") from None
    where = str(path)
    unknown = set(raw) - _TOP_KEYS - set(CONTROLLER_FMUS)
    if unknown:
        raise ScenarioError(f"{where}: unknown keys {sorted(unknown)}")
    if "duration" not in raw:
        raise ScenarioError(f"{where}: 'duration' is required")
    duration = _number(where, "duration", raw["duration"], positive=True)
    step = _number(where, "step_size", raw.get("step_size", 1e-3), positive=True)
    if not duration / step <= MAX_STEPS:  # also an overflow to inf
        raise ScenarioError(
            f"{where}: duration = {duration!r} is {duration / step:.3g} steps of step_size = "
            f"{step!r}: not a number of steps the master can take (at most 2**53)"
        )
    if abs(round(duration / step) * step - duration) > 1e-9 * duration:
        raise ScenarioError(
            f"{where}: duration = {duration!r} is not a whole number of step_size = {step!r} steps"
        )
    record_every = _integer(where, "record_every", raw.get("record_every", 1), minimum=1)
    name = check_name(where, raw.get("name", path.stem))
    description = _string(where, "description", raw.get("description", ""))
    algorithm = raw.get("algorithm", DEFAULT_ALGORITHM)
    if algorithm not in ALGORITHMS:
        raise _expect(
            where, "algorithm", algorithm, "one of " + ", ".join(repr(a) for a in ALGORITHMS)
        )
    key = raw.get("interface", registry.DEFAULT_INTERFACE.key)
    try:
        itf = registry.interface(key)
    except KeyError:
        raise _expect(
            where,
            "interface",
            key,
            "one of " + ", ".join(repr(i) for i in registry.INTERFACES),
        ) from None
    if interface is not None:
        try:
            itf = registry.interface(interface)
        except KeyError:
            raise ScenarioError(
                f"--interface {interface!r}: expected one of {', '.join(registry.INTERFACES)}"
            ) from None
    interface = itf
    try:
        components = parse_components(where, raw.get("components"), path.parent)
    except ComponentSpecError as exc:
        raise ScenarioError(str(exc)) from None
    _check_components(where, raw, components)
    controllers = raw.get("controllers", list(CONTROLLER_FMUS))
    if "controller" in components:
        controllers = raw.get("controllers", [components["controller"].key])
        if controllers != [components["controller"].key]:
            raise _expect(
                where,
                "controllers",
                controllers,
                f"[{components['controller'].key!r}] (or no controllers key): "
                "[components.controller] replaces the controller",
            )
    if not isinstance(controllers, list) or not controllers:
        raise _expect(
            where,
            "controllers",
            controllers,
            "a non-empty list of controller "
            "names (" + ", ".join(repr(c) for c in CONTROLLER_FMUS) + ")",
        )
    for c in controllers:
        if "controller" in components:
            break
        if not isinstance(c, str) or c not in CONTROLLER_FMUS:
            raise ScenarioError(
                f"{where}: controllers: unknown controller {c!r} ({', '.join(CONTROLLER_FMUS)})"
            )
    if len(set(controllers)) != len(controllers):
        raise _expect(where, "controllers", controllers, "each controller at most once")
    traj = _table(where, "trajectory", raw.get("trajectory"))
    waypoints = traj.pop("waypoints", "paper")
    if traj:
        raise ScenarioError(f"{where}: unknown [trajectory] keys {sorted(traj)}")
    waypoints = _string(where, "[trajectory] waypoints", waypoints)
    if waypoints != "paper":
        try:
            parse_waypoints(waypoints)
        except ValueError as exc:
            raise ScenarioError(f"{where}: [trajectory] waypoints: {exc}") from None
    from plant_model import EmlaParameters

    plant = _table(where, "plant", raw.get("plant"))
    if "v_source" in plant:
        plant["v_source"] = velocity_source(where, "[plant] v_source", plant["v_source"])
    for key in ("extra_delay", "x_latency"):
        if key in plant:
            whole_steps(where, f"[plant] {key}", plant[key], step)
    if "extra_delay" in raw:
        if "extra_delay" in plant:
            raise ScenarioError(f"{where}: extra_delay is given twice (top level and [plant])")
        plant["extra_delay"] = whole_steps(where, "extra_delay", raw["extra_delay"], step)
    plant = _typed_parameters(where, "plant", plant, EmlaParameters)
    if "plant" not in components:  # a user's plant has its own rules and limits
        check_plant(where, waypoints, plant)
    cparams = {}
    sources: dict[str, list[Gains]] = {}
    for c in CONTROLLER_FMUS:
        dc = registry.parameters_class(c)
        table = _table(where, c, raw.get(c))
        for other in registry.INTERFACES.values():  # [<controller>.<interface>]: that one's
            sub = _table(where, f"{c}.{other}", table.pop(other.key, None))
            if other == interface:
                if "file" in sub and "file" in table:
                    table.pop("file")
                table.update(sub)
        values: dict[str, Any] = {}
        file = table.pop("file", None)
        if file is not None:
            fpath = (path.parent / _string(where, f"[{c}] file", file)).resolve()
            try:  # the one reader of gain files, with its size limit and controller check
                got = read_gain_file(
                    fpath,
                    [c],
                    what=f"{where}: [{c}] file",
                    interface=interface,
                    any_interface=any_interface,
                )
                values.update(got.values)
                sources.setdefault(c, []).append(got)
            except GainsFileError as exc:
                raise ScenarioError(str(exc)) from None
        values.update(table)
        cparams[c] = _typed_parameters(where, c, values, dc)
    criteria = _table(where, "criteria", raw.get("criteria"))
    for k, v in criteria.items():
        if isinstance(v, dict):
            if k not in CONTROLLER_FMUS and k not in controllers:
                raise ScenarioError(f"{where}: [criteria.{k}] is not a controller")
            for kk, vv in v.items():
                _check_criterion(where, kk, vv)
        else:
            _check_criterion(where, k, v)
    windows = _windows(where, _table(where, "metrics", raw.get("metrics")))
    return Scenario(
        name=name,
        path=path,
        duration=duration,
        step_size=step,
        windows=windows,
        controllers=list(controllers),
        record_every=record_every,
        waypoints=waypoints,
        load=make_load(_table(where, "load", raw.get("load")), f"{where} [load]"),
        plant=plant,
        controller_parameters=cparams,
        criteria=criteria,
        description=description,
        algorithm=algorithm,
        interface=interface,
        components=components,
        gain_sources=sources,
    )


def _check_components(where: str, raw: dict, components: dict) -> None:
    """A replaced component takes its values from [components.<role>] only."""
    if "load" in components and (raw.get("load") or {}).get("kind", "none") != "none":
        raise ScenarioError(
            f"{where}: [load] and [components.load] both give the load: "
            "keep one (the load FMU replaces the master's load schedule)"
        )
    if "plant" in components and raw.get("extra_delay"):
        raise ScenarioError(
            f"{where}: extra_delay = {raw['extra_delay']!r} is a parameter of our EmlaPlant, "
            "but [components.plant] replaces the plant"
        )
    if "plant" in components and raw.get("plant"):
        raise ScenarioError(
            f"{where}: [plant] sets EmlaPlant parameters, but "
            "[components.plant] replaces the plant: give its values in "
            "[components.plant] parameters"
        )
    if "trajectory" in components and raw.get("trajectory"):
        raise ScenarioError(
            f"{where}: [trajectory] sets the QuinticTrajectory's waypoints, "
            "but [components.trajectory] replaces it: give its values in "
            "[components.trajectory] parameters"
        )
    if "controller" in components:
        given = [c for c in CONTROLLER_FMUS if raw.get(c)]
        if given:
            raise ScenarioError(
                f"{where}: [{given[0]}] sets parameters of our controller, "
                "but [components.controller] replaces it: give its values "
                "in [components.controller] parameters"
            )


def _windows(where: str, table: dict):
    """The [metrics] table: the windows of the table's rows (cosim.results.metrics.Windows)."""

    if not table:
        return None
    try:
        w = Windows.from_table(table)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where}: [metrics] {exc}") from None
    return w


def _check_criterion(where: str, key: str, value) -> None:
    if key not in CRITERIA:
        raise ScenarioError(f"{where}: unknown criterion {key!r} (one of {', '.join(CRITERIA)})")
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ScenarioError(f"{where}: criterion {key}={value!r} must be a number")


def evaluate_criteria(metrics: dict, criteria: dict) -> list[str]:
    """Failed criteria as messages (empty: pass).  Every criterion is an upper bound."""
    failed = []
    for key, bound in criteria.items():
        val = metrics.get(key)
        if val is None or not (val <= bound):
            failed.append(
                f"{key} = {val:.6g} exceeds the bound {bound:.6g}"
                if isinstance(val, (int, float))
                else f"{key} missing"
            )
    return failed
