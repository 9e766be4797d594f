"""FMI cross-check artifacts (docs/fmus/README.md, "Cross-check"): for every product FMU,
its inputs, fmpy's reference result and the README of the fmi-cross-check layout.

The inputs of the plant and the controllers are the signals of a closed loop, which the
caller supplies (``closed_loop(controller, n_steps)``): the build runs no closed loop of
its own.  ``cosim.engine.cross_check_loop.write_cross_check`` passes the master's direct loop;
``python build_fmu.py --cross-check`` and ``emla-cosim build --cross-check`` call that."""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from fmu_src.vartable import FIXED_STEP

from .specs import FmuBuildError

#: the signals of a closed loop at t_k = k * FIXED_STEP, k = 0..n_steps, by channel name
#: ("time", "x_ref", "v_ref", "x", "v", "i_q", "i_d", "u_q", "u_d", "F_L")
ClosedLoop = Callable[[str, int], Mapping[str, Sequence[float]]]

#: fmi-cross-check layout: fmus/<FMI version>/<type>/<platform>/<tool>/<version>/<Model>/;
#: the tree is written into the current folder (``cross-check/``) unless told otherwise,
#: never beside an installed package
CROSS_CHECK_DIR = Path("cross-check")
CROSS_CHECK_TOOL = ("emla-cosim", "0.1.0")
CROSS_CHECK_PLATFORM = "linux64"

#: Closed-loop scenario whose signals become the input files of the plant and the two
#: controllers: a 10 mm move in 0.5 s and a 5 kN load step, default parameters everywhere.
XC_WAYPOINTS = "0:0.05; 0.2:0.05; 0.7:0.06; 1:0.06"
XC_LOAD = "0:0; 0.5:0; 0.55:5000; 1:5000"


@dataclass(frozen=True)
class CrossCheckCase:
    """One model's cross-check run: time window and where its inputs come from."""

    model: str
    start_time: float
    stop_time: float
    inputs: tuple[str, ...]
    source: str  # closed-loop controller ("drs-blf", "pid") or "none"
    note: str
    step_size: float = FIXED_STEP  # communication step of the reference (StepSize)


CROSS_CHECK_CASES: tuple[CrossCheckCase, ...] = (
    CrossCheckCase(
        "EmlaPlant",
        0.0,
        1.0,
        ("u_q", "u_d", "F_L"),
        "drs-blf",
        "Voltages and load of a direct closed loop (DRS-BLF, default gains) tracking "
        f"the reference '{XC_WAYPOINTS}' under the load '{XC_LOAD}'; default plant "
        "parameters (flux harmonics, supply disturbance, quantization and measurement "
        "noise on, seed 0), so the outputs reproduce that closed loop's plant signals "
        "exactly.",
    ),
    CrossCheckCase(
        "DrsBlfController",
        0.0,
        1.0,
        ("x_ref", "v_ref", "x", "v", "i_q", "i_d"),
        "drs-blf",
        "References and plant measurements of the same DRS-BLF closed loop; default gains.",
    ),
    CrossCheckCase(
        "PidController",
        0.0,
        1.0,
        ("x_ref", "v_ref", "x", "v", "i_q", "i_d"),
        "pid",
        "References and plant measurements of the same scenario run with the PID "
        "baseline (default gains).",
    ),
    CrossCheckCase(
        "QuinticTrajectory",
        0.0,
        8.0,
        (),
        "none",
        "No inputs (the input file holds only the time column); default waypoints (the "
        "paper's profile): the hold at 0.05 m and the start of the first forward move at "
        "5 s.",
    ),
    CrossCheckCase(
        "LoadProfile",
        0.0,
        166.4,
        (),
        "none",
        "No inputs (the input file holds only the time column); default profile (the "
        "paper's load): no load, then the 0 -> 25 kN ramp from 165 s to 166 s.  "
        "Communication step 0.256 s (256 internal 1 ms steps each; the profile is exact at "
        "any time) so that the reference stays small (the rules' limit is 1 MB).",
        step_size=0.256,
    ),
)


