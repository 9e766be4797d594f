"""What each ``emla-cosim`` command does (``cosim.cli`` parses the arguments and calls the
``cmd_<command>`` function here).

Each command imports the modules it runs inside its function: ``emla-cosim --help``, a
``build`` or a ``plot`` then load neither fmpy nor scipy nor the tuner (the package's
library modules themselves import at the top; tests/test_layers.py holds them free of
import cycles)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from emla_spec import registry
from emla_spec.registry import CONTROLLER_KEYS, LABELS

from .errors import CosimError
from .fsio import check_output_dir
from .gains import load_gain_file

DEFAULT_FMU_DIR = Path("build") / "fmus"
DEFAULT_OUT = Path("results")


def command_line(args) -> str:
    """The command as the user typed it (the recorded provenance of tunings and reports):
    ``--command-line`` where a caller gives it, else ``sys.argv``."""
    given = getattr(args, "command_line", None)
    return (
        given
        if given is not None
        else "emla-cosim " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    )


def _default_scenario() -> Path:
    local = Path("scenarios") / "paper.toml"
    if local.exists():
        return local
    from .scenario import PACKAGE_SCENARIOS

    return PACKAGE_SCENARIOS / "paper.toml"


def cmd_build(args) -> int:
    import fmu_build

    from .cross_check import write_cross_check

    check_output_dir(args.fmu_dir, "--fmu-dir")
    argv = ["--dest", str(args.fmu_dir)]
    if args.bridge:
        argv += ["--bridge", args.bridge]
    if args.cross_check:  # one build: the tree is written from the FMUs just built
        check_output_dir(args.out, "--out")
        argv += ["--cross-check", "--out", str(args.out)]
    rc = fmu_build.main(argv, cross_check=write_cross_check)
    if rc == 0:  # the master's compiled loop too, so that no run waits for its build
        from .compiled_loop import prepare

        print(prepare())
    return rc


def _is_ssp(path) -> bool:
    return path is not None and Path(path).suffix.lower() == ".ssp"


def _ssp_options_only_for_ssp(args, is_ssp: bool) -> None:
    if not is_ssp and (args.stop_time is not None or args.step_size is not None):
        raise CosimError(
            "--stop-time and --step-size apply to an SSP archive (SYSTEM.ssp) "
            "only; a scenario sets duration and step_size"
        )


def cmd_run_ssp(args) -> int:
    """``emla-cosim run SYSTEM.ssp``: any SSP 1.0 archive of FMI 2.0 CS FMUs."""
    from .byo import run_ssp
    from .ssp_import import load_ssp

    if args.gains or args.controller != "both":
        raise CosimError(
            "--gains and --controller apply to scenarios; an SSP archive's "
            "components and parameter sets are its own"
        )
    ssp = load_ssp(args.scenario, step_size=args.step_size, algorithm=args.algorithm)
    check_output_dir(args.out, "--out")
    print(
        f"system {ssp.name} ({args.scenario}): "
        + ", ".join(c.name for c in ssp.system.components)
        + f"; step {ssp.system.step_size:g} s ({ssp.step_source}) [{ssp.system.algorithm}]",
        flush=True,
    )
    from .checks import non_finite
    from .isolation import from_args

    rec, figs, paths = run_ssp(
        ssp,
        args.out,
        duration=args.stop_time,
        progress=not args.quiet,
        formats=_formats(args),
        plots=not args.no_plots,
        supervision=from_args(args),
    )
    bad = non_finite(rec)
    if bad:
        print(
            f"emla-cosim: warning: {args.scenario}: non-finite values (NaN or inf) in "
            + ", ".join(bad),
            file=sys.stderr,
        )
    _print_ssp_figures(figs)
    print(
        f"{len(rec)} rows of {len(rec.names) - 1} signals, "
        f"{figs['real_time_factor']:.1f}x real time"
    )
    if paths:
        print("plots: " + ", ".join(str(p) for p in paths))
    print(f"recording and metrics in {args.out}/")
    return 0


def _print_ssp_figures(figs) -> None:
    from .metrics import ROW_LABELS

    shown = [k for k in ROW_LABELS if k not in figs.get("unavailable", {})]
    for k in shown:
        print(f"  {ROW_LABELS[k]:<24}{figs[k]:>14.4g}")
    missing = figs.get("unavailable", {})
    if missing:
        needs = sorted({c for v in missing.values() for c in v.split(", ")})
        print(
            f"  {len(missing)} of the paper's figures not computed: the recording has no "
            + ", ".join(needs)
        )


def _formats(args) -> tuple:
    """The recording formats of ``run``/``check``: NPZ float32 (``npz64`` with
    --full-precision), and CSV with --csv."""
    npz = "npz64" if getattr(args, "full_precision", False) else "npz"
    return (npz, "csv") if getattr(args, "csv", False) else (npz,)


def cmd_run(args) -> int:
    from .experiment import ensure_fmus, paper_parameters, rho_of, run_scenario, table
    from .plots import plot_experiment  # matplotlib: only when plotting
    from .scenario import load_scenario

    _ssp_options_only_for_ssp(args, _is_ssp(args.scenario))
    if _is_ssp(args.scenario):
        return cmd_run_ssp(args)
    scn = load_scenario(args.scenario or _default_scenario(), interface=args.interface)
    controllers = scn.controllers if args.controller == "both" else [args.controller]
    _apply_gain_files(scn, args.gains, controllers)
    _apply_algorithm(scn, args.algorithm)
    check_output_dir(args.out, "--out")
    fmu_dir = ensure_fmus(args.fmu_dir)
    print(
        f"scenario {scn.name}: {scn.description or scn.path} [{scn.algorithm}] "
        f"({scn.interface} interface)",
        flush=True,
    )
    from .isolation import from_args

    results = run_scenario(
        scn,
        fmu_dir,
        args.out,
        controllers=controllers,
        progress=not args.quiet,
        formats=_formats(args),
        supervision=from_args(args),
    )
    print()
    print(table(results, scn))
    for c, (_, figs, failed) in results.items():
        print(
            f"{LABELS.get(c, c)}: {figs['real_time_factor']:.1f}x real time; criteria "
            + ("passed" if not failed else "FAILED: " + "; ".join(failed))
        )
        for note in figs.get("criteria_not_applied", ()):
            print(f"  {note}")
    if not args.no_plots:
        paths = plot_experiment(
            {LABELS.get(c, c): rec for c, (rec, _, _) in results.items()},
            args.out,
            rho=rho_of(scn),
            prefix=scn.name,
            drs_blf=paper_parameters(scn),
        )
        if scn.components:  # the outputs of the user's FMUs
            from .plots import plot_signals  # matplotlib: only when plotting

            for c, (rec, _, _) in results.items():
                own = [n for n in rec.names if n.partition(".")[0] in scn.components]
                if own:
                    sub = _subset(rec, own)
                    paths += plot_signals(sub, args.out, prefix=f"{scn.name}_{c}")
        print("plots: " + ", ".join(str(p) for p in paths))
    from .results_page import write_results_page

    page = write_results_page(args.out, scn, results, [] if args.no_plots else paths, labels=LABELS)
    print(f"recordings and metrics in {args.out}/; results page {page}")
    return 0


def _our_loop_only(scn, command: str) -> None:
    """tune, compare and robustness run our closed loop: a scenario with its own FMUs
    ([components.<role>], docs/byo.md) is refused rather than run without them."""
    if scn.components:
        raise CosimError(
            f"{command}: scenario {scn.path} replaces "
            + ", ".join(f"the {r}" for r in scn.components)
            + " by its own FMU ([components]): tune, compare and robustness "
            "run our closed loop only (run and check take it)"
        )


def _apply_algorithm(scn, algorithm) -> None:
    """--algorithm: overrides the scenario's ``algorithm`` key (docs/cosim.md, "Timing")."""
    if algorithm is not None:
        scn.algorithm = algorithm


