"""What the tuning commands do: ``tune``, ``compare``, ``study`` and ``robustness``
(``cosim.cli`` parses their arguments and calls the ``cmd_<command>`` function here).
"""

from __future__ import annotations

from pathlib import Path

from cosim.base.errors import CosimError
from cosim.base.fsio import check_output_dir
from cosim.commands import (
    _apply_algorithm,
    _apply_gain_files,
    _default_scenario,
    _our_loop_only,
    _scenario_path,
    command_line,
)
from emla_spec.registry import CONTROLLER_KEYS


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
        extra={"interface": scn.interface.key},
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
    _apply_algorithm(scn, args.algorithm)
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
            extra={"interface": scn.interface.key},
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
    st = result.stop
    imp = st.get("improvement_last_fraction")
    last = "" if imp is None else f", {100 * imp:.2g} % better over the last third"
    return ("converged" if st["converged"] else "NOT converged: " + st["stopped_by"]) + last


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
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.quiet,
        command=cmd,
        plots=not args.no_plots,
        interface=args.interface,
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
    )
    rep = write_report(res, args.out, command=command_line(args))
    print(rep["table"])
    print(f"summary: {rep['summary']}; per sample: {rep['samples']}; plot: {rep['plot']}")
    return 0
