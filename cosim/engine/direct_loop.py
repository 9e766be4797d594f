"""Direct closed loop: planner -> controller -> plant in-process, no FMI.

The oracle the FMU co-simulation is checked against (docs/cosim.md, "Timing"): the same
order and timing as ``cosim.engine.master`` for the same ``algorithm``.  At step k, t_k = k h,
  1. the trajectory is evaluated at t_k,
  2. the controller reads the references and the plant's sensor outputs at t_k and
     computes its command (advancing its own state to t_k+1),
  3. the plant integrates [t_k, t_k+1] with the load F_L(t_k) and
     - ``"jacobi"`` (default, the drive's timing): the command computed at t_k-1 (at
       t_0, the command of t_0), a one-sample computation delay;
     - ``"gauss-seidel"``: the command of t_k (zero delay, the idealisation).
Row k of the record holds the signals at t_k; its controller channels are the outputs
the controller holds at t_k, i.e. the command the plant integrates with from t_k (for
Jacobi, k >= 1: the command and errors computed at t_k-1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import chain
from operator import itemgetter

import numpy as np

from cosim.base.errors import SimulationAborted
from cosim.system.description import DEFAULT_ALGORITHM, check_algorithm
from emla_controller_fmu import QuinticTrajectory, paper_waypoints
from emla_spec import registry
from emla_spec.registry import DEFAULT_INTERFACE, Interface
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import PAPER_LOAD, LoadProfile

CHANNELS = (
    "t",
    "x_ref",
    "v_ref",
    "a_ref",
    "x",
    "v",
    "i_q",
    "i_d",
    "x_true",
    "v_true",
    "tau_m",
    "omega_m",
    "F_L",
    "u_q",
    "u_d",
    "tau_ref",
    "i_q_ref",
    "e_1",
    "e_2",
    "e_3",
    "e_4",
    "theta_hat_1",
    "theta_hat_2",
    "theta_hat_3",
    "theta_hat_4",
    "constraint_events",
    "drive_u_q",
    "drive_u_d",
    "drive_i_q_ref",
    "drive_limited",
)
#: the servo drive's channels (recorded in the torque interface, zero in the voltage one)
DRIVE_CHANNELS = ("drive_u_q", "drive_u_d", "drive_i_q_ref", "drive_limited")
#: the channels that are controller outputs (held between samples, see the module doc)
CONTROLLER_CHANNELS = (
    "u_q",
    "u_d",
    "tau_ref",
    "i_q_ref",
    "e_1",
    "e_2",
    "e_3",
    "e_4",
    "theta_hat_1",
    "theta_hat_2",
    "theta_hat_3",
    "theta_hat_4",
    "constraint_events",
)


@dataclass
class LoopResult:
    """Recorded signals (numpy arrays keyed by channel name) and run facts."""

    data: dict
    step_size: float
    controller: str
    n_steps: int
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]


def run_direct(
    trajectory,
    controller,
    plant: EmlaPlant,
    load,
    duration: float,
    *,
    record_every: int = 1,
    algorithm: str = DEFAULT_ALGORITHM,
    channels: Sequence[str] | None = None,
) -> LoopResult:
    """Run the closed loop for ``duration`` seconds (``round(duration / h)`` steps).

    ``channels``: the ones of ``CHANNELS`` to record (None: all); a tuning records the
    dozen its objective reads, and each channel left out is a value per step not
    converted into the result's arrays."""
    h = plant.step_size
    names, pick = _recorded(channels)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration={duration!r} must be a positive finite number of seconds")
    if abs(controller.params.step_size - h) > 1e-15:
        raise ValueError(
            f"controller step_size={controller.params.step_size!r} differs from "
            f"plant step_size={h!r}"
        )
    if int(record_every) != record_every or record_every < 1:
        raise ValueError(f"record_every={record_every!r} must be a positive integer")
    check_algorithm(algorithm)
    itf = registry.interface_of(vars(plant.params))
    ctrl_itf = registry.interface_of(vars(controller.params), side="controller")
    switches = {n for i in registry.INTERFACES.values() for n, _ in i.controller}
    if switches & set(vars(controller.params)) and itf != ctrl_itf:  # a law with the switch
        raise ValueError(
            f"the plant is set up for the {itf} interface ({dict(itf.plant)}) but the "
            f"controller for the {ctrl_itf} interface ({dict(ctrl_itf.controller)}): in the "
            "torque interface the drive closes the current loop, in the voltage interface the "
            "controller does"
        )
    torque = itf.drive
    jacobi = algorithm == "jacobi"
    n_steps = int(round(duration / h))
    # one tuple per recorded step, in the order of CHANNELS: one append instead of one per
    # channel (the loop's largest cost before); columns are made once at the end
    rows: list[tuple] = []
    keep = rows.append
    evaluate = trajectory.evaluate
    # controller.step is command then commit: called as such, a call fewer per step
    command = controller.command
    commit = controller.commit
    law = getattr(controller, "law", None)  # the DRS-BLF's typed law, which keeps its outputs
    src = controller if law is None else law  # where tau_ref is read
    if law is not None:  # its outputs as an FMU holds them (the CONTROLLER_CHANNELS)
        held_of = law.held_outputs
    else:  # a law without estimates (the PID)

        def held_of():
            """The controller's outputs as an FMU holds them (the CONTROLLER_CHANNELS)."""
            c = controller
            return (c.u_q, c.u_d, c.tau_ref, c.i_q_ref, *c.e, 0.0, 0.0, 0.0, 0.0, 0)

    pstep = plant.step_function()  # plant.step, a call fewer where nothing is linked
    error = None
    k = 0
    uq = ud = tq = 0.0
    try:
        for k in range(n_steps):
            t = k * h
            xr, vr, ar = evaluate(t)
            record = k % record_every == 0
            if jacobi and k > 0:  # the plant gets the command of t_k-1, held since then
                apply_q, apply_d, apply_t = uq, ud, tq
                held = held_of() if record else ()
                uq, ud = command(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d)
                commit()
                tq = src.tau_ref
            else:
                uq, ud = command(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d)
                commit()
                tq = src.tau_ref
                apply_q, apply_d, apply_t = uq, ud, tq
                held = held_of() if record else ()
            F = load(t)
            if record:
                row = (
                    t,
                    xr,
                    vr,
                    ar,
                    plant.x,
                    plant.v,
                    plant.i_q,
                    plant.i_d,
                    plant.x_true,
                    plant.v_true,
                    plant.tau_m,
                    plant.omega_m,
                    F,
                    *held,
                    # the servo drive's (all zero in the voltage interface)
                    plant.drive_u_q,
                    plant.drive_u_d,
                    plant.drive_i_q_ref,
                    plant.drive_limited,
                )
                keep(row if pick is None else pick(row))
            pstep(apply_q, apply_d, F, apply_t if torque else 0.0)  # step's default, voltage
    except (ValueError, ArithmeticError) as exc:
        error = f"step {k} (t={k * h:.3f} s): {exc}"
    flat = np.fromiter(chain.from_iterable(rows), dtype=float, count=len(rows) * len(names))
    columns = flat.reshape(-1, len(names)).T.copy()  # (fromiter: 1.6x np.array's speed)
    data = dict(zip(names, columns, strict=True))
    if not torque:
        for c in DRIVE_CHANNELS:
            if c in data:
                data[c] = np.zeros_like(data[c])
    result = LoopResult(
        data=data,
        step_size=h,
        n_steps=k + 1 if error else n_steps,
        controller=_label_of(controller),
        meta={"algorithm": algorithm, "interface": itf.key},
    )
    if error:
        raise SimulationAborted(f"direct loop stopped at {error}", result)
    return result


