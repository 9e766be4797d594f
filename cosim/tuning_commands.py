"""What the tuning commands do: ``tune``, ``compare``, ``study`` and ``robustness``
(``cosim.cli`` parses their arguments and calls the ``cmd_<command>`` function here).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cosim.base.errors import CosimError
from cosim.base.fsio import check_output_dir
from cosim.base.values import positive_integer
from cosim.commands import (
    DEFAULT_OUT,
    _apply_algorithm,
    _apply_gain_files,
    _default_scenario,
    _our_loop_only,
    _scenario_path,
    command_line,
)
from emla_spec import registry
from emla_spec.registry import CONTROLLER_KEYS

PICK_HELP = "whose gains are committed: the seed of the lowest tuning cost (best, default) "
PICK_HELP += "or the median one (docs/tuning.md, Seeds)"


def cmd_tune(args) -> int:

    from cosim.experiment.runner import ensure_fmus
    from cosim.experiment.scenario import load_scenario
    from cosim.tuning.outputs import check_replaceable, output_paths, write_outputs
    from cosim.tuning.tune import check_checkpoint, tune

    scenario = args.scenario or _scenario_path("tuning.toml")
    scn = load_scenario(
        scenario, interface=args.interface, any_interface=args.any_interface
    )  # validated before any work
    _our_loop_only(scn, "tune")
    out = check_output_dir(args.out, "--out")
    ck = args.checkpoint or out / f"{args.controller}_checkpoint.json"
    if args.checkpoint is not None:
        check_output_dir(Path(args.checkpoint).parent, "--checkpoint folder")
    check_checkpoint(ck, resume=args.resume, overwrite=args.overwrite)
    if not args.resume:  # a resumed tuning rewrites its own outputs
        check_replaceable(
            output_paths(args.controller, out), overwrite=args.overwrite, what="--out"
        )
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    gains = [g.strip() for g in args.gains.split(",")] if args.gains else None
    result, names = tune(
        scenario,
        args.controller,
        fmu_dir,
        gains=gains,
        overwrite=args.overwrite,
        population=args.population,
        generations=args.generations,
        seed=args.seed,
        workers=args.workers,
        scheduler=args.scheduler,
        checkpoint=ck,
        resume=args.resume,
        progress=not args.quiet,
        objective=args.objective,
        algorithm=args.algorithm,
        interface=scn.interface,
        extra_delay=args.extra_delay,
        delay_margin=args.delay_margin,
        bound_margin=args.bound_margin,
        caps=not args.relax_caps,
        **_budget(args),
    )
    cmd = command_line(args)
    paths = write_outputs(
        result,
        names,
        args.controller,
        out,
        command=cmd,
        seed=args.seed,
        scenario=str(scenario),
        objective=args.objective,
        extra={
            "interface": scn.interface.key,
            "extra_delay": args.extra_delay or 0.0,
            "delay_margin": args.delay_margin,
            "bound_margin": args.bound_margin,
            "feasibility_caps": not args.relax_caps,
        },
    )
    first, last = result.history[0]["best_cost"], result.history[-1]["best_cost"]
    print(
        f"{args.controller}: objective {args.objective} {first:.6g} -> {last:.6g} after "
        f"{result.n_evaluations} evaluations ({args.optimizer}; " + _convergence_note(result) + ")"
    )
    for k, p in paths.items():
        print(f"  {k}: {p}")
    return 0


def cmd_compare(args) -> int:
    from cosim.experiment.gains import read_gain_file
    from cosim.experiment.runner import ensure_fmus, run_scenario, table
    from cosim.experiment.scenario import load_scenario
    from cosim.tuning.outputs import check_replaceable, output_paths, write_outputs
    from cosim.tuning.tune import check_checkpoint, tune

    scn = load_scenario(
        args.scenario or _default_scenario(),
        interface=args.interface,
        any_interface=args.any_interface,
    )
    _our_loop_only(scn, "compare")
    _apply_algorithm(scn, args.algorithm, args.extra_delay)
    out = check_output_dir(args.out, "--out")
    if args.load:
        for c in CONTROLLER_KEYS:
            if not (Path(args.load) / f"{c}_gains.json").is_file():
                raise CosimError(f"--load {args.load}: {c}_gains.json is missing there")
    else:
        _our_loop_only(
            load_scenario(args.tuning_scenario or _scenario_path("tuning.toml")), "compare"
        )
        for c in CONTROLLER_KEYS:
            check_checkpoint(
                out / f"{c}_checkpoint.json", resume=args.resume, overwrite=args.overwrite
            )
            if not args.resume:
                check_replaceable(output_paths(c, out), overwrite=args.overwrite, what="--out")
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    tuned = {}
    for c in CONTROLLER_KEYS:
        gfile = Path(args.load) / f"{c}_gains.json" if args.load else None
        if gfile is not None:
            tuned[c] = dict(
                read_gain_file(
                    gfile,
                    [c],
                    what="--load",
                    interface=scn.interface,
                    any_interface=args.any_interface,
                ).values
            )
            print(f"{c}: gains from {gfile}")
            continue
        scen_t = args.tuning_scenario or _scenario_path("tuning.toml")
        result, names = tune(
            scen_t,
            c,
            fmu_dir,
            population=args.population,
            generations=args.generations,
            seed=args.seed,
            workers=args.workers,
            scheduler=args.scheduler,
            checkpoint=out / f"{c}_checkpoint.json",
            resume=args.resume,
            progress=not args.quiet,
            objective=args.objective,
            algorithm=scn.algorithm,
            overwrite=args.overwrite,
            interface=scn.interface,
            extra_delay=scn.extra_delay,
            delay_margin=args.delay_margin,
            bound_margin=args.bound_margin,
            caps=not args.relax_caps,
            **_budget(args),
        )
        write_outputs(
            result,
            names,
            c,
            out,
            command="emla-cosim compare",
            seed=args.seed,
            scenario=str(scen_t),
            objective=args.objective,
            extra={
                "interface": scn.interface.key,
                "extra_delay": scn.extra_delay,
                "delay_margin": args.delay_margin,
                "bound_margin": args.bound_margin,
            },
        )
        tuned[c] = {n: float(v) for n, v in zip(names, result.x, strict=True)}
        print(
            f"{c}: tuned with {result.n_evaluations} evaluations, {args.objective} = "
            f"{result.cost:.6g} ({args.optimizer}; {_convergence_note(result)})"
        )
    for c, g in tuned.items():
        scn.controller_parameters.setdefault(c, {}).update(g)
    results = run_scenario(
        scn, fmu_dir, out, controllers=list(CONTROLLER_KEYS), progress=not args.quiet
    )
    print()
    print(table(results, scn))
    return 0


def _budget(args) -> dict:
    """--optimizer, --evals-per-gain, --stop-tol (--generations is passed on its own)."""
    return {
        "optimizer": args.optimizer,
        "evals_per_gain": args.evals_per_gain,
        "stop_tol": args.stop_tol,
    }


def _convergence_note(result) -> str:
    from cosim.tuning.convergence import convergence_note

    return convergence_note(result.stop, getattr(result, "search", None))


def cmd_study(args) -> int:
    """The seed study (cosim/studies/study.py, docs/tuning.md "Seeds")."""

    from cosim.experiment.runner import ensure_fmus
    from cosim.studies.study import format_spread, parse_seeds, run_study

    seeds = parse_seeds(args.seeds)
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    cmd = command_line(args)
    doc = run_study(
        seeds=seeds,
        tuning_scenario=args.tuning_scenario or _scenario_path("tuning.toml"),
        paper_scenario=args.scenario or _default_scenario(),
        fmu_dir=fmu_dir,
        params_dir=args.params,
        out_dir=args.out,
        population=args.population,
        generations=args.generations,
        workers=args.workers,
        scheduler=args.scheduler,
        objective=args.objective,
        algorithm=args.algorithm,
        extra_delay=args.extra_delay,
        delay_margin=args.delay_margin,
        bound_margin=args.bound_margin,
        caps=not args.relax_caps,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.quiet,
        command=cmd,
        plots=not args.no_plots,
        interface=args.interface,
        pick=args.pick,
        **_budget(args),
    )
    print()
    print(format_spread(doc))
    print(f"metrics of every seed: {doc['_path']}")
    return 0


def cmd_robustness(args) -> int:

    from cosim.experiment.runner import ensure_fmus
    from cosim.experiment.scenario import load_scenario
    from cosim.studies.campaign import SAMPLES_LOG, run_campaign, write_report

    scenario = args.scenario or _scenario_path("tuning.toml")
    scn = load_scenario(scenario, interface=args.interface, any_interface=args.any_interface)
    _our_loop_only(scn, "robustness")
    _apply_gain_files(scn, args.gains, CONTROLLER_KEYS, args.any_interface)
    if args.samples < 1:
        raise CosimError(f"--samples {args.samples}: expected a positive integer")
    check_output_dir(args.out, "--out")
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    print(f"per-sample results as they finish: {Path(args.out) / SAMPLES_LOG}", flush=True)
    res = run_campaign(
        scenario,
        fmu_dir,
        samples=args.samples,
        seed=args.seed,
        workers=args.workers,
        scheduler=args.scheduler,
        parameters=scn.controller_parameters,
        algorithm=args.algorithm,
        out_dir=args.out,
        interface=scn.interface,
        extra_delay=args.extra_delay,
    )
    rep = write_report(res, args.out, command=command_line(args))
    print(rep["table"])
    print(f"summary: {rep['summary']}; per sample: {rep['samples']}; plot: {rep['plot']}")
    return 0


def add_parsers(command) -> None:
    """The tuning commands' subparsers: ``command(name, help, *parents, func=...)`` of
    ``cosim.cli.build_parser`` makes each with the shared option groups named."""
    p = command(
        "tune",
        "tune the controller gains over FMU parameters (Jaya or CMA-ES)",
        "budget",
        "objective",
        "executor",
        "fmus",
        "quiet",
        "loop",
        "provenance",
        func=cmd_tune,
    )
    p.add_argument("scenario", nargs="?", type=Path, help="tuning scenario (tuning.toml)")
    p.add_argument("--controller", choices=CONTROLLER_KEYS, default=registry.paper().key)
    p.add_argument("--gains", default=None, help="comma-separated gain names (default: all)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "tuning")
    p.add_argument("--checkpoint", type=Path, default=None)
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start again even though the checkpoint or gains files in --out exist (replaces them)",
    )

    p = command(
        "compare",
        "tune every controller with the same budget per gain, then run "
        "the paper scenario and print the table",
        "objective",
        "budget",
        "executor",
        "fmus",
        "quiet",
        "loop",
        func=cmd_compare,
    )
    p.add_argument("scenario", nargs="?", type=Path)
    p.add_argument("--tuning-scenario", type=Path, default=None)
    p.add_argument(
        "--load",
        type=Path,
        default=None,
        help="folder with every controller's <controller>_gains.json: skip tuning",
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--resume", action="store_true")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start the tunings again even though checkpoints or gains files in --out "
        "exist (replaces them)",
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "compare")

    p = command(
        "study",
        "tune every controller with several seeds at the same budget per "
        "gain, run the paper scenario with each seed's gains, print the median and "
        "range over the seeds",
        "objective",
        "budget",
        "executor",
        "fmus",
        "quiet",
        "loop",
        "provenance",
        func=cmd_study,
    )
    p.add_argument("scenario", nargs="?", type=Path, help="scenario to run (paper.toml)")
    p.add_argument("--seeds", default="1,2,3,4,5", help="comma-separated seeds (1,2,3,4,5)")
    p.add_argument("--tuning-scenario", type=Path, default=None)
    p.add_argument(
        "--params",
        type=Path,
        default=Path("cosim") / "params",
        help="where the committed gains and seeds/ go (cosim/params)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT / "study",
        help="metrics, recordings and plots of the chosen seeds, checkpoints",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue each seed's checkpoint (finished seeds are not re-run)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace existing checkpoints and the gains files of --params",
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--pick", choices=("best", "median"), default="best", help=PICK_HELP)

    p = command(
        "robustness",
        "Monte-Carlo campaign over plant uncertainty",
        "executor",
        "fmus",
        "loop",
        func=cmd_robustness,
    )
    p.add_argument("scenario", nargs="?", type=Path)
    p.add_argument("--samples", type=positive_integer, default=60)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--gains", type=Path, action="append")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "robustness")
    add_sensitivity_parser(command)


def cmd_sensitivity(args) -> int:
    """Which assumption decides the answer (cosim/studies/sensitivity.py)."""
    from cosim.studies import sensitivity as S

    factors = list(S.FACTORS)
    if args.factors:
        factors = [S.factor(n.strip()) for n in args.factors.split(",") if n.strip()]
    for text in args.range or ():
        name, lo, hi = S.parse_range(text)
        f = S.factor(name)
        factors = [S.with_range(f, lo, hi) if g.name == name else g for g in factors]
    out = check_output_dir(args.out, "--out")
    scenario = args.scenario or _default_scenario()
    controllers = None if args.controller == "all" else [args.controller]
    delays: tuple[float, ...] = S.DELAYS
    if args.delays is not None:
        try:
            delays = tuple(float(d) for d in args.delays.split(",") if d.strip())
        except ValueError:
            raise CosimError(f"--delays {args.delays!r}: expected seconds, e.g. 0,0.001") from None
    S.plan(scenario, args.interface, controllers or CONTROLLER_KEYS, factors, delays)  # checked
    reuse = None
    if args.reuse is not None:
        from cosim.experiment.scenario import load_scenario

        itf = load_scenario(scenario, interface=args.interface).interface.key
        reuse = S.load_study(args.reuse, scenario, itf)
    doc = S.run_sensitivity(
        scenario,
        reuse=reuse,
        interface=args.interface,
        controllers=controllers,
        factors=factors,
        workers=args.workers,
        scheduler=args.scheduler,
        delays=delays,
        progress=None if args.quiet else (lambda line: print(line, flush=True)),
    )
    doc["command"] = command_line(args)
    paths: dict[str, Any] = dict(S.write_outputs(doc, out))
    if not args.no_plots:
        paths["charts"] = S.plot_tornado(doc, out)
    print(S.format_table(doc))
    print(S.delay_table(doc))
    print(f"sensitivity: {paths['json']}, {paths['table']}, {paths['delays']}")
    return 0


def add_sensitivity_parser(command) -> None:
    p = command(
        "sensitivity",
        "the table's rows with each unreferenced plant value moved over a plausible range "
        "(tornado charts)",
        "executor",
        "quiet",
        "interface",
        "provenance",
        func=cmd_sensitivity,
    )
    p.add_argument("scenario", nargs="?", type=Path, help="scenario to run (paper.toml)")
    p.add_argument(
        "--controller",
        choices=["all", *CONTROLLER_KEYS],
        default="all",
        help="one controller (default: every controller of the scenario)",
    )
    p.add_argument(
        "--factors",
        default=None,
        help="comma-separated factors (default: all; docs/sensitivity.md lists them)",
    )
    p.add_argument(
        "--range",
        action="append",
        metavar="NAME=LOW:HIGH",
        help="a factor's range instead of its stated one (inside the parameter's bounds)",
    )
    p.add_argument(
        "--delays",
        default=None,
        metavar="SECONDS,...",
        help="extra delays of the delay-margin table (default 0,0.001,0.002,0.005; '' none)",
    )
    p.add_argument(
        "--reuse",
        type=Path,
        metavar="SENSITIVITY.json",
        help="take the points an earlier study of the same scenario ran, where each "
        "controller's nominal run reproduces its earlier figures exactly (docs/sensitivity.md)",
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "sensitivity")
