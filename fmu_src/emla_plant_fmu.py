"""``EmlaPlant`` FMU: thin pythonfmu adapter around ``plant_model.EmlaPlant``.

The interface is the variable table ``TABLE``; its parameters are generated from the
fields of ``plant_model.EmlaParameters`` (one parameter per field, same name, the
dataclass default as start value) with the units, bounds and descriptions of
``PARAMETER_META``.  Physics, validation of the parameter set and sensor models are the
core's; this file only moves values between FMI variables and the core.

Timing: no direct feedthrough.  After initialization the outputs are the sensor samples
of the initial state; ``doStep(t_k, h)`` integrates [t_k, t_k + h] with u_q, u_d, F_L held
(zero-order hold) and the outputs are then the samples at t_k + h.
"""

from __future__ import annotations

import fmu_src

# before the submodule imports (see fmu_src.use_bundled_packages)
fmu_src.use_bundled_packages(__file__, "fmu_src", "plant_model")

from dataclasses import fields  # noqa: E402
from math import isfinite  # noqa: E402

from fmu_src.base import CoreSlave, StepError  # noqa: E402
from fmu_src.vartable import FIXED_STEP, Var  # noqa: E402
from plant_model import EmlaParameters  # noqa: E402
from plant_model import EmlaPlant as PlantCore  # noqa: E402

# name -> (unit, min, max, description); min/max are FMI bounds (inclusive), the strict
# conditions (> 0, < 1, F_static >= F_coulomb) are checked by EmlaParameters at init.
PARAMETER_META: dict[str, tuple] = {
    "p": (None, 1, 50, "Motor pole pairs (> 0)"),
    "psi_pm": ("Wb", 0.0, None, "Permanent-magnet flux linkage, amplitude-invariant dq (> 0)"),
    "R_s": ("Ohm", 0.0, None, "Stator resistance per phase (> 0)"),
    "L_d": ("H", 0.0, None, "d-axis inductance (> 0)"),
    "L_q": ("H", 0.0, None, "q-axis inductance (> 0)"),
    "J_m": ("kg.m2", 0.0, None, "Rotor inertia (> 0)"),
    "B_m": ("N.m.s/rad", 0.0, None, "Motor viscous friction coefficient (>= 0)"),
    "n_gear": ("1", 0.0, None, "Gearbox ratio, motor turns per screw turn (> 0)"),
    "lead": ("m", 0.0, None, "Ball-screw lead, rod travel per screw revolution (> 0)"),
    "eta_drive": ("1", 0.0, 1.0, "Transmission efficiency when the motor drives the load (0, 1]"),
    "eta_back": (
        "1",
        0.0,
        1.0,
        "Transmission efficiency when the load back-drives the motor (0, 1]",
    ),
    "J_g": ("kg.m2", 0.0, None, "Gearbox + screw inertia reflected to the motor shaft (> 0)"),
    "M_rod": ("kg", 0.0, None, "Moving rod + nut mass (> 0)"),
    "F_coulomb": ("N", 0.0, None, "Rod-side Coulomb friction force (>= 0)"),
    "F_static": ("N", 0.0, None, "Rod-side breakaway (Stribeck peak) force (>= F_coulomb)"),
    "v_stribeck": ("m/s", 0.0, None, "Stribeck velocity (> 0)"),
    "b_visc": ("N.s/m", 0.0, None, "Rod-side viscous friction coefficient (>= 0)"),
    "v_smooth": (
        "m/s",
        0.0,
        None,
        "Velocity scale of the smooth friction sign tanh(v/v_smooth) (> 0)",
    ),
    "k_env": ("N/m", 0.0, None, "Environment stiffness acting on the rod (paper eq 2) (>= 0)"),
    "compliance": (
        None,
        None,
        None,
        "Two-mass model with screw stiffness k_screw and damping d_screw",
    ),
    "k_screw": ("N/m", 0.0, None, "Axial stiffness of screw, nut and bearings (> 0)"),
    "d_screw": ("N.s/m", 0.0, None, "Damping of the screw compliance (>= 0)"),
    "U_dc": ("V", 0.0, None, "DC-link voltage; the inverter limits |u_dq| to U_dc/sqrt(3) (> 0)"),
    "flux_harmonics": (
        None,
        None,
        None,
        "Non-ideality switch: 6th/12th flux harmonics (torque ripple)",
    ),
    "ripple_6": ("1", 0.0, 1.0, "Relative amplitude of the 6th flux harmonic (>= 0)"),
    "ripple_12": ("1", 0.0, 1.0, "Relative amplitude of the 12th flux harmonic (>= 0)"),
    "supply_disturbance": (
        None,
        None,
        None,
        "Non-ideality switch: DC-link ripple, inverter voltage noise and dead time",
    ),
    "dc_ripple": ("1", 0.0, 1.0, "Relative DC-link voltage ripple amplitude [0, 1)"),
    "dc_ripple_freq": ("Hz", 0.0, None, "DC-link ripple frequency (>= 0)"),
    "u_noise": (
        "V",
        0.0,
        None,
        "Inverter voltage disturbance, standard deviation per axis and 1 ms step",
    ),
    "u_deadtime": ("V", 0.0, None, "Dead-time voltage error amplitude (>= 0)"),
    "i_deadtime": ("A", 0.0, None, "Current scale smoothing the dead-time error sign (>= 0)"),
    "quantize_x": (None, None, None, "Non-ideality switch: position sensor quantization"),
    "x_range": ("m", 0.0, None, "Position sensor range (> 0)"),
    "x_bits": (None, 1, 32, "Position sensor resolution in bits over x_range"),
    "measurement_noise": (
        None,
        None,
        None,
        "Non-ideality switch: velocity, current (and position) sensor noise",
    ),
    "x_noise": ("m", 0.0, None, "Position measurement noise standard deviation (>= 0)"),
    "v_noise": ("m/s", 0.0, None, "Velocity measurement noise standard deviation (>= 0)"),
    "i_noise": ("A", 0.0, None, "Current measurement noise standard deviation (>= 0)"),
    "seed": (None, None, None, "Seed of the inverter-noise and sensor-noise random streams"),
    "x_min": ("m", None, None, "Stroke: lowest rod position the actuator can reach"),
    "x_max": ("m", None, None, "Stroke: highest rod position the actuator can reach (> x_min)"),
    "v_max": ("m/s", 0.0, None, "Speed limit of the rod (no-load speed of the motor) (> 0)"),
}

