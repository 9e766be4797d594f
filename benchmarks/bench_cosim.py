"""Real-time factor of the paper scenario through the FMU master, against its ceilings.

Runs, in the same process and one after the other, each round:
  1. the paper scenario (330 s at 1 kHz: QuinticTrajectory + DrsBlfController + EmlaPlant
     FMUs, load injected by the master, every step recorded), in the scenario's default
     loop (Jacobi: the drive's one-sample computation delay; ``--algorithm`` to change);
  2. the ceilings, two first-order lags exchanging two reals through the same master for
     the same number of steps (``benchmarks/_ceiling.py``): the minimal pythonfmu pair
     (``ceiling/minimal_lag.py``, pythonfmu's own variable access and a two-line
     ``do_step``, built for each FMU binary) and the C pair (``ceiling/c_lag.c``, compiled
     here with the system's C compiler; left out without one);
  3. the direct loop (planner, DRS-BLF and plant in process, no FMI:
     ``cosim.tuning.direct``) of the same scenario and length, once per round.
Prints the real-time factors, the paper scenario's share of each ceiling, for each FMU
binary (``--bridges``: the patched one the build makes and pythonfmu's stock one, each FMU
set built for it) and the speed-up of the patched binary; the paper scenario with the
plant FMU's interpreted step and with its compiled step (``--forms``; docs/plant.md, "The
compiled step"), through the master's Python loop and its compiled loop (``--loops``;
docs/cosim.md, "The compiled loop"), and whether their recordings are identical.  The
machine is shared and its speed moves by tens of percent from minute to minute:
``--repeat N`` runs N rounds and reports the best round and the spread of the per-round
ratios.

``--instructions`` adds callgrind's instruction count per co-simulation step (patched
binary) of the paper scenario through the FMUs, for each form and loop, of both pairs for
each loop, and of the direct loop: two run lengths (``--instruction-steps 2000,12000``)
differenced, so that start-up, FMU loading and initialization cancel out (valgrind:
``apt-get install valgrind``).

    python benchmarks/bench_cosim.py [--seconds 330] [--repeat 1] [--fmu-dir build/fmus]
                                     [--algorithm jacobi|gauss-seidel]
                                     [--bridges patched,stock]
                                     [--forms interpreted,compiled]
                                     [--loops interpreted,compiled] [--instructions]
                                     [--interface torque|voltage]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from pathlib import Path

import _callgrind  # benchmarks/_callgrind.py
import _ceiling  # benchmarks/_ceiling.py

import fmu_build
from cosim.engine.compiled_loop import LOOP_ENV
from cosim.engine.master import Master
from cosim.experiment.runner import ensure_fmus
from cosim.experiment.scenario import load_scenario
from cosim.system.description import ALGORITHMS
from fmu_build.bridge import BRIDGES, bridge_binary, bridge_of, default_bridge
from plant_model.step_choice import STEP_ENV

FORMS = ("interpreted", "compiled")
LOOPS = ("interpreted", "compiled")
PAIRS = {"minimal": "the minimal pythonfmu pair", "c": "the C pair"}

REPO = Path(__file__).resolve().parents[1]


def paper(args):
    scn = load_scenario(REPO / "scenarios" / "paper.toml", interface=args.interface)
    if args.algorithm:
        scn.algorithm = args.algorithm
    return scn


def direct_run(scn, seconds: float) -> str:
    """The direct loop of ``scn`` for ``seconds``; returns the plant's step kind."""
    from cosim.tuning.direct import loop_result

    scn.duration = seconds
    return loop_result(scn, "drs-blf")[1]


def child(args) -> None:
    """One run of ``--steps`` steps (under callgrind: ``_callgrind.per_step``): the paper
    scenario through the FMUs of ``--fmu-dir``, a pair (``--pair-fmu``), or the direct
    loop (``--direct``)."""
    scn = paper(args)
    if args.direct:
        direct_run(scn, args.steps * scn.step_size)
        return
    system = (
        _ceiling.pair_system(args.pair_fmu)
        if args.pair_fmu
        else scn.system(args.fmu_dir, "drs-blf")
    )
    with Master(system) as m:
        m.run(args.steps * scn.step_size)


