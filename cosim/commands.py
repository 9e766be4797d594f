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

from cosim.base.errors import CosimError
from cosim.base.fsio import check_output_dir
from cosim.experiment.gains import read_gain_file
from emla_spec import registry
from emla_spec.registry import LABELS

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
    from cosim.experiment.scenario import PACKAGE_SCENARIOS

    return PACKAGE_SCENARIOS / "paper.toml"


def cmd_build(args) -> int:
    import fmu_build
    from cosim.engine.cross_check_loop import write_cross_check

    check_output_dir(args.fmu_dir, "--fmu-dir")
    argv = ["--dest", str(args.fmu_dir)]
    if args.bridge:
        argv += ["--bridge", args.bridge]
    from fmu_build.build_cli import fmi_versions

    fmi = getattr(args, "fmi", "2")
    try:
        versions = fmi_versions(fmi)
    except ValueError as exc:
        raise CosimError(str(exc)) from None
    if versions != ("2",):  # FMI 3.0 too: into --fmu3-dir
        check_output_dir(args.fmu3_dir, "--fmu3-dir")
        argv += ["--fmi", ",".join(versions), "--dest3", str(args.fmu3_dir)]
    if args.cross_check:  # one build: the tree is written from the FMUs just built
        check_output_dir(args.out, "--out")
        argv += ["--cross-check", "--out", str(args.out)]
    rc = fmu_build.main(argv, cross_check=write_cross_check)
    if rc == 0:  # the master's compiled loop too, so that no run waits for its build
        from cosim.engine.compiled_loop import prepare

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
    from cosim.experiment.byo import run_ssp
    from cosim.ssp.reader import load_ssp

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
    from cosim.engine.supervision import from_args
    from cosim.experiment.checks import non_finite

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
    from cosim.results.table import ROW_LABELS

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
    """The recording formats of ``run``: ``cosim.results.recording.formats_of`` the flags."""
    from cosim.results.recording import formats_of

    return formats_of(
        full_precision=getattr(args, "full_precision", False),
        deflate=getattr(args, "deflate", False),
        csv=getattr(args, "csv", False),
    )


def cmd_run(args) -> int:
    from cosim.experiment.runner import (
        ensure_fmus,
        paper_parameters,
        rho_of,
        run_scenario,
        table,
    )
    from cosim.experiment.scenario import load_scenario
    from cosim.results.plots import plot_experiment  # matplotlib: only when plotting

    _ssp_options_only_for_ssp(args, _is_ssp(args.scenario))
    if _is_ssp(args.scenario):
        return cmd_run_ssp(args)
    scn = load_scenario(
        args.scenario or _default_scenario(),
        interface=args.interface,
        any_interface=args.any_interface,
    )
    controllers = scn.controllers if args.controller == "both" else [args.controller]
    _apply_gain_files(scn, args.gains, controllers, args.any_interface)
    _apply_algorithm(scn, args.algorithm, args.extra_delay)
    check_output_dir(args.out, "--out")
    fmu_dir = ensure_fmus(args.fmu_dir)
    print(
        f"scenario {scn.name}: {scn.description or scn.path} [{scn.algorithm}] "
        f"({scn.interface} interface)",
        flush=True,
    )
    from cosim.engine.supervision import from_args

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
            from cosim.results.plots import plot_signals  # matplotlib: only when plotting

            for c, (rec, _, _) in results.items():
                own = [n for n in rec.names if n.partition(".")[0] in scn.components]
                if own:
                    sub = _subset(rec, own)
                    paths += plot_signals(sub, args.out, prefix=f"{scn.name}_{c}")
        print("plots: " + ", ".join(str(p) for p in paths))
    from cosim.results.page import write_results_page

    page = write_results_page(args.out, scn, results, [] if args.no_plots else paths, labels=LABELS)
    print(f"recordings and metrics in {args.out}/; results page {page}")
    failed = [LABELS.get(c, c) for c, (_, _, fail) in results.items() if fail]
    if failed:  # as `check`: 1 when a criterion failed (the results are all saved)
        print(f"criteria failed: {', '.join(failed)} (exit 1)", file=sys.stderr)
        return 1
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


def _apply_algorithm(scn, algorithm, extra_delay=None) -> None:
    """--algorithm and --extra-delay: override the scenario's ``algorithm`` and
    ``extra_delay`` keys (docs/cosim.md, "Timing" and "Delay margin")."""
    if algorithm is not None:
        scn.algorithm = algorithm
    if extra_delay is not None:
        scn.set_extra_delay(extra_delay)


