"""Tuning evaluations through the direct loop, where every component is the project's own.

A tuning evaluation runs the tuning scenario once per candidate.  When the scenario has
no component of a user's (no ``[components.<role>]``), the closed loop through the FMUs
is the direct loop of ``cosim.engine.direct_loop`` with the same cores, the same order and the
same timing, and gives the same recording to the last bit (tests/test_tuning_direct.py);
with the plant's compiled step (``fmu_build.compiled.activate``) it runs several times
faster, in either interface.  A scenario with a user's FMU tunes through the FMUs.
``cosim.tuning.tune`` checks the winning gains through the FMUs before they are written.
"""

from __future__ import annotations

from typing import Any

from cosim.engine.direct_loop import run_direct
from cosim.results.recording import Recording
from emla_spec import registry
from fmu_build.compiled import activate

#: the master's channel names of the tuning record, and the direct loop's (the commands
#: the interface connects come after the references: ``_channels``)
CHANNELS = (
    ("time", "t"),
    ("trajectory.x_ref", "x_ref"),
    ("trajectory.v_ref", "v_ref"),
    ("controller.e_1", "e_1"),
    ("controller.e_2", "e_2"),
    ("controller.e_3", "e_3"),
    ("controller.e_4", "e_4"),
    ("plant.x", "x"),
    ("plant.v", "v"),
    ("plant.i_q", "i_q"),
    ("plant.i_d", "i_d"),
    ("plant.F_L", "F_L"),
)
_ACTIVE: list = []


def _no_load(t: float) -> float:
    return 0.0


def all_ours(scn) -> bool:
    """True if every component of the scenario's closed loop is the project's own (the
    loop the direct tuning records as the master does, in either interface)."""
    return not scn.components and scn.interface in registry.INTERFACES.values()


def use_compiled_step() -> bool:
    """The plant's compiled step and the DRS-BLF's compiled law in this process (built or
    taken from the build's cache once; True if the step is there)."""
    if not _ACTIVE:
        _ACTIVE.append(activate("plant_model"))
        activate("emla_controller_fmu")
    return _ACTIVE[0]


def run(scn, controller: str, parameters: dict | None = None) -> Recording:
    """The scenario's closed loop with ``controller`` (its scenario parameters updated by
    ``parameters``) through the direct loop, as the master's recording of the tuning
    scenario names it.  ValueError for a parameter set the cores refuse,
    ``SimulationAborted`` (with the rows so far) when the plant diverges."""
    import numpy as np

    itf = scn.interface
    channels = [c for c in CHANNELS if scn.load is not None or c[0] != "plant.F_L"]
    channels[3:3] = [(f"controller.{out}", out) for out, _ in itf.commands]
    if scn.interface.drive:  # the drive's limit, for the objective's voltage term
        channels.append(("plant.drive_limited", "drive_limited"))
    # only these recorded: a channel left out is not converted at every step
    res, plant_step = loop_result(scn, controller, parameters, [c for _, c in channels])
    data = np.column_stack([res[short] for _, short in channels])
    return Recording(
        [name for name, _ in channels],
        data,
        {
            "step_size": scn.step_size,
            "algorithm": scn.algorithm,
            "interface": scn.interface.key,
            "loop": "direct",
            "plant_step": plant_step,
        },
    )


def loop_result(scn, controller: str, parameters: dict[str, Any] | None = None, channels=None):
    """(the direct loop's ``LoopResult``, the plant's step kind) of the scenario's closed
    loop with ``controller``: every channel (``channels``: those of the direct loop's
    ``CHANNELS`` only, as ``run`` records), what the sensitivity study computes the
    table's figures from (``cosim.results.metrics.compute`` takes it)."""
    from emla_controller_fmu import QuinticTrajectory, parse_waypoints
    from plant_model import EmlaPlant

    if scn.components:
        raise ValueError(
            "the direct loop runs the project's own components only; this "
            f"scenario replaces {', '.join(sorted(scn.components))}"
        )
    use_compiled_step()
    spec = registry.controller(controller)
    # the interface's switches on both, as the scenario's system sets them on the FMUs
    # (cosim.system.description.closed_loop: the switches first, a value the scenario gives wins)
    itf = spec.check_interface(scn.interface)
    # the law runs at the scenario's step, as the controller FMU runs it at its doStep's
    ctrl = spec.core_class()(
        scn.parameters_of(controller, {**(parameters or {}), "step_size": scn.step_size})
    )
    plant = EmlaPlant(
        scn.plant_parameters(**dict(itf.plant)),  # the interface's switches, the scenario's values
        x0=scn.plant.get("x0", 0.05),
        step_size=scn.step_size,
    )
    traj = QuinticTrajectory(parse_waypoints(scn.waypoint_text()))
    # no load: the plant's F_L stays at its start value 0, and the master injects nothing
    load = scn.load if scn.load is not None else _no_load
    res = run_direct(
        traj, ctrl, plant, load, scn.duration, algorithm=scn.algorithm, channels=channels
    )
    return res, plant.step_kind
