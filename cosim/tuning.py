"""Jaya tuning of controller gains over FMU parameters (paper Section VI, eq 67).

Each candidate gain vector is written into the controller FMU's parameters, the tuning
scenario runs through the FMU master, and the cost is eq 67 on the recorded errors, by
default made dimensionless (``cosim.metrics.objective_normalised``):
f = sqrt(mean(e1^2) / rho_1^2 + mean(e2^2) / rho_2^2), e1 = x - x_ref, e2 = v - v_ref,
plus the constraint terms (``bound_penalty``); the paper's form, sqrt(||e1||^2 + ||e2||^2)
in mixed units, is ``--objective eq67`` (docs/tuning.md).

Candidates are evaluated by an executor:
  - ``serial``: in this process;
  - ``processes``: a pool of worker processes; each keeps its FMU instances (one Master)
    and resets them (fmi2Reset) between candidates;
  - ``dask``: the same function on a Dask distributed cluster (``scheduler`` address);
    workers cache their Master the same way.  Workers need this package importable and the
    FMU folder readable at the same path.
A diverging or failing candidate (FMU error, NaN) costs +inf and is recorded; it never
stops the run.  Results are identical for a seed whatever the executor, because all random
draws happen in the Jaya object of the driving process.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from functools import partial
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from emla_spec import registry

from . import direct_tuning
from . import workers as worker_cache
from .convergence import (
    EVALS_PER_GAIN,
    STOP_TOL,
    ConvergenceError,
    StopRule,
    curve_of,
    generations_for,
    stop_report,
)
from .direct_tuning import all_ours
from .errors import CosimError, RunInterrupted, SimulationAborted
from .experiment import rho_of
from .fsio import OutputError, atomic_write, hold_lock, save_figure, write_text
from .gains import GainsFileError, read_gains
from .jaya import Jaya, JayaError
from .master import Master
from .metrics import objective_eq67, objective_normalised, tracking_mask
from .scenario import load_scenario
from .ssp import read_parameter_set, write_parameter_set
from .stability import GAIN_MARGIN, barrier_caps, gain_limit, gains_of, is_stable, limited


class TuningError(CosimError):
    """A tuning run could not be set up (gains, bounds, executor, checkpoint)."""


def gain_names(controller: str) -> tuple[str, ...]:
    """The tuned gains of *controller*, in vector order (``Controller.gain_names``)."""
    try:
        return registry.gain_names(controller)
    except KeyError as exc:
        raise TuningError(exc.args[0]) from None


@dataclass(frozen=True)
class Box:
    """Search interval of one gain; Jaya works on u in [0, 1], the gain is lo..hi in it,
    geometric when ``log`` (a gain spanning decades), linear otherwise."""

    lo: float
    hi: float
    log: bool = True

    def __post_init__(self):
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and 0 < self.lo < self.hi):
            raise TuningError(
                f"search box ({self.lo!r}, {self.hi!r}) must have 0 < lo < hi, both finite"
            )

    def gain(self, u: float) -> float:
        if self.log:
            return self.lo * (self.hi / self.lo) ** u
        return self.lo + (self.hi - self.lo) * u

    def unit(self, g: float) -> float:
        if self.log:
            return math.log(g / self.lo) / math.log(self.hi / self.lo)
        return (g - self.lo) / (self.hi - self.lo)


#: decades below a loop gain's stability limit that its box reaches down to
BOX_DECADES = 3
#: PID gains whose tunings kept ending at the box's lower end (Kp_i: an integral-dominated
#: current loop; Ki_x: little position integral): their boxes reach this many decades down
PID_BOX_DECADES = {"Kp_i": 5, "Ki_x": 5}
#: the barrier's initial gain zeta_j theta0_j / rho_j^2 spans this share of epsilon_j's top
#: (up to the whole of it: the gain-margin check, with the barrier at the gain its
#: adaptation reaches, is what bounds it)
BARRIER_SHARE = (1e-6, 1.0)
#: beta_j (the adaptation's rate) and kappa_j (its leak: theta_j settles at
#: zeta_j phi_j^2 / (2 kappa_j)); the exact update of theta_j is stable for any value, and a
#: small kappa_j (a large settled barrier gain) is bounded by the gain-margin check, so the
#: boxes are wide: tunings on (0.01, 100) ended with kappa_1, kappa_3, kappa_4 at 0.01 and
#: beta_2, beta_4 near 100
ADAPTATION_BOX = {"beta": (0.01, 1e4), "kappa": (1e-5, 100.0)}


def default_bounds(
    controller: str,
    names=None,
    *,
    algorithm: str = "jacobi",
    plant=None,
    h: float = 1e-3,
    parameters=None,
    interface: str = "voltage",
) -> dict:
    """Search box per gain, from the plant and the loop's timing (docs/tuning.md).

    Each loop gain (the DRS-BLF's epsilon_j, every PID gain) spans ``BOX_DECADES`` decades
    up to a top: its sampled-data stability limit divided by ``GAIN_MARGIN``, the limit
    computed (``cosim.stability.gain_limit``) with the other gains at the cascade design
    for this ``algorithm``; for the DRS-BLF's epsilon_1 and epsilon_2 at most the barrier's
    feasibility cap (``cosim.stability.barrier_caps``: an error at its bound must not
    command the next subsystem beyond its bound).  The DRS-BLF's zeta_j span the barrier's
    initial gain zeta_j theta0_j / rho_j^2 over ``BARRIER_SHARE`` of epsilon_j's top,
    beta_j and kappa_j ``ADAPTATION_BOX``; the PID's Kp_i and Ki_x reach
    ``PID_BOX_DECADES`` below their top.  All log-scaled.  ``parameters``: the
    scenario's fixed controller parameters (rho_j, theta0_j).  ``interface``: the loop the
    limits are those of (``cosim.stability``; the torque interface tunes no current loop).
    """
    spec = registry.controller(controller)
    names = names or spec.gain_names(interface)
    fixed = dict(parameters or {})
    design = {
        **gains_of(controller, fixed),
        **spec.design_gains(plant, h, algorithm, None, interface),
    }

    def top(name):
        return (
            gain_limit(controller, design, name, plant, h, algorithm, interface=interface)
            / GAIN_MARGIN
        )

    return {n: Box(*lo_hi) for n, lo_hi in spec.search_boxes(names, design, top, interface).items()}


def pid_boxes(names, design: dict, top, interface: str = "voltage") -> dict:
    """The PID's boxes: every gain a loop gain, ``BOX_DECADES`` (``PID_BOX_DECADES``)
    decades up to its top."""
    return {n: (top(n) / 10.0 ** PID_BOX_DECADES.get(n, BOX_DECADES), top(n)) for n in names}


def drs_blf_boxes(names, design: dict, top, interface: str = "voltage") -> dict:
    """The DRS-BLF's boxes: epsilon_j ``BOX_DECADES`` decades up to its top, at most the
    barrier's feasibility cap; zeta_j the barrier's initial gain over ``BARRIER_SHARE`` of
    epsilon_j's top; beta_j, kappa_j ``ADAPTATION_BOX``."""
    caps = barrier_caps(design, interface)

    def eps_top(name):
        return min(top(name), caps.get(name, math.inf))

    box = {}
    for n in names:
        kind, _, j = n.rpartition("_")
        if kind == "epsilon":
            hi = eps_top(n)
            box[n] = (hi / 10.0**BOX_DECADES, hi)
        elif kind == "zeta":
            scale = eps_top(f"epsilon_{j}") * design[f"rho_{j}"] ** 2 / design[f"theta0_{j}"]
            box[n] = (BARRIER_SHARE[0] * scale, BARRIER_SHARE[1] * scale)
        else:
            box[n] = ADAPTATION_BOX[kind]
    return box


def margin_ok(
    controller: str,
    gains: dict,
    algorithm: str,
    plant=None,
    h: float = 1e-3,
    interface: str = "voltage",
) -> bool:
    """True if the linearised loop stays stable with any one loop gain times GAIN_MARGIN."""
    g = gains_of(controller, gains)
    if not is_stable(controller, g, plant, h, algorithm, interface):
        return False
    for n in limited(controller, interface):
        if not is_stable(controller, {**g, n: g[n] * GAIN_MARGIN}, plant, h, algorithm, interface):
            return False
    return True


#: "eq67n+bounds" (default): eq 67 normalised by rho_1, rho_2 plus the constraint terms;
#: "eq67+bounds": eq 67 in mixed units plus the constraint terms; "eq67": the paper's alone
OBJECTIVES = ("eq67n+bounds", "eq67+bounds", "eq67")
DEFAULT_OBJECTIVE = "eq67n+bounds"
#: weight of the constraint terms: with "eq67n+bounds" one bound exceeded by 10 % adds 1.0,
#: about ten times a good normalised value on the tuning scenario (0.05-0.15), so feasible
#: gains win; with "eq67+bounds" it adds 0.1, about 20 times a good mixed-unit value
BOUND_PENALTY = {"eq67n+bounds": 10.0, "eq67+bounds": 1.0}


@dataclass(frozen=True)
class TuningSpec:
    """What a worker needs to evaluate a candidate (small and picklable)."""

    scenario: str
    controller: str
    gain_names: tuple
    fmu_dir: str
    base_parameters: tuple = ()  # fixed controller parameters ((name, value), ...)
    objective: str = DEFAULT_OBJECTIVE
    algorithm: str | None = None  # None: the scenario's
    interface: str | None = None  # None: the scenario's
    boxes: tuple = ()  # ((lo, hi, log), ...) per gain: Jaya's u in [0, 1] -> gain
    loop: str = "fmus"  # "fmus", or "direct" (cosim.direct_tuning; ours only)

    def key(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, default=str)


def bound_penalty(rec, rho, u_limits=None, i_max=None, drive: bool = False) -> float:
    """The constraint terms of the "eq67n+bounds" and "eq67+bounds" objectives.

    Sum over subsystems of the largest relative excess max(0, |e_j| / rho_j - 1), plus,
    when ``u_limits`` = ((u_q_min, u_q_max), (u_d_min, u_d_max)) is given, the fraction of
    the run during which u_q or u_d sits at a limit (sustained voltage saturation: the
    current loop has lost authority, typically a sampled-data limit cycle), plus, when
    ``i_max`` is given, the relative excess of the peak |i_q| over it (the current of the
    torque limit: an overshoot beyond it is a current the motor is not rated for).  With
    ``drive`` (the torque interface) the voltage term is the fraction of the run in which the
    servo drive's voltage met the inverter's limit (``plant.drive_limited``).

    The errors are the same quantities for both controllers: e1 = x - x_ref (the
    controller's ``e_1``), e2 = v - v_ref (measured; ``plant.v`` - ``trajectory.v_ref``),
    e3 = i_q - i_q*, e4 = i_d (docs/tuning.md: why e2 is the velocity tracking error and not
    the DRS-BLF's internal v - v_ref - u1).
    """
    total = 0.0
    if i_max is not None:
        total += max(0.0, float(np.max(np.abs(rec["plant.i_q"]))) / i_max - 1.0)
    for j in range(4):
        e = (
            np.asarray(rec["plant.v"]) - np.asarray(rec["trajectory.v_ref"])
            if j == 1
            else np.asarray(rec[f"controller.e_{j + 1}"])
        )
        peak = float(np.max(np.abs(e))) / rho[j]
        total += max(0.0, peak - 1.0)
    if u_limits is not None:
        at = np.zeros(len(rec["controller.u_q"]), dtype=bool)
        for name, (lo, hi) in zip(("controller.u_q", "controller.u_d"), u_limits, strict=True):
            u = np.asarray(rec[name])
            tol = 1e-9 * max(abs(lo), abs(hi), 1.0)
            at |= (u >= hi - tol) | (u <= lo + tol)
        total += float(np.mean(at)) if at.size else 0.0
    if drive:
        at = np.asarray(rec["plant.drive_limited"]) > 0
        total += float(np.mean(at)) if at.size else 0.0
    return total


def _limit_values(scn, controller: str, names) -> tuple | None:
    """The controller's parameters *names* in the scenario (defaults otherwise); None when
    the controller does not have them all (a law without that command limit)."""
    base = registry.parameters_class(controller)()
    if not all(hasattr(base, n) for n in names):
        return None
    p = scn.controller_parameters.get(controller, {})
    return tuple(float(p.get(n, getattr(base, n))) for n in names)


def current_limit(scn, controller: str) -> float | None:
    """The q current at the controller's torque limit, max(|tau_min|, tau_max) / k_tau
    (None: it has no torque limit)."""
    v = _limit_values(scn, controller, ("tau_min", "tau_max", "k_tau"))
    return None if v is None else max(abs(v[0]), v[1]) / v[2]


def voltage_limits(scn, controller: str) -> tuple | None:
    """The controller's (u_q, u_d) command limits in the scenario (defaults otherwise;
    None: it has no voltage limits)."""
    v = _limit_values(scn, controller, ("u_q_min", "u_q_max", "u_d_min", "u_d_max"))
    return None if v is None else ((v[0], v[1]), (v[2], v[3]))


def _scenario_for(spec: TuningSpec):

    scn = load_scenario(spec.scenario, interface=spec.interface)
    base = dict(scn.controller_parameters.get(spec.controller, {}))
    base.update(dict(spec.base_parameters))
    scn.controller_parameters[spec.controller] = base
    if spec.algorithm is not None:
        scn.algorithm = spec.algorithm
    return scn


def _master_for(spec: TuningSpec):
    """(Master, scenario) of the spec, kept by the worker; (None, scenario) for the
    direct loop (``spec.loop == "direct"``)."""

    def build():

        scn = _scenario_for(spec)
        if spec.loop == "direct":
            return None, scn
        record = [f"controller.e_{j}" for j in (1, 2, 3, 4)]
        if scn.interface == "torque":
            record.append("plant.drive_limited")
        return Master(scn.system(Path(spec.fmu_dir), spec.controller), record=record), scn

    return worker_cache.cached(spec.key(), build)


def evaluate(spec: TuningSpec, u) -> float:
    """Cost of one candidate (eq 67 + penalties); +inf for a failing or diverging one and
    for one whose linearised loop lacks the gain margin (``margin_ok``, not simulated).

    ``u``: Jaya's coordinates in [0, 1], mapped to gains through ``spec.boxes``.
    """
    x = [Box(*b).gain(float(v)) for b, v in zip(spec.boxes, u, strict=True)]
    try:
        master, scn = _master_for(spec)
    except Exception as exc:  # set-up errors are real errors, not a bad candidate
        raise TuningError(f"cannot set up the tuning scenario: {exc}") from exc
    gains = dict(zip(spec.gain_names, x, strict=True))
    if not margin_ok(
        spec.controller,
        {**scn.controller_parameters.get(spec.controller, {}), **gains},
        scn.algorithm,
        interface=scn.interface,
    ):
        return math.inf
    try:
        if master is None:  # every component ours: the same loop, without the FMUs
            try:
                rec = direct_tuning.run(scn, spec.controller, gains)
            except ValueError:  # gains the controller refuses (an FMU's init error)
                return math.inf
        else:
            rec = master.run(scn.duration, parameters={"controller": gains})
    except RunInterrupted:  # Ctrl-C stops the tuning, it is not a bad candidate
        worker_cache.drop(spec.key())
        raise KeyboardInterrupt from None
    except SimulationAborted:
        worker_cache.drop(spec.key())
        return math.inf
    except CosimError:
        worker_cache.drop(spec.key())
        return math.inf

    rho = rho_of(scn, spec.controller)
    # the tracking term over the scenario's tracking windows (the start transient out),
    # the constraint terms over the whole run (docs/tuning.md)
    track = tracking_mask(rec["time"], scn.windows)
    e1 = (rec["plant.x"] - rec["trajectory.x_ref"])[track]
    e2 = (rec["plant.v"] - rec["trajectory.v_ref"])[track]
    if spec.objective == "eq67n+bounds":
        f = objective_normalised(e1, e2, rho[0], rho[1])
    else:
        f = objective_eq67(rec["time"][track], e1, e2)
    if spec.objective in BOUND_PENALTY:
        drive = scn.interface == "torque"
        f += BOUND_PENALTY[spec.objective] * bound_penalty(
            rec,
            rho,
            None if drive else voltage_limits(scn, spec.controller),
            current_limit(scn, spec.controller),
            drive=drive,
        )
    return f if math.isfinite(f) else math.inf


#: seconds between a worker's checks that the driving process is still there
PARENT_POLL_S = 0.5


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:  # the driving process died (e.g. SIGKILL): leave too
            os._exit(70)


def _worker_init(parent: int) -> None:
    """In each local worker: SIGINT ignored (the driving process handles Ctrl-C and stops
    the workers), and a watcher that ends the worker when the driving process is gone."""
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="parent-watch").start()


