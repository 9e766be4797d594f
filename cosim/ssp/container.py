"""The scenario's closed loop as one FMI 2.0 Co-Simulation FMU (``emla-cosim export-fmu``).

``export_fmu(scenario, controller, fmu_dir, out)`` puts the four FMUs of the closed loop
(trajectory, controller, load profile, plant: ``cosim.ssp.export.ssp_system``), each
starting with the scenario's values (``cosim.ssp.defaults``), into one FMU Container built
with fmu-manipulation-toolbox (the ``container`` extra; its runtime library steps the
embedded FMUs, it is no part of this project).  The container

* links the FMUs as our master connects them and exposes the loop's signals
  (``cosim.ssp.loop_signals``: ``x``, ``x_ref``, ``v``, ``i_q``, ``i_d``, ``tau_m``,
  ``F_L``, ``u_q``, ``constraint_events``...) as its outputs, with their units and
  descriptions; with ``load_input`` the load profile is left out and ``F_L`` is an input
  the host drives;
* steps them as ``--algorithm`` does: Jacobi in the container's parallel mode (every FMU's
  inputs set, then every FMU stepped), Gauss-Seidel in its sequential mode with the FMUs
  in an order that gives our master's Gauss-Seidel (``sequential_order``);
* has the scenario's duration and step as its ``DefaultExperiment``.

The toolbox's model description is completed here (units, ``UnitDefinitions``, the
scenario in the description; the independent ``time`` variable left out, which FMI
Library reports as an error although FMI 2.0 allows it) and checked by fmpy.  Its build
log is read: the lines it writes for what is intended (an input the interface does not
read, left at its start value; the controller-plant loop at initialisation; the order of
the sequential mode) become one line each of ours, everything else is passed on.  See
docs/container.md.
"""

from __future__ import annotations

import io
import logging
import re
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import replace
from pathlib import Path

from cosim.base.errors import CosimError
from cosim.base.fsio import OutputError, atomic_write, check_output_dir
from cosim.ssp.defaults import parameterised_fmu
from cosim.ssp.export import _build, _read_md, _unit, ssp_system
from cosim.ssp.loop_signals import LOAD_INPUT, Signal, loop_signals
from cosim.system.description import CONTROLLER_FMUS, SystemDescription
from emla_spec.registry import DEFAULT_INTERFACE

TOOL = "fmu-manipulation-toolbox"
_LOGGER = "fmu_manipulation_toolbox"
_MD = "modelDescription.xml"


class ContainerError(CosimError):
    """The closed-loop FMU cannot be built (the message names the value refused)."""


def check_request(scenario, controller: str, out) -> Path:
    """Refuse what cannot be built, before anything is: an unknown controller, a scenario
    with a user's FMUs, an output that is a folder or whose folder is a file."""
    if controller not in CONTROLLER_FMUS:
        raise ContainerError(
            f"--controller {controller!r}: not one of ours ({', '.join(CONTROLLER_FMUS)})"
        )
    own = getattr(scenario, "components", None) or {}
    if own:
        raise ContainerError(
            f"scenario {scenario.path or scenario.name}: its "
            + ", ".join(f"{role} is the user's FMU {Path(c.fmu).name}" for role, c in own.items())
            + " ([components]): export-fmu puts our FMUs into the container; export the "
            "loop with export-ssp instead"
        )
    out = Path(out)
    if out.is_dir():
        raise ContainerError(f"--out {out}: is a folder; give the FMU's file name")
    if out.suffix.lower() != ".fmu":
        raise ContainerError(f"--out {out}: the file name must end in .fmu")
    try:
        check_output_dir(out.parent, "--out folder")
    except OutputError as exc:
        raise ContainerError(str(exc)) from None
    return out


def _toolbox():
    try:
        from fmu_manipulation_toolbox.container import FMUContainer, FMUContainerError
    except ImportError as exc:
        raise ContainerError(
            f"export-fmu needs {TOOL} ({exc}): pip install 'emla-cosim[container]'"
        ) from None
    return FMUContainer, FMUContainerError


