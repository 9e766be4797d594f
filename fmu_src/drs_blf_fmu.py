"""``DrsBlfController`` FMU: thin pythonfmu adapter around
``emla_controller_fmu.DrsBlfController`` (paper eqs 16-21, Algorithm 2).

Parameters are generated from the fields of ``DrsBlfParameters`` (same names, the
dataclass defaults as start values, units, bounds and descriptions from their
declarations); its ``step_size`` (sample time) is the
communication step of the run (gains tuned for 1 ms; another step is logged as a Warning).

Timing: direct feedthrough (see ``fmu_src.feedthrough.FeedthroughSlave``).  The outputs read
at t_k are the command for the inputs set at t_k; ``doStep(t_k, h)`` then advances the
adaptive estimates theta_hat and the constraint-event counters with those inputs.
``theta_hat_j`` are the estimates *after* the update of step k (those the command of
step k+1 will use), as in the direct loop's record.
"""

from __future__ import annotations

import fmu_src

# before the submodule imports (see fmu_src.use_bundled_packages)
fmu_src.use_bundled_packages(__file__, "emla_spec", "fmu_src", "emla_controller_fmu")

from emla_controller_fmu import DrsBlfController as ControllerCore  # noqa: E402
from emla_controller_fmu import DrsBlfParameters  # noqa: E402
from fmu_src.controller_io import (  # noqa: E402
    DEPENDS,
    INPUT_VARS,
    NOT_PARAMETERS,
    ControllerSlave,
    command_vars,
    parameter_vars,
)
from fmu_src.vartable import Var  # noqa: E402

PARAMETERS = tuple(n for n in DrsBlfParameters.__dataclass_fields__ if n not in NOT_PARAMETERS)
# output name -> what it reads on the core after the (tentative) step
# the core's typed law holds each value (emla_controller_fmu.drs_blf_law.DrsBlfLaw)
READERS = {
    "u_q": "law.u_q",
    "u_d": "law.u_d",
    "tau_ref": "law.tau_ref",
    "i_q_ref": "law.i_q_ref",
    **{f"e_{j}": f"law.e{j}" for j in (1, 2, 3, 4)},
    **{f"theta_hat_{j}": f"law.th{j}n" for j in (1, 2, 3, 4)},
    "constraint_events": "law.totaln",
}
_E_DEPS = {1: DEPENDS["e_1"], 2: DEPENDS["tau_ref"], 3: DEPENDS["e_3"], 4: DEPENDS["e_4"]}

TABLE = (
    *INPUT_VARS,
    *command_vars(e_2_depends=DEPENDS["tau_ref"]),
    *(
        Var(
            f"theta_hat_{j}",
            "output",
            "discrete",
            unit="1",
            depends_on=_E_DEPS[j],
            description=f"Adaptive estimate theta_hat_{j} after this step's update "
            f"(used by the next command)",
        )
        for j in (1, 2, 3, 4)
    ),
    Var(
        "constraint_events",
        "output",
        "discrete",
        type="Integer",
        depends_on=tuple(v.name for v in INPUT_VARS),
        description="Number of constraint events so far: rising edges of |e_j| >= rho_j, "
        "summed over the 4 subsystems",
    ),
    *parameter_vars(DrsBlfParameters),
)


class DrsBlfController(ControllerSlave):
    """DRS-BLF position/velocity/current controller of the EMLA; sample time = the
    communication step."""

    TABLE = TABLE
    READERS = READERS
    SUBSTEPS = False  # the discrete law runs at the communication step
    description = (
        "Dual robust subsystem-based barrier-Lyapunov-function (DRS-BLF) controller of "
        "the EMLA: references + measurements -> dq voltage commands "
        "(sample time = the communication step; gains tuned for 1 ms)"
    )

    def _build(self):
        params = DrsBlfParameters(**{n: getattr(self, n) for n in PARAMETERS}, step_size=self._h)
        return self._law_core(ControllerCore, params)
