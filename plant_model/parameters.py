"""Parameter set of the PMSM-driven electromechanical linear actuator (EMLA).

Every value is SI.  Derivations and sources are in ``docs/parameters.md``; the short
form sits beside each field.  Only the standard library is used: this module runs
inside FMUs in arbitrary hosts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

# Fields that must be strictly positive (physical quantities that cannot be zero).
_POSITIVE = (
    "p", "psi_pm", "R_s", "L_d", "L_q", "J_m", "J_g", "M_rod", "lead", "n_gear",
    "eta_drive", "eta_back", "v_smooth", "U_dc", "k_screw", "x_range", "v_stribeck",
)
# Fields that must be >= 0.
_NON_NEGATIVE = (
    "B_m", "F_coulomb", "F_static", "b_visc", "k_env", "d_screw",
    "ripple_6", "ripple_12", "dc_ripple", "dc_ripple_freq", "u_noise", "u_deadtime",
    "i_deadtime", "x_noise", "v_noise", "i_noise",
)


@dataclass(frozen=True)
class EmlaParameters:
    """Physical parameters of the EMLA (units in brackets; see docs/parameters.md).

    Motor (PMSM, amplitude-invariant dq frame)
      p          pole pairs [-]                         chosen (servo of this class: 3-5)
      psi_pm     PM flux linkage [Wb]                   p*psi_pm = Kt_rms / (1.5*sqrt 2) = 0.7542
      R_s        stator resistance per phase [Ohm]      chosen: 1.7 kW copper loss at 48.2 A rms
      L_d, L_q   d/q inductance [H]                     chosen: asymmetric, rated point within 310 V
      J_m        rotor inertia [kg m^2]                 typical for 37 N m / 3000 rpm servos
      B_m        motor viscous friction [N m s/rad]
    Transmission (multi-stage gearbox + ball screw)
      n_gear     gearbox ratio [-], lead screw lead [m/rev]; c_RL = 2 pi n_gear / lead [rad/m]
      eta_drive  efficiency when the motor drives the load [-]
      eta_back   efficiency when the load back-drives the motor [-]
      J_g        gearbox + screw inertia reflected to the motor shaft [kg m^2]
      M_rod      moving rod + nut mass [kg]
      F_coulomb, F_static, v_stribeck, b_visc   rod-side friction (Coulomb, breakaway,
                 Stribeck velocity, viscous) [N], [N], [m/s], [N s/m]
      v_smooth   velocity scale of the smooth sign tanh(v / v_smooth) [m/s]
      k_env      environment stiffness eps_eq acting on the rod (paper eq 2) [N/m]
      compliance True: two-mass model with screw stiffness k_screw [N/m], damping d_screw [N s/m]
    Inverter and supply
      U_dc       DC-link voltage [V]; the inverter limits |u_dq| <= U_dc / sqrt 3
    Non-idealities (each switchable; seeded through ``seed``)
      ripple_6, ripple_12     6th / 12th flux harmonic amplitude (relative) [-]
      dc_ripple, dc_ripple_freq  relative DC-link ripple and its frequency [-], [Hz]
      u_noise    inverter voltage disturbance, std per 1 ms step [V]
      u_deadtime, i_deadtime  dead-time voltage error [V] and its current smoothing [A]
      quantize_x, x_range, x_bits  position sensor quantization (18 bit over 1.5 m)
      x_noise, v_noise, i_noise    measurement noise std [m], [m/s], [A]
    Operating limits (declared, checked by scenarios; the physics does not clamp)
      x_min, x_max  stroke: the rod's travel [m]             the position sensor's 1.5 m range
      v_max      speed limit of the rod [m/s]               no-load speed 3877 rpm / c_RL = 0.101
    """

    # --- motor ---
    p: int = 3
    psi_pm: float = 1.6 / (1.5 * math.sqrt(2.0)) / 3
    R_s: float = 0.25
    L_d: float = 5.0e-3
    L_q: float = 6.0e-3
    J_m: float = 4.5e-3
    B_m: float = 2.0e-4
    # --- transmission ---
    n_gear: float = 6.4
    lead: float = 0.010
    eta_drive: float = 0.90
    eta_back: float = 0.80
    J_g: float = 1.5e-3
    M_rod: float = 60.0
    F_coulomb: float = 2000.0
    F_static: float = 3000.0
    v_stribeck: float = 1.0e-3
    b_visc: float = 2.0e4
    v_smooth: float = 1.0e-4
    k_env: float = 0.0
    compliance: bool = False
    k_screw: float = 3.0e8
    d_screw: float = 1.34e4
    # --- inverter / supply ---
    U_dc: float = 537.0
    # --- non-idealities ---
    flux_harmonics: bool = True
    ripple_6: float = 0.01
    ripple_12: float = 0.005
    supply_disturbance: bool = True
    dc_ripple: float = 0.02
    dc_ripple_freq: float = 300.0
    u_noise: float = 0.5
    u_deadtime: float = 2.0
    i_deadtime: float = 0.5
    quantize_x: bool = True
    x_range: float = 1.5
    x_bits: int = 18
    measurement_noise: bool = True
    x_noise: float = 0.0
    v_noise: float = 2.0e-5
    i_noise: float = 0.05
    seed: int = 0
    # --- operating limits ---
    x_min: float = 0.0
    x_max: float = 1.5
    v_max: float = 0.10

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if isinstance(val, bool):
                continue
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"EMLA parameter {f.name}={val!r} must be a finite number")
        for name in _POSITIVE:
            val = getattr(self, name)
            if not val > 0:
                raise ValueError(f"EMLA parameter {name}={val!r} must be > 0")
        for name in _NON_NEGATIVE:
            val = getattr(self, name)
            if val < 0:
                raise ValueError(f"EMLA parameter {name}={val!r} must be >= 0")
        if self.p != int(self.p) or self.p < 1:
            raise ValueError(f"EMLA parameter p={self.p!r} must be a positive integer")
        if self.x_bits != int(self.x_bits) or not 1 <= self.x_bits <= 32:
            raise ValueError(f"EMLA parameter x_bits={self.x_bits!r} must be an integer in 1..32")
        for name in ("eta_drive", "eta_back"):
            val = getattr(self, name)
            if val > 1.0:
                raise ValueError(f"EMLA parameter {name}={val!r} must be in (0, 1]")
        if self.F_static < self.F_coulomb:
            raise ValueError(
                f"EMLA parameter F_static={self.F_static!r} must be >= F_coulomb={self.F_coulomb!r}"
            )
        if not self.x_max > self.x_min:
            raise ValueError(f"EMLA parameters x_min={self.x_min!r}, x_max={self.x_max!r}: the "
                             "stroke needs x_max > x_min")
        if not self.v_max > 0:
            raise ValueError(f"EMLA parameter v_max={self.v_max!r} must be > 0")
        if self.dc_ripple >= 1.0:
            raise ValueError(f"EMLA parameter dc_ripple={self.dc_ripple!r} must be < 1")

    # --- derived quantities -------------------------------------------------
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
        return self.x_range / (2 ** int(self.x_bits))

    def hold_torque_backdriving(self, F_L: float) -> float:
        """Motor torque that just holds load F_L while it back-drives the screw [N m]."""
        return F_L * self.eta_back / self.c_RL

    def hold_torque_driving(self, F_L: float) -> float:
        """Motor torque that just starts to push load F_L outward [N m]."""
        return F_L / (self.eta_drive * self.c_RL)

    def with_(self, **changes) -> EmlaParameters:
        """A copy with some fields changed; unknown names raise ValueError."""
        known = {f.name for f in fields(self)}
        for name in changes:
            if name not in known:
                raise ValueError(f"unknown EMLA parameter {name!r}")
        return replace(self, **changes)

    def ideal(self) -> EmlaParameters:
        """The same machine with every switchable non-ideality off."""
        return replace(
            self, flux_harmonics=False, supply_disturbance=False, quantize_x=False,
            measurement_noise=False,
        )


def parameter_names() -> tuple[str, ...]:
    return tuple(f.name for f in fields(EmlaParameters))
