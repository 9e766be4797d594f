"""The tuning run (paper Section VI, eq 67): ``tune()`` drives an optimiser (Jaya, or
CMA-ES) over a controller's gains, evaluates each candidate through the executor
(``cosim.tuning.executor``) on the objective (``cosim.tuning.objective``), stops by the
rule of ``cosim.tuning.convergence`` and writes its outputs (``cosim.tuning.outputs``).

A diverging or failing candidate costs +inf and is recorded; it never stops the run.
Results are identical for a seed whatever the executor, because all random draws happen
in the optimiser object of the driving process.
"""

from __future__ import annotations

import json
import math
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

from cosim.base.errors import CosimError, TuningError
from cosim.base.fsio import OutputError, hold_lock
from cosim.design.boxes import Box, default_bounds
from cosim.engine import workers as worker_cache
from cosim.experiment.scenario import load_scenario
from cosim.tuning.convergence import (
    EVALS_PER_GAIN,
    STOP_TOL,
    ConvergenceError,
    StopRule,
    curve_of,
    generations_for,
    stop_report,
)
from cosim.tuning.direct import all_ours
from cosim.tuning.executor import Executor
from cosim.tuning.jaya import Jaya, JayaError
from cosim.tuning.objective import (
    DEFAULT_BOUND_MARGIN,
    DEFAULT_DELAY_MARGIN,
    DEFAULT_OBJECTIVE,
    OBJECTIVES,
    TuningSpec,
    cost_parts,
    evaluate,
    extra_samples,
)
from emla_spec import registry
from emla_spec.registry import Interface


def gain_names(controller: str) -> tuple[str, ...]:
    """The tuned gains of *controller*, in vector order (``Controller.gain_names``)."""
    try:
        return registry.gain_names(controller)
    except KeyError as exc:
        raise TuningError(exc.args[0]) from None


#: the optimisers of ``tune`` (``--optimizer``): Jaya (the paper's, the default) and CMA-ES
OPTIMIZERS = ("jaya", "cma")


def make_optimizer(optimizer: str, dim: int, *, population: int, seed, signature_extra):
    """A Jaya or CMA-ES instance on [0, 1]^dim (``ask``/``tell``/``checkpoint``)."""
    from cosim.tuning.cmaes import CmaError, CmaEs  # pycma: only for --optimizer cma

    if optimizer not in OPTIMIZERS:
        raise TuningError(f"optimizer={optimizer!r}: expected one of {', '.join(OPTIMIZERS)}")
    try:
        if optimizer == "cma":
            return CmaEs(dim, population=population, seed=seed, signature_extra=signature_extra)
        return Jaya(
            [(0.0, 1.0)] * dim, population=population, seed=seed, signature_extra=signature_extra
        )
    except (JayaError, CmaError) as exc:
        raise TuningError(str(exc)) from None


