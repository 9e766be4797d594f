"""modelDescription.xml of an FMI 3.0 FMU, completed from the variable table as the FMI 2.0
one is (``fmu_build.model_description``): the same units, bounds, start values,
descriptions, DefaultExperiment, capability flags and dependencies, in FMI 3.0's form.

What differs from FMI 2.0 (FMI 3.0 standard, sections 2.4.4-2.4.8):

* variables are typed elements (``Float64``, ``Int32``, ``Boolean``, ``String``; a String's
  start is a ``<Start value=""/>`` child), their ``valueReference`` the FMI 2.0 FMU's;
* the independent variable ``time`` (``fmu_src.fmi3.TIME``): causality="independent",
  no start, no initial;
* ``ModelStructure`` lists ``<Output>`` and ``<InitialUnknown>`` by value reference, and
  ``dependencies`` are value references too (FMI 2.0: indices into ModelVariables);
* the capability flags ``canGetAndSetFMUState`` / ``canSerializeFMUState`` (capital S);
* ``instantiationToken`` in place of ``guid`` (the build derives it from the content).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from functools import partial

from fmu_src.fmi3 import FMI3_TYPES, TIME_NAME
from fmu_src.vartable import UNITS, Var, effective_initial

from .model_description import _insert as _insert_at
from .model_description import _num
from .specs import DEFAULT_CAPABILITIES, DEFAULT_EXPERIMENT, FmuBuildError

#: child order of fmiModelDescription (FMI 3.0 schema)
_ORDER = (
    "ModelExchange",
    "CoSimulation",
    "ScheduledExecution",
    "UnitDefinitions",
    "TypeDefinitions",
    "LogCategories",
    "DefaultExperiment",
    "ModelVariables",
    "ModelStructure",
    "Annotations",
)
#: a top-level element inserted or replaced at its FMI 3.0 schema position
_insert = partial(_insert_at, order=_ORDER)
#: FMI 2.0 capability flag -> FMI 3.0's name
_FLAG3 = {
    "canGetAndSetFMUstate": "canGetAndSetFMUState",
    "canSerializeFMUstate": "canSerializeFMUState",
}
#: flags FMI 3.0 has and FMI 2.0 had not: none of them used (docs/fmi3.md)
_FLAGS3_OFF = (
    "providesIntermediateUpdate",
    "canReturnEarlyAfterIntermediateUpdate",
    "hasEventMode",
)
#: FMI 2.0-only flags (not in FMI 3.0's schema)
_FLAGS2_ONLY = (
    "canInterpolateInputs",
    "canNotUseMemoryManagementFunctions",
    "maxOutputDerivativeOrder",
)


def _start_of(elem: ET.Element, vtype: str):
    if vtype == "String":
        start = elem.find("Start")
        return None if start is None else start.get("value")
    return elem.get("start")


def _variable(v: Var, vr: str) -> ET.Element:
    attrs = {"name": v.name, "valueReference": vr, "description": v.description}
    if v.name == TIME_NAME:
        attrs.update(causality="independent", variability="continuous", unit="s")
        return ET.Element("Float64", attrs)
    attrs.update(causality=v.causality, variability=v.variability)
    initial = effective_initial(v)
    if initial is not None and v.causality != "input":
        attrs["initial"] = initial
    if v.unit is not None:
        attrs["unit"] = v.unit
    for bound in ("min", "max"):
        b = getattr(v, bound)
        if b is not None:
            attrs[bound] = _num(b, v.type)
    elem = ET.Element(FMI3_TYPES[v.type], attrs)
    if v.start is not None and initial != "calculated":
        if v.type == "String":
            ET.SubElement(elem, "Start", {"value": str(v.start)})
        elif v.type == "Boolean":
            elem.set("start", "true" if v.start else "false")
        else:
            elem.set("start", _num(v.start, v.type))
    return elem


def postprocess_model_description3(
    xml: bytes,
    table: Sequence[Var],
    capabilities: Mapping[str, bool] | None = None,
    default_experiment: Mapping[str, float] | None = None,
) -> bytes:
    """The FMI 3.0 modelDescription.xml of the slave whose registered variables *xml*
    lists (``fmu_src.fmi3.Fmi3Front.to_xml``), completed from *table*."""
    root = ET.fromstring(xml)
    if root.get("fmiVersion") != "3.0":
        raise FmuBuildError(
            f"not an FMI 3.0 model description (fmiVersion={root.get('fmiVersion')!r})"
        )
    problems: list[str] = []
    cs = root.find("CoSimulation")
    if cs is None:
        raise FmuBuildError("modelDescription.xml has no CoSimulation element")
    caps = dict(DEFAULT_CAPABILITIES, **(capabilities or {}))
    for key, value in caps.items():
        if key not in _FLAGS2_ONLY:
            cs.set(_FLAG3.get(key, key), "true" if value else "false")
    for key in _FLAGS3_OFF:
        cs.set(key, "false")

    mv = root.find("ModelVariables")
    registered = list(mv) if mv is not None else []
    by_name = {e.get("name"): e for e in registered}
    tvars = {v.name: v for v in table}
    missing = sorted(set(tvars) - set(by_name))  # type: ignore[arg-type]
    extra = sorted(n for n in by_name if n not in tvars)  # type: ignore[type-var]
    if missing:
        problems.append(f"table variables not registered by the slave: {missing}")
    if extra:
        problems.append(f"slave variables not in the table: {extra}")
    vrs: dict[str, str] = {}
    variables = ET.Element("ModelVariables")
    used_units: list[str] = []
    for e in registered:
        name = e.get("name")
        v = tvars.get(name)  # type: ignore[arg-type]
        if v is None:
            continue
        vrs[v.name] = e.get("valueReference", "")
        if e.tag != FMI3_TYPES[v.type]:
            problems.append(f"{name}: type {e.tag} registered but {v.type} in the table")
            continue
        for key in ("causality", "variability"):
            if e.get(key) != getattr(v, key):
                problems.append(
                    f"{name}: {key}={e.get(key)} registered but {getattr(v, key)} in table"
                )
        got = _start_of(e, v.type)
        if got is not None and v.start is not None and v.type in ("Real", "Integer"):
            if not math.isclose(float(got), float(v.start), rel_tol=1e-15, abs_tol=0.0):
                problems.append(
                    f"{name}: slave attribute value {got} at build time differs from the "
                    f"table start {v.start!r}"
                )
        elif got is not None and v.type == "String" and got != v.start:
            problems.append(f"{name}: slave attribute value {got!r} differs from the table start")
        variables.append(_variable(v, vrs[v.name]))
        unit = "s" if v.name == TIME_NAME else v.unit
        if unit is not None and unit not in used_units:
            used_units.append(unit)
    if TIME_NAME not in tvars:
        problems.append(f"no independent variable {TIME_NAME!r} in the table (fmu_src.fmi3.TIME)")
    _insert(root, variables)

    if used_units:
        unit_defs = ET.Element("UnitDefinitions")
        for unit in sorted(used_units):
            u = ET.SubElement(unit_defs, "Unit", name=unit)
            ET.SubElement(u, "BaseUnit", {k: str(e) for k, e in UNITS[unit].items()})
        _insert(root, unit_defs)
    exp = dict(DEFAULT_EXPERIMENT, **(default_experiment or {}))
    _insert(root, ET.Element("DefaultExperiment", {k: repr(float(x)) for k, x in exp.items()}))

    def deps(names) -> dict[str, str]:
        if names is None:
            return {}
        return {"dependencies": " ".join(sorted((vrs[n] for n in names), key=int))}

    structure = ET.Element("ModelStructure")
    ordered = sorted((v for v in table if v.name in vrs), key=lambda v: int(vrs[v.name]))
    for v in ordered:
        if v.causality == "output":
            ET.SubElement(
                structure, "Output", {"valueReference": vrs[v.name], **deps(v.depends_on)}
            )
    for v in ordered:
        if v.causality == "output" and effective_initial(v) in ("approx", "calculated"):
            ET.SubElement(
                structure,
                "InitialUnknown",
                {"valueReference": vrs[v.name], **deps(v.initial_depends_on)},
            )
    _insert(root, structure)
    if problems:
        raise FmuBuildError(
            "modelDescription.xml post-processing failed:\n  " + "\n  ".join(problems)
        )
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + body + "\n").encode("utf-8")
