"""Process RSS growth over repeated fmi2Reset and instantiate/free cycles (not a test).

For the EmlaPlant and DrsBlfController FMUs (built into a temp dir), in this process
through fmpy's FMU2Slave:

  reset cycles:        fmi2Reset, setup, initialize, 20 steps      (default 1000)
  instantiate cycles:  fmi2Instantiate, setup, initialize, 20 steps, terminate,
                       fmi2FreeInstance, library kept loaded (default 200)
  load+inst cycles:    the same with a new fmpy FMU2Slave each time (dlopen ... dlclose)

Prints the RSS before and after each series and the growth after a short warm-up (the
first cycles fill caches: imports, allocator pools).  Target: < 20 MB per series.

    python benchmarks/bench_fmu_memory.py [--resets 1000] [--instances 200] [--steps 20]
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import time
from pathlib import Path

import fmu_build

REPO = Path(__file__).resolve().parents[1]

H = 0.001


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def _setup(fmu, inputs, steps):
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    vrs, values = inputs
    for k in range(steps):
        fmu.setReal(vrs, values)
        fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)


def series(
    model: str,
    fmu_path: Path,
    unzip_root: Path,
    resets: int,
    instances: int,
    steps: int,
    warmup: int = 20,
) -> dict:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu_path))
    unzip = extract(str(fmu_path), unzipdir=str(unzip_root / model))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    if model == "EmlaPlant":
        inputs = ([vr["u_q"], vr["u_d"], vr["F_L"]], [20.0, 1.0, 500.0])
    else:
        inputs = (
            [vr[n] for n in ("x_ref", "v_ref", "x", "v", "i_q", "i_d")],
            [0.06, 0.0, 0.05, 0.001, 3.0, 0.1],
        )
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=unzip,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=model,
    )
    out = {}

    def measure(label, cycle, n, n_warmup):
        """``n`` cycles after ``n_warmup``: (n, RSS before, RSS after, wall time)."""
        for _ in range(n_warmup):
            cycle()
        gc.collect()
        r0 = rss_mb()
        t0 = time.perf_counter()
        for _ in range(n):
            cycle()
        gc.collect()
        out[label] = (n, r0, rss_mb(), time.perf_counter() - t0)

    # --- reset cycles on one instance
    fmu.instantiate()

    def reset_cycle():
        fmu.reset()
        _setup(fmu, inputs, steps)

    measure("reset", reset_cycle, resets, warmup)
    fmu.terminate()
    fmu.fmi2FreeInstance(fmu.component)  # not fmu.freeInstance(): that also dlclose()s

    # --- instantiate/free cycles; the shared library stays loaded (fmpy's freeInstance
    # also dlclose()s it, after which this FMU2Slave must not be used again)
    def cycle():
        fmu.instantiate()
        _setup(fmu, inputs, steps)
        fmu.terminate()
        fmu.fmi2FreeInstance(fmu.component)

    measure("instantiate", cycle, instances, warmup // 4)
    fmu.freeLibrary()

    # --- the same with a fresh fmpy FMU2Slave per cycle: dlopen, instantiate, ..., free,
    # dlclose (what fmpy's simulate_fmu does on every call)
    def load_cycle():
        f = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzip,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=model,
        )
        f.instantiate()
        _setup(f, inputs, steps)
        f.terminate()
        f.freeInstance()

    measure("load+inst", load_cycle, instances, warmup // 4)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resets", type=int, default=1000)
    ap.add_argument("--instances", type=int, default=200)
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_fmu_mem_") as tmp:
        tmp = Path(tmp)
        specs = {s.name: s for s in fmu_build.FMUS}
        paths = {
            "EmlaPlant": fmu_build.build_spec(specs["emla_plant_fmu"], tmp / "fmus"),
            "DrsBlfController": fmu_build.build_spec(specs["drs_blf_fmu"], tmp / "fmus"),
        }
        print(f"RSS at start: {rss_mb():.1f} MB")
        for model, path in paths.items():
            res = series(model, path, tmp, args.resets, args.instances, args.steps)
            for kind, (n, before, after, dt) in res.items():
                print(
                    f"{model:17s} {n:5d} {kind:11s} cycles ({args.steps} steps each): "
                    f"RSS {before:7.1f} -> {after:7.1f} MB, growth {after - before:+6.2f} MB "
                    f"({(after - before) / n * 1024:+.2f} kB/cycle), "
                    f"{dt / n * 1e3:.2f} ms/cycle"
                )


if __name__ == "__main__":
    main()