def _apply_gain_files(scn, files, controllers, any_interface: bool = False) -> None:
    """--gains FILE: a tuning output (JSON or .ssv) replaces that controller's parameters
    (``cosim.experiment.gains``: the controller from the file's content, its values checked;
    a file tuned for another interface than the run's refused unless ``any_interface``)."""
    for f in files or ():
        gains = read_gain_file(
            Path(f), controllers, interface=scn.interface, any_interface=any_interface
        )
        scn.apply_gains(gains)


def _scenario_path(name: str) -> Path:
    local = Path("scenarios") / name
    if local.exists():
        return local
    from cosim.experiment.scenario import PACKAGE_SCENARIOS

    return PACKAGE_SCENARIOS / name


def _subset(rec, names):
    from cosim.results.recording import Recording

    return Recording(
        ["time", *names], rec.data[:, [rec.names.index(n) for n in ["time", *names]]], rec.meta
    )


def cmd_check(args) -> int:
    """Every scenario run and judged: PASS, FAIL or ERROR each (cosim.experiment.checks)."""
    from cosim.experiment.checks import main_check
    from cosim.experiment.runner import ensure_fmus
    from cosim.experiment.scenario import load_scenario
    from cosim.ssp.reader import load_ssp

    _ssp_options_only_for_ssp(args, any(_is_ssp(p) for p in args.scenarios))
    return main_check(
        args,
        load_scenario=lambda p: load_scenario(
            p, interface=args.interface, any_interface=args.any_interface
        ),
        load_ssp=load_ssp,
        is_ssp=_is_ssp,
        ensure_fmus=ensure_fmus,
        labels=LABELS,
    )


def cmd_export_ssp(args) -> int:
    from cosim.experiment.runner import ensure_fmus
    from cosim.experiment.scenario import load_scenario
    from cosim.ssp.export import export_ssp

    scn = load_scenario(
        args.scenario or _default_scenario(),
        interface=args.interface,
        any_interface=args.any_interface,
    )
    _apply_gain_files(scn, args.gains, [args.controller], args.any_interface)
    if Path(args.output).is_dir():
        raise CosimError(f"-o {args.output}: is a folder; give the archive's file name")
    check_output_dir(Path(args.output).parent, "-o folder")
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    notes: list[str] = []
    path = export_ssp(
        scn,
        args.controller,
        fmu_dir,
        args.output,
        notes=notes,
        system_outputs=args.system_outputs,
    )
    print(
        f"wrote {path} (the FMUs start with the scenario's values: no parameter set "
        "needs to be named)"
    )
    for line in notes:
        print(line)
    return 0


def cmd_export_fmu(args) -> int:
    """The closed loop as one FMU (``cosim.ssp.container``); every refusal before a build."""
    from cosim.experiment.runner import ensure_fmus
    from cosim.experiment.scenario import load_scenario
    from cosim.ssp.container import check_request, export_fmu

    scn = load_scenario(
        args.scenario or _default_scenario(),
        interface=args.interface,
        any_interface=args.any_interface,
    )
    check_request(scn, args.controller, args.out)
    _apply_gain_files(scn, args.gains, [args.controller], args.any_interface)
    _apply_algorithm(scn, args.algorithm, args.extra_delay)
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    notes: list[str] = []
    path = export_fmu(
        scn, args.controller, fmu_dir, args.out, load_input=args.load_input, notes=notes
    )
    print(
        f"wrote {path}: scenario {scn.name}, {args.controller}, {scn.interface.key} interface, "
        f"{scn.algorithm}; {scn.duration:g} s at {scn.step_size:g} s"
        + ("; F_L is an input" if args.load_input else "")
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
    from cosim.experiment.runner import rho_of
    from cosim.experiment.scenario import load_scenario
    from cosim.experiment.toml_values import check_name
    from cosim.results.plots import plot_experiment  # matplotlib: only when plotting
    from cosim.results.recording import Recording

    check_name("--prefix", args.prefix)
    recs = {}
    for p in args.recordings:
        rec = Recording.load(Path(p))
        if len(rec) == 0:
            raise CosimError(
                f"recording {p} has no rows: nothing to plot (its run stopped before its "
                "first recorded step)"
            )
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
