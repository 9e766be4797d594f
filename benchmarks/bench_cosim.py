"""Real-time factor of the paper scenario through the FMU master, and the FMI ceiling.

Runs, in the same process and one after the other:
  1. the paper scenario (330 s at 1 kHz: QuinticTrajectory + DrsBlfController + EmlaPlant
     FMUs, load injected by the master, every step recorded), in the scenario's default
     loop (Jacobi: the drive's one-sample computation delay; ``--algorithm`` to change);
  2. two trivial pythonfmu FMUs (first-order lags, tests/fixtures/lag_fmu.py) exchanging
     two reals through the same master for the same number of steps: the FMI ceiling.
Prints both real-time factors and their ratio.  The machine is shared and its speed moves
by tens of percent from minute to minute: ``--repeat N`` runs N rounds (paper, then
trivial, each round) and reports the best round and the spread of the per-round ratio.

    python benchmarks/bench_cosim.py [--seconds 330] [--repeat 1] [--fmu-dir build/fmus]
                                     [--algorithm jacobi|gauss-seidel]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import fmu_build
from cosim.experiment import ensure_fmus
from cosim.master import Master
from cosim.scenario import load_scenario
from cosim.system import ALGORITHMS, Component, Connection, SystemDescription

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=330.0)
    ap.add_argument("--fmu-dir", type=Path, default=REPO / "build" / "fmus")
    ap.add_argument("--repeat", type=int, default=1,
                    help="rounds (paper then trivial each); the best round is reported")
    ap.add_argument("--algorithm", choices=ALGORITHMS, default=None,
                    help="master algorithm of the paper run (default: the scenario's)")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error(f"--repeat={args.repeat} must be at least 1")
    # build everything before any FMU is loaded: loaded pythonfmu FMUs share this
    # interpreter, and a build after them would use their (temporary) pythonfmu copy
    fmu_dir = ensure_fmus(args.fmu_dir)
    tmp = tempfile.TemporaryDirectory()
    lag = fmu_build.build_fmu(REPO / "tests" / "fixtures" / "lag_fmu.py", tmp.name)
    scn = load_scenario(REPO / "scenarios" / "paper.toml")
    if args.algorithm:
        scn.algorithm = args.algorithm
    n = int(round(args.seconds / scn.step_size))

    sysd = SystemDescription(
        [Component("a", lag, {"T": 0.01}), Component("b", lag, {"T": 0.02})],
        [Connection.parse("a.y -> b.u"), Connection.parse("b.y -> a.u")])
    rounds = []
    # each round: the paper scenario, then the trivial pair for the same number of steps,
    # so both see the same state of the (shared, noisy) machine; the instances are reset
    # between rounds, as tuning does
    with Master(scn.system(fmu_dir, "drs-blf")) as paper, Master(sysd) as trivial:
        for r in range(args.repeat):
            t0 = time.perf_counter()
            rec = paper.run(args.seconds)
            wall_paper = time.perf_counter() - t0
            t0 = time.perf_counter()
            trivial.run(args.seconds)
            wall_trivial = time.perf_counter() - t0
            rounds.append((wall_paper, wall_trivial))
            if args.repeat > 1:
                print(f"round {r + 1}: paper {wall_paper:6.2f} s "
                      f"({args.seconds / wall_paper:4.1f}x), trivial {wall_trivial:5.2f} s "
                      f"({args.seconds / wall_trivial:4.1f}x), "
                      f"ratio {wall_trivial / wall_paper:.2f}", flush=True)
    tmp.cleanup()
    wall_paper = min(w for w, _ in rounds)
    wall_trivial = min(w for _, w in rounds)
    what = "best of " + str(args.repeat) + " rounds" if args.repeat > 1 else "one round"
    rt_paper = args.seconds / wall_paper
    rt_trivial = args.seconds / wall_trivial
    print(f"paper scenario ({scn.algorithm}, {args.seconds:.0f} s, {n} steps, "
          f"{len(rec.names)} channels "
          f"recorded, {what}): {wall_paper:6.2f} s wall, {wall_paper / n * 1e6:5.1f} us/step, "
          f"{rt_paper:5.1f}x real time  (target >= 25x, ambition 40x)")
    print(f"two trivial pythonfmu FMUs, same master:        {wall_trivial:6.2f} s wall, "
          f"{wall_trivial / n * 1e6:5.1f} us/step, {rt_trivial:5.1f}x real time")
    ratios = sorted(t / p for p, t in rounds)
    print(f"ratio paper / trivial: {rt_paper / rt_trivial:.2f} of the FMI ceiling"
          + (f" (per round {ratios[0]:.2f}-{ratios[-1]:.2f})" if len(rounds) > 1 else ""))


if __name__ == "__main__":
    main()
