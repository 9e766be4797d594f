"""Plots of a closed-loop experiment (matplotlib, Agg backend; PNG files).

Every figure of ``plot_experiment`` has one row per signal group and four columns: the
whole run (a min/max envelope where the run has more points than the panel has pixels,
so 1 kHz noise shows as a band, not as ink), and three zooms at full resolution: the start
(0-5 s), the load step (5 s either side of the first change of F_L; 160-170 s in the paper
scenario) and one stroke (the first motion of the reference after the start, 0.5 s either
side).  A zoom whose window is not in the run is left out.  Limit lines (the current,
torque and voltage limits, the safety bounds rho_j) are drawn where they are within a
quarter of the panel's data range; a limit further out is named in the panel's corner
instead ("+-86.6 A limit: off scale"), so it never squashes the signal.  Legends are
outside the data, below the panels.  ``window=(t0, t1)`` (``emla-cosim plot --window``)
draws only that window, at full resolution.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.base.fsio import check_output_dir, save_figure
from cosim.results.metrics import Window, barrier_terms, theta_used
from cosim.results.recording import FloatArray, Recording
from cosim.results.styles import file_part, motor_voltage, plain, styles

if TYPE_CHECKING:  # matplotlib is imported only when plotting (``_plt``)
    from types import ModuleType

    from matplotlib.artist import Artist
    from matplotlib.axes import Axes


#: points above which the whole-run panel draws a min/max envelope instead of the samples
ENVELOPE_ABOVE = 6000


ENVELOPE_BINS = 1500


START_WINDOW = (0.0, 5.0)


#: the paper's load step is at 165 s; where F_L does not change the zoom is 160-170 s
LOAD_WINDOW = (160.0, 170.0)


#: a limit line is drawn when it is within this share of the data range beyond the data
LIMIT_REACH = 0.25


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _in_run(t: FloatArray, win: Window | None) -> bool:
    return win is not None and len(t) > 1 and win[0] < t[-1] and win[1] > t[0]


def zoom_windows(rec: Recording) -> dict[str, Window]:
    """{name: (t0, t1)} of the zoom panels of a recording (``start``, ``load step``,
    ``stroke``); windows outside the run are left out."""
    t = rec["time"]
    out: dict[str, Window] = {}
    if _in_run(t, START_WINDOW):
        out["start"] = START_WINDOW
    load = LOAD_WINDOW
    if "F_L" in rec:
        f = rec["F_L"]
        span = float(np.max(np.abs(f))) if len(f) else 0.0
        if span > 0:
            moved = np.flatnonzero(np.abs(f - f[0]) > 1e-6 * span)
            if moved.size:  # 5 s either side of the whole second the change starts in
                ts = float(np.floor(t[moved[0]]))
                load = (ts - 5.0, ts + 5.0)
    if "F_L" in rec and _in_run(t, load):
        out["load step"] = load
    if "v_ref" in rec:
        v = np.abs(rec["v_ref"])
        after = t >= START_WINDOW[1]
        moving = np.flatnonzero((v > 1e-9) & after)
        if moving.size:
            k0 = moving[0]
            rest = np.flatnonzero((v <= 1e-9) & (np.arange(len(t)) > k0))
            k1 = rest[0] if rest.size else len(t) - 1
            # 0.5 s either side, on a 0.5 s grid
            out["stroke"] = (
                max(float(np.floor(t[k0] * 2) / 2) - 0.5, float(t[0])),
                min(float(np.ceil(t[k1] * 2) / 2) + 0.5, float(t[-1])),
            )
    return out


def _envelope(
    t: FloatArray, y: FloatArray, bins: int = ENVELOPE_BINS
) -> tuple[FloatArray, FloatArray, FloatArray]:
    n = len(t) // bins * bins
    tb = t[:n].reshape(bins, -1)
    yb = y[:n].reshape(bins, -1)
    return tb[:, 0], yb.min(axis=1), yb.max(axis=1)


def _trace(
    ax: Axes,
    t: FloatArray,
    y: FloatArray,
    *,
    color: str | None = None,
    label: str | None = None,
    lw: float = 0.7,
    ls: str = "-",
    alpha: float = 1.0,
    overview: bool = False,
) -> None:
    label = None if label is None else plain(label)  # names of a user's system: no mathtext
    if overview and len(t) > ENVELOPE_ABOVE and ls == "-":
        tb, lo, hi = _envelope(np.asarray(t), np.asarray(y))
        ax.fill_between(
            tb, lo, hi, facecolor=color, edgecolor=color, alpha=0.5 * alpha, lw=0.6, label=label
        )
        return
    ax.plot(t, y, color=color, lw=lw, ls=ls, alpha=alpha, label=label)


def _limits(ax: Axes, values: Sequence[float], unit: str, name: str) -> None:
    """Lines at ``values`` where they are near the data; else a note in the corner."""
    lo, hi = ax.get_ylim()
    reach = LIMIT_REACH * (hi - lo)
    off = []
    for v in values:
        if lo - reach <= v <= hi + reach:
            ax.axhline(v, color="r", ls=":", lw=1)
            lo, hi = min(lo, v), max(hi, v)
        else:
            off.append(v)
    ax.set_ylim(lo, hi)
    if off:
        if len(off) == 2 and off[0] == -off[1]:
            text = f"+-{abs(off[0]):g}"
        else:
            text = ", ".join(f"{v:+g}" for v in off)
        ax.text(
            0.01,
            0.97,
            f"{name} {text} {unit}: off scale".replace("  ", " "),
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=7,
            color="r",
        )


class _Figure:
    """Rows of panels: the whole run (or the window) and the zoom columns."""

    def __init__(
        self,
        plt: ModuleType,
        rows: int,
        title: str,
        zooms: dict[str, Window],
        window: Window | None,
        height: float = 2.3,
    ) -> None:
        self.window = window
        self.zooms = {} if window is not None else zooms
        ncols = 1 + len(self.zooms)
        ratios = [3] + [1] * len(self.zooms)
        self.fig, axes = plt.subplots(
            rows,
            ncols,
            figsize=(4.2 + 2.6 * ncols, height * rows + 1.2),
            squeeze=False,
            layout="constrained",
            gridspec_kw={"width_ratios": ratios},
        )
        self.axes = axes
        self.fig.suptitle(plain(title))
        cols = ["whole run" if window is None else f"{window[0]:g}-{window[1]:g} s"]
        cols += [f"{name}: {a:g}-{b:g} s" for name, (a, b) in self.zooms.items()]
        for j, c in enumerate(cols):
            axes[0, j].set_title(c, fontsize=9)
        for j in range(ncols):
            axes[-1, j].set_xlabel("time [s]")

    def panels(self, row: int) -> list[tuple[Axes, Window | None, bool]]:
        """(axis, window or None, overview?) of a row."""
        out = [(self.axes[row, 0], self.window, self.window is None)]
        for j, win in enumerate(self.zooms.values(), start=1):
            out.append((self.axes[row, j], win, False))
        return out

    def plot(self, row: int, t: FloatArray, y: FloatArray, **kw: Any) -> None:
        """``y(t)`` in every panel of ``row`` (the label once: in the whole-run panel)."""
        for k, (ax, win, overview) in enumerate(self.panels(row)):
            kw_ = kw if k == 0 else {**kw, "label": None}
            if win is None:
                _trace(ax, t, y, overview=overview, **kw_)
            else:
                m = (t >= win[0]) & (t <= win[1])
                _trace(ax, t[m], y[m], **kw_)
                ax.set_xlim(*win)

    def limits(self, row: int, values: Sequence[float], unit: str, name: str) -> None:
        for ax, _, _ in self.panels(row):
            _limits(ax, values, unit, name)

    def ylabel(self, row: int, text: str) -> None:
        self.axes[row, 0].set_ylabel(plain(text))

    def legend(self, ncol: int = 4) -> None:
        handles: list[Artist] = []
        labels: list[str] = []
        for ax in self.axes[:, 0]:
            for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        if handles:
            self.fig.legend(
                handles, labels, loc="outside lower center", ncol=ncol, fontsize=8, frameon=False
            )


def plot_experiment(
    recs: Mapping[str, Recording],
    out_dir: Path,
    *,
    rho: Sequence[float] = (0.010, 0.05, 60.0, 20.0),
    limits: Mapping[str, float] | None = None,
    prefix: str = "paper",
    drs_blf: Mapping[str, float] | None = None,
    window: Sequence[float] | None = None,
) -> list[Path]:
    """recs: {label: Recording}.  Writes one PNG per figure group, returns the paths.

    Figures are made of what was recorded: the load figure only when the recordings have a
    load channel (``F_L``); the barrier figure only with the DRS-BLF's parameters
    (``drs_blf``) and a DRS-BLF recording with theta_hat_j.  ``window`` = (t0, t1): only
    that part of the run, no zoom panels.  Each PNG is written atomically (``cosim.base.fsio``).
    """
    if not recs:
        raise ValueError("plot_experiment: no recordings to plot")
    if window is not None:
        t0w, t1w = (float(v) for v in window)
        if not (np.isfinite(t0w) and np.isfinite(t1w) and t1w > t0w):
            raise ValueError(f"window={window!r}: expected T0 < T1, both finite")
        window = (t0w, t1w)
    plt = _plt()
    limits = limits or {"tau": 98.0, "u_q": 300.0, "u_d": 75.0, "u_max": 310.0, "i": 86.6}
    out_dir = check_output_dir(out_dir)
    paths: list[Path] = []
    any_rec = next(iter(recs.values()))
    t0 = any_rec["time"]
    if window is not None and not _in_run(t0, window):
        raise ValueError(
            f"window {window[0]:g}:{window[1]:g} s is outside the run ({t0[0]:g}-{t0[-1]:g} s)"
        )
    zooms = zoom_windows(any_rec)
    st = styles(recs)

    def figure(rows: int, title: str, height: float = 2.3) -> _Figure:
        return _Figure(plt, rows, title, zooms, window, height)

    def save(f: _Figure, name: str, ncol: int = 4) -> None:
        f.legend(ncol)
        p = out_dir / f"{prefix}_{name}.png"
        save_figure(f.fig, p, dpi=100)
        plt.close(f.fig)
        paths.append(p)

    # 1. position and velocity tracking
    f = figure(2, "Position and velocity tracking (paper Figs. 7-8)")
    f.plot(0, t0, any_rec["x_ref"] * 1e3, color="k", ls="--", lw=1, label="reference")
    f.plot(1, t0, any_rec["v_ref"] * 1e3, color="k", ls="--", lw=1)
    for lab, r in recs.items():
        f.plot(0, r["time"], r["x"] * 1e3, **st[lab], lw=0.8, label=lab)
        f.plot(1, r["time"], r["v"] * 1e3, **st[lab], lw=0.6)
    f.ylabel(0, "position x [mm]")
    f.ylabel(1, "velocity v [mm/s]")
    save(f, "tracking")

    # 2. errors against the user's bounds
    f = figure(4, "Subsystem errors against the safety bounds rho_j (dotted)", 2.0)
    units = ["e1 = x - x_ref [mm]", "e2 [mm/s]", "e3 = i_q - i_q* [A]", "e4 = i_d [A]"]
    scale = [1e3, 1e3, 1.0, 1.0]
    for j in range(4):
        for lab, r in recs.items():
            if f"e_{j + 1}" in r:
                f.plot(
                    j,
                    r["time"],
                    r[f"e_{j + 1}"] * scale[j],
                    color=st[lab]["color"],
                    lw=0.6,
                    label=lab,
                )
        f.limits(
            j,
            (rho[j] * scale[j], -rho[j] * scale[j]),
            units[j].rpartition("[")[2][:-1],
            f"rho_{j + 1}",
        )
        f.ylabel(j, units[j])
    save(f, "errors")

    # 3. torque
    f = figure(1, f"Motor torque (paper Fig. 6c); dotted: the +-{limits['tau']:g} N m limit", 3.0)
    for lab, r in recs.items():
        if "tau_ref" in r:
            f.plot(
                0, r["time"], r["tau_ref"], color=st[lab]["color"], lw=0.6, label=f"{lab} command"
            )
        f.plot(
            0,
            r["time"],
            r["tau_m"],
            color=st[lab]["color"],
            lw=0.8,
            alpha=0.6,
            ls="--",
            label=f"{lab} air-gap torque",
        )
    f.limits(0, (limits["tau"], -limits["tau"]), "N m", "torque")
    f.ylabel(0, "torque [N m]")
    save(f, "torque")

    # 4. currents and voltages against their limits
    f = figure(
        3, "Currents and voltages against their limits (dotted, or named when off scale)", 2.1
    )
    for lab, r in recs.items():
        f.plot(0, r["time"], r["i_q"], **st[lab], lw=0.6, label=f"{lab}")
        f.plot(1, r["time"], r["i_d"], **st[lab], lw=0.6)
        u = motor_voltage(r)
        if u is not None:
            f.plot(2, r["time"], u, **st[lab], lw=0.6)
    f.limits(0, (limits["i"], -limits["i"]), "A", "current")
    f.limits(1, (limits["i"], -limits["i"]), "A", "current")
    f.limits(2, (limits["u_max"],), "V", "inverter")
    f.ylabel(0, "i_q [A]")
    f.ylabel(1, "i_d [A]")
    f.ylabel(2, "|u_dq| at the motor [V]")
    save(f, "electrical")

    # 5. the barrier at work: the DRS-BLF's position and velocity commands split into their
    # epsilon and barrier/adaptive parts (docs/metrics.md, "Barrier share"), and |e_j|/rho_j
    # of every controller
    drs = recs.get("DRS-BLF")
    if drs_blf is not None and drs is not None and "theta_hat_1" in drs:
        f = figure(
            3, f"DRS-BLF commands: proportional and barrier parts; rho_1 = {rho[0] * 1e3:g} mm", 2.1
        )
        for j, unit in ((1, "u1 parts [mm/s]"), (2, "u2 parts [N m]")):
            a, b = barrier_terms(
                drs[f"e_{j}"],
                theta_used(drs, j, drs_blf[f"theta0_{j}"]),
                rho=rho[j - 1],
                epsilon=drs_blf[f"epsilon_{j}"],
                zeta=drs_blf[f"zeta_{j}"],
                margin=drs_blf.get("barrier_margin", 0.01),
            )
            sc = 1e3 if j == 1 else 1.0
            f.plot(
                j - 1,
                drs["time"],
                -a * sc,
                lw=0.6,
                color="tab:gray",
                label="-eps_j e_j / 2" if j == 1 else None,
            )
            f.plot(
                j - 1,
                drs["time"],
                -b * sc,
                lw=0.8,
                color="tab:blue",
                label="-zeta_j theta_j phi_j / 2 (barrier)" if j == 1 else None,
            )
            f.ylabel(j - 1, unit)
        for lab, r in recs.items():
            f.plot(
                2,
                r["time"],
                np.abs(r["e_1"]) / rho[0],
                color=st[lab]["color"],
                lw=0.6,
                label=f"{lab} |e1|/rho1",
            )
        f.limits(2, (1.0,), "", "bound")
        f.ylabel(2, "|x - x_ref| / rho_1")
        save(f, "barrier")

    # 6. load force: only when a load was injected (a scenario without [load], or with
    # kind = "none", records no F_L channel and gets no load figure)
    if "F_L" not in any_rec:
        return paths
    f = figure(1, "Load force of the external actuator (paper Fig. 6b), positive inward", 2.6)
    f.plot(0, t0, any_rec["F_L"] / 1e3, color="k", lw=1, label="F_L")
    f.ylabel(0, "load F_L [kN]")
    save(f, "load")
    return paths


def plot_signals(rec: Recording, out_dir: Path, *, prefix: str, per_figure: int = 6) -> list[Path]:
    """Every recorded channel against time, one PNG per component
    (``<prefix>_signals_<component>.png``, numbered when it has more than ``per_figure``
    channels): the plots of a run of any system (``emla-cosim run SYSTEM.ssp``)."""
    plt = _plt()
    out_dir = check_output_dir(out_dir)
    t = rec["time"]
    groups: dict[str, list[str]] = {}
    for name in rec.names:
        if name == "time":
            continue
        comp, _, var = name.partition(".")
        groups.setdefault(comp, []).append(name)
    units = rec.meta.get("units", {})
    paths: list[Path] = []
    for comp, names in groups.items():
        chunks = [names[i : i + per_figure] for i in range(0, len(names), per_figure)]
        for k, chunk in enumerate(chunks):
            fig, ax = plt.subplots(
                len(chunk), 1, figsize=(11, 1.9 * len(chunk) + 0.8), sharex=True, squeeze=False
            )
            for a, name in zip(ax[:, 0], chunk, strict=True):
                a.plot(t, rec[name], lw=0.8)
                unit = units.get(name)
                a.set_ylabel(plain(name.partition(".")[2] + (f" [{unit}]" if unit else "")))
            ax[-1, 0].set_xlabel("time [s]")
            part = f" ({k + 1}/{len(chunks)})" if len(chunks) > 1 else ""
            ax[0, 0].set_title(plain(f"{comp}: recorded outputs{part}"))
            p = out_dir / (
                f"{prefix}_signals_{file_part(comp)}"
                + (f"_{k + 1}" if len(chunks) > 1 else "")
                + ".png"
            )
            fig.tight_layout()
            save_figure(fig, p, dpi=100)
            plt.close(fig)
            paths.append(p)
    return paths
