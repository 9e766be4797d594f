"""DRS-BLF control law, saturation, quintic planner and PID baseline (pure Python)."""

from .drs_blf import GAIN_NAMES, DrsBlfController, DrsBlfParameters, barrier_phi
from .pid import PID_GAIN_NAMES, PidController, PidParameters
from .planner import QuinticTrajectory, Waypoint, format_waypoints, paper_waypoints, parse_waypoints
from .saturation import sat, sat_split

__all__ = [
    "GAIN_NAMES", "PID_GAIN_NAMES", "DrsBlfController", "DrsBlfParameters", "PidController",
    "PidParameters", "QuinticTrajectory", "Waypoint", "barrier_phi", "format_waypoints",
    "paper_waypoints", "parse_waypoints", "sat", "sat_split",
]
