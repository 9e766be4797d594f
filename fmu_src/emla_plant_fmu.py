"""``EmlaPlant`` FMU: thin pythonfmu adapter around ``plant_model.EmlaPlant``.

The interface is the variable table ``TABLE``; its parameters are generated from the
fields of ``plant_model.EmlaParameters`` (one parameter per field, same name, the
dataclass default as start value) with the units, bounds and descriptions of their
declarations (``emla_spec.paramspec.param``; FMI min/max are inclusive, the strict
conditions such as > 0, < 1 and F_static >= F_coulomb are checked by EmlaParameters at
initialization).  Physics, validation of the parameter set and sensor models are the
core's; this file only moves values between FMI variables and the core.

Timing: no direct feedthrough.  After initialization the outputs are the sensor samples
of the initial state; ``doStep(t_k, h)`` integrates [t_k, t_k + h] with u_q, u_d, F_L held
(zero-order hold) and the outputs are then the samples at t_k + h.  With the parameter
``torque_interface`` the input ``tau_ref`` (held likewise) drives the plant's servo drive,
which closes the current loop inside the step (u_q, u_d are then not read); the drive's
parameters and outputs sit after the others, so the value references of the voltage
interface's variables stay as they were.
"""

from __future__ import annotations

import fmu_src

# before the submodule imports (see fmu_src.use_bundled_packages)
fmu_src.use_bundled_packages(__file__, "emla_spec", "fmu_src", "plant_model")

import os  # noqa: E402
from dataclasses import fields  # noqa: E402
from functools import partial  # noqa: E402
from math import isfinite  # noqa: E402

from fmu_src.accessors import reader as _reader  # noqa: E402
from fmu_src.base import CoreSlave, StepError  # noqa: E402
from fmu_src.held_outputs import HeldOutputs, held_properties  # noqa: E402
from fmu_src.registration import fmi_log  # noqa: E402
from fmu_src.slave_common import _PHASE_INITIALIZATION  # noqa: E402
from fmu_src.vartable import Var, parameter_vars  # noqa: E402
from plant_model import EmlaParameters  # noqa: E402
from plant_model import EmlaPlant as PlantCore  # noqa: E402
from plant_model.held import HELD_OUTPUTS, held_step, store  # noqa: E402
from plant_model.links import whole_steps  # noqa: E402

#: the plant's parameters that are durations of whole steps (``plant_model.links``)
STEP_DURATIONS = ("extra_delay", "x_latency")

PLANT_PARAMETERS = tuple(f.name for f in fields(EmlaParameters))
OUTPUTS = ("x", "v", "i_q", "i_d", "x_true", "v_true", "tau_m", "omega_m")


#: declared operating limits: registered after the other parameters (after ``substeps``), so
#: the value references of the variables before them stay as they were
LIMITS = ("x_min", "x_max", "v_max")
#: the servo drive's parameters (torque interface): registered after LIMITS, likewise
DRIVE = (
    "torque_interface",
    "f_current",
    "current_gains_auto",
    "kp_q",
    "ki_q",
    "kp_d",
    "ki_d",
    "current_ff",
    "i_max_drive",
)
#: the drive's outputs (torque interface), after the drive's parameters
DRIVE_OUTPUTS = ("drive_u_q", "drive_u_d", "drive_i_q_ref", "drive_limited")


def _out(name, unit, desc, variability="continuous"):
    return Var(name, "output", variability, unit=unit, description=desc, depends_on=())


