"""Result files written atomically, and output folders checked before any work.

Every file the product writes as a result (recordings, metrics, plots, checkpoints, gains,
SSP archives, campaign reports) goes through ``atomic_write``: the content is written to a
temporary file in the destination's folder (a unique name per writer), flushed to disk,
then renamed over the destination (``os.replace``, atomic on POSIX and Windows within one
file system).  A reader, or a second run writing the same file at the same time, sees
either the old file or a complete new one, never a mix: with two concurrent writers the
last rename wins and each file is whole.  A failed write leaves the old file in place and
removes its temporary file.

``check_output_dir`` is what every command calls on its output folder before the first
step: it creates the folder and proves it writable, or raises ``OutputError`` naming the
path and the reason.

``read_bounded`` is how an input file (a scenario, a gains file, a parameter set) is read:
at most its limit, by reading and not by ``stat`` (a device such as ``/dev/zero``, a FIFO
or a ``/proc`` file reports a size of 0 and has no end).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, TypeAlias

from cosim.base.errors import CosimError
from cosim.base.values import check_nesting

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: a file or folder as the callers name it: a str or a Path
StrPath: TypeAlias = "str | os.PathLike[str]"


class OutputError(CosimError):
    """An output folder or file cannot be created or written."""


class InputTooLarge(CosimError):
    """An input file holds more than its limit (said in bytes, of what was read)."""


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _size(n: int) -> str:
    return f"{n / 1024**2:.3g} MiB" if n >= 1024**2 else f"{n} bytes"


def read_input(path: StrPath, limit: int, syntax: str) -> str:
    """The UTF-8 text of the input file *path* (``read_bounded``), its nesting checked
    (``cosim.base.values.check_nesting``; *syntax* "toml" or "json") before a parser that
    recurses once per level reads it."""
    text = read_bounded(path, limit).decode()
    check_nesting(text, syntax)
    return text


def read_bounded(path: StrPath, limit: int) -> bytes:
    """The bytes of the file *path*, at most *limit* of them: ``InputTooLarge`` when there
    are more (at most ``limit + 1`` are read, whatever the file claims); OSError as
    ``open`` and ``read`` raise it."""
    with open(path, "rb") as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise InputTooLarge(
            f"more than the limit of {_size(limit)} (read up to the limit; a device or "
            "FIFO is read like a file)"
        )
    return data


def check_output_dir(folder: StrPath, what: str = "output folder") -> Path:
    """Create ``folder`` (and parents) and prove it writable; returns it as a Path."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{what} {folder} is not a folder (a file is in the way)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputError(
            f"{what} {folder} cannot be created: a file is in the way in its path"
        ) from None
    except OSError as exc:
        raise OutputError(f"{what} {folder} cannot be created: {_why(exc)}") from None
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write_probe_")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{what} {folder} is not writable: {_why(exc)}") from None
    return folder


@contextlib.contextmanager
def atomic_write(path: StrPath, mode: str = "wb", **open_kwargs: Any) -> Iterator[IO[Any]]:
    """``with atomic_write(path, "w") as fh: ...``: ``path`` appears complete or not at all.

    The temporary file (``.<name>.<random>.tmp`` beside ``path``) is renamed into place
    when the block ends without an exception and removed otherwise.  The file gets mode
    0o644 (less the umask), as an ordinary ``open`` would give.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode={mode!r}: 'w' or 'wb'")
    path = Path(path)
    folder = path.parent
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except FileNotFoundError:
        raise OutputError(f"cannot write {path}: folder {folder} does not exist") from None
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {_why(exc)}") from None
    try:
        with os.fdopen(fd, mode, **open_kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, CosimError):
            raise OutputError(f"cannot write {path}: {_why(exc)}") from None
        raise


def write_bytes(path: StrPath, data: bytes) -> Path:
    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_text(path: StrPath, text: str) -> Path:
    with atomic_write(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)
    return Path(path)


def save_figure(fig: Figure, path: StrPath, **kwargs: Any) -> Path:
    """``fig.savefig`` through ``atomic_write`` (the format from the file name)."""
    path = Path(path)
    fmt = kwargs.pop("format", path.suffix.lstrip(".") or "png")
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format=fmt, **kwargs)
    return path


class AppendLog:
    """An append-only file of text lines, each written whole and flushed to disk as it comes
    (one ``write`` of a complete line on a file opened with O_APPEND), so a crash later
    loses none of the lines already written."""

    def __init__(self, path: StrPath) -> None:
        self.path = Path(path)
        self._fd: int | None
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {_why(exc)}") from None

    def write_line(self, line: str) -> None:
        if self._fd is None:
            raise ValueError(f"{self.path}: the log is closed")
        data = (line.rstrip("\n") + "\n").encode("utf-8")
        os.write(self._fd, data)
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> AppendLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` (the writer named in a file's name or header) still runs;
    one of another user's counts as alive."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # alive, another user's
        return True
    return True


_LOCKS: dict[str, int] = {}


def hold_lock(path: StrPath, what: str) -> None:
    """Hold an exclusive lock on ``<path>.lock`` for the rest of this process (released
    when it exits, also when it is killed), or raise ``OutputError`` naming the process
    that holds it.  Held again by this process: nothing to do."""
    import fcntl

    lock = Path(str(path) + ".lock")
    key = str(lock.resolve())
    if key in _LOCKS:
        return
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise OutputError(f"cannot lock {what} {path}: {_why(exc)}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 64).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise OutputError(
            f"{what} {path} is in use by another run (process {holder}); "
            "wait for it to end or stop it first"
        ) from None
    os.ftruncate(fd, 0)
    os.write(fd, str(os.getpid()).encode())
    _LOCKS[key] = fd
