"""One sample of the DRS-BLF law (and DRS-BLF-I's integral), typed: compiled where it can be.

This is the arithmetic of ``DrsBlfController.command`` (``drs_blf``: the law, the barrier
and the adaptation of paper eqs 16-21 with the paper's errata corrected, docs/controller.md;
``drs_blf_i``: the integral
of subsystem 2 and its anti-windup), written once.  ``DrsBlfController`` keeps the state
(theta_j, the event counters, tau_i), the inputs' checks and the outputs' lists, and calls
``DrsBlfLaw.command`` for the numbers; the module docstrings of ``drs_blf`` and
``drs_blf_i`` say what each line means.

This file is plain Python and runs as it is.  It is also the source of the law's compiled
form: ``fmu_build.compiled`` compiles it with Cython (pure-Python mode, the C types in
``drs_blf_law.pxd``) into ``emla_controller_fmu._drs_blf_law_compiled``, which
``drs_blf.law_module`` loads when it is there (the controller FMUs carry it in their
resources) and falls back from to this file when it is not; both give the same numbers to
the last bit (tests/test_compiled_law.py).  For the compiled form the file keeps to what
Cython types without help: the gains read once in ``__init__`` into typed attributes,
the results handed back in one tuple.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    #: what ``DrsBlfLaw.command`` returns (in the order its docstring names them)
    LawOutputs = tuple[
        list[float], list[float], list[float], tuple[bool, bool, bool, bool], list[bool],
        float, float, float, float, float, float, bool,
    ]  # fmt: skip


def barrier(e: float, rho: float, margin: float) -> tuple[float, bool]:
    """(phi, violated) for error e and bound rho, phi held beyond (1 - margin) rho
    (``drs_blf.barrier_phi``)."""
    lim = (1.0 - margin) * rho
    if -lim < e < lim:
        return e / (rho * rho - e * e), False
    phi_edge = lim / (rho * rho - lim * lim)
    return (phi_edge if e > 0.0 else -phi_edge), (e >= rho or e <= -rho)


def clamp(u: float, lo: float, hi: float) -> float:
    """Sat(u) of eq 7: u clamped to [lo, hi] (``saturation.sat``)."""
    if u > hi:
        return hi
    if u < lo:
        return lo
    return u


class DrsBlfLaw:
    """The law of one sample with the gains of ``P`` (``DrsBlfParameters``, or
    ``DrsBlfIParameters`` with ``integral``) read once; ``command`` is the sample.

    ``P`` is typed ``Any``: ``drs_blf`` defines those classes and imports this module, so
    they are not named here; the attributes they fill are typed instead."""

    def __init__(self, P: Any, integral: object) -> None:
        h = P.step_size
        self.integral = bool(integral)
        self.current_loop = bool(P.current_loop)
        self.margin: float = P.barrier_margin
        self.eps1: float = P.epsilon_1
        self.eps2: float = P.epsilon_2
        self.eps3: float = P.epsilon_3
        self.eps4: float = P.epsilon_4
        self.zeta1: float = P.zeta_1
        self.zeta2: float = P.zeta_2
        self.zeta3: float = P.zeta_3
        self.zeta4: float = P.zeta_4
        self.rho1: float = P.rho_1
        self.rho2: float = P.rho_2
        self.rho3: float = P.rho_3
        self.rho4: float = P.rho_4
        # the adaptation over one step, exact for phi_j held: th+ = a_j th + g_j phi_j^2
        self.a1 = math.exp(-P.beta_1 * P.kappa_1 * h)
        self.a2 = math.exp(-P.beta_2 * P.kappa_2 * h)
        self.a3 = math.exp(-P.beta_3 * P.kappa_3 * h)
        self.a4 = math.exp(-P.beta_4 * P.kappa_4 * h)
        self.g1: float = (1.0 - self.a1) * P.zeta_1 / (2.0 * P.kappa_1)
        self.g2: float = (1.0 - self.a2) * P.zeta_2 / (2.0 * P.kappa_2)
        self.g3: float = (1.0 - self.a3) * P.zeta_3 / (2.0 * P.kappa_3)
        self.g4: float = (1.0 - self.a4) * P.zeta_4 / (2.0 * P.kappa_4)
        self.tau_min: float = P.tau_min
        self.tau_max: float = P.tau_max
        self.u_q_min: float = P.u_q_min
        self.u_q_max: float = P.u_q_max
        self.u_d_min: float = P.u_d_min
        self.u_d_max: float = P.u_d_max
        self.k_tau: float = P.k_tau
        self.h: float = h
        self.ki_2: float = P.ki_2 if self.integral else 0.0

    def command(
        self,
        x_ref: float,
        v_ref: float,
        x: float,
        v: float,
        i_q: float,
        i_d: float,
        th1: float,
        th2: float,
        th3: float,
        th4: float,
        tau_i: float,
    ) -> LawOutputs:
        """The law at these inputs with the estimates th1..th4 and the integral tau_i of
        this sample: (e, phi, theta_next, violated, saturated, u1, tau, iq_ref, u_q, u_d,
        tau_i_next, held), e, phi and theta_next lists of the 4 subsystems, violated a
        tuple of 4 bools, saturated the list (torque, u_q, u_d), tau_i_next the integral
        of the next sample (tau_i without the integral) and held whether the anti-windup
        held it."""
        m = self.margin
        # subsystem 1: position -> virtual velocity command
        e1 = x - x_ref
        phi1, viol1 = barrier(e1, self.rho1, m)
        u1 = -0.5 * (self.eps1 * e1 + self.zeta1 * th1 * phi1)
        # subsystem 2: velocity -> torque command
        e2 = (v - v_ref) - u1
        phi2, viol2 = barrier(e2, self.rho2, m)
        u2 = -0.5 * (self.eps2 * e2 + self.zeta2 * th2 * phi2)
        if self.integral:  # drs-blf-i only: its integral's torque (never the paper's law)
            u2 += tau_i
        tau = clamp(u2, self.tau_min, self.tau_max)
        tau_i_next = tau_i
        held = False
        if self.integral:  # drs-blf-i only: the integral of step k+1 (anti-windup)
            d = -self.h * self.ki_2 * e2
            band = 1.0 - m
            held = (
                (tau != u2 and (d > 0.0) == (u2 > tau))  # saturated, driving further
                or abs(e1) >= band * self.rho1
                or abs(e2) >= band * self.rho2
            )
            if not held:
                tau_i_next = clamp(tau_i + d, self.tau_min, self.tau_max)
        iq_ref = tau / self.k_tau
        e3 = i_q - iq_ref
        e4 = i_d
        if self.current_loop:
            # subsystem 3: q current -> q voltage
            phi3, viol3 = barrier(e3, self.rho3, m)
            u3 = -0.5 * (self.eps3 * e3 + self.zeta3 * th3 * phi3)
            uq = clamp(u3, self.u_q_min, self.u_q_max)
            # subsystem 4: d current (i_d* = 0) -> d voltage
            phi4, viol4 = barrier(e4, self.rho4, m)
            u4 = -0.5 * (self.eps4 * e4 + self.zeta4 * th4 * phi4)
            ud = clamp(u4, self.u_d_min, self.u_d_max)
            th3n = self.a3 * th3 + self.g3 * phi3 * phi3
            th4n = self.a4 * th4 + self.g4 * phi4 * phi4
        else:  # torque interface: subsystems 3-4 are the drive's current loop
            phi3 = phi4 = u3 = u4 = uq = ud = 0.0
            viol3 = viol4 = False
            th3n = th3
            th4n = th4
        # adaptation laws, exact over the step
        theta_next = [
            self.a1 * th1 + self.g1 * phi1 * phi1,
            self.a2 * th2 + self.g2 * phi2 * phi2,
            th3n,
            th4n,
        ]
        return (
            [e1, e2, e3, e4],
            [phi1, phi2, phi3, phi4],
            theta_next,
            (viol1, viol2, viol3, viol4),
            [tau != u2, uq != u3, ud != u4],
            u1,
            tau,
            iq_ref,
            uq,
            ud,
            tau_i_next,
            held,
        )
