"""The master on bad input: clear errors before any step (missing, corrupt or mismatched
FMUs, units, parameters, output folders, archives), and aborts mid-run that keep the rows."""

from __future__ import annotations

import os
import zipfile

import pytest
from helpers_master import _system

from cosim.base.archive import ArchiveError, safe_extract
from cosim.base.errors import CosimError, SimulationAborted
from cosim.engine.master import Master
from cosim.results.recording import Recording
from cosim.system.description import Component, Connection, SystemDescription


def test_missing_fmu(fmu_dir, tmp_path):
    sysd = _system(fmu_dir)
    comps = [
        Component(c.name, tmp_path / "nope.fmu" if c.name == "plant" else c.fmu, c.parameters)
        for c in sysd.components
    ]
    with pytest.raises(CosimError, match=r"component 'plant': .*nope\.fmu: no such file"):
        Master(SystemDescription(comps, sysd.connections, injections=sysd.injections))


def test_corrupt_fmu(fmu_dir, tmp_path):
    bad = tmp_path / "EmlaPlant.fmu"
    bad.write_bytes(b"this is not a zip archive")
    sysd = _system(fmu_dir)
    comps = [
        Component(c.name, bad if c.name == "plant" else c.fmu, c.parameters)
        for c in sysd.components
    ]
    with pytest.raises(CosimError, match="not a readable ZIP archive"):
        Master(SystemDescription(comps, sysd.connections, injections=sysd.injections))


def test_fmu_lacking_a_connected_variable(fmu_dir):
    sysd = _system(fmu_dir)
    cons = list(sysd.connections) + [Connection.parse("plant.w_rotor -> controller.v_ref")]
    cons = [c for c in cons if str(c) != "trajectory.v_ref -> controller.v_ref"]
    with pytest.raises(
        CosimError,
        match=r"'plant' \(EmlaPlant\.fmu\) has no variable "
        r"'w_rotor'",
    ):
        Master(SystemDescription(sysd.components, cons, injections=sysd.injections))


def test_connection_between_incompatible_units(fmu_dir):
    sysd = _system(fmu_dir)
    cons = [c for c in sysd.connections if str(c) != "plant.v -> controller.v"]
    cons.append(Connection.parse("plant.omega_m -> controller.v"))
    with pytest.raises(CosimError, match=r"incompatible units 'rad/s' -> 'm/s'"):
        Master(SystemDescription(sysd.components, cons, injections=sysd.injections))


def test_unknown_parameter_name(fmu_dir):
    sysd = _system(fmu_dir)
    comps = [
        Component(c.name, c.fmu, {**c.parameters, "R_stator": 1.0}) if c.name == "plant" else c
        for c in sysd.components
    ]
    with pytest.raises(CosimError, match=r"'plant': unknown parameter name 'R_stator'"):
        Master(SystemDescription(comps, sysd.connections, injections=sysd.injections))


def test_unwritable_output_folder(fmu_dir, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores permission bits: use a file as "folder"
            ro = tmp_path / "a_file"
            ro.write_text("x")
        with (
            Master(_system(fmu_dir)) as m,
            pytest.raises(CosimError, match="is not writable|a file is in the way"),
        ):
            m.run(0.01, output=ro / "sub" / "rec")
    finally:
        (tmp_path / "ro").chmod(0o700)


def test_fmu_error_mid_run_names_fmu_call_time_and_keeps_results(fmu_dir, tmp_path):
    sysd = _system(fmu_dir)
    sysd.injections[0] = type(sysd.injections[0])(
        "plant", "F_L", lambda t: float("nan") if t >= 0.25 else 0.0
    )
    with Master(sysd) as m, pytest.raises(SimulationAborted) as ei:
        m.run(0.5, output=tmp_path / "partial")
    msg = str(ei.value)
    assert "component 'plant'" in msg and "fmi2DoStep" in msg and "t=0.250000" in msg
    assert "F_L=nan" in msg  # the FMU's own log line
    rec = ei.value.result
    assert len(rec) == 251 and rec["time"][-1] == pytest.approx(0.25)
    assert Recording.load(tmp_path / "partial.npz").data.shape == rec.data.shape


def test_ctrl_c_keeps_results(fmu_dir, tmp_path):
    def interrupt(k, n):
        if k >= 200:
            raise KeyboardInterrupt

    with Master(_system(fmu_dir)) as m, pytest.raises(SimulationAborted, match="interrupted"):
        m.run(1.0, progress=interrupt, progress_every=100, output=tmp_path / "ctrlc")
    assert len(Recording.load(tmp_path / "ctrlc.npz")) == 200


def test_python_error_mid_run_keeps_results(fmu_dir, tmp_path):
    """Any Python exception out of the loop (here a failing progress callback) stops the
    run with its type, message and time, and keeps the rows recorded so far."""

    def broken(k, n):
        if k >= 300:
            raise RuntimeError("display gone")

    with Master(_system(fmu_dir)) as m, pytest.raises(SimulationAborted) as ei:
        m.run(1.0, progress=broken, progress_every=100, output=tmp_path / "err")
    assert "RuntimeError: display gone" in str(ei.value) and "t=0.299000" in str(ei.value)
    assert isinstance(ei.value.__cause__, RuntimeError)
    assert len(ei.value.result) == 300
    assert len(Recording.load(tmp_path / "err.npz")) == 300


def test_archive_entries_that_escape_are_refused(tmp_path):
    evil = tmp_path / "evil.fmu"
    with zipfile.ZipFile(evil, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
        z.writestr("../../outside.txt", "gotcha")
    with pytest.raises(ArchiveError, match="escapes the extraction folder"):
        safe_extract(evil, tmp_path / "x")
    assert not (tmp_path / "outside.txt").exists()
    absolute = tmp_path / "abs.fmu"
    with zipfile.ZipFile(absolute, "w") as z:
        z.writestr("/etc/passwd_copy", "x")
    with pytest.raises(ArchiveError, match="absolute path"):
        safe_extract(absolute, tmp_path / "y")


def test_xml_entities_are_not_expanded(fmu_dir, tmp_path):
    bomb = tmp_path / "EmlaPlant.fmu"
    with zipfile.ZipFile(fmu_dir / "EmlaPlant.fmu") as src, zipfile.ZipFile(bomb, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(
                    b"<fmiModelDescription",
                    b'<!DOCTYPE x [<!ENTITY a "aaaaaaaaaa">'
                    b'<!ENTITY b "&a;&a;&a;&a;&a;">]>\n<fmiModelDescription',
                    1,
                )
            dst.writestr(item, data)
    with pytest.raises(ArchiveError, match="DOCTYPE/ENTITY"):
        safe_extract(bomb, tmp_path / "z")
