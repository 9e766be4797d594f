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

    [criteria]                       # upper bounds on metrics (cosim.metrics), all controllers
    max_abs_e1 = 0.010
    [criteria.pid]                   # per-controller bounds, override the common ones
    constraint_events = 5
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from emla_controller_fmu import format_waypoints, paper_waypoints, parse_waypoints
from emla_spec import registry
from plant_model.load import LoadProfile

from .components import ComponentSpecError, apply_components, parse_components
from .errors import CosimError
from .metrics import (
    CRITERIA,  # the metrics a criterion may bound
    Windows,
)
from .schedules import piecewise_linear_on_grid
from .system import (
    ALGORITHMS,
    CONTROLLER_FMUS,
    DEFAULT_ALGORITHM,
    SystemDescription,
    closed_loop,
)

PACKAGE_SCENARIOS = Path(__file__).resolve().parent / "scenarios"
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
    *CONTROLLER_FMUS,
}


class ScenarioError(CosimError):
    """A scenario file is missing, malformed or inconsistent."""


class StepLoad:
    def __init__(self, time: float, value: float, before: float = 0.0):
        self.time, self.value, self.before = float(time), float(value), float(before)

    def __call__(self, t: float) -> float:
        return self.value if t >= self.time else self.before

    def on_grid(self, n_steps: int, h: float):
        """The step on t_k = k h (cosim.schedules): the same floats as calls."""
        import numpy as np

        times = np.arange(n_steps, dtype=np.float64) * h
        return np.where(times >= self.time, self.value, self.before)

    def points(self):
        # a table with a 1 us edge reproduces the step for any master that interpolates
        return [(0.0, self.before), (self.time - 1e-6, self.before), (self.time, self.value)]

    def text(self) -> str:
        return f"step to {self.value} N at t={self.time} s"


class TableLoad(LoadProfile):
    def on_grid(self, n_steps: int, h: float):
        """The table on t_k = k h (cosim.schedules): the same floats as calls."""

        return piecewise_linear_on_grid(self.points, n_steps, h)

    def text(self) -> str:
        return "table " + super().text()


_LOAD_KEYS = {
    "none": set(),
    "step": {"time", "value", "before"},
    "ramp": {"start", "end", "value"},
    "table": {"points"},
}


def make_load(spec: dict | None, where: str):
    """The master's load schedule F_L(t) from a scenario's [load] table (None: no load)."""
    spec = dict(spec or {})
    kind = spec.pop("kind", "none")
    if not isinstance(kind, str) or kind not in _LOAD_KEYS:
        raise ScenarioError(f"{where}: kind = {kind!r}: expected one of none, step, ramp, table")
    extra = set(spec) - _LOAD_KEYS[kind]
    if extra:
        raise ScenarioError(f"{where}: unknown keys for a {kind} load: {sorted(extra)}")
    missing = sorted(k for k in _LOAD_KEYS[kind] - {"before"} if k not in spec)
    if missing:
        raise ScenarioError(f"{where}: a {kind} load needs {missing[0]!r}")
    if kind == "none":
        return None
    if kind == "step":
        return StepLoad(
            _number(where, "time", spec["time"]),
            _number(where, "value", spec["value"]),
            _number(where, "before", spec.get("before", 0.0)),
        )
    if kind == "ramp":
        s, e = _number(where, "start", spec["start"]), _number(where, "end", spec["end"])
        val = _number(where, "value", spec["value"])
        if not e > s:
            raise ScenarioError(f"{where}: ramp end = {e!r} must be after start = {s!r}")
        return TableLoad([(s, 0.0), (e, val)])
    points = spec["points"]
    if not isinstance(points, list) or not points:
        raise _expect(where, "points", points, "a non-empty list of [t, F] pairs")
    pairs = []
    for i, pt in enumerate(points):
        if not isinstance(pt, list) or len(pt) != 2:
            raise _expect(where, f"points[{i}]", pt, "a [t, F] pair of numbers")
        pairs.append(
            (_number(where, f"points[{i}] t", pt[0]), _number(where, f"points[{i}] F", pt[1]))
        )
    try:
        return TableLoad(pairs)
    except ValueError as exc:
        raise ScenarioError(f"{where}: points: {exc}") from None


