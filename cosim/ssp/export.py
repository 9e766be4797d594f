"""Export a scenario's closed loop as an SSP 1.0 archive (System Structure and Parameterization).

``export_ssp(scenario, controller, fmu_dir, output_path)`` writes one ``.ssp`` (a ZIP) with

* ``SystemStructure.ssd``: the system of ``ssp_system()`` -- the same components (in our
  master's execution order: trajectory, controller, load, plant), connectors (every
  input, output and parameter of each FMU, typed, with SI units) and connections that
  ``cosim.engine.master.Master`` runs; ``Units`` (the FMUs' unit definitions as SI base-unit
  exponents); with ``system_outputs``, the system's own output connectors, the loop's
  signals a user plots (``cosim.ssp.loop_signals``: ``x``, ``x_ref``, ``u_q``... with their
  units), each fed by a connection from its component's output, so that a tool that turns
  the system into one block (fmu-manipulation-toolbox's ``fmucontainer``) exposes them (an
  option: ecos 0.7.2 and libcosim 0.0.6 refuse an archive with any connection to a system
  connector); ``DefaultExperiment`` (start 0, stop = the scenario's
  duration) with the step size as an Open Simulation Platform annotation (SSP 1.0 has no
  stepSize attribute) and an annotation recording our master's algorithm (the scenario's:
  Jacobi by default, which is what ecos and libcosim do), order and step;
* ``resources/<Model>.fmu``: the four FMUs (the load is the LoadProfile FMU, fed with the
  scenario's load table, so the archive needs no master-side injection);
* ``parameters/<component>.ssv``: one SSP parameter set per component, all named
  ``PARAMETER_SET``, bound from the component's ``ParameterBindings``: every parameter
  value the scenario sets (plant parameters, controller parameters, the trajectory's
  ``waypoints`` string, the load's ``profile`` string).  Parameters the scenario does not
  set keep the FMU's start value.  One file per component rather than one file with
  hierarchical names because ecos applies a component's binding by bare variable name
  and ignores system-level bindings and ``prefix``.

``ssp_system(...)`` is that system as our master runs it: with the scenario's default
Jacobi timing, ``cosim.engine.master.Master`` gives the same numbers as ecos and libcosim running
the archive (tests/test_ssp_export.py).

See docs/ssp.md (contents, how to run it in ecos, agreement with our master).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from typing import Any

from fmpy import read_model_description

from cosim.base.archive import ArchiveError
from cosim.base.errors import CosimError
from cosim.base.fsio import OutputError, atomic_write, check_output_dir
from cosim.engine.fmi import extracted
from cosim.ssp.defaults import carries_start_values, host_notes, parameterised_fmu
from cosim.ssp.loop_signals import loop_signals
from cosim.ssp.parameter_sets import (
    PARAMETER_SET,
    SSC_NS,
    SSD_NAME,
    SSD_NS,
    SspExportError,
    _q,
    _ssv,
    _tostring,
    _unit_element,
    parse_value,
)
from cosim.system.components import apply_components
from cosim.system.description import SystemDescription, closed_loop
from cosim.system.schedules import Load, StepLoad
from emla_spec.registry import DEFAULT_INTERFACE
from plant_model.load import LoadProfile

OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
EMLA_NS = "urn:emla-cosim:ssp:1"
OSP_ANNOTATION = "com.opensimulationplatform"
EMLA_ANNOTATION = "org.emla-cosim.master"
_CONNECTOR_KINDS = {
    "input": "input",
    "output": "output",
    "parameter": "parameter",
    "calculatedParameter": "calculatedParameter",
}


# fixed ZIP timestamp: the same scenario and FMUs give a byte-identical archive
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


for _prefix, _uri in (("osp", OSP_NS), ("emla", EMLA_NS)):
    # ecos (pugixml) matches element names literally: the prefixes must be exactly these
    # (ssd, ssc and ssv: cosim.ssp.parameter_sets, which this module imports)
    ET.register_namespace(_prefix, _uri)


def load_profile_text(load: Load | LoadProfile | None) -> str:
    """The LoadProfile FMU's ``profile`` string for a scenario's load (None: ``"0:0"``)."""
    if load is None:
        return "0:0"
    if isinstance(load, LoadProfile):
        points = load.points
    elif isinstance(load, StepLoad):
        if load.time <= 0.0:  # a step at t <= 0 is a constant
            points = ((0.0, float(load.value)),)
        else:
            points = tuple(load.points())
    else:
        raise SspExportError(f"load {load!r} has no point table: cannot feed the LoadProfile FMU")
    try:
        return LoadProfile(points).text()
    except ValueError as exc:
        raise SspExportError(f"load {getattr(load, 'text', lambda: load)()}: {exc}") from None


def ssp_system(scenario, controller: str, fmu_dir) -> SystemDescription:
    """The closed loop exported by ``export_ssp`` (load as the LoadProfile FMU).

    Run it with ``cosim.engine.master.Master`` to get our master's result for the archive.  The
    scenario's interface is wired in and its switches are among the exported values.  A
    scenario's own components (``[components.<role>]``, ``cosim.system.components``) go
    into the archive in place of ours, with their connections.
    """
    components = getattr(scenario, "components", None) or {}
    system = closed_loop(
        Path(fmu_dir),
        controller,
        plant_parameters=dict(scenario.plant),
        controller_parameters=dict(scenario.controller_parameters.get(controller, {})),
        trajectory_parameters={"waypoints": scenario.waypoint_text()},
        load_fmu="load" not in components,
        load_parameters={"profile": load_profile_text(scenario.load)},
        step_size=scenario.step_size,
        algorithm=scenario.algorithm,
        interface=getattr(scenario, "interface", DEFAULT_INTERFACE),
    )
    if components:
        system = apply_components(system, components)
    return system


def _read_md(component):
    path = Path(component.fmu)
    if not path.is_file():
        raise SspExportError(
            f"component {component.name!r}: FMU {path} not found (build the "
            f"FMUs: python build_fmu.py --dest {path.parent})"
        )

    try:  # through the archive guard (names, links, sizes, CRCs, XML entities)
        folder = extracted(path)
    except ArchiveError as exc:
        raise SspExportError(f"component {component.name!r}: {exc}") from None
    try:
        return read_model_description(str(folder), validate=False)
    except Exception as exc:  # fmpy raises plain Exception for bad archives / XML
        raise SspExportError(f"component {component.name!r}: cannot read {path}: {exc}") from None


def _unit(var) -> str | None:
    unit = getattr(var, "unit", None)
    if unit is None and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return unit


def _format_value(comp: str, var, value) -> tuple[str, str]:
    """(SSV type element, value text) for a parameter value of FMU variable *var*."""
    name = f"{comp}.{var.name}"
    if var.type == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SspExportError(f"parameter {name}={value!r}: expected a number")
        if not math.isfinite(value):
            raise SspExportError(f"parameter {name}={value!r} is not finite")
        return "Real", repr(float(value))
    if var.type == "Integer":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise SspExportError(f"parameter {name}={value!r}: expected an integer")
        if not -(2**31) <= int(value) < 2**31:
            raise SspExportError(f"parameter {name}={value!r} does not fit a 32-bit Integer")
        return "Integer", str(int(value))
    if var.type == "Boolean":
        if not isinstance(value, (bool, int)) or value not in (0, 1):
            raise SspExportError(f"parameter {name}={value!r}: expected true/false")
        return "Boolean", "true" if value else "false"
    if var.type == "String":
        if not isinstance(value, str):
            raise SspExportError(f"parameter {name}={value!r}: expected a string")
        return "String", value
    raise SspExportError(f"parameter {name}: type {var.type} cannot be exported")


def _build(scenario, controller: str, system: SystemDescription, system_outputs: bool = False):
    """(ssd bytes, {archive path: ssv bytes}, {archive path: FMU file})."""
    missing = [Path(c.fmu).name for c in system.components if not Path(c.fmu).is_file()]
    if missing:
        folder = Path(system.components[0].fmu).parent
        raise SspExportError(
            f"FMU(s) {', '.join(missing)} not found in {folder} (build them: "
            f"python build_fmu.py --dest {folder})"
        )
    mds = {c.name: _read_md(c) for c in system.components}
    h = float(system.step_size)  # any constant step: the FMUs cover it (docs/fmus/README.md)
    units: dict[str, Any] = {}  # fmpy Units by name
    for c in system.components:
        for u in getattr(mds[c.name], "unitDefinitions", None) or []:
            units.setdefault(u.name, u)

    name = f"emla_{scenario.name}_{controller}"
    root = ET.Element(
        _q(SSD_NS, "SystemStructureDescription"),
        version="1.0",
        name=name,
        generationTool="emla-cosim (cosim.ssp.export)",
    )
    if scenario.description:
        root.set("description", scenario.description)
    sysel = ET.SubElement(
        root,
        _q(SSD_NS, "System"),
        name="closed_loop",
        description=f"{controller} closed loop of scenario {scenario.name}: "
        + " -> ".join(c.name for c in system.components),
    )
    elements = ET.SubElement(sysel, _q(SSD_NS, "Elements"))
    ssvs: dict[str, bytes] = {}
    fmus: dict[str, tuple[Path, str]] = {}  # archive path -> (FMU file, component)
    used_units: list[str] = []
    typed_values: dict[str, dict[str, tuple[str, Any]]] = {}
    sources = {}  # component -> its FMU's path in the archive
    for c in system.components:
        md = mds[c.name]
        fmu_path = Path(c.fmu)
        source = f"resources/{fmu_path.name}"
        if source in fmus and Path(fmus[source][0]) != fmu_path:
            raise SspExportError(f"two different FMUs named {fmu_path.name}")
        if source in fmus and c.parameters:  # the same FMU again: its own parameterised copy
            source = f"resources/{c.name}/{fmu_path.name}"
        fmus[source] = (fmu_path, c.name)
        sources[c.name] = source
        comp = ET.SubElement(
            elements,
            _q(SSD_NS, "Component"),
            name=c.name,
            source=source,
            type="application/x-fmu-sharedlibrary",
        )
        if md.description:
            comp.set("description", md.description)
        connectors = ET.SubElement(comp, _q(SSD_NS, "Connectors"))
        variables = {}
        for v in md.modelVariables:
            kind = _CONNECTOR_KINDS.get(v.causality)
            if kind is None:
                continue
            if v.type not in ("Real", "Integer", "Boolean", "String"):
                raise SspExportError(f"{c.name}.{v.name}: type {v.type} cannot be exported")
            variables[v.name] = v
            connector = ET.SubElement(connectors, _q(SSD_NS, "Connector"), name=v.name, kind=kind)
            if v.description:
                connector.set("description", v.description)
            attrs = {}
            unit = _unit(v) if v.type == "Real" else None
            if unit is not None:
                attrs["unit"] = unit
                if unit not in units:
                    raise SspExportError(
                        f"{c.name}.{v.name}: unit {unit!r} has no UnitDefinition in {fmu_path.name}"
                    )
                if unit not in used_units:
                    used_units.append(unit)
            ET.SubElement(connector, _q(SSC_NS, v.type), attrs)
        entries = []
        typed = typed_values.setdefault(c.name, {})
        for pname, value in c.parameters.items():
            v = variables.get(pname)
            if v is None or v.causality not in ("parameter", "input"):
                known = sorted(n for n, vv in variables.items() if vv.causality == "parameter")
                raise SspExportError(
                    f"component {c.name!r} ({fmu_path.name}) has no parameter "
                    f"{pname!r} (parameters: {', '.join(known)})"
                )
            type_, text = _format_value(c.name, v, value)
            entries.append((pname, type_, text, _unit(v) if type_ == "Real" else None))
            typed[pname] = (type_, parse_value(type_, text))
        # every component gets its (possibly empty) parameter set, so a tool user finds
        # one place per component to add values
        ssv_path = f"parameters/{c.name}.ssv"
        ssvs[ssv_path] = _ssv(c.name, entries, units)
        bindings = ET.SubElement(comp, _q(SSD_NS, "ParameterBindings"))
        ET.SubElement(
            bindings,
            _q(SSD_NS, "ParameterBinding"),
            source=ssv_path,
            type="application/x-ssp-parameter-set",
        )
    cons = ET.SubElement(sysel, _q(SSD_NS, "Connections"))
    for con in system.connections:
        ET.SubElement(
            cons,
            _q(SSD_NS, "Connection"),
            startElement=con.src,
            startConnector=con.src_var,
            endElement=con.dst,
            endConnector=con.dst_var,
        )
    if system_outputs:
        itf = getattr(scenario, "interface", DEFAULT_INTERFACE)
        _system_outputs(sysel, cons, mds, itf)
    if used_units:
        uel = ET.SubElement(root, _q(SSD_NS, "Units"))
        for unit in used_units:
            _unit_element(uel, units[unit])
    de = ET.SubElement(
        root,
        _q(SSD_NS, "DefaultExperiment"),
        startTime="0.0",
        stopTime=repr(float(scenario.duration)),
    )
    anns = ET.SubElement(de, _q(SSD_NS, "Annotations"))
    osp = ET.SubElement(anns, _q(SSC_NS, "Annotation"), type=OSP_ANNOTATION)
    alg = ET.SubElement(osp, _q(OSP_NS, "Algorithm"))
    ET.SubElement(alg, _q(OSP_NS, "FixedStepAlgorithm"), baseStepSize=repr(h))
    ours = ET.SubElement(anns, _q(SSC_NS, "Annotation"), type=EMLA_ANNOTATION)
    master = ET.SubElement(
        ours,
        _q(EMLA_NS, "Master"),
        algorithm=system.algorithm,
        stepSize=repr(h),
        scenario=scenario.name,
        controller=controller,
        parameterSet=PARAMETER_SET,
    )
    for k, c in enumerate(system.components):
        ET.SubElement(master, _q(EMLA_NS, "Component"), name=c.name, order=str(k + 1))
    return _tostring(root), ssvs, fmus, typed_values


def _system_outputs(sysel, cons, mds, interface) -> None:
    """The loop's signals (``cosim.ssp.loop_signals``) as the system's output connectors
    (first child of the System, as SSP 1.0 orders them), each fed by a connection from its
    component's output: what a tool that turns the system into one block exposes.  An
    option (docs/ssp.md): ecos 0.7.2 and libcosim 0.0.6 refuse any connection to a system
    connector, and fmpy 0.3's simulate_ssp needs each one connected and then records those
    alone."""
    outputs = {
        (c, v.name): v
        for c, md in mds.items()
        for v in md.modelVariables
        if v.causality == "output"
    }
    signals = loop_signals(lambda comp, var: (comp, var) in outputs, interface)
    if not signals:
        return
    connectors = ET.Element(_q(SSD_NS, "Connectors"))
    for s in signals:
        v = outputs[(s.component, s.variable)]
        connector = ET.SubElement(connectors, _q(SSD_NS, "Connector"), name=s.name, kind="output")
        if v.description:
            connector.set("description", v.description)
        unit = _unit(v) if v.type == "Real" else None
        ET.SubElement(connector, _q(SSC_NS, v.type), {"unit": unit} if unit else {})
        ET.SubElement(
            cons,
            _q(SSD_NS, "Connection"),
            startElement=s.component,
            startConnector=s.variable,
            endConnector=s.name,
        )
    sysel.insert(0, connectors)


def _zipinfo(name: str, compress: int) -> zipfile.ZipInfo:
    zi = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    zi.compress_type = compress
    zi.external_attr = 0o644 << 16
    return zi


def export_ssp(
    scenario,
    controller: str,
    fmu_dir,
    output_path,
    *,
    notes: list | None = None,
    system_outputs: bool = False,
) -> Path:
    """Write the scenario's *controller* closed loop as an SSP archive; return its path.

    The archive's copies of our FMUs start with the scenario's values
    (``cosim.ssp.defaults``), so a host that applies no parameter set runs the scenario;
    the bound parameter sets (``PARAMETER_SET``) hold the same values.  *notes*, if a
    list, gets one line per thing an SSP host cannot apply (``host_notes``).
    *system_outputs*: the loop's signals as the system's output connectors, fed by
    connections from the components (for fmucontainer; ecos and libcosim then refuse the
    archive).

    An existing file is replaced atomically (written to a temporary file in the same
    folder, then renamed), so a reader never sees a half-written archive.
    """
    out = Path(output_path)
    system = ssp_system(scenario, controller, fmu_dir)
    ssd, ssvs, fmus, typed = _build(scenario, controller, system, system_outputs)
    fmu_bytes, foreign = {}, set()
    for path, (fmu, comp) in fmus.items():
        if typed.get(comp) and carries_start_values(fmu):
            try:  # the scenario's values as the FMU's own start values (cosim.ssp.defaults)
                fmu_bytes[path] = parameterised_fmu(fmu, typed[comp])
            except (CosimError, OSError, zipfile.BadZipFile, ET.ParseError) as exc:
                raise SspExportError(f"component {comp!r}: {exc}") from None
        else:
            if typed.get(comp):
                foreign.add(comp)
            fmu_bytes[path] = Path(fmu).read_bytes()
    host_lines = host_notes(typed, foreign)
    if out.is_dir():
        raise SspExportError(f"cannot write the SSP to {out}: it is a directory")
    try:
        check_output_dir(out.parent, "folder")
    except OutputError as exc:
        raise SspExportError(f"cannot write the SSP to {out}: {exc}") from None
    try:
        with atomic_write(out, "wb") as fh, zipfile.ZipFile(fh, "w") as zf:
            zf.writestr(_zipinfo(SSD_NAME, zipfile.ZIP_DEFLATED), ssd)
            for path, data in ssvs.items():
                zf.writestr(_zipinfo(path, zipfile.ZIP_DEFLATED), data)
            for path, data in fmu_bytes.items():
                # FMUs are ZIPs already: store them
                zf.writestr(_zipinfo(path, zipfile.ZIP_STORED), data)
    except OutputError as exc:
        raise SspExportError(f"cannot write the SSP to {out}: {exc}") from None
    except OSError as exc:
        raise SspExportError(f"cannot write the SSP to {out}: {exc.strerror or exc}") from None
    if notes is not None:
        notes.extend(host_lines)
    return out
