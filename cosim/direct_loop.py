"""Direct closed loop: planner -> controller -> plant in-process, no FMI.

The same Gauss-Seidel order and timing the FMU master uses (docs/cosim.md): at step k,
t_k = k h,
  1. the trajectory is evaluated at t_k,
  2. the controller reads the references and the plant's sensor outputs at t_k,
  3. the plant integrates [t_k, t_k+1] with the controller's voltages and the load F_L(t_k).
Row k of the record holds the signals at t_k (what the controller saw and commanded).
This is the oracle the FMU co-simulation is checked against, and the fast path for tuning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emla_controller_fmu import (
    DrsBlfController,
    DrsBlfParameters,
    PidController,
    PidParameters,
    QuinticTrajectory,
    paper_waypoints,
)
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import PAPER_LOAD, LoadProfile

from .errors import SimulationAborted

CHANNELS = (
    "t", "x_ref", "v_ref", "a_ref", "x", "v", "i_q", "i_d", "x_true", "v_true", "tau_m",
    "omega_m", "F_L", "u_q", "u_d", "tau_ref", "i_q_ref", "e_1", "e_2", "e_3", "e_4",
    "theta_hat_1", "theta_hat_2", "theta_hat_3", "theta_hat_4", "constraint_events",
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


def run_direct(trajectory, controller, plant: EmlaPlant, load, duration: float, *,
               record_every: int = 1) -> LoopResult:
    """Run the closed loop for ``duration`` seconds (``round(duration / h)`` steps)."""
    h = plant.step_size
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration={duration!r} must be a positive finite number of seconds")
    if abs(controller.params.step_size - h) > 1e-15:
        raise ValueError(f"controller step_size={controller.params.step_size!r} differs from "
                         f"plant step_size={h!r}")
    if int(record_every) != record_every or record_every < 1:
        raise ValueError(f"record_every={record_every!r} must be a positive integer")
    n_steps = int(round(duration / h))
    is_blf = isinstance(controller, DrsBlfController)
    rows = {c: [] for c in CHANNELS}
    ap = {c: rows[c].append for c in CHANNELS}
    evaluate = trajectory.evaluate
    cstep = controller.step
    pstep = plant.step
    error = None
    k = 0
    try:
        for k in range(n_steps):
            t = k * h
            xr, vr, ar = evaluate(t)
            uq, ud = cstep(xr, vr, plant.x, plant.v, plant.i_q, plant.i_d)
            F = load(t)
            if k % record_every == 0:
                e = controller.e
                ap["t"](t)
                ap["x_ref"](xr)
                ap["v_ref"](vr)
                ap["a_ref"](ar)
                ap["x"](plant.x)
                ap["v"](plant.v)
                ap["i_q"](plant.i_q)
                ap["i_d"](plant.i_d)
                ap["x_true"](plant.x_true)
                ap["v_true"](plant.v_true)
                ap["tau_m"](plant.tau_m)
                ap["omega_m"](plant.omega_m)
                ap["F_L"](F)
                ap["u_q"](uq)
                ap["u_d"](ud)
                ap["tau_ref"](controller.tau_ref)
                ap["i_q_ref"](controller.i_q_ref)
                ap["e_1"](e[0])
                ap["e_2"](e[1])
                ap["e_3"](e[2])
                ap["e_4"](e[3])
                if is_blf:
                    th = controller.theta
                    ap["theta_hat_1"](th[0])
                    ap["theta_hat_2"](th[1])
                    ap["theta_hat_3"](th[2])
                    ap["theta_hat_4"](th[3])
                    ap["constraint_events"](controller.constraint_events)
                else:
                    for j in (1, 2, 3, 4):
                        ap[f"theta_hat_{j}"](0.0)
                    ap["constraint_events"](0)
            pstep(uq, ud, F)
    except (ValueError, ArithmeticError) as exc:
        error = f"step {k} (t={k * h:.3f} s): {exc}"
    data = {c: np.asarray(v, dtype=float) for c, v in rows.items()}
    result = LoopResult(data=data, step_size=h, n_steps=k + 1 if error else n_steps,
                        controller="DRS-BLF" if is_blf else "PID")
    if error:
        raise SimulationAborted(f"direct loop stopped at {error}", result)
    return result


def paper_loop(controller: str = "drs-blf", *, plant_params: EmlaParameters | None = None,
               blf_params: DrsBlfParameters | None = None,
               pid_params: PidParameters | None = None, x0: float = 0.045,
               load: str = PAPER_LOAD):
    """(trajectory, controller, plant, load) of the paper's experiment, default settings."""
    traj = QuinticTrajectory(paper_waypoints())
    if controller.lower() in ("drs-blf", "drs_blf", "blf"):
        ctrl = DrsBlfController(blf_params)
    elif controller.lower() == "pid":
        ctrl = PidController(pid_params)
    else:
        raise ValueError(f"controller={controller!r}: expected 'drs-blf' or 'pid'")
    plant = EmlaPlant(plant_params, x0=x0)
    return traj, ctrl, plant, LoadProfile(load)
