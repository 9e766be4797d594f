"""Build the project's FMI 2.0 co-simulation FMUs with pythonfmu, fix up their
modelDescription.xml and validate them with fmpy.

    python build_fmu.py [--dest build/fmus] [NAME ...]
    python build_fmu.py --cross-check [--cross-check-dir cross-check]

Each FMU is one :class:`FmuSpec` entry in :data:`FMUS` (script + table +
bundled package dirs); :data:`TEST_FMUS` are built only when named (the lag
fixture of the infrastructure tests).  ``--cross-check`` builds the product FMUs
and regenerates the FMI cross-check artifacts (``<Model>_in.csv``,
``<Model>_ref.csv``, ``<Model>_ref.opt``, README.md) with
:func:`write_cross_check`.  See docs/fmi-build.md for what the post-processing
does and why, docs/fmus/ for the FMUs.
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


#: The product FMUs, built by ``python build_fmu.py`` (and ``emla-cosim build``).
#: Adding an FMU = adding an entry.  The FMU is named after the slave class.
FMUS: list[FmuSpec] = [
    FmuSpec("fmu_src/emla_plant_fmu.py", packages=("plant_model",)),
    FmuSpec("fmu_src/drs_blf_fmu.py", packages=("emla_controller_fmu",)),
    FmuSpec("fmu_src/pid_fmu.py", packages=("emla_controller_fmu",)),
    FmuSpec("fmu_src/quintic_trajectory_fmu.py", packages=("emla_controller_fmu",)),
    FmuSpec("fmu_src/load_profile_fmu.py", packages=("plant_model",)),
]

#: Test FMUs: buildable by name (``python build_fmu.py lag_fmu``), not built by default.
TEST_FMUS: list[FmuSpec] = [
    FmuSpec("tests/fixtures/lag_fmu.py"),
]


def all_specs() -> list[FmuSpec]:
    """Product and test FMUs (script stems must be unique across both)."""
    return FMUS + TEST_FMUS


class FmuBuildError(RuntimeError):
    """Building, post-processing or validating an FMU failed."""


#: the build's record of the FMUs it wrote into a folder: {"files": {name: sha256}}
MANIFEST = ".emla-cosim-build.json"


def _sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(dest_dir) -> dict:
    import json

    path = Path(dest_dir) / MANIFEST
    try:
        doc = json.loads(path.read_text())
        files = doc.get("files", {})
        return {str(k): str(v) for k, v in files.items()} if isinstance(files, dict) else {}
    except (OSError, ValueError, AttributeError):
        return {}


def check_replaceable(target) -> None:
    """Refuse to replace ``target`` unless this build wrote it (its name and SHA-256 are in
    the folder's manifest): a user's own FMU of the same name is never overwritten."""
    target = Path(target)
    if not target.exists():
        return
    if target.is_dir() or target.is_symlink():
        raise FmuBuildError(f"{target} is in the way of the build (a folder or a link); "
                            "move it away, or build into another folder")
    known = read_manifest(target.parent).get(target.name)
    if known is None or known != _sha256(target):
        why = "changed since this project built it" if known else \
            f"not built by this project's build (not in {target.parent / MANIFEST})"
        raise FmuBuildError(f"{target} exists and was {why}: it is not replaced; move it "
                            "away, or build into another folder (--fmu-dir / --dest)")


def _record_built(fmu: Path) -> None:
    import json

    files = read_manifest(fmu.parent)
    files[fmu.name] = _sha256(fmu)
    tmp = fmu.parent / f".{MANIFEST}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps({"files": dict(sorted(files.items()))}, indent=1) + "\n")
    os.replace(tmp, fmu.parent / MANIFEST)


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
    (``None`` -> ``"TABLE"`` if the script defines it).  Raises FmuBuildError, also when
    ``dest_dir`` holds an FMU of that name this build did not write (``check_replaceable``).
    """
    script = Path(script).resolve()
    final_dir = Path(dest_dir)
    final_dir.mkdir(parents=True, exist_ok=True)
    # built in a private folder beside the destination, checked, then renamed into place:
    # a concurrent reader never sees a half-written FMU, a user's own file is not touched
    dest_dir = Path(tempfile.mkdtemp(prefix=".build_", dir=final_dir))
    try:
        return _build_into(script, dest_dir, final_dir, project_files, table, capabilities,
                           default_experiment)
    finally:
        import shutil

        shutil.rmtree(dest_dir, ignore_errors=True)


def _build_into(script, dest_dir, final_dir, project_files, table, capabilities,
                default_experiment) -> Path:
    from pythonfmu.builder import FmuBuilder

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
    with zipfile.ZipFile(fmu) as zf:
        ident = Path(fmu).stem
        if f"binaries/linux64/{ident}.so" not in zf.namelist():
            import pythonfmu

            problems.append(
                f"binaries/linux64/{ident}.so is missing: pythonfmu was imported from "
                f"{Path(pythonfmu.__file__).parent}, probably a loaded FMU's temporary copy "
                "(build before loading FMUs into this process)")
    if problems:
        raise FmuBuildError(f"fmpy validation of {fmu} failed:\n  " + "\n  ".join(problems))
    target = Path(final_dir) / fmu.name
    check_replaceable(target)
    os.replace(fmu, target)
    _record_built(target)
    return target


def build_spec(spec: FmuSpec, dest_dir) -> Path:
    script = REPO / spec.script
    return build_fmu(script, dest_dir, spec.packages, spec.table, spec.capabilities)


# --------------------------------------------------------------------------
# FMI cross-check artifacts
# --------------------------------------------------------------------------

#: fmi-cross-check layout: fmus/<FMI version>/<type>/<platform>/<tool>/<version>/<Model>/
CROSS_CHECK_DIR = REPO / "cross-check"
CROSS_CHECK_TOOL = ("emla-cosim", "0.1.0")
CROSS_CHECK_PLATFORM = "linux64"

#: Closed-loop scenario whose signals become the input files of the plant and the two
#: controllers: a 10 mm move in 0.5 s and a 5 kN load step, default parameters everywhere.
XC_WAYPOINTS = "0:0.05; 0.2:0.05; 0.7:0.06; 1:0.06"
XC_LOAD = "0:0; 0.5:0; 0.55:5000; 1:5000"


@dataclass(frozen=True)
class CrossCheckCase:
    """One model's cross-check run: time window and where its inputs come from."""

    model: str
    start_time: float
    stop_time: float
    inputs: tuple[str, ...]
    source: str  # closed-loop controller ("drs-blf", "pid") or "none"
    note: str


CROSS_CHECK_CASES: tuple[CrossCheckCase, ...] = (
    CrossCheckCase(
        "EmlaPlant",
        0.0,
        1.0,
        ("u_q", "u_d", "F_L"),
        "drs-blf",
        "Voltages and load of a direct closed loop (DRS-BLF, default gains) tracking "
        f"the reference '{XC_WAYPOINTS}' under the load '{XC_LOAD}'; default plant "
        "parameters (flux harmonics, supply disturbance, quantization and measurement "
        "noise on, seed 0), so the outputs reproduce that closed loop's plant signals "
        "exactly.",
    ),
    CrossCheckCase(
        "DrsBlfController",
        0.0,
        1.0,
        ("x_ref", "v_ref", "x", "v", "i_q", "i_d"),
        "drs-blf",
        "References and plant measurements of the same DRS-BLF closed loop; default gains.",
    ),
    CrossCheckCase(
        "PidController",
        0.0,
        1.0,
        ("x_ref", "v_ref", "x", "v", "i_q", "i_d"),
        "pid",
        "References and plant measurements of the same scenario run with the PID "
        "baseline (default gains).",
    ),
    CrossCheckCase(
        "QuinticTrajectory",
        4.5,
        6.5,
        (),
        "none",
        "No inputs (the input file holds only the time column); default waypoints (the "
        "paper's profile) around the start of the first forward move at 5 s.",
    ),
    CrossCheckCase(
        "LoadProfile",
        164.5,
        166.5,
        (),
        "none",
        "No inputs (the input file holds only the time column); default profile (the "
        "paper's load) around the 0 -> 25 kN ramp from 165 s to 166 s.",
    ),
)


def cross_check_model_dir(out_dir, model: str) -> Path:
    tool, version = CROSS_CHECK_TOOL
    return Path(out_dir) / "fmus" / "2.0" / "cs" / CROSS_CHECK_PLATFORM / tool / version / model


def closed_loop_record(controller: str, n_steps: int) -> dict[str, list[float]]:
    """Signals at t_k = k * FIXED_STEP, k = 0..n_steps, of the direct closed loop
    (``cosim.direct_loop.run_direct``, its default timing: the drive's one-sample
    computation delay).  Default parameters of every core (= the FMUs' start values).
    """
    from cosim.direct_loop import run_direct
    from emla_controller_fmu import (
        DrsBlfController,
        DrsBlfParameters,
        PidController,
        PidParameters,
        QuinticTrajectory,
        parse_waypoints,
    )
    from plant_model import EmlaParameters, EmlaPlant
    from plant_model.load import LoadProfile

    if controller == "drs-blf":
        ctrl = DrsBlfController(DrsBlfParameters(step_size=FIXED_STEP))
    elif controller == "pid":
        ctrl = PidController(PidParameters(step_size=FIXED_STEP))
    else:
        raise ValueError(f"controller={controller!r}: expected 'drs-blf' or 'pid'")
    traj = QuinticTrajectory(parse_waypoints(XC_WAYPOINTS))
    plant = EmlaPlant(EmlaParameters(), step_size=FIXED_STEP, x0=0.05, F_L0=0.0)
    r = run_direct(traj, ctrl, plant, LoadProfile(XC_LOAD), (n_steps + 1) * FIXED_STEP)
    names = ("time", "x_ref", "v_ref", "x", "v", "i_q", "i_d", "u_q", "u_d", "F_L")
    return {n: r["t" if n == "time" else n].tolist() for n in names}


def _fmt(value) -> str:
    if isinstance(value, (bool, int)) and not isinstance(value, float):
        return str(int(value))
    return repr(float(value))


def write_csv_exact(path: Path, columns: Sequence[str], rows: Iterable[Sequence]) -> None:
    """Cross-check CSV: header ``time,<names>``, comma-separated, values as repr (exact)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="\n") as fh:
        fh.write(",".join(columns) + "\n")
        for row in rows:
            fh.write(",".join(_fmt(v) for v in row) + "\n")


def read_csv_columns(path) -> tuple[list[str], list[list[float]]]:
    """(header, rows as floats) of a CSV written by :func:`write_csv_exact`."""
    lines = Path(path).read_text().splitlines()
    header = [h.strip().strip('"') for h in lines[0].split(",")]
    return header, [[float(x) for x in ln.split(",")] for ln in lines[1:] if ln.strip()]


def _input_array(path: Path):
    import numpy as np

    header, rows = read_csv_columns(path)
    dtype = [(name, np.float64) for name in header]
    return np.array([tuple(r) for r in rows], dtype=dtype), header[1:]


def simulate_reference(fmu: Path, case: CrossCheckCase, in_csv: Path):
    """fmpy ``simulate_fmu`` of *fmu* as the cross-check rules prescribe: default start
    values, inputs from *in_csv*, every output, output interval = the 1 ms step."""
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(str(fmu))
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    signals, names = _input_array(in_csv)
    result = simulate_fmu(
        str(fmu),
        start_time=case.start_time,
        stop_time=case.stop_time,
        output_interval=FIXED_STEP,
        input=signals if names else None,
        output=outputs,
    )
    expected = round((case.stop_time - case.start_time) / FIXED_STEP) + 1
    if len(result) != expected:
        raise FmuBuildError(
            f"{fmu.name}: fmpy returned {len(result)} rows instead of {expected} "
            "(a discarded step? run it with --debug-logging)"
        )
    return result, outputs


def write_cross_check(fmu_dir, out_dir=CROSS_CHECK_DIR, copy_fmus: bool = True) -> list[Path]:
    """Regenerate the FMI cross-check artifacts of every product FMU in *fmu_dir*.

    For each model of :data:`CROSS_CHECK_CASES`, writes into
    ``out_dir/fmus/2.0/cs/linux64/emla-cosim/0.1.0/<Model>/``: ``<Model>_in.csv`` (the
    inputs, exact), ``<Model>_ref.opt`` (StartTime, StopTime, StepSize, RelTol),
    ``<Model>_ref.csv`` (fmpy's result, every output, exact), ``README.md`` and, with
    *copy_fmus*, a copy of ``<Model>.fmu`` (git-ignored).  Returns the model dirs.
    """
    import shutil

    fmu_dir = Path(fmu_dir)
    records: dict[str, dict] = {}
    dirs = []
    for case in CROSS_CHECK_CASES:
        fmu = fmu_dir / f"{case.model}.fmu"
        if not fmu.is_file():
            raise FmuBuildError(f"{fmu} not found: build the FMUs first")
        mdir = cross_check_model_dir(out_dir, case.model)
        mdir.mkdir(parents=True, exist_ok=True)
        n_steps = round((case.stop_time - case.start_time) / FIXED_STEP)
        in_csv = mdir / f"{case.model}_in.csv"
        if case.source == "none":
            write_csv_exact(in_csv, ["time"], [(case.start_time,), (case.stop_time,)])
        else:
            if case.source not in records:
                records[case.source] = closed_loop_record(case.source, n_steps)
            rec = records[case.source]
            columns = ("time", *case.inputs)
            write_csv_exact(in_csv, columns, zip(*(rec[c] for c in columns), strict=True))
        (mdir / f"{case.model}_ref.opt").write_text(
            f"StartTime,{case.start_time!r}\nStopTime,{case.stop_time!r}\n"
            f"StepSize,{FIXED_STEP!r}\nRelTol,0.0001\n"
        )
        result, outputs = simulate_reference(fmu, case, in_csv)
        write_csv_exact(
            mdir / f"{case.model}_ref.csv",
            ["time", *outputs],
            result.tolist(),
        )
        (mdir / "README.md").write_text(_cross_check_readme(case, outputs))
        if copy_fmus:
            shutil.copyfile(fmu, mdir / fmu.name)
        dirs.append(mdir)
    return dirs


def _cross_check_readme(case: CrossCheckCase, outputs: Sequence[str]) -> str:
    tool, tool_version = CROSS_CHECK_TOOL
    inputs = ", ".join(case.inputs) or "none"
    return f"""# {case.model} ({tool} {tool_version})

FMI 2.0 co-simulation FMU built with pythonfmu; documented in `docs/fmus/{case.model}.md`
of the emla-cosim repository.  Fixed communication step 0.001 s (other steps are refused
with fmi2Discard).  The FMU needs a CPython 3.11 with a shared libpython
(`needsExecutionTool="true"`); see `docs/fmus/README.md` for native hosts.

- `{case.model}_ref.opt`: StartTime {case.start_time!r}, StopTime {case.stop_time!r},
  StepSize {FIXED_STEP!r}.
- `{case.model}_in.csv`: inputs ({inputs}), one row per communication point, held over
  the step that starts there.  {case.note}
- `{case.model}_ref.csv`: every output ({", ".join(outputs)}) at every communication
  point, from fmpy's `simulate_fmu` with default start values and output interval
  0.001 s, written with full double precision.

Regenerate with `python build_fmu.py --cross-check`; `tests/test_fmus.py` checks that
the regenerated files equal these.
"""


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dest", default=str(REPO / "build" / "fmus"), help="output directory")
    parser.add_argument(
        "--cross-check",
        action="store_true",
        help="after building, regenerate the FMI cross-check artifacts (write_cross_check)",
    )
    parser.add_argument(
        "--cross-check-dir",
        default=str(CROSS_CHECK_DIR),
        help="root of the cross-check tree (default: cross-check/ in the repository)",
    )
    parser.add_argument(
        "names", nargs="*", help="FMU script stems to build (default: all product FMUs)"
    )
    args = parser.parse_args(argv)
    specs = all_specs()
    stems = [s.name for s in specs]
    if len(set(stems)) != len(stems):
        raise FmuBuildError(f"FMU script names must be unique: {stems}")
    unknown = set(args.names) - set(stems)
    if unknown:
        parser.error(f"unknown FMU(s) {sorted(unknown)}; known: {stems}")
    if args.cross_check and args.names:
        parser.error("--cross-check builds every product FMU; do not name FMUs")
    selected = [s for s in specs if s.name in args.names] if args.names else list(FMUS)
    t_all = time.perf_counter()
    for spec in selected:
        t0 = time.perf_counter()
        try:
            fmu = build_spec(spec, args.dest)
        except FmuBuildError as exc:
            print(f"build_fmu: error: {exc}", file=sys.stderr)
            return 2
        print(f"built {fmu} in {time.perf_counter() - t0:.2f} s")
    print(f"{len(selected)} FMU(s) in {time.perf_counter() - t_all:.2f} s")
    if args.cross_check:
        t0 = time.perf_counter()
        for d in write_cross_check(args.dest, args.cross_check_dir):
            print(f"cross-check {d}")
        print(f"cross-check artifacts in {time.perf_counter() - t0:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
