"""The scenario's values as the start values of the FMUs in an exported SSP.

SSP hosts differ in what they do with an archive's parameter bindings when run without
options: libcosim applies every bound set, ecos applies a set only when it is named
(``ecos simulate --parameterSet scenario``), and fmpy's ``simulate_ssp`` applies none (and
no String value at all).  So that every host runs the scenario without options, the
archive's copy of each of our FMUs is parameterised: its ``modelDescription.xml`` gets the
scenario's values as the parameters' ``start`` attributes, and the file
``resources/start_values.json`` (``fmu_src.base.START_VALUES_FILE``) makes the FMU start
with them (``CoreSlave._apply_start_values``).  The bound parameter sets stay, with the
same values: a host that applies them sets what the FMU already starts with, and a user
can still bind other values.

An FMU that is not one of ours (a scenario's own component, ``cosim.experiment.byo``) cannot be
told its start values this way; it goes into the archive unchanged and gets its values
only from the parameter set (``host_notes`` says so).

A parameterised copy is deterministic: the original's entries in their order with their
timestamps, the model description rewritten, the JSON file added with the archive's
fixed timestamp.
"""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from cosim.base.errors import CosimError
from fmu_src.base import START_VALUES_FILE

MD_NAME = "modelDescription.xml"
START_VALUES_MEMBER = f"resources/{START_VALUES_FILE}"
# the archive's fixed ZIP timestamp (cosim.ssp.export): the same inputs give the same bytes
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_MARKER = b"START_VALUES_FILE"


def carries_start_values(fmu) -> bool:
    """Whether *fmu* reads ``resources/start_values.json`` (an FMU built from fmu_src)."""
    try:
        with zipfile.ZipFile(fmu) as zf:
            return _MARKER in zf.read("resources/fmu_src/base.py")
    except (OSError, KeyError, zipfile.BadZipFile):
        return False


def start_text(type_: str, value) -> str:
    """A value as the text of a model description's ``start`` attribute."""
    if type_ == "Real":
        return repr(float(value))
    if type_ == "Integer":
        return str(int(value))
    if type_ == "Boolean":
        return "true" if value else "false"
    return str(value)


def json_value(type_: str, value):
    """A value as ``start_values.json`` holds it (the FMU checks the JSON type)."""
    if type_ == "Real":
        return float(value)
    if type_ == "Integer":
        return int(value)
    if type_ == "Boolean":
        return bool(value)
    return str(value)


def _model_description(data: bytes, values: dict, where: str) -> bytes:
    root = ET.fromstring(data)
    found = set()
    for sv in root.iterfind("ModelVariables/ScalarVariable"):
        name = sv.get("name")
        if name not in values:
            continue
        type_, value = values[name]
        typed = [child for child in sv if child.tag in ("Real", "Integer", "Boolean", "String")]
        if len(typed) != 1 or typed[0].tag != type_:
            raise CosimError(f"{where}: variable {name!r} is not of type {type_}")
        typed[0].set("start", start_text(type_, value))
        found.add(name)
    missing = sorted(set(values) - found)
    if missing:
        raise CosimError(f"{where}: no variable(s) {', '.join(missing)} in {MD_NAME}")
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def parameterised_fmu(fmu, values: dict) -> bytes:
    """The bytes of a copy of *fmu* that starts with ``values`` ({name: (type, value)})."""
    fmu = Path(fmu)
    src = zipfile.ZipFile(fmu)
    out = io.BytesIO()
    with src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename == START_VALUES_MEMBER:
                continue  # replaced below
            data = src.read(info)
            if info.filename == MD_NAME:
                data = _model_description(data, values, str(fmu))
            dst.writestr(_copy_info(info), data)
            if info.filename == MD_NAME:
                text = (
                    json.dumps(
                        {n: json_value(t, v) for n, (t, v) in values.items()},
                        indent=1,
                        sort_keys=True,
                    )
                    + "\n"
                )
                zi = zipfile.ZipInfo(START_VALUES_MEMBER, date_time=_ZIP_DATE)
                zi.compress_type = zipfile.ZIP_DEFLATED
                zi.external_attr = 0o644 << 16
                dst.writestr(zi, text.encode("utf-8"))
    return out.getvalue()


def _copy_info(info: zipfile.ZipInfo) -> zipfile.ZipInfo:
    zi = zipfile.ZipInfo(info.filename, date_time=info.date_time)
    zi.compress_type = info.compress_type
    zi.external_attr = info.external_attr
    zi.create_system = info.create_system
    return zi


def read_start_values(fmu_bytes_or_path) -> dict:
    """{name: value} of a parameterised FMU's ``start_values.json`` ({} if it has none)."""
    src = fmu_bytes_or_path
    if isinstance(src, (bytes, bytearray)):
        src = io.BytesIO(src)
    with zipfile.ZipFile(src) as zf:
        if START_VALUES_MEMBER not in zf.namelist():
            return {}
        return json.loads(zf.read(START_VALUES_MEMBER))


def host_notes(values_by_component: dict, foreign: set) -> list[str]:
    """One line per thing an SSP host cannot apply from the archive without options.

    ``values_by_component``: {component: {name: (type, value)}} of the parameter sets;
    ``foreign``: components whose FMU cannot carry start values (not built from fmu_src).
    """
    notes = []
    for comp in sorted(foreign):
        if values_by_component.get(comp):
            names = ", ".join(f"{comp}.{n}" for n in values_by_component[comp])
            notes.append(
                f"note: {names} reach {comp!r} (not an emla-cosim FMU) only "
                "through its parameter set: libcosim applies it, ecos only with "
                "--parameterSet scenario, fmpy's simulate_ssp not at all"
            )
    strings = [
        f"{comp}.{n}"
        for comp, vals in values_by_component.items()
        for n, (t, _) in vals.items()
        if t == "String"
    ]
    if strings:
        carried = all(
            comp not in foreign
            for comp, vals in values_by_component.items()
            if any(t == "String" for t, _ in vals.values())
        )
        how = "the FMUs start with them, so a plain run has them; " if carried else ""
        notes.append(
            f"note: String values {', '.join(strings)}: {how}fmpy's simulate_ssp "
            "cannot set a String from a parameter set ('Unsupported type: "
            "String')"
        )
    return notes
