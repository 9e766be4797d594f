"""Parameters written once: unit, bounds, description and source as dataclass field
metadata.

The parameter dataclasses of the cores (``plant_model.EmlaParameters``,
``emla_controller_fmu.DrsBlfParameters`` and ``PidParameters``) declare each field with
:func:`param`.  From that one declaration come

* the validation in their ``__post_init__`` (:func:`check_fields`),
* the FMU parameters (``fmu_src.controller_io.parameter_vars``, the plant FMU's table):
  unit, FMI ``min``/``max``, description, the default as start value,
* the parameter tables of docs/parameters.md (``tools/gen_fmu_docs.py``).

Standard library only: this module runs inside every FMU.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import Field, field, fields, replace
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

if TYPE_CHECKING:
    from typing import Protocol

    class DataclassInstance(Protocol):
        """An instance (or, as ``type[...]``, a class) made by ``@dataclass``: what
        ``dataclasses.fields`` takes (typeshed's ``_typeshed.DataclassInstance``, which is
        no module at run time)."""

        __dataclass_fields__: ClassVar[dict[str, Field[Any]]]


__all__ = [
    "BOUNDS",
    "ParameterSet",
    "check_fields",
    "check_finite_fields",
    "check_order",
    "metadata",
    "param",
]

#: "not given" for param's min/max (None is a value there: no bound)
_ABSENT: Any = object()


def _gt0(v: float) -> bool:
    return v > 0


def _ge0(v: float) -> bool:
    return v >= 0


def _le1(v: float) -> bool:
    return v <= 1.0


def _lt1(v: float) -> bool:
    return v < 1.0


def _open01(v: float) -> bool:
    return 0.0 < v < 1.0


def _positive_int(v: float) -> bool:
    return v == int(v) and v >= 1


def _int_1_32(v: float) -> bool:
    return v == int(v) and 1 <= v <= 32


def _int_0_1(v: float) -> bool:
    return v in (0, 1)


#: one check of a bound: (condition on the value, what the error says when it fails)
Rule = tuple[Callable[[float], bool], str]
_T = TypeVar("_T")
_P = TypeVar("_P", bound="ParameterSet")


#: the smallest double > 0 and the largest double < 1: FMI ``min``/``max`` are inclusive,
#: so a strict bound is declared as the nearest double inside it
SMALLEST_POSITIVE = math.ulp(0.0)  # 5e-324
LARGEST_BELOW_ONE = math.nextafter(1.0, 0.0)  # 0.9999999999999999

#: bounds of a parameter -> ((condition, what the error says), ...) checked in order, and
#: the FMI (min, max) it implies.  Convention: FMI bounds are inclusive, and [min, max]
#: is exactly the set of finite values the validation accepts: "> 0" declares
#: min=5e-324 (the smallest positive double), "< 1" max=0.9999999999999999, so a host
#: that respects min/max never sends a value the FMU refuses, and 0 is not declared valid
BOUNDS: dict[str | None, tuple[tuple[Rule, ...], tuple[float | None, float | None]]] = {
    None: ((), (None, None)),
    "> 0": (((_gt0, "must be > 0"),), (SMALLEST_POSITIVE, None)),
    ">= 0": (((_ge0, "must be >= 0"),), (0.0, None)),
    "(0, 1]": (((_gt0, "must be > 0"), (_le1, "must be in (0, 1]")), (SMALLEST_POSITIVE, 1.0)),
    "[0, 1)": (((_ge0, "must be >= 0"), (_lt1, "must be < 1")), (0.0, LARGEST_BELOW_ONE)),
    "(0, 1)": (((_open01, "must be in (0, 1)"),), (SMALLEST_POSITIVE, LARGEST_BELOW_ONE)),
    # a gain that is >= 0 like the others and, being proportional, also > 0
    ">= 0, > 0": (((_ge0, "must be >= 0"), (_gt0, "must be > 0")), (SMALLEST_POSITIVE, None)),
    "integer >= 1": (
        ((_gt0, "must be > 0"), (_positive_int, "must be a positive integer")),
        (1, None),
    ),
    "integer in 1..32": (((_int_1_32, "must be an integer in 1..32"),), (1, 32)),
    "0 or 1": (((_int_0_1, "must be 0 or 1"),), (0, 1)),
}


def param(
    default: _T,
    *,
    description: str,
    unit: str | None = None,
    bounds: str | None = None,
    source: str = "",
    min: float | None = _ABSENT,
    max: float | None = _ABSENT,
) -> _T:
    """A dataclass field with its specification as metadata.

    description: the FMU variable's description (verbatim); unit: its FMI unit (None for
    Boolean/Integer and unitless switches); bounds: a key of :data:`BOUNDS` (None: any
    finite value); min/max: FMI bounds when they differ from what *bounds* implies;
    source: where the default comes from (docs/parameters.md).
    """
    if bounds not in BOUNDS:
        raise ValueError(f"bounds {bounds!r} not in {sorted(k for k in BOUNDS if k)}")
    lo, hi = BOUNDS[bounds][1]
    return field(
        default=default,
        metadata={
            "unit": unit,
            "bounds": bounds,
            "min": lo if min is _ABSENT else min,
            "max": hi if max is _ABSENT else max,
            "description": description,
            "source": source,
        },
    )


def metadata(dataclass_type: type[DataclassInstance], name: str) -> dict[str, Any]:
    """The specification of field *name* (KeyError if it was not declared with param)."""
    for f in fields(dataclass_type):
        if f.name == name:
            if "description" not in f.metadata:
                raise KeyError(f"{dataclass_type.__name__}.{name} has no param() metadata")
            return dict(f.metadata)
    raise KeyError(f"{dataclass_type.__name__} has no field {name!r}")


def check_finite_fields(owner: str, obj: DataclassInstance, *, skip_bools: bool = False) -> None:
    """ValueError ``<owner> parameter <name>=<value> must be a finite number`` for the
    first field that is not a finite number; with *skip_bools* bool values (switches) are
    skipped, otherwise refused."""
    for f in fields(obj):
        val = getattr(obj, f.name)
        if skip_bools and isinstance(val, bool):
            continue
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val):
            raise ValueError(f"{owner} parameter {f.name}={val!r} must be a finite number")


def check_fields(owner: str, obj: DataclassInstance, *, skip_bools: bool = False) -> None:
    """Finite numbers (:func:`check_finite_fields`), then each field's bounds and its
    declared min/max in field order: ValueError ``<owner> parameter <name>=<value> <what
    the bounds say>``."""
    check_finite_fields(owner, obj, skip_bools=skip_bools)
    for f in fields(obj):
        rules, _ = BOUNDS[f.metadata.get("bounds")]
        val = getattr(obj, f.name)
        for ok, says in rules:
            if not ok(val):
                raise ValueError(f"{owner} parameter {f.name}={val!r} {says}")
        # a declared FMI min/max beyond what the bounds imply is checked too: the FMU's
        # [min, max] is exactly what is accepted
        lo, hi = f.metadata.get("min"), f.metadata.get("max")
        if isinstance(val, bool):
            continue
        if lo is not None and val < lo:
            raise ValueError(f"{owner} parameter {f.name}={val!r} must be >= {lo!r}")
        if hi is not None and val > hi:
            raise ValueError(f"{owner} parameter {f.name}={val!r} must be <= {hi!r}")


def check_order(owner: str, lo_name: str, lo: float, hi_name: str, hi: float) -> None:
    """ValueError unless lo < hi (a pair of limits, each already checked finite)."""
    if not hi > lo:
        raise ValueError(
            f"{owner} limits inverted or empty: {hi_name}={hi!r} must be greater "
            f"than {lo_name}={lo!r}"
        )


class ParameterSet:
    """Mixin of the frozen parameter dataclasses (the plant's, the controllers'): copies
    with some fields changed.  Subclasses set ``_OWNER``, the name in messages."""

    _OWNER = "parameter set"
    #: set on each subclass by the dataclass decorator (declared here for the type checker)
    __dataclass_fields__: ClassVar[dict[str, Field[Any]]]

    def with_(self: _P, **changes: Any) -> _P:
        """A copy with some fields changed; unknown names raise ValueError."""
        known = {f.name for f in fields(self)}
        for name in changes:
            if name not in known:
                raise ValueError(f"unknown {self._OWNER} parameter {name!r}")
        return replace(self, **changes)
