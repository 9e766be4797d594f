"""Read an SSP 1.0 archive into the system our master runs (``emla-cosim run SYSTEM.ssp``).

``load_ssp(path)`` checks and extracts the archive through the archive guard
(``cosim.base.archive``: entry names, links, sizes, CRCs, XML without DOCTYPE/entities) and
turns its ``SystemStructure.ssd`` into an ``SspSystem``: a ``SystemDescription``
(components in the order the SSD lists them, connections with their unit conversion and
linear transformation, the bound parameter values), the stop time, step size and
algorithm, and the outputs to record (every Real, Integer, Enumeration and Boolean
output of every component).  ``cosim.engine.master.Master`` runs it like any other system;
nothing here steps an FMU.

Supported (docs/byo.md, "Running an SSP archive"):

* one ``System`` of ``Component`` elements of type ``application/x-fmu-sharedlibrary``
  (FMI 2.0 Co-Simulation FMUs inside the archive, ``implementation`` ``any`` or
  ``CoSimulation``), their ``Connectors`` (checked against the FMU: name, kind, type, unit);
* ``Connection``s between component connectors: Real ones with unit conversion between
  compatible units (SI base-unit exponents of the FMUs' ``UnitDefinitions``),
  ``suppressUnitConversion`` and ``ssc:LinearTransformation`` (factor, offset: applied
  after the unit conversion, as SSP 1.0 says); Integer, Enumeration and Boolean ones by
  value, with ``ssc:IntegerMappingTransformation``/``BooleanMappingTransformation``;
* ``ParameterBindings`` of components and of the system (``.ssv`` files in the archive or
  inline ``ParameterValues``; ``prefix``; Real, Integer, Boolean, String values; a Real with
  a ``unit`` converted to the FMU variable's unit);
* ``DefaultExperiment`` (startTime 0, stopTime), the step size from the Open Simulation
  Platform's ``FixedStepAlgorithm baseStepSize`` or our own master annotation (which also
  gives the algorithm), else from the FMUs' common ``DefaultExperiment stepSize``.

Everything else SSP 1.0 allows and changes what runs is refused with an ``SspImportError``
naming the element: nested systems, signal dictionaries, system input connectors (the
system's output connectors, fed from component outputs, are checked and shown as they
are: every output is recorded), parameter mappings, String connections,
``EnumerationMappingTransformation``, a linear
transformation on a non-Real or a mapping on a Real connection, Enumeration and Binary
parameters, FMUs referenced outside the archive, model-exchange
FMUs, a start time other than 0.  Geometry and annotations are ignored (they do not
change the simulation).
"""

from __future__ import annotations

import math
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.base.archive import ArchiveError, extraction_budget, safe_extract
from cosim.base.errors import CosimError
from cosim.base.units import UnitMismatch, conversion
from cosim.engine.fmi import FmuComponent, scratch_folder, unit_of
from cosim.ssp.elements import (
    _IGNORED,
    _KIND_CAUSALITY,
    FMU_TYPE,
    SspImportError,
    _bool,
    _check_children,
    _float,
    _ns,
    _Reader,
    _tag,
)
from cosim.ssp.export import EMLA_ANNOTATION, EMLA_NS, OSP_ANNOTATION, OSP_NS
from cosim.ssp.parameter_sets import SSC_NS, SSD_NAME, SSD_NS
from cosim.system.description import (
    ALGORITHMS,
    DEFAULT_ALGORITHM,
    Component,
    Connection,
    SystemDescription,
)


@dataclass
class SspSystem:
    """An SSP archive as our master runs it."""

    name: str
    path: Path
    system: SystemDescription
    duration: float | None  # DefaultExperiment stopTime (None: not given)
    record: list = field(default_factory=list)  # "component.variable" outputs
    step_source: str = ""  # where the step size came from
    description: str = ""


