"""``emla-cosim`` command line: argument parsing and dispatch only.

The options every command of a kind shares are declared once, as argparse parents
(``_parents``); what a command does is its ``cmd_<command>`` in ``cosim.commands`` (the tuning
commands' in ``cosim.tuning_commands``).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

from cosim import commands as C
from cosim import tuning_commands as T
from cosim import version
from cosim.base.errors import CosimError, RunInterrupted, SimulationAborted
from cosim.base.values import (
    fraction,
    interface_value,
    non_negative_integer,
    positive_integer,
    positive_number,
)
from cosim.engine.lifecycle import exit_if_stock_bridge_loaded, signal_name
from cosim.engine.supervision import CHECK_TIMEOUT_S
from cosim.engine.supervision import add_arguments as supervision_args
from cosim.system.description import ALGORITHMS
from cosim.tuning.convergence import EVALS_PER_GAIN, STOP_TOL
from cosim.tuning.objective import (
    DEFAULT_BOUND_MARGIN,
    DEFAULT_DELAY_MARGIN,
    DEFAULT_OBJECTIVE,
    OBJECTIVES,
)
from cosim.tuning.tune import OPTIMIZERS
from emla_spec import registry
from emla_spec.registry import CONTROLLER_KEYS

DEFAULT_FMU_DIR = C.DEFAULT_FMU_DIR
DEFAULT_OUT = C.DEFAULT_OUT

INTERFACE_HELP = (
    "how the controller drives the plant: voltage (it closes the current loop and writes "
    "u_q, u_d) or torque (it writes tau_ref to the servo drive's fast current loop, as on "
    "the paper's rig; docs/controller.md \"Interfaces\"); default: the scenario's "
    "'interface' key, else " + registry.DEFAULT_INTERFACE.key
)


def _interface_options(group: argparse.ArgumentParser) -> None:
    """``--interface`` and ``--any-interface``, in each group of options that has them."""
    group.add_argument(
        "--interface",
        type=interface_value,
        choices=list(registry.INTERFACES.values()),
        default=None,
        help=INTERFACE_HELP,
    )
    group.add_argument(
        "--any-interface",
        action="store_true",
        help="use gains files tuned for the other interface too (refused by default: one "
        "interface's gains are usually outside the other's stability margin)",
    )


def _parents() -> dict[str, argparse.ArgumentParser]:
    """The shared option groups, each declared once."""

    def group() -> argparse.ArgumentParser:
        return argparse.ArgumentParser(add_help=False)

    fmus = group()
    fmus.add_argument(
        "--fmu-dir",
        type=Path,
        default=DEFAULT_FMU_DIR,
        help="where the FMUs are (built there when missing or out of date)",
    )
    quiet = group()
    quiet.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    interface = group()
    _interface_options(interface)
    loop = group()
    loop.add_argument(
        "--algorithm",
        choices=ALGORITHMS,
        default=None,
        help="master algorithm: jacobi (the drive's one-sample computation "
        "delay, what every FMI host does) or gauss-seidel (zero delay); "
        "default: the scenario's 'algorithm' key, else jacobi",
    )
    loop.add_argument(
        "--extra-delay",
        type=float,
        default=None,
        metavar="SECONDS",
        help="extra transport delay of the controller's command, a whole number of steps "
        "(0.001: one more sample), on top of the loop's timing; default: the scenario's "
        "'extra_delay' key, else 0 (docs/cosim.md, \"Delay margin\")",
    )
    _interface_options(loop)
    ssp = group()
    ssp.add_argument(
        "--stop-time",
        type=positive_number,
        default=None,
        help="SSP archive only: stop time [s] (default: the SSD's DefaultExperiment stopTime)",
    )
    ssp.add_argument(
        "--step-size",
        type=positive_number,
        default=None,
        help="SSP archive only: communication step [s] (default: the SSD's "
        "step annotation, else the FMUs' common DefaultExperiment step)",
    )
    objective = group()
    objective.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default=DEFAULT_OBJECTIVE,
        help="eq67n+bounds (default): eq 67 normalised by rho_1, rho_2 "
        "plus the constraint terms; eq67+bounds: eq 67 as written "
        "plus them; eq67: the paper's alone (docs/tuning.md)",
    )
    objective.add_argument(
        "--delay-margin",
        type=non_negative_integer,
        default=DEFAULT_DELAY_MARGIN,
        metavar="SAMPLES",
        help="the cost of a candidate is the larger of the loop's and the loop's with this "
        f"many more samples of command delay (default {DEFAULT_DELAY_MARGIN}; 0: the loop's "
        'alone; docs/tuning.md, "Delay margin")',
    )
    objective.add_argument(
        "--bound-margin",
        type=fraction,
        default=DEFAULT_BOUND_MARGIN,
        metavar="FRACTION",
        help="the constraint terms count each error's excess over (1 - FRACTION) of its "
        f'bound (default {DEFAULT_BOUND_MARGIN:g}; docs/tuning.md, "Bound margin")',
    )
    objective.add_argument(
        "--relax-caps",
        action="store_true",
        help="search the DRS-BLF's epsilon_1, epsilon_2 up to their stability limits over "
        "the gain margin, without the barrier's feasibility caps (docs/tuning.md)",
    )
    budget = group()
    budget.add_argument(
        "--optimizer",
        choices=OPTIMIZERS,
        default="jaya",
        help="jaya (the paper's Algorithm 3, default) or cma (CMA-ES, pycma), "
        "on the same boxes, objective and margin check (docs/tuning.md)",
    )
    budget.add_argument(
        "--population",
        type=positive_integer,
        default=15,
        help="candidates per generation (Jaya's population, CMA-ES's lambda)",
    )
    budget.add_argument(
        "--generations",
        type=non_negative_integer,
        default=None,
        help="maximum generations after the initial one (default: enough for "
        "--evals-per-gain evaluations per tuned gain)",
    )
    budget.add_argument(
        "--evals-per-gain",
        type=positive_number,
        default=EVALS_PER_GAIN,
        help=f"maximum budget per tuned gain (default {EVALS_PER_GAIN}: the "
        "budget scales with the number of gains)",
    )
    budget.add_argument(
        "--stop-tol",
        type=float,
        default=STOP_TOL,
        help=f"stop once the best cost improved by less than this share over "
        f"the last third of the evaluations (default {STOP_TOL}; 0: "
        "run the whole budget)",
    )
    executor = group()
    executor.add_argument(
        "--workers", type=positive_integer, default=2, help="local worker processes"
    )
    executor.add_argument(
        "--scheduler",
        default=None,
        help="Dask scheduler address (tcp://host:8786) instead of local workers",
    )
    provenance = group()
    provenance.add_argument("--command-line", default=None, help=argparse.SUPPRESS)
    recordings = group()
    recordings.add_argument(
        "--full-precision",
        action="store_true",
        help="NPZ recordings in float64 (default: float32 channels, "
        "float64 time; about half the size)",
    )
    recordings.add_argument(
        "--deflate",
        action="store_true",
        help="deflate the NPZ recordings (zlib level 1: a third to two fifths smaller, "
        "about a sixth more instructions per step; default: stored)",
    )
    return {
        "fmus": fmus,
        "quiet": quiet,
        "loop": loop,
        "interface": interface,
        "ssp": ssp,
        "objective": objective,
        "budget": budget,
        "executor": executor,
        "provenance": provenance,
        "recordings": recordings,
    }


def build_parser() -> argparse.ArgumentParser:
    P = _parents()
    ap = argparse.ArgumentParser(prog="emla-cosim", description="DRS-BLF EMLA co-simulation")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    ap.add_argument(
        "--version", action="version", version=f"emla-cosim {version()}", help="print the version"
    )
    sub = ap.add_subparsers(dest="command")

    def command(name, help_, *parents, func):
        p = sub.add_parser(name, help=help_, parents=[P[k] for k in parents])
        p.set_defaults(func=func)
        return p

    p = command(
        "build", "build every FMU into build/fmus and validate it", "fmus", func=C.cmd_build
    )
    p.add_argument(
        "--cross-check",
        action="store_true",
        help="also write the FMI cross-check tree (references, inputs and the FMUs) into --out",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("cross-check"),
        help="root of the cross-check tree (default: cross-check/ in the current folder)",
    )
    p.add_argument(
        "--bridge",
        choices=("patched", "stock"),
        default=None,
        help="the FMU binary: pythonfmu's export library built with this "
        "project's patches (default) or pythonfmu's stock one (docs/fmi-build.md)",
    )
    p.add_argument(
        "--fmi",
        default="2",
        metavar="VERSIONS",
        help="the FMI versions to build: 2 (the default), 3 or 2,3; the FMI 3.0 FMUs "
        "(pythonfmu3) go into --fmu3-dir (docs/fmi3.md)",
    )
    p.add_argument(
        "--fmu3-dir",
        type=Path,
        default=Path("build") / "fmus3",
        help="folder of the FMI 3.0 FMUs (default: build/fmus3)",
    )

    p = command(
        "run",
        "run a scenario (default: the paper's experiment) or any SSP 1.0 archive",
        "ssp",
        "fmus",
        "quiet",
        "loop",
        "recordings",
        func=C.cmd_run,
    )
    p.add_argument(
        "scenario", nargs="?", type=Path, help="scenario TOML (scenarios/paper.toml) or SYSTEM.ssp"
    )
    p.add_argument(
        "--controller",
        choices=["both", *CONTROLLER_KEYS],
        default="both",
        help="one controller (default: every controller of the scenario)",
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results folder")
    p.add_argument(
        "--gains",
        type=Path,
        action="append",
        help="tuned gains (JSON or .ssv from 'emla-cosim tune'); repeatable",
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument(
        "--csv",
        action="store_true",
        help="also write the recordings as CSV (about 130 MB each for the paper "
        "scenario; NPZ is always written)",
    )
    supervision_args(p, default_timeout=None)

    T.add_parsers(command)

    p = command(
        "check",
        "run scenarios (or SSP archives) and exit non-zero if a criterion "
        "fails or a run does not finish",
        "ssp",
        "fmus",
        "loop",
        "recordings",
        func=C.cmd_check,
    )
    p.add_argument("scenarios", nargs="+", type=Path)
    p.add_argument("--out", type=Path, default=None, help="also save recordings here")
    p.add_argument(
        "--junit-xml",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write a JUnit XML report (one testcase per scenario, "
        "controller and criterion) for CI dashboards",
    )
    supervision_args(p, default_timeout=CHECK_TIMEOUT_S)

    p = command(
        "export-ssp",
        "write the closed loop as an SSP archive",
        "fmus",
        "interface",
        func=C.cmd_export_ssp,
    )
    p.add_argument("scenario", nargs="?", type=Path)
    p.add_argument("--controller", choices=CONTROLLER_KEYS, default=registry.paper().key)
    p.add_argument("-o", "--output", type=Path, default=Path("build") / "emla_closed_loop.ssp")
    p.add_argument("--gains", type=Path, action="append", help="tuned gains (JSON or .ssv)")
    p.add_argument(
        "--system-outputs",
        action="store_true",
        help="also the loop's signals (x, x_ref, u_q...) as the system's outputs, connected "
        "from the components, for fmucontainer; ecos 0.7.2 and libcosim 0.0.6 refuse such an "
        "archive (docs/ssp.md)",
    )

    p = command(
        "export-fmu",
        "write the closed loop as one FMI 2.0 Co-Simulation FMU (needs the 'container' extra)",
        "fmus",
        "loop",
        func=C.cmd_export_fmu,
    )
    p.add_argument("scenario", nargs="?", type=Path)
    p.add_argument(
        "--controller",
        default=registry.paper().key,
        help=f"one of {', '.join(CONTROLLER_KEYS)} (default {registry.paper().key})",
    )
    p.add_argument("--gains", type=Path, action="append", help="tuned gains (JSON or .ssv)")
    p.add_argument("--out", type=Path, required=True, metavar="LOOP.fmu")
    p.add_argument(
        "--load-input",
        action="store_true",
        help="leave the load profile out: the load force F_L is an input the host drives",
    )

    p = command("plot", "plot saved recordings (.npz or .csv)", func=C.cmd_plot)
    p.add_argument("recordings", nargs="+", type=Path)
    p.add_argument("--scenario", type=Path, default=None)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--prefix", default="replot")
    p.add_argument(
        "--window",
        type=_window,
        default=None,
        metavar="T0:T1",
        help="plot only T0 <= t <= T1 [s], at full resolution (default: the "
        "whole run with zooms on the start, the load step and one stroke)",
    )
    return ap


def _window(text: str) -> tuple[float, float]:
    """``T0:T1`` (seconds) of ``plot --window``."""
    a, sep, b = text.partition(":")
    try:
        t0, t1 = float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected T0:T1 in seconds, e.g. 160:170"
        ) from None
    if not sep or not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected T0:T1 with T0 < T1, both finite")
    return t0, t1


def console_main() -> None:
    """The ``emla-cosim`` command (and ``python -m cosim.cli``): ``main``, then exit
    (``cosim.engine.lifecycle.exit_if_stock_bridge_loaded``: the stock FMU binary's exit)."""
    rc = main()
    exit_if_stock_bridge_loaded(rc)
    sys.exit(rc)


def _say_saved(rec) -> None:
    """Where the rows of an aborted run went (only what was written is said)."""
    saved = getattr(rec, "saved", None) if rec is not None else None
    if saved:
        print(
            f"emla-cosim: {len(rec)} recorded rows were saved: " + ", ".join(str(p) for p in saved),
            file=sys.stderr,
        )
        if getattr(rec, "kept_whole", None):
            print(
                f"emla-cosim: the complete recording of an earlier run is kept: "
                f"{rec.kept_whole}, with its metrics and plots",
                file=sys.stderr,
            )
    elif rec is not None:
        print(
            f"emla-cosim: {len(rec)} rows were recorded; none saved (no output folder)",
            file=sys.stderr,
        )


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if args.command is None:
        args = ap.parse_args(["run", *(argv or [])])
    try:
        return args.func(args)
    except RunInterrupted as exc:
        signum = getattr(exc, "signum", 2)
        how = "interrupted" if signum == 2 else f"terminated ({signal_name(signum)})"
        print(f"emla-cosim: {how}: {exc}", file=sys.stderr)
        _say_saved(exc.result)
        return 128 + signum
    except SimulationAborted as exc:
        print(f"emla-cosim: run stopped: {exc}", file=sys.stderr)
        _say_saved(exc.result)
        return 2
    except (CosimError, ValueError) as exc:
        print(f"emla-cosim: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file or folder the checks above did not foresee
        where = f" {exc.filename}" if exc.filename else ""
        print(f"emla-cosim: error:{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("emla-cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    console_main()
