"""The quantities derived from ``EmlaParameters`` and the checks between its fields (its
base class: the fields are there)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING


class DerivedQuantities:
    """c_RL, k_tau, the inertias, the limits and the hold torques of an ``EmlaParameters``."""

    if TYPE_CHECKING:  # the fields these read (declared in EmlaParameters)
        n_gear: float
        lead: float
        p: int
        psi_pm: float
        J_m: float
        J_g: float
        M_rod: float
        U_dc: float
        x_range: float
        x_bits: int
        eta_back: float
        eta_drive: float
        F_static: float
        F_coulomb: float
        backlash: float
        compliance: bool
        x_min: float
        x_max: float

    def check_relations(self) -> None:
        """The checks between fields (each field's own bounds are its declaration's)."""
        if self.F_static < self.F_coulomb:
            raise ValueError(
                f"EMLA parameter F_static={self.F_static!r} must be >= F_coulomb={self.F_coulomb!r}"
            )
        if self.backlash > 0.0 and not self.compliance:
            raise ValueError(
                f"EMLA parameter backlash={self.backlash!r} needs compliance = true: the play "
                "is a dead zone of the two-mass model's screw spring"
            )
        if not self.x_max > self.x_min:
            raise ValueError(
                f"EMLA parameters x_min={self.x_min!r}, x_max={self.x_max!r}: the "
                "stroke needs x_max > x_min"
            )

    @property
    def c_RL(self) -> float:
        """Motor radians per metre of rod travel [rad/m]."""
        return 2.0 * math.pi * self.n_gear / self.lead

    @property
    def k_tau(self) -> float:
        """Nominal torque per q-axis current amplitude 1.5 p psi_pm [N m/A]."""
        return 1.5 * self.p * self.psi_pm

    @property
    def Kt_rms(self) -> float:
        """Torque constant per rms phase current [N m/A rms] (datasheet 1.6)."""
        return self.k_tau * math.sqrt(2.0)

    @property
    def J_1(self) -> float:
        """Motor-side inertia: rotor + gearbox + screw [kg m^2]."""
        return self.J_m + self.J_g

    @property
    def I_eq(self) -> float:
        """Equivalent inertia of paper eq 2, load-side coordinates [N m s^2/m]."""
        c = self.c_RL
        return self.J_1 * c + self.M_rod / c

    @property
    def u_max(self) -> float:
        """Largest |u_dq| the inverter can apply (space-vector limit) [V]."""
        return self.U_dc / math.sqrt(3.0)

    @property
    def x_quantum(self) -> float:
        """Position sensor resolution [m]."""
        quantum: float = self.x_range / (2 ** int(self.x_bits))  # int ** int: int or float
        return quantum

    def hold_torque_backdriving(self, F_L: float) -> float:
        """Motor torque that just holds load F_L while it back-drives the screw [N m]."""
        return F_L * self.eta_back / self.c_RL

    def hold_torque_driving(self, F_L: float) -> float:
        """Motor torque that just starts to push load F_L outward [N m]."""
        return F_L / (self.eta_drive * self.c_RL)
