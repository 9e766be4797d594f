"""Performance figures as pure functions of recorded time series (docs/metrics.md).

The paper's Table II does not define its four rows; these are our definitions, used for
every controller alike.  ``e1 = x - x_ref`` and ``e2 = v - v_ref`` use the *measured*
position and velocity (what the paper's test rig records), sampled at the recorder's rate.
Each row is taken over a stated window of the run (a scenario's ``[metrics]`` table,
``Windows``): the start-off-reference segment, where convergence is measured, is kept out
of the RMS rows, and unloaded and loaded tracking are separate rows.

  position error     RMS of e1 over a window [m]  (``position_error_<window>``)
  velocity error     RMS of e2 over a window [m/s]
  torque effort      RMS of the air-gap torque tau_m over a window [N m]; the RMS of the
                     controller's torque command tau_ref is ``torque_command_<window>``
  convergence time   settling time in the convergence segment [t0, t1): from t0 to the
                     sample after the last one with |e1| > band (band in metres); 0 if
                     |e1| never leaves the band there, inf if it is outside at the
                     segment's last sample [s]
  objective (eq 67)  f = sqrt(||e1||^2 + ||e2||^2), ||e||^2 = sum_k h e_k^2 [m s^0.5]
  barrier share      per subsystem, sum_k |zeta_j th_j phi_j| / sum_k (|eps_j e_j| +
                     |zeta_j th_j phi_j|) after the convergence segment (``_run``: over
                     the whole run): the share of the DRS-BLF's command due to its
                     barrier/adaptive term [-]

Chatter of the voltage command (a current loop beyond its sampled-data limit slams the
inverter between its limits):
  rms_step_change_u_q  RMS over k of u_q(t_k+1) - u_q(t_k) [V]
  share_u_q_at_limit   fraction of the samples with u_q at a command limit [-] (torque
                       interface: the samples in which the servo drive's voltage met the
                       inverter's limit, ``plant.drive_limited``; u_q, u_d are then the
                       drive's ``plant.drive_u_q``, ``drive_u_d``)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeAlias

import numpy as np
import numpy.typing as npt

from cosim.results.recording import ALIASES, FloatArray
from emla_spec import registry

#: the tracking windows of the table, in this order
TRACKING_WINDOWS = ("unloaded", "loaded")

#: a window [t0, t1) of the run [s]
Window: TypeAlias = "tuple[float, float]"
#: a mask of samples
Mask: TypeAlias = "npt.NDArray[np.bool_]"


class Channels(Protocol):
    """What the metrics read of a run: its channels by name (a ``Recording``, a direct-loop
    ``LoopResult``, a dict of arrays)."""

    def __getitem__(self, name: str, /) -> npt.ArrayLike: ...


@dataclass(frozen=True)
class Windows:
    """Where each row of the table is measured (a scenario's ``[metrics]`` table).

    ``convergence``: the start-off-reference segment [t0, t1) in which the settling time
    is measured, ``settling_band`` [m] its band on |e1|; ``unloaded`` and ``loaded``: the
    windows [t0, t1) of the tracking rows.  A window left out (None) gives no such rows;
    without a convergence segment the settling time is taken over the whole run.  A window
    is not checked against the run's duration (a scenario shortened by its ``duration``
    keeps its windows): the part outside the run has no samples, and a window wholly
    outside gives NaN rows.
    """

    convergence: Window | None = None
    settling_band: float = 1e-4
    unloaded: Window | None = None
    loaded: Window | None = None

    def __post_init__(self) -> None:
        for name in ("convergence", *TRACKING_WINDOWS):
            w = getattr(self, name)
            if w is None:
                continue
            if (
                not isinstance(w, (tuple, list))
                or len(w) != 2
                or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    for v in w
                )
            ):
                raise ValueError(
                    f"window {name} = {list(w) if isinstance(w, tuple) else w!r}: "
                    "expected [t0, t1], two finite "
                    "numbers in seconds"
                )
            if not (0.0 <= w[0] < w[1]):
                raise ValueError(f"window {name} = {list(w)!r}: expected 0 <= t0 < t1 (s)")
            object.__setattr__(self, name, (float(w[0]), float(w[1])))
        b = self.settling_band
        if (
            isinstance(b, bool)
            or not isinstance(b, (int, float))
            or not (math.isfinite(b) and b > 0)
        ):
            raise ValueError(f"settling_band = {b!r}: expected a finite number > 0 (m)")

    def tracking(self) -> dict[str, Window]:
        return {n: getattr(self, n) for n in TRACKING_WINDOWS if getattr(self, n) is not None}

    @classmethod
    def from_table(cls, table: Mapping[str, Any]) -> Windows:
        """From a scenario's ``[metrics]`` table (keys as the fields)."""
        known = {"convergence", "settling_band", *TRACKING_WINDOWS}
        extra = sorted(set(table) - known)
        if extra:
            raise ValueError(f"unknown [metrics] keys {extra} (known: {sorted(known)})")
        fields: dict[str, Any] = {
            k: (tuple(v) if isinstance(v, list) else v) for k, v in table.items()
        }
        return cls(**fields)


