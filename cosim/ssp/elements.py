"""The SSP reader's XML layer: one archive's SSD and parameter sets parsed through the
guarded XML path (``cosim.base.archive``), elements checked against the children and
attributes SSP 1.0 allows, values converted with messages that name the element, the
attribute and the value (``SspImportError``).
"""

from __future__ import annotations

import math
from pathlib import Path

from cosim.base.archive import parse_xml
from cosim.base.errors import CosimError
from cosim.base.paths import PathRefused, inside, relative_path
from cosim.base.values import ValueRefused, check_int32
from cosim.ssp.parameter_sets import SSV_NS


class SspImportError(CosimError):
    """The SSP archive cannot be run by our master (the message names the element)."""


FMU_TYPE = "application/x-fmu-sharedlibrary"
PARAMETER_SET_TYPE = "application/x-ssp-parameter-set"
_IGNORED = {
    "ElementGeometry",
    "SystemGeometry",
    "GraphicalElements",
    "Annotations",
    "ConnectionGeometry",
    "ConnectorGeometry",
}


_KIND_CAUSALITY = {
    "input": "input",
    "output": "output",
    "parameter": "parameter",
    "calculatedParameter": "calculatedParameter",
}


def _tag(el) -> str:
    return el.tag.rpartition("}")[2]


def _ns(el) -> str:
    return el.tag[1:].partition("}")[0] if el.tag.startswith("{") else ""