def _feedthrough(md) -> bool:
    """Whether an output depends directly on an input (as ``cosim.engine.fmi`` decides)."""
    if not any(v.causality == "input" for v in md.modelVariables):
        return False
    for unknown in md.outputs:
        deps = unknown.dependencies
        if deps is None or any(d.causality == "input" for d in deps):
            return True
    return False


def sequential_order(system: SystemDescription, feedthrough: dict[str, bool]) -> list[str]:
    """The order in which the container's sequential mode (each FMU's inputs set, its step,
    its outputs read, one FMU after the other) gives our master's Gauss-Seidel.

    A connection from a component with direct feedthrough (the controller) needs its
    source stepped first (the command of t_k, computed from the samples of t_k, held after
    the step); one from a component without it (trajectory, load, plant) needs its source
    stepped after the destination (which must see the source's output of t_k, not of
    t_k+1).  Among the orders that meet both, the system's order decides."""
    names = [c.name for c in system.components]
    before: dict[str, set[str]] = {n: set() for n in names}  # n is stepped after these
    for con in system.connections:
        if con.src == con.dst:
            continue
        if feedthrough[con.src]:
            before[con.dst].add(con.src)
        else:
            before[con.src].add(con.dst)
    order: list[str] = []
    while len(order) < len(names):
        ready = [n for n in names if n not in order and before[n] <= set(order)]
        if not ready:
            raise ContainerError(
                "no order of the container's sequential mode gives our Gauss-Seidel for "
                "connections " + ", ".join(str(c) for c in system.connections)
            )
        order.append(ready[0])
    return order


