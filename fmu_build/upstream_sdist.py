"""The pythonfmu release the FMU binary is built from, as the project records it.

The patched FMU binary (``fmu_build.bridge``) is compiled from the export library's
source in pythonfmu 0.6.9's sdist (:data:`UPSTREAM_VERSION`) with the patch series of
``pythonfmu_export/patches/`` (:data:`SOURCE`).  The sdist is pinned by the file name and
SHA-256 recorded in ``pythonfmu_export/UPSTREAM.sha256`` (``sha256sum`` format), read
once at import (:data:`SDIST_NAME`, :data:`UPSTREAM_SDIST_SHA256`); :func:`check_sdist`
refuses any other file, so that a changed or truncated download is never built.  Where in
the sdist the export library and pythonfmu's licence lie (:data:`SDIST_EXPORT`,
:data:`SDIST_LICENSE`) is here too.  Standard library only.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from .specs import FmuBuildError

#: the pythonfmu release whose export-library source is built (the last sdist with it:
#: 0.7.0's has the Python side and prebuilt binaries only); the name and SHA-256 of its
#: sdist on PyPI are recorded in ``pythonfmu_export/UPSTREAM.sha256``
UPSTREAM_VERSION = "0.6.9"
SOURCE = Path(__file__).resolve().parent / "pythonfmu_export"


def recorded_sdist() -> tuple[str, str]:
    """(file name, SHA-256) of the pythonfmu sdist, as ``UPSTREAM.sha256`` records them
    (``sha256sum`` format: ``sha256sum -c UPSTREAM.sha256`` in the download folder)."""
    digest, name = (SOURCE / "UPSTREAM.sha256").read_text().split()
    return name.lstrip("*"), digest


SDIST_NAME, UPSTREAM_SDIST_SHA256 = recorded_sdist()
#: the folder of the sdist that holds the export library's source
SDIST_EXPORT = f"pythonfmu-{UPSTREAM_VERSION}/pythonfmu/pythonfmu-export/"
SDIST_LICENSE = f"pythonfmu-{UPSTREAM_VERSION}/LICENSE"


def _sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_sdist(path: Path) -> None:
    """FmuBuildError unless *path* has the recorded SHA-256 (a changed or truncated
    download is never built, nor silently replaced by the stock binary)."""
    got = _sha256_of(path)
    if got != UPSTREAM_SDIST_SHA256:
        raise FmuBuildError(
            f"{path} has SHA-256 {got}, not the {UPSTREAM_SDIST_SHA256} of "
            f"pythonfmu {UPSTREAM_VERSION}'s sdist recorded in "
            f"{SOURCE / 'UPSTREAM.sha256'}; delete it to fetch it again"
        )
