"""Foreign FMUs and archives that are refused with their reason: FMI 3.0 and model-exchange
FMUs, algebraic loops (Gauss-Seidel; Jacobi warns), Integers outside 32 bits, bad unit
exponents, component names, oversized XML entries."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import pytest
from helpers_byo import (
    HOSTILE,
    _cli,
    _hostile_ssp,
)

from cosim.base.errors import CosimError
from cosim.engine.master import Master
from cosim.ssp.elements import SspImportError
from cosim.ssp.reader import load_ssp


def _fmu_of(path: Path, md: str, binary: str) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", md)
        zf.writestr(binary, b"\x7fELF not really")
    return path


_FMI3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="F3" instantiationToken="{1}">
  <CoSimulation modelIdentifier="F3"/>
  <ModelVariables>
    <Float64 name="y" valueReference="1" causality="output" variability="continuous"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="1"/></ModelStructure>
</fmiModelDescription>"""


_ME = (
    (HOSTILE / "modelDescription.xml")
    .read_text()
    .replace(
        '<CoSimulation modelIdentifier="Hostile" canHandleVariableCommunicationStepSize="true"/>',
        '<ModelExchange modelIdentifier="Hostile"/>',
    )
)


@pytest.mark.parametrize(
    "md,binary,why",
    [
        (
            _FMI3,
            "binaries/x86_64-linux/F3.so",
            "is an FMI 3.0 FMU: only FMI 2.0 Co-Simulation FMUs are supported",
        ),
        (
            _ME,
            "binaries/linux64/Hostile.so",
            "is not a co-simulation FMU (model exchange only): only FMI 2.0 Co-Simulation",
        ),
    ],
)
def test_fmi3_and_model_exchange_fmus_get_their_reason(fmu_dir, tmp_path, md, binary, why):
    fmu = _fmu_of(tmp_path / "Other.fmu", md, binary)
    ssp = tmp_path / "o.ssp"
    with zipfile.ZipFile(ssp, "w") as zf:
        zf.writestr("SystemStructure.ssd", _hostile_ssd_plain("resources/Other.fmu"))
        zf.write(fmu, "resources/Other.fmu")
    with pytest.raises(SspImportError, match=re.escape(why)):
        load_ssp(ssp)
    scn = tmp_path / "s.toml"
    scn.write_text(
        'name = "s"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n'
        f'[components.load]\nfmu = "{fmu}"\n'
    )
    r = _cli("run", scn, "--fmu-dir", fmu_dir, "--out", tmp_path / "o", "-q", cwd=tmp_path)
    assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "no binary for this platform" not in r.stderr and "Float64" not in r.stderr


def _hostile_ssd_plain(source: str) -> str:
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  version="1.0" name="o"><ssd:System name="s"><ssd:Elements>
  <ssd:Component name="c" source="{source}"/></ssd:Elements></ssd:System>
  <ssd:DefaultExperiment stopTime="0.01"/></ssd:SystemStructureDescription>"""


def _pair_ssp(hostile, path: Path, algorithm: str):
    ssd = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  version="1.0" name="loop"><ssd:System name="s"><ssd:Elements>
  <ssd:Component name="a" source="resources/Hostile.fmu"/>
  <ssd:Component name="b" source="resources/Hostile.fmu"/></ssd:Elements>
  <ssd:Connections>
    <ssd:Connection startElement="a" startConnector="y" endElement="b" endConnector="u"/>
    <ssd:Connection startElement="b" startConnector="y" endElement="a" endConnector="u"/>
  </ssd:Connections></ssd:System>
  <ssd:DefaultExperiment stopTime="1.0"/></ssd:SystemStructureDescription>"""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(hostile, "resources/Hostile.fmu")
    return load_ssp(path, algorithm=algorithm)