def load_ssp(path, *, step_size: float | None = None, algorithm: str | None = None) -> SspSystem:
    """Check, extract and read an SSP archive (see the module docstring).  The archive and
    every FMU in it are extracted within one size budget (``cosim.base.archive``)."""

    with extraction_budget(Path(path)):
        return _load_ssp(Path(path), step_size=step_size, algorithm=algorithm)


def _load_ssp(path, *, step_size, algorithm) -> SspSystem:
    path = Path(path)

    folder = scratch_folder("ssp_")  # removed with the extracted FMUs (cosim.engine.fmi)
    try:
        safe_extract(path, folder, required=SSD_NAME)
    except ArchiveError as exc:
        shutil.rmtree(folder, ignore_errors=True)
        raise SspImportError(str(exc)) from None
    r = _Reader(path, folder)
    root = r.xml(folder / SSD_NAME, SSD_NAME)
    if _tag(root) != "SystemStructureDescription" or _ns(root) != SSD_NS:
        raise SspImportError(
            r.where(
                f"{SSD_NAME}: root element {root.tag!r} is not an SSP "
                "1.0 SystemStructureDescription"
            )
        )
    if root.get("version") != "1.0":
        raise SspImportError(
            r.where(f"{SSD_NAME}: version={root.get('version')!r}: only SSP 1.0 is supported")
        )
    _check_children(
        r,
        root,
        {"System", "Units", "DefaultExperiment", "Enumerations"},
        "SystemStructureDescription",
    )
    for child in root:
        if _tag(child) == "Units":
            r.units = r.read_units(child)
    systems = [c for c in root if _tag(c) == "System"]
    if len(systems) != 1:
        raise SspImportError(
            r.where(f"{SSD_NAME}: expected one System element, found {len(systems)}")
        )
    sysel = systems[0]
    sname = sysel.get("name", "system")
    sw = f"System {sname!r}"
    _check_children(r, sysel, {"Connectors", "Elements", "Connections", "ParameterBindings"}, sw)
    system_outputs = set()  # the system's output connectors: what a tool exposes of it
    for c in sysel:
        if _tag(c) != "Connectors":
            continue
        for conn in c:
            if _tag(conn) != "Connector":
                continue
            if conn.get("kind") != "output":
                raise SspImportError(
                    r.where(
                        f"{sw}: system Connector {conn.get('name')!r} kind="
                        f"{conn.get('kind')!r} is not supported (only outputs: nothing "
                        "drives a system input here; connect components directly)"
                    )
                )
            system_outputs.add(conn.get("name"))

    components, fmus = [], {}
    elements = [c for c in sysel if _tag(c) == "Elements"]
    for el in elements[0] if elements else []:
        t = _tag(el)
        if t != "Component":
            raise SspImportError(
                r.where(
                    f"{sw}: <{t} name={el.get('name')!r}> is not "
                    "supported (only Component elements; no nested "
                    "System or SignalDictionaryReference)"
                )
            )
        name = el.get("name")
        cw = f"Component {name!r}"
        if not name or not re.fullmatch(r"[A-Za-z0-9_]+", name):
            raise SspImportError(
                r.where(
                    f"{cw}: the master needs component names of "
                    "letters, digits and '_' (they prefix the recorded "
                    "channels)"
                )
            )
        if el.get("type", FMU_TYPE) != FMU_TYPE:
            raise SspImportError(
                r.where(f"{cw}: type={el.get('type')!r}: only FMUs ({FMU_TYPE}) are supported")
            )
        impl = el.get("implementation", "any")
        if impl not in ("any", "CoSimulation"):
            raise SspImportError(
                r.where(f"{cw}: implementation={impl!r}: only co-simulation is supported")
            )
        _check_children(r, el, {"Connectors", "ParameterBindings"}, cw)
        fmu_path = r.member(el.get("source"), cw)
        try:
            fc = FmuComponent(name, fmu_path)
        except CosimError as exc:
            raise SspImportError(r.where(f"{cw}: {exc}")) from None
        if fc.md.fmiVersion != "2.0":
            raise SspImportError(
                r.where(f"{cw}: FMI {fc.md.fmiVersion} FMU: only FMI 2.0 is supported")
            )
        fmus[name] = fc
        for conns in (c for c in el if _tag(c) == "Connectors"):
            for con in conns:
                if _tag(con) == "Connector":
                    _check_connector(r, fc, con, cw)
        components.append((name, fmu_path, el))
    if not components:
        raise SspImportError(r.where(f"{sw}: no Component elements"))
    values: dict[str, dict[str, Any]] = {name: {} for name, _, _ in components}

    def bind(comp: str, pname: str, t, value, unit, units, what):
        fc = fmus[comp]
        v = fc.vars.get(pname)
        if v is None:
            raise SspImportError(
                r.where(f"{what}: {comp} ({fc.path.name}) has no variable {pname!r}")
            )
        if v.causality not in ("parameter", "input") and v.variability != "tunable":
            raise SspImportError(
                r.where(f"{what}: {comp}.{pname} is a {v.causality}, not a parameter")
            )
        vt = "Integer" if v.type == "Enumeration" else v.type
        if vt != t and not (vt == "Real" and t == "Integer"):
            raise SspImportError(
                r.where(f"{what}: {comp}.{pname} is a {v.type}, the value is a {t}")
            )
        if vt == "Real" and unit:
            fu = unit_of(v)
            try:
                a, b = conversion(unit, units, fu, {**units, **fc.unit_defs})
            except UnitMismatch as exc:
                raise SspImportError(r.where(f"{what}: {comp}.{pname}: {exc}")) from None
            value = a * float(value) + b
        values[comp][pname] = value

    for b_prefix, entries in (
        e for c in sysel if _tag(c) == "ParameterBindings" for e in r.bindings(c, sw)
    ):
        for pname, t, value, unit, units in entries:
            full = pname[len(b_prefix) :] if b_prefix and pname.startswith(b_prefix) else pname
            comp, dot, var = full.partition(".")
            if not dot or comp not in fmus:
                raise SspImportError(
                    r.where(
                        f"{sw} ParameterBinding: parameter {pname!r} "
                        "names no component ('component.variable')"
                    )
                )
            bind(comp, var, t, value, unit, units, f"{sw} parameter {pname!r}")
    for name, _, el in components:
        for c in el:
            if _tag(c) != "ParameterBindings":
                continue
            for b_prefix, entries in r.bindings(c, f"Component {name!r}"):
                for pname, t, value, unit, units in entries:
                    var = (
                        pname[len(b_prefix) :] if b_prefix and pname.startswith(b_prefix) else pname
                    )
                    bind(
                        name, var, t, value, unit, units, f"Component {name!r} parameter {pname!r}"
                    )
    connections = []
    for cons in (c for c in sysel if _tag(c) == "Connections"):
        for con in cons:
            if _tag(con) != "Connection":
                continue
            if not con.get("endElement") and con.get("endConnector") in system_outputs:
                _system_output(r, con, fmus)  # shows a component's output: nothing to run
                continue
            connections.append(_connection(r, con, fmus))
    start, stop = 0.0, None
    h, step_source, alg = None, "", None
    for de in (c for c in root if _tag(c) == "DefaultExperiment"):
        start = _float(r.where("DefaultExperiment"), "startTime", de.get("startTime", "0"))
        if de.get("stopTime") is not None:
            stop = _float(r.where("DefaultExperiment"), "stopTime", de.get("stopTime"))
        for anns in (a for a in de if _tag(a) == "Annotations"):
            for ann in anns:
                for el in ann.iter():
                    if (
                        ann.get("type") == OSP_ANNOTATION
                        and el.tag == f"{{{OSP_NS}}}FixedStepAlgorithm"
                        and h is None
                    ):
                        h = _float(
                            r.where("osp:FixedStepAlgorithm"),
                            "baseStepSize",
                            el.get("baseStepSize"),
                        )
                        step_source = "osp:FixedStepAlgorithm baseStepSize"
                    if ann.get("type") == EMLA_ANNOTATION and el.tag == f"{{{EMLA_NS}}}Master":
                        h = _float(r.where("emla:Master"), "stepSize", el.get("stepSize"))
                        step_source = "emla:Master stepSize"
                        alg = el.get("algorithm")
    if start != 0.0:
        raise SspImportError(
            r.where(f"DefaultExperiment startTime={start!r}: only a start at 0 is supported")
        )
    if stop is not None and not stop > 0:
        raise SspImportError(r.where(f"DefaultExperiment stopTime={stop!r}: expected > 0"))
    if step_size is not None:
        h, step_source = float(step_size), "--step-size"
    if h is None:
        steps = {
            n: fc.md.defaultExperiment.stepSize
            for n, fc in fmus.items()
            if fc.md.defaultExperiment is not None and fc.md.defaultExperiment.stepSize is not None
        }
        found = {float(s) for s in steps.values()}
        if len(found) != 1:
            raise SspImportError(
                r.where(
                    "no step size: the SSD has no osp:FixedStepAlgorithm annotation and the FMUs' "
                    "DefaultExperiment stepSize values are "
                    + (", ".join(f"{n}: {s}" for n, s in steps.items()) or "absent")
                    + " (give --step-size)"
                )
            )
        h, step_source = found.pop(), "the FMUs' DefaultExperiment stepSize"
    if not (math.isfinite(h) and h > 0):
        raise SspImportError(r.where(f"step size {h!r} ({step_source}): expected > 0"))
    if algorithm is not None:
        alg = algorithm
    alg = alg or DEFAULT_ALGORITHM
    if alg not in ALGORITHMS:
        raise SspImportError(
            r.where(f"emla:Master algorithm={alg!r}: expected one of {', '.join(ALGORITHMS)}")
        )
    comps = [Component(name, fmu_path, values[name]) for name, fmu_path, _ in components]
    try:
        system = SystemDescription(comps, connections, step_size=h, algorithm=alg)
    except CosimError as exc:
        raise SspImportError(r.where(str(exc))) from None
    record = [
        f"{n}.{v.name}"
        for n, fc in fmus.items()
        for v in fc.md.modelVariables
        if v.causality == "output" and v.type in ("Real", "Integer", "Enumeration", "Boolean")
    ]
    return SspSystem(
        name=root.get("name") or path.stem,
        path=path,
        system=system,
        duration=stop,
        record=record,
        step_source=step_source,
        description=root.get("description", ""),
    )