def tune(
    scenario,
    controller: str,
    fmu_dir,
    *,
    gains=None,
    bounds=None,
    population: int = 15,
    generations: int | None = None,
    seed: int = 1,
    workers: int = 1,
    scheduler=None,
    checkpoint=None,
    resume: bool = False,
    progress=True,
    base_parameters=None,
    objective: str = DEFAULT_OBJECTIVE,
    algorithm: str | None = None,
    overwrite: bool = False,
    interface: Interface | None = None,
    loop: str = "auto",
    optimizer: str = "jaya",
    evals_per_gain: float = EVALS_PER_GAIN,
    stop_tol: float = STOP_TOL,
    extra_delay: float | None = None,
    delay_margin: int = DEFAULT_DELAY_MARGIN,
    caps: bool = True,
    bound_margin: float = DEFAULT_BOUND_MARGIN,
):
    """Run Jaya (or CMA-ES); returns (result, names).  See ``write_outputs`` for the files.

    Budget and stop (``cosim.tuning.convergence``): at most ``generations`` generations after the
    initial one, by default enough for ``evals_per_gain`` evaluations per tuned gain; the
    run stops earlier once the best cost improved by less than ``stop_tol`` over the last
    third of the evaluations (after at least ``MIN_EVALS_PER_GAIN`` per gain; ``stop_tol =
    0`` never stops early), or when CMA-ES meets its own termination criteria.
    ``result.stop`` records the rule, the budget and whether the rule was met.

    ``optimizer``: "jaya" (the paper's Algorithm 3) or "cma" (CMA-ES, ``cosim.tuning.cmaes``), on
    the same [0, 1] coordinates of the same log-scaled boxes, with the same objective and
    margin check.

    ``algorithm``, ``interface``: the loop's timing and how the controller drives the plant
    (None: the scenario's); the torque interface tunes no current-loop gain
    (``Controller.drive_gains``).

    ``objective``: "eq67" is the paper's eq 67 alone; "eq67n+bounds" (default) is eq 67
    normalised by rho_1 and rho_2 (``objective_normalised``), "eq67+bounds" eq 67 as
    written, each plus ``BOUND_PENALTY[objective] * bound_penalty``: the relative excess of
    each subsystem error over its
    safety bound rho_j (the same bounds for every controller) and the fraction of time a
    voltage command is saturated, so the tuner keeps the bounds and the command authority
    the controller is there to guarantee.

    ``checkpoint``: written atomically after every generation.  ``resume=True`` continues
    it and needs it to exist; without ``resume`` an existing checkpoint is an error unless
    ``overwrite=True`` (a new run would replace it).  On Ctrl-C the checkpoint holds the
    last finished generation and ``KeyboardInterrupt`` propagates.

    ``extra_delay``: the loop's extra command delay [s] (None: the scenario's);
    ``delay_margin``: the cost of a candidate is the larger of the loop's and the loop's
    with that many more samples of command delay (0: the loop's alone; docs/tuning.md,
    "Delay margin").  ``bound_margin``: the constraint terms count each error's excess over
    (1 - bound_margin) rho_j (docs/tuning.md, "Bound margin").  ``caps=False``: the
    DRS-BLF's epsilon_1, epsilon_2 searched up to their stability tops, without the
    barrier's feasibility caps (``default_bounds``).

    ``loop``: "auto" (default) evaluates through the direct loop when every component of
    the scenario is the project's own (``cosim.tuning.direct``, with the plant's compiled
    step), through the FMUs otherwise; "fmus" or "direct" chooses.  Gains found through
    the direct loop are checked through the FMUs (the same cost, to the last bit) before
    they are returned (``check_through_fmus``).
    """
    check_checkpoint(checkpoint, resume=resume, overwrite=overwrite)
    if checkpoint is not None:  # one tune per checkpoint at a time (a second is refused)
        try:
            hold_lock(checkpoint, "checkpoint")
        except OutputError as exc:
            raise TuningError(str(exc)) from None
    if objective not in OBJECTIVES:
        raise TuningError(f"objective={objective!r}: expected one of {', '.join(OBJECTIVES)}")
    gain_names(controller)  # TuningError naming the known controllers

    scn = load_scenario(scenario, interface=interface)
    if isinstance(delay_margin, bool) or not isinstance(delay_margin, int) or delay_margin < 0:
        raise TuningError(f"delay_margin={delay_margin!r} must be an integer >= 0 (samples)")
    if (
        isinstance(bound_margin, bool)
        or not isinstance(bound_margin, int | float)
        or not 0.0 <= bound_margin < 1.0
    ):
        raise TuningError(f"bound_margin={bound_margin!r} must be a fraction in [0, 1)")
    if extra_delay is not None:
        try:
            scn.set_extra_delay(extra_delay, "extra_delay")
        except CosimError as exc:
            raise TuningError(str(exc)) from None
    algorithm = algorithm or scn.algorithm
    interface = scn.interface
    try:
        registry.controller(controller).check_interface(interface)
    except KeyError as exc:
        raise TuningError(exc.args[0]) from None
    known = registry.controller(controller).gain_names(interface)
    names = tuple(gains or known)
    for n in names:
        if n not in known:
            raise TuningError(
                f"unknown gain name {n!r} for {controller} in the {interface} "
                f"interface (known: {', '.join(known)})"
            )
    if len(set(names)) != len(names):
        raise TuningError(f"gain names repeat: {names}")
    fixed = {**scn.controller_parameters.get(controller, {}), **(base_parameters or {})}
    box = search_boxes(scn, controller, names, fixed=fixed, algorithm=algorithm, caps=caps)
    for n, b in (bounds or {}).items():
        if n not in names:
            raise TuningError(f"bounds given for {n!r}, which is not tuned")
        box[n] = b if isinstance(b, Box) else Box(*b)
    boxes = tuple((box[n].lo, box[n].hi, box[n].log) for n in names)

    if loop not in ("auto", "fmus", "direct"):
        raise TuningError(f"loop={loop!r}: expected one of auto, fmus, direct")
    if loop == "direct" and not all_ours(scn):
        why = (
            f"has a user's component ({', '.join(sorted(scn.components))})"
            if scn.components
            else f"runs the {scn.interface} interface"
        )
        raise TuningError(f"loop='direct': {Path(scenario).name} {why}; it tunes through the FMUs")
    loop = ("direct" if all_ours(scn) else "fmus") if loop == "auto" else loop
    spec = TuningSpec(
        str(Path(scenario).resolve()),
        controller,
        names,
        str(Path(fmu_dir)),
        tuple(sorted((base_parameters or {}).items())),
        objective,
        algorithm,
        interface,
        boxes,
        loop,
        extra_delay,
        delay_margin,
        float(bound_margin),
    )
    from cosim.tuning.cmaes import CmaError  # pycma: only for --optimizer cma

    if generations is None:
        try:
            generations = generations_for(len(names), population, evals_per_gain)
        except ConvergenceError as exc:
            raise TuningError(str(exc)) from None
    if int(generations) != generations or generations < 0:
        raise TuningError(f"generations={generations!r} must be an integer >= 0")
    try:
        rule = StopRule.for_gains(len(names), tol=stop_tol, population=population)
    except ConvergenceError as exc:
        raise TuningError(str(exc)) from None
    jaya = make_optimizer(
        optimizer,
        len(names),
        population=population,
        seed=seed,
        signature_extra={
            "scenario": Path(scenario).name,
            "controller": controller,
            "gains": names,
            "base": spec.base_parameters,
            "objective": objective,
            "algorithm": algorithm,
            "interface": interface.key,
            "boxes": boxes,
            "extra_delay": scn.extra_delay,
            "delay_margin": delay_margin,
            "caps": caps,
            **({"bound_margin": float(bound_margin)} if bound_margin else {}),
        },
    )
    if resume:
        try:
            jaya.resume(checkpoint)
        except (JayaError, CmaError) as exc:
            raise TuningError(f"--resume: {exc}") from None
    t0 = time.perf_counter()
    fn = partial(evaluate, spec)
    reason = "maximum budget"
    try:
        with Executor(workers=workers, scheduler=scheduler) as ex:
            while jaya.generation < generations:
                if jaya.generation >= 0 and rule.converged(curve_of(jaya.history)):
                    reason = "stop rule"
                    break
                if jaya.stop():
                    reason = "CMA-ES termination: " + ", ".join(sorted(jaya.stop()))
                    break
                cands = jaya.ask()
                jaya.tell(ex.map(fn, [[float(v) for v in c] for c in cands]))
                if checkpoint is not None:
                    jaya.checkpoint(checkpoint)
                if progress:
                    _progress(jaya, generations, time.perf_counter() - t0)
    except KeyboardInterrupt:
        if checkpoint is not None and Path(checkpoint).exists():
            print(
                f"tuning interrupted: checkpoint {checkpoint} holds generation "
                f"{jaya.generation}; continue with --resume",
                file=sys.stderr,
                flush=True,
            )
        raise
    finally:
        worker_cache.close_all()
    check_finite(controller, jaya.result())
    if spec.loop == "direct":
        check_through_fmus(spec, jaya.result())
    if reason == "maximum budget" and rule.converged(curve_of(jaya.history)):
        reason = "stop rule"  # met at the last generation of the budget
    search = search_report(spec, jaya.result(), {n: box[n] for n in names})
    result = in_gains(jaya.result(), [box[n] for n in names])
    result.stop = {
        "optimizer": optimizer,
        "stopped_by": reason,
        **stop_report(jaya.history, rule, population * (generations + 1)),
    }
    result.search = search
    return result, names


