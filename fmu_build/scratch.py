"""Scratch folders and tool processes of the build that a killed build leaves no trace of.

* ``scratch_dir(parent, prefix)``: a private folder ``<prefix><pid>-<random>`` beside what
  the build writes.  Each call first removes the scratch folders of that prefix whose
  process is gone (a build killed by SIGKILL, or a crash, cannot clean up after itself).
* ``find_tool(env, names)``, ``tool_version(cmd)``: a compiler from ``$CC``/``$CXX`` or
  PATH, and the first line of its ``--version`` (None when it fails).
* ``run_tool(cmd, ...)``: ``subprocess.run`` of a compiler or CMake step that dies with
  the build (Linux: ``PR_SET_PDEATHSIG``), so no compiler runs on orphaned after the build
  was killed.

Standard library only.
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["find_tool", "remove_stale", "run_tool", "scratch_dir", "tool_version"]

_PR_SET_PDEATHSIG = 1


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def remove_stale(parent, prefix: str) -> list[Path]:
    """Remove ``<prefix><pid>-*`` folders in *parent* whose process is gone; the removed."""
    parent = Path(parent)
    pattern = re.compile(re.escape(prefix) + r"(\d+)-")
    removed: list[Path] = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return removed
    for p in entries:
        m = pattern.match(p.name)
        if m and p.is_dir() and not p.is_symlink() and not _alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def scratch_dir(parent, prefix: str) -> Path:
    """A new private folder ``<prefix><this pid>-<random>`` in *parent*, after removing the
    ones of processes that are gone."""
    remove_stale(parent, prefix)
    return Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-", dir=parent))


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def run_tool(cmd, **kwargs) -> subprocess.CompletedProcess:
    """``subprocess.run(cmd, **kwargs)``; on Linux the tool is killed when this process
    dies, so a killed build leaves no compiler running."""
    if sys.platform.startswith("linux"):
        kwargs.setdefault("preexec_fn", _die_with_parent)
    return subprocess.run(cmd, **kwargs)


def find_tool(env: str, names) -> tuple[str | None, list[str]]:
    """(path or None, the names looked for): ``$<env>`` if set, else the first of *names*
    on PATH."""
    names = [os.environ[env]] if os.environ.get(env) else list(names)
    return next((p for p in map(shutil.which, names) if p), None), names


def tool_version(cmd: list[str]) -> str | None:
    """The first line a tool's ``--version`` prints; None when it cannot run or fails."""
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    return (r.stdout or r.stderr).strip().splitlines()[0] if r.returncode == 0 else None
