"""Which form of a typed module runs: its compiled form or the Python file itself.

A typed module (the plant's step ``plant_model/fast.py``, the DRS-BLF law
``emla_controller_fmu/drs_blf_law.py``) is plain Python that runs as it is; the build also
compiles it with Cython (``fmu_build.compiled``) into a module that carries the SHA-256 of
its source.  ``choose`` is the guarded import both use: the compiled module when it
imports and was compiled from the file beside it, otherwise the file interpreted (the same
numbers to the last bit, more slowly), with why in one string.  An environment variable
(``CHOICES``, ``env_choice``) can force either; the master's compiled loop
(``cosim.engine.compiled_loop``) takes its choice and source hash from here too.  Standard library
only (every FMU bundles this package).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from types import ModuleType

CHOICES = ("auto", "compiled", "interpreted")


def file_sha256(path: str | os.PathLike[str]) -> str | None:
    """SHA-256 of the file at *path* (None if it cannot be read)."""
    try:
        with open(path, "rb") as fh:
            return hashlib.sha256(fh.read()).hexdigest()
    except OSError:
        return None


def env_choice(env: str) -> str:
    """``$env`` ("auto" when unset or blank): one of ``CHOICES``, or a ValueError naming
    the variable and its value."""
    choice = os.environ.get(env, "").strip() or "auto"
    if choice not in CHOICES:
        raise ValueError(f"{env}={choice!r} is not one of {', '.join(CHOICES)}")
    return choice


def choose(
    interpreted: ModuleType,
    import_compiled: Callable[[], ModuleType],
    source_sha256: str | None,
    env: str,
    what: str,
    source: str,
) -> tuple[ModuleType, str]:
    """(module, kind): the compiled module (``import_compiled()``), kind "compiled", or
    the ``interpreted`` module, kind "interpreted (why)".

    *source_sha256* is the hash of the interpreted file (taken when it was imported);
    *env* the variable that forces a form; *what* ("step", "law") and *source* (its file)
    name it in the messages.  ``$env=compiled`` makes a missing compiled form an
    ImportError; a value not in ``CHOICES`` is a ValueError.
    """
    choice = env_choice(env)
    if choice == "interpreted":
        return interpreted, f"interpreted ({env}=interpreted)"
    try:
        compiled = import_compiled()  # the guarded import: may be missing
    except ImportError as exc:
        why = f"no compiled {what}: {exc}"
    else:
        if source_sha256 is not None and getattr(compiled, "SOURCE_SHA256", None) == source_sha256:
            return compiled, "compiled"
        why = f"the compiled {what} {compiled.__file__} is of another {source}"
    if choice == "compiled":
        raise ImportError(f"{env}=compiled: {why}")
    return interpreted, f"interpreted ({why})"
