"""Plots of a closed-loop experiment (matplotlib, Agg backend; PNG files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .fsio import check_output_dir, save_figure

COLORS = {"DRS-BLF": "tab:blue", "PID": "tab:orange"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_experiment(recs: dict, out_dir: Path, *, rho=(0.010, 0.05, 60.0, 20.0),
                    limits=None, prefix: str = "paper", drs_blf=None) -> list[Path]:
    """recs: {label: Recording}.  Writes one PNG per figure group, returns the paths.

    Figures are made of what was recorded: the load figure only when the recordings have a
    load channel (``F_L``); the barrier figure only with the DRS-BLF's parameters
    (``drs_blf``) and a DRS-BLF recording with theta_hat_j.  Each PNG is written atomically
    (``cosim.fsio``).
    """
    if not recs:
        raise ValueError("plot_experiment: no recordings to plot")
    plt = _plt()
    limits = limits or {"tau": 98.0, "u_q": 300.0, "u_d": 75.0, "u_max": 310.0, "i": 86.6}
    out_dir = check_output_dir(out_dir)
    paths = []

    def save(fig, name):
        p = out_dir / f"{prefix}_{name}.png"
        fig.tight_layout()
        save_figure(fig, p, dpi=110)
        plt.close(fig)
        paths.append(p)

    any_rec = next(iter(recs.values()))
    t0 = any_rec["time"]

    # 1. position and velocity tracking
    fig, ax = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    ax[0].plot(t0, any_rec["x_ref"] * 1e3, "k--", lw=1, label="reference")
    ax[1].plot(t0, any_rec["v_ref"] * 1e3, "k--", lw=1, label="reference")
    for lab, r in recs.items():
        ax[0].plot(r["time"], r["x"] * 1e3, color=COLORS.get(lab), lw=0.8, label=lab)
        ax[1].plot(r["time"], r["v"] * 1e3, color=COLORS.get(lab), lw=0.6, label=lab)
    ax[0].set_ylabel("position x [mm]")
    ax[1].set_ylabel("velocity v [mm/s]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend(loc="upper right")
    ax[0].set_title("Position and velocity tracking (paper Figs. 7-8)")
    save(fig, "tracking")

    # 2. errors against the user's bounds
    fig, ax = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    units = ["e1 = x - x_ref [mm]", "e2 [mm/s]", "e3 = i_q - i_q* [A]", "e4 = i_d [A]"]
    scale = [1e3, 1e3, 1.0, 1.0]
    for j in range(4):
        for lab, r in recs.items():
            ax[j].plot(r["time"], r[f"e_{j + 1}"] * scale[j], color=COLORS.get(lab), lw=0.6,
                       label=lab)
        for s in (1, -1):
            ax[j].axhline(s * rho[j] * scale[j], color="r", ls=":", lw=1,
                          label=f"rho_{j + 1}" if s == 1 else None)
        ax[j].set_ylabel(units[j])
    ax[0].legend(loc="upper right", ncol=3)
    ax[0].set_title("Subsystem errors against the safety bounds rho_j")
    ax[-1].set_xlabel("time [s]")
    save(fig, "errors")

    # 3. torque
    fig, ax = plt.subplots(figsize=(11, 4))
    for lab, r in recs.items():
        ax.plot(r["time"], r["tau_ref"], color=COLORS.get(lab), lw=0.6, label=f"{lab} command")
        ax.plot(r["time"], r["tau_m"], color=COLORS.get(lab), lw=0.6, alpha=0.5, ls="--",
                label=f"{lab} air-gap torque")
    for s in (1, -1):
        ax.axhline(s * limits["tau"], color="r", ls=":", lw=1)
    ax.set_ylabel("torque [N m]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper left", ncol=2)
    ax.set_title("Motor torque (paper Fig. 6c); dotted: +-98 N m limit")
    save(fig, "torque")

    # 4. currents and voltages against their limits
    fig, ax = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    for lab, r in recs.items():
        ax[0].plot(r["time"], r["i_q"], color=COLORS.get(lab), lw=0.6, label=f"{lab} i_q")
        ax[0].plot(r["time"], r["i_d"], color=COLORS.get(lab), lw=0.6, alpha=0.5,
                   label=f"{lab} i_d")
        ax[1].plot(r["time"], np.hypot(r["u_q"], r["u_d"]), color=COLORS.get(lab), lw=0.6,
                   label=f"{lab} |u_dq|")
    for s in (1, -1):
        ax[0].axhline(s * limits["i"], color="r", ls=":", lw=1)
    ax[1].axhline(limits["u_max"], color="r", ls=":", lw=1, label="inverter limit")
    ax[0].set_ylabel("current [A]")
    ax[1].set_ylabel("voltage [V]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend(loc="upper left", ncol=4)
    ax[1].legend(loc="upper left", ncol=3)
    save(fig, "electrical")

    # 5. the barrier at work: the DRS-BLF's position and velocity commands split into their
    # epsilon and barrier/adaptive parts (docs/metrics.md, "Barrier share"), and |e_j|/rho_j
    # of every controller
    drs = recs.get("DRS-BLF")
    if drs_blf is not None and drs is not None and "theta_hat_1" in drs:
        from .metrics import barrier_terms, theta_used

        fig, ax = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
        for j, unit in ((1, "u1 parts [mm/s]"), (2, "u2 parts [N m]")):
            a, b = barrier_terms(drs[f"e_{j}"], theta_used(drs, j, drs_blf[f"theta0_{j}"]),
                                 rho=rho[j - 1], epsilon=drs_blf[f"epsilon_{j}"],
                                 zeta=drs_blf[f"zeta_{j}"],
                                 margin=drs_blf.get("barrier_margin", 0.01))
            sc = 1e3 if j == 1 else 1.0
            ax[j - 1].plot(drs["time"], -a * sc, lw=0.6, color="tab:gray",
                           label=f"-eps_{j} e_{j} / 2")
            ax[j - 1].plot(drs["time"], -b * sc, lw=0.8, color="tab:blue",
                           label=f"-zeta_{j} theta_{j} phi_{j} / 2 (barrier)")
            ax[j - 1].set_ylabel(unit)
            ax[j - 1].legend(loc="upper right", ncol=2)
        for lab, r in recs.items():
            ax[2].plot(r["time"], np.abs(r["e_1"]) / rho[0], color=COLORS.get(lab), lw=0.6,
                       label=f"{lab} |e1|/rho1")
        ax[2].axhline(1.0, color="r", ls=":", lw=1, label="bound")
        ax[2].set_ylabel("|x - x_ref| / rho_1")
        ax[2].set_xlabel("time [s]")
        ax[2].legend(loc="upper right", ncol=3)
        ax[0].set_title(f"DRS-BLF commands: proportional and barrier parts; rho_1 = "
                        f"{rho[0] * 1e3:g} mm")
        save(fig, "barrier")

    # 6. load force: only when a load was injected (a scenario without [load], or with
    # kind = "none", records no F_L channel and gets no load figure)
    if "F_L" not in any_rec:
        return paths
    fig, ax = plt.subplots(figsize=(11, 3))
    ax.plot(t0, any_rec["F_L"] / 1e3, "k", lw=1)
    ax.set_ylabel("load F_L [kN]")
    ax.set_xlabel("time [s]")
    ax.set_title("Load force of the external actuator (paper Fig. 6b), positive inward")
    save(fig, "load")
    return paths


def plot_signals(rec, out_dir: Path, *, prefix: str, per_figure: int = 6) -> list[Path]:
    """Every recorded channel against time, one PNG per component
    (``<prefix>_signals_<component>.png``, numbered when it has more than ``per_figure``
    channels): the plots of a run of any system (``emla-cosim run SYSTEM.ssp``)."""
    plt = _plt()
    out_dir = check_output_dir(out_dir)
    t = rec["time"]
    groups: dict = {}
    for name in rec.names:
        if name == "time":
            continue
        comp, _, var = name.partition(".")
        groups.setdefault(comp, []).append(name)
    units = rec.meta.get("units", {})
    paths = []
    for comp, names in groups.items():
        chunks = [names[i:i + per_figure] for i in range(0, len(names), per_figure)]
        for k, chunk in enumerate(chunks):
            fig, ax = plt.subplots(len(chunk), 1, figsize=(11, 1.9 * len(chunk) + 0.8),
                                   sharex=True, squeeze=False)
            for a, name in zip(ax[:, 0], chunk, strict=True):
                a.plot(t, rec[name], lw=0.8)
                unit = units.get(name)
                a.set_ylabel(name.partition(".")[2] + (f" [{unit}]" if unit else ""))
            ax[-1, 0].set_xlabel("time [s]")
            part = f" ({k + 1}/{len(chunks)})" if len(chunks) > 1 else ""
            ax[0, 0].set_title(f"{comp}: recorded outputs{part}")
            p = out_dir / (f"{prefix}_signals_{comp}"
                           + (f"_{k + 1}" if len(chunks) > 1 else "") + ".png")
            fig.tight_layout()
            save_figure(fig, p, dpi=100)
            plt.close(fig)
            paths.append(p)
    return paths
