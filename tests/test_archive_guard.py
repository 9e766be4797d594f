"""Archives and XML guarded (cosim.base.archive): DOCTYPE/ENTITY in any encoding, ZIP bombs
and size budgets, corrupt members, file/folder clashes, paths leaving an archive, FMUs
without a binary, and the extraction folders of dead processes."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from helpers_cli import REPO, cli

from cosim.base import archive
from cosim.base.archive import ArchiveError, open_archive, parse_xml, safe_extract
from cosim.base.errors import CosimError
from cosim.experiment.scenario import load_scenario


def _zip(path, entries, compress=zipfile.ZIP_DEFLATED):
    with zipfile.ZipFile(path, "w", compress) as zf:
        for name, data in entries:
            zf.writestr(name, data)
    return path


ENTITY_MD = (
    '<?xml version="1.0" encoding="UTF-16"?>\n<!DOCTYPE fmiModelDescription '
    '[<!ENTITY a "aaaaaaaaaa">]>\n<fmiModelDescription fmiVersion="2.0" '
    'modelName="&a;" guid="x"/>\n'
)


def test_doctype_refused_in_utf16(tmp_path):
    data = ENTITY_MD.encode("utf-16")
    assert b"<!DOCTYPE" not in data.upper()  # what the old byte check looked for
    with pytest.raises(ArchiveError, match="declares a DOCTYPE/ENTITY"):
        parse_xml(data, "md")
    fmu = _zip(tmp_path / "e.fmu", [("modelDescription.xml", data)])
    with pytest.raises(ArchiveError, match=r"modelDescription.xml: declares a DOCTYPE"):
        safe_extract(fmu)
    ssv = tmp_path / "g.ssv"
    ssv.write_bytes(data)
    from cosim.ssp.parameter_sets import read_parameter_set

    with pytest.raises(ArchiveError, match="declares a DOCTYPE"):
        read_parameter_set(ssv)


def test_zip_bomb_refused_by_the_size_limits(tmp_path, monkeypatch):
    bomb = _zip(
        tmp_path / "bomb.fmu",
        [("modelDescription.xml", "<a/>"), ("resources/zeros.bin", b"\0" * (20 * 1024**2))],
    )
    assert bomb.stat().st_size < 100_000
    with pytest.raises(
        ArchiveError,
        match=r"zeros.bin' unpacks to 20.0 MiB from .* ratio "
        r"over the limit of 200:1",
    ):
        safe_extract(bomb)
    monkeypatch.setattr(archive, "MAX_MEMBER_BYTES", 1024**2)
    with pytest.raises(ArchiveError, match=r"over the limit of 1.0 MiB per entry"):
        open_archive(bomb)
    monkeypatch.setattr(archive, "MAX_MEMBER_BYTES", 256 * 1024**2)
    monkeypatch.setattr(archive, "MAX_RATIO", 10**9)
    monkeypatch.setattr(archive, "MAX_TOTAL_BYTES", 10 * 1024**2)
    with pytest.raises(ArchiveError, match=r"more than 10.0 MiB in all, the limit"):
        open_archive(bomb)


def test_crc_corrupt_member_and_file_folder_clash(tmp_path):
    good = _zip(
        tmp_path / "c.fmu",
        [("modelDescription.xml", "<a/>"), ("resources/data.txt", b"hello world " * 50)],
        zipfile.ZIP_STORED,
    )
    raw = bytearray(good.read_bytes())
    i = raw.find(b"hello world")
    raw[i] ^= 0xFF
    good.write_bytes(bytes(raw))
    with pytest.raises(ArchiveError, match=r"entry 'resources/data.txt' is corrupt"):
        safe_extract(good)
    clash = _zip(
        tmp_path / "d.fmu",
        [("modelDescription.xml", "<a/>"), ("resources", "x"), ("resources/a.txt", "y")],
    )
    with pytest.raises(ArchiveError, match=r"'resources' is both a file and a folder"):
        safe_extract(clash)
    slip = _zip(tmp_path / "s.fmu", [("modelDescription.xml", "<a/>"), ("../evil", "x")])
    with pytest.raises(ArchiveError, match="escapes the extraction folder"):
        safe_extract(slip)


def _repack(src: Path, dst: Path, drop=(), add=()) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            if not any(info.filename.startswith(d) for d in drop):
                zout.writestr(info, zin.read(info))
        for info, data in add:
            zout.writestr(info, data)
    return dst


def test_fmu_without_binary_is_a_clear_error(fmu_dir, tmp_path):
    from cosim.engine.fmi import FmuComponent

    fmu = _repack(
        fmu_dir / "PidController.fmu", tmp_path / "PidController.fmu", drop=("binaries/",)
    )
    with pytest.raises(
        CosimError,
        match=r"component 'c': .*PidController.fmu has no binary "
        r"for this platform \(binaries/linux64/"
        r"PidController.so is missing\)",
    ):
        FmuComponent("c", fmu)


def test_export_ssp_reads_fmus_through_the_guard(fmu_dir, tmp_path):
    from cosim.ssp.export import export_ssp
    from cosim.ssp.parameter_sets import SspExportError, read_parameter_sets

    bad_dir = tmp_path / "fmus"
    bad_dir.mkdir()
    for f in fmu_dir.glob("*.fmu"):
        (bad_dir / f.name).write_bytes(f.read_bytes())
    link = zipfile.ZipInfo("resources/link")
    link.external_attr = 0o120777 << 16
    _repack(
        fmu_dir / "PidController.fmu", bad_dir / "PidController.fmu", add=[(link, "/etc/passwd")]
    )
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    with pytest.raises(
        SspExportError,
        match=r"component 'controller': .*entry "
        r"'resources/link' is a symbolic link",
    ):
        export_ssp(scn, "pid", bad_dir, tmp_path / "x.ssp")
    assert not (tmp_path / "x.ssp").exists()
    good = export_ssp(scn, "pid", fmu_dir, tmp_path / "good.ssp")
    assert read_parameter_sets(good)["controller"] == scn.controller_parameters["pid"]
    bad = _repack(
        good,
        tmp_path / "bad.ssp",
        drop=("parameters/controller.ssv",),
        add=[("parameters/controller.ssv", ENTITY_MD.encode("utf-16"))],
    )
    with pytest.raises(ArchiveError, match=r"parameters/controller.ssv: declares a DOCTYPE"):
        read_parameter_sets(bad)


# --- archive paths (issue: an SSP reaching outside its archive) ----------------------


_SSD_ONE = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  version="1.0" name="evil"><ssd:System name="s"><ssd:Elements>
  <ssd:Component name="c" source="{source}"/></ssd:Elements></ssd:System>
  <ssd:DefaultExperiment stopTime="0.01"/></ssd:SystemStructureDescription>"""


