"""Study: what a compiled plant step would buy, measured against the plant's Python step.

The FMUs' code is plain Python and the standard library (so that it runs in any host's
interpreter), and the plant's step is the in-line RK4 of ``plant_model.fast``.  This script
compiles the same step in C (``benchmarks/compiled_step/advance.c``: the same
floating-point operations in the same order) and puts it in place of
``make_rigid_advance`` in two ways: called through ``ctypes`` (standard library), and as
an extension module on CPython's stable ABI (``advance_module.c``; left out where
Python's headers are missing).  It measures, in one run and interleaved:

1. that each is the same step: every switch combination of the bit-equality test of
   tests/test_plant_reference.py, and the paper loop (planner, DRS-BLF, plant) replayed
   with both plants side by side, compared to the last bit (it stops at a difference);
2. ``plant.step`` in microseconds, Python against compiled;
3. the paper scenario through the FMUs (``scenarios/paper.toml``, the master, the
   patched FMU binary) against the two trivial FMUs of ``bench_cosim.py`` (the FMI
   ceiling), with each step.

The FMUs do not use a compiled step; the study needs a C compiler (``cc``).

    python benchmarks/study_compiled_step.py [--seconds 30] [--rounds 3]
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import functools
import importlib.util
import itertools
import shutil
import struct
import subprocess
import sysconfig
import tempfile
import time
from pathlib import Path

from _reference import test_module  # benchmarks/_reference.py
from bench_cosim import trivial_system  # benchmarks/bench_cosim.py

import fmu_build
import plant_model.plant as plant_module
from cosim.direct_loop import paper_loop
from cosim.experiment import ensure_fmus
from cosim.master import Master
from cosim.scenario import load_scenario
from plant_model import EmlaParameters, EmlaPlant
from plant_model.fast import (
    DEADTIME_MIN_SUBSTEP,
    DEADTIME_STEP,
    DEADTIME_ZONE,
    MAX_ELECTRICAL_HL,
    make_rigid_advance,
)
from plant_model.model import EmlaModel

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "compiled_step" / "advance.c"
# the bit-equality test's random step starts (tests/test_plant_reference.py)
CASES = test_module("test_plant_reference")
# the order of advance.c's constants and switches
CONSTANTS = ("pc6", "h0", "h1", "h2", "g1", "g2", "psi", "L_d", "L_q", "R", "pc", "k15p",
             "a_dc", "w_dc", "u_max", "U_dt", "i0sq", "inv_vs", "c", "c_a", "c_b", "Fc_c",
             "dF_c", "m_inv_vst2", "Bv", "v_stick", "Fs_c", "Jk", "k_env", "I_eq")


def _compile(out: Path, source: Path, *flags: str) -> Path:
    """``source`` compiled into the shared library ``out`` (no fused multiply-add: the
    same floats as Python's)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("study_compiled_step: no C compiler (cc) on PATH")
    subprocess.run([cc, "-O2", "-ffp-contract=off", "-fPIC", "-shared", *flags, str(source),
                    "-o", str(out), "-lm"], check=True)
    return out


def _pack(model: EmlaModel) -> tuple[list, list]:
    """advance.c's constants and switches for ``model``."""
    if model.compliant:
        raise ValueError("the compiled RK4 step is for the rigid model")
    i0 = model.P.i_deadtime
    rule = model.supply_on and model.U_dt > 0.0
    consts = [getattr(model, name) for name in CONSTANTS] + [
        DEADTIME_ZONE * i0, 1.0 / (DEADTIME_STEP * i0) if rule else 0.0,
        1.0 / DEADTIME_MIN_SUBSTEP, 1.0 / (min(model.L_d, model.L_q) * MAX_ELECTRICAL_HL)]
    switches = [int(model.harmonics), int(model.supply_on), int(model.stiction),
                int(not model.stiction), int(rule)]
    return consts, switches


def ctypes_step(out_dir: Path):
    """A drop-in for ``plant_model.fast.make_rigid_advance``: the same
    ``advance(iq, lam, x, v, u_q, u_d, F_L, t0, H, n, n_max) -> (iq, lam, x, v, n)``,
    computed by advance.c, called through ``ctypes``."""
    f = ctypes.CDLL(str(_compile(out_dir / "libadvance.so", SOURCE))).emla_rigid_advance
    dbl = ctypes.c_double
    f.argtypes = [ctypes.POINTER(dbl), ctypes.POINTER(ctypes.c_int), ctypes.POINTER(dbl),
                  dbl, dbl, dbl, dbl, dbl, ctypes.c_int, ctypes.c_int]
    f.restype = ctypes.c_int

    def make(model: EmlaModel):
        consts, switches = _pack(model)
        k = (dbl * len(consts))(*consts)
        flags = (ctypes.c_int * len(switches))(*switches)
        y = (dbl * 4)()

        def advance(iq, lam, x, v, u_q, u_d, F_L, t0, H, n, n_max):
            y[0] = iq
            y[1] = lam
            y[2] = x
            y[3] = v
            n = f(k, flags, y, u_q, u_d, F_L, t0, H, n, n_max)
            return y[0], y[1], y[2], y[3], n

        return advance

    return make


def extension_step(out_dir: Path):
    """The same drop-in, computed by advance.c as an extension module on CPython's
    stable ABI (``advance_module.c``), or None where Python's headers are missing."""
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        print(f"(no Python.h in {include}: the extension module is left out)")
        return None
    lib = _compile(out_dir / "_advance.abi3.so", SOURCE.with_name("advance_module.c"),
                   f"-I{include}")
    spec = importlib.util.spec_from_file_location("_advance", lib)
    ext = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ext)

    def make(model: EmlaModel):
        consts, switches = _pack(model)
        return functools.partial(ext.advance, struct.pack(f"{len(consts)}d", *consts),
                                 struct.pack(f"{len(switches)}i", *switches))

    return make


