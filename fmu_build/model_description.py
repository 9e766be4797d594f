"""modelDescription.xml post-processing (docs/fmi-build.md, "What the post-processing
does"): units and UnitDefinitions, min/max and start values from the variable table,
descriptions, the CoSimulation capability flags, DefaultExperiment and ModelStructure;
the table and the slave's registered variables are checked against each other."""

from __future__ import annotations

import hashlib
import math
import os
import re
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from fmu_src.vartable import UNITS, Var, effective_initial

from .specs import DEFAULT_CAPABILITIES, DEFAULT_EXPERIMENT, FmuBuildError

# Child order of fmiModelDescription (FMI 2.0 schema).
_ORDER = (
    "ModelExchange",
    "CoSimulation",
    "UnitDefinitions",
    "TypeDefinitions",
    "LogCategories",
    "DefaultExperiment",
    "VendorAnnotations",
    "ModelVariables",
    "ModelStructure",
)
_TYPE_ATTR_ORDER = (
    "declaredType",
    "quantity",
    "unit",
    "displayUnit",
    "relativeQuantity",
    "min",
    "max",
    "nominal",
    "unbounded",
    "start",
)


def _num(value, vtype: str) -> str:
    if vtype == "Integer":
        return str(int(value))
    return repr(float(value))  # shortest string that round-trips exactly


def _insert(root: ET.Element, elem: ET.Element, order: Sequence[str] = _ORDER) -> None:
    """Insert/replace a top-level element at its schema position (*order*: the schema's
    child order, FMI 2.0's by default; ``model_description3`` gives FMI 3.0's)."""
    for old in root.findall(elem.tag):
        root.remove(old)
    rank = order.index(elem.tag)
    pos = 0
    for i, child in enumerate(list(root)):
        if child.tag in order and order.index(child.tag) < rank:
            pos = i + 1
    root.insert(pos, elem)


def postprocess_model_description(
    xml: bytes,
    table: Sequence[Var] | None,
    capabilities: Mapping[str, bool] | None = None,
    default_experiment: Mapping[str, float] | None = None,
) -> bytes:
    """Return the fixed-up modelDescription.xml (see the module docstring)."""
    root = ET.fromstring(xml)
    problems: list[str] = []
    caps = dict(DEFAULT_CAPABILITIES, **(capabilities or {}))
    cs = root.find("CoSimulation")
    if cs is None:
        raise FmuBuildError("modelDescription.xml has no CoSimulation element")
    for key, value in caps.items():
        cs.set(key, "true" if value else "false")

    # (pythonfmu writes ModelVariables, and a name on every ScalarVariable, which
    # ElementTree's types leave optional: the ignores below are for that)
    svs = root.find("ModelVariables").findall("ScalarVariable")  # type: ignore[union-attr]
    by_name = {sv.get("name"): sv for sv in svs}
    index = {sv.get("name"): i + 1 for i, sv in enumerate(svs)}
    tvars = {v.name: v for v in (table or ())}
    if table is not None:
        missing = sorted(set(tvars) - set(by_name))
        extra = sorted(set(by_name) - set(tvars))  # type: ignore[type-var]
        if missing:
            problems.append(f"table variables not registered by the slave: {missing}")
        if extra:
            problems.append(f"slave variables not in the table: {extra}")

    used_units: list[str] = []
    for sv in svs:
        name = sv.get("name")
        v = tvars.get(name)  # type: ignore[arg-type]
        if v is None:
            if not (sv.get("description") or "").strip():
                problems.append(f"{name}: no description")
            continue
        typ = sv[0]
        if typ.tag != v.type:
            problems.append(f"{name}: type {typ.tag} in XML but {v.type} in the table")
            continue
        for key in ("causality", "variability"):
            xml_value = sv.get(key) or ("local" if key == "causality" else "continuous")
            if xml_value != getattr(v, key):
                problems.append(f"{name}: {key}={xml_value} in XML but {getattr(v, key)} in table")
        sv.set("description", v.description)
        attrs = dict(typ.attrib)
        if v.unit is not None:
            attrs["unit"] = v.unit
            if v.unit not in used_units:
                used_units.append(v.unit)
        for bound in ("min", "max"):
            b = getattr(v, bound)
            if b is not None:
                attrs[bound] = _num(b, v.type)
        if "start" in attrs and v.type in ("Real", "Integer") and v.start is not None:
            xml_start = float(attrs["start"])
            if not math.isclose(xml_start, float(v.start), rel_tol=1e-15, abs_tol=0.0):
                problems.append(
                    f"{name}: slave attribute value {attrs['start']} at build time differs "
                    f"from the table start {v.start!r}"
                )
            attrs["start"] = _num(v.start, v.type)
        typ.attrib.clear()
        for key in _TYPE_ATTR_ORDER:
            if key in attrs:
                typ.set(key, attrs.pop(key))
        for key, value in attrs.items():
            typ.set(key, value)

    if used_units:
        unit_defs = ET.Element("UnitDefinitions")
        for unit in sorted(used_units):
            u = ET.SubElement(unit_defs, "Unit", name=unit)
            ET.SubElement(u, "BaseUnit", {k: str(e) for k, e in UNITS[unit].items()})
        _insert(root, unit_defs)
    else:
        for old in root.findall("UnitDefinitions"):
            root.remove(old)

    exp = dict(DEFAULT_EXPERIMENT, **(default_experiment or {}))
    _insert(root, ET.Element("DefaultExperiment", {k: repr(float(x)) for k, x in exp.items()}))

    # ModelStructure (FMI 2.0 section 2.2.8, co-simulation):
    #  Outputs:         every causality="output" variable
    #  InitialUnknowns: outputs with initial approx/calculated + calculatedParameters
    def deps(names: Iterable[str] | None) -> dict[str, str]:
        if names is None:
            return {}  # attribute absent = depends on all knowns
        return {"dependencies": " ".join(str(i) for i in sorted(index[n] for n in names))}

    outputs, initial_unknowns = [], []
    for sv in svs:
        name = sv.get("name")
        v = tvars.get(name)  # type: ignore[arg-type]
        causality = sv.get("causality") or "local"
        if v is not None:
            initial = effective_initial(v)
        else:
            initial = sv.get("initial") or ("calculated" if causality == "output" else None)
        if causality == "output":
            outputs.append((index[name], deps(v.depends_on if v else None)))
        if (causality == "output" and initial in ("approx", "calculated")) or (
            causality == "calculatedParameter"
        ):
            initial_unknowns.append((index[name], deps(v.initial_depends_on if v else None)))
    structure = ET.Element("ModelStructure")
    for tag, unknowns in (("Outputs", outputs), ("InitialUnknowns", initial_unknowns)):
        if unknowns:
            node = ET.SubElement(structure, tag)
            for i, attrs in sorted(unknowns):
                ET.SubElement(node, "Unknown", {"index": str(i), **attrs})
    _insert(root, structure)

    if problems:
        raise FmuBuildError(
            "modelDescription.xml post-processing failed:\n  " + "\n  ".join(problems)
        )
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + body + "\n").encode("utf-8")


