"""Sampled-data stability limits of the controllers' loops, with the drive's timing.

The controllers run at h = 1 ms.  Around standstill (v = 0, i = 0, refs constant, no
saturation, the barrier terms at their initial gain) the closed loop is linear and
time-invariant, so its stability is that of one matrix: z[k+1] = M z[k].  The state z is

  plant      i_q, i_d, v, x        the EMLA's linear part, discretised exactly (ZOH, expm):
             L_q di_q/dt = u_q - R_s i_q - p psi_pm c_RL v       (back-EMF)
             L_d di_d/dt = u_d - R_s i_d
             I_eq dv/dt  = k_tau i_q - (B_m c_RL + b_visc / c_RL) v,   dx/dt = v
  PID        I_x, I_q, I_d         its integrators (forward Euler, as ``PidController``)
  delay      u_q, u_d of t_k-1     Jacobi only: the command the plant receives at t_k

Each controller's law is linearised as written in ``emla_controller_fmu``.  The DRS-BLF's
barrier term zeta_j theta_j phi_j adds the incremental gain zeta_j theta_j phi_j'(e_j), so
subsystem j acts as the proportional gain K_j = (epsilon_j + zeta_j theta_j phi_j') / 2.
theta_j is adaptive: it starts at theta0_j (phi_j'(0) = 1 / rho_j^2) and, while an error
persists, grows towards zeta_j phi_j^2 / (2 kappa_j) -- under a sustained load the
velocity subsystem's does, and with it the loop gain.  ``barrier_gain`` therefore takes
the larger of the start and of that steady state for an error held at half its bound
(phi = 2 / (3 rho), phi' = 20 / (9 rho^2)): the gain the adaptation can reach while every
error stays within half its bound.

The *limit* of a gain is the value beyond which the spectral radius of M exceeds 1 with
every other gain held, found by bisection.  For a current loop alone it has a closed form
(a = exp(-R h / L), b = (1 - a) / R): gain < (1 + a) / b without delay (about 2 L / h),
gain < 1 / b with one sample of delay (about L / h) -- the delay halves it
(``current_loop_limit``; tests/test_stability.py checks the bisection against it).

The linear model omits friction's stick (which only adds damping around standstill), the
dead-time (an extra resistance near zero current, which raises the current limit), the
flux harmonics and the noise: the limits are those of the nominal machine.  numpy and
scipy only: this module belongs to the master and the tuner, never to an FMU.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from cosim.design.catalog import design_of
from cosim.system.description import DEFAULT_ALGORITHM, check_algorithm
from emla_controller_fmu import PID_GAIN_NAMES
from emla_spec import registry
from emla_spec.registry import DEFAULT_INTERFACE, Interface
from plant_model import EmlaParameters

#: the gain margin the controllers' proportional gains keep to their limit (6 dB)
GAIN_MARGIN = 2.0

#: a matrix of the linear model
Matrix: TypeAlias = "npt.NDArray[np.float64]"
#: a linearised law: (C, Ac, Bc) (``drs_blf_law``)
Law: TypeAlias = "tuple[Matrix, Matrix, Matrix]"


def current_loop_limit(
    L: float, R: float, h: float, algorithm: str = DEFAULT_ALGORITHM, extra: int = 0
) -> float:
    """Largest stable proportional current gain [V/A] of di/dt = (u - R i) / L at step h.

    ``extra``: samples of command delay beyond the algorithm's (``--extra-delay``): the
    loop's characteristic polynomial z^d (z - a) + b K with d = ``extra`` plus the
    algorithm's one (Jacobi) or none, whose largest root reaches the unit circle at the
    limit, found by bisection (closed forms above for ``extra = 0``)."""
    check_algorithm(algorithm)
    a = math.exp(-R * h / L)
    b = (1.0 - a) / R
    if extra == 0:
        return 1.0 / b if algorithm == "jacobi" else (1.0 + a) / b
    if isinstance(extra, bool) or not isinstance(extra, int) or extra < 0:
        raise ValueError(f"extra={extra!r}: expected a whole number of samples >= 0")
    d = extra + (1 if algorithm == "jacobi" else 0)

    def stable(k: float) -> bool:
        c = np.zeros(d + 2)
        c[0], c[1] = 1.0, -a
        c[-1] += b * k
        return float(np.max(np.abs(np.roots(c)))) < 1.0

    lo, hi = 0.0, (1.0 + a) / b  # the limit only falls with delay
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def plant_matrices(P: EmlaParameters, h: float) -> tuple[Matrix, Matrix]:
    """(A_d, B_d) of the linear EMLA (states i_q, i_d, v, x; inputs u_q, u_d), ZOH at h."""
    c = P.c_RL
    k_e = P.p * P.psi_pm * c  # back-EMF [V per m/s]
    B = P.B_m * c + P.b_visc / c  # viscous damping [N m per m/s]
    A = np.array(
        [
            [-P.R_s / P.L_q, 0.0, -k_e / P.L_q, 0.0],
            [0.0, -P.R_s / P.L_d, 0.0, 0.0],
            [P.k_tau / P.I_eq, 0.0, -B / P.I_eq, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )
    Bu = np.array([[1.0 / P.L_q, 0.0], [0.0, 1.0 / P.L_d], [0.0, 0.0], [0.0, 0.0]])
    n = A.shape[0]
    big = np.zeros((n + 2, n + 2))
    big[:n, :n] = A
    big[:n, n:] = Bu
    Phi = expm(big * h)
    return Phi[:n, :n], Phi[:n, n:]


def drs_blf_law(
    g: Mapping[str, float], h: float, k_tau: float, interface: Interface = DEFAULT_INTERFACE
) -> Law:
    """The DRS-BLF linearised: (C, Ac, Bc) with u = C [plant; ctrl], ctrl+ = Ac ctrl +
    Bc [plant] (no controller state: the adaptive estimates enter as ``barrier_gain``).
    u = (u_q, u_d) in the voltage interface, u = (tau_ref,) in the torque interface."""
    if interface.drive:
        K1, K2 = ((g[f"epsilon_{j}"] + barrier_gain(g, j)) / 2.0 for j in (1, 2))
        # u1 = -K1 x; e2 = v - u1; tau = -K2 e2
        return np.array([[0.0, 0.0, -K2, -K2 * K1]]), np.zeros((0, 0)), np.zeros((0, 4))
    K = [(g[f"epsilon_{j}"] + barrier_gain(g, j)) / 2.0 for j in (1, 2, 3, 4)]
    # u1 = -K1 x; e2 = v - u1; tau = -K2 e2; i_q* = tau / k_tau; u_q = -K3 (i_q - i_q*)
    kv = K[2] * K[1] / k_tau
    C = np.array([[-K[2], 0.0, -kv, -kv * K[0]], [0.0, -K[3], 0.0, 0.0]])
    return C, np.zeros((0, 0)), np.zeros((0, 4))


def pid_law(
    g: Mapping[str, float], h: float, k_tau: float, interface: Interface = DEFAULT_INTERFACE
) -> Law:
    """The PID linearised (see ``drs_blf_law``); its state: the integrators I_x, I_q, I_d
    (the torque interface: I_x alone)."""
    # PID: tau = -Kp_x x + Ki_x I_x - Kd_x v;  u_q = Kp_i (tau / k_tau - i_q) + Ki_i I_q
    kp_x, ki_x, kd_x, kp_i, ki_i = (g[n] for n in PID_GAIN_NAMES)
    if interface.drive:
        C = np.array([[0.0, 0.0, -kd_x, -kp_x, ki_x]])
        Bc = np.zeros((1, 4))
        Bc[0, 3] = -h  # I_x+ = I_x - h x
        return C, np.eye(1), Bc
    tau_row = np.array([0.0, 0.0, -kd_x, -kp_x]) / k_tau  # i_q* from the plant state
    tau_int = np.array([ki_x, 0.0, 0.0]) / k_tau  # i_q* from the integrators
    eq_row = tau_row - np.array([1.0, 0.0, 0.0, 0.0])  # e_q = i_q* - i_q
    C = np.zeros((2, 7))
    C[0, :4] = kp_i * eq_row
    C[0, 4:] = kp_i * tau_int + np.array([0.0, ki_i, 0.0])
    C[1, :4] = [0.0, -kp_i, 0.0, 0.0]
    C[1, 4:] = [0.0, 0.0, ki_i]
    # I_x+ = I_x - h x;  I_q+ = I_q + h e_q;  I_d+ = I_d - h i_d
    Ac = np.eye(3)
    Ac[1, :] += h * tau_int
    Bc = np.zeros((3, 4))
    Bc[0, 3] = -h
    Bc[1, :] = h * eq_row
    Bc[2, 1] = -h
    return C, Ac, Bc


def barrier_gain(g: Mapping[str, float], j: int) -> float:
    """zeta_j theta_j phi_j' of DRS-BLF subsystem j at its largest (module docstring):
    theta0_j at e_j = 0, or the adaptation's steady state with e_j held at rho_j / 2."""
    zeta, kappa, rho = g[f"zeta_{j}"], g[f"kappa_{j}"], g[f"rho_{j}"]
    start = g.get(f"theta0_{j}", 1.0) / rho**2
    phi = 2.0 / (3.0 * rho)  # phi(rho / 2)
    theta_ss = zeta * phi * phi / (2.0 * kappa)
    held = theta_ss * 20.0 / (9.0 * rho**2)  # theta_ss phi'(rho / 2)
    return zeta * max(start, held)


