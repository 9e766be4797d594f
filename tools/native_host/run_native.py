#!/usr/bin/env python3
"""Run an FMI 2.0 co-simulation FMU in a native (C++) host: the ``ecos`` CLI.

The host is Ecos (https://github.com/Ecos-platform/ecos), a C++ co-simulation
engine (FMI via fmi4c) whose ``ecos`` command-line executable ships inside the
PyPI wheel ``ecospy``.  It runs as its own process; this script only prepares
its inputs and converts its CSV output.

    python tools/native_host/run_native.py FMU --input in.csv --output out.csv \
        [--stop-time T] [--step 0.001] [--param NAME=VALUE ...]
    python tools/native_host/run_native.py --install      # install only

Install (idempotent): ``pip install ecospy==0.7.2`` and ``apt-get install
libtbb12`` (the ecos executable links libtbb.so.12); the wheel installs the
executables without the exec bit, so they are copied to
``build/native_host/ecos-<version>/`` and made executable there.

Input CSV: header ``time,<input>,...``; rows at communication points.  Each
value is held from its row time until the next row (zero-order hold at step
starts, which is what fmpy does for inputs sampled at the step times).  The
first row's values (and ``--param``) become an SSP parameter set applied at
initialisation; later changes become ecos scenario actions.

Output CSV: ``time,<variable>,...`` for every variable ecos logs (all), at
t = k*step, k = 0..N.  NOTE: ecos 0.7.2 writes values with ``std::to_string``,
i.e. 6 decimals (fixed point), so compare with an absolute tolerance ~1e-6.

The host process needs the FMU's Python.  The project's patched bridge
(fmu_build/pythonfmu_export, patch 0003) finds and loads a libpython itself, so
an FMU built with it runs in ecos as it is.  pythonfmu's stock binary does not
link libpython and expects the host to provide the symbols: for such an FMU
(``--bridge stock``) the runner sets ``LD_PRELOAD=<LIBDIR>/<INSTSONAME>`` of
the interpreter running this script (without it ecos segfaults).  PYTHONHOME is not
needed for a pyenv/venv-less CPython built with --enable-shared: libpython
finds its prefix from its compiled-in default.
"""

from __future__ import annotations

import argparse
import csv
import importlib.metadata
import math
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

ECOSPY_VERSION = "0.7.2"
APT_PACKAGES = ("libtbb12",)
REPO = Path(__file__).resolve().parents[2]
CACHE = REPO / "build" / "native_host"

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SCN_NS = "http://github.com/Ecos-platform/libecos/resources/schema/ScenarioConfig"


class NativeHostError(RuntimeError):
    pass


# --------------------------------------------------------------------------
# installation
# --------------------------------------------------------------------------


def _have_libtbb() -> bool:
    try:
        out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    except OSError:
        return False
    return "libtbb.so.12" in out


def _ecospy_version() -> str | None:
    try:
        return importlib.metadata.version("ecospy")
    except importlib.metadata.PackageNotFoundError:
        return None


