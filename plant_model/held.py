"""The rigid plant's state held in its typed step, for a caller that steps one plant
many times and reads its outputs between steps: the plant FMU's fast path
(``fmu_src.emla_plant_fmu``).

``held_step(plant)`` gives the plant's own step object (``fast.VoltageStep`` or
``fast.DriveStep``, a ``fast.HeldState``) loaded with the plant's state; from then on the
caller steps it with ``step.advance(u_q, u_d, F_L, tau_ref)`` (the arguments of
``EmlaPlant.step``) and reads the outputs with ``step.read(slots)``, indices into
``fast.HELD_OUTPUTS``.  The ``EmlaPlant`` is not stepped meanwhile: ``store(plant, step)``
writes the held state back into it before anything reads the plant itself (a snapshot).
The noise streams are the plant's own objects either way, so the two paths draw the same
values in the same order; ``advance`` runs the arithmetic of ``EmlaPlant.step`` (the same
``_run`` of the step module), so the results are the same to the last bit
(tests/test_held_plant.py).

Only the rigid model without links has a held step: the two-mass model steps in Python
and the links (``extra_delay``, the measurement chain) sit around the step in
``EmlaPlant.step``; there ``held_step`` returns None and the caller steps the plant.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from . import fast

if TYPE_CHECKING:
    from .plant import EmlaPlant

__all__ = ["HELD_OUTPUTS", "held_step", "store"]

HELD_OUTPUTS = fast.HELD_OUTPUTS


def held_step(plant: EmlaPlant) -> fast.HeldState | None:
    """The plant's step loaded with its state, or None (two-mass model, links)."""
    if plant._compliant or plant._linked:
        return None
    step = plant._drive if plant._torque_if else plant._vstep
    if step is None:
        return None
    step.load(
        plant.y,
        plant.n,
        [getattr(plant, name) for name in HELD_OUTPUTS],
        plant.last_substeps,
        plant.drive_limited,
    )
    if plant._torque_if:
        (uq_c, ud_c), (I_q, I_d) = plant._u_next, plant._I
        plant._drive.load_drive(uq_c, ud_c, I_q, I_d)  # type: ignore[union-attr]
    return step


def store(plant: EmlaPlant, step: fast.HeldState) -> None:
    """The plant's state, outputs and step count set from ``step``'s (a ``held_step`` of
    this plant)."""
    y, n, outputs, substeps, limited = step.state()
    plant.y = list(y)
    plant.n = int(n)
    for name, value in zip(HELD_OUTPUTS, outputs, strict=True):
        setattr(plant, name, value)
    plant.last_substeps = int(substeps)
    plant.drive_limited = int(limited)
    if plant._torque_if:
        drive: fast.DriveStep = step  # type: ignore[assignment]
        plant._u_next = (drive.uq_c, drive.ud_c)
        plant._I = (drive.I_q, drive.I_d)