def build_ceilings(bridges, folder: Path) -> tuple[dict, Path | None]:
    """The minimal pythonfmu pair's FMU for each binary, and the C pair's (None: left
    out, said why)."""
    minimal = {b: _ceiling.build_minimal_pair_fmu(folder / f"minimal-{b}", b) for b in bridges}
    c_fmu = _ceiling.build_c_pair_fmu(folder / "c")
    if isinstance(c_fmu, str):
        print(f"the C pair: left out ({c_fmu})")
        return minimal, None
    return minimal, c_fmu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--pair-fmu", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--direct", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=330.0)
    ap.add_argument("--fmu-dir", type=Path, default=REPO / "build" / "fmus")
    ap.add_argument(
        "--repeat", type=int, default=1, help="rounds (paper, pairs, direct loop each); the best"
    )
    ap.add_argument(
        "--algorithm",
        choices=ALGORITHMS,
        default=None,
        help="master algorithm of the paper run (default: the scenario's)",
    )
    ap.add_argument(
        "--bridges",
        default="patched,stock",
        help="FMU binaries to compare, comma-separated (fmu_build.bridge: "
        "'patched' = built from pythonfmu's source with the project's patches, "
        "'stock' = pythonfmu 0.7.0's prebuilt one)",
    )
    ap.add_argument(
        "--forms",
        default=",".join(FORMS),
        help="plant steps to compare, comma-separated: 'interpreted' "
        "(plant_model/fast.py as Python), 'compiled' (the same file compiled)",
    )
    ap.add_argument(
        "--loops",
        default=",".join(LOOPS),
        help="master loops to compare, comma-separated: 'interpreted' (the "
        "Python loop, Master._steps), 'compiled' (cosim/engine/_hot_loop.py compiled)",
    )
    ap.add_argument(
        "--interface",
        choices=("torque", "voltage"),
        default=None,
        help="the drive interface of the paper run (default: the scenario's)",
    )
    ap.add_argument(
        "--instructions",
        action="store_true",
        help="also callgrind's instructions per step (paper scenario, pairs, direct loop)",
    )
    ap.add_argument(
        "--instruction-steps",
        default="2000,12000",
        help="the two run lengths the instruction count is differenced over",
    )
    args = ap.parse_args()
    if args.steps is not None:
        return child(args)
    forms = [f.strip() for f in args.forms.split(",") if f.strip()]
    if not forms or any(f not in FORMS for f in forms):
        ap.error(f"--forms={args.forms!r}: choose from {', '.join(FORMS)}")
    loops = [f.strip() for f in args.loops.split(",") if f.strip()]
    if not loops or any(f not in LOOPS for f in loops):
        ap.error(f"--loops={args.loops!r}: choose from {', '.join(LOOPS)}")
    if args.repeat < 1:
        ap.error(f"--repeat={args.repeat} must be at least 1")
    bridges = [b.strip() for b in args.bridges.split(",") if b.strip()]
    if not bridges or any(b not in BRIDGES for b in bridges):
        ap.error(f"--bridges={args.bridges!r}: choose from {', '.join(BRIDGES)}")
    # build everything before any FMU is loaded: loaded pythonfmu FMUs share this
    # interpreter, and a build after them would use their (temporary) pythonfmu copy
    ensure_fmus(args.fmu_dir)
    with tempfile.TemporaryDirectory() as tmp:
        dirs = {}
        for bridge in bridges:
            got = bridge_binary(bridge).kind
            if got != bridge:
                raise SystemExit(f"the {bridge} FMU binary cannot be built here (got {got})")
            d = Path(tmp) / bridge
            if bridge == default_bridge() and bridge_of(args.fmu_dir / "EmlaPlant.fmu") == bridge:
                dirs[bridge] = args.fmu_dir
            else:
                for spec in fmu_build.FMUS:
                    fmu_build.build_spec(spec, d, bridge=bridge)
                dirs[bridge] = d
        minimal, c_fmu = build_ceilings(bridges, Path(tmp))
        rounds, finals, direct = measure(args, bridges, forms, loops, dirs, minimal, c_fmu)
        report(args, bridges, forms, loops, rounds, finals, direct)
        if args.instructions:
            instructions(args, forms, loops, minimal, c_fmu)


