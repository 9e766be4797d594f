"""Variable tables for the project's pythonfmu FMUs.

This module is bundled *inside* every FMU (``resources/fmu_src/vartable.py``),
so it is pure Python, depends on the standard library only and is cheap to
import (``pythonfmu`` is imported by ``fmu_src.registration``).

A *table* is a sequence of :class:`Var`.  It is the single source of truth for
an FMU interface: the slave registers it with ``fmu_src.registration.register_table``,
and
``build_fmu.py`` uses the same table to post-process ``modelDescription.xml``
(units, min/max, descriptions, ModelStructure).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, fields

__all__ = [
    "CAUSALITIES",
    "FIXED_STEP",
    "TYPES",
    "UNITS",
    "VARIABILITIES",
    "TableError",
    "Var",
    "check_table",
    "effective_initial",
    "internal_step",
    "parameter_vars",
    "validate_table",
]

#: Internal (and default communication) step of the project FMUs [s]: the step the
#: plant's sub-step rules and the controllers' gains were made for.
FIXED_STEP = 0.001


def internal_step(step_size: float, base: float = FIXED_STEP) -> tuple[int, float]:
    """``(m, h)``: a communication step ``step_size`` covered by ``m`` internal steps of
    ``h``.  A whole number of ``base`` steps (to 1e-6 of a step) gives ``h = base``
    exactly; any other step ``m = ceil(step_size / base)`` equal steps ``h <= base``."""
    ratio = step_size / base
    m = round(ratio)
    if m >= 1 and abs(ratio - m) <= 1e-6:
        return m, base
    m = max(1, math.ceil(ratio))
    return m, step_size / m


CAUSALITIES = ("input", "output", "parameter", "local")
VARIABILITIES = ("continuous", "discrete", "fixed", "tunable", "constant")
TYPES = ("Real", "Integer", "Boolean", "String")
INITIALS = ("exact", "approx", "calculated")

_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def _u(**exp: int) -> dict[str, int]:
    bad = set(exp) - set(_BASE)
    if bad:  # pragma: no cover - guards the literal table below
        raise ValueError(f"unknown SI base unit(s) {sorted(bad)}")
    return {k: exp[k] for k in _BASE if exp.get(k)}


#: SI unit definitions as FMI 2.0 ``BaseUnit`` exponents (factor 1, offset 0).
#: ``'1'`` is the dimensionless unit (empty BaseUnit).
UNITS: dict[str, dict[str, int]] = {
    "1": _u(),
    "m": _u(m=1),
    "m/s": _u(m=1, s=-1),
    "m/s2": _u(m=1, s=-2),
    "m/s3": _u(m=1, s=-3),
    "s": _u(s=1),
    "Hz": _u(s=-1),
    "1/s": _u(s=-1),
    "kg": _u(kg=1),
    "kg.m2": _u(kg=1, m=2),
    "K": _u(K=1),
    "rad": _u(rad=1),
    "rad/s": _u(rad=1, s=-1),
    "rad/s2": _u(rad=1, s=-2),
    "A": _u(A=1),
    "A/s": _u(A=1, s=-1),
    "V": _u(kg=1, m=2, s=-3, A=-1),
    "V/s": _u(kg=1, m=2, s=-4, A=-1),
    "Ohm": _u(kg=1, m=2, s=-3, A=-2),
    "Ohm/s": _u(kg=1, m=2, s=-4, A=-2),
    "H": _u(kg=1, m=2, s=-2, A=-2),
    "Wb": _u(kg=1, m=2, s=-2, A=-1),
    "V.s/rad": _u(kg=1, m=2, s=-2, A=-1, rad=-1),
    "V.s/m": _u(kg=1, m=1, s=-2, A=-1),
    "N": _u(kg=1, m=1, s=-2),
    "N/A": _u(kg=1, m=1, s=-2, A=-1),
    "N/m": _u(kg=1, s=-2),
    "N/s": _u(kg=1, m=1, s=-3),
    "N.s": _u(kg=1, m=1, s=-1),
    "N.s/m": _u(kg=1, s=-1),
    "N.m": _u(kg=1, m=2, s=-2),
    "N.m/A": _u(kg=1, m=2, s=-2, A=-1),
    "N.m.s/rad": _u(kg=1, m=2, s=-1, rad=-1),
    # units of the DRS-BLF gains (emla_controller_fmu.drs_blf._GAIN_UNIT)
    "m2/s": _u(m=2, s=-1),
    "N.m2/s": _u(kg=1, m=3, s=-3),
    "1/(kg.m)": _u(kg=-1, m=-1),
    "A/(V.s)": _u(kg=-1, m=-2, s=2, A=2),
    "W": _u(kg=1, m=2, s=-3),
    "J": _u(kg=1, m=2, s=-2),
}

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_PY_TYPES = {"Real": (float, int), "Integer": (int,), "Boolean": (bool,), "String": (str,)}


class TableError(ValueError):
    """A variable table violates the rules of :func:`validate_table`."""


@dataclass(frozen=True)
class Var:
    """One FMI 2.0 scalar variable.

    ``depends_on`` lists the *input* names an output depends on directly
    (``ModelStructure/Outputs``; ``()`` = no direct feedthrough, ``None`` =
    unknown, i.e. depends on all).  ``initial_depends_on`` is the same for
    ``InitialUnknowns`` (may name inputs and parameters).  ``initial`` is
    derived by :func:`effective_initial` when ``None``.
    """

    name: str
    causality: str
    variability: str
    type: str = "Real"
    start: float | int | bool | str | None = None
    unit: str | None = None
    min: float | int | None = None
    max: float | int | None = None
    description: str = ""
    initial: str | None = None
    depends_on: tuple[str, ...] | None = None
    initial_depends_on: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        # Normalise list-valued dependencies so the dataclass stays hashable.
        for field in ("depends_on", "initial_depends_on"):
            value = getattr(self, field)
            if value is not None and not isinstance(value, tuple):
                object.__setattr__(self, field, tuple(value))
        problems = _var_problems(self)
        if problems:
            raise TableError(f"Var {self.name!r}: " + "; ".join(problems))


def effective_initial(v: Var) -> str | None:
    """The FMI 2.0 ``initial`` of *v* (``None`` where FMI forbids the attribute)."""
    if v.initial is not None:
        return v.initial
    if v.causality == "input":
        return None
    if v.causality == "parameter" or v.variability == "constant":
        return "exact"
    if v.start is None:
        return "calculated"
    # FMI 2.0 case B (local fixed/tunable) only allows approx/calculated
    return "approx" if v.variability in ("fixed", "tunable") else "exact"


def _var_problems(v: Var) -> list[str]:
    p: list[str] = []
    if not isinstance(v.name, str) or not _NAME_RE.match(v.name):
        p.append("name must be a dotted Python identifier")
    if v.causality not in CAUSALITIES:
        p.append(f"causality {v.causality!r} not in {CAUSALITIES}")
    if v.variability not in VARIABILITIES:
        p.append(f"variability {v.variability!r} not in {VARIABILITIES}")
    if v.type not in TYPES:
        p.append(f"type {v.type!r} not in {TYPES}")
        return p
    if v.initial is not None and v.initial not in INITIALS:
        p.append(f"initial {v.initial!r} not in {INITIALS}")
    if not isinstance(v.description, str) or not v.description.strip():
        p.append("description must be non-empty")
    # FMI 2.0 causality/variability combinations (table in section 2.2.7)
    if v.variability == "continuous" and v.type != "Real":
        p.append("only Real variables can be continuous")
    if v.causality == "parameter" and v.variability not in ("fixed", "tunable"):
        p.append("a parameter must be fixed or tunable")
    if v.causality in ("input", "output") and v.variability in ("fixed", "tunable"):
        p.append(f"an {v.causality} cannot be {v.variability}")
    if v.causality == "input" and v.variability == "constant":
        p.append("an input cannot be constant")
    valid_kind = v.causality in CAUSALITIES and v.variability in VARIABILITIES
    init = effective_initial(v) if valid_kind else None
    if v.causality == "input" and v.initial is not None:
        p.append("an input must not have an initial attribute")
    if v.causality == "parameter" and init not in (None, "exact"):
        p.append("a parameter must have initial='exact'")
    if v.variability == "constant" and init not in (None, "exact"):
        p.append("a constant must have initial='exact'")
    if v.causality == "local" and v.variability in ("fixed", "tunable") and init == "exact":
        p.append("a fixed/tunable local cannot have initial='exact'")
    needs_start = v.causality in ("input", "parameter") or init in ("exact", "approx")
    if needs_start and v.start is None:
        p.append("a start value is required")
    if init == "calculated" and v.start is not None:
        p.append("initial='calculated' forbids a start value")
    # types of start / min / max
    if v.start is not None:
        ok = isinstance(v.start, _PY_TYPES[v.type])
        if v.type in ("Real", "Integer") and isinstance(v.start, bool):
            ok = False
        if not ok:
            p.append(f"start {v.start!r} is not a {v.type}")
    if v.unit is not None:
        if v.type != "Real":
            p.append("only Real variables carry a unit")
        elif v.unit not in UNITS:
            p.append(f"unit {v.unit!r} unknown (see vartable.UNITS)")
    for bound in ("min", "max"):
        b = getattr(v, bound)
        if b is None:
            continue
        if v.type not in ("Real", "Integer"):
            p.append(f"{bound} only applies to Real/Integer")
        elif isinstance(b, bool) or not isinstance(b, (int, float)) or math.isnan(b):
            p.append(f"{bound} {b!r} is not a number")
    if not p:
        lo = -math.inf if v.min is None else v.min
        hi = math.inf if v.max is None else v.max
        if lo > hi:
            p.append(f"min {v.min} > max {v.max}")
        elif v.start is not None and v.type in ("Real", "Integer"):
            # (no problem so far: the start value is a number, checked above)
            if not (lo <= v.start <= hi):  # type: ignore[operator]
                p.append(f"start {v.start} outside [{v.min}, {v.max}]")
    for field in ("depends_on", "initial_depends_on"):
        deps = getattr(v, field)
        if deps is not None and not all(isinstance(d, str) for d in deps):
            p.append(f"{field} must be a sequence of variable names")
    if v.depends_on is not None and v.causality != "output":
        p.append("depends_on only applies to outputs")
    return p


def validate_table(table: Iterable[Var]) -> list[str]:
    """Return a list of human-readable problems (empty if the table is valid)."""
    problems: list[str] = []
    seen: dict[str, Var] = {}
    table = list(table)
    for v in table:
        if not isinstance(v, Var):
            problems.append(f"{v!r} is not a Var")
            continue
        problems.extend(f"{v.name}: {msg}" for msg in _var_problems(v))
        if v.name in seen:
            problems.append(f"{v.name}: duplicate name")
        seen[v.name] = v
    for v in table:
        if not isinstance(v, Var):
            continue
        for d in v.depends_on or ():
            if d not in seen:
                problems.append(f"{v.name}: depends_on names unknown variable {d!r}")
            elif seen[d].causality != "input":
                problems.append(f"{v.name}: depends_on {d!r} is not an input")
        for d in v.initial_depends_on or ():
            if d not in seen:
                problems.append(f"{v.name}: initial_depends_on names unknown variable {d!r}")
    return problems


def check_table(table: Iterable[Var]) -> tuple[Var, ...]:
    """Validate *table* and return it as a tuple; raise :class:`TableError` otherwise."""
    table = tuple(table)
    problems = validate_table(table)
    if problems:
        raise TableError("invalid variable table:\n  " + "\n  ".join(problems))
    return table


_DEFAULTS = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}
_FMI_TYPE = {bool: "Boolean", int: "Integer", float: "Real", str: "String"}


def parameter_vars(dataclass_type, exclude: Iterable[str] = ()) -> tuple[Var, ...]:
    """One fixed parameter per field of a parameter dataclass declared with
    ``emla_spec.paramspec.param``: same name, the field's default as start value (its
    Python type gives the FMI type), unit, min, max and description from the declaration.
    Fields named in *exclude* are left out."""
    exclude = set(exclude)
    out = []
    for f in fields(dataclass_type):
        if f.name in exclude:
            continue
        meta = f.metadata
        if "description" not in meta:
            raise TableError(
                f"{dataclass_type.__name__}.{f.name} is not declared with "
                "param() (no unit, bounds, description)"
            )
        vtype = _FMI_TYPE[type(f.default)]
        out.append(
            Var(
                f.name,
                "parameter",
                "fixed",
                type=vtype,
                # (the default is a bool, int, float or str: _FMI_TYPE knew its type)
                start=float(f.default) if vtype == "Real" else f.default,  # type: ignore[arg-type]
                unit=meta["unit"],
                min=meta["min"],
                max=meta["max"],
                description=meta["description"],
            )
        )
    return tuple(out)
