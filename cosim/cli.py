"""``emla-cosim`` command line: argument parsing and dispatch only."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .errors import CosimError, SimulationAborted

DEFAULT_FMU_DIR = Path("build") / "fmus"
DEFAULT_OUT = Path("results")


def _default_scenario() -> Path:
    local = Path("scenarios") / "paper.toml"
    if local.exists():
        return local
    from .scenario import PACKAGE_SCENARIOS

    return PACKAGE_SCENARIOS / "paper.toml"


def cmd_build(args) -> int:
    import build_fmu

    argv = ["--dest", str(args.fmu_dir)]
    rc = build_fmu.main(argv)
    if rc == 0 and args.cross_check:
        build_fmu.main(["--dest", str(args.fmu_dir), "--cross-check"])
    return rc


def cmd_run(args) -> int:
    from .experiment import LABELS, ensure_fmus, rho_of, run_scenario, table
    from .plots import plot_experiment
    from .scenario import load_scenario

    scn = load_scenario(args.scenario or _default_scenario())
    fmu_dir = ensure_fmus(args.fmu_dir)
    controllers = scn.controllers if args.controller == "both" else [args.controller]
    print(f"scenario {scn.name}: {scn.description or scn.path}", flush=True)
    results = run_scenario(scn, fmu_dir, args.out, controllers=controllers,
                           progress=not args.quiet)
    print()
    print(table(results))
    for c, (_, figs, failed) in results.items():
        print(f"{LABELS[c]}: {figs['real_time_factor']:.1f}x real time; criteria "
              + ("passed" if not failed else "FAILED: " + "; ".join(failed)))
    if not args.no_plots:
        paths = plot_experiment({LABELS[c]: rec for c, (rec, _, _) in results.items()},
                                args.out, rho=rho_of(scn, "drs-blf"), prefix=scn.name)
        print("plots: " + ", ".join(str(p) for p in paths))
    print(f"recordings and metrics in {args.out}/")
    return 0


def cmd_check(args) -> int:
    from .experiment import LABELS, ensure_fmus, run_scenario
    from .scenario import load_scenario

    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    n_fail = 0
    for path in args.scenarios:
        scn = load_scenario(path)
        results = run_scenario(scn, fmu_dir, args.out, progress=False)
        for c, (_, _figs, failed) in results.items():
            if failed:
                n_fail += 1
                print(f"FAIL {path} [{LABELS[c]}]: " + "; ".join(failed))
            else:
                print(f"PASS {path} [{LABELS[c]}] ({len(scn.criteria_for(c))} criteria)")
    return 1 if n_fail else 0


def cmd_export_ssp(args) -> int:
    from .experiment import ensure_fmus
    from .scenario import load_scenario
    from .ssp import export_ssp

    scn = load_scenario(args.scenario or _default_scenario())
    fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
    path = export_ssp(scn, args.controller, fmu_dir, args.output)
    print(f"wrote {path}")
    return 0


def cmd_plot(args) -> int:
    from .experiment import rho_of
    from .plots import plot_experiment
    from .recording import Recording
    from .scenario import load_scenario

    recs = {}
    for p in args.recordings:
        rec = Recording.load(Path(p))
        label = "PID" if "pid" in Path(p).stem.lower() else "DRS-BLF"
        recs[label] = rec
    scn = load_scenario(args.scenario or _default_scenario())
    paths = plot_experiment(recs, args.out, rho=rho_of(scn, "drs-blf"), prefix=args.prefix)
    print("plots: " + ", ".join(str(p) for p in paths))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="emla-cosim", description="DRS-BLF EMLA co-simulation")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = ap.add_subparsers(dest="command")

    p = sub.add_parser("build", help="build every FMU into build/fmus and validate it")
    p.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    p.add_argument("--cross-check", action="store_true",
                   help="also regenerate the FMI cross-check artifacts")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("run", help="run a scenario (default: the paper's experiment)")
    p.add_argument("scenario", nargs="?", type=Path, help="scenario TOML (scenarios/paper.toml)")
    p.add_argument("--controller", choices=["both", "drs-blf", "pid"], default="both")
    p.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results folder")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("check", help="run scenarios and exit non-zero if a criterion fails")
    p.add_argument("scenarios", nargs="+", type=Path)
    p.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    p.add_argument("--out", type=Path, default=None, help="also save recordings here")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("export-ssp", help="write the closed loop as an SSP archive")
    p.add_argument("scenario", nargs="?", type=Path)
    p.add_argument("--controller", choices=["drs-blf", "pid"], default="drs-blf")
    p.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR)
    p.add_argument("-o", "--output", type=Path, default=Path("build") / "emla_closed_loop.ssp")
    p.set_defaults(func=cmd_export_ssp)

    p = sub.add_parser("plot", help="plot saved recordings (.npz or .csv)")
    p.add_argument("recordings", nargs="+", type=Path)
    p.add_argument("--scenario", type=Path, default=None)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--prefix", default="replot")
    p.set_defaults(func=cmd_plot)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command is None:
        args = ap.parse_args(["run", *(argv or [])])
    try:
        return args.func(args)
    except SimulationAborted as exc:
        print(f"emla-cosim: run stopped: {exc}", file=sys.stderr)
        if exc.result is not None:
            print(f"emla-cosim: {len(exc.result)} recorded rows were saved", file=sys.stderr)
        return 2
    except (CosimError, ValueError) as exc:
        print(f"emla-cosim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("emla-cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
