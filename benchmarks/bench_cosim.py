"""Real-time factor of the paper scenario through the FMU master, and the FMI ceiling.

Runs, in the same process and one after the other:
  1. the paper scenario (330 s at 1 kHz: QuinticTrajectory + DrsBlfController + EmlaPlant
     FMUs, load injected by the master, every step recorded), in the scenario's default
     loop (Jacobi: the drive's one-sample computation delay; ``--algorithm`` to change);
  2. two trivial pythonfmu FMUs (first-order lags, tests/fixtures/lag_fmu.py) exchanging
     two reals through the same master for the same number of steps: the FMI ceiling.
Prints both real-time factors and their ratio, for each FMU binary (``--bridges``: the
patched one the build makes and pythonfmu's stock one, each FMU set built for it), and the
speed-up of the patched binary; the paper scenario with the plant FMU's interpreted step
and with its compiled step (``--forms``; docs/plant.md, "The compiled step"), through the
master's Python loop and its compiled loop (``--loops``; docs/cosim.md, "The compiled
loop"), and whether their recordings are identical.  The machine is shared and its speed
moves by tens of percent from minute to minute: ``--repeat N`` runs N rounds (paper, then
trivial, each round) and reports the best round and the spread of the per-round ratio.

``--instructions`` adds callgrind's instruction count per co-simulation step of the paper
scenario through the FMUs (patched binary), for each form and loop: two run lengths
(``--instruction-steps 2000,12000``) differenced, so that start-up, FMU loading and
initialization cancel out (valgrind: ``apt-get install valgrind``).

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

import fmu_build
from cosim.engine.compiled_loop import LOOP_ENV
from cosim.engine.master import Master
from cosim.experiment.runner import ensure_fmus
from cosim.experiment.scenario import load_scenario
from cosim.system.description import ALGORITHMS, Component, Connection, SystemDescription
from fmu_build.bridge import BRIDGES, bridge_binary, bridge_of, default_bridge
from plant_model.step_choice import STEP_ENV

FORMS = ("interpreted", "compiled")
LOOPS = ("interpreted", "compiled")

REPO = Path(__file__).resolve().parents[1]


def trivial_system(lag) -> SystemDescription:
    """Two trivial FMUs (first-order lags) exchanging two reals: the FMI ceiling."""
    return SystemDescription(
        [Component("a", lag, {"T": 0.01}), Component("b", lag, {"T": 0.02})],
        [Connection.parse("a.y -> b.u"), Connection.parse("b.y -> a.u")],
    )


def child(args) -> None:
    """One paper run of ``--steps`` steps through the FMUs of ``--fmu-dir`` (under
    callgrind: ``_callgrind.per_step``)."""
    scn = load_scenario(REPO / "scenarios" / "paper.toml", interface=args.interface)
    if args.algorithm:
        scn.algorithm = args.algorithm
    with Master(scn.system(args.fmu_dir, "drs-blf")) as m:
        m.run(args.steps * scn.step_size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=330.0)
    ap.add_argument("--fmu-dir", type=Path, default=REPO / "build" / "fmus")
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="rounds (paper then trivial each); the best round is reported",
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
        help="also callgrind's instructions per step of the paper scenario",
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
    tmp = tempfile.TemporaryDirectory()
    dirs, lags = {}, {}
    for bridge in bridges:
        got = bridge_binary(bridge).kind
        if got != bridge:
            raise SystemExit(f"the {bridge} FMU binary cannot be built here (got {got})")
        d = Path(tmp.name) / bridge
        if bridge == default_bridge() and bridge_of(args.fmu_dir / "EmlaPlant.fmu") == bridge:
            dirs[bridge] = args.fmu_dir
        else:
            for spec in fmu_build.FMUS:
                fmu_build.build_spec(spec, d, bridge=bridge)
            dirs[bridge] = d
        lags[bridge] = fmu_build.build_fmu(
            REPO / "tests" / "fixtures" / "lag_fmu.py",
            Path(tmp.name) / f"lag-{bridge}",
            bridge=bridge,
        )
    scn = load_scenario(REPO / "scenarios" / "paper.toml", interface=args.interface)
    print(f"paper scenario: the {scn.interface} interface")
    if args.algorithm:
        scn.algorithm = args.algorithm
    n = int(round(args.seconds / scn.step_size))

    rounds = {(b, f, lp): [] for b in bridges for f in forms for lp in loops}
    finals = {}
    # each round, for each binary: the paper scenario, then the trivial pair for the same
    # number of steps, so all see the same state of the (shared, noisy) machine; the
    # instances are reset between rounds, as tuning does
    with contextlib.ExitStack() as stack:
        masters = {
            b: (
                stack.enter_context(Master(scn.system(dirs[b], "drs-blf"))),
                stack.enter_context(Master(trivial_system(lags[b]))),
            )
            for b in bridges
        }
        for r in range(args.repeat):
            for b, form, loop in rounds:
                paper, trivial = masters[b]
                # the plant FMU builds its model at each run's initialization and takes
                # the step the environment asks for (plant_model.step_choice.step_module); the
                # master takes the loop it asks for (cosim.engine.compiled_loop)
                os.environ[STEP_ENV] = form
                os.environ[LOOP_ENV] = loop
                t0 = time.perf_counter()
                rec = paper.run(args.seconds)
                wall_paper = time.perf_counter() - t0
                if rec.meta["loop"].split()[0] != loop:
                    raise SystemExit(f"the {loop} loop cannot run here: {rec.meta['loop']}")
                finals[b, form, loop] = (rec,)
                t0 = time.perf_counter()
                trivial.run(args.seconds)
                wall_trivial = time.perf_counter() - t0
                rounds[b, form, loop].append((wall_paper, wall_trivial))
                if args.repeat > 1:
                    print(
                        f"round {r + 1} {b:7s} {form:11s} {loop:11s}: paper "
                        f"{wall_paper:6.2f} s "
                        f"({args.seconds / wall_paper:4.1f}x), trivial {wall_trivial:5.2f} s "
                        f"({args.seconds / wall_trivial:4.1f}x), "
                        f"ratio {wall_trivial / wall_paper:.2f}",
                        flush=True,
                    )
    os.environ.pop(STEP_ENV, None)
    os.environ.pop(LOOP_ENV, None)
    tmp.cleanup()
    what = "best of " + str(args.repeat) + " rounds" if args.repeat > 1 else "one round"
    best = {}
    for key in rounds:
        tag = "[{}, {} step, {} loop]".format(*key)
        wall_paper = min(w for w, _ in rounds[key])
        wall_trivial = min(w for _, w in rounds[key])
        best[key] = (wall_paper, wall_trivial)
        rec = finals[key][0]
        rt_paper = args.seconds / wall_paper
        rt_trivial = args.seconds / wall_trivial
        print(
            f"{tag} paper scenario ({scn.algorithm}, {args.seconds:.0f} s, {n} steps, "
            f"{len(rec.names)} channels recorded, {what}): {wall_paper:6.2f} s wall, "
            f"{wall_paper / n * 1e6:5.1f} us/step, {rt_paper:5.1f}x real time "
            "(target >= 60x)"
        )
        print(
            f"{tag} two trivial pythonfmu FMUs, same master: {wall_trivial:6.2f} s wall, "
            f"{wall_trivial / n * 1e6:5.1f} us/step, {rt_trivial:5.1f}x real time"
        )
        ratios = sorted(t / p for p, t in rounds[key])
        print(
            f"{tag} ratio paper / trivial: {rt_paper / rt_trivial:.2f} of the FMI ceiling "
            "(target >= 0.35)"
            + (f" (per round {ratios[0]:.2f}-{ratios[-1]:.2f})" if len(ratios) > 1 else "")
        )
    for form in forms:
        for loop in loops:
            tag = f"[{form} step, {loop} loop]"
            if ("patched", form, loop) in best and ("stock", form, loop) in best:
                (pp, pt), (sp, st) = best["patched", form, loop], best["stock", form, loop]
                print(
                    f"{tag} patched against stock: trivial pair {st / pt:.2f}x faster "
                    f"(target >= 2x), paper scenario {sp / pp:.2f}x faster"
                )
                same = _same(finals["patched", form, loop][0], finals["stock", form, loop][0])
                print(
                    f"{tag} recordings of the paper scenario identical with both binaries: {same}"
                )
    for b in bridges:
        for loop in loops:
            if (b, "interpreted", loop) in best and (b, "compiled", loop) in best:
                pi, pc = best[b, "interpreted", loop][0], best[b, "compiled", loop][0]
                same = _same(finals[b, "interpreted", loop][0], finals[b, "compiled", loop][0])
                print(
                    f"[{b}, {loop} loop] compiled against interpreted plant step: paper "
                    f"scenario {pi / pc:.2f}x faster; recordings identical: {same}"
                )
        for form in forms:
            if (b, form, "interpreted") in best and (b, form, "compiled") in best:
                (pi, ti), (pc, tc) = best[b, form, "interpreted"], best[b, form, "compiled"]
                same = _same(finals[b, form, "interpreted"][0], finals[b, form, "compiled"][0])
                print(
                    f"[{b}, {form} step] compiled against Python loop: paper scenario "
                    f"{pi / pc:.2f}x faster, trivial pair {ti / tc:.2f}x faster; "
                    f"recordings identical: {same}"
                )
    if args.instructions:
        instructions(args, forms, loops)


def _same(a, b) -> bool:
    return a.names == b.names and all((a[c] == b[c]).all() for c in a.names)


def instructions(args, forms, loops) -> None:
    """Callgrind's instructions per co-simulation step of the paper scenario through the
    FMUs of ``--fmu-dir`` (the build's default binary), for each form and loop."""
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
    for form in forms:
        for loop in loops:
            ir = _callgrind.per_step(
                argv, "--steps", short, long, env={STEP_ENV: form, LOOP_ENV: loop}
            )
            print(
                f"[{bridge_of(args.fmu_dir / 'EmlaPlant.fmu')}, {form} step, {loop} loop] "
                f"paper scenario through the FMUs: {ir / 1e3:6.1f} k instructions per step "
                f"(callgrind, steps {short}-{long}; target <= 120 k)",
                flush=True,
            )


if __name__ == "__main__":
    main()
