"""The FMI cross-check tree's closed loop (docs/fmus/README.md, "FMI cross-check
artifacts"): the inputs of the plant and controller entries are the signals of the direct
closed loop (``cosim.engine.direct_loop``), so that the plant's reference reproduces that loop.

The build package writes the tree (``fmu_build.cross_check_tree``) from the loop this module
supplies; ``python build_fmu.py --cross-check`` and ``emla-cosim build --cross-check`` call
:func:`write_cross_check`.
"""

from __future__ import annotations

from pathlib import Path

from cosim.engine.direct_loop import run_direct
from emla_controller_fmu import QuinticTrajectory, parse_waypoints
from emla_spec import registry
from fmu_build.cross_check_tree import CROSS_CHECK_DIR, XC_LOAD, XC_WAYPOINTS
from fmu_build.cross_check_tree import write_cross_check as _write_tree
from fmu_src.vartable import FIXED_STEP
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import LoadProfile

__all__ = ["closed_loop_record", "write_cross_check"]

#: the channels the cross-check inputs are taken from
CHANNELS = ("time", "x_ref", "v_ref", "x", "v", "i_q", "i_d", "u_q", "u_d", "F_L")


def closed_loop_record(controller: str, n_steps: int) -> dict[str, list[float]]:
    """Signals at t_k = k * FIXED_STEP, k = 0..n_steps, of the direct closed loop
    (``cosim.engine.direct_loop.run_direct``, its default timing: the drive's one-sample
    computation delay) tracking ``XC_WAYPOINTS`` under ``XC_LOAD``.  Default parameters of
    every core (= the FMUs' start values)."""
    if controller not in registry.CONTROLLER_KEYS:
        raise ValueError(
            f"controller={controller!r}: expected one of "
            f"{', '.join(map(repr, registry.CONTROLLER_KEYS))}"
        )
    if not isinstance(n_steps, int) or isinstance(n_steps, bool) or n_steps < 1:
        raise ValueError(f"n_steps={n_steps!r}: expected a whole number of steps >= 1")
    params = registry.parameters_class(controller)(step_size=FIXED_STEP)
    ctrl = registry.core_class(controller)(params)
    traj = QuinticTrajectory(parse_waypoints(XC_WAYPOINTS))
    plant = EmlaPlant(EmlaParameters(), step_size=FIXED_STEP, x0=0.05, F_L0=0.0)
    r = run_direct(traj, ctrl, plant, LoadProfile(XC_LOAD), (n_steps + 1) * FIXED_STEP)
    return {n: r["t" if n == "time" else n].tolist() for n in CHANNELS}


def write_cross_check(fmu_dir, out_dir=CROSS_CHECK_DIR, copy_fmus: bool = True) -> list[Path]:
    """``fmu_build.cross_check_tree.write_cross_check`` with the inputs of
    :func:`closed_loop_record`: the tree of the FMUs in *fmu_dir* under *out_dir*
    (default ``cross-check/`` of the current folder), the FMUs copied in with
    *copy_fmus*.  Returns the model folders."""
    return _write_tree(fmu_dir, out_dir, closed_loop_record, copy_fmus=copy_fmus)