def measure(args, bridges, forms, loops, dirs, minimal, c_fmu):
    """The rounds: {(bridge, form, loop): [{"paper": s, "minimal": s, "c": s}, ...]}, the
    paper recordings, and the direct loop's walls and step kind."""
    scn = paper(args)
    print(f"paper scenario: the {scn.interface} interface")
    rounds: dict = {(b, f, lp): [] for b in bridges for f in forms for lp in loops}
    finals: dict = {}
    direct: dict = {"walls": [], "step": ""}
    # each round, for each binary: the paper scenario, then the pairs for the same number
    # of steps, so all see the same state of the (shared, noisy) machine; the instances
    # are reset between rounds, as tuning does
    with contextlib.ExitStack() as stack:
        masters = {}
        for b in bridges:
            masters[b, "paper"] = stack.enter_context(Master(scn.system(dirs[b], "drs-blf")))
            masters[b, "minimal"] = stack.enter_context(Master(_ceiling.pair_system(minimal[b])))
            if c_fmu is not None:
                masters[b, "c"] = stack.enter_context(Master(_ceiling.pair_system(c_fmu)))
        for r in range(args.repeat):
            for b, form, loop in rounds:
                # the plant FMU builds its model at each run's initialization and takes
                # the step the environment asks for (plant_model.step_choice.step_module);
                # the master takes the loop it asks for (cosim.engine.compiled_loop)
                os.environ[STEP_ENV] = form
                os.environ[LOOP_ENV] = loop
                walls = {}
                for what in ("paper", *PAIRS):
                    if (b, what) not in masters:
                        continue
                    t0 = time.perf_counter()
                    rec = masters[b, what].run(args.seconds)
                    walls[what] = time.perf_counter() - t0
                    if rec.meta["loop"].split()[0] != loop:
                        raise SystemExit(f"the {loop} loop cannot run here: {rec.meta['loop']}")
                    if what == "paper":
                        finals[b, form, loop] = rec
                rounds[b, form, loop].append(walls)
                if args.repeat > 1:
                    print(
                        f"round {r + 1} {b:7s} {form:11s} {loop:11s}: "
                        + ", ".join(
                            f"{w} {s:6.2f} s ({args.seconds / s:5.1f}x)" for w, s in walls.items()
                        ),
                        flush=True,
                    )
            os.environ.pop(STEP_ENV, None)
            os.environ.pop(LOOP_ENV, None)
            t0 = time.perf_counter()
            direct["step"] = direct_run(paper(args), args.seconds)
            direct["walls"].append(time.perf_counter() - t0)
    return rounds, finals, direct


