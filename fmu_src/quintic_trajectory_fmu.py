"""``QuinticTrajectory`` FMU: thin pythonfmu adapter around
``emla_controller_fmu.QuinticTrajectory`` (jerk-bounded quintic reference, eqs 14-15).

The waypoints are one String parameter in the text format of
``emla_controller_fmu.planner.format_waypoints`` (``"t:x[:v[:a]]; ..."``, seconds and
metres); the default is the paper's forward / hold / back profile (330 s).  For hosts
that set only Reals the same waypoints can be given as Real parameters: a count
``n_waypoints`` and ``waypoint_t_i``, ``waypoint_x_i``, ``waypoint_v_i``,
``waypoint_a_i`` (i = 1 .. 40).  Rule: ``n_waypoints`` > 0 makes the Real form win;
0 (the default) uses the String.

Timing: no inputs.  The outputs are the reference at the FMU's current time: at
t = start time after initialization, and at t_k + h after ``doStep(t_k, h)`` (time from
the internal step counter, ``start + n * h``, ``h = 1 ms`` for a step that is a whole
number of ms, see ``vartable.internal_step``).
"""

from __future__ import annotations

import os

import fmu_src

# before the submodule imports (see fmu_src.use_bundled_packages)
fmu_src.use_bundled_packages(__file__, "emla_spec", "fmu_src", "emla_controller_fmu")

from emla_controller_fmu import QuinticTrajectory as TrajectoryCore  # noqa: E402
from emla_controller_fmu import (  # noqa: E402
    Waypoint,
    format_waypoints,
    paper_waypoints,
    parse_waypoints,
)
from fmu_src.base import CoreSlave, shown  # noqa: E402
from fmu_src.held_outputs import HeldOutputs, held_properties  # noqa: E402
from fmu_src.registration import fmi_log  # noqa: E402
from fmu_src.vartable import Var  # noqa: E402

PAPER_WAYPOINTS = format_waypoints(paper_waypoints())
#: waypoints the Real form can hold (``waypoint_t_1`` .. ``waypoint_a_40``; the paper's
#: profile has 31)
N_WAYPOINTS_MAX = 40
_WAYPOINT_FIELDS = (
    ("t", "s", "Time"),
    ("x", "m", "Position"),
    ("v", "m/s", "Velocity"),
    ("a", "m/s2", "Acceleration"),
)


def _real_form():
    """The Reals-only form of ``waypoints``, for hosts that set only Reals: a count and
    indexed Real parameters.  Rule: ``n_waypoints`` > 0 makes the Real form win (its first
    ``n_waypoints`` entries are the waypoints); 0 (the default) uses the String."""
    out = [
        Var(
            "n_waypoints",
            "parameter",
            "fixed",
            start=0.0,
            unit="1",
            min=0.0,
            max=float(N_WAYPOINTS_MAX),
            description="Number of waypoints given as Reals (waypoint_t_i, waypoint_x_i, "
            "waypoint_v_i, waypoint_a_i, i = 1..n); > 0: they are used and the String "
            "waypoints is ignored; 0: the String waypoints is used",
        )
    ]
    for i in range(1, N_WAYPOINTS_MAX + 1):
        for key, unit, what in _WAYPOINT_FIELDS:
            out.append(
                Var(
                    f"waypoint_{key}_{i}",
                    "parameter",
                    "fixed",
                    start=0.0,
                    unit=unit,
                    description=f"{what} of waypoint {i} (Real form; used when n_waypoints >= {i})",
                )
            )
    return tuple(out)


#: the outputs, in the order of ``QuinticSegments.read``'s slots
OUTPUTS = ("x_ref", "v_ref", "a_ref")

TABLE = (
    Var(
        "x_ref",
        "output",
        "continuous",
        unit="m",
        depends_on=(),
        description="Reference rod position at the current time",
    ),
    Var(
        "v_ref",
        "output",
        "continuous",
        unit="m/s",
        depends_on=(),
        description="Reference rod velocity at the current time",
    ),
    Var(
        "a_ref",
        "output",
        "continuous",
        unit="m/s2",
        depends_on=(),
        description="Reference rod acceleration at the current time",
    ),
    Var(
        "waypoints",
        "parameter",
        "fixed",
        type="String",
        start=PAPER_WAYPOINTS,
        description="Waypoints 't:x[:v[:a]]; ...' (s, m, m/s, m/s2), times strictly "
        "increasing; default: the paper's profile; ignored when n_waypoints > 0",
    ),
    # after the String form: the value references of the variables above stay
    *_real_form(),
)


class QuinticTrajectory(HeldOutputs, CoreSlave):
    """Piecewise-quintic reference x_ref, v_ref, a_ref through waypoints."""

    TABLE = TABLE
    HELD = OUTPUTS  # read on the core's typed evaluation (``_core_changed``)
    description = (
        "Jerk-bounded piecewise-quintic reference trajectory through waypoints "
        "(x_ref, v_ref, a_ref; any constant communication step)"
    )

    def _build(self):
        """The core, with this FMU's resources/emla_controller_fmu/ (and its compiled
        evaluation) on the package's path also where the package was imported before from
        another copy; logs, once per kind, which form of the evaluation it runs
        (``evaluation_kind``: compiled, or the typed file interpreted)."""
        if self.resources:
            fmu_src.use_bundled_packages(
                os.path.join(self.resources, "slave"), "emla_controller_fmu"
            )
        core = self._waypoint_core()
        kind = core.evaluation_kind
        if getattr(self, "_said_evaluation", None) != kind:
            self._said_evaluation = kind
            fmi_log(self, f"{self.instance_name}: trajectory evaluation: {kind}")
        return core

    def _waypoint_core(self):
        n = self.n_waypoints
        if n == 0:
            try:
                return TrajectoryCore(parse_waypoints(self.waypoints))
            except ValueError as exc:
                raise ValueError(f"waypoints={shown(self.waypoints)}: {exc}") from None
        if n != int(n) or not 1 <= n <= N_WAYPOINTS_MAX:
            raise ValueError(
                f"n_waypoints={n!r} must be a whole number from 0 to {N_WAYPOINTS_MAX}"
            )
        points = [
            Waypoint(*(getattr(self, f"waypoint_{key}_{i}") for key, _, _ in _WAYPOINT_FIELDS))
            for i in range(1, int(n) + 1)
        ]
        try:
            return TrajectoryCore(points)
        except ValueError as exc:
            raise ValueError(
                f"waypoints from waypoint_t_1..waypoint_a_{int(n)} (n_waypoints={n!r}): {exc}"
            ) from None

    # The outputs are the reference held by the core's typed evaluation
    # (``QuinticSegments.advance`` at each step's end, ``read`` on a repeated list): a
    # doStep is one call of the compiled evaluation, a read one call, no publishing
    # (docs/fmi-build.md, "The held outputs").
    def _core_changed(self):
        core = self._core
        self._held = None if core is None else core.segments
        self._drop_plans()
        if self._held is not None:
            self._held.advance(self._time())
        # an internal step is the evaluation's own (no frame of _step between)
        self._advance = self._step if self._held is None else self._held.advance

    def _output_value(self, k):
        return 0.0 if self._held is None else self._held.read((k,))[0]

    def _step(self, t_end):
        self._held.advance(t_end)

    def _core_snapshot(self):
        return []

    def _core_restore(self, snap):
        self._held.advance(self._time())


held_properties(QuinticTrajectory)