def rms(x: npt.ArrayLike) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def time_of(rec: Channels) -> FloatArray:
    for name in ("time", "t"):
        try:
            return np.asarray(rec[name], dtype=float)
        except KeyError:
            continue
    raise KeyError("recording has no time column ('time' or 't')")


def in_window(t: npt.ArrayLike, window: Window | None) -> Mask:
    """Boolean mask of the samples with t0 <= t < t1 (all samples for ``window=None``)."""
    t = np.asarray(t, dtype=float)
    if window is None:
        return np.ones(t.shape, dtype=bool)
    return (t >= window[0]) & (t < window[1])


def tracking_mask(t: npt.ArrayLike, windows: Windows | None) -> Mask:
    """Samples of the tracking windows (``Windows.tracking()``, their union), or all
    samples when ``windows`` is None or has none: where the tracking terms of the tuning
    objective and ``objective_normalised`` are taken (the start transient out)."""
    t = np.asarray(t, dtype=float)
    spans = windows.tracking().values() if windows is not None else ()
    mask = np.zeros(t.shape, dtype=bool)
    for w in spans:
        mask |= in_window(t, w)
    return mask if spans else np.ones(t.shape, dtype=bool)


def windowed_rms(t: npt.ArrayLike, x: npt.ArrayLike, window: Window | None) -> float:
    """RMS of ``x`` over the samples in ``window`` = [t0, t1) (NaN if none)."""
    return rms(np.asarray(x, dtype=float)[in_window(t, window)])


def settling_time(
    t: npt.ArrayLike, e: npt.ArrayLike, band: float, window: Window | None = None
) -> float:
    """Settling time of |e| into ``band`` within ``window`` = [t0, t1), from t0 [s].

    The time from t0 to the sample after the last one in the window with |e| > band (the
    last exit from the band), i.e. from which on |e| stays in the band to the window's end:
    0 if |e| never leaves the band, inf if it is outside at the window's last sample.
    """
    if not (isinstance(band, (int, float)) and math.isfinite(band) and band > 0):
        raise ValueError(f"settling band = {band!r}: expected a finite number > 0")
    t = np.asarray(t, dtype=float)
    m = in_window(t, window)
    tw = t[m]
    if tw.size == 0:
        return math.nan
    out = np.flatnonzero(np.abs(np.asarray(e, dtype=float)[m]) > band)
    t0 = window[0] if window is not None else float(tw[0])
    if out.size == 0:
        return 0.0
    k = int(out[-1])
    if k == tw.size - 1:
        return math.inf
    return float(tw[k + 1] - t0)


def convergence_time(
    t: npt.ArrayLike, e1: npt.ArrayLike, *, band: float = 1e-4, window: Window | None = None
) -> float:
    """The table's convergence row: ``settling_time`` of e1 in the convergence segment."""
    return settling_time(t, e1, band, window)


def count_excursions(e: npt.ArrayLike, rho: float) -> int:
    """Number of rising edges of |e| >= rho (the DRS-BLF's constraint-event definition)."""
    out = np.abs(np.asarray(e, dtype=float)) >= rho
    if out.size == 0:
        return 0
    return int(out[0]) + int(np.count_nonzero(out[1:] & ~out[:-1]))


def objective_eq67(t: npt.ArrayLike, e1: npt.ArrayLike, e2: npt.ArrayLike) -> float:
    """The paper's eq 67 as written: sqrt(sum_k h e1_k^2 + sum_k h e2_k^2) [mixed units]."""
    t = np.asarray(t, dtype=float)
    h = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    e1 = np.asarray(e1, dtype=float)
    e2 = np.asarray(e2, dtype=float)
    return float(math.sqrt(h * (np.sum(e1 * e1) + np.sum(e2 * e2))))