#: the fixed timestamp of every zip member (the earliest a zip can hold): the FMU's bytes
#: do not depend on when it was built
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
#: namespace of the GUIDs derived from an FMU's content (uuid5)
GUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "https://emla-cosim/fmu-guid")
_GUID_RE = re.compile(rb'guid="[^"]*"')


def _token_re(token: bytes) -> re.Pattern[bytes]:
    return _GUID_RE if token == b"guid" else re.compile(rb"\b" + token + rb'="[^"]*"')


_DATE_RE = re.compile(rb'\s+generationDateAndTime="[^"]*"')


def content_guid(
    model_description: bytes, members: Mapping[str, bytes], token: bytes = b"guid"
) -> str:
    """A GUID from the FMU's content: uuid5 of the SHA-256 of the modelDescription.xml
    without its guid and generation date, and of every other member (name and bytes,
    sorted by name) except the generated ``documentation/`` (made from the description
    and showing the GUID).  The same sources give the same GUID; any change another.
    *token*: the attribute that holds it (FMI 3.0: ``instantiationToken``)."""
    h = hashlib.sha256()
    h.update(_DATE_RE.sub(b"", _token_re(token).sub(token + b'=""', model_description)))
    for name in sorted(n for n in members if not n.startswith("documentation/")):
        data = members[name]
        h.update(b"\0" + name.encode("utf-8") + b"\0" + str(len(data)).encode() + b"\0")
        h.update(data)
    return "{" + str(uuid.uuid5(GUID_NAMESPACE, h.hexdigest())) + "}"


def _member(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.create_system = 3  # Unix, so the mode below is read
    info.external_attr = 0o100644 << 16
    return info


def rewrite_model_description(
    fmu: Path, transform, extra=None, replace=None, add=None, drop=(), token: bytes = b"guid"
) -> None:
    """Rewrite the *fmu* zip reproducibly: modelDescription.xml = ``transform(old)`` with
    the generation date removed and a GUID from the content (:func:`content_guid`), plus
    ``extra(new_md) -> {name: bytes}`` members (e.g. documentation/index.html); every
    member with the fixed date :data:`ZIP_DATE`, mode 0644, deflated, modelDescription.xml
    first and the others sorted by name.  ``replace`` ({name: bytes}) replaces existing
    members before the GUID is computed (the FMU binary, fmu_build.bridge); ``add``
    ({name: bytes}) adds new members before it (the compiled step, fmu_build.compiled);
    the members whose names start with one of ``drop`` are left out.  ``token``: the
    attribute of the GUID (FMI 3.0: ``instantiationToken``)."""
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zin:
        members = {
            info.filename: zin.read(info)
            for info in zin.infolist()
            if info.filename != "modelDescription.xml"
            and not info.is_dir()
            and not info.filename.startswith(tuple(drop))
        }
    for name, data in (replace or {}).items():
        if name not in members:
            raise FmuBuildError(f"{fmu} has no member {name} to replace")
        members[name] = data
    for name, data in (add or {}).items():
        if name in members:
            raise FmuBuildError(f"{fmu} already has a member {name}")
        members[name] = data
    with zipfile.ZipFile(fmu) as zin:
        new_md = _DATE_RE.sub(b"", transform(zin.read("modelDescription.xml")))
    empty = token + b'=""'
    new_md = _token_re(token).sub(empty, new_md, count=1)
    guid = content_guid(new_md, members, token)
    new_md = new_md.replace(empty, token + f'="{guid}"'.encode(), 1)
    if extra is not None:  # generated members may show the GUID: render them with it
        members.update(extra(new_md))
    fd, tmp = tempfile.mkstemp(suffix=".fmu", dir=fmu.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w") as zout:
            zout.writestr(_member("modelDescription.xml"), new_md)
            for name in sorted(members):
                zout.writestr(_member(name), members[name])
        os.chmod(tmp, 0o644)
        os.replace(tmp, fmu)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