@contextlib.contextmanager
def with_step(make):
    """Plants built inside this context use ``make`` for their rigid step."""
    saved = plant_module.make_rigid_advance
    plant_module.make_rigid_advance = make
    try:
        yield
    finally:
        plant_module.make_rigid_advance = saved


def check_switches(make_c) -> int:
    """Steps compared over every switch combination of the bit-equality test; raises on
    the first difference."""
    count = 0
    for stiction, harmonics, supply, k_env in itertools.product(
            (False, True), (False, True), (False, True), (0.0, 2e5)):
        P = EmlaParameters(flux_harmonics=harmonics, supply_disturbance=supply,
                           k_env=k_env, stiction=stiction)
        model = EmlaModel(P)
        py, c = make_rigid_advance(model), make_c(model)
        for iq, lam, xm, vm, uq, ud, FL, t0, n in CASES.rigid_step_cases(model, 300):
            for n_max in (n, 32):
                args = (iq, lam, xm, vm, uq, ud, FL, t0, 1e-3, n, n_max)
                a, b = py(*args), c(*args)
                if a != b:
                    raise SystemExit(f"compiled step differs: switches stiction={stiction} "
                                     f"harmonics={harmonics} supply={supply} "
                                     f"k_env={k_env}, inputs {args}: {a} against {b}")
                count += 1
    return count


def check_paper_loop(make_c, steps: int) -> None:
    """The paper loop with the Python plant, the compiled plant fed the same commands:
    states, sensors and sub-step counts equal at every step."""
    traj, ctrl, plant, load = paper_loop("drs-blf")
    with with_step(make_c):
        twin = EmlaPlant(plant.params, x0=0.045)
    for k in range(steps):
        t = k * 1e-3
        xr, vr, _ = traj.evaluate(t)
        uq, ud = ctrl.step(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d)
        plant.step(uq, ud, load(t))
        twin.step(uq, ud, load(t))
        a = (plant.y, plant.x, plant.v, plant.i_q, plant.i_d, plant.last_substeps)
        b = (twin.y, twin.x, twin.v, twin.i_q, twin.i_d, twin.last_substeps)
        if a != b:
            raise SystemExit(f"paper loop: the compiled plant differs at step {k}: {a} "
                             f"against {b}")


