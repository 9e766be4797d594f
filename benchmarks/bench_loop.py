"""Wall time per simulated 1 ms step of planner + DRS-BLF + plant in the direct loop.

All non-idealities on (flux harmonics, supply ripple + dead time + voltage noise,
18-bit quantization, measurement noise).  Prints the per-component split and, for the
chosen sub-step settings, the accuracy figure of tests/test_plant_reference.py.

    python benchmarks/bench_loop.py [--seconds 30] [--no-accuracy]
"""

from __future__ import annotations

import argparse
import platform
import time

from _reference import test_module  # benchmarks/_reference.py

from cosim.direct_loop import paper_loop, run_direct
from plant_model import EmlaParameters


def per_step(fn, n, repeat: int = 3):
    """Best of ``repeat`` timings after a short warm-up (the machine is shared)."""
    fn(min(n, 2000))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated time per figure")
    ap.add_argument("--no-accuracy", action="store_true", help="skip the Radau comparison")
    args = ap.parse_args()
    n = int(args.seconds * 1000)
    P = EmlaParameters()
    print(f"machine: {platform.machine()} {platform.processor() or ''} "
          f"python {platform.python_version()}")
    traj, ctrl, plant, load = paper_loop("drs-blf", plant_params=P)
    print("plant: adaptive RK4 sub-steps (fewest at rest / paper peak speed / 3000 rpm: "
          f"{plant.substeps_for(0.0)} / {plant.substeps_for(0.03125)} / "
          f"{plant.substeps_for(314.16 / plant.params.c_RL)}; more near the dead-time "
          "zone), all non-idealities on")

    def bare(n):
        plant.reset(x0=0.045)
        ctrl.reset()
        ev, cs, ps, ld = traj.evaluate, ctrl.step, plant.step, load
        for k in range(n):
            t = k * 1e-3
            xr, vr, _ = ev(t)
            uq, ud = cs(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d)
            ps(uq, ud, ld(t))

    def plant_only(n):
        ps = plant.step
        for _ in range(n):
            ps(20.0, 1.0, 1000.0)

    def ctrl_only(n):
        cs = ctrl.step
        for _ in range(n):
            cs(0.1, 0.01, 0.1001, 0.0101, 3.0, 0.1)

    def traj_only(n):
        ev = traj.evaluate
        for k in range(n):
            ev(k * 1e-3)

    loop = per_step(bare, n)

    def mean_substeps(n):
        plant.reset(x0=0.045)
        ctrl.reset()
        total = 0
        for k in range(n):
            t = k * 1e-3
            xr, vr, _ = traj.evaluate(t)
            plant.step(*ctrl.step(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d), load(t))
            total += plant.last_substeps
        return total / n

    rec = run_direct(*paper_loop("drs-blf", plant_params=P), duration=args.seconds)
    t0 = time.perf_counter()
    rec = run_direct(*paper_loop("drs-blf", plant_params=P), duration=args.seconds)
    recorded = (time.perf_counter() - t0) / rec.n_steps * 1e6
    print(f"direct loop, no recording:       {loop:6.1f} us/step  "
          f"({1000 / loop:5.1f}x real time)")
    print(f"direct loop, recording 26 ch.:   {recorded:6.1f} us/step")
    print(f"  RK4 sub-steps per step (mean):  {mean_substeps(n):6.2f}")
    print(f"  plant.step:                    {per_step(plant_only, n):6.1f} us")
    print(f"  DRS-BLF step:                  {per_step(ctrl_only, n):6.1f} us")
    print(f"  planner evaluate:              {per_step(traj_only, n):6.1f} us")
    print("targets: direct loop <= 25 us/step (no recording), plant.step <= 5 us")
    if not args.no_accuracy:
        tr = test_module("test_plant_reference")

        for name, steps, x0 in (("rated", 450, 0.05), ("loaded", 450, 0.15),
                                ("dither", 400, 0.1)):
            Pd = tr.deterministic(EmlaParameters())
            prof = tr.PROFILES[name]
            got, ref = tr.run_pair(Pd, prof, steps, x0=x0)
            ex, ei = tr.rel_errors(got, ref)
            print(f"accuracy vs Radau rtol 1e-10 ({name}): position {ex:.2e} rel "
                  f"(limit 1e-6), currents {ei:.2e} rel (limit 1e-4)")


if __name__ == "__main__":
    main()
