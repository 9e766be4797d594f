"""Unit conversion between connected variables (FMI 2.0 UnitDefinitions, SSP 1.0).

A unit's ``BaseUnit`` says how a value in it maps to SI: ``v_SI = factor * v + offset``
with the SI base-unit exponents (kg, m, s, A, K, mol, cd, rad).  Two units convert into
each other when their exponents are equal; a value ``u`` of unit *a* is then
``(factor_a * u + offset_a - offset_b) / factor_b`` in unit *b*.  Units with the same
name are taken as the same unit; a unit named on one side only, or a unit name without a
definition, cannot be converted and is refused by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

_EXPONENTS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


class UnitMismatch(ValueError):
    """Two units that cannot be converted into each other (the message says why)."""


def _base(unit: Any) -> tuple[tuple[int, ...], float, float] | None:
    """(SI exponents, factor, offset) of an fmpy Unit, None without a BaseUnit."""
    bu = getattr(unit, "baseUnit", None)
    if bu is None:
        return None
    exps = tuple(int(getattr(bu, k, 0) or 0) for k in _EXPONENTS)
    factor = float(getattr(bu, "factor", 1.0) or 1.0)
    offset = float(getattr(bu, "offset", 0.0) or 0.0)
    if not (math.isfinite(factor) and factor != 0.0 and math.isfinite(offset)):
        raise UnitMismatch(
            f"unit {unit.name!r} has a BaseUnit factor={factor!r}, "
            f"offset={offset!r}: expected a finite non-zero factor"
        )
    return exps, factor, offset


def exponents_text(exps: Iterable[int]) -> str:
    parts = [f"{k}^{e}" if e != 1 else k for k, e in zip(_EXPONENTS, exps, strict=True) if e]
    return " ".join(parts) or "1"


def conversion(
    src: str | None, src_defs: dict[str, Any], dst: str | None, dst_defs: dict[str, Any]
) -> tuple[float, float]:
    """(a, b) with value_in_dst = a * value_in_src + b; (1.0, 0.0) for the same unit.

    ``src_defs``/``dst_defs``: {unit name: fmpy Unit} of each side.  ``UnitMismatch``
    when one side has no unit, a unit has no definition, or the dimensions differ.
    """
    if src == dst:
        return 1.0, 0.0
    if src is None or dst is None:
        raise UnitMismatch(f"unit {src!r} -> {dst!r}: only one side declares a unit")
    bases = []
    for name, defs in ((src, src_defs), (dst, dst_defs)):
        unit = defs.get(name)
        base = _base(unit) if unit is not None else None
        if base is None:
            raise UnitMismatch(
                f"unit {src!r} -> {dst!r}: {name!r} has no UnitDefinition "
                "with a BaseUnit, so it cannot be converted"
            )
        bases.append(base)
    (ea, fa, oa), (eb, fb, ob) = bases
    if ea != eb:
        raise UnitMismatch(
            f"unit {src!r} ({exponents_text(ea)}) -> {dst!r} "
            f"({exponents_text(eb)}): different dimensions"
        )
    return fa / fb, (oa - ob) / fb