def test_algebraic_loop_refused_under_gauss_seidel_naming_the_cycle(hostile, tmp_path):
    """y = u + 1 in both, each direct feedthrough (ModelStructure), connected in a ring."""
    ssp = _pair_ssp(hostile, tmp_path / "loop.ssp", "gauss-seidel")
    with pytest.raises(
        CosimError,
        match=re.escape(
            "algebraic loop of direct-feedthrough connections: a.y -> b.u -> b.y -> a.u -> "
            "a.y; Gauss-Seidel cannot run it"
        ),
    ):
        Master(ssp.system)
    r = _cli(
        "run",
        tmp_path / "loop.ssp",
        "--algorithm",
        "gauss-seidel",
        "-q",
        "--no-plots",
        "--out",
        tmp_path / "o",
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "loop.ssp: algebraic loop" in r.stderr, r.stderr


def test_algebraic_loop_under_jacobi_runs_with_a_warning(hostile, tmp_path, caplog):
    import logging

    ssp = _pair_ssp(hostile, tmp_path / "loop.ssp", "jacobi")
    with caplog.at_level(logging.WARNING, logger="cosim.system.loops"):
        with Master(ssp.system, record=["a.y"]) as m:
            rec = m.run(1.0)
    assert "a.y -> b.u -> b.y -> a.u -> a.y; Jacobi delays each connection" in caplog.text
    assert rec["a.y"][-1] == pytest.approx(1000.0)  # one step's delay per pass of the ring


def test_ssp_integer_outside_32_bits_is_refused(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fine")
    text = (
        zipfile.ZipFile(ssp)
        .read("SystemStructure.ssd")
        .decode()
        .replace('value="0"', 'value="1099511627783"')
    )
    with zipfile.ZipFile(tmp_path / "w.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", text)
        zf.write(hostile, "resources/Hostile.fmu")
    with pytest.raises(
        SspImportError,
        match=r"parameter 'mode': value = 1099511627783 is "
        r"outside the 32-bit range of an FMI Integer",
    ):
        load_ssp(tmp_path / "w.ssp")


def test_scenario_integer_outside_32_bits_is_refused(hostile, fmu_dir, tmp_path):
    scn = tmp_path / "s.toml"
    scn.write_text(
        'name = "s"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n'
        f'[components.load]\nfmu = "{hostile}"\n'
        "parameters = { mode = 1099511627783 }\n"
        'inputs = {}\noutputs = { F = "plant.F_L" }\n'
    )
    r = _cli("run", scn, "--fmu-dir", fmu_dir, "--out", tmp_path / "o", "-q", cwd=tmp_path)
    assert r.returncode == 2
    assert (
        "component 'load': parameter mode = 1099511627783 is outside the 32-bit range" in r.stderr
        and "Traceback" not in r.stderr
    )


def test_ssd_unit_exponent_that_is_not_an_integer(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fine")
    text = (
        zipfile.ZipFile(ssp)
        .read("SystemStructure.ssd")
        .decode()
        .replace(
            "<ssd:System ",
            '<ssd:Units xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructure'
            'Common"><ssc:Unit name="bar"><ssc:BaseUnit m="abc"/></ssc:Unit></ssd:Units>'
            "<ssd:System ",
        )
    )
    with zipfile.ZipFile(tmp_path / "u.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", text)
        zf.write(hostile, "resources/Hostile.fmu")
    with pytest.raises(
        SspImportError,
        match=r"u.ssp: unit 'bar' BaseUnit m='abc': expected an "
        "integer exponent",
    ):
        load_ssp(tmp_path / "u.ssp")


def test_component_names_are_ascii_letters_digits_underscore(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fine")
    text = (
        zipfile.ZipFile(ssp)
        .read("SystemStructure.ssd")
        .decode()
        .replace('name="bad"', 'name="bäd٣"')
    )
    with zipfile.ZipFile(tmp_path / "n.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", text)
        zf.write(hostile, "resources/Hostile.fmu")
    with pytest.raises(SspImportError, match=r"component names of letters, digits and '_'"):
        load_ssp(tmp_path / "n.ssp")


def test_xml_entry_over_the_limit_gives_its_real_size(tmp_path):
    from cosim.base.archive import ArchiveError, open_archive

    z = tmp_path / "big.ssp"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("SystemStructure.ssd", "<a/>")
        zf.writestr("big.ssv", b"<a>" + b" " * (60 * 1024**2) + b"</a>")
    with pytest.raises(
        ArchiveError,
        match=r"big.ssv: 60.0 MiB of XML is over the limit of "
        r"16.0 MiB",
    ):
        open_archive(z)