def plant_step_us(plant: EmlaPlant, n: int) -> float:
    ps = plant.step
    t0 = time.perf_counter()
    for _ in range(n):
        ps(20.0, 1.0, 1000.0)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0,
                    help="simulated time of each co-simulation run and of the loop check")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best kept)")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error(f"--rounds={args.rounds} must be at least 1")
    n = int(round(args.seconds * 1000))
    tmp = tempfile.TemporaryDirectory()
    steps = {"python": None, "ctypes": ctypes_step(Path(tmp.name))}
    ext = extension_step(Path(tmp.name))
    if ext is not None:
        steps["extension"] = ext

    for name, make in steps.items():
        if make is None:
            continue
        count = check_switches(make)
        check_paper_loop(make, n)
        print(f"{name}: bit-equal to the Python step on {count} steps over the 16 switch "
              f"combinations and over the paper loop's first {args.seconds:.0f} s (states, "
              "sensors, sub-step counts)")

    plants = {}
    for name, make in steps.items():
        with with_step(make) if make else contextlib.nullcontext():
            plants[name] = EmlaPlant()
    best = dict.fromkeys(steps, float("inf"))
    for _ in range(args.rounds):
        for name, p in plants.items():
            p.reset()
            best[name] = min(best[name], plant_step_us(p, 20000))
    print("plant.step (20 V, 1 V, 1 kN from rest, 20 s, best of "
          f"{args.rounds}): " + ", ".join(
              f"{name} {us:.2f} us ({us / best['python']:.2f})" for name, us in best.items()))

    cosim(args, n, steps)
    tmp.cleanup()


def cosim(args, n: int, steps: dict) -> None:
    """The paper scenario through the FMUs with each step, and the trivial pair."""
    repo = HERE.parent
    fmu_dir = repo / "build" / "fmus"
    ensure_fmus(fmu_dir)
    tmp = tempfile.TemporaryDirectory()
    lag = fmu_build.build_fmu(repo / "tests" / "fixtures" / "lag_fmu.py", Path(tmp.name))
    scn = load_scenario(repo / "scenarios" / "paper.toml")
    walls = {name: [] for name in (*steps, "trivial")}
    records = {}
    with contextlib.ExitStack() as stack:
        # the plant FMU imports this process's plant_model (one interpreter), and its core
        # is built at each run's initialization: the step is chosen per run
        paper = stack.enter_context(Master(scn.system(fmu_dir, "drs-blf")))
        trivial = stack.enter_context(Master(trivial_system(lag)))
        for _ in range(args.rounds):
            for name, make in steps.items():
                with with_step(make) if make else contextlib.nullcontext():
                    t0 = time.perf_counter()
                    records[name] = paper.run(args.seconds)
                    walls[name].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            trivial.run(args.seconds)
            walls["trivial"].append(time.perf_counter() - t0)
    tmp.cleanup()
    a = records["python"]
    same = all((a[c] == b[c]).all() for b in records.values() for c in a.names)
    us = {k: min(v) / n * 1e6 for k, v in walls.items()}
    print(f"paper scenario through the FMUs ({scn.algorithm}, {args.seconds:.0f} s, best of "
          f"{args.rounds}; recordings identical: {same}):")
    for name in steps:
        print(f"  {name:9s} step: {us[name]:5.1f} us/step, {1000 / us[name]:5.1f}x real "
              f"time, {us['trivial'] / us[name]:.2f} of the trivial pair's ceiling")
    print(f"  trivial pair:   {us['trivial']:5.1f} us/step, {1000 / us['trivial']:5.1f}x")


if __name__ == "__main__":
    main()