def objective_normalised(e1: npt.ArrayLike, e2: npt.ArrayLike, rho1: float, rho2: float) -> float:
    """Eq 67 made dimensionless: sqrt(mean(e1^2) / rho1^2 + mean(e2^2) / rho2^2) [-].

    Each term is the RMS of its error over the run relative to its safety bound, so a
    position error of 10 % of rho_1 weighs as much as a velocity error of 10 % of rho_2,
    and the value does not grow with the length of the run.
    """
    for name, rho in (("rho1", rho1), ("rho2", rho2)):
        if not (math.isfinite(rho) and rho > 0):
            raise ValueError(
                f"objective_normalised: {name} = {rho!r}: expected a finite number > 0"
            )
    e1 = np.asarray(e1, dtype=float)
    e2 = np.asarray(e2, dtype=float)
    if not (e1.size and e2.size):
        return math.nan
    return float(math.sqrt(np.mean(e1 * e1) / rho1**2 + np.mean(e2 * e2) / rho2**2))


def _step(t: npt.ArrayLike) -> float:
    t = np.asarray(t, dtype=float)
    return float(np.median(np.diff(t))) if t.size > 1 else 0.0


def saturation_time(t: npt.ArrayLike, u: npt.ArrayLike, lo: float, hi: float) -> float:
    """Seconds during which u sits at (or beyond) a limit."""
    u = np.asarray(u, dtype=float)
    h = _step(t)
    tol = 1e-9 * max(abs(lo), abs(hi), 1.0)
    return float(np.count_nonzero((u >= hi - tol) | (u <= lo + tol)) * h)


def rms_step_change(u: npt.ArrayLike) -> float:
    """RMS of the per-sample change of ``u`` (0 for fewer than two samples)."""
    u = np.asarray(u, dtype=float)
    return rms(np.diff(u)) if u.size > 1 else 0.0


def share_at_limit(u: npt.ArrayLike, lo: float, hi: float) -> float:
    """Fraction of the samples of ``u`` at (or beyond) a limit."""
    u = np.asarray(u, dtype=float)
    if not u.size:
        return math.nan
    tol = 1e-9 * max(abs(lo), abs(hi), 1.0)
    return float(np.count_nonzero((u >= hi - tol) | (u <= lo + tol)) / u.size)


def barrier_terms(
    e: npt.ArrayLike,
    theta_used: npt.ArrayLike,
    *,
    rho: float,
    epsilon: float,
    zeta: float,
    margin: float = 0.01,
) -> tuple[FloatArray, FloatArray]:
    """The two parts of the DRS-BLF's command u_j = -(eps_j e_j + zeta_j th_j phi_j) / 2:
    (eps_j e_j / 2, zeta_j th_j phi_j / 2) per sample, with phi_j as the controller
    evaluates it (e_j clipped to (1 - margin) rho_j, ``drs_blf.barrier_phi``) and
    ``theta_used`` the estimate each command used."""
    e = np.asarray(e, dtype=float)
    lim = (1.0 - margin) * rho
    ec = np.clip(e, -lim, lim)
    phi = ec / (rho * rho - ec * ec)
    return 0.5 * epsilon * e, 0.5 * zeta * np.asarray(theta_used, dtype=float) * phi


def barrier_share(
    eps_term: npt.ArrayLike, barrier_term: npt.ArrayLike, mask: Mask | None = None
) -> float:
    """sum |barrier| / sum (|eps| + |barrier|) over the masked samples [-] (NaN if none)."""
    a = np.abs(np.asarray(eps_term, dtype=float))
    b = np.abs(np.asarray(barrier_term, dtype=float))
    if mask is not None:
        a, b = a[mask], b[mask]
    den = float(np.sum(a) + np.sum(b))
    return float(np.sum(b) / den) if den > 0 else math.nan


def theta_used(rec: Channels, j: int, theta0: float) -> FloatArray:
    """The estimate each recorded command of subsystem j used: the DRS-BLF FMU's
    ``theta_hat_j`` is the estimate *after* its step's update, so the command of row k used
    row k-1's (theta0_j for the first row)."""
    th = np.asarray(rec[f"theta_hat_{j}"], dtype=float)
    return np.concatenate(([theta0], th[:-1])) if th.size else th


