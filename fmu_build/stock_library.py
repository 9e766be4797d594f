"""Telling pythonfmu's stock export library from the patched one, where an FMU is loaded.

A host that loads an FMU library (the master's ``cosim.engine.fmi`` and its isolation
workers) asks :func:`is_stock_library` whether it is pythonfmu's stock binary, whose exit
teardown may abort the process and which decodes only %20 of the resource URI (the
patched one, ``fmu_build.bridge``, does neither).  The stock binary is found through the
installed distribution's metadata, not through ``import pythonfmu``, which may resolve to
a loaded FMU's own copy; its digest is taken once per process.  Standard library only.
"""

from __future__ import annotations

import hashlib
from importlib import metadata
from pathlib import Path

from .bridge import LIBRARY, PLATFORM, stock_binary
from .specs import FmuBuildError

_STOCK_DIGEST: list[str] = []


def _installed_stock_binary() -> Path:
    """``stock_binary()`` found through the installed distribution's metadata, not through
    ``import pythonfmu``: once a pythonfmu FMU is loaded, ``pythonfmu`` may resolve to the
    FMU's own copy (in its resources), which has no binary."""
    try:
        dist = metadata.distribution("pythonfmu")
        # (typeshed types locate_file's result SimplePath; a TypeError is caught below)
        path = Path(dist.locate_file(f"pythonfmu/resources/binaries/{PLATFORM}/{LIBRARY}"))  # type: ignore[arg-type]
    except (metadata.PackageNotFoundError, TypeError):
        return stock_binary()
    return path if path.is_file() else stock_binary()


def is_stock_library(path) -> bool:
    """True if the FMU library at *path* is pythonfmu's stock binary, or if that cannot be
    told (no such file): its exit teardown may abort the process (docs/fmus/README.md,
    "Several pythonfmu FMUs in one process"), and it decodes only %20 of the resource URI
    (``cosim.engine.hostcheck.path_problem``)."""
    try:
        data = Path(path).read_bytes()
        if not _STOCK_DIGEST:
            stock = _installed_stock_binary().read_bytes()
            _STOCK_DIGEST.append(hashlib.sha256(stock).hexdigest())
    except (OSError, TypeError, FmuBuildError):
        return True
    return hashlib.sha256(data).hexdigest() == _STOCK_DIGEST[0]
