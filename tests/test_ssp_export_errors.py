"""SSP export's errors: unwritable folders, a failed write keeping the old archive, unknown
parameters and missing FMUs; the export-ssp command."""

from __future__ import annotations

import dataclasses
import os
import zipfile

import pytest
from helpers_ssp import (
    REPO,
)

from cosim.base import fsio
from cosim.ssp.export import export_ssp
from cosim.ssp.parameter_sets import SspExportError, read_parameter_sets


def test_export_to_unwritable_folder_is_a_clear_error(fmu_dir, scenario, tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SspExportError, match=r"is not a folder"):
        export_ssp(scenario, "pid", fmu_dir, blocker / "out.ssp")
    with pytest.raises(SspExportError, match=r"it is a directory"):
        export_ssp(scenario, "pid", fmu_dir, tmp_path)
    ro = tmp_path / "readonly"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.geteuid() == 0:  # root writes anywhere: make the temp file creation fail

            def denied(*a, **k):
                raise PermissionError(13, "Permission denied")

            monkeypatch.setattr(fsio.tempfile, "mkstemp", denied)
        with pytest.raises(
            SspExportError, match=r"folder .*readonly is not writable: Permission denied"
        ):
            export_ssp(scenario, "pid", fmu_dir, ro / "out.ssp")
    finally:
        ro.chmod(0o755)
    assert not (ro / "out.ssp").exists()


def test_failed_write_keeps_the_old_archive(fmu_dir, scenario, tmp_path, monkeypatch):
    out = tmp_path / "keep.ssp"
    export_ssp(scenario, "pid", fmu_dir, out)
    before = out.read_bytes()
    real = zipfile.ZipFile.writestr

    def full_disk(self, zinfo, data, *a, **k):
        if str(getattr(zinfo, "filename", zinfo)).endswith("EmlaPlant.fmu"):
            raise OSError(28, "No space left on device")
        return real(self, zinfo, data, *a, **k)

    monkeypatch.setattr(zipfile.ZipFile, "writestr", full_disk)
    with pytest.raises(SspExportError, match="No space left on device"):
        export_ssp(dataclasses.replace(scenario, duration=8.0), "pid", fmu_dir, out)
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.ssp"]


def test_unknown_parameter_and_missing_fmu(fmu_dir, scenario, tmp_path):
    bad = dataclasses.replace(scenario, plant={"x0": 0.045, "no_such_parameter": 1.0})
    with pytest.raises(SspExportError, match=r"'plant'.*no parameter 'no_such_parameter'"):
        export_ssp(bad, "pid", fmu_dir, tmp_path / "x.ssp")
    with pytest.raises(SspExportError, match=r"p=1\.5: expected an integer"):
        export_ssp(
            dataclasses.replace(scenario, plant={"p": 1.5}), "pid", fmu_dir, tmp_path / "x.ssp"
        )
    with pytest.raises(SspExportError, match=r"EmlaPlant\.fmu not found .*build_fmu\.py"):
        export_ssp(scenario, "pid", tmp_path / "empty", tmp_path / "x.ssp")
    assert not (tmp_path / "x.ssp").exists()


def test_cli_export_ssp(fmu_dir, tmp_path, capsys):
    from cosim.cli import main

    out = tmp_path / "cli.ssp"
    assert (
        main(
            [
                "export-ssp",
                str(REPO / "scenarios" / "short.toml"),
                "--controller",
                "pid",
                "--fmu-dir",
                str(fmu_dir),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    assert f"wrote {out}" in capsys.readouterr().out
    assert read_parameter_sets(out)["plant"] == {"x0": 0.045, "seed": 1}
