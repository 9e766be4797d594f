"""Instructions per co-simulation step of a scenario as ``emla-cosim run`` runs it.

``emla-cosim run <scenario> --controller drs-blf --no-plots -q`` under callgrind (one
OpenBLAS thread, ``benchmarks/_callgrind.py``) for two run lengths, differenced: what a
step of the whole command costs, the master's loop, every recorded channel, the metrics
and the NPZ saved, without the start-up, the FMU build and loading and the
initialization.  The scenario is copied with its ``duration`` set to each length (its
gains files found where the original finds them); the load and the trajectory are the
scenario's, so the lengths should both reach past its load's onset or both stop before.

    python benchmarks/bench_run.py [--scenario scenarios/short.toml]
                                   [--interfaces voltage,torque] [--steps 2000,12000]
                                   [--controller drs-blf]
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

import _callgrind  # benchmarks/_callgrind.py

REPO = Path(__file__).resolve().parents[1]


def scaled_scenario(scenario: Path, seconds: float, folder: Path) -> Path:
    """A copy of ``scenario`` in ``folder`` with ``duration = seconds``, its relative
    ``file = "..."`` paths made absolute (relative to the original's folder)."""
    text = scenario.read_text()
    text, n = re.subn(r"(?m)^duration\s*=.*$", f"duration = {seconds!r}", text)
    if n != 1:
        raise SystemExit(f"{scenario}: no top-level 'duration = ...' line to scale")
    base = scenario.resolve().parent

    def absolute(m: re.Match) -> str:
        path = Path(m.group(2))
        return m.group(1) + (path if path.is_absolute() else base / path).as_posix() + '"'

    text = re.sub(r'(?m)^(file\s*=\s*")([^"]+)"', absolute, text)
    out = folder / f"{scenario.stem}_{seconds:g}s.toml"
    out.write_text(text)
    return out


def child(args) -> None:
    """One ``emla-cosim run`` of ``--steps`` steps (under callgrind: ``per_step``)."""
    from cosim.cli import main as cli_main
    from cosim.experiment.scenario import load_scenario

    scenario = Path(args.scenario)
    h = load_scenario(scenario, interface=args.interface).step_size
    with tempfile.TemporaryDirectory() as tmp:
        scn = scaled_scenario(scenario, args.steps * h, Path(tmp))
        argv = ["run", str(scn), "--controller", args.controller, "--no-plots", "-q"]
        argv += ["--interface", args.interface, "--out", str(Path(tmp) / "out")]
        if args.fmu_dir:
            argv += ["--fmu-dir", str(args.fmu_dir)]
        rc = cli_main(argv)
    if rc:
        raise SystemExit(rc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--interface", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--scenario", default=str(REPO / "scenarios" / "short.toml"))
    ap.add_argument("--interfaces", default="voltage,torque")
    ap.add_argument("--controller", default="drs-blf")
    ap.add_argument("--fmu-dir", type=Path, default=None)
    ap.add_argument(
        "--instruction-steps",
        default="2000,12000",
        help="the two run lengths (steps) the instruction count is differenced over",
    )
    args = ap.parse_args()
    if args.steps is not None:
        return child(args)
    why = _callgrind.available()
    if why:
        raise SystemExit(f"instructions per step: cannot measure ({why})")
    short, long = (int(s) for s in args.instruction_steps.split(","))
    # the FMUs built now if a source is newer, into the folder both runs are given (the
    # runs start in benchmarks/): a build inside one of the two measured runs would be
    # counted as that run's steps
    from cosim.experiment.runner import ensure_fmus

    fmu_dir = ensure_fmus((args.fmu_dir or REPO / "build" / "fmus").resolve())
    for interface in [s.strip() for s in args.interfaces.split(",") if s.strip()]:
        argv = [Path(__file__).name, "--scenario", str(Path(args.scenario).resolve())]
        argv += ["--interface", interface, "--controller", args.controller]
        argv += ["--fmu-dir", str(fmu_dir)]
        ir = _callgrind.per_step(argv, "--steps", short, long)
        print(
            f"{Path(args.scenario).stem} scenario, {interface} interface, {args.controller}, "
            f"as emla-cosim run runs it: {ir / 1e3:6.1f} k instructions per step "
            f"(callgrind, steps {short}-{long})",
            flush=True,
        )


if __name__ == "__main__":
    sys.exit(main())