def _sample(name, unit, desc):
    """A sensor sample: taken at each communication point and held until the next."""
    return _out(name, unit, desc, "discrete")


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
    _sample("x", "m", "Measured rod position (quantized/noisy as configured)"),
    _sample("v", "m/s", "Measured rod velocity (noisy as configured)"),
    _sample("i_q", "A", "Measured q-axis current (noisy as configured)"),
    _sample("i_d", "A", "Measured d-axis current (noisy as configured)"),
    _out("x_true", "m", "True (noise-free) rod position"),
    _out("v_true", "m/s", "True (noise-free) rod velocity"),
    _out("tau_m", "N.m", "Motor air-gap torque"),
    _out("omega_m", "rad/s", "Motor shaft speed"),
    *parameter_vars(EmlaParameters, exclude=LIMITS + DRIVE),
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
        description="RK4 sub-steps per internal step (1 ms); 0 = adaptive from the flux-ripple "
        "phase advance and the dead-time zone (2..32 rigid, 24..32 compliant)",
    ),
    *(v for v in parameter_vars(EmlaParameters) if v.name in LIMITS),
    Var(
        "tau_ref",
        "input",
        "continuous",
        start=0.0,
        unit="N.m",
        description="Torque reference to the servo drive; read only with torque_interface "
        "(then u_q, u_d are not read)",
    ),
    *(v for v in parameter_vars(EmlaParameters) if v.name in DRIVE),
    _sample(
        "drive_u_q",
        "V",
        "Torque interface: the drive's q-axis voltage command over the "
        "step's last current-loop period (0 with the voltage interface)",
    ),
    _sample(
        "drive_u_d",
        "V",
        "Torque interface: the drive's d-axis voltage command over the "
        "step's last current-loop period (0 with the voltage interface)",
    ),
    _sample(
        "drive_i_q_ref",
        "A",
        "Torque interface: the drive's q-axis current reference "
        "tau_ref / k_tau within +-i_max_drive (0 with the voltage interface)",
    ),
    Var(
        "drive_limited",
        "output",
        "discrete",
        type="Integer",
        description="Torque "
        "interface: how many of the step's current-loop samples had their voltage command "
        "limited to U_dc/sqrt(3) (0: none)",
        depends_on=(),
    ),
    # the Reals-only form of the Integer seed (after the rest: value references stay)
    Var(
        "seed_real",
        "parameter",
        "fixed",
        start=-1.0,
        unit="1",
        min=-1.0,
        max=float(2**31 - 1),
        description="The seed as a Real, for hosts that set only Reals: >= 0 (a whole "
        "number) is used instead of the Integer seed; -1 (the default): seed is used",
    ),
)