#: a tuned gain this close to an end of its box (in Jaya's [0, 1] coordinates) sits on it
AT_EDGE = 0.01


def search_report(spec: TuningSpec, best, boxes: dict) -> dict:
    """What a gains file records of the search besides its convergence: each gain's box
    (lo, hi, log-scaled), the gains that ended on an end of their box (``AT_EDGE``: the
    box, not the loop, chose them), and the winner's cost split (``cost_parts``, one more
    evaluation of it; TuningError if it does not give the winner's cost again)."""
    try:
        parts = cost_parts(spec, [float(v) for v in best.x])
    finally:
        worker_cache.close_all()
    if parts["cost"] != best.cost:
        raise TuningError(
            f"the winning gains cost {best.cost!r} in the tuning and {parts['cost']!r} "
            "evaluated again: the evaluation is not repeatable, the gains are not used"
        )
    return {
        "boxes": {n: [b.lo, b.hi, "log" if b.log else "linear"] for n, b in boxes.items()},
        "at_box_edge": box_edges(dict(zip(boxes, best.x, strict=True))),
        "winner": parts,
    }


def search_boxes(
    scn, controller: str, names, *, fixed: dict, algorithm: str, caps: bool = True
) -> dict[str, Box]:
    """Each tuned gain's box (``default_bounds``) for the scenario's loop: its plant (the
    scenario's actuator, not the default one), step and extra delay (as simulated), the
    other parameters held at ``fixed``.  What ``tune`` searches, and what the results page
    recomputes for the committed gains (tools/results_assumptions.py)."""
    return default_bounds(
        controller,
        names,
        algorithm=algorithm,
        plant=scn.plant_parameters(),
        h=scn.step_size,
        parameters={k: v for k, v in fixed.items() if k not in names},
        interface=scn.interface,
        caps=caps,
        extra=extra_samples(scn),
    )


