"""The load force a scenario injects into the plant: none, a step, or a table
(``[load]``), made into the schedule the master evaluates at each step.
"""

from __future__ import annotations

from cosim.experiment.toml_values import ScenarioError, _expect, _number
from cosim.system.schedules import Load, StepLoad, TableLoad
from plant_model.load import PAPER_LOAD

_LOAD_KEYS = {
    "none": set(),
    "paper": set(),
    "step": {"time", "value", "before"},
    "ramp": {"start", "end", "value"},
    "table": {"points"},
}


def make_load(spec: dict | None, where: str) -> Load | None:
    """The master's load schedule F_L(t) from a scenario's [load] table (None: no load);
    ``kind = "paper"`` is the paper's experiment (``plant_model.load.PAPER_LOAD``, the
    load profile FMU's default too: written once)."""
    spec = dict(spec or {})
    kind = spec.pop("kind", "none")
    if not isinstance(kind, str) or kind not in _LOAD_KEYS:
        raise ScenarioError(f"{where}: kind = {kind!r}: expected one of {', '.join(_LOAD_KEYS)}")
    extra = set(spec) - _LOAD_KEYS[kind]
    if extra:
        raise ScenarioError(f"{where}: unknown keys for a {kind} load: {sorted(extra)}")
    missing = sorted(k for k in _LOAD_KEYS[kind] - {"before"} if k not in spec)
    if missing:
        raise ScenarioError(f"{where}: a {kind} load needs {missing[0]!r}")
    if kind == "none":
        return None
    if kind == "paper":
        return TableLoad(PAPER_LOAD)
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