@dataclass
class Scenario:
    name: str
    path: Path | None
    duration: float
    step_size: float = 1e-3
    controllers: list = field(default_factory=lambda: list(CONTROLLER_FMUS))
    record_every: int = 1
    waypoints: str = "paper"
    load: object = None
    plant: dict = field(default_factory=dict)
    controller_parameters: dict = field(default_factory=dict)
    criteria: dict = field(default_factory=dict)
    description: str = ""
    algorithm: str = DEFAULT_ALGORITHM
    interface: str = registry.DEFAULT_INTERFACE  # "voltage" | "torque" (emla_spec.registry)
    components: dict = field(default_factory=dict)  # role -> cosim.components.ComponentSpec
    windows: object = None  # cosim.metrics.Windows of the [metrics] table (None: whole run)

    def waypoint_text(self) -> str:
        return format_waypoints(paper_waypoints()) if self.waypoints == "paper" else self.waypoints

    def system(self, fmu_dir: Path, controller: str) -> SystemDescription:
        """The closed loop of ``controller``, with the scenario's own components
        (``[components.<role>]``, ``cosim.byo``) in place of ours."""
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


_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def _kind(value) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a float",
        str: "a string",
        list: "a list",
        dict: "a table",
    }.get(type(value), type(value).__name__)


def _expect(where: str, key: str, value, what: str):
    return ScenarioError(f"{where}: {key} = {value!r} ({_kind(value)}): expected {what}")


def _number(where: str, key: str, value, *, positive: bool = False) -> float:
    """A TOML float or integer (not a boolean, not a string), finite."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _expect(where, key, value, "a number" + (" > 0" if positive else ""))
    value = float(value)
    if not math.isfinite(value) or (positive and not value > 0):
        raise _expect(where, key, value, "a finite number" + (" > 0" if positive else ""))
    return value


def _integer(where: str, key: str, value, *, minimum=None) -> int:
    """A TOML integer (1.0, 2.5 and true are refused, not converted)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise _expect(
            where, key, value, "an integer" + (f" >= {minimum}" if minimum is not None else "")
        )
    if minimum is not None and value < minimum:
        raise _expect(where, key, value, f"an integer >= {minimum}")
    return value


def _string(where: str, key: str, value) -> str:
    if not isinstance(value, str):
        raise _expect(where, key, value, "a string")
    return value