def box_edges(u: dict[str, float]) -> dict[str, str]:
    """{gain: "top" or "bottom"} of the gains within ``AT_EDGE`` of an end of their box,
    ``u`` each gain's place in it in Jaya's [0, 1] coordinates (``Box.unit``)."""
    return {
        n: "top" if v >= 1.0 - AT_EDGE else "bottom"
        for n, v in u.items()
        if v <= AT_EDGE or v >= 1.0 - AT_EDGE
    }


def check_finite(controller: str, result) -> None:
    """TuningError when no evaluation of a tuning gave a finite cost: its "best" gains are
    a random candidate, which no command writes (``tune``, ``compare`` and ``study`` stop
    with this error, exit status 2, before any file of gains is written)."""
    if not math.isfinite(result.cost):
        raise TuningError(
            f"{controller}: none of the {result.n_evaluations} evaluations gave a finite "
            "cost (every candidate failed, diverged or lacked the gain margin), so there "
            "are no tuned gains and none are written; run the tuning scenario with the "
            "controller's current gains (emla-cosim run) to see why it fails"
        )


def check_through_fmus(spec: TuningSpec, result) -> float:
    """The winning candidate of a tuning through the direct loop, evaluated through the
    FMUs: its cost, which must be the direct loop's (TuningError otherwise)."""
    import dataclasses

    try:
        cost = evaluate(dataclasses.replace(spec, loop="fmus"), [float(v) for v in result.x])
    finally:
        worker_cache.close_all()
    if not (cost == result.cost or (math.isinf(cost) and math.isinf(result.cost))):
        raise TuningError(
            f"the winning gains cost {result.cost!r} through the direct loop "
            f"and {cost!r} through the FMUs: the two loops differ, the gains "
            "are not used (tune with loop='fmus')"
        )
    return cost


def check_checkpoint(checkpoint, *, resume: bool, overwrite: bool) -> None:
    """The checkpoint rules of ``tune`` (before any work is done)."""
    if resume and overwrite:
        raise TuningError("--resume and --overwrite exclude each other")
    if checkpoint is None:
        if resume:
            raise TuningError("--resume needs a checkpoint file")
        return
    ck = Path(checkpoint)
    if ck.is_dir():
        raise TuningError(f"checkpoint {ck} is a folder")
    if resume and not ck.exists():
        raise TuningError(
            f"--resume: no checkpoint at {ck} (nothing to continue; run without --resume to start)"
        )
    if not resume and ck.exists() and not overwrite:
        try:
            gen = f" (generation {int(json.loads(ck.read_text())['generation'])})"
        except Exception:
            gen = ""
        raise TuningError(
            f"checkpoint {ck} exists{gen}: continue it with --resume, or start "
            "again with --overwrite (which replaces it)"
        )


def in_gains(result, boxes):
    """A Jaya result on [0, 1] coordinates with every vector mapped to gains."""
    import dataclasses

    def gains(u):
        return np.array([b.gain(float(v)) for b, v in zip(boxes, u, strict=True)])

    history = [{**h, "best_x": gains(h["best_x"]).tolist()} for h in result.history]
    return dataclasses.replace(
        result,
        x=gains(result.x),
        population=np.array([gains(u) for u in result.population]),
        history=history,
        evaluations=[(g, gains(u).tolist(), c) for g, u, c in result.evaluations],
    )


def _progress(jaya: Jaya, generations: int, wall: float) -> None:
    g = jaya.generation
    frac = (g + 1) / (generations + 1)
    bar = "#" * int(25 * frac)
    best = jaya.history[-1]["best_cost"]
    line = (
        f"gen {g:3d}/{generations} [{bar:<25s}] best {best:.6g}  "
        f"{jaya.history[-1]['n_failed']} failed  {wall:6.0f} s"
    )
    if sys.stderr.isatty():
        sys.stderr.write("\r" + line + ("\n" if g == generations else ""))
    else:
        sys.stderr.write(line + "\n")
    sys.stderr.flush()
