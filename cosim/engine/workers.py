"""Per-process cache of FMU masters for repeated evaluations (tuning, robustness).

A worker process (or the driving process, when evaluating serially) keeps one ``Master``
per problem and resets it between evaluations instead of instantiating FMUs again.
Everything cached is freed at the end of a run and at interpreter exit: pythonfmu
instances must not outlive the interpreter's finalization.
"""

from __future__ import annotations

import atexit

_CACHE: dict = {}


def cached(key: str, factory):
    """The entry for ``key``, built by ``factory()`` on first use.  Entries are tuples
    whose first item is a ``Master``."""
    entry = _CACHE.get(key)
    if entry is None:
        entry = factory()
        _CACHE[key] = entry
    return entry


def drop(key: str) -> None:
    """Forget (and close) one entry, e.g. after its FMUs reported an error."""
    entry = _CACHE.pop(key, None)
    if entry is not None:
        try:
            entry[0].close()
        except Exception:
            pass


def close_all() -> None:
    while _CACHE:
        drop(next(iter(_CACHE)))


atexit.register(close_all)