class Executor:
    """Maps a picklable function over items: serial, local processes or Dask.

    Used for tuning candidates and for robustness samples alike.  Results come back in
    the order of the items (``imap``: one by one as they are ready, in that order).

    Local workers ignore SIGINT and end themselves within ``PARENT_POLL_S`` when the
    driving process dies; on an exception in the driving process (Ctrl-C) the pool's
    queued work is cancelled and its workers are terminated, so none is left behind.
    """

    def __init__(self, *, workers: int = 1, scheduler: str | None = None):
        self.kind = "dask" if scheduler else ("processes" if workers > 1 else "serial")
        self._pool = None
        self._client = None
        if scheduler:
            try:
                from distributed import Client
            except ImportError:
                raise TuningError(
                    "--scheduler needs Dask distributed: pip install 'emla-cosim[dask]'"
                ) from None
            try:
                self._client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise TuningError(
                    f"cannot reach the Dask scheduler at {scheduler!r} ({exc}). Hint: start "
                    "one with 'dask scheduler' and workers with 'dask worker "
                    f"{scheduler}', and check the address (tcp://host:8786)"
                ) from None
        elif workers > 1:
            self._pool = ProcessPoolExecutor(
                max_workers=int(workers),
                mp_context=get_context("spawn"),
                initializer=_worker_init,
                initargs=(os.getpid(),),
            )

    def imap(self, fn, items):
        """``fn(item)`` for each item, yielded in order as each is ready."""
        items = list(items)
        if self._client is not None:
            for fut in self._client.map(fn, items, pure=False):
                yield fut.result()
        elif self._pool is not None:
            yield from self._pool.map(fn, items)
        else:
            for i in items:
                yield fn(i)

    def map(self, fn, items) -> list:
        return list(self.imap(fn, items))

    def close(self, *, abort: bool = False) -> None:
        if self._pool is not None:
            if abort:
                procs = list((getattr(self._pool, "_processes", None) or {}).values())
                self._pool.shutdown(wait=False, cancel_futures=True)
                for p in procs:
                    p.terminate()
                for p in procs:
                    p.join(5.0)
            else:
                self._pool.shutdown()
        if self._client is not None:
            self._client.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        self.close(abort=exc_type is not None)


