"""Scratch folders and tool processes of the build that a killed build leaves no trace of.

* ``scratch_dir(parent, prefix)``: a private folder ``<prefix><pid>-<random>`` beside what
  the build writes.  Each call first removes the scratch folders of that prefix whose
  process is gone (a build killed by SIGKILL, or a crash, cannot clean up after itself).
* ``find_tool(env, names)``, ``tool_version(cmd)``: a compiler from ``$CC``/``$CXX`` or
  PATH, and the first line of its ``--version`` (None when it fails).
* ``run_tool(cmd, ...)``: ``subprocess.run`` of a compiler or CMake step that dies with
  the build (Linux: ``PR_SET_PDEATHSIG``), so no compiler runs on orphaned after the build
  was killed.
* ``artefact_record(path)``, ``cache_mismatch(path, record)``, ``read_verified(path)``: the
  size and SHA-256 of a cached binary, recorded at build time in the ``build.json`` beside
  it (``"artefact"``), checked when the cache is reused and when a binary is packaged, so
  that a truncated or altered binary is rebuilt (and said so), never loaded or shipped.
  ``discard(folder)`` moves a failed cache entry aside and removes it.

Standard library only.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = [
    "RECORD",
    "CacheMismatch",
    "artefact_record",
    "cache_mismatch",
    "discard",
    "find_tool",
    "read_verified",
    "remove_stale",
    "reusable",
    "run_tool",
    "scratch_dir",
    "tool_version",
]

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
    dies, so a killed build leaves no compiler running.  The tool runs in a session of its
    own, and the build stopped by anything while it runs (Ctrl-C, SIGTERM taken as an
    exception, the timeout) kills its whole process group: a compiler driver's ``cc1``
    and ``as``, make's jobs, not only the driver."""
    if sys.platform.startswith("linux"):
        kwargs.setdefault("preexec_fn", _die_with_parent)
    timeout = kwargs.pop("timeout", None)
    check = kwargs.pop("check", False)
    if kwargs.pop("capture_output", False):
        kwargs["stdout"] = kwargs["stderr"] = subprocess.PIPE
    with subprocess.Popen(cmd, start_new_session=True, **kwargs) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except BaseException:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except OSError:  # the group is gone already
                pass
            proc.wait()
            raise
    r = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    if check:
        r.check_returncode()
    return r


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


# --- the cache's record of each binary it holds ---------------------------------------------
#: the build record beside a cached binary (``<cache>/<key>/build.json``)
RECORD = "build.json"


class CacheMismatch(Exception):
    """A cached binary differs from the size and SHA-256 recorded when it was built."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def artefact_record(path) -> dict:
    """{"name", "size", "sha256"} of the built binary *path* (for its build record)."""
    data = Path(path).read_bytes()
    return {"name": Path(path).name, "size": len(data), "sha256": _sha256(data)}


def _recorded(path: Path) -> dict:
    """The ``artefact`` entry of the build record beside *path*; CacheMismatch if none."""
    record = path.parent / RECORD
    try:
        entry = json.loads(record.read_text()).get("artefact")
    except (OSError, ValueError, AttributeError) as exc:
        raise CacheMismatch(f"its build record {record} cannot be read ({exc})") from exc
    if (
        not isinstance(entry, dict)
        or entry.get("name") != path.name
        or not isinstance(entry.get("size"), int)
        or not isinstance(entry.get("sha256"), str)
    ):
        raise CacheMismatch(f"its build record {record} has no size and SHA-256 of {path.name}")
    return entry


def _check(path: Path, data: bytes, entry: dict) -> None:
    if len(data) != entry["size"]:
        raise CacheMismatch(f"{len(data)} bytes, built as {entry['size']}")
    if _sha256(data) != entry["sha256"]:
        raise CacheMismatch(f"SHA-256 {_sha256(data)[:12]}..., built as {entry['sha256'][:12]}...")


def cache_mismatch(path) -> str | None:
    """None if the cached binary *path* is there and matches its build record, else why not
    (in a few words)."""
    path = Path(path)
    try:
        if not path.is_file():
            return "it is missing"
        entry = _recorded(path)
        if path.stat().st_size != entry["size"]:  # cheap first: a truncated file
            raise CacheMismatch(f"{path.stat().st_size} bytes, built as {entry['size']}")
        _check(path, path.read_bytes(), entry)
    except CacheMismatch as exc:
        return str(exc)
    except OSError as exc:
        return f"it cannot be read ({exc})"
    return None


def read_verified(path) -> bytes:
    """The bytes of the cached binary *path*, checked against its build record (the bytes
    packaged are the bytes checked); CacheMismatch naming the file if they differ."""
    path = Path(path)
    try:
        data = path.read_bytes()
        _check(path, data, _recorded(path))
    except (CacheMismatch, OSError) as exc:
        raise CacheMismatch(f"the cached binary {path} is not the one built: {exc}") from exc
    return data


def reusable(out_dir, lib) -> bool:
    """True if the cache entry *out_dir* holds the binary *lib* as built; an entry that does
    not is said so on stderr and removed (the caller rebuilds it)."""
    if not Path(out_dir).exists():
        return False
    why = cache_mismatch(lib)
    if why is None:
        return True
    print(
        f"build_fmu: the cached {lib} is not the one built ({why}): rebuilding it",
        file=sys.stderr,
        flush=True,
    )
    discard(out_dir)
    return False


def discard(folder) -> None:
    """Remove the cache entry *folder* (renamed aside first, so that a concurrent build sees
    it either whole or gone)."""
    folder = Path(folder)
    remove_stale(folder.parent, ".stale")  # a discard killed before it finished
    aside = Path(tempfile.mkdtemp(prefix=f".stale{os.getpid()}-", dir=folder.parent))
    try:
        os.replace(folder, aside / folder.name)
    except OSError:
        pass  # gone already (a concurrent build discarded it)
    shutil.rmtree(aside, ignore_errors=True)
