"""Performance figures as pure functions of recorded time series (docs/metrics.md).

The paper's Table II does not define its four rows; these are our definitions, used for
both controllers alike.  ``e1 = x - x_ref`` and ``e2 = v - v_ref`` use the *measured*
position and velocity (what the paper's test rig records), sampled at the recorder's rate.

  position error     RMS of e1 over the run [m]
  velocity error     RMS of e2 over the run [m/s]
  torque effort      RMS of the controller's torque command tau_ref over the run [N m]
  convergence time   first time t_c after which |e1| stays within 5 % of |e1(0)| for at
                     least 1 s [s] (0 if the run starts on the reference, inf if never)
  objective (eq 67)  f = sqrt(||e1||^2 + ||e2||^2), ||e||^2 = sum_k h e_k^2 [m s^0.5]

Chatter of the voltage command (a current loop beyond its sampled-data limit slams the
inverter between its limits):
  rms_step_change_u_q  RMS over k of u_q(t_k+1) - u_q(t_k) [V]
  share_u_q_at_limit   fraction of the samples with u_q at a command limit [-]
"""

from __future__ import annotations

import math

import numpy as np

PAPER_TABLE = {  # Table II of the paper: (DRS-BLF, PID)
    "position_error": (0.0035, 0.0047),
    "velocity_error": (0.0072, 0.0086),
    "torque_effort": (14.2, 15.7),
    "convergence_time": (1.98, 2.32),
}
ROW_LABELS = {
    "position_error": "Position error (m)",
    "velocity_error": "Velocity error (m/s)",
    "torque_effort": "Torque effort (N.m)",
    "convergence_time": "Convergence speed (s)",
}


def rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def time_of(rec) -> np.ndarray:
    for name in ("time", "t"):
        try:
            return np.asarray(rec[name], dtype=float)
        except KeyError:
            continue
    raise KeyError("recording has no time column ('time' or 't')")


def convergence_time(t, e1, *, fraction: float = 0.05, hold: float = 1.0) -> float:
    """First t_c with |e1| <= fraction * |e1(0)| on [t_c, t_c + hold] (see module doc)."""
    t = np.asarray(t, dtype=float)
    e = np.abs(np.asarray(e1, dtype=float))
    if e.size == 0:
        return math.nan
    band = fraction * e[0]
    if band == 0.0:
        return 0.0
    inside = e <= band
    # index of the last sample outside the band before each point, via a running scan
    k = 0
    n = len(e)
    while k < n:
        if not inside[k]:
            k += 1
            continue
        j = k
        while j < n and inside[j]:
            if t[j] - t[k] >= hold:
                return float(t[k])
            j += 1
        k = j
    return math.inf


def count_excursions(e, rho: float) -> int:
    """Number of rising edges of |e| >= rho (the DRS-BLF's constraint-event definition)."""
    out = np.abs(np.asarray(e, dtype=float)) >= rho
    if out.size == 0:
        return 0
    return int(out[0]) + int(np.count_nonzero(out[1:] & ~out[:-1]))


def objective_eq67(t, e1, e2) -> float:
    t = np.asarray(t, dtype=float)
    h = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    e1 = np.asarray(e1, dtype=float)
    e2 = np.asarray(e2, dtype=float)
    return float(math.sqrt(h * (np.sum(e1 * e1) + np.sum(e2 * e2))))


def saturation_time(t, u, lo: float, hi: float) -> float:
    """Seconds during which u sits at (or beyond) a limit."""
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    h = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    tol = 1e-9 * max(abs(lo), abs(hi), 1.0)
    return float(np.count_nonzero((u >= hi - tol) | (u <= lo + tol)) * h)


def rms_step_change(u) -> float:
    """RMS of the per-sample change of ``u`` (0 for fewer than two samples)."""
    u = np.asarray(u, dtype=float)
    return rms(np.diff(u)) if u.size > 1 else 0.0


def share_at_limit(u, lo: float, hi: float) -> float:
    """Fraction of the samples of ``u`` at (or beyond) a limit."""
    u = np.asarray(u, dtype=float)
    if not u.size:
        return math.nan
    tol = 1e-9 * max(abs(lo), abs(hi), 1.0)
    return float(np.count_nonzero((u >= hi - tol) | (u <= lo + tol)) / u.size)


