"""``DrsBlfIController`` FMU: thin pythonfmu adapter around
``emla_controller_fmu.DrsBlfIController``, the DRS-BLF law plus an integral in subsystem 2
(ours, not the paper's; docs/controller.md, "DRS-BLF-I").

Its own FMU, not a mode of ``DrsBlfController``: that FMU stays the paper's law with the
paper's parameters, so no parameter of a run named after the paper can switch the integral
on.  Same inputs, command outputs (u_q, u_d and tau_ref: a drive that closes the current
loop itself reads tau_ref) and DRS-BLF outputs; in addition the integral's torque
``tau_i`` and the parameter ``ki_2``, generated from ``DrsBlfIParameters`` like every
other parameter (units, bounds and descriptions from their declarations).

Timing: direct feedthrough (``fmu_src.feedthrough.FeedthroughSlave``), as ``DrsBlfController``;
``doStep(t_k, h)`` advances theta_hat, the event counters and tau_i with the inputs of t_k.
"""

from __future__ import annotations

import fmu_src

# before the submodule imports (see fmu_src.use_bundled_packages)
fmu_src.use_bundled_packages(__file__, "emla_spec", "fmu_src", "emla_controller_fmu")

from emla_controller_fmu import DrsBlfIController as ControllerCore  # noqa: E402
from emla_controller_fmu import DrsBlfIParameters  # noqa: E402
from fmu_src.controller_io import (  # noqa: E402
    DEPENDS,
    NOT_PARAMETERS,
    ControllerSlave,
    parameter_vars,
)
from fmu_src.drs_blf_fmu import READERS as DRS_BLF_READERS  # noqa: E402
from fmu_src.drs_blf_fmu import TABLE as DRS_BLF_TABLE  # noqa: E402
from fmu_src.vartable import Var  # noqa: E402

PARAMETERS = tuple(n for n in DrsBlfIParameters.__dataclass_fields__ if n not in NOT_PARAMETERS)
READERS = {**DRS_BLF_READERS, "tau_i": "law.tau_i_next"}

TABLE = (
    *(v for v in DRS_BLF_TABLE if v.causality != "parameter"),
    Var(
        "tau_i",
        "output",
        "discrete",
        unit="N.m",
        depends_on=DEPENDS["tau_ref"],
        description="Integral torque tau_i of subsystem 2 after this step's update (used by "
        "the next command), within [tau_min, tau_max]",
    ),
    *parameter_vars(DrsBlfIParameters),
)


class DrsBlfIController(ControllerSlave):
    """DRS-BLF-I controller of the EMLA (the DRS-BLF with an integral in subsystem 2);
    sample time = the communication step."""

    TABLE = TABLE
    READERS = READERS
    SUBSTEPS = False  # the discrete law runs at the communication step
    description = (
        "DRS-BLF-I controller of the EMLA: the DRS-BLF law plus an anti-windup integral in "
        "its velocity subsystem, which removes the static offset under a constant load "
        "(not the paper's law): references + measurements -> dq voltage and torque commands "
        "(sample time = the communication step)"
    )

    def _build(self):
        params = DrsBlfIParameters(**{n: getattr(self, n) for n in PARAMETERS}, step_size=self._h)
        return self._law_core(ControllerCore, params)
