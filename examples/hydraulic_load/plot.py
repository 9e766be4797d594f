"""The plot of docs/hydraulic-load.md: the hydraulic scenario run for both controllers.

    python examples/hydraulic_load/plot.py [--out docs/results/hydraulic_load.png]

builds the FMU into build/hydraulic/ if it is missing (build.py), runs
examples/hydraulic_load/hydraulic.toml through the master for the DRS-BLF and the PID
(our FMUs from build/fmus/, built when missing), prints the load figures it shows, and
writes one PNG: the cylinder's force on the rod, the chamber and valve pressures, the rod
and the reference, and the position error against rho_1.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "hydraulic_load.png")
    ap.add_argument("--fmu-dir", type=Path, default=REPO / "build" / "fmus")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    fmu = REPO / "build" / "hydraulic" / "HydraulicLoad.fmu"
    if not fmu.is_file():
        spec = importlib.util.spec_from_file_location("hydraulic_build", HERE / "build.py")
        build = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(build)
        build.build(fmu.parent)
    from cosim.base.fsio import save_figure
    from cosim.experiment.runner import ensure_fmus, rho_of, run_scenario
    from cosim.experiment.scenario import load_scenario
    from cosim.results.plots import _plt
    from cosim.results.styles import styles
    from emla_spec.registry import LABELS

    scn = load_scenario(HERE / "hydraulic.toml")
    results = run_scenario(scn, ensure_fmus(args.fmu_dir, quiet=True), progress=False)
    rho1 = rho_of(scn)[0]
    plt = _plt()
    fig, ax = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    colors = styles(results)
    for c, (rec, figs, failed) in results.items():
        lab, col = LABELS[c], colors[c]["color"]
        t = rec["time"]
        f = rec["load.F_L"]
        loaded = t >= 12.0
        print(
            f"{lab}: F_L after 12 s {f[loaded].min() / 1e3:.3f} .. "
            f"{f[loaded].max() / 1e3:.3f} kN (mean {f[loaded].mean() / 1e3:.3f}); before "
            f"10 s at most {f[t < 10.0].max():.0f} N; chamber pressure at most "
            f"{rec['load.p'].max() / 1e6:.3f} MPa; RMS e1 {figs['position_error'] * 1e3:.3f}"
            f" mm, max |e1| {figs['max_abs_e1'] * 1e3:.3f} mm; criteria "
            + ("passed" if not failed else "FAILED: " + "; ".join(failed))
        )
        ax[0].plot(t, f / 1e3, color=col, lw=0.8, label=lab)
        ax[1].plot(t, rec["load.p"] / 1e6, color=col, lw=0.8, label=f"{lab}: chamber p")
        ax[2].plot(t, rec["x"] * 1e3, color=col, lw=0.8, label=f"{lab}: rod x")
        ax[3].plot(t, (rec["x"] - rec["x_ref"]) * 1e3, color=col, lw=0.6, label=lab)
    # the same scenario with the master's table load (the same 1 s ramp to 25 kN) instead
    # of the cylinder: what the hydraulics change
    import dataclasses

    from cosim.system.schedules import TableLoad

    table = dataclasses.replace(scn, components={}, load=TableLoad([(10.0, 0.0), (11.0, 25000.0)]))
    for c, (_, figs, _) in run_scenario(table, args.fmu_dir, progress=False).items():
        ours = results[c][1]
        print(
            f"{LABELS[c]} with the table load instead: RMS e1 "
            f"{figs['position_error'] * 1e3:.3f} mm (cylinder {ours['position_error'] * 1e3:.3f}"
            f"), RMS e2 {figs['velocity_error'] * 1e3:.3f} mm/s (cylinder "
            f"{ours['velocity_error'] * 1e3:.3f}), torque effort {figs['torque_effort']:.3f} "
            f"N m (cylinder {ours['torque_effort']:.3f})"
        )
    rec = next(iter(results.values()))[0]
    t = rec["time"]
    ax[1].plot(t, rec["load.p_s"] / 1e6, "k--", lw=1, label="valve supply p_s")
    ax[2].plot(t, rec["x_ref"] * 1e3, "k--", lw=1, label="reference")
    for s in (1, -1):
        ax[3].axhline(s * rho1 * 1e3, color="r", ls=":", lw=1, label="rho_1" if s == 1 else None)
    ax[0].set_ylabel("F_L on the rod [kN]")
    ax[1].set_ylabel("pressure [MPa]")
    ax[2].set_ylabel("position [mm]")
    ax[3].set_ylabel("e1 = x - x_ref [mm]")
    ax[3].set_xlabel("time [s]")
    ax[3].set_ylim(-1.2 * rho1 * 1e3, 1.2 * rho1 * 1e3)
    for a in ax:
        a.legend(loc="upper left", ncol=3, fontsize=8)
    ax[0].set_title(
        "HydraulicLoad FMU (C) against the EMLA: examples/hydraulic_load/hydraulic.toml"
    )
    fig.tight_layout()
    save_figure(fig, args.out, dpi=100)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
