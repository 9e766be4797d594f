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
``time,<every Real variable>`` at t = k*step, k = 1..N (libcosim initialises
the FMU inside the first step, so there is no observable t=0 row).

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
    header = [h.strip() for h in rows[0]]
    if header[0] != "time":
        raise LibcosimError(f"{path}: first column must be 'time'")
    data = [[float(x) for x in r] for r in rows[1:]]
    if not data or any(len(r) != len(header) for r in data):
        raise LibcosimError(f"{path}: needs data rows of {len(header)} columns")
    return header[1:], data


def run(fmu, input_csv, output_csv, stop_time=None, step=0.001, params=None, log_level="WARNING"):
    """Simulate *fmu* in libcosim (in this process); write ``output_csv``."""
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
    vr = dict(reals)
    unknown = (set(names) | set(params or {})) - set(vr)
    if unknown:
        raise LibcosimError(f"no Real variable(s) {sorted(unknown)} in {fmu}")
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    man = CosimManipulator.create_override()
    ex.add_manipulator(man)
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
    out_rows = []
    for k in range(n_steps):
        if k in changes:
            man.slave_real_values(idx, [vr[n] for n in names], changes[k])
        if not ex.step():
            from libcosimpy._internal import get_last_error_message

            raise LibcosimError(
                f"libcosim step {k} (t={k * step}) failed: {get_last_error_message()}"
            )
        out_rows.append(
            [f"{(k + 1) * step:.12g}"] + [repr(x) for x in obs.last_real_values(idx, refs)]
        )
    output_csv = Path(output_csv)
    output_csv.parent.mkdir(parents=True, exist_ok=True)
    with open(output_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time"] + [n for n, _ in reals])
        w.writerows(out_rows)
    return output_csv


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("fmu")
    ap.add_argument("--input", "-i", required=True)
    ap.add_argument("--output", "-o", required=True)
    ap.add_argument("--stop-time", type=float)
    ap.add_argument("--step", type=float, default=0.001)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    args = ap.parse_args(argv)
    params = {p.partition("=")[0]: float(p.partition("=")[2]) for p in args.param}
    print(run(args.fmu, args.input, args.output, args.stop_time, args.step, params))
    return 0


if __name__ == "__main__":
    sys.exit(main())
