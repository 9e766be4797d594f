"""Speed of the closed loop as one FMU (``emla-cosim export-fmu``) in fmpy, against the same
FMUs run separately: by fmpy's SSP runner (the archive of ``emla-cosim export-ssp``) and by
our master (``emla-cosim run``'s loop).

For each interface, ``--repeat`` rounds, alternating the three, of scenarios/short.toml's
DRS-BLF loop for ``--seconds`` of simulated time (default: its 20 s):
  1. ``fmpy.simulate_fmu`` on the container, every step recorded, every output;
  2. ``fmpy.ssp.simulate_ssp`` on the exported SSP (fmpy steps the four FMUs itself);
  3. ``cosim.engine.master.Master`` on the same system (compiled loop where built).
Prints the best wall time of each, its real-time factor and the ratios.  The machine is
shared: compare the figures of one run, not across runs.

    python benchmarks/bench_container.py [--seconds 20] [--repeat 3] [--interface voltage]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from functools import partial
from pathlib import Path

from cosim.engine.master import Master
from cosim.experiment.runner import ensure_fmus
from cosim.experiment.scenario import load_scenario
from cosim.ssp.container import export_fmu
from cosim.ssp.export import export_ssp, ssp_system

REPO = Path(__file__).resolve().parents[1]
SHORT = REPO / "scenarios" / "short.toml"


def _container(fmu: Path, stop: float, h: float) -> None:
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(str(fmu))
    outs = [v.name for v in md.modelVariables if v.causality == "output"]
    simulate_fmu(
        str(fmu),
        stop_time=stop,
        step_size=h,
        output_interval=h,
        output=outs,
        logger=lambda *a: None,  # the runtime library's three lines, not printed each round
    )


def _ssp(ssp: Path, stop: float, h: float) -> None:
    from fmpy.ssp.simulation import simulate_ssp

    simulate_ssp(str(ssp), stop_time=stop, step_size=h)


def _master(system, stop: float) -> None:
    with Master(system) as m:
        m.run(stop)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--interface", choices=("voltage", "torque"), action="append")
    ap.add_argument("--fmu-dir", type=Path, default=REPO / "build" / "fmus")
    args = ap.parse_args()
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    for itf in args.interface or ["voltage", "torque"]:
        scn = load_scenario(SHORT, interface=itf)
        if args.seconds:
            scn = dataclasses.replace(scn, duration=args.seconds)
        stop, h = scn.duration, scn.step_size
        with tempfile.TemporaryDirectory() as tmp:
            fmu = export_fmu(scn, "drs-blf", fmu_dir, Path(tmp) / "loop.fmu")
            ssp = export_ssp(scn, "drs-blf", fmu_dir, Path(tmp) / "loop.ssp")
            system = ssp_system(scn, "drs-blf", fmu_dir)
            runs = {
                "container in fmpy (simulate_fmu)": partial(_container, fmu, stop, h),
                "separate FMUs, fmpy's simulate_ssp": partial(_ssp, ssp, stop, h),
                "separate FMUs, our master": partial(_master, system, stop),
            }
            best = {k: float("inf") for k in runs}
            for _ in range(args.repeat):
                for k, run in runs.items():
                    t0 = time.perf_counter()
                    run()
                    best[k] = min(best[k], time.perf_counter() - t0)
        print(f"{itf} interface, DRS-BLF, {stop:g} s at {h:g} s (best of {args.repeat}):")
        c = best["container in fmpy (simulate_fmu)"]
        for k, t in best.items():
            ratio = "" if t == c else f"  ({t / c:.2f}x the container's time)"
            print(f"  {k:<38} {t:7.2f} s  {stop / t:6.1f}x real time{ratio}")


if __name__ == "__main__":
    main()