_FMI_TYPE = {bool: "Boolean", int: "Integer", float: "Real"}


#: declared operating limits: registered after the other parameters (after ``substeps``), so
#: the value references of the variables before them stay as they were
LIMITS = ("x_min", "x_max", "v_max")


def _parameter_vars(limits: bool = False) -> tuple[Var, ...]:
    out = []
    names = [f.name for f in fields(EmlaParameters)]
    missing = sorted(set(names) - set(PARAMETER_META))
    extra = sorted(set(PARAMETER_META) - set(names))
    if missing or extra:  # keeps the table in step with the dataclass
        raise ValueError(f"PARAMETER_META out of date: missing {missing}, unknown {extra}")
    for f in fields(EmlaParameters):
        if (f.name in LIMITS) != limits:
            continue
        unit, lo, hi, desc = PARAMETER_META[f.name]
        out.append(
            Var(
                f.name,
                "parameter",
                "fixed",
                type=_FMI_TYPE[type(f.default)],
                start=f.default,
                unit=unit,
                min=lo,
                max=hi,
                description=desc,
            )
        )
    return tuple(out)


PLANT_PARAMETERS = tuple(f.name for f in fields(EmlaParameters))
OUTPUTS = ("x", "v", "i_q", "i_d", "x_true", "v_true", "tau_m", "omega_m")


def _out(name, unit, desc):
    return Var(name, "output", "continuous", unit=unit, description=desc, depends_on=())


TABLE = (
    Var(
        "u_q",
        "input",
        "continuous",
        start=0.0,
        unit="V",
        description="q-axis voltage command to the inverter",
    ),
    Var(
        "u_d",
        "input",
        "continuous",
        start=0.0,
        unit="V",
        description="d-axis voltage command to the inverter",
    ),
    Var(
        "F_L",
        "input",
        "continuous",
        start=0.0,
        unit="N",
        description="External load force on the rod; positive pushes the rod inward "
        "(opposes positive x)",
    ),
    _out("x", "m", "Measured rod position (quantized/noisy as configured)"),
    _out("v", "m/s", "Measured rod velocity (noisy as configured)"),
    _out("i_q", "A", "Measured q-axis current (noisy as configured)"),
    _out("i_d", "A", "Measured d-axis current (noisy as configured)"),
    _out("x_true", "m", "True (noise-free) rod position"),
    _out("v_true", "m/s", "True (noise-free) rod velocity"),
    _out("tau_m", "N.m", "Motor air-gap torque"),
    _out("omega_m", "rad/s", "Motor shaft speed"),
    *_parameter_vars(),
    Var(
        "x0",
        "parameter",
        "fixed",
        start=0.05,
        unit="m",
        description="Initial rod position (the plant starts at rest)",
    ),
    Var(
        "F_L0",
        "parameter",
        "fixed",
        start=0.0,
        unit="N",
        description="Load force the screw is pre-loaded with at the start (compliant model only)",
    ),
    Var(
        "substeps",
        "parameter",
        "fixed",
        type="Integer",
        start=0,
        min=0,
        max=1000,
        description="RK4 sub-steps per 1 ms step; 0 = adaptive from the flux-ripple "
        "phase advance and the dead-time zone (2..32 rigid, 24..32 compliant)",
    ),
    *_parameter_vars(limits=True),
)


class EmlaPlant(CoreSlave):
    """PMSM-driven electromechanical linear actuator (plant_model.EmlaPlant), 1 ms steps."""

    TABLE = TABLE
    description = (
        "PMSM-driven electromechanical linear actuator: dq electrics, gearbox + ball screw, "
        "friction, inverter and sensor non-idealities (fixed step 1 ms)"
    )

    def _build(self):
        params = EmlaParameters(**{name: getattr(self, name) for name in PLANT_PARAMETERS})
        substeps = None if self.substeps == 0 else self.substeps
        return PlantCore(
            params, step_size=FIXED_STEP, substeps=substeps, x0=self.x0, F_L0=self.F_L0
        )

    def _step(self, t_end):
        core = self._core
        try:
            core.step(self.u_q, self.u_d, self.F_L)
            if isfinite(sum(core.y)):  # one check of the whole state per step
                return
        except (ValueError, OverflowError, ZeroDivisionError) as exc:
            state = (core.x_true, core.v_true, core.i_q, core.i_d, *core.y)
            if all(isfinite(s) for s in state) and isinstance(exc, ValueError):
                raise
        raise StepError(
            f"the plant state diverged (x_true={core.y[2]!r} m, v_true={core.y[3]!r} m/s, "
            f"i_q={core.y[0]!r} A) with inputs u_q={self.u_q!r} V, u_d={self.u_d!r} V, "
            f"F_L={self.F_L!r} N: beyond what the model integrates (is the load within "
            "the actuator's rating?)"
        )

    def _publish(self):
        core = self._core
        self.x = core.x
        self.v = core.v
        self.i_q = core.i_q
        self.i_d = core.i_d
        self.x_true = core.x_true
        self.v_true = core.v_true
        self.tau_m = core.tau_m
        self.omega_m = core.omega_m