def _table(where: str, key: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _expect(where, key, value, f"a table ([{key}])")
    return dict(value)


def check_name(where: str, name) -> str:
    """A scenario name is the stem of every result file: it must stay inside --out."""
    name = _string(where, "name", name)
    if not _NAME_OK.match(name) or ".." in name:
        raise ScenarioError(
            f"{where}: name = {name!r}: expected letters, digits, '.', '_' or '-', starting "
            "with a letter or digit (no path separators, no '..', not absolute): the name "
            "is the stem of the result files in --out"
        )
    return name


def _typed_parameters(where: str, section: str, values: dict, dataclass_type) -> dict:
    """Check parameter values against the types of ``dataclass_type``'s fields (the FMU's
    Real/Integer/Boolean parameters); names the dataclass does not know are left to the
    FMU's variable table (checked when the system is set up)."""
    from dataclasses import fields

    types = {f.name: type(f.default) for f in fields(dataclass_type)}
    for k, v in values.items():
        key = f"[{section}] {k}"
        t = types.get(k)
        if t is bool:
            if not isinstance(v, bool):
                raise _expect(where, key, v, "true or false")
        elif t is int:
            _integer(where, key, v)
        elif t is float:
            _number(where, key, v)
        elif isinstance(v, (list, dict)):
            raise _expect(where, key, v, "a number, a boolean or a string")
    return values


def _plant_limits(plant: dict):
    """The stroke and speed limit of the scenario's plant (its [plant] values, else the
    defaults of ``EmlaParameters``)."""
    from plant_model import EmlaParameters

    d = EmlaParameters()
    return (
        float(plant.get("x_min", d.x_min)),
        float(plant.get("x_max", d.x_max)),
        float(plant.get("v_max", d.v_max)),
    )


def _check_motion(where: str, waypoints: str, plant: dict) -> None:
    """Waypoints and the initial position within the stroke, peak speed within v_max."""
    from emla_controller_fmu.planner import QuinticTrajectory

    x_min, x_max, v_max = _plant_limits(plant)
    if not x_max > x_min:
        raise ScenarioError(
            f"{where}: [plant] x_min = {x_min!r}, x_max = {x_max!r}: the stroke needs x_max > x_min"
        )
    wps = paper_waypoints() if waypoints == "paper" else parse_waypoints(waypoints)
    for i, w in enumerate(wps):
        if not x_min <= w.x <= x_max:
            raise ScenarioError(
                f"{where}: [trajectory] waypoint {i} (t={w.t!r} s) at x = "
                f"{w.x!r} m is outside the plant's stroke [{x_min!r}, "
                f"{x_max!r}] m (x_min, x_max)"
            )
    if "x0" in plant:
        x0 = _number(where, "[plant] x0", plant["x0"])
        if not x_min <= x0 <= x_max:
            raise ScenarioError(
                f"{where}: [plant] x0 = {x0!r} m is outside the plant's stroke "
                f"[{x_min!r}, {x_max!r}] m"
            )
    try:
        v_peak = QuinticTrajectory(wps).peaks()["v"]
    except ValueError as exc:
        raise ScenarioError(f"{where}: [trajectory] waypoints: {exc}") from None
    if v_peak > v_max:
        raise ScenarioError(
            f"{where}: [trajectory] waypoints ask for a peak speed of "
            f"{v_peak:.4g} m/s, over the plant's speed limit v_max = "
            f"{v_max!r} m/s"
        )


def load_scenario(path, *, interface: str | None = None) -> Scenario:
    """Read and check a scenario file.  Every error is a ``ScenarioError`` naming the file,
    the key, the value and what was expected (docs/scenarios.md, "What is refused").

    ``interface`` ("voltage" | "torque"; ``--interface``) overrides the file's
    ``interface`` key; a controller's ``[<controller>.<interface>]`` table (its gains for
    that interface) applies over its ``[<controller>]`` table when that interface runs."""
    path = Path(path)
    if not path.exists() and not path.is_absolute() and (PACKAGE_SCENARIOS / path.name).exists():
        path = PACKAGE_SCENARIOS / path.name
    try:
        raw = tomllib.loads(path.read_text())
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
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ScenarioError(f"{where}: unknown keys {sorted(unknown)}")
    if "duration" not in raw:
        raise ScenarioError(f"{where}: 'duration' is required")
    duration = _number(where, "duration", raw["duration"], positive=True)
    step = _number(where, "step_size", raw.get("step_size", 1e-3), positive=True)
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
    given = interface
    interface = raw.get("interface", registry.DEFAULT_INTERFACE)
    if interface not in registry.INTERFACES:
        raise _expect(
            where,
            "interface",
            interface,
            "one of " + ", ".join(repr(i) for i in registry.INTERFACES),
        )
    if given is not None:
        if given not in registry.INTERFACES:
            raise ScenarioError(
                f"--interface {given!r}: expected one of {', '.join(registry.INTERFACES)}"
            )
        interface = given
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

    plant = _typed_parameters(
        where, "plant", _table(where, "plant", raw.get("plant")), EmlaParameters
    )
    if "plant" not in components:  # a user's plant has its own stroke and speed limits
        _check_motion(where, waypoints, plant)
    cparams = {}
    for c in CONTROLLER_FMUS:
        dc = registry.parameters_class(c)
        table = _table(where, c, raw.get(c))
        for itf in registry.INTERFACES:  # [<controller>.<interface>]: that interface's
            sub = _table(where, f"{c}.{itf}", table.pop(itf, None))
            if itf == interface:
                if "file" in sub and "file" in table:
                    table.pop("file")
                table.update(sub)
        values = {}
        file = table.pop("file", None)
        if file is not None:
            fpath = (path.parent / _string(where, f"[{c}] file", file)).resolve()
            try:
                loaded = json.loads(fpath.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise ScenarioError(f"{where}: [{c}] file {fpath}: {exc}") from None
            loaded = loaded.get("parameters", loaded) if isinstance(loaded, dict) else loaded
            if not isinstance(loaded, dict):
                raise ScenarioError(
                    f"{where}: [{c}] file {fpath}: expected a JSON object of parameter values"
                )
            values.update(loaded)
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
    )


def _check_components(where: str, raw: dict, components: dict) -> None:
    """A replaced component takes its values from [components.<role>] only."""
    if "load" in components and (raw.get("load") or {}).get("kind", "none") != "none":
        raise ScenarioError(
            f"{where}: [load] and [components.load] both give the load: "
            "keep one (the load FMU replaces the master's load schedule)"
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
    """The [metrics] table: the windows of the table's rows (cosim.metrics.Windows)."""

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
