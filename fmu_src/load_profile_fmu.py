"""``LoadProfile`` FMU: thin pythonfmu adapter around ``plant_model.load.LoadProfile``
(piecewise-linear external load force F_L(t)).

The profile is one String parameter in the format of ``plant_model.load``
(``"t:F; t:F; ..."``, seconds and newtons, positive pushes the rod inward); the default
is the paper's experiment: no load until 165 s, ramp to 25 kN by 166 s, held to 330 s.
For hosts that set only Reals the profile can be given as Real parameters: a count
``n_points`` and ``point_t_i``, ``point_F_i`` (i = 1 .. 16).  Rule: ``n_points`` > 0 makes
the Real form win; 0 (the default) uses the String.

Timing: no inputs.  The output is F_L at the FMU's current time: at t = start time after
initialization, at t_k + h after ``doStep(t_k, h)`` (time from the step counter).
"""

from __future__ import annotations

import fmu_src

# before the submodule imports (see fmu_src.use_bundled_packages)
fmu_src.use_bundled_packages(__file__, "emla_spec", "fmu_src", "plant_model")

from fmu_src.base import CoreSlave, shown  # noqa: E402
from fmu_src.vartable import Var  # noqa: E402
from plant_model.load import PAPER_LOAD  # noqa: E402
from plant_model.load import LoadProfile as LoadCore  # noqa: E402

#: profile points the Real form can hold (``point_t_1`` .. ``point_F_16``)
N_POINTS_MAX = 16

TABLE = (
    Var(
        "F_L",
        "output",
        "continuous",
        unit="N",
        depends_on=(),
        description="Load force at the current time (EmlaPlant.F_L); positive pushes the "
        "rod inward",
    ),
    Var(
        "profile",
        "parameter",
        "fixed",
        type="String",
        start=PAPER_LOAD,
        description="Piecewise-linear force profile 't:F; ...' (s, N), times strictly "
        "increasing, held before the first and after the last point; default: "
        "the paper's 25 kN load from 166 s; ignored when n_points > 0",
    ),
    # the Reals-only form, after the String form (the value references above stay)
    Var(
        "n_points",
        "parameter",
        "fixed",
        start=0.0,
        unit="1",
        min=0.0,
        max=float(N_POINTS_MAX),
        description="Number of profile points given as Reals (point_t_i, point_F_i, i = "
        "1..n); > 0: they are used and the String profile is ignored; 0: the String "
        "profile is used",
    ),
    *(
        Var(
            f"point_{key}_{i}",
            "parameter",
            "fixed",
            start=0.0,
            unit=unit,
            description=f"{what} of profile point {i} (Real form; used when n_points >= {i})",
        )
        for i in range(1, N_POINTS_MAX + 1)
        for key, unit, what in (("t", "s", "Time"), ("F", "N", "Force"))
    ),
)


class LoadProfile(CoreSlave):
    """External load force F_L(t), piecewise linear."""

    TABLE = TABLE
    description = (
        "Piecewise-linear external load force F_L(t) on the actuator rod (any constant "
        "communication step)"
    )

    def _build(self):
        n = self.n_points
        if n == 0:
            try:
                return LoadCore(self.profile)
            except ValueError as exc:
                raise ValueError(f"profile={shown(self.profile)}: {exc}") from None
        if n != int(n) or not 1 <= n <= N_POINTS_MAX:
            raise ValueError(f"n_points={n!r} must be a whole number from 0 to {N_POINTS_MAX}")
        points = [
            (getattr(self, f"point_t_{i}"), getattr(self, f"point_F_{i}"))
            for i in range(1, int(n) + 1)
        ]
        try:
            return LoadCore(points)
        except ValueError as exc:
            raise ValueError(
                f"profile from point_t_1..point_F_{int(n)} (n_points={n!r}): {exc}"
            ) from None

    def _step(self, t_end):
        pass  # stateless: _publish evaluates at the new time

    def _publish(self):
        self.F_L = self._core(self._time())

    def _core_snapshot(self):
        return []

    def _core_restore(self, snap):
        pass
