#!/usr/bin/env python3
"""Run an SSP archive (``emla-cosim export-ssp``) in the native ecos host; write a CSV.

    python tools/native_host/run_ssp_ecos.py SYSTEM.ssp --output out.csv \
        [--stop-time T] [--step H] [--var plant.x --var controller.u_q ...] \
        [--parameter-set scenario]

ecos (PyPI ``ecospy`` 0.7.2, installed by ``run_native.install()``) reads the SSP
itself: components, connections and, with ``--parameter-set NAME``, the parameter set
of that name (``scenario`` is the name ``cosim.ssp.export`` gives every .ssv; by default none is
named, as a plain ``ecos simulate`` does: the exported FMUs start with the scenario's
values).  This script only
picks the stop time and step (default: the archive's DefaultExperiment stopTime and
its OSP ``FixedStepAlgorithm baseStepSize`` annotation), writes an ecos CSV config
for the requested variables (default: every output connector of every component),
runs

    LD_PRELOAD=<libpython> ecos simulate --path SYSTEM.ssp --stepSize H \
        --stopTime <N*H + H/2> [--parameterSet NAME] --csvConfig csv.xml --noParallel

and converts ecos' CSV to ``time,<component>.<variable>,...`` with rows at
t = k*H, k = 0..N (time from ecos' iteration counter).

ecos 0.7.2 quirks (see run_native.py and docs/ssp.md): values are printed with 6
decimals; the run stops one step short of --stopTime (hence the half step); a run of
fewer than 10 steps dies with SIGFPE (so the runner runs 10 and keeps the first N+1
rows); the master algorithm is Jacobi (every component steps with the inputs
transferred after the previous step), not our master's Gauss-Seidel order.
"""

from __future__ import annotations

import argparse
import csv
import math
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

try:  # run as a script: its folder is sys.path[0]
    import run_native
except ImportError:  # imported from elsewhere (tests): the sibling file
    import importlib.util

    _spec = importlib.util.spec_from_file_location(
        "run_native", Path(__file__).resolve().with_name("run_native.py")
    )
    run_native = importlib.util.module_from_spec(_spec)
    sys.modules["run_native"] = run_native
    _spec.loader.exec_module(run_native)
NativeHostError = run_native.NativeHostError

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
CSV_NS = "http://github.com/Ecos-platform/libecos/resources/schema/CsvConfig"
_NS = {"ssd": SSD_NS, "ssc": SSC_NS, "osp": OSP_NS}
#: ecos 0.7.2's CLI divides by (steps / 10) for its progress report: SIGFPE below 10
MIN_ECOS_STEPS = 10

__all__ = ["NativeHostError", "ssp_info", "run", "main"]