def _float(where: str, name: str, text) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise SspImportError(f"{where}: {name}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise SspImportError(f"{where}: {name}={text!r} is not finite")
    return value


def _bool(where: str, name: str, text, default: bool = False) -> bool:
    if text is None:
        return default
    if text.strip() in ("true", "1"):
        return True
    if text.strip() in ("false", "0"):
        return False
    raise SspImportError(f"{where}: {name}={text!r}: expected true or false")


class _Reader:
    def __init__(self, path: Path, folder: Path):
        self.path = path
        self.folder = folder
        self.units: dict = {}  # SSD-level ssc:Units: name -> fmpy-like Unit

    def where(self, what: str) -> str:
        return f"{self.path}: {what}"

    # --- files in the archive ----------------------------------------------------------
    def member(self, source: str, what: str) -> Path:
        """The extracted file an SSP ``source`` names: the archive path rule
        (``cosim.base.paths``) on the decoded URI reference, then the file looked up inside the
        extraction folder only; nothing outside the archive is opened or tested."""
        src = (source or "").strip()
        if not src:
            raise SspImportError(self.where(f"{what} has no source"))
        try:
            rel = relative_path(src, f"{what} source", uri=True)
            target = inside(self.folder, rel, f"{what} source")
        except PathRefused as exc:
            raise SspImportError(self.where(str(exc))) from None
        if not target.is_file():
            raise SspImportError(self.where(f"{what} source={src!r}: no such file in the archive"))
        return target

    def xml(self, target: Path, what: str):
        try:
            data = target.read_bytes()
        except OSError as exc:
            raise SspImportError(self.where(f"{what}: {exc.strerror or exc}")) from None
        return parse_xml(data, self.where(target.relative_to(self.folder).as_posix()))

    # --- units ---------------------------------------------------------------------------
    def read_units(self, el) -> dict:
        from fmpy.model_description import BaseUnit, Unit

        out = {}
        for u in el:
            if _tag(u) != "Unit":
                continue
            unit = Unit(name=u.get("name"))
            for b in u:
                if _tag(b) == "BaseUnit":
                    bu = BaseUnit()
                    for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
                        if b.get(k) is not None:
                            try:
                                setattr(bu, k, int(b.get(k)))
                            except ValueError:
                                raise SspImportError(
                                    self.where(
                                        f"unit {unit.name!r} BaseUnit {k}={b.get(k)!r}: expected "
                                        "an integer exponent"
                                    )
                                ) from None
                    bu.factor = _float(
                        self.where(f"unit {unit.name!r}"), "factor", b.get("factor", "1.0")
                    )
                    bu.offset = _float(
                        self.where(f"unit {unit.name!r}"), "offset", b.get("offset", "0.0")
                    )
                    unit.baseUnit = bu
            out[unit.name] = unit
        return out

    # --- parameter sets ------------------------------------------------------------------
    def parameter_set(self, root, what: str) -> list:
        """[(name, type, value, unit)] of an ssv:ParameterSet element."""
        if _tag(root) != "ParameterSet" or _ns(root) != SSV_NS:
            raise SspImportError(
                self.where(f"{what}: not an SSP 1.0 ParameterSet (root element {root.tag!r})")
            )
        ver = root.get("version")
        if ver not in ("1.0", None):
            raise SspImportError(
                self.where(f"{what}: ParameterSet version={ver!r}: only SSP 1.0 is supported")
            )
        units = {}
        for child in root:
            if _tag(child) == "Units":
                units = self.read_units(child)
        out = []
        for params in root:
            if _tag(params) != "Parameters":
                continue
            for p in params:
                if _tag(p) != "Parameter":
                    continue
                name = p.get("name")
                typed = [c for c in p if _tag(c) not in ("Annotations",)]
                if len(typed) != 1:
                    raise SspImportError(
                        self.where(
                            f"{what}: parameter {name!r} needs exactly one typed value element"
                        )
                    )
                t = _tag(typed[0])
                text = typed[0].get("value")
                pw = self.where(f"{what}: parameter {name!r}")
                value: float | int | bool | str
                if t == "Real":
                    value = _float(pw, "value", text)
                elif t == "Integer":
                    try:
                        value = int(text)
                    except (TypeError, ValueError):
                        raise SspImportError(f"{pw}: value={text!r} is not an integer") from None

                    try:
                        check_int32(pw, "value", value)
                    except ValueRefused as exc:
                        raise SspImportError(str(exc)) from None
                elif t == "Boolean":
                    value = _bool(pw, "value", text)
                elif t == "String":
                    value = "" if text is None else text
                else:
                    raise SspImportError(
                        f"{pw}: {t} parameter values are not supported "
                        "(Real, Integer, Boolean, String)"
                    )
                unit = typed[0].get("unit") if t == "Real" else None
                out.append((name, t, value, unit, {**self.units, **units}))
        return out

    def bindings(self, el, what: str) -> list:
        """[(prefix, entries)] of a ParameterBindings element."""
        out = []
        for b in el:
            if _tag(b) != "ParameterBinding":
                continue
            bw = f"{what} ParameterBinding"
            type_ = b.get("type", PARAMETER_SET_TYPE)
            if type_ != PARAMETER_SET_TYPE:
                raise SspImportError(
                    self.where(f"{bw} type={type_!r}: only {PARAMETER_SET_TYPE} is supported")
                )
            if b.get("sourceBase", "SSD") != "SSD":
                raise SspImportError(
                    self.where(
                        f"{bw} sourceBase={b.get('sourceBase')!r}: "
                        'only sourceBase="SSD" is supported'
                    )
                )
            for child in b:
                if _tag(child) == "ParameterMapping":
                    raise SspImportError(
                        self.where(
                            f"{bw}: ParameterMapping is not supported (bind the values by name)"
                        )
                    )
            source = b.get("source")
            if source:
                target = self.member(source, bw)
                root = self.xml(target, bw)
                entries = self.parameter_set(root, f"{bw} {source}")
            else:
                inline = [c for c in b if _tag(c) == "ParameterValues"]
                sets = [c for v in inline for c in v]
                if len(sets) != 1:
                    raise SspImportError(
                        self.where(f"{bw}: no source and no inline ParameterValues/ParameterSet")
                    )
                entries = self.parameter_set(sets[0], f"{bw} (inline)")
            out.append((b.get("prefix", ""), entries))
        return out


def _check_children(reader: _Reader, el, allowed: set, what: str) -> None:
    for child in el:
        t = _tag(child)
        if t in allowed or t in _IGNORED:
            continue
        raise SspImportError(reader.where(f"{what}: element <{t}> is not supported"))
