"""Cost per step of the HydraulicLoad FMU (plain C) in the closed loop, against the loop
with the master's load schedule.

Runs, alternating, ``--repeat`` rounds of ``--seconds`` of simulated time each:
  1. examples/hydraulic_load/hydraulic.toml's PID loop (trajectory, PID, HydraulicLoad,
     plant: three pythonfmu FMUs and the C FMU, one input and five outputs more);
  2. the same scenario with the load as the master's table (the same 1 s ramp), i.e.
     scenarios/short.toml's loop;
  3. the HydraulicLoad FMU alone through the master (its own doStep, RK4 sub-steps).
Prints microseconds per step of each and the best round.  The machine is shared: compare
figures of one run, not across runs.

    python benchmarks/bench_hydraulic.py [--seconds 5] [--repeat 3] [--fmu-dir build/fmus]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import time
from pathlib import Path

from cosim.engine.master import Master
from cosim.experiment.runner import ensure_fmus
from cosim.experiment.scenario import load_scenario
from cosim.system.description import Component, SystemDescription
from cosim.system.schedules import TableLoad

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "hydraulic_load"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fmu-dir", type=Path, default=REPO / "build" / "fmus")
    args = ap.parse_args()
    fmu = REPO / "build" / "hydraulic" / "HydraulicLoad.fmu"
    if not fmu.is_file():
        spec = importlib.util.spec_from_file_location("hydraulic_build", EXAMPLE / "build.py")
        build = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(build)
        build.build(fmu.parent)
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    scn = load_scenario(EXAMPLE / "hydraulic.toml")
    table = dataclasses.replace(scn, components={}, load=TableLoad([(10.0, 0.0), (11.0, 25000.0)]))
    systems = {
        "PID loop, HydraulicLoad FMU": scn.system(fmu_dir, "pid"),
        "PID loop, load table": table.system(fmu_dir, "pid"),
        "HydraulicLoad FMU alone": SystemDescription([Component("load", fmu)], []),
    }
    n = round(args.seconds * 1000)
    best = {}
    for r in range(args.repeat):
        for name, system in systems.items():
            with Master(system) as m:
                t0 = time.perf_counter()
                m.run(args.seconds)
                us = (time.perf_counter() - t0) / n * 1e6
            best[name] = min(best.get(name, us), us)
            print(f"round {r + 1}: {name}: {us:.1f} us per step")
    print("best:", "; ".join(f"{k} {v:.1f} us/step" for k, v in best.items()))


if __name__ == "__main__":
    main()
