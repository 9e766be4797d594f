"""Wall time of a Jaya tuning run through the FMU master with 1 and 2 worker processes.

Default: population 15 x 30 generations (465 evaluations) of the DRS-BLF gains on the
tuning scenario (scenarios/tuning.toml, default objective), once with 1 worker and once
with 2; prints both wall times and the speed-up, and checks that both runs found the same
gains (same seed).  ``--controller pid`` times the PID's tuning.

First it prints the evaluations per second on one core for ``--rate-candidates`` random
candidates, and that every way gave the same costs:
  - "baseline": through the FMUs with the plant's interpreted step, the DRS-BLF's
    interpreted law and the master's Python loop (``EMLA_COSIM_STEP``, ``EMLA_COSIM_LAW``,
    ``EMLA_COSIM_LOOP`` = interpreted): how tuning ran before the compiled forms existed;
  - "fmus": through the FMUs with the compiled step, law and loop;
  - "direct": the direct loop with the compiled step and law (``cosim.tuning.direct``; the
    tuner's choice when every component is the project's own).
``--interface`` picks the drive interface (default: the tuning scenario's); ``--rate-only``
stops after the rates.  ``--instructions`` prints, instead, callgrind's instructions per
step of one tuning run of the controller's committed gains through the direct loop (the
channels the objective reads; steps 1000-21000 differenced (``--instruction-steps``: a span
long enough that the garbage collector's full passes, whose cost grows with what the
process has imported, average out; over 2000 steps one pass more or less in a run moved
the figure by 9-13 k), one OpenBLAS thread; valgrind:
``apt-get install valgrind``).  ``--scenario FILE`` runs every part on another scenario
than scenarios/tuning.toml (``--instructions --scenario scenarios/paper.toml``: the figures
of docs/benchmarks.md, "The tuning's direct loop").  ``--against REV`` prints, instead, the
rates of this tree side by side with another revision's (its own ``bench_tuning.py
--rate-only`` in a git worktree, ``benchmarks/_against.py``), alternating for ``--rounds``
rounds on each interface (``--interface``: one), and each way's ratio: a speed-up measured
in one run, as the machine's speed moves from day to day.

    python benchmarks/bench_tuning.py [--population 15] [--generations 30] [--workers 1 2]
                                      [--rate-candidates 8] [--rate-only] [--instructions]
                                      [--interface torque|voltage] [--scenario FILE]
                                      [--against REV [--rounds 2]]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cosim.experiment.runner import ensure_fmus
from cosim.tuning import tune

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--population", type=int, default=15)
    ap.add_argument("--generations", type=int, default=30)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--controller", default="drs-blf")
    ap.add_argument("--fmu-dir", type=Path, default=REPO / "build" / "fmus")
    ap.add_argument("--rate-candidates", type=int, default=8)
    ap.add_argument("--rate-only", action="store_true")
    ap.add_argument("--interface", choices=("torque", "voltage"), default=None)
    ap.add_argument("--instructions", action="store_true")
    ap.add_argument("--scenario", type=Path, default=REPO / "scenarios" / "tuning.toml")
    ap.add_argument("--instruction-steps", default="1000,21000")
    ap.add_argument("--against", metavar="REV", default=None)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--child-steps", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error(f"--rounds {args.rounds}: at least 1")
    scenario = args.scenario.resolve()
    if args.child_steps is not None:
        return tuning_run(scenario, args)
    if args.instructions:
        return instructions(args)
    if args.against:
        try:
            return against(args)
        except ValueError as exc:  # not a revision: before anything ran
            ap.error(str(exc))
    fmu_dir = ensure_fmus(args.fmu_dir)
    from cosim.experiment.scenario import load_scenario

    duration = load_scenario(scenario).duration
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(
        f"{args.population} x {args.generations} Jaya on {scenario.name} ({duration:g} s), "
        f"{args.controller}, {cores} cores"
    )
    rates(scenario, args.controller, fmu_dir, args.rate_candidates, args.interface)
    if args.rate_only:
        return
    walls, results = {}, {}
    for w in args.workers:
        t0 = time.perf_counter()
        res, _ = tune(
            scenario,
            args.controller,
            fmu_dir,
            population=args.population,
            generations=args.generations,
            seed=1,
            workers=w,
            progress=False,
        )
        walls[w] = time.perf_counter() - t0
        results[w] = res
        print(
            f"  {w} worker(s): {walls[w]:7.1f} s wall ({walls[w] / 60:.2f} min), "
            f"{res.n_evaluations} evaluations, {walls[w] / res.n_evaluations:.2f} s each, "
            f"best cost = {res.cost:.6g}"
        )
    ws = sorted(walls)
    if len(ws) > 1:
        print(
            f"speed-up {ws[0]} -> {ws[-1]} workers: {walls[ws[0]] / walls[ws[-1]]:.2f}x "
            "(target >= 1.7x; 2 workers: <= 6 min)"
        )
        same = all(np.array_equal(results[ws[0]].x, results[w].x) for w in ws)
        print(f"same gains for every worker count: {same}")


def tuning_run(scenario: Path, args) -> None:
    """One tuning run of ``--child-steps`` steps through the direct loop (under callgrind)."""
    from cosim.experiment.scenario import load_scenario
    from cosim.tuning import direct

    scn = load_scenario(scenario, interface=args.interface)
    scn.duration = args.child_steps * scn.step_size
    direct.run(scn, args.controller)


def instructions(args) -> None:
    """Callgrind's instructions per step of a tuning run through the direct loop."""
    import _callgrind  # benchmarks/_callgrind.py

    why = _callgrind.available()
    if why:
        print(f"instructions per step: left out ({why})")
        return
    argv = [
        "bench_tuning.py",
        "--controller",
        args.controller,
        "--scenario",
        str(args.scenario.resolve()),
    ]
    if args.interface:
        argv += ["--interface", args.interface]
    short, long = (int(v) for v in args.instruction_steps.split(","))
    ir = _callgrind.per_step(argv, "--child-steps", short, long)
    itf = args.interface or "the scenario's"
    print(
        f"{args.controller}, {itf} interface, {args.scenario.name}: "
        f"{ir / 1e3:.2f} k instructions per step of a tuning run through the direct loop "
        f"(callgrind, steps {short}-{long})"
    )


