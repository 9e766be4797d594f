"""Exit of a process that used our five FMUs: how many runs abort (issue: pythonfmu #228/#229).

Each run is a fresh Python process that does what a user's script or test suite does with
the FMUs through fmpy's ``simulate_fmu``: every FMU with fmpy's default options, at two
other step sizes, from its cross-check input file, and one run that ends in fmi2Discard
(a parameter the FMU refuses, so that its doSteps are discarded), then, as a master does,
two more instances of each FMU from their own extractions whose libraries stay loaded, and
returns normally (interpreter finalization and library unload included).  The script
counts the runs that did not exit 0 and prints the signal and the last stderr line of each.

    python benchmarks/stress_teardown.py [--runs 200] [--bridge patched|stock|both]
                                         [--jobs 1]

The FMUs are built for each bridge into a temporary folder first.  On this machine, with
pythonfmu's stock binary 17 of 40 runs aborted at exit ("corrupted double-linked list",
SIGABRT; 1 of 200 without the instances whose libraries stay loaded); with the patched
binary 0 of 200 (and 0 of 200 without them).  The exit status is 1 if a patched run failed.
"""

from __future__ import annotations

import argparse
import collections
import subprocess
import sys
import tempfile
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
XC = REPO / "cross-check" / "fmus" / "2.0" / "cs" / "linux64" / "emla-cosim" / "0.1.0"

#: the script of one run: argv[1] = the FMU folder, argv[2] = the cross-check folder
RUN = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from fmpy import read_model_description, simulate_fmu
    from fmpy.util import read_csv
    fmus, xc = Path(sys.argv[1]), Path(sys.argv[2])
    n = 0
    for fmu in sorted(fmus.glob("*.fmu")):
        model = fmu.stem
        simulate_fmu(str(fmu))                      # fmpy's defaults
        for h in (0.002, 0.0005):                   # other constant steps
            simulate_fmu(str(fmu), step_size=h, stop_time=0.2, output_interval=h)
        inp = xc / model / f"{model}_in.csv"
        if inp.is_file():                           # the cross-check input
            simulate_fmu(str(fmu), input=read_csv(str(inp)), stop_time=0.5,
                         step_size=0.001, output_interval=0.001)
        md = read_model_description(str(fmu))
        par = next(v for v in md.modelVariables if v.causality == "parameter")
        bad = {"Real": float("nan"), "Integer": -1, "String": "not a value"}[par.type]
        try:  # a refused parameter: fmi2ExitInitializationMode fails, fmpy raises
            simulate_fmu(str(fmu), stop_time=0.01, start_values={par.name: bad})
        except Exception:
            pass
        n += 1
    # as a master does (cosim.engine.master, a native host): instances freed, libraries kept
    # loaded to the end of the process; two copies of each FMU (two extractions)
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    for fmu in sorted(fmus.glob("*.fmu")):
        md = read_model_description(str(fmu))
        for copy in range(2):
            f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                          modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=f"{fmu.stem}{copy}")
            f.instantiate()
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
            for k in range(50):
                f.doStep(k * 0.001, 0.001)
            f.terminate()
            f.fmi2FreeInstance(f.component)
    print("ok", n)
    """
)


def build(bridge: str, dest: Path) -> Path:
    r = subprocess.run(
        [sys.executable, str(REPO / "build_fmu.py"), "--dest", str(dest), "--bridge", bridge],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        raise SystemExit(f"build with --bridge {bridge} failed:\n{r.stdout}{r.stderr}")
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith("FMU binary:")), "")
    if not line.startswith(f"FMU binary: {bridge}"):
        raise SystemExit(f"asked for the {bridge} binary, the build says {line!r}")
    return dest


def one_run(fmus: Path) -> tuple[int, str]:
    r = subprocess.run(
        [sys.executable, "-c", RUN, str(fmus), str(XC)], capture_output=True, text=True, timeout=600
    )
    # the last line (before it: fmpy's logger printing the refused parameters' errors)
    want = f"ok {len(list(Path(fmus).glob('*.fmu')))}"  # every FMU of the build used
    if r.returncode == 0 and r.stdout.strip().splitlines()[-1:] != [want]:
        return 1000, f"stdout {r.stdout.strip()[-200:]!r}"  # exit 0 without the work done
    err = r.stderr.strip().splitlines()
    return r.returncode, (err[-1] if err else "")


def stress(bridge: str, runs: int, jobs: int, tmp: Path) -> dict:
    fmus = build(bridge, tmp / bridge)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        results = list(pool.map(lambda _: one_run(fmus), range(runs)))
    failed = [(rc, why) for rc, why in results if rc != 0]
    return {"bridge": bridge, "runs": runs, "failed": failed, "wall": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--bridge", choices=("patched", "stock", "both"), default="both")
    ap.add_argument("--jobs", type=int, default=1, help="runs at the same time")
    args = ap.parse_args(argv)
    bridges = ("stock", "patched") if args.bridge == "both" else (args.bridge,)
    worst = 0
    with tempfile.TemporaryDirectory() as tmp:
        for bridge in bridges:
            res = stress(bridge, args.runs, args.jobs, Path(tmp))
            kinds = collections.Counter(f"exit {rc}: {why}" for rc, why in res["failed"])
            print(
                f"{bridge:8s} {len(res['failed'])} of {res['runs']} runs failed "
                f"({res['wall']:.0f} s, {res['wall'] / res['runs']:.2f} s per run)"
            )
            for kind, count in kinds.most_common():
                print(f"         {count} x {kind}")
            if bridge == "patched":
                worst = len(res["failed"])
    return 1 if worst else 0


if __name__ == "__main__":
    sys.exit(main())
