"""SSP parameter sets (``.ssv``) and the XML vocabulary the export shares with them: the
SSP 1.0 namespaces, units as SSC elements, a parameter set written for one component's
values (a tuning's gains), read back with each value's declared type, and read out of an
archive.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from cosim.base.archive import MAX_XML_BYTES, open_archive, parse_xml, read_member
from cosim.base.errors import CosimError
from cosim.base.fsio import InputTooLarge, read_bounded, write_bytes

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
#: name of the parameter set in every .ssv (``ecos simulate --parameterSet scenario``)
PARAMETER_SET = "scenario"
SSD_NAME = "SystemStructure.ssd"
_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
for _prefix, _uri in (("ssd", SSD_NS), ("ssc", SSC_NS), ("ssv", SSV_NS)):
    # ecos (pugixml) matches element names literally: every writer of these files, a
    # tuning's .ssv too, needs exactly these prefixes (ElementTree's default is ns0)
    ET.register_namespace(_prefix, _uri)


class SspExportError(CosimError):
    """The SSP archive could not be written (missing FMU, bad parameter, unwritable path)."""


def _q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def parse_value(type_: str, text: str):
    """Inverse of the .ssv value formatting (``read_parameter_sets``)."""
    if type_ == "Real":
        return float(text)
    if type_ == "Integer":
        return int(text)
    if type_ == "Boolean":
        return text.strip() in ("true", "1")
    return text


def _unit_element(parent, unit) -> None:
    u = ET.SubElement(parent, _q(SSC_NS, "Unit"), name=unit.name)
    bu = unit.baseUnit
    attrs = {}
    if bu is not None:
        for key in _BASE_UNITS:
            val = int(getattr(bu, key, 0) or 0)
            if val:
                attrs[key] = str(val)
        factor = float(getattr(bu, "factor", 1.0) or 1.0)
        offset = float(getattr(bu, "offset", 0.0) or 0.0)
        if factor != 1.0:
            attrs["factor"] = repr(factor)
        if offset != 0.0:
            attrs["offset"] = repr(offset)
    ET.SubElement(u, _q(SSC_NS, "BaseUnit"), attrs)


def _ssv(component: str, entries: list, units: dict) -> bytes:
    """SSP 1.0 parameter set: entries = [(name, type, text, unit or None)]."""
    root = ET.Element(
        _q(SSV_NS, "ParameterSet"),
        version="1.0",
        name=PARAMETER_SET,
        description=f"scenario parameter values for component {component}",
    )
    params = ET.SubElement(root, _q(SSV_NS, "Parameters"))
    used = []
    for name, type_, text, unit in entries:
        p = ET.SubElement(params, _q(SSV_NS, "Parameter"), name=name)
        attrs = {"value": text}
        if type_ == "Real" and unit is not None:
            attrs["unit"] = unit
            if unit not in used:
                used.append(unit)
        ET.SubElement(p, _q(SSV_NS, type_), attrs)
    if used:
        uel = ET.SubElement(root, _q(SSV_NS, "Units"))
        for unit in used:
            _unit_element(uel, units[unit])
    return _tostring(root)


def _tostring(root) -> bytes:
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def read_parameter_sets(ssp_path) -> dict[str | None, dict[str, Any]]:
    """{component: {parameter: value}} from the archive's bound .ssv files (typed); a
    Component without a name is under None."""

    ns = {"ssd": SSD_NS, "ssv": SSV_NS}
    result: dict[str | None, dict[str, Any]] = {}
    with open_archive(ssp_path, required=SSD_NAME) as zf:  # the archive guard
        root = parse_xml(read_member(zf, SSD_NAME, ssp_path), f"{ssp_path}: {SSD_NAME}")
        for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", ns):
            values = {}
            for b in comp.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", ns):
                source = b.get("source") or ""
                ps = parse_xml(read_member(zf, source, ssp_path), f"{ssp_path}: {source}")
                values.update(_parameters_of(ps, f"{ssp_path}: {source}"))
            result[comp.get("name")] = values
    return result


def _parameters_of(root, where: str) -> dict:
    values = {}
    for p in root.iterfind(f"{{{SSV_NS}}}Parameters/{{{SSV_NS}}}Parameter"):
        typed = list(p)
        if len(typed) != 1:
            raise CosimError(
                f"{where}: parameter {p.get('name')!r} needs exactly one typed value element"
            )
        type_ = typed[0].tag.rpartition("}")[2]
        try:
            values[p.get("name")] = parse_value(type_, typed[0].get("value"))
        except (TypeError, ValueError) as exc:
            raise CosimError(f"{where}: parameter {p.get('name')!r}: {exc}") from None
    return values


def write_parameter_set(path, component: str, values: dict) -> Path:
    """A standalone SSP 1.0 .ssv with ``values`` for ``component`` (types from the values).

    ``emla-cosim tune`` writes its best gains this way; ``emla-cosim run --gains`` and
    ``export-ssp --gains`` read it back with ``read_parameter_set``.
    """
    entries = []
    for name, v in values.items():
        if isinstance(v, bool):
            entries.append((name, "Boolean", "true" if v else "false", None))
        elif isinstance(v, int):
            entries.append((name, "Integer", str(v), None))
        elif isinstance(v, float):
            if not math.isfinite(v):
                raise SspExportError(f"parameter {component}.{name}={v!r} is not finite")
            entries.append((name, "Real", repr(v), None))
        elif isinstance(v, str):
            entries.append((name, "String", v, None))
        else:
            raise SspExportError(f"parameter {component}.{name}={v!r}: unsupported type")
    path = Path(path)
    write_bytes(path, _ssv(component, entries, {}))
    return path


def read_parameter_set(path) -> dict:
    """{parameter: value} of a standalone .ssv (DOCTYPE/entities refused, never expanded)."""

    path = Path(path)
    try:  # bounded by reading: a device or FIFO reports no size
        data = read_bounded(path, MAX_XML_BYTES)
    except InputTooLarge as exc:
        raise CosimError(f"parameter set {path}: XML of {exc}") from None
    except OSError as exc:
        raise CosimError(f"cannot read parameter set {path}: {exc.strerror or exc}") from None
    root = parse_xml(data, f"parameter set {path}")
    if root.tag != f"{{{SSV_NS}}}ParameterSet" or root.get("version", "1.0") != "1.0":
        raise CosimError(
            f"parameter set {path}: root element {root.tag!r} version="
            f"{root.get('version')!r} is not an SSP 1.0 ssv:ParameterSet"
        )
    return _parameters_of(root, f"parameter set {path}")
