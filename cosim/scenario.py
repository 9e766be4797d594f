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
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from emla_controller_fmu import format_waypoints, paper_waypoints, parse_waypoints
from plant_model.load import LoadProfile

from .errors import CosimError
from .system import (
    ALGORITHMS,
    CONTROLLER_FMUS,
    DEFAULT_ALGORITHM,
    SystemDescription,
    closed_loop,
)

PACKAGE_SCENARIOS = Path(__file__).resolve().parent / "scenarios"
_TOP_KEYS = {"name", "description", "duration", "step_size", "controllers", "record_every",
             "algorithm", "trajectory", "load", "plant", "criteria", *CONTROLLER_FMUS}


class ScenarioError(CosimError):
    """A scenario file is missing, malformed or inconsistent."""


class StepLoad:
    def __init__(self, time: float, value: float, before: float = 0.0):
        self.time, self.value, self.before = float(time), float(value), float(before)

    def __call__(self, t: float) -> float:
        return self.value if t >= self.time else self.before

    def points(self):
        # a table with a 1 us edge reproduces the step for any master that interpolates
        return [(0.0, self.before), (self.time - 1e-6, self.before), (self.time, self.value)]

    def text(self) -> str:
        return f"step to {self.value} N at t={self.time} s"


class TableLoad(LoadProfile):
    def text(self) -> str:
        return "table " + super().text()


_LOAD_KEYS = {"none": set(), "step": {"time", "value", "before"},
              "ramp": {"start", "end", "value"}, "table": {"points"}}


def make_load(spec: dict | None, where: str):
    """The master's load schedule F_L(t) from a scenario's [load] table (None: no load)."""
    spec = dict(spec or {})
    kind = spec.pop("kind", "none")
    if kind not in _LOAD_KEYS:
        raise ScenarioError(f"{where}: unknown load kind {kind!r} (none, step, ramp, table)")
    extra = set(spec) - _LOAD_KEYS[kind]
    if extra:
        raise ScenarioError(f"{where}: unknown keys for a {kind} load: {sorted(extra)}")
    try:
        if kind == "none":
            return None
        if kind == "step":
            return StepLoad(spec["time"], spec["value"], spec.get("before", 0.0))
        if kind == "ramp":
            s, e, val = float(spec["start"]), float(spec["end"]), float(spec["value"])
            if not e > s:
                raise ScenarioError(f"{where}: ramp end={e} must be after start={s}")
            return TableLoad([(s, 0.0), (e, val)])
        return TableLoad([tuple(p) for p in spec["points"]])
    except KeyError as exc:
        raise ScenarioError(f"{where}: a {kind} load needs {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where}: bad load: {exc}") from None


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

    def waypoint_text(self) -> str:
        return format_waypoints(paper_waypoints()) if self.waypoints == "paper" \
            else self.waypoints

    def system(self, fmu_dir: Path, controller: str) -> SystemDescription:
        return closed_loop(
            fmu_dir, controller, plant_parameters=self.plant,
            controller_parameters=self.controller_parameters.get(controller, {}),
            trajectory_parameters={"waypoints": self.waypoint_text()},
            load=self.load, step_size=self.step_size, algorithm=self.algorithm)

    def criteria_for(self, controller: str) -> dict:
        common = {k: v for k, v in self.criteria.items() if not isinstance(v, dict)}
        common.update(self.criteria.get(controller, {}))
        return common


