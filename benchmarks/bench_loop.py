"""Wall time per simulated 1 ms step of planner + DRS-BLF + plant in the direct loop.

All non-idealities on (flux harmonics, supply ripple + dead time + voltage noise,
18-bit quantization, measurement noise).  Prints, for the plant's interpreted step
(``plant_model/fast.py`` run as Python) and its compiled step (the same file compiled by
``fmu_build.compiled``; left out where it cannot be built), interleaved in one run, the
per-component split: the plant's RK4 step and the rest of ``plant.step`` (input noise,
sensors, state forms), the controller law, the planner; then the compiled/interpreted
ratios, and the accuracy figure of tests/test_plant_reference.py for the chosen sub-step
settings.

    python benchmarks/bench_loop.py [--seconds 30] [--no-accuracy]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

from _reference import test_module  # benchmarks/_reference.py

from cosim.engine.direct_loop import paper_loop, run_direct
from fmu_build.compiled import activate
from plant_model import EmlaParameters
from plant_model.step_choice import STEP_ENV


def per_step(fn, n, repeat: int = 3):
    """Best of ``repeat`` timings after a short warm-up (the machine is shared)."""
    fn(min(n, 2000))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def measure(P, n, show):
    """The figures of one round for the plant step the environment chooses."""
    traj, ctrl, plant, load = paper_loop("drs-blf", plant_params=P)
    if show:
        print(
            f"[{plant.step_kind.split(' ')[0]}] plant: adaptive RK4 sub-steps (fewest at "
            f"rest / paper peak speed / 3000 rpm: {plant.substeps_for(0.0)} / "
            f"{plant.substeps_for(0.03125)} / {plant.substeps_for(314.16 / plant.params.c_RL)}"
            "; more near the dead-time zone), all non-idealities on; step: "
            f"{plant.step_kind}"
        )

    def bare(n):
        plant.reset(x0=0.045)
        ctrl.reset()
        ev, cs, ps, ld = traj.evaluate, ctrl.step, plant.step, load
        for k in range(n):
            t = k * 1e-3
            xr, vr, _ = ev(t)
            uq, ud = cs(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d)
            ps(uq, ud, ld(t))

    def plant_only(n):
        ps = plant.step
        for _ in range(n):
            ps(20.0, 1.0, 1000.0)

    def advance_only(n):
        plant.reset(x0=0.045)
        plant_only(50)  # a state of the same kind as plant_only's
        adv = plant._rigid.advance
        iq, id_, x, v = plant.y
        lam = plant._Ld * id_ + plant._flux_fn(x)[0]
        for _ in range(n):
            adv(iq, lam, x, v, 20.0, 1.0, 1000.0, 0.05, 1e-3, 2, 32)

    def ctrl_only(n):
        cs = ctrl.step
        for _ in range(n):
            cs(0.1, 0.01, 0.1001, 0.0101, 3.0, 0.1)

    def traj_only(n):
        ev = traj.evaluate
        for k in range(n):
            ev(k * 1e-3)

    def mean_substeps(n):
        plant.reset(x0=0.045)
        ctrl.reset()
        total = 0
        for k in range(n):
            t = k * 1e-3
            xr, vr, _ = traj.evaluate(t)
            plant.step(*ctrl.step(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d), load(t))
            total += plant.last_substeps
        return total / n

    out = {"loop": per_step(bare, n)}
    t0 = time.perf_counter()
    rec = run_direct(*paper_loop("drs-blf", plant_params=P), duration=n / 1000)
    out["recorded"] = (time.perf_counter() - t0) / rec.n_steps * 1e6
    out["substeps"] = mean_substeps(n)
    plant.reset(x0=0.045)
    out["plant"] = per_step(plant_only, n)
    out["advance"] = per_step(advance_only, n)
    out["rest"] = out["plant"] - out["advance"]
    out["ctrl"] = per_step(ctrl_only, n)
    out["traj"] = per_step(traj_only, n)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated time per figure")
    ap.add_argument("--no-accuracy", action="store_true", help="skip the Radau comparison")
    args = ap.parse_args()
    n = int(args.seconds * 1000)
    P = EmlaParameters()
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} "
        f"python {platform.python_version()}"
    )
    forms = ["interpreted"] + (["compiled"] if activate() else [])
    figures = {form: {} for form in forms}
    for round_ in range(2):  # interleaved: both forms see the same (shared) machine
        for form in forms:
            os.environ[STEP_ENV] = form
            for name, value in measure(P, n, round_ == 0).items():
                figures[form][name] = min(value, figures[form].get(name, value))
    os.environ.pop(STEP_ENV, None)
    labels = {
        "loop": "direct loop, no recording [us/step]",
        "recorded": "direct loop, recording 26 ch. [us/step]",
        "substeps": "  RK4 sub-steps per step (mean)",
        "plant": "  plant.step [us]",
        "advance": "    of it the RK4 step (advance) [us]",
        "rest": "    noise, sensors, state forms [us]",
        "ctrl": "  DRS-BLF step [us]",
        "traj": "  planner evaluate [us]",
    }
    print(
        f"{'':42s}"
        + "".join(f"{form:>13s}" for form in forms)
        + ("   compiled/interpreted" if len(forms) > 1 else "")
    )
    for key, label in labels.items():
        vals = [figures[form][key] for form in forms]
        ratio = f"   {vals[1] / vals[0]:6.2f}" if len(vals) > 1 and vals[0] else ""
        print(f"{label:42s}" + "".join(f"{v:13.2f}" for v in vals) + ratio)
    for form in forms:
        print(f"[{form}] direct loop {1000 / figures[form]['loop']:5.1f}x real time")
    print(
        "targets: plant.step compiled <= 0.3 of interpreted; direct loop <= 25 us/step "
        "(no recording), plant.step <= 5 us"
    )
    if not args.no_accuracy:
        tr = test_module("test_plant_reference")

        for name, steps, x0 in (("rated", 450, 0.05), ("loaded", 450, 0.15), ("dither", 400, 0.1)):
            Pd = tr.deterministic(EmlaParameters())
            prof = tr.PROFILES[name]
            got, ref = tr.run_pair(Pd, prof, steps, x0=x0)
            ex, ei = tr.rel_errors(got, ref)
            print(
                f"accuracy vs Radau rtol 1e-10 ({name}): position {ex:.2e} rel "
                f"(limit 1e-6), currents {ei:.2e} rel (limit 1e-4)"
            )


if __name__ == "__main__":
    main()