def _ssd_only(path: Path, source: str) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", _SSD_ONE.format(source=source))
    return path


@pytest.mark.parametrize(
    "encode,why",
    [
        (lambda p: "%2F" + str(p).lstrip("/").replace("/", "%2F"), "an absolute path"),
        (
            lambda p: "resources/%2e%2e/%2E%2E/" + "../" * 12 + str(p).lstrip("/"),
            "escapes the extraction folder",
        ),
        (lambda p: "resources%5C..%5C" + p.name, "backslash"),
        (lambda p: "C:%2F" + p.name, "holds a ':'"),
        (lambda p: "file://" + str(p), "not a URI with a scheme"),
    ],
)
def test_ssp_source_outside_the_archive_is_refused_after_decoding(fmu_dir, tmp_path, encode, why):
    """Every escape is refused by the rule on the decoded path, and the message is the same
    whether or not the outside file exists (it tells nothing about the machine)."""
    from cosim.ssp.elements import SspImportError
    from cosim.ssp.reader import load_ssp

    real = fmu_dir / "EmlaPlant.fmu"
    absent = fmu_dir / "NoSuchThing.fmu"
    msgs = []
    for target in (real, absent):
        ssp = _ssd_only(tmp_path / f"{target.stem}.ssp", encode(target))
        with pytest.raises(SspImportError, match=re.escape(why)) as ei:
            load_ssp(ssp)
        msgs.append(str(ei.value).replace(target.stem, "X"))
        assert "no such file" not in str(ei.value) and "readable ZIP" not in str(ei.value)
    assert msgs[0] == msgs[1]
    r = cli("run", str(tmp_path / "EmlaPlant.ssp"), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "name,why",
    [
        ("resources/%2e%2e", None),
        ("a\\b", "backslash"),
        ("c:/x", "holds a ':'"),
        ("/etc/x", "absolute path"),
        ("a/../../x", "escapes the extraction folder"),
        ("a/\x01b", "control character"),
    ],
)
def test_one_path_rule_for_entry_names(tmp_path, name, why):
    """ZIP entry names follow the same rule (a literal '%2e%2e' is a plain name inside)."""
    z = tmp_path / "e.fmu"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("modelDescription.xml", "<a/>")
        zf.writestr(name, "x")
    if why is None:
        assert (safe_extract(z, tmp_path / "x") / name).is_file()
    else:
        with pytest.raises(ArchiveError, match=re.escape(why)):
            safe_extract(z, tmp_path / "x")


def test_file_folder_clash_guard_is_linear(tmp_path):
    """24 k entries in well under the 90 s the quadratic scan took (the benchmark
    benchmarks/bench_archive_guard.py prints the figures); the clash is still found."""
    z = tmp_path / "many.fmu"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("modelDescription.xml", "<a/>")
        for i in range(24000):
            zf.writestr(f"resources/d{i % 97}/f{i}", b"")
        zf.writestr("resources/d5/f5/deeper", b"")
    with pytest.raises(ArchiveError, match=r"'resources/d5/f5' is both a file and a folder"):
        open_archive(z)


# --- sizes across archives, what a killed run leaves ---------------------------------


def test_extraction_roots_of_dead_processes_are_removed(tmp_path):
    from cosim.engine.fmi import remove_stale_extractions

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    stale = tmp_path / f"emla_fmus_{dead}_abc"
    (stale / "x").mkdir(parents=True)
    mine = tmp_path / f"emla_fmus_{os.getpid()}_def"
    mine.mkdir()
    alive = tmp_path / "emla_fmus_1_ghi"  # pid 1 is always running
    alive.mkdir()
    assert remove_stale_extractions(tmp_path) == [stale]
    assert not stale.exists() and mine.exists() and alive.exists()


def test_an_ssp_and_its_fmus_share_one_size_budget(tmp_path):
    from cosim.base.archive import extraction_budget

    fmus = [
        _zip(
            tmp_path / f"f{i}.fmu",
            [("modelDescription.xml", "<a/>"), ("resources/blob", os.urandom(600 * 1024))],
        )
        for i in range(2)
    ]
    safe_extract(fmus[0], tmp_path / "a")
    safe_extract(fmus[1], tmp_path / "b")  # alone, each is within any per-archive limit
    with extraction_budget("sys.ssp", limit=1024**2):
        safe_extract(fmus[0], tmp_path / "c")
        with pytest.raises(
            ArchiveError,
            match=r"f1.fmu: extracting it \(0.6 MiB\) would put "
            r"more than 1.0 MiB in all into the temporary folder for sys.ssp",
        ):
            safe_extract(fmus[1], tmp_path / "d")
