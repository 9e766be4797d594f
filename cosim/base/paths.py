"""The one rule for a path inside an archive (ZIP entry names, SSP ``source`` attributes).

A path names a file inside the archive, or it is refused; nothing outside the archive is
ever opened, and the refusal does not depend on what exists outside (no message tells
whether an outside file exists).  The rule is applied to the text *after* decoding:

* an SSP ``source`` is a URI reference (SSP 1.0, 2.3): its percent-escapes are decoded
  first, so ``%2F``, ``%2e%2e`` or ``%5C`` count as the ``/``, ``..`` or ``\\`` they stand
  for; a URI with a scheme (``file:``, ``http://``) is refused;
* then the path must be relative and plain: not empty, no NUL or other control
  character, no backslash, no ``:`` (drive letter, scheme, stream name), not absolute,
  no ``..`` part.  ``.`` parts and repeated slashes are dropped.

``inside(folder, rel)`` then joins a checked path to the extraction folder and proves, on
the resolved path, that it stays inside it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path, PurePosixPath
from urllib.parse import unquote

from cosim.base.errors import CosimError


class PathRefused(CosimError):
    """A path inside an archive breaks the rule (the message names it and says why)."""


_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def _why(text: str) -> str | None:
    """Why ``text`` (already decoded) is not a plain relative path, or None."""
    if not text:
        return "it is empty"
    if _CONTROL.search(text):
        return "it holds a NUL or another control character"
    if "\\" in text:
        return "it holds a backslash"
    if text.startswith("/"):
        return "it is an absolute path"
    if ":" in text:
        return "it holds a ':' (a drive letter, a URI scheme or a stream name)"
    if ".." in text.split("/"):
        return "a '..' part escapes the extraction folder"
    return None


def relative_path(text: object, what: str, *, uri: bool = False) -> PurePosixPath:
    """``text`` checked by the rule (decoded first when ``uri``); ``what`` names it in the
    error.  Returns the normalised relative path."""
    if not isinstance(text, str):
        raise PathRefused(f"{what}: {text!r} is not a path")
    raw = text.strip() if uri else text
    if uri:
        if "://" in raw or _SCHEME.match(raw) and not re.match(r"^[A-Za-z]:", raw):
            raise PathRefused(
                f"{what}={text!r}: only files inside the archive (relative "
                "paths) are supported, not a URI with a scheme"
            )
        decoded = unquote(raw, errors="strict") if "%" in raw else raw
    else:
        decoded = raw
    why = _why(decoded)
    if why is not None:
        shown = f"{text!r}" + (f" (decoded: {decoded!r})" if decoded != text else "")
        raise PathRefused(
            f"{what}={shown}: {why}; only files inside the archive (relative paths) are supported"
        )
    parts = [p for p in decoded.split("/") if p not in ("", ".")]
    if not parts:
        raise PathRefused(f"{what}={text!r}: names no file")
    return PurePosixPath(*parts)


def inside(folder: Path, rel: PurePosixPath, what: str) -> Path:
    """``folder / rel``, proven (resolved) to stay inside ``folder``."""
    root = Path(folder).resolve()
    target = (root / rel).resolve()
    if target != root and root not in target.parents:
        raise PathRefused(f"{what}={rel.as_posix()!r}: leaves the archive")
    return target


def folder_clash(names: Iterable[tuple[str, bool]]) -> tuple[str, str] | None:
    """The first (file, deeper entry) pair where a file entry is also a folder of another
    entry (``a`` and ``a/b``), or None; linear in the total length of the names.

    ``names``: (name without a trailing '/', is a folder entry) pairs."""
    files: dict[str, bool] = {}
    folders: dict[str, str] = {}
    for key, is_dir in names:
        if not is_dir:
            files[key] = True
        parts = key.split("/")
        for i in range(1, len(parts)):
            folders.setdefault("/".join(parts[:i]), key)
    for key in files:
        if key in folders:
            return key, folders[key]
    return None
