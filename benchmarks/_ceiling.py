"""The ceilings ``bench_cosim.py`` holds the paper loop against: two FMUs exchanging two
reals through the same master, each a first-order lag, in two forms:

* the minimal pythonfmu pair: ``ceiling/minimal_lag.py`` built with the project's FMU
  build for a given FMU binary (pythonfmu's variable access, a two-line ``do_step``);
* the C pair: ``ceiling/c_lag.c`` compiled with the system's C compiler against the FMI
  2.0 headers fmpy ships (``fmpy/c-code``), packed with a hand-written model description.

The same lag, the same two instances (T = 10 ms and 20 ms), the same connections.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import fmpy

from cosim.system.description import Component, Connection, SystemDescription

HERE = Path(__file__).resolve().parent
C_SOURCE = HERE / "ceiling" / "c_lag.c"
MINIMAL_SCRIPT = HERE / "ceiling" / "minimal_lag.py"
C_IDENTIFIER = "CLag"

_MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="CLag"
  guid="{c1a90000-0000-4000-8000-00000000c1a9}" generationTool="benchmarks/_ceiling.py"
  description="First-order lag in C (benchmark ceiling)">
  <CoSimulation modelIdentifier="CLag" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <DefaultExperiment startTime="0.0" stopTime="1.0" stepSize="0.001"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous">
      <Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="continuous"
      initial="exact"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="T" valueReference="2" causality="parameter" variability="fixed">
      <Real start="0.05"/></ScalarVariable>
    <ScalarVariable name="K" valueReference="3" causality="parameter" variability="fixed">
      <Real start="1.0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="2" dependencies=""/></Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


def pair_system(fmu: Path) -> SystemDescription:
    """Two lags of ``fmu`` exchanging their outputs (a.y -> b.u, b.y -> a.u)."""
    return SystemDescription(
        [Component("a", fmu, {"T": 0.01}), Component("b", fmu, {"T": 0.02})],
        [Connection.parse("a.y -> b.u"), Connection.parse("b.y -> a.u")],
    )


def c_compiler() -> str | None:
    """The system's C compiler ($CC, Python's, cc, gcc), or None."""
    for cand in (os.environ.get("CC"), sysconfig.get_config_var("CC"), "cc", "gcc", "clang"):
        exe = (cand or "").split()[:1]
        if exe and shutil.which(exe[0]):
            return exe[0]
    return None


def build_c_pair_fmu(folder: Path) -> Path | str:
    """``folder/CLag.fmu`` from ``ceiling/c_lag.c``, or why it cannot be built here."""
    cc = c_compiler()
    if cc is None:
        return "no C compiler"
    if sys.platform != "linux":
        return f"the C pair is built on Linux only (here: {sys.platform})"
    headers = Path(fmpy.__file__).parent / "c-code"
    if not (headers / "fmi2Functions.h").is_file():
        return f"no FMI 2.0 headers in {headers}"
    folder.mkdir(parents=True, exist_ok=True)
    library = folder / (C_IDENTIFIER + fmpy.sharedLibraryExtension)
    cmd = [cc, "-shared", "-fPIC", "-O2", f"-I{headers}", str(C_SOURCE), "-o", str(library)]
    r = subprocess.run([*cmd, "-lm"], capture_output=True, text=True)
    if r.returncode != 0:
        return f"{' '.join(cmd)} failed: {(r.stderr or r.stdout).strip()[-300:]}"
    fmu = folder / f"{C_IDENTIFIER}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", _MODEL_DESCRIPTION)
        z.write(library, f"binaries/{fmpy.platform}/{library.name}")
    return fmu


def build_minimal_pair_fmu(folder: Path, bridge: str) -> Path:
    """``ceiling/minimal_lag.py`` built for the FMU binary ``bridge``."""
    import fmu_build

    return fmu_build.build_fmu(MINIMAL_SCRIPT, folder, bridge=bridge)