def report(args, bridges, forms, loops, rounds, finals, direct) -> None:
    scn = paper(args)
    n = int(round(args.seconds / scn.step_size))
    what = "best of " + str(args.repeat) + " rounds" if args.repeat > 1 else "one round"

    def rt(wall: float) -> str:
        per, rate = wall / n * 1e6, n / wall
        return (
            f"{wall:6.2f} s wall, {per:5.1f} us/step ({rate:8.0f} steps/s), "
            f"{args.seconds / wall:6.1f}x real time"
        )

    best = {}
    for key, walls in rounds.items():
        tag = "[{}, {} step, {} loop]".format(*key)
        best[key] = {w: min(r[w] for r in walls) for w in walls[0]}
        rec = finals[key]
        print(
            f"{tag} paper scenario ({scn.algorithm}, {args.seconds:.0f} s, {n} steps, "
            f"{len(rec.names)} channels recorded, {what}): {rt(best[key]['paper'])} "
            "(target >= 60x)"
        )
        for pair, label in PAIRS.items():
            if pair not in best[key]:
                continue
            print(f"{tag} {label}, same master: {rt(best[key][pair])}")
            shares = sorted(r[pair] / r["paper"] for r in walls)
            print(
                f"{tag} paper scenario / {label}: {best[key][pair] / best[key]['paper']:.3f} "
                "of that ceiling's speed"
                + (f" (per round {shares[0]:.3f}-{shares[-1]:.3f})" if len(shares) > 1 else "")
            )
    wd = min(direct["walls"])
    print(
        f"[{direct['step'].split()[0]} step] the direct loop (no FMI), the same scenario "
        f"and length: {rt(wd)}"
    )
    for form in forms:
        for loop in loops:
            tag = f"[{form} step, {loop} loop]"
            if ("patched", form, loop) in best and ("stock", form, loop) in best:
                p, s = best["patched", form, loop], best["stock", form, loop]
                print(
                    f"{tag} patched against stock: minimal pythonfmu pair "
                    f"{s['minimal'] / p['minimal']:.2f}x faster, paper scenario "
                    f"{s['paper'] / p['paper']:.2f}x faster"
                )
                same = _same(finals["patched", form, loop], finals["stock", form, loop])
                print(
                    f"{tag} recordings of the paper scenario identical with both binaries: {same}"
                )
            if (bridges[0], form, loop) in best:
                p = best[bridges[0], form, loop]["paper"]
                print(
                    f"{tag} [{bridges[0]}] paper scenario / direct loop: {wd / p:.3f} of its speed"
                )
    for b in bridges:
        for loop in loops:
            if (b, "interpreted", loop) in best and (b, "compiled", loop) in best:
                pi, pc = best[b, "interpreted", loop]["paper"], best[b, "compiled", loop]["paper"]
                same = _same(finals[b, "interpreted", loop], finals[b, "compiled", loop])
                print(
                    f"[{b}, {loop} loop] compiled against interpreted plant step: paper "
                    f"scenario {pi / pc:.2f}x faster; recordings identical: {same}"
                )
        for form in forms:
            if (b, form, "interpreted") in best and (b, form, "compiled") in best:
                i, c = best[b, form, "interpreted"], best[b, form, "compiled"]
                same = _same(finals[b, form, "interpreted"], finals[b, form, "compiled"])
                print(
                    f"[{b}, {form} step] compiled against Python loop: paper scenario "
                    f"{i['paper'] / c['paper']:.2f}x faster, minimal pythonfmu pair "
                    f"{i['minimal'] / c['minimal']:.2f}x faster; recordings identical: {same}"
                )


def _same(a, b) -> bool:
    return a.names == b.names and all((a[c] == b[c]).all() for c in a.names)


def instructions(args, forms, loops, minimal, c_fmu) -> None:
    """Callgrind's instructions per co-simulation step: the paper scenario through the
    FMUs of ``--fmu-dir`` (the build's default binary) for each form and loop, the pairs
    for each loop, the direct loop."""
    why = _callgrind.available()
    if why:
        print(f"instructions per step: left out ({why})")
        return
    short, long = (int(s) for s in args.instruction_steps.split(","))
    argv = ["bench_cosim.py", "--fmu-dir", str(args.fmu_dir)]
    if args.algorithm:
        argv += ["--algorithm", args.algorithm]
    if args.interface:
        argv += ["--interface", args.interface]
    bridge = bridge_of(args.fmu_dir / "EmlaPlant.fmu")
    how = f"(callgrind, steps {short}-{long})"
    runs = [
        (
            f"[{bridge}, {form} step, {loop} loop] paper scenario through the FMUs",
            [],
            {STEP_ENV: form, LOOP_ENV: loop},
        )
        for form in forms
        for loop in loops
    ]
    pairs = {"minimal": minimal.get(bridge), "c": c_fmu}
    for loop in loops:
        for pair, fmu in pairs.items():
            if fmu is not None:
                runs.append(
                    (f"[{loop} loop] {PAIRS[pair]}", ["--pair-fmu", str(fmu)], {LOOP_ENV: loop})
                )
    runs.append(("the direct loop (no FMI)", ["--direct"], {}))
    for label, extra, env in runs:
        ir = _callgrind.per_step([*argv, *extra], "--steps", short, long, env=env)
        print(f"{label}: {ir / 1e3:6.1f} k instructions per step {how}", flush=True)


if __name__ == "__main__":
    main()