def fmpy_runner_interval(case: CrossCheckCase) -> float:
    """The communication step fmpy's cross-check runner uses for *case*: ``simulate_fmu``
    without an output interval takes the DefaultExperiment's stepSize (1 ms) and doubles
    it until the run has at most 1000 steps."""
    interval = FIXED_STEP
    while (case.stop_time - case.start_time) / interval > 1000:
        interval *= 2
    return interval


def check_case(case: CrossCheckCase) -> None:
    """The rules' start time (0, the DefaultExperiment's, which importers use) and stop
    times every importer reaches: a whole number of the reference's step and of the step
    fmpy's runner picks (fmpy takes no partial last step of a fixed-step FMU)."""
    if case.start_time != 0.0:
        raise FmuBuildError(f"{case.model}: StartTime {case.start_time!r} must be 0.0")
    for what, step in (
        ("StepSize", case.step_size),
        ("fmpy's runner interval", fmpy_runner_interval(case)),
    ):
        n = round(case.stop_time / step)
        if abs(n * step - case.stop_time) > 1e-9 * case.stop_time:
            raise FmuBuildError(
                f"{case.model}: StopTime {case.stop_time!r} is not a whole "
                f"number of {what} {step!r}"
            )


def cross_check_model_dir(out_dir, model: str) -> Path:
    tool, version = CROSS_CHECK_TOOL
    return Path(out_dir) / "fmus" / "2.0" / "cs" / CROSS_CHECK_PLATFORM / tool / version / model


def _fmt(value) -> str:
    if isinstance(value, (bool, int)) and not isinstance(value, float):
        return str(int(value))
    return repr(float(value))


def write_csv_exact(path: Path, columns: Sequence[str], rows: Iterable[Sequence]) -> None:
    """Cross-check CSV (the rules' appendix B): header ``"time","<name>",...`` (names in
    double quotes), comma-separated, unquoted numbers as repr (exact)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="\n") as fh:
        fh.write(",".join(f'"{c}"' for c in columns) + "\n")
        for row in rows:
            fh.write(",".join(_fmt(v) for v in row) + "\n")


def read_csv_columns(path) -> tuple[list[str], list[list[float]]]:
    """(header, rows as floats) of a CSV written by :func:`write_csv_exact`."""
    lines = Path(path).read_text().splitlines()
    header = [h.strip().strip('"') for h in lines[0].split(",")]
    return header, [[float(x) for x in ln.split(",")] for ln in lines[1:] if ln.strip()]


def _input_array(path: Path):
    import numpy as np  # slow import, only when used (stdlib-only at import)

    header, rows = read_csv_columns(path)
    dtype = [(name, np.float64) for name in header]
    return np.array([tuple(r) for r in rows], dtype=dtype), header[1:]


def simulate_reference(fmu: Path, case: CrossCheckCase, in_csv: Path):
    """fmpy ``simulate_fmu`` of *fmu* as the cross-check rules prescribe: default start
    values, inputs from *in_csv*, every output, output interval (= communication step)
    the case's ``step_size``."""
    # slow import, only when used (the package is stdlib-only at import time)
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(str(fmu))
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    signals, names = _input_array(in_csv)
    result = simulate_fmu(
        str(fmu),
        start_time=case.start_time,
        stop_time=case.stop_time,
        output_interval=case.step_size,
        input=signals if names else None,
        output=outputs,
    )
    expected = round((case.stop_time - case.start_time) / case.step_size) + 1
    if len(result) != expected:
        raise FmuBuildError(
            f"{fmu.name}: fmpy returned {len(result)} rows instead of {expected} "
            "(a discarded step? run it with --debug-logging)"
        )
    return result, outputs