class EmlaPlant(HeldOutputs, CoreSlave):
    """PMSM-driven electromechanical linear actuator (plant_model.EmlaPlant); internal steps
    of 1 ms (``vartable.internal_step`` for a step that is no whole number of ms)."""

    TABLE = TABLE
    HELD = HELD_OUTPUTS  # read on the core's held step, or on the core (``_core_changed``)
    description = (
        "PMSM-driven electromechanical linear actuator: dq electrics, gearbox + ball screw, "
        "friction, inverter and sensor non-idealities (internal step 1 ms, any constant "
        "communication step)"
    )

    def _build(self):
        if self.resources:
            # this FMU's resources/plant_model/ (and its compiled step) on the package's
            # path also where the slave module was imported before, from another copy
            fmu_src.use_bundled_packages(os.path.join(self.resources, "slave"), "plant_model")
        values = {name: getattr(self, name) for name in PLANT_PARAMETERS}
        seed = self.seed_real
        if seed != -1.0:  # the Real form wins
            if not (seed == int(seed) and 0 <= seed < 2**31):
                raise ValueError(
                    f"seed_real={seed!r} must be -1 (use seed) or a whole "
                    f"number from 0 to {2**31 - 1}"
                )
            values["seed"] = int(seed)
        if not self._step_is_known():
            values = self._durations_for_now(values)
        params = EmlaParameters(**values)
        substeps = None if self.substeps == 0 else self.substeps
        core = PlantCore(params, step_size=self._h, substeps=substeps, x0=self.x0, F_L0=self.F_L0)
        if getattr(self, "_said_step", None) != core.step_kind:
            # which form of the plant's step the instance runs (once, when its model is
            # first built): the compiled one of resources/plant_model/ or
            # plant_model/fast.py interpreted (docs/plant.md, "The compiled step")
            self._said_step = core.step_kind
            fmi_log(self, f"{self.instance_name}: plant step: {core.step_kind}")
        return core

    def _durations_for_now(self, values: dict) -> dict:
        """Before the first doStep: ``values`` with the delays that are not a whole number
        of the provisional 1 ms step set to 0 and their check left to the first doStep
        (``_deferred``), where the communication step is known (a 0.5 ms step takes a
        0.5 ms delay); a negative or non-finite delay is refused now, by the core."""
        out = dict(values)
        for name in STEP_DURATIONS:
            seconds = values[name]
            if not (isinstance(seconds, (int, float)) and isfinite(seconds) and seconds >= 0):
                continue  # the core refuses it, naming it
            try:
                whole_steps(name, seconds, self._h)
            except ValueError:
                out[name] = 0.0
                self._deferred = True
        return out

    # --- the outputs, read from the plant or its held step ------------------------
    # The Real outputs are the names of HELD_OUTPUTS and drive_limited; they are read on
    # the core (EmlaPlant) or, where the rigid model has no links, on the step that holds
    # its state (plant_model.held): doStep then advances that step alone (one call of the
    # compiled step, no Python object in between) and a repeated read is one call of
    # ``HeldState.read`` (docs/fmi-build.md, "The held outputs").
    def _core_changed(self):
        core = self._core
        self._held = None if core is None else held_step(core)
        self._drop_plans()

    def _output_getters(self):
        return {**super()._output_getters(), "drive_limited": self._limited_getter}

    def _output_value(self, k):
        if self._held is not None:
            return self._held.output(k)
        return 0.0 if self._core is None else getattr(self._core, HELD_OUTPUTS[k])

    def _held_plan(self, slots, names):
        if self._held is not None:
            return super()._held_plan(slots, names)
        return partial(_reader([(n, None) for n in names]), self._core)

    def _limited_getter(self):
        if self._phase == _PHASE_INITIALIZATION:
            self._provisional()
        return self._limited

    @property
    def _limited(self):
        if self._held is not None:
            return self._held.limited
        return 0 if self._core is None else int(self._core.drive_limited)

    def _get_int_plan(self, key):
        names = {vr: v.name for vr, v in self.vars.items()}
        if not key or self._core is None or any(names.get(vr) != "drive_limited" for vr in key):
            return super()._get_int_plan(key)
        return lambda: [self._limited] * len(key)

    def _step(self, t_end):
        held = self._held
        if held is not None:
            try:
                if held.advance(self.u_q, self.u_d, self.F_L, self.tau_ref):
                    return
            except (OverflowError, ZeroDivisionError):
                pass
            y, _, outs, _, _ = held.state()
            raise self._diverged(outs[4], outs[5], y[0])
        core = self._core
        try:
            core.step(self.u_q, self.u_d, self.F_L, self.tau_ref)
            if isfinite(sum(core.y)):  # one check of the whole state per step
                return
        except (ValueError, OverflowError, ZeroDivisionError) as exc:
            state = (core.x_true, core.v_true, core.i_q, core.i_d, *core.y)
            if all(isfinite(s) for s in state) and isinstance(exc, ValueError):
                raise
        raise self._diverged(core.y[2], core.y[3], core.y[0])

    def _diverged(self, x_true, v_true, i_q):
        return StepError(
            f"the plant state diverged (x_true={x_true!r} m, v_true={v_true!r} m/s, "
            f"i_q={i_q!r} A) with inputs u_q={self.u_q!r} V, u_d={self.u_d!r} V, "
            f"F_L={self.F_L!r} N, tau_ref={self.tau_ref!r} N m: beyond what the model "
            "integrates (is the load within "
            "the actuator's rating?)"
        )

    def _core_snapshot(self):
        if self._held is not None:
            store(self._core, self._held)
        return super()._core_snapshot()

    def _core_restore(self, snap):
        super()._core_restore(snap)
        self._held = held_step(self._core)


held_properties(EmlaPlant)
EmlaPlant.drive_limited = property(lambda self: self._limited, doc="Output drive_limited")  # type: ignore[attr-defined]