def load_scenario(path) -> Scenario:
    path = Path(path)
    if not path.exists() and not path.is_absolute() and (PACKAGE_SCENARIOS / path.name).exists():
        path = PACKAGE_SCENARIOS / path.name
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file {path} is not valid TOML: {exc}") from None
    where = str(path)
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ScenarioError(f"{where}: unknown keys {sorted(unknown)}")
    try:
        duration = float(raw["duration"])
    except KeyError:
        raise ScenarioError(f"{where}: 'duration' is required") from None
    step = float(raw.get("step_size", 1e-3))
    if not (math.isfinite(duration) and duration > 0):
        raise ScenarioError(f"{where}: duration={duration!r} must be positive")
    if not (math.isfinite(step) and step > 0):
        raise ScenarioError(f"{where}: step_size={step!r} must be positive")
    if abs(round(duration / step) * step - duration) > 1e-9 * duration:
        raise ScenarioError(f"{where}: duration={duration} is not a whole number of steps")
    algorithm = raw.get("algorithm", DEFAULT_ALGORITHM)
    if algorithm not in ALGORITHMS:
        raise ScenarioError(f"{where}: algorithm={algorithm!r}: expected one of "
                            f"{', '.join(repr(a) for a in ALGORITHMS)}")
    controllers = list(raw.get("controllers", CONTROLLER_FMUS))
    for c in controllers:
        if c not in CONTROLLER_FMUS:
            raise ScenarioError(f"{where}: unknown controller {c!r} "
                                f"({', '.join(CONTROLLER_FMUS)})")
    traj = dict(raw.get("trajectory", {}))
    waypoints = traj.pop("waypoints", "paper")
    if traj:
        raise ScenarioError(f"{where}: unknown [trajectory] keys {sorted(traj)}")
    if waypoints != "paper":
        try:
            parse_waypoints(waypoints)
        except ValueError as exc:
            raise ScenarioError(f"{where}: [trajectory] waypoints: {exc}") from None
    cparams = {}
    for c in CONTROLLER_FMUS:
        table = dict(raw.get(c, {}))
        values = {}
        file = table.pop("file", None)
        if file is not None:
            fpath = (path.parent / file).resolve()
            try:
                loaded = json.loads(fpath.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise ScenarioError(f"{where}: [{c}] file {fpath}: {exc}") from None
            values.update(loaded.get("parameters", loaded))
        values.update(table)
        cparams[c] = values
    criteria = dict(raw.get("criteria", {}))
    for k, v in criteria.items():
        if isinstance(v, dict):
            if k not in CONTROLLER_FMUS:
                raise ScenarioError(f"{where}: [criteria.{k}] is not a controller")
            for kk, vv in v.items():
                _check_criterion(where, kk, vv)
        else:
            _check_criterion(where, k, v)
    return Scenario(
        name=str(raw.get("name", path.stem)), path=path, duration=duration, step_size=step,
        controllers=controllers, record_every=int(raw.get("record_every", 1)),
        waypoints=waypoints, load=make_load(raw.get("load"), f"{where} [load]"),
        plant=dict(raw.get("plant", {})), controller_parameters=cparams, criteria=criteria,
        description=str(raw.get("description", "")), algorithm=algorithm)


def _check_criterion(where: str, key: str, value) -> None:
    if key not in CRITERIA:
        raise ScenarioError(f"{where}: unknown criterion {key!r} (one of {', '.join(CRITERIA)})")
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ScenarioError(f"{where}: criterion {key}={value!r} must be a number")


CRITERIA = (
    "position_error", "velocity_error", "torque_effort", "convergence_time", "objective_eq67",
    "max_abs_e1", "torque_effort_actual", "peak_i_q", "peak_current", "peak_voltage",
    "saturation_time_torque", "saturation_time_u_q", "saturation_time_u_d",
    "rms_step_change_u_q", "share_u_q_at_limit",
    "peak_e1_over_rho1", "peak_e2_over_rho2", "peak_e3_over_rho3", "peak_e4_over_rho4",
    "constraint_events",
)


def evaluate_criteria(metrics: dict, criteria: dict) -> list[str]:
    """Failed criteria as messages (empty: pass).  Every criterion is an upper bound."""
    failed = []
    for key, bound in criteria.items():
        val = metrics.get(key)
        if val is None or not (val <= bound):
            failed.append(f"{key} = {val:.6g} exceeds the bound {bound:.6g}"
                          if isinstance(val, (int, float)) else f"{key} missing")
    return failed
