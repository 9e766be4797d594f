"""Build the project's FMI 2.0 co-simulation FMUs with pythonfmu, fix up their
modelDescription.xml and validate them with fmpy.

    python build_fmu.py [--dest build/fmus] [NAME ...]

Each FMU is one :class:`FmuSpec` entry in :data:`FMUS` (script + table +
bundled package dirs).  See docs/fmi-build.md for what the post-processing
does and why.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent
if str(REPO) not in sys.path:  # fmu scripts import fmu_src / project packages
    sys.path.insert(0, str(REPO))

from fmu_src.vartable import FIXED_STEP, UNITS, Var, check_table, effective_initial  # noqa: E402

#: Package dirs bundled into every FMU (resources/<name>/, importable in the FMU).
ALWAYS_BUNDLED = ("fmu_src",)

#: CoSimulation capability flags written into every FMU (see docs/fmi-build.md):
#: all project FMUs run at the fixed step FIXED_STEP and reject other steps;
#: pythonfmu 0.7.0 implements fmi2Get/SetFMUstate and (de)serialisation via
#: Fmi2Slave._get_fmu_state/_set_fmu_state + JSON; the FMU needs a Python
#: interpreter (libpython) from the host, hence needsExecutionTool.
DEFAULT_CAPABILITIES: dict[str, bool] = {
    "needsExecutionTool": True,
    "canHandleVariableCommunicationStepSize": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
}

DEFAULT_EXPERIMENT = {"startTime": 0.0, "stepSize": FIXED_STEP}


@dataclass(frozen=True)
class FmuSpec:
    """One FMU of the project.

    script:   slave script (path relative to the repo root)
    table:    name of the variable table in the script module, or the table itself
    packages: package dirs (relative to the repo root) bundled into resources/
    capabilities: overrides of DEFAULT_CAPABILITIES
    """

    script: str
    table: str | Sequence[Var] = "TABLE"
    packages: tuple[str, ...] = ()
    capabilities: Mapping[str, bool] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return Path(self.script).stem


#: Every FMU built by ``python build_fmu.py``.  Adding an FMU = adding an entry.
FMUS: list[FmuSpec] = [
    FmuSpec("tests/fixtures/lag_fmu.py"),
]


class FmuBuildError(RuntimeError):
    """Building, post-processing or validating an FMU failed."""


# --------------------------------------------------------------------------
# table loading
# --------------------------------------------------------------------------


def load_table(script: Path, attr: str = "TABLE") -> tuple[Var, ...] | None:
    """Import *script* (under a private module name) and return its ``attr``."""
    name = f"_build_fmu_{script.stem}"
    spec = importlib.util.spec_from_file_location(name, script)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(script.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(script.parent))
    table = getattr(module, attr, None)
    return None if table is None else check_table(table)


# --------------------------------------------------------------------------
# modelDescription.xml post-processing
# --------------------------------------------------------------------------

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


def _insert(root: ET.Element, elem: ET.Element) -> None:
    """Insert/replace a top-level element at its schema position."""
    for old in root.findall(elem.tag):
        root.remove(old)
    rank = _ORDER.index(elem.tag)
    pos = 0
    for i, child in enumerate(list(root)):
        if child.tag in _ORDER and _ORDER.index(child.tag) < rank:
            pos = i + 1
    root.insert(pos, elem)


def postprocess_model_description(
    xml: bytes,
    table: Sequence[Var] | None,
    capabilities: Mapping[str, bool] | None = None,
    default_experiment: Mapping[str, float] | None = None,
) -> bytes:
    """Return the fixed-up modelDescription.xml (see module docstring)."""
    root = ET.fromstring(xml)
    problems: list[str] = []
    caps = dict(DEFAULT_CAPABILITIES, **(capabilities or {}))
    cs = root.find("CoSimulation")
    if cs is None:
        raise FmuBuildError("modelDescription.xml has no CoSimulation element")
    for key, value in caps.items():
        cs.set(key, "true" if value else "false")

    svs = root.find("ModelVariables").findall("ScalarVariable")
    by_name = {sv.get("name"): sv for sv in svs}
    index = {sv.get("name"): i + 1 for i, sv in enumerate(svs)}
    tvars = {v.name: v for v in (table or ())}
    if table is not None:
        missing = sorted(set(tvars) - set(by_name))
        extra = sorted(set(by_name) - set(tvars))
        if missing:
            problems.append(f"table variables not registered by the slave: {missing}")
        if extra:
            problems.append(f"slave variables not in the table: {extra}")

    used_units: list[str] = []
    for sv in svs:
        name = sv.get("name")
        v = tvars.get(name)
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
        v = tvars.get(name)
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
            for i, extra in sorted(unknowns):
                ET.SubElement(node, "Unknown", {"index": str(i), **extra})
    _insert(root, structure)

    if problems:
        raise FmuBuildError(
            "modelDescription.xml post-processing failed:\n  " + "\n  ".join(problems)
        )
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + body + "\n").encode("utf-8")


def rewrite_model_description(fmu: Path, transform) -> None:
    """Replace modelDescription.xml inside the *fmu* zip by ``transform(old_bytes)``."""
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zin:
        new_md = transform(zin.read("modelDescription.xml"))
        fd, tmp = tempfile.mkstemp(suffix=".fmu", dir=fmu.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zout:
                for info in zin.infolist():
                    if info.filename == "modelDescription.xml":
                        continue
                    zout.writestr(info.filename, zin.read(info), zipfile.ZIP_DEFLATED)
                zout.writestr("modelDescription.xml", new_md, zipfile.ZIP_DEFLATED)
            os.chmod(tmp, 0o644)
            os.replace(tmp, fmu)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def validate(fmu: Path) -> list[str]:
    """fmpy's validation (schema, names, ModelStructure, start values, units)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(fmu)))


