"""Instructions per call of the planner's ``QuinticTrajectory.evaluate``, interpreted and
compiled (``emla_controller_fmu/quintic_eval.py``, ``planner.evaluation_module``).

The short scenario's waypoints evaluated at 1 ms steps from t = 0, as the trajectory FMU
calls it, under callgrind (one OpenBLAS thread, ``benchmarks/_callgrind.py``) for two
numbers of calls, differenced: the call alone, without the start-up.

    python benchmarks/bench_planner.py [--calls 2000,22000]
"""

from __future__ import annotations

import argparse
import sys

import _callgrind  # benchmarks/_callgrind.py

WAYPOINTS = "0:0.05; 5:0.05; 17:0.25; 20:0.25"  # scenarios/short.toml


def child(calls: int) -> None:
    import os

    from emla_controller_fmu.planner import QuinticTrajectory, parse_waypoints

    if os.environ.get("EMLA_COSIM_PLANNER") == "compiled":
        from fmu_build.compiled import activate

        activate("emla_controller_fmu")  # the compiled module, from the build's cache

    evaluate = QuinticTrajectory(parse_waypoints(WAYPOINTS)).evaluate
    for k in range(calls):
        evaluate(k * 1e-3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--calls", default="2000,22000", help="the two numbers of calls")
    args = ap.parse_args()
    if args.steps is not None:
        return child(args.steps)
    why = _callgrind.available()
    if why:
        raise SystemExit(f"instructions per call: cannot measure ({why})")
    from emla_controller_fmu.planner import EVALUATION_ENV
    from fmu_build.compiled import activate

    short, long = (int(s) for s in args.calls.split(","))
    forms = ["interpreted"] + (["compiled"] if activate("emla_controller_fmu") else [])
    for form in forms:
        ir = _callgrind.per_step([__file__], "--steps", short, long, env={EVALUATION_ENV: form})
        print(f"QuinticTrajectory.evaluate, {form}: {ir:7.0f} instructions per call", flush=True)


if __name__ == "__main__":
    sys.exit(main())