#: a way's rate in ``rates``' output
RATE_LINE = re.compile(r"evaluations, (\w+)\s*:\s*([\d.]+) per second")


def against(args) -> None:
    """This tree's evaluations per second beside another revision's, in one run."""
    from _against import Worktree  # benchmarks/_against.py

    interfaces = [args.interface] if args.interface else ["voltage", "torque"]
    rate_argv = ["benchmarks/bench_tuning.py", "--rate-only", "--controller", args.controller]
    rate_argv += ["--rate-candidates", str(args.rate_candidates)]
    here: dict = {}
    there: dict = {}
    with Worktree(args.against) as old:
        print(
            f"rates of this tree against {args.against} ({old.commit[:12]}), "
            f"{args.controller}, {args.rounds} round(s), alternating"
        )
        for r in range(1, args.rounds + 1):
            for itf in interfaces:
                argv = [*rate_argv, "--interface", itf]
                there.setdefault(itf, []).append(_rates_of(old.run(argv)))
                mine = subprocess.run(
                    [sys.executable, *argv], cwd=REPO, capture_output=True, text=True, check=True
                ).stdout
                here.setdefault(itf, []).append(_rates_of(mine))
                print(
                    f"  round {r}, {itf}: "
                    + ", ".join(
                        f"{way} {there[itf][-1][way]:.2f} -> {here[itf][-1][way]:.2f} "
                        f"({here[itf][-1][way] / there[itf][-1][way]:.2f}x)"
                        for way in here[itf][-1]
                        if way in there[itf][-1]
                    ),
                    flush=True,
                )
    for itf in interfaces:
        for way in here[itf][0]:
            if way not in there[itf][0]:
                continue
            ratios = [h[way] / o[way] for h, o in zip(here[itf], there[itf], strict=True)]
            best = max(h[way] for h in here[itf]) / max(o[way] for o in there[itf])
            print(
                f"{itf} interface, {way}: {min(ratios):.2f}x to {max(ratios):.2f}x "
                f"evaluations per second per core against {args.against} round by round, "
                f"{best:.2f}x best round against best round"
            )


def _rates_of(output: str) -> dict:
    """{way: evaluations per second} of ``rates``' printed lines."""
    found = {m.group(1): float(m.group(2)) for m in RATE_LINE.finditer(output)}
    if not found:
        raise RuntimeError(f"no rates in the benchmark's output:\n{output[-800:]}")
    return found


#: the ways of evaluating a candidate: (label, TuningSpec.loop, environment)
WAYS = (
    (
        "baseline",
        "fmus",
        {
            "EMLA_COSIM_STEP": "interpreted",
            "EMLA_COSIM_LOOP": "interpreted",
            "EMLA_COSIM_LAW": "interpreted",
        },
    ),
    ("fmus", "fmus", {}),
    ("direct", "direct", {}),
)


def rates(
    scenario: Path, controller: str, fmu_dir: Path, n: int, interface: str | None = None
) -> None:
    """Evaluations per second on one core (this process), every way, same candidates."""
    import dataclasses

    from cosim.design.boxes import default_bounds
    from cosim.engine import workers
    from cosim.experiment.scenario import load_scenario
    from cosim.tuning.objective import TuningSpec, evaluate
    from emla_spec import registry

    # --interface gives the key; the scenario's is the registry's Interface
    interface = registry.INTERFACES[interface] if interface else load_scenario(scenario).interface
    names = registry.controller(controller).gain_names(interface)
    box = default_bounds(controller, names, interface=interface)
    print(f"  {controller}, {interface} interface, {len(names)} gains")
    spec = TuningSpec(
        str(scenario.resolve()),
        controller,
        names,
        str(fmu_dir),
        interface=interface,
        boxes=tuple((box[g].lo, box[g].hi, box[g].log) for g in names),
    )
    cands = np.random.default_rng(0).uniform(0.2, 0.8, (n, len(names))).tolist()
    costs, per_s = {}, {}
    for label, loop, env in WAYS:
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            s = dataclasses.replace(spec, loop=loop)
            evaluate(s, cands[0])  # set-up (FMU loading, the compiled step) outside the timing
            t0 = time.perf_counter()
            costs[label] = [evaluate(s, u) for u in cands]
            per_s[label] = n / (time.perf_counter() - t0)
            workers.close_all()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        print(
            f"  evaluations, {label:8s}: {per_s[label]:5.2f} per second per core "
            f"({sum(np.isfinite(costs[label]))} of {n} candidates simulated to the end)"
        )
    base = per_s["baseline"]
    print(
        f"  against the baseline: FMUs {per_s['fmus'] / base:.2f}x, direct "
        f"{per_s['direct'] / base:.2f}x (target >= 2.5x); direct / FMUs "
        f"{per_s['direct'] / per_s['fmus']:.2f}x; the same costs every way: "
        f"{costs['baseline'] == costs['fmus'] == costs['direct']}"
    )


if __name__ == "__main__":
    main()