# --------------------------------------------------------------------------
# build
# --------------------------------------------------------------------------


def build_fmu(
    script,
    dest_dir,
    project_files: Iterable = (),
    table: Sequence[Var] | str | None = None,
    capabilities: Mapping[str, bool] | None = None,
    default_experiment: Mapping[str, float] | None = None,
) -> Path:
    """Build *script* into ``dest_dir/<ClassName>.fmu`` and return its path.

    project_files: extra files/package dirs for resources/ (``fmu_src`` is always
    bundled).  table: the Var table, or the name of the table in the script module
    (``None`` -> ``"TABLE"`` if the script defines it).  Raises FmuBuildError.
    """
    from pythonfmu.builder import FmuBuilder

    script = Path(script).resolve()
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    if table is None or isinstance(table, str):
        table = load_table(script, table or "TABLE")
    else:
        table = check_table(table)

    files = [REPO / p for p in ALWAYS_BUNDLED]
    for p in project_files:
        p = Path(p)
        p = p if p.is_absolute() else REPO / p
        if not p.exists():
            raise FmuBuildError(f"project file {p} does not exist")
        if p.resolve() not in [f.resolve() for f in files]:
            files.append(p)

    caps = dict(DEFAULT_CAPABILITIES, **(capabilities or {}))
    # pythonfmu writes only its own option names; the rest is set in post-processing
    try:
        fmu = Path(
            FmuBuilder.build_FMU(
                script, dest=dest_dir, project_files=[str(f) for f in files], **caps
            )
        )
    except Exception as exc:
        raise FmuBuildError(f"pythonfmu failed to build {script}: {exc!r}") from exc

    rewrite_model_description(
        fmu, lambda xml: postprocess_model_description(xml, table, caps, default_experiment)
    )
    problems = validate(fmu)
    if problems:
        raise FmuBuildError(f"fmpy validation of {fmu} failed:\n  " + "\n  ".join(problems))
    return fmu


def build_spec(spec: FmuSpec, dest_dir) -> Path:
    script = REPO / spec.script
    return build_fmu(script, dest_dir, spec.packages, spec.table, spec.capabilities)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dest", default=str(REPO / "build" / "fmus"), help="output directory")
    parser.add_argument("names", nargs="*", help="FMU script stems to build (default: all)")
    args = parser.parse_args(argv)
    stems = [s.name for s in FMUS]
    if len(set(stems)) != len(stems):
        raise FmuBuildError(f"FMU script names must be unique: {stems}")
    unknown = set(args.names) - set(stems)
    if unknown:
        parser.error(f"unknown FMU(s) {sorted(unknown)}; known: {stems}")
    for spec in FMUS:
        if args.names and spec.name not in args.names:
            continue
        t0 = time.perf_counter()
        fmu = build_spec(spec, args.dest)
        print(f"built {fmu} in {time.perf_counter() - t0:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