def write_cross_check(
    fmu_dir, out_dir, closed_loop: ClosedLoop, copy_fmus: bool = True
) -> list[Path]:
    """Regenerate the FMI cross-check artifacts of every product FMU in *fmu_dir*.

    For each model of :data:`CROSS_CHECK_CASES`, writes into
    ``out_dir/fmus/2.0/cs/linux64/emla-cosim/0.1.0/<Model>/``: ``<Model>_in.csv`` (the
    inputs, exact: for the plant and the controllers the signals ``closed_loop(case.source,
    n_steps)`` gives), ``<Model>_ref.opt`` (StartTime, StopTime, StepSize, RelTol),
    ``<Model>_ref.csv`` (fmpy's result, every output, exact), ``README.md`` and, with
    *copy_fmus*, a copy of ``<Model>.fmu`` (not tracked: a build product, what fmpy's
    ``validate_vendor_repo`` needs beside the references).  Returns the model dirs.
    """
    fmu_dir = Path(fmu_dir)
    records: dict[str, Mapping[str, Sequence[float]]] = {}
    dirs = []
    for case in CROSS_CHECK_CASES:
        check_case(case)
        fmu = fmu_dir / f"{case.model}.fmu"
        if not fmu.is_file():
            raise FmuBuildError(f"{fmu} not found: build the FMUs first")
        mdir = cross_check_model_dir(out_dir, case.model)
        mdir.mkdir(parents=True, exist_ok=True)
        n_steps = round((case.stop_time - case.start_time) / case.step_size)
        in_csv = mdir / f"{case.model}_in.csv"
        if case.source == "none":
            write_csv_exact(in_csv, ["time"], [(case.start_time,), (case.stop_time,)])
        else:
            if case.source not in records:
                records[case.source] = closed_loop(case.source, n_steps)
            rec = records[case.source]
            columns = ("time", *case.inputs)
            write_csv_exact(in_csv, columns, zip(*(rec[c] for c in columns), strict=True))
        (mdir / f"{case.model}_ref.opt").write_text(
            f"StartTime,{case.start_time!r}\nStopTime,{case.stop_time!r}\n"
            f"StepSize,{case.step_size!r}\nRelTol,0.0001\n"
        )
        result, outputs = simulate_reference(fmu, case, in_csv)
        write_csv_exact(
            mdir / f"{case.model}_ref.csv",
            ["time", *outputs],
            result.tolist(),
        )
        (mdir / "README.md").write_text(_cross_check_readme(case, outputs))
        if copy_fmus:
            shutil.copyfile(fmu, mdir / fmu.name)
        dirs.append(mdir)
    return dirs


def _cross_check_readme(case: CrossCheckCase, outputs: Sequence[str]) -> str:
    tool, tool_version = CROSS_CHECK_TOOL
    inputs = ", ".join(case.inputs) or "none"
    return f"""# {case.model} ({tool} {tool_version})

FMI 2.0 co-simulation FMU built with pythonfmu; documented in `docs/fmus/{case.model}.md`
of the emla-cosim repository.  Any constant communication step works (internally 1 ms
steps; `canHandleVariableCommunicationStepSize="false"`: the step must not change during
a run).  The FMU needs a CPython with a shared libpython (`needsExecutionTool="true"`);
see `docs/fmus/README.md` for its requirements and for native hosts.

- `{case.model}_ref.opt`: StartTime {case.start_time!r} (the DefaultExperiment's start),
  StopTime {case.stop_time!r}, StepSize {case.step_size!r} (the communication step of the
  reference), RelTol 0.0001.
- `{case.model}_in.csv`: inputs ({inputs}), one row per communication point, held over
  the step that starts there.  {case.note}
- `{case.model}_ref.csv`: every output ({", ".join(outputs)}) at every communication
  point, from fmpy's `simulate_fmu` with default start values and output interval
  {case.step_size!r} s, written with full double precision.

`{case.model}.fmu` is not tracked in the repository (a build product, byte-identical from
build to build): `emla-cosim build --cross-check` (or `python build_fmu.py --cross-check`),
run in the folder that holds `cross-check/`, builds it into this folder with the files
above, and fmpy's `validate_vendor_repo` then finds 0 problems in the tree.
`tests/test_fmus_validation_and_hosts.py` checks that the regenerated files equal these.
Results of importing tools: `results/` of this tree (`python tools/cross_check_results.py`).
"""