def ssp_info(ssp) -> dict:
    """stop_time, step (None when absent), Real outputs and all connectors ("comp.var")."""
    try:
        with zipfile.ZipFile(ssp) as zf:
            root = ET.fromstring(zf.read("SystemStructure.ssd"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as exc:
        raise NativeHostError(f"{ssp}: not a readable SSP archive ({exc})") from None
    de = root.find("ssd:DefaultExperiment", _NS)
    stop = de.get("stopTime") if de is not None else None
    step = None
    if de is not None:
        fs = de.find("ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", _NS)
        if fs is not None and fs.get("baseStepSize"):
            step = float(fs.get("baseStepSize"))
    outputs, connectors = [], []
    for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", _NS):
        for con in comp.iterfind("ssd:Connectors/ssd:Connector", _NS):
            name = f"{comp.get('name')}.{con.get('name')}"
            connectors.append(name)
            if con.get("kind") == "output" and con.find("ssc:Real", _NS) is not None:
                outputs.append(name)
    return {
        "stop_time": None if stop is None else float(stop),
        "step": step,
        "outputs": outputs,
        "connectors": connectors,
    }


def _csv_config(variables: list[str]) -> bytes:
    ET.register_namespace("ecos", CSV_NS)
    root = ET.Element(f"{{{CSV_NS}}}CsvConfig", decimationFactor="1")
    comps = ET.SubElement(root, f"{{{CSV_NS}}}components")
    by_comp: dict[str, list[str]] = {}
    for v in variables:
        comp, _, name = v.partition(".")
        by_comp.setdefault(comp, []).append(name)
    for comp, names in by_comp.items():
        c = ET.SubElement(comps, f"{{{CSV_NS}}}component", name=comp)
        for n in names:
            ET.SubElement(c, f"{{{CSV_NS}}}variable", name=n)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def run(
    ssp,
    output_csv,
    *,
    variables=None,
    stop_time: float | None = None,
    step: float | None = None,
    parameter_set: str | None = None,
    timeout: float = 1800.0,
    log_level: str = "info",
) -> Path:
    """Simulate the SSP archive *ssp* in ecos; write ``output_csv``; return its path."""
    ssp, output_csv = Path(ssp).resolve(), Path(output_csv)
    info = ssp_info(ssp)
    stop_time = info["stop_time"] if stop_time is None else float(stop_time)
    step = (info["step"] or 0.001) if step is None else float(step)
    if stop_time is None:
        raise NativeHostError(f"{ssp} has no DefaultExperiment stopTime: give --stop-time")
    n_steps = int(round(stop_time / step))
    if n_steps < 1 or not math.isclose(n_steps * step, stop_time, rel_tol=1e-9, abs_tol=1e-12):
        raise NativeHostError(
            f"stop time {stop_time} is not a positive multiple of the step {step}"
        )
    variables = list(info["outputs"] if variables is None else variables)
    unknown = [v for v in variables if v not in info["connectors"]]
    if unknown:
        raise NativeHostError(
            f"{ssp.name} has no connector(s) {unknown} (use 'component.variable')"
        )
    ecos = run_native.install()
    with tempfile.TemporaryDirectory(prefix="ecos_ssp_") as tmp:
        work = Path(tmp)
        cfg = work / "csv_config.xml"
        cfg.write_bytes(_csv_config(variables))
        cmd = [
            str(ecos), "simulate",
            "--path", str(ssp),
            "--stepSize", repr(step),
            # ecos stops one step short of --stopTime: ask for half a step more; it dies
            # with SIGFPE on runs under 10 steps (progress report), so run at least 10
            "--stopTime", repr(max(n_steps, MIN_ECOS_STEPS) * step + step / 2),
            *(["--parameterSet", parameter_set] if parameter_set else []),
            "--csvConfig", str(cfg),
            "--noParallel",
            "--logLevel", log_level,
        ]  # fmt: skip
        r = subprocess.run(
            cmd,
            cwd=work,
            env=run_native.host_env(),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        if r.returncode != 0:
            raise NativeHostError(
                f"ecos failed (rc={r.returncode}):\n{' '.join(cmd)}\n"
                + "\n".join(r.stdout.splitlines()[-40:])
                + f"\n{r.stderr}"
            )
        csvs = sorted(work.glob("*.csv"))
        if len(csvs) != 1:
            raise NativeHostError(f"expected one CSV from ecos, found {csvs}\n{r.stdout}")
        _convert(csvs[0], output_csv, variables, step, n_steps, r.stdout)
    return output_csv


def _convert(
    src: Path, dst: Path, variables: list[str], step: float, n_steps: int, log: str
) -> None:
    with open(src, newline="") as fh:
        rows = [[c.strip() for c in r] for r in csv.reader(fh) if r]
    header = rows[0]
    index = {}
    for i, h in enumerate(header[2:], start=2):
        inst, _, rest = h.partition("::")
        index[f"{inst}.{rest.rsplit('[', 1)[0]}"] = i
    missing = [v for v in variables if v not in index]
    if missing:
        raise NativeHostError(
            f"ecos did not log {missing} (logged: {sorted(index)})\n"
            + "\n".join(log.splitlines()[-20:])
        )
    dst.parent.mkdir(parents=True, exist_ok=True)
    got = 0
    with open(dst, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", *variables])
        for r in rows[1:]:
            k = int(r[0])  # iteration counter; ecos' time column has only 6 digits
            if k > n_steps:
                break
            w.writerow([f"{k * step:.12g}"] + [r[index[v]] for v in variables])
            got += 1
    if got != n_steps + 1:
        raise NativeHostError(f"ecos produced {got} rows, expected {n_steps + 1}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("ssp", help="SSP archive (.ssp)")
    ap.add_argument("--output", "-o", required=True, help="output CSV")
    ap.add_argument("--stop-time", type=float, help="default: DefaultExperiment stopTime")
    ap.add_argument("--step", type=float, help="default: the archive's baseStepSize or 0.001")
    ap.add_argument(
        "--var",
        action="append",
        metavar="COMPONENT.VARIABLE",
        help="variable to write (repeatable; default: every Real output)",
    )
    ap.add_argument(
        "--parameter-set",
        default=None,
        help="name of a parameter set to apply (default: none; the archive's "
        "FMUs start with the exported scenario's values)",
    )
    ap.add_argument("--log-level", default="info")
    args = ap.parse_args(argv)
    try:
        out = run(
            args.ssp,
            args.output,
            variables=args.var,
            stop_time=args.stop_time,
            step=args.step,
            parameter_set=args.parameter_set,
            log_level=args.log_level,
        )
    except (NativeHostError, subprocess.TimeoutExpired) as exc:
        print(f"run_ssp_ecos: {exc}", file=sys.stderr)
        return 1
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
