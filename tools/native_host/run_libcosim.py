#!/usr/bin/env python3
"""Run an FMI 2.0 co-simulation FMU in libcosim (Open Simulation Platform).

Second, independent FMI host: libcosim is a C++ co-simulation library that
imports FMUs through the FMI Library (FMIL, statically linked into
``libcosimc.so``).  It ships in the PyPI wheel ``libcosimpy`` and is driven
here through its ctypes wrapper, so the host *process* is Python (unlike the
ecos CLI of run_native.py) but the FMI master (instantiate / doStep / get /
set) is native code.  Unlike ecos it reports values at full double precision.

    python tools/native_host/run_libcosim.py FMU --input in.csv --output out.csv \
        [--stop-time T] [--step 0.001] [--param NAME=VALUE ...]

Same CSV conventions as run_native.py: input rows on the step grid, values
held from their row time (applied before the step that starts there); the
first row and ``--param`` are initial values; the output has
``time,<every Real variable>,<every Integer variable>`` at t = k*step, k = 1..N
(libcosim initialises the FMU inside the first step, so its last-value observer never
shows t=0); with ``--initial-row`` also k = 0, the values a time-series observer recorded at the
initialisation (the cross-check results, tools/cross_check_results.py, need the start
time).

Install (idempotent): ``pip install --no-deps libcosimpy==0.0.6``.
"""

from __future__ import annotations

import argparse
import csv
import importlib.metadata
import math
import subprocess
import sys
from pathlib import Path

LIBCOSIMPY_VERSION = "0.0.6"


class LibcosimError(RuntimeError):
    pass


def install(quiet: bool = True) -> None:
    try:
        if importlib.metadata.version("libcosimpy") == LIBCOSIMPY_VERSION:
            return
    except importlib.metadata.PackageNotFoundError:
        pass
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", f"libcosimpy=={LIBCOSIMPY_VERSION}"]
    out = subprocess.DEVNULL if quiet else None
    r = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        raise LibcosimError(f"{' '.join(cmd)} failed (rc={r.returncode})")


def _read_input(path: Path):
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    header = [h.strip().strip('"') for h in rows[0]]
    if header[0] != "time":
        raise LibcosimError(f"{path}: first column must be 'time'")
    data = [[float(x) for x in r] for r in rows[1:]]
    if not data or any(len(r) != len(header) for r in data):
        raise LibcosimError(f"{path}: needs data rows of {len(header)} columns")
    return header[1:], data


def run(
    fmu,
    input_csv,
    output_csv,
    stop_time=None,
    step=0.001,
    params=None,
    log_level="WARNING",
    initial_row=False,
):
    """Simulate *fmu* in libcosim (in this process); write ``output_csv`` (with the t=0 row
    of the initialisation if *initial_row*)."""
    install()
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel[log_level])
    names, data = _read_input(Path(input_csv))
    stop_time = data[-1][0] if stop_time is None else stop_time
    n_steps = round(stop_time / step)
    if not math.isclose(n_steps * step, stop_time, rel_tol=1e-9, abs_tol=1e-12):
        raise LibcosimError(f"stop time {stop_time} is not a multiple of the step {step}")
    step_ns = round(step * 1e9)
    if not math.isclose(step_ns * 1e-9, step, rel_tol=1e-12):
        raise LibcosimError(f"step {step} s is not a whole number of nanoseconds")

    ex = CosimExecution.from_step_size(step_size=step_ns)
    idx = ex.add_local_slave(
        CosimLocalSlave(fmu_path=str(Path(fmu).resolve()), instance_name="fmu")
    )
    variables = ex.slave_variables(idx)
    reals = [
        (v.name.decode(), v.reference) for v in variables if v.type == CosimVariableType.REAL.value
    ]
    integers = [
        (v.name.decode(), v.reference)
        for v in variables
        if v.type == CosimVariableType.INTEGER.value
    ]
    vr = dict(reals)
    unknown = (set(names) | set(params or {})) - set(vr)
    if unknown:
        raise LibcosimError(f"no Real variable(s) {sorted(unknown)} in {fmu}")
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    man = CosimManipulator.create_override()
    ex.add_manipulator(man)
    if initial_row:  # a time series holds the sample of the initialisation (step 0)
        series = CosimObserver.create_time_series()
        ex.add_observer(series)
        for _, ref in reals:
            series.start_time_series(idx, ref, CosimVariableType.REAL)
        for _, ref in integers:
            series.start_time_series(idx, ref, CosimVariableType.INTEGER)
    for name, value in list(zip(names, data[0][1:], strict=True)) + list((params or {}).items()):
        ex.real_initial_value(idx, vr[name], float(value))

    # rows keyed by step index: the value applies from that step on
    changes: dict[int, list[float]] = {}
    for row in data[1:]:
        k = round(row[0] / step)
        if not math.isclose(k * step, row[0], rel_tol=1e-9, abs_tol=1e-12):
            raise LibcosimError(f"input row at t={row[0]} is not on the step grid ({step})")
        changes[k] = row[1:]
    refs = [r for _, r in reals]
    int_refs = [r for _, r in integers]
    out_rows = []
    for k in range(n_steps):
        if k in changes:
            man.slave_real_values(idx, [vr[n] for n in names], changes[k])
        if not ex.step():
            from libcosimpy._internal import get_last_error_message

            raise LibcosimError(
                f"libcosim step {k} (t={k * step}) failed: {get_last_error_message()}"
            )
        if initial_row and k == 0:  # the sample of step 0 shows one step
            # late; read it before the series (a bounded ring buffer) drops it
            first = [
                repr(_initial_sample(series.time_series_real_samples, idx, ref)) for ref in refs
            ]
            first += [
                str(_initial_sample(series.time_series_integer_samples, idx, ref))
                for ref in int_refs
            ]
        out_rows.append(
            [f"{(k + 1) * step:.12g}"]
            + [repr(x) for x in obs.last_real_values(idx, refs)]
            + [str(x) for x in (obs.last_integer_values(idx, int_refs) if int_refs else [])]
        )
    if initial_row:
        out_rows.insert(0, ["0", *first])
    output_csv = Path(output_csv)
    output_csv.parent.mkdir(parents=True, exist_ok=True)
    with open(output_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time"] + [n for n, _ in reals] + [n for n, _ in integers])
        w.writerows(out_rows)
    return output_csv


def _initial_sample(samples, idx, ref):
    """The sample of step 0 (the initialisation) of a time-series observer's variable."""
    # (asked for one sample, libcosim 0.0.6 returns none: ask for two)
    _, steps, values = samples(idx, ref, from_step=0, sample_count=2)
    if not steps or steps[0] != 0:
        raise LibcosimError(f"no sample of the initialisation for value reference {ref}")
    return values[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("fmu")
    ap.add_argument("--input", "-i", required=True)
    ap.add_argument("--output", "-o", required=True)
    ap.add_argument("--stop-time", type=float)
    ap.add_argument("--step", type=float, default=0.001)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument(
        "--initial-row",
        action="store_true",
        help="also write the t=0 row (the values at the initialisation)",
    )
    args = ap.parse_args(argv)
    params = {p.partition("=")[0]: float(p.partition("=")[2]) for p in args.param}
    print(
        run(
            args.fmu,
            args.input,
            args.output,
            args.stop_time,
            args.step,
            params,
            initial_row=args.initial_row,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
