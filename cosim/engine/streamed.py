"""The file a supervised run streams its rows into (``cosim.engine.isolation``): one
writer per recording stem, the row count in the file's own header, the file of a run
that did not end kept.

``<out>/<stem>.partial.f64`` (``cosim.results.recording``: a header, then the raw float64
rows) appears under its name already locked (``flock``, by the process that supervises the
run, for as long as it runs): a second run of the same stem into the same folder finds it
locked and is refused, naming the process, before it touches it.  A file of that name that
nobody holds is the rows of a run whose process was killed: it is moved aside to
``<stem>.<time>.partial.f64`` (with its ``.json``), said on stderr, and kept; ``emla-cosim
plot`` and ``Recording.load`` read it.
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from cosim.base.fsio import OutputError
from cosim.engine.fmi import scratch_folder
from cosim.results.recording import (
    PARTIAL_HEADER,
    PARTIAL_MAGIC,
    PARTIAL_SUFFIX,
    partial_header,
    partial_sidecar,
)


class StreamFile:
    """The claimed row file: ``path``, ``fd`` (the lock, held until ``release``)."""

    def __init__(self, path: Path, fd: int, scratch: bool, size: int):
        self.path, self.fd, self.scratch, self.size = path, fd, scratch, size

    def release(self) -> None:
        """Remove the file (its rows are in the saved recording by now) and the lock."""
        for p in (self.path, partial_sidecar(self.path)):
            try:
                p.unlink()
            except OSError:
                pass
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1
        if self.scratch:
            try:
                self.path.parent.rmdir()
            except OSError:
                pass


def claim(output, n_rows: int, width: int, names: list[str]) -> StreamFile:
    """The row file of a run: beside the recording (kept if the supervisor is killed),
    else in the scratch folder; locked; its header written and its space reserved up
    front (a full disk is an error here, not a SIGBUS in the child)."""
    size = PARTIAL_HEADER + n_rows * width * 8
    if output is None:
        path = scratch_folder("rows_") / ("rows" + PARTIAL_SUFFIX)
        fd = _create(path, size, width)
        return StreamFile(path, fd, True, size)
    stem = Path(output)
    path = stem.with_name(stem.name + PARTIAL_SUFFIX)
    for _ in range(10):
        _move_aside_if_stale(path, stem)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        fd = _create(tmp, size, width)
        try:
            os.link(tmp, path)  # appears under its name already locked
        except FileExistsError:
            os.close(fd)
            continue
        except OSError as exc:
            os.close(fd)
            raise OutputError(f"cannot create {path}: {exc.strerror or exc}") from None
        finally:
            try:
                tmp.unlink()
            except OSError:
                pass
        try:
            partial_sidecar(path).write_text(
                json.dumps({"names": names, "dtype": "float64", "row_width": width})
            )
        except OSError as exc:
            StreamFile(path, fd, False, size).release()
            raise OutputError(f"cannot write {partial_sidecar(path)}: {exc}") from None
        return StreamFile(path, fd, False, size)
    raise OutputError(f"{path}: created and removed by other runs as this one claimed it")


def _create(path: Path, size: int, width: int) -> int:
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
    except OSError as exc:
        raise OutputError(f"cannot create {path}: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.ftruncate(fd, size)
        if hasattr(os, "posix_fallocate"):
            try:
                os.posix_fallocate(fd, 0, size)
            except OSError as exc:
                if exc.errno not in (95, 22):  # EOPNOTSUPP/EINVAL: the FS cannot
                    raise
        head = PARTIAL_MAGIC + np.array([0, width, os.getpid()], dtype="<i8").tobytes()
        os.pwrite(fd, head, 0)
    except OSError as exc:
        os.close(fd)
        try:
            path.unlink()
        except OSError:
            pass
        raise OutputError(
            f"cannot reserve {size / 1024**2:.1f} MiB for the rows in {path}: {exc.strerror or exc}"
        ) from None
    return fd


def _move_aside_if_stale(path: Path, stem: Path) -> None:
    """A row file at ``path``: held by a live run (refused, naming it) or left by a run
    that did not end (moved aside and kept, said on stderr)."""
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(f"cannot open {path}: {exc.strerror or exc}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = f"process {partial_header(path)[2]}"
            except Exception:
                holder = "another process"
            raise OutputError(
                f"recording {stem} is being written by another run ({holder}) into "
                f"{path.parent}: give another --out, or wait for that run to end"
            ) from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if not same:  # moved or replaced meanwhile: look again
            return
        try:
            rows = partial_header(path)[0]
        except Exception:
            rows = None
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(os.fstat(fd).st_mtime))
        for n in range(1000):
            kept = stem.with_name(f"{stem.name}.{stamp}{f'-{n}' if n else ''}{PARTIAL_SUFFIX}")
            if not kept.exists():
                break
        try:
            os.rename(partial_sidecar(path), partial_sidecar(kept))
        except OSError:
            pass
        os.rename(path, kept)
    finally:
        os.close(fd)
    count = f"{rows} rows" if rows is not None else "rows"
    print(
        f"emla-cosim: the {count} streamed by an earlier run of {stem.name} that did not "
        f"end are kept as {kept} (emla-cosim plot reads it)",
        file=sys.stderr,
        flush=True,
    )
