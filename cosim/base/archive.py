"""One guarded path for every archive and XML file the product reads or re-packs.

FMUs (``run``, ``check``, ``export-ssp``), SSP archives (``read_parameter_sets``) and
standalone parameter sets (``.ssv`` from ``tune``) are read only through this module.

An archive (``open_archive``) must be a readable ZIP, and every entry must pass, before
anything in it is used:

* names: the archive path rule of ``cosim.base.paths`` (not absolute, no drive letter, ``:`` or
  backslash, no '..' part, no NUL or control character, not empty), no name twice, and no
  name that is both a file and a folder (``a`` and ``a/b``: a set of folder prefixes,
  linear in the number of entries);
* no symbolic links (Unix mode bits of the entry);
* sizes (a ZIP bomb is refused before anything is decompressed): at most
  ``MAX_MEMBER_BYTES`` per entry and ``MAX_TOTAL_BYTES`` in all, uncompressed, and at most
  ``MAX_RATIO`` uncompressed bytes per compressed byte for entries above
  ``RATIO_FLOOR_BYTES``; XML entries at most ``MAX_XML_BYTES``.  zipfile never returns
  more than an entry's declared size, so the declared sizes are binding;
* CRC-32 of every entry checked (all data read once, within the limits above);
* every XML entry (``.xml``, ``.ssd``, ``.ssv``, ``.ssm``, ``.ssb``) parsed with defusedxml,
  which refuses a DOCTYPE, entity declarations and external references in any encoding
  (UTF-8, UTF-16, ...), so no entity is ever expanded (fmpy parses modelDescription.xml
  with lxml, which would expand internal entities).

``safe_extract`` then writes the entries into a folder of our own, entry by entry, every
target checked to stay inside it; inside ``extraction_budget`` (an SSP archive and every
FMU in it) the extractions together stay within ``MAX_TOTAL_BYTES``.
``parse_xml`` is the same XML guard for a file read on its own (``.ssv``).
"""

from __future__ import annotations

import contextlib
import shutil
import stat
import tempfile
import zipfile
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element

from defusedxml import DefusedXmlException
from defusedxml import ElementTree as SafeET

from cosim.base.errors import CosimError
from cosim.base.fsio import StrPath
from cosim.base.paths import PathRefused, folder_clash, relative_path


class ArchiveError(CosimError):
    """An FMU or SSP archive (or an XML file) is missing, corrupt or unsafe."""


#: limits of ``open_archive`` (bytes, uncompressed): documented in docs/cosim.md
MAX_MEMBER_BYTES = 256 * 1024**2
MAX_TOTAL_BYTES = 1024**3
MAX_RATIO = 200
RATIO_FLOOR_BYTES = 1024**2
MAX_XML_BYTES = 16 * 1024**2
_BUDGETS: list[list[Any]] = []  # [limit, bytes used, what] of the open ``extraction_budget`` blocks


@contextlib.contextmanager
def extraction_budget(what: object, limit: int | None = None) -> Iterator[None]:
    """Every ``safe_extract`` inside the block counts against one limit (default
    ``MAX_TOTAL_BYTES``): an SSP archive and every FMU in it together, not each alone."""
    _BUDGETS.append([MAX_TOTAL_BYTES if limit is None else limit, 0, str(what)])
    try:
        yield
    finally:
        _BUDGETS.pop()


_XML_SUFFIXES = (".xml", ".ssd", ".ssv", ".ssm", ".ssb")


def _mib(n: int) -> str:
    return f"{n / 1024**2:.1f} MiB"


def check_entry_name(archive: Path, name: str) -> None:
    """An entry name must pass the archive path rule (``cosim.base.paths``)."""
    try:
        relative_path(name.rstrip("/") if name.endswith("/") else name, "entry")
    except PathRefused as exc:
        raise ArchiveError(f"{archive}: {exc}") from None


def parse_xml(data: bytes, where: str) -> Element:
    """The root element of ``data`` (defusedxml: DOCTYPE, entities, external references
    refused in any encoding); ``where`` names the file in the error."""
    if len(data) > MAX_XML_BYTES:
        raise ArchiveError(
            f"{where}: {_mib(len(data))} of XML is over the limit of {_mib(MAX_XML_BYTES)}"
        )
    try:
        root: Element = SafeET.fromstring(
            data, forbid_dtd=True, forbid_entities=True, forbid_external=True
        )
        return root
    except DefusedXmlException as exc:
        raise ArchiveError(
            f"{where}: declares a DOCTYPE/ENTITY or an external reference "
            f"({type(exc).__name__}); entities are never expanded, the file "
            "is refused"
        ) from None
    except SafeET.ParseError as exc:
        raise ArchiveError(f"{where}: not well-formed XML ({exc})") from None
    except (ValueError, LookupError) as exc:  # e.g. an unknown encoding declaration
        raise ArchiveError(f"{where}: XML cannot be decoded ({exc})") from None


def check_xml_bytes(archive: StrPath, name: str, data: bytes) -> None:
    """Refuse ``data`` (entry ``name`` of ``archive``) unless it is safe, well-formed XML."""
    where = f"{archive}: {name}" if str(name) != Path(archive).name else str(archive)
    parse_xml(data, where)


