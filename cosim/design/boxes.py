"""The tuning's search boxes: each gain's interval, from the loop gains' sampled-data
stability limits over the gain margin and the barrier's feasibility caps (docs/tuning.md,
"Search boxes"), and the gain-margin check of a candidate.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from cosim.base.errors import TuningError
from cosim.design.catalog import design_of
from cosim.design.stability import (
    GAIN_MARGIN,
    barrier_caps,
    gain_limit,
    gains_of,
    is_stable,
    limited,
)
from emla_spec import registry
from emla_spec.registry import DEFAULT_INTERFACE, Interface
from plant_model import EmlaParameters


@dataclass(frozen=True)
class Box:
    """Search interval of one gain; Jaya works on u in [0, 1], the gain is lo..hi in it,
    geometric when ``log`` (a gain spanning decades), linear otherwise."""

    lo: float
    hi: float
    log: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and 0 < self.lo < self.hi):
            raise TuningError(
                f"search box ({self.lo!r}, {self.hi!r}) must have 0 < lo < hi, both finite"
            )

    def gain(self, u: float) -> float:
        if self.log:
            # float ** float is Any to mypy (a negative base gives a complex); hi / lo > 0
            gain: float = self.lo * (self.hi / self.lo) ** u
            return gain
        return self.lo + (self.hi - self.lo) * u

    def unit(self, g: float) -> float:
        if self.log:
            return math.log(g / self.lo) / math.log(self.hi / self.lo)
        return (g - self.lo) / (self.hi - self.lo)


#: decades below a loop gain's stability limit that its box reaches down to
BOX_DECADES = 3
#: PID gains whose tunings kept ending at the box's lower end (Kp_i: an integral-dominated
#: current loop; Ki_x: little position integral): their boxes reach this many decades down
PID_BOX_DECADES = {"Kp_i": 5, "Ki_x": 5}
#: the barrier's initial gain zeta_j theta0_j / rho_j^2 spans this share of epsilon_j's top
#: (up to the whole of it: the gain-margin check, with the barrier at the gain its
#: adaptation reaches, is what bounds it)
BARRIER_SHARE = (1e-6, 1.0)
#: beta_j (the adaptation's rate) and kappa_j (its leak: theta_j settles at
#: zeta_j phi_j^2 / (2 kappa_j)); the exact update of theta_j is stable for any value, and a
#: small kappa_j (a large settled barrier gain) is bounded by the gain-margin check, so the
#: boxes are wide: tunings on (0.01, 100) ended with kappa_1, kappa_3, kappa_4 at 0.01 and
#: beta_2, beta_4 near 100
ADAPTATION_BOX = {"beta": (0.01, 1e4), "kappa": (1e-5, 100.0)}


def default_bounds(
    controller: str,
    names: Sequence[str] | None = None,
    *,
    algorithm: str = "jacobi",
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    parameters: Mapping[str, object] | None = None,
    interface: Interface = DEFAULT_INTERFACE,
    caps: bool = True,
    extra: int = 0,
) -> dict[str, Box]:
    """Search box per gain, from the plant and the loop's timing (docs/tuning.md).

    Each loop gain (the DRS-BLF's epsilon_j, every PID gain) spans ``BOX_DECADES`` decades
    up to a top: its sampled-data stability limit divided by ``GAIN_MARGIN``, the limit
    computed (``cosim.design.stability.gain_limit``) with the other gains at the cascade design
    for this ``algorithm``; for the DRS-BLF's epsilon_1 and epsilon_2 at most the barrier's
    feasibility cap (``cosim.design.stability.barrier_caps``: an error at its bound must not
    command the next subsystem beyond its bound).  The DRS-BLF's zeta_j span the barrier's
    initial gain zeta_j theta0_j / rho_j^2 over ``BARRIER_SHARE`` of epsilon_j's top,
    beta_j and kappa_j ``ADAPTATION_BOX``; the PID's Kp_i and Ki_x reach
    ``PID_BOX_DECADES`` below their top.  All log-scaled.  ``parameters``: the
    scenario's fixed controller parameters (rho_j, theta0_j).  ``interface``: the loop the
    limits are those of (``cosim.design.stability``; the torque interface tunes no current loop).
    ``caps=False`` (``tune --relax-caps``): the DRS-BLF's epsilon_1, epsilon_2 up to their
    stability tops, without the feasibility caps (a controller without caps: no change).
    ``extra``: samples of command delay beyond the algorithm's (the scenario's
    ``extra_delay``): the limits are those of that slower loop (the design the other gains
    are held at stays the algorithm's).
    """
    spec = registry.controller(controller)
    names = names or spec.gain_names(interface)
    fixed = dict(parameters or {})
    design = {
        **gains_of(controller, fixed),
        **design_of(controller).design(plant, h, algorithm, None, interface),
    }

    def top(name: str) -> float:
        return (
            gain_limit(
                controller, design, name, plant, h, algorithm, interface=interface, extra=extra
            )
            / GAIN_MARGIN
        )

    return {
        n: Box(*lo_hi)
        for n, lo_hi in design_of(controller)
        .boxes(names, design, top, interface, **({} if caps else {"caps": False}))
        .items()
    }


def pid_boxes(
    names: Sequence[str],
    design: Mapping[str, float],
    top: Callable[[str], float],
    interface: Interface = DEFAULT_INTERFACE,
) -> dict[str, tuple[float, float]]:
    """The PID's boxes: every gain a loop gain, ``BOX_DECADES`` (``PID_BOX_DECADES``)
    decades up to its top."""
    return {n: (top(n) / 10.0 ** PID_BOX_DECADES.get(n, BOX_DECADES), top(n)) for n in names}


def drs_blf_boxes(
    names: Sequence[str],
    design: Mapping[str, float],
    top: Callable[[str], float],
    interface: Interface = DEFAULT_INTERFACE,
    caps: bool = True,
) -> dict[str, tuple[float, float]]:
    """The DRS-BLF's boxes: epsilon_j ``BOX_DECADES`` decades up to its top, at most the
    barrier's feasibility cap (``caps=False``: the top alone); zeta_j the barrier's initial
    gain over ``BARRIER_SHARE`` of epsilon_j's top; beta_j, kappa_j ``ADAPTATION_BOX``."""
    cap = barrier_caps(design, interface) if caps else {}

    def eps_top(name: str) -> float:
        return min(top(name), cap.get(name, math.inf))

    box: dict[str, tuple[float, float]] = {}
    for n in names:
        kind, _, j = n.rpartition("_")
        if kind == "epsilon":
            hi = eps_top(n)
            box[n] = (hi / 10.0**BOX_DECADES, hi)
        elif kind == "zeta":
            scale = eps_top(f"epsilon_{j}") * design[f"rho_{j}"] ** 2 / design[f"theta0_{j}"]
            box[n] = (BARRIER_SHARE[0] * scale, BARRIER_SHARE[1] * scale)
        else:
            box[n] = ADAPTATION_BOX[kind]
    return box


def margin_ok(
    controller: str,
    gains: Mapping[str, float],
    algorithm: str,
    plant: EmlaParameters | None = None,
    h: float = 1e-3,
    interface: Interface = DEFAULT_INTERFACE,
    extra: int = 0,
) -> bool:
    """True if the linearised loop stays stable with any one loop gain times GAIN_MARGIN
    (``extra``: samples of command delay beyond the algorithm's)."""
    g = gains_of(controller, gains)
    if not is_stable(controller, g, plant, h, algorithm, interface, extra):
        return False
    for n in limited(controller, interface):
        raised = {**g, n: g[n] * GAIN_MARGIN}
        if not is_stable(controller, raised, plant, h, algorithm, interface, extra):
            return False
    return True