class _ToolLog(logging.Handler):
    """The toolbox's log during a build, kept (not printed)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> _ToolLog:
        log = logging.getLogger(_LOGGER)
        self._saved = (log.level, log.propagate, list(log.handlers))
        log.handlers = [self]
        log.setLevel(logging.INFO)
        log.propagate = False
        return self

    def __exit__(self, *exc: object) -> None:
        log = logging.getLogger(_LOGGER)
        log.setLevel(self._saved[0])
        log.propagate = self._saved[1]
        log.handlers = self._saved[2]


_NOT_CONNECTED = re.compile(r"Input 'Port (\w+)\.fmu/(\w+)' is not connected")


def _read_log(
    records, unread: dict[str, str], order: list[str] | None, interface_key: str
) -> list[str]:
    """Our lines for the toolbox's warnings and errors: the intended ones said as what they
    are, the others passed on as the toolbox wrote them."""
    notes = []
    for r in records:
        if r.levelno < logging.WARNING:
            continue
        text = r.getMessage()
        m = _NOT_CONNECTED.fullmatch(text)
        if m and f"{m[1]}.{m[2]}" in unread:
            name = f"{m[1]}.{m[2]}"
            notes.append(f"note: {name} {unread[name]} ({interface_key} interface)")
        elif text.startswith("Loop of links through the embedded FMU"):
            notes.append(
                "note: the controller and the plant feed each other; the container "
                "propagates their initial values once, as our master does"
            )
        elif text.startswith("Sequential mode: the order of the configuration") and order:
            notes.append(  # the order chosen on purpose (sequential_order)
                f"note: sequential mode, the FMUs stepped in the order {', '.join(order)}: "
                "our Gauss-Seidel (docs/container.md)"
            )
        else:
            notes.append(f"{TOOL}: {r.levelname.lower()}: {text}")
    return notes


def _unread_inputs(system: SystemDescription, mds, load_input: bool) -> dict[str, str]:
    """{component.input: why} of the inputs no connection drives: the command input the
    scenario's interface does not read (the plant's tau_ref, or u_q and u_d)."""
    fed = {(c.dst, c.dst_var) for c in system.connections}
    if load_input:
        fed.add((LOAD_INPUT.component, LOAD_INPUT.variable))
    return {
        f"{c.name}.{v.name}": "is not read by the plant with this interface; it keeps its "
        "start value"
        for c in system.components
        for v in mds[c.name].modelVariables
        if v.causality == "input" and (c.name, v.name) not in fed
    }


def export_fmu(
    scenario,
    controller: str,
    fmu_dir,
    out,
    *,
    load_input: bool = False,
    notes: list | None = None,
) -> Path:
    """Write the scenario's *controller* closed loop as one FMU at *out*; return its path.

    ``load_input``: the load profile left out, the plant's load force an input ``F_L`` of
    the container.  *notes*, if a list, gets one line per thing the user should know
    (inputs left at their start values, what the toolbox reported).  The FMU is written to a
    temporary file beside *out* and renamed into place: a build that fails leaves no file."""
    out = check_request(scenario, controller, out)
    FMUContainer, FMUContainerError = _toolbox()
    system = ssp_system(scenario, controller, fmu_dir)
    _, _, fmus, typed = _build(scenario, controller, system)
    if load_input:
        system = replace(
            system,
            components=[c for c in system.components if c.name != "load"],
            connections=[c for c in system.connections if "load" not in (c.src, c.dst)],
        )
    mds = {c.name: _read_md(c) for c in system.components}
    itf = getattr(scenario, "interface", DEFAULT_INTERFACE)
    outputs = {(c, v.name): v for c, md in mds.items() for v in md.modelVariables}
    signals = loop_signals(
        lambda comp, var: getattr(outputs.get((comp, var)), "causality", None) == "output",
        itf,
    )
    gs = system.algorithm == "gauss-seidel"
    names = [c.name for c in system.components]
    order = sequential_order(system, {n: _feedthrough(mds[n]) for n in names}) if gs else names
    identifier = re.sub(r"\W", "_", out.stem)
    if not identifier[:1].isalpha():
        identifier = f"loop_{identifier}"
    unread = _unread_inputs(system, mds, load_input)
    by_comp = {comp: path for path, (_, comp) in fmus.items()}
    with tempfile.TemporaryDirectory(prefix="emla-container-") as tmp, _ToolLog() as log:
        work = Path(tmp)
        for c in system.components:
            fmu = fmus[by_comp[c.name]][0]
            data = parameterised_fmu(fmu, typed[c.name]) if typed.get(c.name) else None
            (work / f"{c.name}.fmu").write_bytes(data or Path(fmu).read_bytes())
        try:
            box = FMUContainer(identifier, work, fmi_version=2)
            for n in order:
                box.get_fmu(f"{n}.fmu")
            for con in system.connections:
                box.add_link(f"{con.src}.fmu", con.src_var, f"{con.dst}.fmu", con.dst_var)
            for s in signals:
                box.add_output(f"{s.component}.fmu", s.variable, s.name)
            if load_input:
                box.add_input(LOAD_INPUT.name, f"{LOAD_INPUT.component}.fmu", LOAD_INPUT.variable)
            _drop_the_rest(box, mds)
            box.start_time, box.stop_time = 0.0, float(scenario.duration)
            box.make_fmu(f"{identifier}.fmu", step_size=float(system.step_size), sequential=gs)
        except (FMUContainerError, OSError) as exc:
            raise ContainerError(f"{TOOL} could not build {out.name}: {exc}") from None
        built = work / f"{identifier}.fmu"
        data = _completed(built, scenario, controller, system, mds, signals, load_input)
        _validate(data, work)
        with atomic_write(out, "wb") as fh:
            fh.write(data)
    if notes is not None:
        if load_input:
            notes.append(
                "note: the scenario's load is left out: F_L (N) is the container's input, "
                "0 until the host sets it"
            )
        notes.extend(_read_log(log.records, unread, order if gs else None, itf.key))
    return out


def _drop_the_rest(box, mds) -> None:
    """The outputs neither linked nor exposed marked as left out on purpose (the toolbox
    warns of each one otherwise)."""
    ruled = {(p.fmu.name, p.port.name) for p in box.rules}
    for comp, md in mds.items():
        for v in md.modelVariables:
            if v.causality == "output" and (f"{comp}.fmu", v.name) not in ruled:
                box.drop_port(f"{comp}.fmu", v.name)


def _units(mds) -> dict:
    units: dict = {}
    for md in mds.values():
        for u in getattr(md, "unitDefinitions", None) or []:
            units.setdefault(u.name, u)
    return units


def _completed(fmu: Path, scenario, controller, system, mds, signals, load_input) -> bytes:
    """The container's archive with its model description completed (module docstring)."""
    with zipfile.ZipFile(fmu) as zf:
        entries = [(i, zf.read(i)) for i in zf.infolist()]
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info, data in entries:
            if info.filename == _MD:
                root = ET.fromstring(data)
                _describe(root, scenario, controller, system, mds)
                _add_units(root, mds, signals, load_input)
                ET.indent(root, space="  ")
                data = ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"
            dst.writestr(info, data)
    return out.getvalue()


