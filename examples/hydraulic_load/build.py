"""Build the HydraulicLoad FMU: compile hydraulic_load.c with gcc, package, validate.

    python examples/hydraulic_load/build.py [--dest build/hydraulic]

writes ``<dest>/HydraulicLoad.fmu`` (FMI 2.0 Co-Simulation, linux64) and checks it with
``fmpy.validation.validate_fmu``.  What goes in: ``modelDescription.xml`` generated from
the variable table below (names, value references, causality, units, defaults, the
ModelStructure), ``binaries/linux64/HydraulicLoad.so`` compiled from ``hydraulic_load.c``
against the FMI 2.0 headers in the installed fmpy package (``fmpy/c-code``), and the C
source under ``sources/``.  Needs gcc and fmpy, nothing of emla-cosim: copy this folder to
start an FMU of your own.  docs/hydraulic-load.md has the equations.

``build(dest, variables=..., defines=...)`` is the same from Python (the tests build
deliberately wrong variants with it: a renamed variable, a wrong causality, a wrong unit).
"""

from __future__ import annotations

import argparse
import copy
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "hydraulic_load.c"
MODEL = "HydraulicLoad"
GUID = "{6f1d3c52-8a7e-4d0b-9c61-2f5a4b7e9d10}"

#: SI unit definitions (BaseUnit exponents) of the units the variables use
UNITS = {
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m2": {"m": 2},
    "m3": {"m": 3},
    "m3/s": {"m": 3, "s": -1},
    "kg": {"kg": 1},
    "kg/m3": {"kg": 1, "m": -3},
    "N": {"kg": 1, "m": 1, "s": -2},
    "kN": {"kg": 1, "m": 1, "s": -2, "factor": 1000.0},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "s": {"s": 1},
    "1": {},
}

#: (name, causality, unit, start or None, description) in value-reference order (the enum
#: of hydraulic_load.c); min for parameters that must be positive
VARIABLES = [
    ("A_p", "parameter", "m2", 3.117e-3, "Piston area (63 mm bore)"),
    ("m_p", "parameter", "kg", 8.0, "Mass of the piston and its rod"),
    ("b_p", "parameter", "N.s/m", 500.0, "Viscous friction of the piston seals"),
    (
        "k_s",
        "parameter",
        "N/m",
        5.0e6,
        "Stiffness of the spring between the piston rod and the actuator rod",
    ),
    ("c_s", "parameter", "N.s/m", 5.0e3, "Damping of the damper beside the spring"),
    (
        "beta",
        "parameter",
        "Pa",
        1.0e9,
        "Effective bulk modulus of the oil (hose and entrained air included)",
    ),
    ("V_0", "parameter", "m3", 2.0e-3, "Chamber and hose volume at the start"),
    ("C_d", "parameter", "1", 0.7, "Discharge coefficient of the valve orifice"),
    ("A_o", "parameter", "m2", 2.0e-5, "Orifice area of the valve"),
    ("rho", "parameter", "kg/m3", 870.0, "Oil density"),
    (
        "p_tank",
        "parameter",
        "Pa",
        0.0,
        "Supply pressure before t_on (gauge); the chamber starts at it",
    ),
    (
        "p_set",
        "parameter",
        "Pa",
        8.02e6,
        "Setpoint of the pressure-reducing valve (8.02 MPa on A_p: 25.0 kN)",
    ),
    ("t_on", "parameter", "s", 10.0, "Start of the setpoint ramp"),
    ("t_ramp", "parameter", "s", 1.0, "Duration of the setpoint ramp from p_tank to p_set"),
    (
        "dp_lam",
        "parameter",
        "Pa",
        1.0e5,
        "Pressure difference of the orifice's laminar transition (regularises the square root)",
    ),
    ("h_max", "parameter", "s", 1.0e-4, "Largest internal RK4 step"),
    ("v", "input", "m/s", 0.0, "Actuator rod velocity, outward positive (EmlaPlant.v_true)"),
    (
        "F_L",
        "output",
        "N",
        None,
        "Force of the spring and damper on the rod, positive inward (EmlaPlant.F_L)",
    ),
    ("p", "output", "Pa", None, "Chamber pressure (gauge)"),
    ("y", "output", "m", None, "Piston displacement from its start, outward positive"),
    ("Q", "output", "m3/s", None, "Oil flow from the valve into the chamber"),
    ("p_s", "output", "Pa", None, "Valve supply pressure (the setpoint ramp)"),
    ("h_last", "output", "s", None, "Step size of the last fmi2DoStep, as the host gave it"),
]
#: outputs that depend directly on an input (ModelStructure): F_L on v (the damper)
DEPENDENCIES = {"F_L": ("v",), "p": (), "y": (), "Q": (), "p_s": (), "h_last": ()}


