"""The DRS-BLF law (and DRS-BLF-I's integral) and its state, typed: compiled where it can be.

This is the arithmetic of ``DrsBlfController`` (``drs_blf``: the law, the barrier and the
adaptation of paper eqs 16-21 with the paper's errata corrected, docs/controller.md;
``drs_blf_i``: the integral of subsystem 2 and its anti-windup) and the state it acts on,
written once: the committed estimates theta_j, violations, event counters and integral,
the outputs of the last ``command`` and the state they lead to.  ``DrsBlfController``
reads its attributes from here and its ``command`` and ``commit`` are this class's; the
module docstrings of ``drs_blf`` and ``drs_blf_i`` say what each line means.

This file is plain Python and runs as it is.  It is also the source of the law's compiled
form: ``fmu_build.compiled`` compiles it with Cython (pure-Python mode, the C types in
``drs_blf_law.pxd``) into ``emla_controller_fmu._drs_blf_law_compiled``, which
``drs_blf.law_module`` loads when it is there (the controller FMUs carry it in their
resources) and falls back from to this file when it is not; both give the same numbers to
the last bit (tests/test_compiled_law.py).  For the compiled form the file keeps to what
Cython types without help: the gains read once in ``__init__`` and the state kept in
typed attributes, one attribute per subsystem's value (``e1`` .. ``e4``: C fields, where
a list would be a Python object per value and per sample).

SPEED: the state lives here, not in ``DrsBlfController``'s lists, so that a sample is one
call with six numbers in and two out (docs/benchmarks.md, "The controller's state in its
typed law"); the lists the controller's attributes give are built when they are read.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from emla_controller_fmu.gain_set import check_inputs

if TYPE_CHECKING:
    from collections.abc import Sequence

    # Annotation names Cython does not read as C types (``int`` would be a Python int,
    # ``bool`` an exact bool, against the .pxd's C types): the same types to mypy.
    Int = int
    Bool = bool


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
    """The law with the gains of ``P`` (``DrsBlfParameters``, or ``DrsBlfIParameters``
    with ``integral``) read once, and its state; ``command`` is a sample, ``commit`` makes
    the state it leads to the state.

    The committed state: the estimates ``th1`` .. ``th4``, the violations ``vi1`` ..
    ``vi4``, the event counters ``ev1`` .. ``ev4`` and their total ``total``, the
    integral torque ``tau_i`` (DRS-BLF-I).  The outputs of the last ``command``: the
    errors ``e1`` .. ``e4``, the barrier terms ``phi1`` .. ``phi4``, ``u1``, ``tau_ref``,
    ``i_q_ref``, ``u_q``, ``u_d``, the saturation flags ``sat_t``, ``sat_q``, ``sat_d``
    (torque, u_q, u_d) and whether the anti-windup held the integral (``held``); and the
    state it leads to: ``th1n`` .. ``th4n``, ``vn1`` .. ``vn4``, ``evn1`` .. ``evn4``,
    ``totaln`` and ``tau_i_next``.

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
        self.reset(P.theta0_1, P.theta0_2, P.theta0_3, P.theta0_4)

    def reset(self, th1: float, th2: float, th3: float, th4: float) -> None:
        """The state of the start: estimates th1..th4, no violation, no event, no
        integral; the outputs zero."""
        self.restore(
            (th1, th2, th3, th4),
            (0.0, 0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0, 0.0),
            (False, False, False, False),
            (0, 0, 0, 0),
            0,
            (False, False, False),
            (0.0, 0.0, 0.0, 0.0, 0.0),
            0.0,
            False,
        )

    def restore(
        self,
        theta: Sequence[float],
        e: Sequence[float],
        phi: Sequence[float],
        violated: Sequence[bool],
        events: Sequence[int],
        total: Int,
        saturated: Sequence[bool],
        outs: Sequence[float],
        tau_i: float,
        held: Bool,
    ) -> None:
        """The committed state and the last command's outputs set (``outs``: u1,
        tau_ref, i_q_ref, u_q, u_d), the pending state equal to the committed one."""
        self.th1, self.th2, self.th3, self.th4 = theta
        self.e1, self.e2, self.e3, self.e4 = e
        self.phi1, self.phi2, self.phi3, self.phi4 = phi
        self.vi1, self.vi2, self.vi3, self.vi4 = violated
        self.ev1, self.ev2, self.ev3, self.ev4 = events
        self.total = total
        self.sat_t, self.sat_q, self.sat_d = saturated
        self.u1, self.tau_ref, self.i_q_ref, self.u_q, self.u_d = outs
        self.tau_i = tau_i
        self.held = held
        self._pending_is_committed()

    def _pending_is_committed(self) -> None:
        self.th1n = self.th1
        self.th2n = self.th2
        self.th3n = self.th3
        self.th4n = self.th4
        self.vn1 = self.vi1
        self.vn2 = self.vi2
        self.vn3 = self.vi3
        self.vn4 = self.vi4
        self.evn1 = self.ev1
        self.evn2 = self.ev2
        self.evn3 = self.ev3
        self.evn4 = self.ev4
        self.totaln = self.total
        self.tau_i_next = self.tau_i

    def commit(self) -> None:
        """Make the state the last ``command`` leads to the state."""
        self.th1 = self.th1n
        self.th2 = self.th2n
        self.th3 = self.th3n
        self.th4 = self.th4n
        self.vi1 = self.vn1
        self.vi2 = self.vn2
        self.vi3 = self.vn3
        self.vi4 = self.vn4
        self.ev1 = self.evn1
        self.ev2 = self.evn2
        self.ev3 = self.evn3
        self.ev4 = self.evn4
        self.total = self.totaln
        self.tau_i = self.tau_i_next

    def held_outputs(self) -> tuple[float, ...]:
        """(u_q, u_d, tau_ref, i_q_ref, e1..e4, th1..th4, total): what a controller FMU
        holds after ``commit`` (``cosim.engine.direct_loop``'s row)."""
        return (
            self.u_q, self.u_d, self.tau_ref, self.i_q_ref,
            self.e1, self.e2, self.e3, self.e4,
            self.th1, self.th2, self.th3, self.th4,
            self.total,
        )  # fmt: skip

    def command(
        self, x_ref: float, v_ref: float, x: float, v: float, i_q: float, i_d: float
    ) -> tuple[float, float]:
        """(u_q, u_d) for these inputs and the committed state; the outputs and the state
        they lead to are kept (class docstring), nothing is committed.  A non-finite input
        is a ValueError naming it."""
        if not math.isfinite(x_ref + v_ref + x + v + i_q + i_d):  # a NaN/inf (or a huge sum)
            check_inputs("DRS-BLF", x_ref, v_ref, x, v, i_q, i_d)
        th1 = self.th1
        th2 = self.th2
        th3 = self.th3
        th4 = self.th4
        tau_i = self.tau_i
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
        if not math.isfinite(tau + uq + ud):  # finite inputs the arithmetic overflowed on
            raise ValueError(
                f"DRS-BLF inputs x_ref={x_ref!r}, v_ref={v_ref!r}, x={x!r}, v={v!r}, "
                f"i_q={i_q!r}, i_d={i_d!r} give a non-finite command: errors beyond what "
                "the law's arithmetic holds (nothing was changed)"
            )
        # the outputs
        self.e1 = e1
        self.e2 = e2
        self.e3 = e3
        self.e4 = e4
        self.phi1 = phi1
        self.phi2 = phi2
        self.phi3 = phi3
        self.phi4 = phi4
        self.sat_t = tau != u2
        self.sat_q = uq != u3
        self.sat_d = ud != u4
        self.u1 = u1
        self.tau_ref = tau
        self.i_q_ref = iq_ref
        self.u_q = uq
        self.u_d = ud
        self.held = held
        # the state they lead to: adaptation laws, exact over the step
        self.th1n = self.a1 * th1 + self.g1 * phi1 * phi1
        self.th2n = self.a2 * th2 + self.g2 * phi2 * phi2
        self.th3n = th3n
        self.th4n = th4n
        self.tau_i_next = tau_i_next
        # constraint bookkeeping: an event is a rising edge of a violation
        r1 = viol1 and not self.vi1
        r2 = viol2 and not self.vi2
        r3 = viol3 and not self.vi3
        r4 = viol4 and not self.vi4
        self.evn1 = self.ev1 + r1
        self.evn2 = self.ev2 + r2
        self.evn3 = self.ev3 + r3
        self.evn4 = self.ev4 + r4
        self.totaln = self.total + r1 + r2 + r3 + r4
        self.vn1 = viol1
        self.vn2 = viol2
        self.vn3 = viol3
        self.vn4 = viol4
        return uq, ud
