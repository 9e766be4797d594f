"""DRS-BLF-I: the paper's DRS-BLF law plus an integral in subsystem 2 (ours, not the paper's).

The paper's law (``drs_blf``) has no integral action: under a constant load torque tau_L
its equilibrium at rest has u2 = tau_L, so e2 = -tau_L / K2 and, since e2 = (v - v_ref) -
u1 = K1 e1 at rest, a static position offset e1 = -tau_L / (K1 K2) (K_j: subsystem j's
proportional gain, epsilon_j / 2 plus the barrier's incremental gain).  DRS-BLF-I adds
one state, tau_i [N m], a model-free estimate of the load torque, to the torque command of
subsystem 2:

  u2 = Sat(-(eps2 e2 + zeta2 th2 phi2) / 2 + tau_i)
  d tau_i / dt = -ki_2 e2              (forward Euler at the sample time, as the PID's)

Why subsystem 2: the load enters the velocity dynamics, where u2 acts (a matched
disturbance).  With the integral there every equilibrium at rest has e2 = 0, hence u1 = 0
and e1 = 0 (u1 = -(eps1 e1 + zeta1 th1 phi1) / 2 vanishes only at e1 = 0): the offset goes
and every error of subsystems 1-2 returns to zero, so the barrier adaptations theta_j decay
instead of growing under a sustained load.  An integral in subsystem 1 would also remove
the position offset, but it would leave e2 = tau_L / K2 standing against its bound rho_2
for as long as the load lasts, with theta_2 growing on it; an integral in subsystem 3 acts
after the torque command and cannot remove an offset made by subsystems 1-2 (and does
not exist when the drive closes the current loop from ``tau_ref``).

Anti-windup: tau_i is held (not integrated) during a step in which
  - the torque command is saturated and the integration would drive it further, or
  - |e1| or |e2| is in the barrier's held band, |e_j| >= (1 - barrier_margin) rho_j:
    there the barrier acts at its full (held) strength and the law is no longer the smooth
    barrier, so the integral must not add to the error the barrier is pushing back;
and it is kept within [tau_min, tau_max] (a load estimate beyond the torque the motor may
give is of no use).  docs/controller.md, "DRS-BLF-I", says what the paper's stability proof
no longer covers and what the tests show instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from emla_spec.paramspec import param

from .drs_blf import GAIN_NAMES, DrsBlfController, DrsBlfParameters

#: the DRS-BLF's 16 gains and the integral gain
DRS_BLF_I_GAIN_NAMES = (*GAIN_NAMES, "ki_2")


@dataclass(frozen=True)
class DrsBlfIParameters(DrsBlfParameters):
    """The DRS-BLF's parameters (same defaults) and the integral gain ``ki_2``."""

    _OWNER = "DRS-BLF-I"
    _GAINS = DRS_BLF_I_GAIN_NAMES

    # the velocity loop's integral by the symmetric optimum (a = 2) at the crossover the
    # DRS-BLF's velocity gain gives, omega_c = K2 / I_eq: ki_2 = K2 omega_c / a^2
    # (cosim.design.drs_blf_i_design.design, K2 = epsilon_2 / 2)
    ki_2: float = param(
        1.89e4,
        unit="N",
        bounds="> 0",
        description="Integral gain ki_2 of subsystem 2 (velocity): d tau_i/dt = -ki_2 e_2 (> 0)",
        source="symmetric optimum of the velocity loop at the crossover of epsilon_2 / 2 "
        "(cosim.design.drs_blf_i_design.design)",
    )


class DrsBlfIController(DrsBlfController):
    """The DRS-BLF with the integral of subsystem 2 (module docstring).

    Beside the DRS-BLF's outputs and state: ``tau_i`` (committed integral torque [N m]),
    ``tau_i_next`` (after the last ``command``), ``integral_held`` (the last ``command``
    held the integral: anti-windup).  The integral and its anti-windup are computed in
    ``drs_blf_law.DrsBlfLaw.command`` with the rest of the law, which keeps them.
    """

    INTEGRAL = True

    def __init__(self, params: DrsBlfIParameters | None = None):
        params = params if params is not None else DrsBlfIParameters()
        if not isinstance(params, DrsBlfIParameters):
            raise TypeError(f"DRS-BLF-I needs DrsBlfIParameters, got {type(params).__name__}")
        super().__init__(params)

    @property
    def tau_i(self) -> float:
        """The committed integral torque [N m] (settable: a state to start from)."""
        return self.law.tau_i

    @tau_i.setter
    def tau_i(self, value: float) -> None:
        self.law.tau_i = float(value)

    @property
    def tau_i_next(self) -> float:
        """The integral torque the last ``command`` leads to [N m]."""
        return self.law.tau_i_next

    @property
    def integral_held(self) -> bool:
        """Whether the last ``command`` held the integral (anti-windup)."""
        return self.law.held

    def get_snapshot(self) -> tuple[Any, ...]:
        return (super().get_snapshot(), self.tau_i, self.integral_held)

    def set_snapshot(self, snap: tuple[Any, ...]) -> None:
        base, tau_i, held = snap
        self._restore(base, float(tau_i), bool(held))