def model_description(variables=None, *, guid: str = GUID) -> bytes:
    """modelDescription.xml for ``variables`` (default ``VARIABLES``)."""
    variables = VARIABLES if variables is None else variables
    root = ET.Element(
        "fmiModelDescription",
        fmiVersion="2.0",
        modelName=MODEL,
        guid=guid,
        description="Hydraulic cylinder pushing the actuator rod through a "
        "spring and damper, with chamber-pressure dynamics and a "
        "pressure-reducing valve (plain C, FMI 2.0)",
        generationTool="emla-cosim examples/hydraulic_load/build.py",
        variableNamingConvention="flat",
        numberOfEventIndicators="0",
    )
    ET.SubElement(
        root,
        "CoSimulation",
        modelIdentifier=MODEL,
        canHandleVariableCommunicationStepSize="true",
        canNotUseMemoryManagementFunctions="true",
    )
    uds = ET.SubElement(root, "UnitDefinitions")
    for name in sorted({v[2] for v in variables if v[2]}):
        spec = dict(UNITS[name])
        u = ET.SubElement(uds, "Unit", name=name)
        ET.SubElement(
            u, "BaseUnit", {k: repr(val) if k == "factor" else str(val) for k, val in spec.items()}
        )
    cats = ET.SubElement(root, "LogCategories")
    ET.SubElement(cats, "Category", name="logStatusError", description="Errors")
    ET.SubElement(cats, "Category", name="logAll", description="Other messages")
    ET.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime="20.0", stepSize="0.001")
    mvs = ET.SubElement(root, "ModelVariables")
    index = {}
    for vr, (name, causality, unit, start, desc) in enumerate(variables):
        attrs = {
            "name": name,
            "valueReference": str(vr),
            "description": desc,
            "causality": causality,
        }
        if causality == "parameter":
            attrs.update(variability="fixed", initial="exact")
        elif causality == "input":
            attrs["variability"] = "continuous"
        else:
            attrs.update(variability="continuous", initial="calculated")
        sv = ET.SubElement(mvs, "ScalarVariable", attrs)
        real = {"unit": unit} if unit else {}
        if start is not None:
            real["start"] = repr(float(start))
        ET.SubElement(sv, "Real", real)
        index[name] = len(index) + 1
    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    init = ET.SubElement(ms, "InitialUnknowns")
    for name, causality, *_ in variables:
        if causality != "output":
            continue
        deps = " ".join(str(index[d]) for d in DEPENDENCIES.get(name, ()) if d in index)
        ET.SubElement(outs, "Unknown", index=str(index[name]), dependencies=deps)
        ET.SubElement(init, "Unknown", index=str(index[name]), dependencies=deps)
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def fmi_headers() -> Path:
    """The folder of fmpy's FMI 2.0 headers (fmi2Functions.h)."""
    import fmpy

    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (folder / "fmi2Functions.h").is_file():
        raise RuntimeError(f"fmpy {fmpy.__version__} has no FMI 2.0 headers in {folder}")
    return folder


def build(dest, *, variables=None, defines=(), name: str = MODEL, validate: bool = True) -> Path:
    """Compile, package and (``validate``) check the FMU; return ``<dest>/<name>.fmu``.

    ``variables``: a changed copy of ``VARIABLES`` for a variant; ``defines``: extra
    ``-D`` macros for gcc (``FORCE_SCALE=1e-3`` outputs F_L in kN).
    """
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc is not on PATH: it is needed to compile hydraulic_load.c")
    with tempfile.TemporaryDirectory(prefix="hydraulic_fmu_") as tmp:
        tmp = Path(tmp)
        lib = tmp / f"{MODEL}.so"
        cmd = [
            gcc,
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-shared",
            "-fPIC",
            "-fvisibility=hidden",
            f"-I{fmi_headers()}",
            *(f"-D{d}" for d in defines),
            str(SOURCE),
            "-o",
            str(lib),
            "-lm",
        ]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode:
            raise RuntimeError(f"gcc failed ({' '.join(cmd)}):\n{done.stderr}")
        out = dest / f"{name}.fmu"
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", model_description(variables))
            zf.write(lib, f"binaries/linux64/{MODEL}.so")
            zf.write(SOURCE, "sources/hydraulic_load.c")
    if validate:
        from fmpy.validation import validate_fmu

        problems = validate_fmu(str(out))
        if problems:
            raise RuntimeError(f"{out}: fmpy validation: " + "; ".join(problems))
    return out


def variant(change) -> list:
    """A copy of ``VARIABLES`` with ``change(list)`` applied (for wrong variants)."""
    variables = copy.deepcopy(VARIABLES)
    change(variables)
    return variables


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dest", type=Path, default=Path("build") / "hydraulic")
    args = ap.parse_args(argv)
    try:
        out = build(args.dest)
    except (RuntimeError, OSError) as exc:
        print(f"build.py: error: {exc}", file=sys.stderr)
        return 1
    print(f"built and validated {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
