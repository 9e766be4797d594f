"""Parameter set of the PMSM-driven electromechanical linear actuator (EMLA).

Every value is SI.  Each field's unit, bounds, description and source sit in its
declaration (``emla_spec.paramspec.param``); docs/parameters.md shows them as tables
(generated) with the derivations.  Only the standard library is used: this module runs
inside FMUs in arbitrary hosts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from emla_spec.paramspec import ParameterSet, check_fields, param
from plant_model.derived import DerivedQuantities

#: the drive's current-PI gains, bounded by their physics: a proportional gain of 1e5 Ohm
#: asks for the inverter's whole voltage (about 325 V) at 3 mA of current error, far beyond
#: any drive's tuning (the technical optimum of the default motor: 16 Ohm, and about 200
#: Ohm at the highest f_current); the integral gain at most 1e3 times that per second
KP_MAX = 1.0e5
KI_MAX = 1.0e8


@dataclass(frozen=True)
class EmlaParameters(ParameterSet, DerivedQuantities):
    """Physical parameters of the EMLA (SI units).

    Each field is declared once with :func:`emla_spec.paramspec.param`: unit, bounds (what
    ``__post_init__`` checks), description and source.  The EmlaPlant FMU's parameters and
    the tables of docs/parameters.md are generated from these declarations.  Motor: PMSM
    in the amplitude-invariant dq frame; transmission: multi-stage gearbox and ball screw
    (c_RL = 2 pi n_gear / lead [rad/m]); the non-idealities are switchable and seeded
    through ``seed``.
    """

    _OWNER = "EMLA"

    # --- motor (PMSM, amplitude-invariant dq frame) ---
    p: int = param(
        3,
        bounds="integer >= 1",
        max=50,
        description="Motor pole pairs (> 0)",
        source="chosen (servo motors of this size have 3-5 pole pairs)",
    )
    psi_pm: float = param(
        1.6 / (1.5 * math.sqrt(2.0)) / 3,
        unit="Wb",
        bounds="> 0",
        description="Permanent-magnet flux linkage, amplitude-invariant dq (> 0)",
        source="tau = 1.5 p psi i_q with i_q the phase-current amplitude sqrt(2) I_rms, so "
        "p psi = Kt / (1.5 sqrt 2) = 0.7542 V s/rad (Kt = 1.6 N m/A rms); psi = 0.7542 / 3",
    )
    R_s: float = param(
        0.25,
        unit="Ohm",
        bounds="> 0",
        description="Stator resistance per phase (> 0)",
        source="chosen: copper loss 3 R I_rms^2 = 1.74 kW at the 48.2 A continuous rating, "
        "plausible for stall at 140 C",
    )
    L_d: float = param(
        5.0e-3,
        unit="H",
        bounds="> 0",
        description="d-axis inductance (> 0)",
        source="chosen: asymmetric motor (paper Section I), L_d < L_q",
    )
    L_q: float = param(
        6.0e-3,
        unit="H",
        bounds="> 0",
        description="q-axis inductance (> 0)",
        source="chosen: 37 N m at 3000 rpm needs sqrt((R i_q + w_e psi)^2 + (w_e L_q i_q)^2) "
        "= 307 V, inside the 310 V limit",
    )
    J_m: float = param(
        4.5e-3,
        unit="kg.m2",
        bounds="> 0",
        description="Rotor inertia (> 0)",
        source="typical rotor inertia for a 37 N m / 3000 rpm servo",
    )
    B_m: float = param(
        2.0e-4,
        unit="N.m.s/rad",
        bounds=">= 0",
        description="Motor viscous friction coefficient (>= 0)",
        source="bearings and seals",
    )
    # --- transmission (multi-stage gearbox + ball screw) ---
    n_gear: float = param(
        6.4,
        unit="1",
        bounds="> 0",
        description="Gearbox ratio, motor turns per screw turn (> 0)",
        source="chosen two-stage gearbox (2.5 x 2.56); with lead: c_RL = 4021.2 rad/m, so "
        "25 kN back-driven takes about 5 N m (paper: residual ~5 N m)",
    )
    lead: float = param(
        0.010,
        unit="m",
        bounds="> 0",
        description="Ball-screw lead, rod travel per screw revolution (> 0)",
        source="chosen ball-screw lead [m/rev]",
    )
    eta_drive: float = param(
        0.90,
        unit="1",
        bounds="(0, 1]",
        description="Transmission efficiency when the motor drives the load (0, 1]",
        source="ball screw (~0.95) x two gear stages (~0.975 each)",
    )
    eta_back: float = param(
        0.80,
        unit="1",
        bounds="(0, 1]",
        description="Transmission efficiency when the load back-drives the motor (0, 1]",
        source="lower than forward (typical for preloaded ball screws); 25 kN back-driven: "
        "F eta_back / c_RL = 4.97 N m; with stiction a hold takes 4.23..7.65 N m",
    )
    J_g: float = param(
        1.5e-3,
        unit="kg.m2",
        bounds="> 0",
        description="Gearbox + screw inertia reflected to the motor shaft (> 0)",
        source="gearbox + screw inertia reflected to the motor shaft",
    )
    M_rod: float = param(
        60.0,
        unit="kg",
        bounds="> 0",
        description="Moving rod + nut mass (> 0)",
        source="rod, nut and end fitting",
    )
    F_coulomb: float = param(
        2000.0,
        unit="N",
        bounds=">= 0",
        description="Rod-side Coulomb friction force (>= 0)",
        source="screw-nut and seal friction at the rod = 0.50 N m at the motor",
    )
    F_static: float = param(
        3000.0,
        unit="N",
        bounds=">= 0",
        description="Rod-side breakaway (Stribeck peak) force (>= F_coulomb)",
        source="breakaway (Stribeck peak)",
    )
    v_stribeck: float = param(
        1.0e-3,
        unit="m/s",
        bounds="> 0",
        description="Stribeck velocity (> 0)",
        source="Stribeck velocity",
    )
    b_visc: float = param(
        2.0e4,
        unit="N.s/m",
        bounds=">= 0",
        description="Rod-side viscous friction coefficient (>= 0)",
        source="viscous friction at the rod (600 N at the paper's peak speed)",
    )
    v_smooth: float = param(
        1.0e-4,
        unit="m/s",
        bounds="> 0",
        description="Velocity scale of the smooth friction sign tanh(v/v_smooth) (> 0)",
        source="keeps the model a well-posed ODE; below 0.1 mm/s friction acts like a steep "
        "viscous term",
    )
    stiction: bool = param(
        True,
        description="Non-ideality switch: static friction (stick band with breakaway "
        "at F_static and the static mesh losses)",
        source="on: holds the rod still under a torque inside the breakaway band "
        "(docs/plant.md, Stiction); off: tanh(v/v_smooth) smoothed friction",
    )
    v_stick: float = param(
        1.0e-4,
        unit="m/s",
        bounds="> 0",
        description="Half-width of the stick band of the stiction model (> 0)",
        source="wider than the speed change of one sub-step under the friction torque "
        "alone (about 3e-5 m/s at 0.5 ms), narrower than v_stribeck",
    )
    t_stick: float = param(
        5.0e-4,
        unit="s",
        bounds="> 0",
        description="Time constant that brings a stuck rod's residual speed to zero (> 0)",
        source="chosen: RK4 sub-steps of up to 2 t_stick (1 ms) keep it stable; the "
        "distance a stuck rod moves is below v_stick t_stick = 0.05 um",
    )
    k_env: float = param(
        0.0,
        unit="N/m",
        bounds=">= 0",
        description="Environment stiffness acting on the rod (paper eq 2) (>= 0)",
        source="paper eq 2's stiffness term eps_eq x (environment spring), off by default",
    )
    compliance: bool = param(
        False,
        description="Two-mass model with screw stiffness k_screw and damping d_screw",
        source="True: two-mass model with screw/nut/bearing axial stiffness",
    )
    k_screw: float = param(
        3.0e8,
        unit="N/m",
        bounds="> 0",
        description="Axial stiffness of screw, nut and bearings (> 0)",
        source="300 N/um, typical for a preloaded 25 kN-class ball screw with bearings",
    )
    d_screw: float = param(
        1.34e4,
        unit="N.s/m",
        bounds=">= 0",
        description="Damping of the screw compliance (>= 0)",
        source="5 % damping of the rod-on-screw mode (sqrt(k/M) = 2236 rad/s, 356 Hz): "
        "2 * 0.05 * sqrt(k M)",
    )
    # --- inverter / supply ---
    U_dc: float = param(
        537.0,
        unit="V",
        bounds="> 0",
        description="DC-link voltage; the inverter limits |u_dq| to U_dc/sqrt(3) (> 0)",
        source="380 VAC mains rectified: 380 sqrt 2 = 537 V",
    )
    # --- non-idealities ---
    flux_harmonics: bool = param(
        True,
        description="Non-ideality switch: 6th/12th flux harmonics (torque ripple)",
        source="on (docs/plant.md)",
    )
    ripple_6: float = param(
        0.01,
        unit="1",
        bounds=">= 0",
        max=1.0,
        description="Relative amplitude of the 6th flux harmonic (>= 0)",
        source="non-sinusoidal air-gap flux psi_pm (1 + r6 cos 6 theta_e + r12 cos 12 theta_e)",
    )
    ripple_12: float = param(
        0.005,
        unit="1",
        bounds=">= 0",
        max=1.0,
        description="Relative amplitude of the 12th flux harmonic (>= 0)",
        source="as ripple_6",
    )
    supply_disturbance: bool = param(
        True,
        description="Non-ideality switch: DC-link ripple, inverter voltage noise and dead time",
        source="on",
    )
    dc_ripple: float = param(
        0.02,
        unit="1",
        bounds="[0, 1)",
        description="Relative DC-link voltage ripple amplitude [0, 1)",
        source="6-pulse rectifier ripple without bus-voltage compensation",
    )
    dc_ripple_freq: float = param(
        300.0,
        unit="Hz",
        bounds=">= 0",
        description="DC-link ripple frequency (>= 0)",
        source="6-pulse rectifier on 50 Hz mains",
    )
    u_noise: float = param(
        0.5,
        unit="V",
        bounds=">= 0",
        description="Inverter voltage disturbance, standard deviation per axis and 1 ms step",
        source="random inverter voltage error per 1 ms step",
    )
    u_deadtime: float = param(
        2.0,
        unit="V",
        bounds=">= 0",
        description="Dead-time voltage error amplitude (>= 0)",
        source="dead-time voltage drop against the fundamental current vector",
    )
    i_deadtime: float = param(
        0.5,
        unit="A",
        bounds=">= 0",
        description="Current scale smoothing the dead-time error sign (>= 0)",
        source="smoothing of the dead-time sign",
    )
    quantize_x: bool = param(
        True, description="Non-ideality switch: position sensor quantization", source="on"
    )
    x_range: float = param(
        1.5,
        unit="m",
        bounds="> 0",
        description="Position sensor range (> 0)",
        source="paper's SICK BTF08 linear sensor; output clamped to the range",
    )
    x_bits: int = param(
        18,
        bounds="integer in 1..32",
        description="Position sensor resolution in bits over x_range",
        source="1.5 m / 2^18 = 5.72 um resolution",
    )
    measurement_noise: bool = param(
        True,
        description="Non-ideality switch: velocity, current (and position) sensor noise",
        source="on",
    )
    x_noise: float = param(
        0.0,
        unit="m",
        bounds=">= 0",
        description="Position measurement noise standard deviation (>= 0)",
        source="off by default (the quantizer dominates)",
    )
    v_noise: float = param(
        2.0e-5,
        unit="m/s",
        bounds=">= 0",
        description="Velocity measurement noise standard deviation (>= 0)",
        source="encoder-derived velocity noise",
    )
    i_noise: float = param(
        0.05,
        unit="A",
        bounds=">= 0",
        description="Current measurement noise standard deviation (>= 0)",
        source="current-sensor noise",
    )
    seed: int = param(
        0,
        description="Seed of the inverter-noise and sensor-noise random streams",
        source="inverter and sensor noise use separate streams derived from it",
    )
    # --- operating limits (declared, checked by scenarios; the physics does not clamp) ---
    x_min: float = param(
        0.0,
        unit="m",
        description="Lower end of the rod's stroke (< x_max)",
        source="the position sensor's range starts at 0",
    )
    x_max: float = param(
        1.5,
        unit="m",
        description="Upper end of the rod's stroke (> x_min)",
        source="the position sensor's 1.5 m range (x_range)",
    )
    v_max: float = param(
        0.10,
        unit="m/s",
        bounds="> 0",
        description="Speed limit of the rod (> 0)",
        source="no-load speed 3877 rpm / c_RL = 406 rad/s / 4021 rad/m = 0.101 m/s",
    )
    # --- servo drive: the current loop of the torque interface (docs/plant.md, "Drive") ---
    torque_interface: bool = param(
        False,
        description="Torque interface: the plant's servo drive closes the current loop "
        "from the torque reference tau_ref (u_q, u_d are then ignored); False: the voltage "
        "interface (u_q, u_d to the inverter)",
        source="a servo drive's torque mode, as the paper's Unidrive M700 ran it (docs/plant.md)",
    )
    f_current: float = param(
        8000.0,
        unit="Hz",
        bounds="> 0",
        max=1.0e5,
        description="Sample rate of the drive's current loop; step_size * f_current must be a "
        "whole number (> 0, at most 100 kHz: above any servo drive's current-loop rate)",
        source="chosen: a servo drive's current loop at 6-16 kHz switching (Unidrive M: 6 kHz "
        "default in RFC-S, up to 16 kHz; docs/plant.md, Drive)",
    )
    current_gains_auto: bool = param(
        True,
        description="Current-loop PI gains from the technical optimum of R_s, L_q, L_d "
        "and f_current; False: kp_q, ki_q, kp_d, ki_d as set",
        source="docs/plant.md, Drive: Kp = L / (2 T_sum), Ki = R_s / (2 T_sum), "
        "T_sum = 1.5 / f_current",
    )
    kp_q: float = param(
        6.0e-3 * 8000.0 / 3.0,
        unit="Ohm",
        bounds="> 0",
        max=KP_MAX,
        description="q-axis current PI proportional gain (used with current_gains_auto off) "
        "(> 0, at most 1e5 Ohm: 3 mA of error would then ask for the inverter's whole voltage)",
        source="technical optimum L_q / (2 T_sum) of the default motor at 8 kHz",
    )
    ki_q: float = param(
        0.25 * 8000.0 / 3.0,
        unit="Ohm/s",
        bounds="> 0",
        max=KI_MAX,
        description="q-axis current PI integral gain (used with current_gains_auto off) "
        "(> 0, at most 1e8 Ohm/s: 1e3 times the proportional bound per second)",
        source="technical optimum R_s / (2 T_sum): the PI zero cancels the R_s / L_q pole",
    )
    kp_d: float = param(
        5.0e-3 * 8000.0 / 3.0,
        unit="Ohm",
        bounds="> 0",
        max=KP_MAX,
        description="d-axis current PI proportional gain (used with current_gains_auto off) "
        "(> 0, at most 1e5 Ohm: 3 mA of error would then ask for the inverter's whole voltage)",
        source="technical optimum L_d / (2 T_sum) of the default motor at 8 kHz",
    )
    ki_d: float = param(
        0.25 * 8000.0 / 3.0,
        unit="Ohm/s",
        bounds="> 0",
        max=KI_MAX,
        description="d-axis current PI integral gain (used with current_gains_auto off) "
        "(> 0, at most 1e8 Ohm/s: 1e3 times the proportional bound per second)",
        source="technical optimum R_s / (2 T_sum): the PI zero cancels the R_s / L_d pole",
    )
    current_ff: bool = param(
        True,
        description="Back-EMF and dq decoupling feedforward of the current loop (from "
        "the measured currents and speed and the nominal L_d, L_q, psi_pm)",
        source="on, as in servo drives",
    )
    i_max_drive: float = param(
        98.0 / (1.6 / math.sqrt(2.0)),
        unit="A",
        bounds="> 0",
        description="The drive's q-axis current limit: i_q* = tau_ref / k_tau clamped to "
        "+-i_max_drive (> 0)",
        source="the motor's safe maximum torque 98 N m / k_tau (1.1314 N m/A) = 86.6 A",
    )

    # --- links: the command's transport delay and the measurement chain (plant_model.links) ---
    extra_delay: float = param(
        0.0,
        unit="s",
        bounds=">= 0",
        max=1.0,
        description="Extra transport delay of the command (u_q, u_d or tau_ref), a whole "
        "number of the plant's steps, on top of the loop's own timing (>= 0)",
        source="0: the loop's one-sample computation delay only; a delay margin is "
        "measured with 1-5 ms (docs/plant.md, Command delay)",
    )
    x_latency: float = param(
        0.0,
        unit="s",
        bounds=">= 0",
        max=1.0,
        description="Latency of the position reading, a whole number of the plant's steps (>= 0)",
        source="0: assumed; the rig's linear sensor latency is not given in the paper",
    )
    v_source: int = param(
        0,
        bounds="0 or 1",
        description="Velocity measurement: 0 the motor encoder through the gear (with v_noise), "
        "1 the position reading differenced over one step and low-pass filtered (v_filter)",
        source="0: assumed; the paper does not say which signal its velocity error uses",
    )
    v_filter: float = param(
        0.0,
        unit="s",
        bounds=">= 0",
        max=1.0,
        description="Time constant of the low-pass filter on the differenced velocity "
        "(v_source 1; 0: no filter) (>= 0)",
        source="assumed; scenarios/rig.toml states its choice",
    )
    backlash: float = param(
        0.0,
        unit="m",
        bounds=">= 0",
        max=1e-3,
        description="Total axial play between screw and rod, a dead zone in the screw's "
        "spring-damper (needs compliance) (>= 0)",
        source="0: none; a preloaded ball screw has none, a worn one or a gearbox 5-50 um "
        "at the rod (docs/plant.md, Backlash)",
    )

    def __post_init__(self) -> None:
        # finite numbers, then each field's bounds (its param() declaration)
        check_fields("EMLA", self, skip_bools=True)
        self.check_relations()  # between fields (DerivedQuantities)

    def ideal(self) -> EmlaParameters:
        """The same machine with every switchable non-ideality off."""
        return replace(
            self,
            flux_harmonics=False,
            supply_disturbance=False,
            quantize_x=False,
            measurement_noise=False,
            stiction=False,
        )


def parameter_names() -> tuple[str, ...]:
    return tuple(f.name for f in fields(EmlaParameters))