#: scenario criteria: every key ``compute`` returns that is a number to bound
CRITERIA = (
    "position_error",
    "velocity_error",
    "torque_effort",
    "torque_command",
    "convergence_time",
    *(
        f"{k}_{w}"
        for k in ("position_error", "velocity_error", "torque_effort", "torque_command")
        for w in TRACKING_WINDOWS
    ),
    "objective_eq67",
    "objective_normalised",
    "max_abs_e1",
    "peak_i_q",
    "peak_current",
    "peak_voltage",
    "saturation_time_torque",
    "saturation_time_u_q",
    "saturation_time_u_d",
    "rms_step_change_u_q",
    "share_u_q_at_limit",
    "peak_e1_over_rho1",
    "peak_e2_over_rho2",
    "peak_e3_over_rho3",
    "peak_e4_over_rho4",
    "constraint_events",
    "tracking_events",
    "peak_law_e2_over_rho2",
    *(f"barrier_share_{j}" for j in (1, 2, 3, 4)),
)


def compute(
    rec: Channels,
    *,
    rho: Sequence[float] = (0.010, 0.05, 60.0, 20.0),
    tau_limits: tuple[float, float] = (-98.0, 98.0),
    u_q_limits: tuple[float, float] = (-300.0, 300.0),
    u_d_limits: tuple[float, float] = (-75.0, 75.0),
    windows: Windows | None = None,
    drs_blf: Mapping[str, float] | None = None,
) -> dict[str, float]:
    """All figures of a closed-loop recording (Recording or direct-loop LoopResult).

    ``windows``: a ``Windows`` (None: the whole run, no windowed rows).  ``drs_blf``: the
    DRS-BLF's parameters (epsilon_j, zeta_j, theta0_j, barrier_margin) when the recording
    is of that controller: then the barrier shares are computed from its theta_hat_j
    (``barrier_share_j`` after the convergence segment, ``barrier_share_j_run`` over the
    run).
    The safety errors are e1 = x - x_ref as the controller sees it (its output e_1), the
    measured e2 = v - v_ref and e3, e4 the current errors, the same quantities for every
    controller: ``tracking_events`` counts their excursions beyond rho_j.
    ``constraint_events`` counts the excursions of the errors the controller itself
    bounds, its outputs e_1..e_4: the same except e_2, which for the DRS-BLF and DRS-BLF-I
    is v - v_ref - u1, the argument of the velocity barrier (``peak_law_e2_over_rho2``).
    ``constraint_events`` is never below the count the controller FMU reports.
    """
    w = windows if windows is not None else Windows()
    t = time_of(rec)
    x, xr = np.asarray(rec["x"]), np.asarray(rec["x_ref"])
    v, vr = np.asarray(rec["v"]), np.asarray(rec["v_ref"])
    e1 = x - xr
    e2 = v - vr
    iq, id_ = np.asarray(rec["i_q"]), np.asarray(rec["i_d"])
    # the voltage the inverter gets: the controller's command, or (torque interface) the
    # servo drive's, whose limit is the inverter's circle (its drive_limited count)
    itf = getattr(rec, "interface", None) or (getattr(rec, "meta", None) or {}).get("interface")
    drive = itf is not None and registry.interface(itf).drive
    if drive:
        uq, ud = np.asarray(rec["drive_u_q"]), np.asarray(rec["drive_u_d"])
        at_limit = np.asarray(rec["drive_limited"]) > 0
    else:
        uq, ud = np.asarray(rec["u_q"]), np.asarray(rec["u_d"])
    tau = np.asarray(rec["tau_ref"])
    tau_m = np.asarray(rec["tau_m"]) if "tau_m" in _names(rec) else np.full(t.shape, math.nan)
    track = tracking_mask(t, windows)
    out = {
        "position_error": rms(e1),
        "velocity_error": rms(e2),
        "torque_effort": rms(tau_m),
        "torque_command": rms(tau),
        "convergence_time": convergence_time(t, e1, band=w.settling_band, window=w.convergence),
    }
    names = _names(rec)
    # the rod's true position and velocity against the references: the measured rows above
    # include the measurement chain (quantization, noise, the velocity source)
    true = "x_true" in names and "v_true" in names
    if true:
        e1_true = np.asarray(rec["x_true"]) - xr
        e2_true = np.asarray(rec["v_true"]) - vr
        out["position_error_true"] = rms(e1_true)
        out["velocity_error_true"] = rms(e2_true)
    for name, win in w.tracking().items():
        out[f"position_error_{name}"] = windowed_rms(t, e1, win)
        out[f"velocity_error_{name}"] = windowed_rms(t, e2, win)
        if true:
            out[f"position_error_true_{name}"] = windowed_rms(t, e1_true, win)
            out[f"velocity_error_true_{name}"] = windowed_rms(t, e2_true, win)
        out[f"torque_effort_{name}"] = windowed_rms(t, tau_m, win)
        out[f"torque_command_{name}"] = windowed_rms(t, tau, win)
    out.update(
        {
            "objective_eq67": objective_eq67(t, e1, e2),
            "objective_normalised": objective_normalised(e1[track], e2[track], rho[0], rho[1]),
            "max_abs_e1": float(np.max(np.abs(e1))) if e1.size else math.nan,
            "peak_i_q": float(np.max(np.abs(iq))),
            "peak_current": float(np.max(np.hypot(iq, id_))),
            "peak_voltage": float(np.max(np.hypot(uq, ud))),
            "saturation_time_torque": saturation_time(t, tau, *tau_limits),
            "saturation_time_u_q": (
                float(np.count_nonzero(at_limit)) * _step(t)
                if drive
                else saturation_time(t, uq, *u_q_limits)
            ),
            "saturation_time_u_d": (
                float(np.count_nonzero(at_limit)) * _step(t)
                if drive
                else saturation_time(t, ud, *u_d_limits)
            ),
            "rms_step_change_u_q": rms_step_change(uq),
            "share_u_q_at_limit": (
                float(np.mean(at_limit))
                if drive and at_limit.size
                else share_at_limit(uq, *u_q_limits)
            ),
            "duration": float(t[-1] - t[0] + (t[1] - t[0] if t.size > 1 else 0.0)),
        }
    )
    # two event counts: on the tracking errors (e2 = v - v_ref, the same quantity for every
    # controller) and on the errors the controller itself bounds (its output e_j: for the
    # DRS-BLF family e_2 = v - v_ref - u1, the argument of its barrier, docs/metrics.md)
    e1c, e3, e4 = np.asarray(rec["e_1"]), np.asarray(rec["e_3"]), np.asarray(rec["e_4"])
    law_e2 = np.asarray(rec["e_2"])
    tracking = 0
    law = 0
    for j, (e, own) in enumerate(((e1c, e1c), (e2, law_e2), (e3, e3), (e4, e4))):
        out[f"peak_e{j + 1}_over_rho{j + 1}"] = float(np.max(np.abs(e)) / rho[j])
        n = count_excursions(e, rho[j])
        out[f"tracking_excursions_{j + 1}"] = n
        tracking += n
        n = n if own is e else count_excursions(own, rho[j])
        out[f"excursions_{j + 1}"] = n
        law += n
    out["tracking_events"] = tracking
    out["constraint_events"] = law
    out["peak_law_e2_over_rho2"] = float(np.max(np.abs(law_e2)) / rho[1])
    if drs_blf is not None:
        margin = float(drs_blf.get("barrier_margin", 0.01))
        after = in_window(t, (w.convergence[1], math.inf)) if w.convergence else None
        for j in (1, 2, 3, 4):
            if f"theta_hat_{j}" not in _names(rec):
                continue
            a, b = barrier_terms(
                rec[f"e_{j}"],
                theta_used(rec, j, drs_blf[f"theta0_{j}"]),
                rho=rho[j - 1],
                epsilon=drs_blf[f"epsilon_{j}"],
                zeta=drs_blf[f"zeta_{j}"],
                margin=margin,
            )
            out[f"barrier_share_{j}"] = barrier_share(a, b, after)
            out[f"barrier_share_{j}_run"] = barrier_share(a, b)
            out[f"peak_barrier_term_{j}"] = float(np.max(np.abs(b)))
    return out


def _names(rec: object) -> set[str]:
    names = getattr(rec, "names", None)
    if names is not None:
        return set(names) | {k for k, v in ALIASES.items() if v in names}
    if isinstance(rec, dict):
        return set(rec)
    return set(getattr(rec, "data", {}).keys())
