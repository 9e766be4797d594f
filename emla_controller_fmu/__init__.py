"""DRS-BLF control law (and DRS-BLF-I, ours: with an integral), saturation, quintic planner
and PID baseline (pure Python)."""

from .drs_blf import GAIN_NAMES, DrsBlfController, DrsBlfParameters, barrier_phi
from .drs_blf_i import DRS_BLF_I_GAIN_NAMES, DrsBlfIController, DrsBlfIParameters
from .pid import PID_GAIN_NAMES, PidController, PidParameters
from .planner import QuinticTrajectory, Waypoint, format_waypoints, paper_waypoints, parse_waypoints
from .saturation import sat, sat_split

__all__ = [
    "DRS_BLF_I_GAIN_NAMES",
    "DrsBlfIController",
    "DrsBlfIParameters",
    "GAIN_NAMES",
    "PID_GAIN_NAMES",
    "DrsBlfController",
    "DrsBlfParameters",
    "PidController",
    "PidParameters",
    "QuinticTrajectory",
    "Waypoint",
    "barrier_phi",
    "format_waypoints",
    "paper_waypoints",
    "parse_waypoints",
    "sat",
    "sat_split",
]