def drive_lag(P: EmlaParameters) -> float:
    """Equivalent first-order lag T_c [s] of the servo drive's current loop (torque
    interface): the technical-optimum PI at f_current closes to about 1 / (1 + 2 T_sum s),
    T_sum = 1.5 / f_current (one fast sample of computation delay, half a sample of PWM)."""
    return 2.0 * 1.5 / float(getattr(P, "f_current", DRIVE_RATE))


#: the servo drive's current-loop rate when the plant does not say [Hz]
DRIVE_RATE = 8000.0


def torque_plant_matrices(P: EmlaParameters, h: float) -> tuple[Matrix, Matrix]:
    """(A_d, B_d) of the EMLA behind a servo drive (states i_q, i_d, v, x; input tau_ref),
    ZOH at h: the drive's current loop as its equivalent lag ``drive_lag``,
    T_c di_q/dt = tau_ref / k_tau - i_q, T_c di_d/dt = -i_d (the back-EMF is the drive's
    feedforward's to cancel), the mechanics as in ``plant_matrices``."""
    c = P.c_RL
    B = P.B_m * c + P.b_visc / c
    Tc = drive_lag(P)
    A = np.array(
        [
            [-1.0 / Tc, 0.0, 0.0, 0.0],
            [0.0, -1.0 / Tc, 0.0, 0.0],
            [P.k_tau / P.I_eq, 0.0, -B / P.I_eq, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )
    Bu = np.array([[1.0 / (P.k_tau * Tc)], [0.0], [0.0], [0.0]])
    big = np.zeros((5, 5))
    big[:4, :4] = A
    big[:4, 4:] = Bu
    Phi = expm(big * h)
    return Phi[:4, :4], Phi[:4, 4:]


def closed_loop_matrix(
    controller: str,
    gains: Mapping[str, float],
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    interface: Interface = DEFAULT_INTERFACE,
    extra: int = 0,
) -> Matrix:
    """M of z[k+1] = M z[k] for the linearised loop (see the module docstring); the
    torque interface's plant is ``torque_plant_matrices``.  ``extra``: samples of command
    delay beyond the algorithm's (a scenario's ``extra_delay``), each m more states."""
    check_algorithm(algorithm)
    if isinstance(extra, bool) or not isinstance(extra, int) or extra < 0:
        raise ValueError(f"extra={extra!r}: expected a whole number of samples >= 0")
    P = plant or EmlaParameters()
    registry.interface(interface)
    Ad, Bd = (torque_plant_matrices if interface.drive else plant_matrices)(P, h)
    registry.controller(controller)  # KeyError naming the known controllers
    C, Ac, Bc = design_of(controller).law(gains, h, float(gains.get("k_tau", P.k_tau)), interface)
    m = C.shape[0]  # commands: (u_q, u_d) or (tau_ref,)
    nc = Ac.shape[0]
    n = 4 + nc
    M = np.zeros((n, n))
    Cz = np.zeros((m, n))  # the command as a function of z = [plant; ctrl]
    Cz[:, :4] = C[:, :4]
    if nc:
        Cz[:, 4:] = C[:, 4:]
        M[4:, :4] = Bc
        M[4:, 4:] = Ac
    M[:4, :4] = Ad
    d = extra + (1 if algorithm == "jacobi" else 0)  # samples between command and plant
    if d == 0:  # Gauss-Seidel: the plant integrates the command of t_k
        M[:4, :] += Bd @ Cz
        return M
    # d blocks of m states: the commands of t_k-1 .. t_k-d; the plant receives the oldest
    # over [t_k, t_k+1] (Jacobi without extra delay: d = 1, the command of t_k-1)
    J = np.zeros((n + d * m, n + d * m))
    J[:n, :n] = M
    J[n : n + m, :n] = Cz
    for i in range(1, d):
        J[n + i * m : n + (i + 1) * m, n + (i - 1) * m : n + i * m] = np.eye(m)
    J[:4, n + (d - 1) * m :] = Bd
    return J


def spectral_radius(M: Matrix) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def gains_of(controller: str, params: object) -> dict[str, float]:
    """The parameters the linear model reads, from a parameter dataclass or a dict."""
    try:
        spec = registry.controller(controller)
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None
    base = spec.default_parameters()
    names = spec.model_parameter_names()
    src = params if isinstance(params, dict) else {n: getattr(params, n) for n in names}
    return {n: float(src.get(n, getattr(base, n))) for n in names}


def gain_limit(
    controller: str,
    gains: Mapping[str, float],
    name: str,
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    *,
    rel_tol: float = 1e-6,
    interface: Interface = DEFAULT_INTERFACE,
    extra: int = 0,
) -> float:
    """The value of gain ``name`` at which the loop loses stability, the others held
    (``extra``: samples of command delay beyond the algorithm's).

    Searched upwards from the current value (or from 1e-9 of it when that value is
    already unstable); ``inf`` if the loop stays stable up to 1e9 times the value.
    """
    g = dict(gains)
    value = g[name]
    if not value > 0:
        raise ValueError(f"{name}={value!r} must be > 0")

    def stable(v: float) -> bool:
        g[name] = v
        return (
            spectral_radius(
                closed_loop_matrix(controller, g, plant, h, algorithm, interface, extra)
            )
            < 1.0
        )

    lo = value
    if not stable(lo):
        lo = value * 1e-9
        if not stable(lo):
            return 0.0
        hi = value
    else:
        hi = lo * 2.0
        while stable(hi):
            lo = hi
            hi *= 2.0
            if hi > value * 1e9:
                return math.inf
    while hi - lo > rel_tol * hi:
        mid = math.sqrt(lo * hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo


def limited(controller: str, interface: Interface = DEFAULT_INTERFACE) -> tuple[str, ...]:
    """The gains whose stability limit is reported (the loops' proportional and integral
    gains: ``Controller.limited_gains``; the torque interface without the current loop's)."""
    return registry.controller(controller).limited_gains(interface)


@dataclass(frozen=True)
class Margin:
    name: str
    value: float
    limit: float

    @property
    def ratio(self) -> float:
        return self.value / self.limit if self.limit > 0 else math.inf


def margins(
    controller: str,
    params: object,
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    interface: Interface = DEFAULT_INTERFACE,
    extra: int = 0,
) -> list[Margin]:
    """Each limited gain's value against its limit with the other gains at theirs
    (``extra``: samples of command delay beyond the algorithm's)."""
    g = gains_of(controller, params)
    return [
        Margin(
            n,
            g[n],
            gain_limit(controller, g, n, plant, h, algorithm, interface=interface, extra=extra),
        )
        for n in limited(controller, interface)
    ]


def is_stable(
    controller: str,
    params: object,
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    interface: Interface = DEFAULT_INTERFACE,
    extra: int = 0,
) -> bool:
    g = gains_of(controller, params)
    M = closed_loop_matrix(controller, g, plant, h, algorithm, interface, extra)
    return spectral_radius(M) < 1.0


# --- design rules and search boxes --------------------------------------------------


def delay_time(h: float, algorithm: str = DEFAULT_ALGORITHM) -> float:
    """The loop's dead time T_d: the computation delay (Jacobi: one sample) + ZOH h / 2."""
    return (1.5 if check_algorithm(algorithm) == "jacobi" else 0.5) * h


def cascade_design(
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    interface: Interface = DEFAULT_INTERFACE,
) -> dict[str, float]:
    """The loop gains of an industrial drive's cascade for this timing (docs/controller.md).

    current PI   technical (modulus) optimum: Kp_i = L / (2 T_d) (L_q; L_d for the d axis),
                 integral time T_i = L_q / R_s (cancels the electrical pole)
    velocity PI  symmetric optimum, a = 2, on I_eq with the small lags T_s it sees:
                 Kv = I_eq / (a T_s), integral time T_v = a^2 T_s; T_s = 2 T_d, the closed
                 current loop's lag (voltage interface), or T_d + T_c, the exchange's
                 delay and the drive's closed current loop (torque interface, ``drive_lag``)
    position P   Kpp a decade below the velocity loop's crossover 1 / (a T_s)
    """
    P = plant or EmlaParameters()
    Td = delay_time(h, algorithm)
    a = 2.0
    Ts = Td + drive_lag(P) if interface.drive else 2.0 * Td
    return {
        "Kp_iq": P.L_q / (2.0 * Td),
        "Kp_id": P.L_d / (2.0 * Td),
        "T_i": P.L_q / P.R_s,
        "Kv": P.I_eq / (a * Ts),
        "T_v": a * a * Ts,
        "Kpp": 1.0 / (a * Ts) / 10.0,
    }


def pid_design(
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    params: object = None,
    interface: Interface = DEFAULT_INTERFACE,
) -> dict[str, float]:
    """``PidController`` gains of the cascade design (``cascade_design``).

    The position PID is that cascade written out (v* = v_ref + Kpp e_x into the velocity
    PI, whose integral of e_v is e_x): Kd_x = Kv, Kp_x = Kv Kpp + Kv / T_v,
    Ki_x = Kpp Kv / T_v; the current PI's Kp_i = L_q / (2 T_d), Ki_i = Kp_i / T_i.
    """
    d = cascade_design(plant, h, algorithm, interface)
    kiv = d["Kv"] / d["T_v"]
    return {
        "Kp_x": d["Kv"] * d["Kpp"] + kiv,
        "Ki_x": kiv * d["Kpp"],
        "Kd_x": d["Kv"],
        "Kp_i": d["Kp_iq"],
        "Ki_i": d["Kp_iq"] / d["T_i"],
    }


def drs_blf_design(
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    algorithm: str = DEFAULT_ALGORITHM,
    params: object = None,
    interface: Interface = DEFAULT_INTERFACE,
) -> dict[str, float]:
    """epsilon_j of the DRS-BLF's proportional cascade: the design's loop gains, capped by
    the barrier's feasibility.

    epsilon_j / 2 is subsystem j's proportional gain (``drs_blf_law``): L_q / (2 T_d)
    and L_d / (2 T_d) for the currents, as the PID's current PI.  The outer two are the
    design's Kv and Kpp, each capped so that an error at its bound rho_j commands at most
    the next subsystem's bound (the barrier assumes every error starts inside its bound,
    paper eq 22): u1 = -(epsilon_1 / 2) rho_1 within rho_2 gives
    epsilon_1 <= 2 rho_2 / rho_1, and i_q* = (epsilon_2 / 2) rho_2 / k_tau within rho_3
    gives epsilon_2 <= 2 rho_3 k_tau / rho_2 (the torque interface: the torque command
    (epsilon_2 / 2) rho_2 within the torque limit, epsilon_2 <= 2 tau_max / rho_2).  The
    law itself stays model-free: only its start values and search boxes use the plant.
    """
    d = cascade_design(plant, h, algorithm, interface)
    caps = barrier_caps(
        gains_of(registry.paper().key, params if params is not None else {}), interface
    )
    return {
        "epsilon_1": min(2.0 * d["Kpp"], caps["epsilon_1"]),
        "epsilon_2": min(2.0 * d["Kv"], caps["epsilon_2"]),
        "epsilon_3": 2.0 * d["Kp_iq"],
        "epsilon_4": 2.0 * d["Kp_id"],
    }


def barrier_caps(
    g: Mapping[str, float], interface: Interface = DEFAULT_INTERFACE
) -> dict[str, float]:
    """The DRS-BLF's feasibility caps on epsilon_1, epsilon_2 (see ``drs_blf_design``):
    an error at its bound rho_j commands at most the next subsystem's bound (in the
    torque interface, where the drive holds the current, epsilon_2's: the torque limit)."""
    if interface.drive:
        eps2 = 2.0 * g["tau_max"] / g["rho_2"]
    else:
        eps2 = 2.0 * g["rho_3"] * g["k_tau"] / g["rho_2"]
    return {"epsilon_1": 2.0 * g["rho_2"] / g["rho_1"], "epsilon_2": eps2}