def _check_infos(archive: Path, infos: Sequence[zipfile.ZipInfo]) -> None:
    names = set()
    total = 0
    for info in infos:
        name = info.filename
        check_entry_name(archive, name)
        if stat.S_ISLNK(info.external_attr >> 16):
            raise ArchiveError(f"{archive}: entry {name!r} is a symbolic link")
        key = name.rstrip("/")
        if key in names:
            raise ArchiveError(f"{archive}: entry {key!r} appears twice")
        names.add(key)
        if info.file_size > MAX_MEMBER_BYTES:
            raise ArchiveError(
                f"{archive}: entry {name!r} unpacks to "
                f"{_mib(info.file_size)}, over the limit of "
                f"{_mib(MAX_MEMBER_BYTES)} per entry"
            )
        if info.file_size > RATIO_FLOOR_BYTES and info.file_size > MAX_RATIO * max(
            info.compress_size, 1
        ):
            raise ArchiveError(
                f"{archive}: entry {name!r} unpacks to {_mib(info.file_size)} "
                f"from {info.compress_size} bytes, a ratio over the limit of "
                f"{MAX_RATIO}:1 (a ZIP bomb?)"
            )
        total += info.file_size
        if total > MAX_TOTAL_BYTES:
            raise ArchiveError(
                f"{archive}: entries unpack to more than {_mib(MAX_TOTAL_BYTES)} in all, the limit"
            )
    clash = folder_clash((i.filename.rstrip("/"), i.filename.endswith("/")) for i in infos)
    if clash is not None:
        raise ArchiveError(
            f"{archive}: {clash[0]!r} is both a file and a folder (entry {clash[1]!r})"
        )


def open_archive(archive: StrPath, *, required: str | None = None) -> zipfile.ZipFile:
    """The checked ZIP (see the module docstring); the caller closes it."""
    archive = Path(archive)
    if not archive.exists():
        raise ArchiveError(f"{archive}: no such file")
    if archive.is_dir():
        raise ArchiveError(f"{archive}: is a folder, not an archive")
    if not archive.is_file():  # a ZIP is read from its end: a device or FIFO has none
        raise ArchiveError(f"{archive}: is not a regular file (a device or FIFO?), not an archive")
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError) as exc:
        raise ArchiveError(f"{archive}: not a readable ZIP archive ({exc})") from None
    try:
        infos = zf.infolist()
        _check_infos(archive, infos)
        if required and required not in {i.filename for i in infos}:
            raise ArchiveError(f"{archive}: {required} is missing from the archive")
        for info in infos:
            if info.is_dir():
                continue
            if info.filename.lower().endswith(_XML_SUFFIXES) and info.file_size > MAX_XML_BYTES:
                raise ArchiveError(
                    f"{archive}: {info.filename}: {_mib(info.file_size)} of XML "
                    f"is over the limit of {_mib(MAX_XML_BYTES)}"
                )
            try:
                with zf.open(info) as fh:
                    xml = info.filename.lower().endswith(_XML_SUFFIXES)
                    data = fh.read(MAX_XML_BYTES + 1) if xml else None
                    while not xml and fh.read(1 << 20):
                        pass
            except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
                raise ArchiveError(
                    f"{archive}: entry {info.filename!r} is corrupt ({exc})"
                ) from None
            except (NotImplementedError, RuntimeError) as exc:  # method, encryption
                raise ArchiveError(
                    f"{archive}: entry {info.filename!r} cannot be read ({exc})"
                ) from None
            if data is not None:
                parse_xml(data, f"{archive}: {info.filename}")
    except BaseException:
        zf.close()
        raise
    return zf


def read_member(zf: zipfile.ZipFile, name: str, archive: StrPath) -> bytes:
    """The bytes of entry ``name`` of an archive from ``open_archive``."""
    try:
        return zf.read(name)
    except KeyError:
        raise ArchiveError(f"{archive}: {name} is missing from the archive") from None


def safe_extract(
    archive: StrPath, dest: StrPath | None = None, *, required: str | None = None
) -> Path:
    """Check and extract ``archive`` into ``dest`` (a new temporary folder if None)."""
    archive = Path(archive)
    with open_archive(archive, required=required) as zf:
        size = sum(i.file_size for i in zf.infolist())
        for budget in _BUDGETS:
            if budget[1] + size > budget[0]:
                raise ArchiveError(
                    f"{archive}: extracting it ({_mib(size)}) would put more "
                    f"than {_mib(budget[0])} in all into the temporary folder "
                    f"for {budget[2]} ({_mib(budget[1])} extracted before it)"
                )
        for budget in _BUDGETS:
            budget[1] += size
        made = dest is None
        dest = Path(tempfile.mkdtemp(prefix="emla_")) if dest is None else Path(dest)
        try:
            dest.mkdir(parents=True, exist_ok=True)
            root = dest.resolve()
            for info in zf.infolist():
                target = (dest / info.filename).resolve()
                if root != target and root not in target.parents:
                    raise ArchiveError(
                        f"{archive}: entry {info.filename!r} escapes the extraction folder"
                    )
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with zf.open(info) as src, open(target, "wb") as out:
                    shutil.copyfileobj(src, out, 1 << 20)
        except OSError as exc:
            if made:
                shutil.rmtree(dest, ignore_errors=True)
            raise ArchiveError(
                f"{archive}: cannot extract into {dest}: {exc.strerror or exc}"
            ) from None
        except BaseException:
            if made:
                shutil.rmtree(dest, ignore_errors=True)
            raise
    return dest