def _recorded(channels: Sequence[str] | None):
    """(the recorded channel names, ``row -> the tuple of those`` or None for all of
    ``CHANNELS``); ValueError naming a channel the loop does not have."""
    if channels is None:
        return CHANNELS, None
    names = tuple(channels)
    unknown = [c for c in names if c not in CHANNELS]
    if unknown or not names or len(set(names)) != len(names):
        raise ValueError(
            f"channels={list(channels)!r}: each at most once, at least one, from "
            f"{', '.join(CHANNELS)}"
            + (f" (unknown: {', '.join(map(repr, unknown))})" if unknown else "")
        )
    if names == CHANNELS:
        return CHANNELS, None
    index = [CHANNELS.index(c) for c in names]
    if len(index) == 1:  # itemgetter of one index gives the value, not a 1-tuple
        i = index[0]
        return names, lambda row: (row[i],)
    return names, itemgetter(*index)


def _label_of(controller) -> str:
    """The label of a controller core (its class's registry entry; else the class name)."""
    for c in registry.CONTROLLERS:
        if type(controller) is c.core_class():
            return c.label
    return type(controller).__name__


def paper_loop(
    controller: str | None = None,
    *,
    plant_params: EmlaParameters | None = None,
    params=None,
    x0: float = 0.045,
    load: str = PAPER_LOAD,
    interface: Interface = DEFAULT_INTERFACE,
):
    """(trajectory, controller, plant, load) of the paper's experiment, default settings.

    ``controller``: a registry key (None: the paper's law); ``params``: its parameter
    dataclass (None: the defaults); ``interface``: the switches of
    ``emla_spec.registry.INTERFACES`` are set on both (over ``params``/``plant_params``)."""
    try:
        spec = registry.controller(controller or registry.paper().key)
        itf = spec.check_interface(interface)
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None
    traj = QuinticTrajectory(paper_waypoints())
    params = params if params is not None else spec.default_parameters()
    names = set(params.__dataclass_fields__)
    params = params.with_(**{k: v for k, v in itf.controller if k in names})
    if itf.plant:
        plant_params = (plant_params or EmlaParameters()).with_(**dict(itf.plant))
    ctrl = spec.core_class()(params)
    plant = EmlaPlant(plant_params, x0=x0)
    return traj, ctrl, plant, LoadProfile(load)