def _check_connector(r: _Reader, fc, con, cw: str) -> None:
    name, kind = con.get("name"), con.get("kind")
    w = f"{cw} Connector {name!r}"
    v = fc.vars.get(name)
    if v is None:
        raise SspImportError(r.where(f"{w}: {fc.path.name} has no variable {name!r}"))
    want = _KIND_CAUSALITY.get(kind)
    if want is None:
        raise SspImportError(r.where(f"{w}: kind={kind!r} is not supported for an FMU connector"))
    if v.causality != want:
        raise SspImportError(
            r.where(f"{w}: kind={kind!r}, but {fc.path.name} declares {name!r} as {v.causality}")
        )
    typed = [c for c in con if _ns(c) == SSC_NS]
    if typed:
        t = _tag(typed[0])
        vt = v.type
        if t != vt:
            raise SspImportError(
                r.where(f"{w}: type {t}, but {fc.path.name} declares {name!r} as {vt}")
            )
        unit = typed[0].get("unit")

        fu = unit_of(v)
        if t == "Real" and unit is not None and unit != fu:
            raise SspImportError(
                r.where(
                    f"{w}: unit {unit!r}, but {fc.path.name} declares {name!r} in {fu!r} "
                    "(a connector unit other than the FMU's is not supported)"
                )
            )


