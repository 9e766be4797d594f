"""The comparison table: the paper's Table II beside ours, its rows and their labels, the
extra rows we report, and the windows the figures are taken over, as text.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from cosim.results.metrics import TRACKING_WINDOWS, Windows

PAPER_TABLE = {  # Table II of the paper: (DRS-BLF, PID); the paper states no window
    "position_error": (0.0035, 0.0047),
    "velocity_error": (0.0072, 0.0086),
    "torque_effort": (14.2, 15.7),
    "convergence_time": (1.98, 2.32),
}


#: the column of PAPER_TABLE of each controller label the paper reports
PAPER_COLUMNS = {"DRS-BLF": 0, "PID": 1}
ROW_LABELS = {
    "position_error": "Position error (m)",
    "velocity_error": "Velocity error (m/s)",
    "torque_effort": "Torque effort (N.m)",
    "convergence_time": "Convergence speed (s)",
}


#: the table's rows: (metric key, label, key of the paper's figure beside it)
TABLE_ROWS = (
    ("position_error_unloaded", "Position error, unloaded (m)", "position_error"),
    ("position_error_loaded", "Position error, loaded (m)", "position_error"),
    ("velocity_error_unloaded", "Velocity error, unloaded (m/s)", "velocity_error"),
    ("velocity_error_loaded", "Velocity error, loaded (m/s)", "velocity_error"),
    ("torque_effort_unloaded", "Air-gap torque, unloaded (N.m)", "torque_effort"),
    ("torque_effort_loaded", "Air-gap torque, loaded (N.m)", "torque_effort"),
    ("torque_command_unloaded", "Torque command, unloaded (N.m)", "torque_effort"),
    ("torque_command_loaded", "Torque command, loaded (N.m)", "torque_effort"),
    ("convergence_time", "Convergence (settling) (s)", "convergence_time"),
)


def table_rows(ours: Mapping[str, Mapping[str, object]]) -> list[tuple[str, str, str]]:
    """(key, label, paper key) of the rows any of ``ours`` has: the windowed rows when the
    metrics have them, the whole-run rows otherwise."""
    rows = [r for r in TABLE_ROWS if any(r[0] in m for m in ours.values())]
    if not any(r[0].endswith(TRACKING_WINDOWS) for r in rows):
        rows = [
            ("position_error", "Position error, whole run (m)", "position_error"),
            ("velocity_error", "Velocity error, whole run (m/s)", "velocity_error"),
            ("torque_effort", "Air-gap torque, whole run (N.m)", "torque_effort"),
            ("torque_command", "Torque command, whole run (N.m)", "torque_effort"),
            *[r for r in rows if r[0] == "convergence_time"],
        ]
    return rows


#: the figures of ours printed under the paper's Table II (no paper figure beside them)
EXTRA_ROWS = (
    # the rows above are of the measured signals (the controller's view); the true rod's:
    ("Position error, unloaded, true (m)", "position_error_true_unloaded"),
    ("Position error, loaded, true (m)", "position_error_true_loaded"),
    ("Velocity error, unloaded, true (m/s)", "velocity_error_true_unloaded"),
    ("Velocity error, loaded, true (m/s)", "velocity_error_true_loaded"),
    ("Max |x - x_ref| (m)", "max_abs_e1"),
    ("Constraint events (the law's own e_j)", "constraint_events"),
    ("Tracking-bound events (e1, v - v_ref, e3, e4)", "tracking_events"),
    ("Peak |e1|/rho1", "peak_e1_over_rho1"),
    ("Peak |e2 (the law's own)|/rho2", "peak_law_e2_over_rho2"),
    ("Peak |v - v_ref|/rho2", "peak_e2_over_rho2"),
    ("Barrier share, position", "barrier_share_1"),
    ("Barrier share, velocity", "barrier_share_2"),
    ("Objective eq 67", "objective_eq67"),
    ("Objective eq 67, normalised", "objective_normalised"),
    ("Peak current (A)", "peak_current"),
    ("Peak |i_q| (A)", "peak_i_q"),
    ("u_q at limit (share)", "share_u_q_at_limit"),
    ("RMS step of u_q (V)", "rms_step_change_u_q"),
    ("Torque saturation (s)", "saturation_time_torque"),
)


def format_table(ours: Mapping[str, Mapping[str, object]], windows: Windows | None = None) -> str:
    """The paper's Table II over our windows, with the paper's figures beside ours.

    ``ours`` maps controller label ("DRS-BLF", "PID") to a metrics dict; ``windows`` (the
    scenario's) is printed under the table.  The paper's figures are for its whole
    experiment (it states no window); each is repeated beside every row it corresponds to.
    """
    labels = list(ours)
    w0 = 32
    wd = {lab: max(14, len(lab) + 8) for lab in labels}  # a longer label gets a wider column
    # the paper's figures beside the paper's two controllers only (DRS-BLF-I is ours: its
    # paper column is empty, not a figure)
    head = f"{'Convergence criteria':<{w0}}" + "".join(
        f"{'paper ' + lab if lab in PAPER_COLUMNS else '':>{wd[lab]}}{'ours ' + lab:>{wd[lab]}}"
        for lab in labels
    )
    lines = [head, "-" * len(head)]
    for key, label, pkey in table_rows(ours):
        cells = []
        for lab in labels:
            w = wd[lab]
            paper = (
                f"{PAPER_TABLE[pkey][PAPER_COLUMNS[lab]]:>{w}.4g}"
                if lab in PAPER_COLUMNS
                else f"{'':>{w}}"
            )
            cells.append(f"{paper}{ours[lab].get(key, math.nan):>{w}.4g}")
        lines.append(f"{label:<{w0}}" + "".join(cells))
    for label, key in EXTRA_ROWS:
        lines.append(
            f"{label:<{w0}}"
            + "".join(
                f"{'':>{wd[lab]}}{ours[lab].get(key, math.nan):>{wd[lab]}.4g}" for lab in labels
            )
        )
    if windows is not None:
        lines.append("windows: " + describe_windows(windows))
    return "\n".join(lines)


def describe_windows(w: Windows) -> str:
    """One line naming the windows and the settling band."""
    parts = []
    for name, win in w.tracking().items():
        parts.append(f"{name} [{win[0]:g}, {win[1]:g}) s")
    if w.convergence is not None:
        parts.append(
            f"convergence [{w.convergence[0]:g}, {w.convergence[1]:g}) s, band "
            f"|e1| <= {w.settling_band * 1e3:g} mm"
        )
    else:
        parts.append(f"convergence over the whole run, band |e1| <= {w.settling_band * 1e3:g} mm")
    return "; ".join(parts)
