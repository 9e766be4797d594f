"""``HeldOutputs``: a ``CoreSlave`` mixin whose outputs are read where the typed code holds
them, not copied into attributes after each step (docs/fmi-build.md, "The held outputs"):
the plant's held step (``plant_model.held``) and the trajectory's held reference
(``QuinticSegments.advance``).

Stdlib + pythonfmu only: this module is bundled into every FMU.
"""

from __future__ import annotations

from functools import partial
from typing import Any

from fmu_src.slave_common import _PHASE_INITIALIZATION

__all__ = ["HeldOutputs", "held_properties"]


class HeldOutputs:
    """Outputs ``HELD`` (names, in the order of the slots of ``self._held.read``) read on
    ``self._held``, the object the subclass sets in ``_core_changed``.

    Subclasses give ``_output_value(k)`` (output ``HELD[k]`` now) and may give
    ``_held_plan(slots, names)`` (the reader of a repeated list of them; default
    ``self._held.read`` of the slots).  A plan binds the held object of the core it was
    built for: ``_drop_plans`` when the core changes."""

    HELD: tuple[str, ...] = ()
    _held: Any = None

    def _drop_plans(self) -> None:
        """Forget the read plans and the last lists read (a new core, a new held object)."""
        for plans in ("_get_plans", "_get_int_plans"):
            getattr(self, plans, {}).clear()
        self._get_vrs = self._get_reader = None
        self._int_vrs = self._int_reader = None

    def _output_value(self, k: int):  # pragma: no cover - abstract
        raise NotImplementedError

    def _held_getter(self, k: int):
        def get():
            if self._phase == _PHASE_INITIALIZATION:
                self._provisional()
            return self._output_value(k)

        return get

    def _output_getters(self) -> dict:
        return {name: self._held_getter(k) for k, name in enumerate(self.HELD)}

    def _held_plan(self, slots: tuple[int, ...], names: list[str]):
        return partial(self._held.read, slots)

    def _get_plan(self, key):
        """A list of held outputs: ``_held_plan`` of their slots; others the generic path."""
        names = {vr: v.name for vr, v in self.vars.items()}
        wanted = [names.get(vr) for vr in key]
        if not key or self._core is None or any(n not in self.HELD for n in wanted):
            return super()._get_plan(key)  # type: ignore[misc]
        return self._held_plan(tuple(self.HELD.index(n) for n in wanted), wanted)


def held_properties(cls: type) -> None:
    """The held outputs of ``cls`` as read-only attributes of its instances, as the other
    adapters' outputs are."""
    for k, name in enumerate(cls.HELD):  # type: ignore[attr-defined]
        setattr(cls, name, _held_property(name, k))


def _held_property(name: str, k: int) -> property:
    return property(lambda self: self._output_value(k), doc=f"Output {name} (read-only)")