def _a(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def _system_output(r: _Reader, con, fmus) -> None:
    """A connection from a component's output to a system output connector: checked (the
    output exists), not run (every output is recorded anyway)."""
    src, var = con.get("startElement"), con.get("startConnector")
    w = f"Connection {src}.{var} -> system output {con.get('endConnector')!r}"
    if not src or src not in fmus:
        raise SspImportError(r.where(f"{w}: startElement={src!r} is not a component"))
    sv = fmus[src].vars.get(var)
    if sv is None or sv.causality != "output":
        raise SspImportError(r.where(f"{w}: {src} has no output {var!r}"))


def _connection(r: _Reader, con, fmus) -> Connection:
    ends = {k: con.get(k) for k in ("startElement", "startConnector", "endElement", "endConnector")}
    text = (
        f"{ends['startElement']}.{ends['startConnector']} -> "
        f"{ends['endElement']}.{ends['endConnector']}"
    )
    w = f"Connection {text}"
    for k in ("startElement", "endElement"):
        if not ends[k]:
            raise SspImportError(
                r.where(f"{w}: a connection to a system connector (no {k}) is not supported")
            )
        if ends[k] not in fmus:
            raise SspImportError(r.where(f"{w}: {k}={ends[k]!r} is not a component"))
    sv = fmus[ends["startElement"]].vars.get(ends["startConnector"])
    src_type = sv.type if sv is not None else None  # a missing one: the master names it
    factor, offset = 1.0, 0.0
    mapping: list[tuple[int, int]] = []  # (source, target); Boolean ones as bools
    for child in con:
        t = _tag(child)
        if t == "LinearTransformation":
            if src_type is not None and src_type != "Real":
                raise SspImportError(
                    r.where(
                        f"{w}: <LinearTransformation> on "
                        f"{_a(src_type)} {src_type} connection (it "
                        "applies to Real)"
                    )
                )
            factor = _float(r.where(w), "factor", child.get("factor", "1.0"))
            offset = _float(r.where(w), "offset", child.get("offset", "0.0"))
        elif t in ("IntegerMappingTransformation", "BooleanMappingTransformation"):
            want = ("Boolean",) if t.startswith("Boolean") else ("Integer", "Enumeration")
            if src_type is not None and src_type not in want:
                raise SspImportError(
                    r.where(
                        f"{w}: <{t}> on {_a(src_type)} {src_type} "
                        f"connection (it applies to "
                        f"{' and '.join(want)})"
                    )
                )
            if not any(_tag(e) == "MapEntry" for e in child):
                raise SspImportError(r.where(f"{w}: <{t}> has no MapEntry"))
            for entry in child:
                if _tag(entry) != "MapEntry":
                    continue
                ew = f"{w}: {t} MapEntry"
                if t == "BooleanMappingTransformation":
                    mapping.append(
                        (
                            _bool(r.where(ew), "source", entry.get("source")),
                            _bool(r.where(ew), "target", entry.get("target")),
                        )
                    )
                else:
                    try:
                        mapping.append((int(entry.get("source")), int(entry.get("target"))))
                    except (TypeError, ValueError):
                        raise SspImportError(
                            r.where(
                                f"{ew} source={entry.get('source')!r} target="
                                f"{entry.get('target')!r}: expected integers"
                            )
                        ) from None
        elif t in _IGNORED:
            continue
        else:
            raise SspImportError(
                r.where(
                    f"{w}: <{t}> is not supported (LinearTransformation,"
                    " IntegerMappingTransformation, "
                    "BooleanMappingTransformation)"
                )
            )
    return Connection(
        ends["startElement"],
        ends["startConnector"],
        ends["endElement"],
        ends["endConnector"],
        factor=factor,
        offset=offset,
        convert_units=not _bool(
            r.where(w), "suppressUnitConversion", con.get("suppressUnitConversion")
        ),
        mapping=tuple(mapping),
    )
