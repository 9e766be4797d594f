"""What the supervised child process (cosim.engine.isolation) costs per step on our own FMUs.

    python benchmarks/bench_isolation.py [--scenario scenarios/short.toml] [--repeats 3]
                                         [--controller pid] [--fmu-dir build/fmus]

Runs the scenario's closed loop (trajectory, controller, plant: our pythonfmu FMUs) in
this process and in the supervised child (``Supervision(isolate=True)``: fork, FMI calls
marked in shared memory, rows streamed into a mapped file), alternately, ``--repeats``
times each, and prints the best wall time per step of each and the difference.  Above
about 3 %, our own scenarios stay in-process by default (a user's FMU is always isolated).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cosim.engine.isolation import run_master
from cosim.engine.master import Master
from cosim.engine.supervision import Supervision
from cosim.experiment.runner import ensure_fmus, record_channels
from cosim.experiment.scenario import load_scenario


def once(scn, controller, fmu_dir, isolate: bool) -> float:
    system = scn.system(fmu_dir, controller)
    with Master(
        system, record=record_channels(controller, scn.interface), record_every=scn.record_every
    ) as m:
        t0 = time.perf_counter()
        run_master(m, scn.duration, foreign=False, supervision=Supervision(isolate=isolate))
        return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=Path("scenarios") / "short.toml")
    ap.add_argument("--controller", default="pid")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fmu-dir", type=Path, default=Path("build") / "fmus")
    args = ap.parse_args(argv)
    fmu_dir = ensure_fmus(args.fmu_dir)
    scn = load_scenario(args.scenario)
    n = round(scn.duration / scn.step_size)
    best = {False: float("inf"), True: float("inf")}
    for _ in range(args.repeats):
        for iso in (True, False):
            best[iso] = min(best[iso], once(scn, args.controller, fmu_dir, iso))
    per = {k: 1e6 * v / n for k, v in best.items()}
    print(f"{scn.name} [{args.controller}], {n} steps, best of {args.repeats}:")
    print(f"  in-process   {per[False]:8.2f} us/step")
    print(f"  isolated     {per[True]:8.2f} us/step")
    print(
        f"  cost         {per[True] - per[False]:+8.2f} us/step "
        f"({100 * (per[True] / per[False] - 1):+.1f} %; target <= 3 % to isolate by "
        "default)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