def install(quiet: bool = True) -> Path:
    """Make sure the ecos executable is usable; return its path.  Idempotent."""
    out = subprocess.DEVNULL if quiet else None
    if not _have_libtbb():
        if shutil.which("apt-get") is None:
            raise NativeHostError("libtbb.so.12 missing and no apt-get: install libtbb12")
        for cmd in (["apt-get", "update"], ["apt-get", "install", "-y", *APT_PACKAGES]):
            r = subprocess.run(
                cmd,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=dict(os.environ, DEBIAN_FRONTEND="noninteractive"),
            )
            if r.returncode != 0:
                raise NativeHostError(f"{' '.join(cmd)} failed (rc={r.returncode})")
        if not _have_libtbb():
            raise NativeHostError("libtbb12 installed but libtbb.so.12 still not found")
    if _ecospy_version() != ECOSPY_VERSION:
        cmd = [sys.executable, "-m", "pip", "install", "--no-deps", f"ecospy=={ECOSPY_VERSION}"]
        r = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT)
        if r.returncode != 0:
            raise NativeHostError(f"{' '.join(cmd)} failed (rc={r.returncode})")
    dist = importlib.metadata.distribution("ecospy")
    src_dir = Path(dist.locate_file("ecospy")) / "binaries"
    bin_dir = CACHE / f"ecos-{ECOSPY_VERSION}"
    bin_dir.mkdir(parents=True, exist_ok=True)
    for exe in ("ecos", "proxyfmu"):
        src, dst = src_dir / exe, bin_dir / exe
        if not src.exists():
            raise NativeHostError(f"{src} not found in the ecospy wheel")
        if not dst.exists() or dst.stat().st_size != src.stat().st_size:
            shutil.copyfile(src, dst)
        dst.chmod(dst.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    ecos = bin_dir / "ecos"
    r = subprocess.run([str(ecos), "--version"], capture_output=True, text=True)
    if r.returncode != 0:
        raise NativeHostError(f"{ecos} --version failed: {r.stderr.strip()}")
    return ecos


def libpython() -> Path:
    """The shared libpython of the running interpreter (for LD_PRELOAD), after checking
    the interpreter is one the FMUs run in (a wrong one segfaults inside the host)."""
    from cosim.engine.hostcheck import python_problem

    problem = python_problem()
    if problem:
        raise NativeHostError(f"{sys.executable}: {problem}")
    libdir = sysconfig.get_config_var("LIBDIR")
    soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    path = Path(libdir or "") / (soname or "")
    if not sysconfig.get_config_var("Py_ENABLE_SHARED") or not path.is_file():
        raise NativeHostError(
            f"{sys.executable} has no shared libpython ({path}); pythonfmu FMUs need one "
            "(CPython built with --enable-shared)"
        )
    return path


def needs_preload(fmus) -> bool:
    """True unless every FMU in *fmus* carries the patched bridge (fmu_build.bridge),
    which finds and loads libpython itself; pythonfmu's stock binary needs it preloaded.
    An empty list (FMUs not known here, e.g. inside an SSP) counts as needing it."""
    if not fmus:
        return True
    sys.path.insert(0, str(REPO))
    try:
        from fmu_build.bridge import bridge_of
    finally:
        sys.path.remove(str(REPO))
    return any(bridge_of(f) == "stock" for f in fmus)


def host_env(extra: dict[str, str] | None = None, fmus=()) -> dict[str, str]:
    """The environment of the host process: ``LD_PRELOAD`` of this interpreter's
    libpython where an FMU needs it (``needs_preload``)."""
    env = dict(os.environ)
    if needs_preload(list(fmus)):
        preload = str(libpython())
        env["LD_PRELOAD"] = " ".join(p for p in (preload, env.get("LD_PRELOAD", "")) if p)
    env.update(extra or {})
    return env


# --------------------------------------------------------------------------
# inputs -> SSP + scenario
# --------------------------------------------------------------------------


def read_input_csv(path: Path) -> tuple[list[str], list[list[float]]]:
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    header = [h.strip().strip('"') for h in rows[0]]
    if header[0] != "time":
        raise NativeHostError(f"{path}: first column must be 'time', got {header[0]!r}")
    data = [[float(x) for x in r] for r in rows[1:]]
    if any(len(r) != len(header) for r in data):
        raise NativeHostError(f"{path}: every row needs {len(header)} columns")
    times = [r[0] for r in data]
    if any(b < a for a, b in zip(times, times[1:], strict=False)):
        raise NativeHostError(f"{path}: time column must be non-decreasing")
    return header[1:], data


def _ssd(instance: str, fmu_name: str) -> bytes:
    ET.register_namespace("ssd", SSD_NS)
    ET.register_namespace("ssc", SSC_NS)
    root = ET.Element(f"{{{SSD_NS}}}SystemStructureDescription", name="native", version="1.0")
    system = ET.SubElement(root, f"{{{SSD_NS}}}System", name="nativeSystem")
    elements = ET.SubElement(system, f"{{{SSD_NS}}}Elements")
    comp = ET.SubElement(
        elements, f"{{{SSD_NS}}}Component", name=instance, source=f"resources/{fmu_name}"
    )
    ET.SubElement(comp, f"{{{SSD_NS}}}Connectors")
    bindings = ET.SubElement(comp, f"{{{SSD_NS}}}ParameterBindings")
    ET.SubElement(bindings, f"{{{SSD_NS}}}ParameterBinding", source="ssv/init.ssv")
    ET.SubElement(system, f"{{{SSD_NS}}}Connections")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _ssv(values: dict[str, float]) -> bytes:
    ET.register_namespace("ssv", SSV_NS)
    root = ET.Element(f"{{{SSV_NS}}}ParameterSet", version="1.0", name="init")
    params = ET.SubElement(root, f"{{{SSV_NS}}}Parameters")
    for name, value in values.items():
        p = ET.SubElement(params, f"{{{SSV_NS}}}Parameter", name=name)
        ET.SubElement(p, f"{{{SSV_NS}}}Real", value=repr(float(value)))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _scenario(instance: str, names: list[str], data: list[list[float]], step: float) -> bytes:
    """Value changes after the first row -> timed actions at t_row, eps=step/4.

    ecos 0.7.2 invokes a timed action before the step that starts at the
    communication point t with |t - action.t| < eps (an action whose time falls
    between communication points is never invoked), so input rows must lie on
    the step grid; eps absorbs floating-point noise.
    """
    ET.register_namespace("ecos", SCN_NS)
    root = ET.Element(f"{{{SCN_NS}}}Scenario")
    last = list(data[0][1:])
    for row in data[1:]:
        changed = [(n, v) for n, v, old in zip(names, row[1:], last, strict=True) if v != old]
        if not changed:
            continue
        k = round(row[0] / step)
        if not math.isclose(k * step, row[0], rel_tol=1e-9, abs_tol=1e-12):
            raise NativeHostError(f"input row at t={row[0]} is not on the step grid ({step})")
        action = ET.SubElement(root, f"{{{SCN_NS}}}action", t=repr(k * step), eps=repr(step / 4))
        for name, value in changed:
            var = ET.SubElement(action, f"{{{SCN_NS}}}variable", id=f"{instance}::{name}")
            ET.SubElement(var, f"{{{SCN_NS}}}real", value=repr(float(value)))
        last = list(row[1:])
    if len(root) == 0:  # the schema wants >= 1 action: a no-op re-assignment
        action = ET.SubElement(root, f"{{{SCN_NS}}}action", t="0.0", eps=repr(step / 4))
        for name, value in zip(names, data[0][1:], strict=True):
            var = ET.SubElement(action, f"{{{SCN_NS}}}variable", id=f"{instance}::{name}")
            ET.SubElement(var, f"{{{SCN_NS}}}real", value=repr(float(value)))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


# --------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------


def run(
    fmu,
    input_csv,
    output_csv,
    stop_time: float | None = None,
    step: float = 0.001,
    params: dict[str, float] | None = None,
    instance: str = "fmu",
    timeout: float = 600.0,
    log_level: str = "debug",
) -> Path:
    """Simulate *fmu* with ecos; write ``output_csv``; return its path.

    The FMU is instantiated with loggingOn (``--debugLogging``) and ecos logs at
    *log_level*, so the FMU's own messages (ecos prints them at debug level)
    end up in the NativeHostError raised when ecos fails.  ecos 0.7.2 dies
    with SIGFPE (rc -8/136) when an FMU returns fmi2Discard from doStep.
    """
    ecos = install()
    fmu, output_csv = Path(fmu).resolve(), Path(output_csv)
    names, data = read_input_csv(Path(input_csv))
    if not data:
        raise NativeHostError(f"{input_csv}: no data rows")
    if abs(data[0][0]) > 1e-12:
        raise NativeHostError("input must start at t=0 (ecos starts at startTime 0)")
    if stop_time is None:
        stop_time = data[-1][0]
    n_steps = int(round(stop_time / step))
    if not math.isclose(n_steps * step, stop_time, rel_tol=1e-9, abs_tol=1e-12):
        raise NativeHostError(f"stop time {stop_time} is not a multiple of the step {step}")
    init = dict(zip(names, data[0][1:], strict=True))
    init.update(params or {})
    with tempfile.TemporaryDirectory(prefix="ecos_run_") as tmp:
        work = Path(tmp)
        ssp = work / "system"
        (ssp / "resources").mkdir(parents=True)
        (ssp / "ssv").mkdir()
        shutil.copyfile(fmu, ssp / "resources" / fmu.name)
        (ssp / "SystemStructure.ssd").write_bytes(_ssd(instance, fmu.name))
        (ssp / "ssv" / "init.ssv").write_bytes(_ssv(init))
        scenario = work / "scenario.xml"
        scenario.write_bytes(_scenario(instance, names, data, step))
        # ecos stops one step short of --stopTime; ask for half a step more.
        cmd = [
            str(ecos), "simulate",
            "--path", str(ssp),
            "--stepSize", repr(step),
            "--stopTime", repr(n_steps * step + step / 2),
            "--parameterSet", "init",
            "--scenarioConfig", str(scenario),
            "--noParallel",
            "--debugLogging",
            "--logLevel", log_level,
        ]  # fmt: skip
        r = subprocess.run(
            cmd, cwd=work, env=host_env(fmus=[fmu]), capture_output=True, text=True, timeout=timeout
        )
        if r.returncode != 0:
            fmu_lines = [ln for ln in r.stdout.splitlines() if "[ecos] [info]" not in ln]
            raise NativeHostError(
                f"ecos failed (rc={r.returncode}):\n{' '.join(cmd)}\n"
                + "\n".join(fmu_lines[-40:])
                + f"\n{r.stderr}"
            )
        csvs = sorted(work.glob("*.csv")) + sorted(ssp.glob("*.csv"))
        if len(csvs) != 1:
            raise NativeHostError(f"expected one CSV from ecos, found {csvs}\n{r.stdout}")
        _convert(csvs[0], output_csv, instance, step, n_steps)
    return output_csv


def _convert(src: Path, dst: Path, instance: str, step: float, n_steps: int) -> None:
    with open(src, newline="") as fh:
        rows = [[c.strip() for c in r] for r in csv.reader(fh) if r]
    header = rows[0]
    cols = []
    for i, h in enumerate(header[2:], start=2):
        inst, _, rest = h.partition("::")
        if inst == instance:
            cols.append((i, rest.rsplit("[", 1)[0]))
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time"] + [name for _, name in cols])
        got = 0
        for r in rows[1:]:
            k = int(r[0])  # iteration counter; ecos' time column has only 6 digits
            if k > n_steps:
                break
            w.writerow([f"{k * step:.12g}"] + [r[i] for i, _ in cols])
            got += 1
    if got != n_steps + 1:
        raise NativeHostError(f"ecos produced {got} rows, expected {n_steps + 1}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("fmu", nargs="?")
    ap.add_argument("--input", "-i", help="input CSV (time,<inputs>...)")
    ap.add_argument("--output", "-o", help="output CSV")
    ap.add_argument("--stop-time", type=float)
    ap.add_argument("--step", type=float, default=0.001)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--instance", default="fmu")
    ap.add_argument("--log-level", default="debug")
    ap.add_argument("--install", action="store_true", help="only install the host")
    args = ap.parse_args(argv)
    if args.install:
        ecos = install(quiet=False)
        print(f"{ecos} ({ECOSPY_VERSION}); LD_PRELOAD={libpython()}")
        return 0
    if not (args.fmu and args.input and args.output):
        ap.error("FMU, --input and --output are required")
    params = {}
    for p in args.param:
        name, _, value = p.partition("=")
        params[name] = float(value)
    out = run(args.fmu, args.input, args.output, args.stop_time, args.step, params,
              args.instance, log_level=args.log_level)  # fmt: skip
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
