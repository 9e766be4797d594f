"""DRS-BLF-I (ours) as the tuner and the stability module see it: its linearised law, the
design value of its integral gain and its search boxes (``emla_spec.registry`` names them).

The law is the DRS-BLF's (``cosim.design.stability.drs_blf_law``) with one more controller state,
the integral torque tau_i of subsystem 2 (``emla_controller_fmu.drs_blf_i``):

    tau = -K2 e2 + tau_i,  tau_i+ = tau_i - h ki_2 e2  (forward Euler),  e2 = v + K1 x

linearised around standstill with the references at rest, K_j = (epsilon_j + barrier
gain) / 2 as for the DRS-BLF.  numpy and scipy only (via ``cosim.design.stability``): this module
belongs to the master and the tuner, never to an FMU.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from cosim.design.boxes import drs_blf_boxes
from cosim.design.stability import Law, barrier_gain, drs_blf_design, drs_blf_law
from cosim.system.description import DEFAULT_ALGORITHM
from emla_spec.registry import DEFAULT_INTERFACE, Interface
from plant_model import EmlaParameters

#: the symmetric optimum's ratio a of the velocity integral (``design``)
SYMMETRIC_OPTIMUM_A = 2.0
#: decades below its top (limit / gain margin) that ki_2's search box reaches
KI_BOX_DECADES = 3


def law(
    g: Mapping[str, float], h: float, k_tau: float, interface: Interface = DEFAULT_INTERFACE
) -> Law:
    """(C, Ac, Bc) of the linearised DRS-BLF-I (``cosim.design.stability.closed_loop_matrix``):
    the DRS-BLF's C with a column for tau_i (voltage interface: u_q = ... + K3 tau_i / k_tau
    through i_q* = tau / k_tau; torque interface: tau_ref = ... + tau_i), and tau_i's update
    from v and x."""
    C, _, _ = drs_blf_law(g, h, k_tau, interface)
    K1 = (g["epsilon_1"] + barrier_gain(g, 1)) / 2.0
    ki = g["ki_2"]
    if interface.drive:
        col = [[1.0]]
    else:
        K3 = (g["epsilon_3"] + barrier_gain(g, 3)) / 2.0
        col = [[K3 / k_tau], [0.0]]
    C = np.hstack([C, col])
    return C, np.eye(1), np.array([[0.0, 0.0, -h * ki, -h * ki * K1]])


def design(
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    params: object = None,
    interface: Interface = DEFAULT_INTERFACE,
) -> dict[str, float]:
    """The DRS-BLF's design (``cosim.design.stability.drs_blf_design``) and ki_2.

    Subsystem 2 with its integral is a velocity PI, tau = -K2 (e2 + (1 / T_i) int e2) with
    K2 = epsilon_2 / 2.  The symmetric optimum puts the integral corner 1 / T_i a factor
    a^2 = 4 below the velocity loop's crossover omega_c = K2 / I_eq (the crossover of the
    DRS-BLF's capped velocity gain, not the PID's Kv): ki_2 = K2 / T_i = K2 omega_c / a^2.
    """
    P = plant or EmlaParameters()
    d = drs_blf_design(P, h, algorithm, params, interface)
    K2 = d["epsilon_2"] / 2.0
    return {**d, "ki_2": K2 * (K2 / P.I_eq) / SYMMETRIC_OPTIMUM_A**2}


def boxes(
    names: Sequence[str],
    design: Mapping[str, float],
    top: Callable[[str], float],
    interface: Interface = DEFAULT_INTERFACE,
    caps: bool = True,
) -> dict[str, tuple[float, float]]:
    """The DRS-BLF's boxes (``cosim.design.boxes.drs_blf_boxes``, with or without its
    feasibility ``caps``) and ki_2 as a loop gain, ``KI_BOX_DECADES`` decades up to its top
    (its limit over the gain margin)."""

    box = drs_blf_boxes([n for n in names if n != "ki_2"], design, top, interface, caps)
    if "ki_2" in names:
        box["ki_2"] = (top("ki_2") / 10.0**KI_BOX_DECADES, top("ki_2"))
    return {n: box[n] for n in names}
