"""Opening FMU and SSP archives safely.

Every archive is checked before anything in it is used: it must be a readable ZIP; no entry
may be absolute, contain a drive letter or backslash, climb out with '..', or be a symbolic
link; the XML descriptions (modelDescription.xml, *.ssd, *.ssv) must not contain a DOCTYPE,
so no entity is ever expanded (fmpy parses with lxml, which would expand internal entities).
Then it is extracted into a folder of our own.
"""

from __future__ import annotations

import stat
import tempfile
import zipfile
from pathlib import Path, PurePosixPath

from .errors import CosimError


class ArchiveError(CosimError):
    """An FMU or SSP archive is missing, corrupt or unsafe."""


_XML_SUFFIXES = (".xml", ".ssd", ".ssv", ".ssm", ".ssb")
_MAX_XML = 64 * 1024 * 1024


def check_entry_name(archive: Path, name: str) -> None:
    if "\\" in name or ":" in name:
        raise ArchiveError(f"{archive}: entry {name!r} has a backslash or drive letter")
    p = PurePosixPath(name)
    if p.is_absolute():
        raise ArchiveError(f"{archive}: entry {name!r} is an absolute path")
    if ".." in p.parts:
        raise ArchiveError(f"{archive}: entry {name!r} escapes the extraction folder")


def check_xml_bytes(archive: Path, name: str, data: bytes) -> None:
    head = data.lstrip()[:4096].upper()
    if b"<!DOCTYPE" in data.upper() or b"<!ENTITY" in head:
        raise ArchiveError(f"{archive}: {name} declares a DOCTYPE/ENTITY; entities are not "
                           "expanded, the file is refused")


def safe_extract(archive, dest=None, *, required: str | None = None) -> Path:
    """Check and extract ``archive`` into ``dest`` (a new temporary folder if None)."""
    archive = Path(archive)
    if not archive.exists():
        raise ArchiveError(f"{archive}: no such file")
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ArchiveError(f"{archive}: not a readable ZIP archive ({exc})") from None
    with zf:
        infos = zf.infolist()
        names = {i.filename for i in infos}
        if required and required not in names:
            raise ArchiveError(f"{archive}: {required} is missing from the archive")
        for info in infos:
            check_entry_name(archive, info.filename)
            mode = info.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise ArchiveError(f"{archive}: entry {info.filename!r} is a symbolic link")
        bad = zf.testzip()
        if bad is not None:
            raise ArchiveError(f"{archive}: entry {bad!r} is corrupt (CRC mismatch)")
        for info in infos:
            if info.filename.lower().endswith(_XML_SUFFIXES):
                if info.file_size > _MAX_XML:
                    raise ArchiveError(f"{archive}: {info.filename} is larger than 64 MB")
                check_xml_bytes(archive, info.filename, zf.read(info))
        dest = Path(tempfile.mkdtemp(prefix="emla_")) if dest is None else Path(dest)
        dest.mkdir(parents=True, exist_ok=True)
        root = dest.resolve()
        for info in infos:
            target = (dest / info.filename).resolve()
            if root != target and root not in target.parents:
                raise ArchiveError(f"{archive}: entry {info.filename!r} escapes the "
                                   "extraction folder")
        zf.extractall(dest)
    return dest