#: the optimisers of ``tune`` (``--optimizer``): Jaya (the paper's, the default) and CMA-ES
OPTIMIZERS = ("jaya", "cma")


def make_optimizer(optimizer: str, dim: int, *, population: int, seed, signature_extra):
    """A Jaya or CMA-ES instance on [0, 1]^dim (``ask``/``tell``/``checkpoint``)."""
    from .cmaes import CmaError, CmaEs  # pycma: only for --optimizer cma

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
    interface: str | None = None,
    loop: str = "auto",
    optimizer: str = "jaya",
    evals_per_gain: float = EVALS_PER_GAIN,
    stop_tol: float = STOP_TOL,
):
    """Run Jaya (or CMA-ES); returns (result, names).  See ``write_outputs`` for the files.

    Budget and stop (``cosim.convergence``): at most ``generations`` generations after the
    initial one, by default enough for ``evals_per_gain`` evaluations per tuned gain; the
    run stops earlier once the best cost improved by less than ``stop_tol`` over the last
    third of the evaluations (after at least ``MIN_EVALS_PER_GAIN`` per gain; ``stop_tol =
    0`` never stops early), or when CMA-ES meets its own termination criteria.
    ``result.stop`` records the rule, the budget and whether the rule was met.

    ``optimizer``: "jaya" (the paper's Algorithm 3) or "cma" (CMA-ES, ``cosim.cmaes``), on
    the same [0, 1] coordinates of the same log-scaled boxes, with the same objective and
    margin check.

    ``algorithm``, ``interface``: the loop's timing and how the controller drives the plant
    (None: the scenario's); the torque interface tunes no current-loop gain
    (``Controller.drive_gains``).

    ``objective``: "eq67" is the paper's eq 67 alone; "eq67n+bounds" (default) is eq 67
    normalised by rho_1 and rho_2 (``objective_normalised``), "eq67+bounds" eq 67 as
    written, each plus ``BOUND_PENALTY[objective] * bound_penalty``: the relative excess of
    each subsystem error over its
    safety bound rho_j (the same bounds for both controllers) and the fraction of time a
    voltage command is saturated, so the tuner keeps the bounds and the command authority
    the controller is there to guarantee.

    ``checkpoint``: written atomically after every generation.  ``resume=True`` continues
    it and needs it to exist; without ``resume`` an existing checkpoint is an error unless
    ``overwrite=True`` (a new run would replace it).  On Ctrl-C the checkpoint holds the
    last finished generation and ``KeyboardInterrupt`` propagates.

    ``loop``: "auto" (default) evaluates through the direct loop when every component of
    the scenario is the project's own (``cosim.direct_tuning``, with the plant's compiled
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
    box = default_bounds(
        controller,
        names,
        algorithm=algorithm,
        h=scn.step_size,
        parameters={k: v for k, v in fixed.items() if k not in names},
        interface=interface,
    )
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
    )
    from .cmaes import CmaError  # pycma: only for --optimizer cma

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
            "interface": interface,
            "boxes": boxes,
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
    if spec.loop == "direct":
        check_through_fmus(spec, jaya.result())
    if reason == "maximum budget" and rule.converged(curve_of(jaya.history)):
        reason = "stop rule"  # met at the last generation of the budget
    result = in_gains(jaya.result(), [box[n] for n in names])
    result.stop = {
        "optimizer": optimizer,
        "stopped_by": reason,
        **stop_report(jaya.history, rule, population * (generations + 1)),
    }
    return result, names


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


def write_outputs(
    result,
    names,
    controller: str,
    out_dir,
    *,
    command: str,
    seed: int,
    scenario: str,
    base_parameters=None,
    objective: str = DEFAULT_OBJECTIVE,
    prefix: str | None = None,
    extra: dict | None = None,
) -> dict:
    """Best gains (JSON + SSP .ssv), objective history (CSV + plot). Returns the paths.

    Files: ``<controller>_gains.json``, ``<controller>_gains.ssv``,
    ``<controller>_history.csv``, ``<controller>_objective.png``; with ``prefix`` (a seed's
    outputs, ``cosim.study``) ``<prefix>.json``, ``<prefix>.ssv``, ``<prefix>_history.csv``,
    ``<prefix>_objective.png``.  ``extra``: more keys for the gains JSON.
    """

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = dict(base_parameters or {})
    params.update({n: float(v) for n, v in zip(names, result.x, strict=True)})
    stem = prefix or f"{controller}_gains"
    hstem = prefix or controller
    gains_json = out / f"{stem}.json"
    write_text(
        gains_json,
        json.dumps(
            {
                "controller": controller,
                "parameters": params,
                "cost": result.cost,
                "objective": objective,
                "scenario": scenario,
                "seed": seed,
                "command": command,
                "evaluations": result.n_evaluations,
                "generations": len(result.history) - 1,
                "population": int(result.population.shape[0]),
                **(
                    {"optimizer": result.stop["optimizer"], "convergence": result.stop}
                    if getattr(result, "stop", None)
                    else {}
                ),
                **(extra or {}),
            },
            indent=2,
        ),
    )
    ssv = write_parameter_set(out / f"{stem}.ssv", "controller", params)
    hist_csv = out / f"{hstem}_history.csv"
    with atomic_write(hist_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "generation",
                "evaluations",
                "best_cost",
                "worst_cost",
                "mean_cost",
                "n_failed",
                *names,
            ]
        )
        pop = int(result.population.shape[0])
        for h in result.history:
            w.writerow(
                [
                    h["generation"],
                    h.get("evaluations", pop * (h["generation"] + 1)),
                    repr(h["best_cost"]),
                    repr(h["worst_cost"]),
                    repr(h["mean_cost"]),
                    h["n_failed"],
                    *[repr(v) for v in h["best_x"]],
                ]
            )
    png = out / f"{hstem}_objective.png"
    plot_history([result], [controller], png)
    return {"gains": gains_json, "ssv": ssv, "history": hist_csv, "plot": png}


def plot_history(results, labels, path, *, title: str | None = None) -> Path:
    """The best cost against the evaluations, one line per result (the paper's Fig. 6a
    has it against the generation); a run's stop is marked with its point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    _draw_curves(ax, results, labels)
    opt = {getattr(r, "stop", {}).get("optimizer", "jaya") for r in results}
    ax.set_title(
        title
        or ("CMA-ES" if opt == {"cma"} else "Jaya" if opt == {"jaya"} else "tuning")
        + ": best objective against evaluations"
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def _draw_curves(ax, results, labels) -> None:
    for r, lab in zip(results, labels, strict=True):
        pop = int(r.population.shape[0])
        ev = [h.get("evaluations", pop * (h["generation"] + 1)) for h in r.history]
        best = [h["best_cost"] for h in r.history]
        stop = getattr(r, "stop", {}) or {}
        if stop:
            lab = f"{lab} ({'converged' if stop.get('converged') else 'not converged'})"
        (line,) = ax.semilogy(ev, best, marker="o", ms=2, label=lab)
        if stop.get("converged"):
            ax.plot(ev[-1], best[-1], marker="s", ms=6, color=line.get_color())
    ax.set_xlabel("evaluations")
    ax.set_ylabel("objective (best so far)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


def plot_convergence(curves: dict, path) -> Path:
    """The seed study's tuning curves: one panel per controller, one line per seed
    (``curves``: controller label -> {seed: result})."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(curves)
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4), squeeze=False)
    for ax, (label, by_seed) in zip(axes[0], curves.items(), strict=True):
        _draw_curves(ax, list(by_seed.values()), [f"seed {k}" for k in by_seed])
        ax.set_title(label)
    fig.suptitle("Tuning: best objective against evaluations (square: the stop rule met)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def load_gains(path) -> dict:
    """Controller parameters from a gains JSON (ours) or an SSP .ssv."""
    path = Path(path)
    if path.suffix == ".ssv":
        return read_parameter_set(path)

    try:
        return read_gains(path)[1]
    except GainsFileError as exc:
        raise TuningError(f"cannot read gains file {path}: {exc}") from None
