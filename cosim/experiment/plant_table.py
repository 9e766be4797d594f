"""A scenario's [plant] table checked when it loads: the whole set of values by the
model's own rules (``EmlaParameters``: bounds, the stroke), the waypoints and the start
position within the stroke, the reference's peak speed within v_max."""

from __future__ import annotations

from typing import Any

from cosim.experiment.toml_values import ScenarioError, _number
from emla_controller_fmu import paper_waypoints, parse_waypoints


def check_plant(where: str, waypoints: str, plant: dict) -> None:
    """ScenarioError naming the first [plant] value the model refuses, or the motion the
    plant cannot make (``_check_motion``), before anything runs."""
    try:
        P = model_parameters(plant)
    except ValueError as exc:
        raise ScenarioError(f"{where}: [plant] {exc}") from None
    _check_motion(where, waypoints, plant, P.x_min, P.x_max, P.v_max)


def model_parameters(values: dict) -> Any:
    """``EmlaParameters`` of the [plant] values its dataclass knows (``x0``, the start
    position, and any FMU-only name are the FMU's; ValueError naming a bad value)."""
    from plant_model import EmlaParameters

    names = EmlaParameters.__dataclass_fields__
    return EmlaParameters(**{k: v for k, v in values.items() if k in names})


def _check_motion(
    where: str, waypoints: str, plant: dict, x_min: float, x_max: float, v_max: float
) -> None:
    """Waypoints and the initial position within the plant's stroke [x_min, x_max], the
    reference's peak speed within v_max."""
    from emla_controller_fmu.planner import QuinticTrajectory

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