def _apply_gain_files(scn, files, controllers) -> None:
    """--gains FILE: a tuning output (JSON or .ssv) replaces that controller's parameters
    (``cosim.gains``: the controller from the file's content, its values checked)."""
    for f in files or ():
        controller, values = load_gain_file(Path(f), controllers)
        scn.controller_parameters.setdefault(controller, {}).update(values)


def cmd_tune(args) -> int:

    from .experiment import ensure_fmus
    from .scenario import load_scenario
    from .tuning import check_checkpoint, tune, write_outputs

    scenario = args.scenario or _scenario_path("tuning.toml")
    scn = load_scenario(scenario, interface=args.interface)  # validated before any work
    _our_loop_only(scn, "tune")
    out = check_output_dir(args.out, "--out")
    ck = args.checkpoint or out / f"{args.controller}_checkpoint.json"
    if args.checkpoint is not None:
        check_output_dir(Path(args.checkpoint).parent, "--checkpoint folder")
    check_checkpoint(ck, resume=args.resume, overwrite=args.overwrite)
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
        extra={"interface": scn.interface},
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
    from .experiment import ensure_fmus, run_scenario, table
    from .scenario import load_scenario
    from .tuning import check_checkpoint, load_gains, tune, write_outputs

    scn = load_scenario(args.scenario or _default_scenario(), interface=args.interface)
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
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    tuned = {}
    for c in CONTROLLER_KEYS:
        gfile = Path(args.load) / f"{c}_gains.json" if args.load else None
        if gfile is not None:
            tuned[c] = load_gains(gfile)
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
            extra={"interface": scn.interface},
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
    """The seed study (cosim/study.py, docs/tuning.md "Seeds")."""

    from .experiment import ensure_fmus
    from .study import format_spread, parse_seeds, run_study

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

    from .campaign import SAMPLES_LOG, run_campaign, write_report
    from .experiment import ensure_fmus
    from .scenario import load_scenario

    scenario = args.scenario or _scenario_path("tuning.toml")
    scn = load_scenario(scenario, interface=args.interface)
    _our_loop_only(scn, "robustness")
    _apply_gain_files(scn, args.gains, CONTROLLER_KEYS)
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


