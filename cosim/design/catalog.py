"""Each controller's design, registered under its key.

A controller's design is three functions the tuner and the stability analysis call (the
controller's entry in ``emla_spec.registry`` names none of them: the registry sits below
the master and does not know its modules):

    law(g, h, k_tau, interface) -> (C, Ac, Bc)
        the law linearised around standstill (``cosim.design.stability``); numpy is
        imported only when it is called
    design(plant, h, algorithm, params, interface) -> {gain: value}
        the design values of its loop gains for the loop's timing (the tuning's start and
        the centre of its boxes)
    boxes(names, design, top, interface) -> {gain: (lo, hi)}
        the tuning's search interval per gain, ``top(name)`` being a loop gain's stability
        limit over the gain margin

The product's controllers are registered by ``cosim.design.builtin`` when the wing is
imported; a controller added later (``emla_spec.registry.register``) registers its design
here with :func:`register_design`, and every caller sees it from then on (the lookup is
made at each call, nothing copies the table).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Design:
    """The design functions of one controller (see the module docstring)."""

    law: Callable[..., Any]
    design: Callable[..., dict[str, float]]
    boxes: Callable[..., dict[str, tuple[float, float]]]

    def __post_init__(self) -> None:
        for name in ("law", "design", "boxes"):
            if not callable(getattr(self, name)):
                raise TypeError(f"Design.{name}={getattr(self, name)!r} is not callable")


_DESIGNS: dict[str, Design] = {}


def register_design(key: str, design: Design) -> Design:
    """Register the design of controller *key*; ValueError if it has one already."""
    if not isinstance(design, Design):
        raise TypeError(f"register_design({key!r}, {design!r}): expected a Design")
    if key in _DESIGNS:
        raise ValueError(f"controller {key!r} has a design registered already")
    _DESIGNS[key] = design
    return design


def unregister_design(key: str) -> None:
    """Remove the design of *key* again (nothing happens where it has none)."""
    _DESIGNS.pop(key, None)


def design_of(key: str) -> Design:
    """The design of controller *key*; KeyError naming the controllers that have one."""
    try:
        return _DESIGNS[key]
    except (KeyError, TypeError):
        raise KeyError(
            f"controller {key!r} has no design registered (known: {', '.join(_DESIGNS)}); "
            f"register it with cosim.design.catalog.register_design"
        ) from None