def compute(rec, *, rho=(0.010, 0.05, 60.0, 20.0), tau_limits=(-98.0, 98.0),
            u_q_limits=(-300.0, 300.0), u_d_limits=(-75.0, 75.0)) -> dict:
    """All figures of a closed-loop recording (Recording or direct-loop LoopResult)."""
    t = time_of(rec)
    x, xr = np.asarray(rec["x"]), np.asarray(rec["x_ref"])
    v, vr = np.asarray(rec["v"]), np.asarray(rec["v_ref"])
    e1 = x - xr
    e2 = v - vr
    iq, id_ = np.asarray(rec["i_q"]), np.asarray(rec["i_d"])
    uq, ud = np.asarray(rec["u_q"]), np.asarray(rec["u_d"])
    tau = np.asarray(rec["tau_ref"])
    out = {
        "position_error": rms(e1),
        "velocity_error": rms(e2),
        "torque_effort": rms(tau),
        "convergence_time": convergence_time(t, e1),
        "objective_eq67": objective_eq67(t, e1, e2),
        "max_abs_e1": float(np.max(np.abs(e1))) if e1.size else math.nan,
        "torque_effort_actual": rms(rec["tau_m"]) if "tau_m" in _names(rec) else math.nan,
        "peak_i_q": float(np.max(np.abs(iq))),
        "peak_current": float(np.max(np.hypot(iq, id_))),
        "peak_voltage": float(np.max(np.hypot(uq, ud))),
        "saturation_time_torque": saturation_time(t, tau, *tau_limits),
        "saturation_time_u_q": saturation_time(t, uq, *u_q_limits),
        "saturation_time_u_d": saturation_time(t, ud, *u_d_limits),
        "rms_step_change_u_q": rms_step_change(uq),
        "share_u_q_at_limit": share_at_limit(uq, *u_q_limits),
        "duration": float(t[-1] - t[0] + (t[1] - t[0] if t.size > 1 else 0.0)),
    }
    total = 0
    for j in range(4):
        e = np.asarray(rec[f"e_{j + 1}"])
        out[f"peak_e{j + 1}_over_rho{j + 1}"] = float(np.max(np.abs(e)) / rho[j])
        n = count_excursions(e, rho[j])
        out[f"excursions_{j + 1}"] = n
        total += n
    out["constraint_events"] = total
    return out


def _names(rec):
    names = getattr(rec, "names", None)
    if names is not None:
        from .recording import ALIASES
        return set(names) | {k for k, v in ALIASES.items() if v in names}
    return set(getattr(rec, "data", {}).keys())


def format_table(ours: dict) -> str:
    """The paper's Table II with the paper's figures beside ours.

    ``ours`` maps controller label ("DRS-BLF", "PID") to a metrics dict.
    """
    labels = list(ours)
    head = f"{'Convergence criteria':<24}" + "".join(
        f"{'paper ' + lab:>14}{'ours ' + lab:>14}" for lab in labels)
    lines = [head, "-" * len(head)]
    for key, label in ROW_LABELS.items():
        cells = []
        for i, lab in enumerate(labels):
            paper = PAPER_TABLE[key][0 if lab.upper().startswith("DRS") else 1] \
                if i < 2 else math.nan
            cells.append(f"{paper:>14.4g}{ours[lab][key]:>14.4g}")
        lines.append(f"{label:<24}" + "".join(cells))
    extra = [("Max |x - x_ref| (m)", "max_abs_e1"), ("Constraint events", "constraint_events"),
             ("Objective eq 67", "objective_eq67"), ("Peak current (A)", "peak_current"),
             ("Peak |i_q| (A)", "peak_i_q"), ("u_q at limit (share)", "share_u_q_at_limit"),
             ("RMS step of u_q (V)", "rms_step_change_u_q"),
             ("Torque saturation (s)", "saturation_time_torque")]
    for label, key in extra:
        lines.append(f"{label:<24}" + "".join(f"{'':>14}{ours[lab][key]:>14.4g}"
                                              for lab in labels))
    return "\n".join(lines)