def _scenario_path(name: str) -> Path:
    local = Path("scenarios") / name
    if local.exists():
        return local
    from .scenario import PACKAGE_SCENARIOS

    return PACKAGE_SCENARIOS / name


def _subset(rec, names):
    from .recording import Recording

    return Recording(
        ["time", *names], rec.data[:, [rec.names.index(n) for n in ["time", *names]]], rec.meta
    )


def cmd_check(args) -> int:
    """Every scenario run and judged: PASS, FAIL or ERROR each (cosim.checks)."""
    from .checks import main_check
    from .experiment import ensure_fmus
    from .scenario import load_scenario
    from .ssp_import import load_ssp

    _ssp_options_only_for_ssp(args, any(_is_ssp(p) for p in args.scenarios))
    return main_check(
        args,
        load_scenario=lambda p: load_scenario(p, interface=args.interface),
        load_ssp=load_ssp,
        is_ssp=_is_ssp,
        ensure_fmus=ensure_fmus,
        labels=LABELS,
    )


def cmd_export_ssp(args) -> int:
    from .experiment import ensure_fmus
    from .scenario import load_scenario
    from .ssp import export_ssp

    scn = load_scenario(args.scenario or _default_scenario(), interface=args.interface)
    _apply_gain_files(scn, args.gains, [args.controller])
    if Path(args.output).is_dir():
        raise CosimError(f"-o {args.output}: is a folder; give the archive's file name")
    check_output_dir(Path(args.output).parent, "-o folder")
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    notes: list[str] = []
    path = export_ssp(scn, args.controller, fmu_dir, args.output, notes=notes)
    print(
        f"wrote {path} (the FMUs start with the scenario's values: no parameter set "
        "needs to be named)"
    )
    for line in notes:
        print(line)
    return 0


def _recording_label(rec, path) -> str:
    """The label of a recording's controller, from the recording's own meta (the FMU of its
    ``controller`` component); the file's stem where it is not one of ours."""
    fmu = (rec.meta.get("components") or {}).get("controller")
    spec = registry.of_fmu(Path(fmu).stem) if fmu else None
    return spec.label if spec is not None else Path(path).stem


def cmd_plot(args) -> int:
    from .experiment import rho_of
    from .plots import plot_experiment  # matplotlib: only when plotting
    from .recording import Recording
    from .scenario import check_name, load_scenario

    check_name("--prefix", args.prefix)
    recs = {}
    for p in args.recordings:
        rec = Recording.load(Path(p))
        label = _recording_label(rec, p)
        recs[label] = rec
    for label, rec in recs.items():
        missing = [c for c in ("time", "x_ref", "v_ref", "x", "v") if c not in rec]
        if missing:
            raise CosimError(
                f"recording for {label}: no channel {', '.join(missing)}: not a "
                "closed-loop recording of emla-cosim run"
            )
    scn = load_scenario(args.scenario or _default_scenario())
    check_output_dir(args.out, "--out")
    try:
        paths = plot_experiment(
            recs, args.out, rho=rho_of(scn), prefix=args.prefix, window=args.window
        )
    except ValueError as exc:
        raise CosimError(f"--window: {exc}") from None
    print("plots: " + ", ".join(str(p) for p in paths))
    return 0