def _describe(root, scenario, controller, system, mds) -> None:
    """The scenario in the description; our tool, author and licences; no time variable."""
    itf = getattr(scenario, "interface", DEFAULT_INTERFACE)
    root.set(
        "description",
        f"emla-cosim closed loop of scenario {scenario.name}: {controller}, {itf.key} "
        f"interface, {system.algorithm}; " + " -> ".join(c.name for c in system.components),
    )
    root.set("generationTool", f"emla-cosim export-fmu ({root.get('generationTool')})")
    root.set("author", getattr(mds.get("plant"), "author", None) or "emla-cosim")
    root.set("license", "MIT (the embedded FMUs); BSD-2-Clause (the container runtime)")
    variables = root.find("ModelVariables")
    # FMI Library (libcosim, ...) reports the independent time variable as missing a start,
    # which FMI 2.0 forbids it to have: left out (a host has its own time)
    if (
        variables is not None
        and len(variables)
        and variables[0].get("causality") == ("independent")
    ):
        variables.remove(variables[0])
        for u in root.iterfind("ModelStructure/*/Unknown"):
            u.set("index", str(int(u.get("index", "1")) - 1))


def _add_units(root, mds, signals: list[Signal], load_input: bool) -> None:
    """Units on the exposed and linked Real variables, with their ``UnitDefinitions``."""
    src = {(c, v.name): v for c, md in mds.items() for v in md.modelVariables}
    of_name = {s.name: src[(s.component, s.variable)] for s in signals}
    if load_input:
        of_name[LOAD_INPUT.name] = src[(LOAD_INPUT.component, LOAD_INPUT.variable)]
    units = _units(mds)
    used: list[str] = []
    for sv in root.iterfind("ModelVariables/ScalarVariable"):
        name = sv.get("name", "")
        comp, _, var = name.partition(".")
        v = of_name.get(name) or src.get((comp, var))  # an output, or a link's copy
        real = sv.find("Real")
        unit = _unit(v) if v is not None and real is not None else None
        if real is not None and unit is not None and unit in units:
            real.set("unit", unit)
            if unit not in used:
                used.append(unit)
    if used:
        defs = ET.Element("UnitDefinitions")
        for name in used:
            _unit_definition(defs, units[name])
        cosim = root.find("CoSimulation")
        root.insert(list(root).index(cosim) + 1 if cosim is not None else 0, defs)


def _unit_definition(parent, unit) -> None:
    u = ET.SubElement(parent, "Unit", name=unit.name)
    bu = unit.baseUnit
    attrs = {}
    if bu is not None:
        for key in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
            val = int(getattr(bu, key, 0) or 0)
            if val:
                attrs[key] = str(val)
        if float(getattr(bu, "factor", 1.0) or 1.0) != 1.0:
            attrs["factor"] = repr(float(bu.factor))
        if float(getattr(bu, "offset", 0.0) or 0.0) != 0.0:
            attrs["offset"] = repr(float(bu.offset))
    ET.SubElement(u, "BaseUnit", attrs)


def _validate(data: bytes, work: Path) -> None:
    from fmpy import read_model_description

    probe = work / "probe.fmu"
    probe.write_bytes(data)
    try:
        read_model_description(str(probe), validate=True)
    except Exception as exc:  # fmpy raises ValidationError or plain Exception
        raise ContainerError(f"the container's model description is not valid: {exc}") from None
