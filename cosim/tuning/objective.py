"""The tuning objective: eq 67 on the recorded errors, by default made dimensionless
(``cosim.results.metrics.objective_normalised``):
f = sqrt(mean(e1^2) / rho_1^2 + mean(e2^2) / rho_2^2), e1 = x - x_ref, e2 = v - v_ref,
plus the constraint terms (``bound_penalty``); the paper's form, sqrt(||e1||^2 + ||e2||^2)
in mixed units, is ``--objective eq67`` (docs/tuning.md).  ``evaluate`` is the cost of one
candidate, the function every executor maps.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from cosim.base.errors import CosimError, RunInterrupted, SimulationAborted, TuningError
from cosim.design.boxes import Box, margin_ok
from cosim.engine import workers as worker_cache
from cosim.engine.master import Master
from cosim.experiment.runner import rho_of
from cosim.experiment.scenario import load_scenario
from cosim.results.metrics import objective_eq67, objective_normalised, tracking_mask
from cosim.tuning import direct as direct_tuning
from emla_spec.registry import Interface

#: "eq67n+bounds" (default): eq 67 normalised by rho_1, rho_2 plus the constraint terms;
#: "eq67+bounds": eq 67 in mixed units plus the constraint terms; "eq67": the paper's alone
OBJECTIVES = ("eq67n+bounds", "eq67+bounds", "eq67")
DEFAULT_OBJECTIVE = "eq67n+bounds"
#: weight of the constraint terms: with "eq67n+bounds" one bound exceeded by 10 % adds 1.0,
#: about ten times a good normalised value on the tuning scenario (0.05-0.15), so feasible
#: gains win; with "eq67+bounds" it adds 0.1, about 20 times a good mixed-unit value
BOUND_PENALTY = {"eq67n+bounds": 10.0, "eq67+bounds": 1.0}
#: samples of extra command delay a tuning holds its cost with by default (``--delay-margin``)
DEFAULT_DELAY_MARGIN = 1
#: the bound margin: the constraint terms count an error's excess over (1 - margin) rho_j
#: (docs/tuning.md, "Bound margin")
DEFAULT_BOUND_MARGIN = 0.0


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
    interface: Interface | None = None  # None: the scenario's
    boxes: tuple = ()  # ((lo, hi, log), ...) per gain: Jaya's u in [0, 1] -> gain
    loop: str = "fmus"  # "fmus", or "direct" (cosim.tuning.direct; ours only)
    extra_delay: float | None = None  # the loop's extra delay [s] (None: the scenario's)
    #: the delay margin: the cost is the larger of the loop's and the loop's with this many
    #: more samples of command delay (0: the loop's alone; docs/tuning.md, "Delay margin")
    delay_margin: int = 0
    bound_margin: float = 0.0  # the constraint terms count excess over (1 - margin) rho_j

    def key(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, default=str)


def bound_penalty(
    rec, rho, u_limits=None, i_max=None, drive: bool = False, margin: float = 0.0
) -> float:
    """The constraint terms of the "eq67n+bounds" and "eq67+bounds" objectives.

    Sum over subsystems of the largest relative excess max(0, |e_j| / rho_j - 1), plus,
    when ``u_limits`` = ((u_q_min, u_q_max), (u_d_min, u_d_max)) is given, the fraction of
    the run during which u_q or u_d sits at a limit (sustained voltage saturation: the
    current loop has lost authority, typically a sampled-data limit cycle), plus, when
    ``i_max`` is given, the relative excess of the peak |i_q| over it (the current of the
    torque limit: an overshoot beyond it is a current the motor is not rated for).  With
    ``drive`` (the torque interface) the voltage term is the fraction of the run in which the
    servo drive's voltage met the inverter's limit (``plant.drive_limited``).

    The errors are the same quantities for every controller: e1 = x - x_ref (the
    controller's ``e_1``), e2 = v - v_ref (measured; ``plant.v`` - ``trajectory.v_ref``),
    e3 = i_q - i_q*, e4 = i_d; for subsystem 2 the larger of v - v_ref and the controller's
    own ``e_2`` (for the DRS-BLF family v - v_ref - u1, its barrier's argument: a law that
    leaves its own barrier is outside what its design guarantees; for the PID the two are
    the same, docs/tuning.md).

    ``margin``: each bound is taken as (1 - margin) rho_j, so the tuner keeps every error
    that fraction inside its bound (docs/tuning.md, "Bound margin"); the torque limit's
    current is a rating and keeps no margin.
    """
    total = 0.0
    rho = [r * (1.0 - margin) for r in rho]
    if i_max is not None:
        total += max(0.0, float(np.max(np.abs(rec["plant.i_q"]))) / i_max - 1.0)
    for j in range(4):
        peak = float(np.max(np.abs(rec[f"controller.e_{j + 1}"]))) / rho[j]
        if j == 1:  # the velocity tracking error and the law's own e_2, the larger
            e2 = np.asarray(rec["plant.v"]) - np.asarray(rec["trajectory.v_ref"])
            peak = max(peak, float(np.max(np.abs(e2))) / rho[j])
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
    params = scn.parameters_of(controller)  # its defaults under the scenario's values
    if not all(hasattr(params, n) for n in names):
        return None
    return tuple(float(getattr(params, n)) for n in names)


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
    if spec.extra_delay is not None:
        scn.set_extra_delay(spec.extra_delay, "extra_delay")
    return scn


def _master_for(spec: TuningSpec):
    """(Master, scenario) of the spec, kept by the worker; (None, scenario) for the
    direct loop (``spec.loop == "direct"``).  Kept while the files it was read from are
    unchanged: a scenario or gains file rewritten since (another modification time or
    size) is read again."""

    def build():

        scn = _scenario_for(spec)
        if spec.loop == "direct":
            return None, scn, _files_of(scn)
        record = [f"controller.e_{j}" for j in (1, 2, 3, 4)]
        if scn.interface.drive:
            record.append("plant.drive_limited")
        master = Master(scn.system(Path(spec.fmu_dir), spec.controller), record=record)
        return master, scn, _files_of(scn)

    key = spec.key()
    entry = worker_cache.cached(key, build)
    if entry[2] != _files_of(entry[1]):
        worker_cache.drop(key)
        entry = worker_cache.cached(key, build)
    return entry[0], entry[1]


def extra_samples(scn) -> int:
    """The scenario's extra command delay in samples (a whole number: the scenario's
    check), what the tuner's boxes and gain-margin check add to the loop's own delay."""
    return int(round(scn.extra_delay / scn.step_size))


def _files_of(scn) -> tuple:
    """(path, modification time [ns], size) of the scenario's file and of every gains
    file applied to it (None, None where one cannot be read now)."""
    paths = [scn.path, *(g.source for sources in scn.gain_sources.values() for g in sources)]
    stamps: list[tuple[str, int | None, int | None]] = []
    for p in paths:
        try:
            st = os.stat(p)
            stamps.append((str(p), st.st_mtime_ns, st.st_size))
        except (OSError, TypeError):
            stamps.append((str(p), None, None))
    return tuple(stamps)


def evaluate(spec: TuningSpec, u) -> float:
    """Cost of one candidate (eq 67 + penalties); +inf for a failing or diverging one and
    for one whose linearised loop lacks the gain margin (``margin_ok``, not simulated).

    ``u``: Jaya's coordinates in [0, 1], mapped to gains through ``spec.boxes``.
    """
    return _evaluated(spec, u)[0]


def cost_parts(spec: TuningSpec, u) -> dict:
    """What makes up the cost ``evaluate`` gives the candidate ``u`` (the same runs, the
    same figure to the last bit): the tracking term and the weighted constraint terms of
    the run that set it, which run that was (the loop, or the loop with the delay margin),
    and whether the constraint terms are the larger part (``constraint_dominated``).  A
    tuning records it for its winner (``tune``): a winner whose cost is mostly constraint
    terms is a search that stalled outside the bounds, converged or not."""
    cost, parts, set_by = _evaluated(spec, u)
    track, constraint = parts if parts is not None else (math.inf, 0.0)
    return {
        "cost": cost,
        "tracking_term": track,
        "constraint_terms": constraint,
        "set_by": set_by,
        "constraint_dominated": bool(constraint > track),
    }


def _evaluated(spec: TuningSpec, u) -> tuple[float, tuple[float, float] | None, str]:
    """(cost, (tracking, constraint terms) of the run that set it or None, that run)."""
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
        plant=scn.plant_parameters(),  # the scenario's actuator, as the boxes are
        h=scn.step_size,  # the loop's own sample (a 0.5 ms loop is not judged as a 1 ms one)
        interface=scn.interface,
        extra=extra_samples(scn),  # and its own extra delay
    ):
        return math.inf, None, "the gain-margin check (not simulated)"
    parts = _cost_parts(spec, master, scn, gains)
    f = _total(parts)
    set_by = "the loop"
    if spec.delay_margin and math.isfinite(f):
        # the same candidate with delay_margin more samples of command delay: the cost is
        # the worse of the two, so the gains hold their figures with that margin
        delayed = replace(
            spec,
            extra_delay=scn.extra_delay + spec.delay_margin * scn.step_size,
            delay_margin=0,
        )
        try:
            master_d, scn_d = _master_for(delayed)
        except Exception as exc:
            raise TuningError(f"cannot set up the tuning scenario: {exc}") from exc
        parts_d = _cost_parts(delayed, master_d, scn_d, gains)
        if _total(parts_d) > f:
            parts, f = parts_d, _total(parts_d)
            set_by = f"the loop with {spec.delay_margin} more sample(s) of delay"
    return f, parts, set_by


def _total(parts: tuple[float, float]) -> float:
    f = parts[0] + parts[1]
    return f if math.isfinite(f) else math.inf


def _cost_parts(spec: TuningSpec, master, scn, gains: dict) -> tuple[float, float]:
    """(tracking term, weighted constraint terms) of one simulation of ``gains``
    ((inf, 0.0) if it fails): the objective is their sum."""
    try:
        if master is None:  # every component ours: the same loop, without the FMUs
            try:
                rec = direct_tuning.run(scn, spec.controller, gains)
            except ValueError:  # gains the controller refuses (an FMU's init error)
                return math.inf, 0.0
        else:
            rec = master.run(scn.duration, parameters={"controller": gains})
    except RunInterrupted:  # Ctrl-C stops the tuning, it is not a bad candidate
        worker_cache.drop(spec.key())
        raise KeyboardInterrupt from None
    except SimulationAborted:
        worker_cache.drop(spec.key())
        return math.inf, 0.0
    except CosimError:
        worker_cache.drop(spec.key())
        return math.inf, 0.0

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
    constraint = 0.0
    if spec.objective in BOUND_PENALTY:
        drive = scn.interface.drive
        constraint = BOUND_PENALTY[spec.objective] * bound_penalty(
            rec,
            rho,
            None if drive else voltage_limits(scn, spec.controller),
            current_limit(scn, spec.controller),
            drive=drive,
            margin=spec.bound_margin,
        )
    return float(f), float(constraint)
