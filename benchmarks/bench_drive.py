"""Wall time of ``EmlaPlant.step`` with the torque interface (the servo drive's current loop
inside the step) against the voltage interface, interpreted, per 1 ms step.

All non-idealities on.  Three operating points: at rest, at the paper's peak speed
(31.25 mm/s) under a 5 kN load, and at 3000 rpm; the torque interface at its default
8 kHz and at 16 kHz.

    python benchmarks/bench_drive.py [--steps 5000]
"""

from __future__ import annotations

import argparse
import platform
import time

from plant_model import EmlaParameters, EmlaPlant


def per_step(fn, n, repeat: int = 3):
    """Best of ``repeat`` timings after a short warm-up (the machine is shared)."""
    fn(min(n, 500))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000, help="1 ms steps per figure")
    args = ap.parse_args()
    n = args.steps
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} "
        f"python {platform.python_version()}"
    )
    base = EmlaParameters()
    c = base.c_RL
    # (label, rod speed [m/s], load [N], torque [N m], its voltages u_q, u_d [V])
    points = (
        ("at rest", 0.0, 0.0, 0.5, 0.5, 0.0),
        ("31 mm/s, 5 kN", 0.03125, 5000.0, 1.6, 68.0, -2.0),
        ("3000 rpm", 314.16 / c, 0.0, 2.0, 176.0, -4.0),
    )
    print(
        f"{'operating point':16s} {'voltage':>9s} {'torque 8k':>10s} {'torque 16k':>11s}"
        "   (us per plant.step; ratio to the voltage interface)"
    )
    for label, v0, F, tau, uq, ud in points:
        figs = []
        for P, args_ in (
            (base, (uq, ud, F)),
            (base.with_(torque_interface=True), (0.0, 0.0, F, tau)),
            (base.with_(torque_interface=True, f_current=16000.0), (0.0, 0.0, F, tau)),
        ):
            plant = EmlaPlant(P, x0=0.5)

            def run(k, plant=plant, v0=v0, a=args_):
                plant.reset(x0=0.5, v0=v0)
                ps = plant.step
                for _ in range(k):
                    ps(*a)

            figs.append(per_step(run, n))
        print(
            f"{label:16s} {figs[0]:7.1f}   {figs[1]:7.1f} ({figs[1] / figs[0]:.1f}x)"
            f" {figs[2]:7.1f} ({figs[2] / figs[0]:.1f}x)"
        )
    print(
        "the torque interface runs N = step_size * f_current fast periods per step, "
        "each an RK4 advance of the same model and one PI sample"
    )


if __name__ == "__main__":
    main()
