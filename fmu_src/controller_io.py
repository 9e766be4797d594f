"""Variables shared by the two controller FMUs (DrsBlfController, PidController).

Both read the same references and plant measurements and write the same commands, so a
master can swap one for the other without rewiring.  Stdlib only (bundled into the FMUs).
"""

from __future__ import annotations

import os

import fmu_src
from fmu_src.feedthrough import FeedthroughSlave
from fmu_src.registration import fmi_log
from fmu_src.vartable import FIXED_STEP, Var
from fmu_src.vartable import parameter_vars as _parameter_vars

INPUTS = ("x_ref", "v_ref", "x", "v", "i_q", "i_d")

INPUT_VARS = (
    Var(
        "x_ref",
        "input",
        "continuous",
        start=0.0,
        unit="m",
        description="Reference rod position x1d (QuinticTrajectory.x_ref)",
    ),
    Var(
        "v_ref",
        "input",
        "continuous",
        start=0.0,
        unit="m/s",
        description="Reference rod velocity x2d (QuinticTrajectory.v_ref)",
    ),
    Var(
        "x",
        "input",
        "continuous",
        start=0.0,
        unit="m",
        description="Measured rod position (EmlaPlant.x)",
    ),
    Var(
        "v",
        "input",
        "continuous",
        start=0.0,
        unit="m/s",
        description="Measured rod velocity (EmlaPlant.v)",
    ),
    Var(
        "i_q",
        "input",
        "continuous",
        start=0.0,
        unit="A",
        description="Measured q-axis current (EmlaPlant.i_q)",
    ),
    Var(
        "i_d",
        "input",
        "continuous",
        start=0.0,
        unit="A",
        description="Measured d-axis current (EmlaPlant.i_d)",
    ),
)

# direct-feedthrough structure of the command outputs (ModelStructure/Outputs)
_MECH = ("x_ref", "v_ref", "x", "v")
DEPENDS = {
    "u_q": (*_MECH, "i_q"),
    "u_d": ("i_d",),
    "tau_ref": _MECH,
    "i_q_ref": _MECH,
    "e_1": ("x_ref", "x"),
    "e_3": (*_MECH, "i_q"),
    "e_4": ("i_d",),
}


def command_vars(e_2_depends: tuple[str, ...]) -> tuple[Var, ...]:
    """u_q, u_d, tau_ref, i_q_ref, e_1..e_4 (errors: measured minus reference)."""

    def out(name, unit, desc, deps):
        # a sampled-data controller: the command is constant between communication points
        return Var(name, "output", "discrete", unit=unit, description=desc, depends_on=deps)

    return (
        out(
            "u_q",
            "V",
            "q-axis voltage command (EmlaPlant.u_q), within [u_q_min, u_q_max]",
            DEPENDS["u_q"],
        ),
        out(
            "u_d",
            "V",
            "d-axis voltage command (EmlaPlant.u_d), within [u_d_min, u_d_max]",
            DEPENDS["u_d"],
        ),
        out(
            "tau_ref", "N.m", "Motor torque command, within [tau_min, tau_max]", DEPENDS["tau_ref"]
        ),
        out("i_q_ref", "A", "q-axis current reference tau_ref / k_tau", DEPENDS["i_q_ref"]),
        out("e_1", "m", "Position error e1 = x - x_ref", DEPENDS["e_1"]),
        out(
            "e_2",
            "m/s",
            "Velocity error e2 (DRS-BLF: (v - v_ref) - u1; PID: v - v_ref)",
            e_2_depends,
        ),
        out("e_3", "A", "q-current error e3 = i_q - i_q_ref", DEPENDS["e_3"]),
        out("e_4", "A", "d-current error e4 = i_d (i_d reference 0)", DEPENDS["e_4"]),
    )


#: core parameter fields that are not FMU parameters: the sample time is the FMU's step
NOT_PARAMETERS = ("step_size",)


def parameter_vars(dataclass_type) -> tuple[Var, ...]:
    """One fixed Real parameter per field of *dataclass_type* but NOT_PARAMETERS (start =
    field default; unit, min, max, description from its ``emla_spec.paramspec.param``)."""
    return _parameter_vars(dataclass_type, exclude=NOT_PARAMETERS)


class ControllerSlave(FeedthroughSlave):
    """What the two controller FMUs share: their command from the six inputs, and the
    warning when they run at a sample time other than the one their gains were tuned for.
    Subclasses build their core (``_build``) and declare ``TABLE`` and ``READERS``."""

    def _step_warning(self, h):
        if h == FIXED_STEP:
            return None
        return (
            f"sample time = communicationStepSize = {h!r} s, not the {FIXED_STEP!r} s "
            "the default gains were tuned for: the control law runs at this step, "
            "check the gains"
        )

    def _command(self):
        self._core.command(self.x_ref, self.v_ref, self.x, self.v, self.i_q, self.i_d)

    def _law_core(self, make, params):
        """``make(params)``, the core of a controller with a typed law, with this FMU's
        resources/emla_controller_fmu/ (and its compiled law) on the package's path also
        where the package was imported before from another copy; logs, once per kind,
        which form of the law the core runs (``law_kind``: compiled, or the typed file
        interpreted; docs/controller.md, "The compiled law")."""
        if self.resources:
            fmu_src.use_bundled_packages(
                os.path.join(self.resources, "slave"), "emla_controller_fmu"
            )
        core = make(params)
        kind = core.law_kind
        if getattr(self, "_said_law", None) != kind:
            self._said_law = kind
            fmi_log(self, f"{self.instance_name}: controller law: {kind}")
        return core
