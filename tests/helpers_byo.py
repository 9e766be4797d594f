"""Shared code of the bring-your-own-FMU tests (test_byo_*.py, test_compiled_loop.py): the
HydraulicLoad example's builder, the C test FMUs' build, SSP archives of the counter and
hostile FMUs, the command line in a subprocess."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import zipfile
from pathlib import Path

from cosim.ssp.reader import load_ssp

REPO = Path(__file__).resolve().parents[1]


EXAMPLE = REPO / "examples" / "hydraulic_load"


PARAMS = REPO / "cosim" / "params"


A_P, P_SET = 3.117e-3, 8.02e6  # the example's defaults: 25.0 kN at the setpoint


def _builder():
    spec = importlib.util.spec_from_file_location("hydraulic_build", EXAMPLE / "build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


BUILD = _builder()


def c_fixture_fmu(name: str, model: str, dest: Path) -> Path:
    """``tests/fixtures/<name>/<name>.c`` compiled with gcc against fmpy's FMI 2.0 headers
    and packed with its ``modelDescription.xml`` into ``dest/<model>.fmu``, fmpy-valid (the
    ``counter`` and ``hostile`` fixtures of conftest.py)."""
    import shutil as sh

    folder = REPO / "tests" / "fixtures" / name
    lib = dest / f"{model}.so"
    subprocess.run(
        [
            sh.which("gcc"),
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-shared",
            "-fPIC",
            "-fvisibility=hidden",
            f"-I{BUILD.fmi_headers()}",
            str(folder / f"{name}.c"),
            "-o",
            str(lib),
        ],
        check=True,
    )
    fmu = dest / f"{model}.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.write(folder / "modelDescription.xml", "modelDescription.xml")
        zf.write(lib, f"binaries/linux64/{model}.so")
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu)) == []
    return fmu


# --- Integer and Boolean connections (tests/fixtures/counter: a C FMU with such ports) ----


def _counters_ssp(counter, path, connections, algorithm="jacobi"):
    ssd = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0" name="counters">
  <ssd:System name="pair">
    <ssd:Elements>
      <ssd:Component name="a" source="resources/Counter.fmu"/>
      <ssd:Component name="b" source="resources/Counter.fmu"/>
    </ssd:Elements>
    <ssd:Connections>{connections}</ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment stopTime="0.012"/>
</ssd:SystemStructureDescription>
"""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(counter, "resources/Counter.fmu")
    return load_ssp(path, algorithm=algorithm)


_PAIR = """
  <ssd:Connection startElement="a" startConnector="count" endElement="b" endConnector="inc">
    <ssc:IntegerMappingTransformation><ssc:MapEntry source="2" target="100"/>
    </ssc:IntegerMappingTransformation></ssd:Connection>
  <ssd:Connection startElement="a" startConnector="odd" endElement="b" endConnector="enable">
    <ssc:BooleanMappingTransformation><ssc:MapEntry source="true" target="false"/>
      <ssc:MapEntry source="false" target="true"/></ssc:BooleanMappingTransformation>
  </ssd:Connection>"""


# --- hostile FMUs (tests/fixtures/hostile: a C FMU that misbehaves in fmi2DoStep) ---------


HOSTILE = REPO / "tests" / "fixtures" / "hostile"


MODES = {
    "fine": 0,
    "segfault": 1,
    "exit": 2,
    "hang": 3,
    "fatal": 4,
    "nan": 5,
    "abort": 6,
    "fork": 7,
    "helper_hang": 8,
    "helper": 9,
    "terminate_hang": 10,
    "daemon_hang": 11,
    "daemon": 12,
}


def _hostile_ssp(hostile, path: Path, mode: str, stop="0.1") -> Path:
    ssd = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="h">
  <ssd:System name="rig"><ssd:Elements>
    <ssd:Component name="bad" source="resources/Hostile.fmu">
      <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
        <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
          <ssv:Parameter name="mode"><ssv:Integer value="{MODES[mode]}"/></ssv:Parameter>
        </ssv:Parameters></ssv:ParameterSet>
      </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
    </ssd:Component></ssd:Elements></ssd:System>
  <ssd:DefaultExperiment stopTime="{stop}"/>
</ssd:SystemStructureDescription>"""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(hostile, "resources/Hostile.fmu")
    return path


def _cli(*args, cwd, env=None, timeout=120):
    import os

    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )
