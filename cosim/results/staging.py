"""A run of several controllers replaces the whole set of its outputs in ``--out``, or none
of it (``cosim.experiment.runner.run_scenario``).

While a ``Staging`` is active, ``Recording.save`` writes a whole (not aborted) recording
under a staged name, ``<stem>.staged.<id>.npz`` (``.csv``), and notes it; ``<id>`` is
the process and a random token, so concurrent runs into one folder never share a staged
file. When every controller has finished, ``commit()`` renames them all into place (an
earlier abort's ``<stem>.aborted.*`` removed, as a whole save does, and the staged files
of processes that are gone); the metrics, plots and page are written after it. When a
later controller aborts, ``set_aside()`` renames the staged recordings beside an earlier
complete recording of their stem, to ``<stem>.aborted.npz``, the rows of that aborted
rerun (``kept_whole`` names the one kept), or into place where there is none; the
earlier set stays as it was. The rows of the controller that aborted are saved as any
aborted run's (``Recording.save``).
"""

from __future__ import annotations

import glob
import os
import secrets
from contextvars import ContextVar, Token
from pathlib import Path
from typing import Any

from cosim.base import fsio

#: the tag of a staged recording's files
STAGED = ".staged"

_CURRENT: ContextVar[Staging | None] = ContextVar("staging", default=None)


def current() -> Staging | None:
    """The active staging, if any."""
    return _CURRENT.get()


class Staging:
    """``with Staging() as stage:`` whole recordings saved while it is active are staged;
    then ``stage.commit()`` or ``stage.set_aside()``."""

    def __init__(self) -> None:
        self.staged: list[tuple[Any, Path, bool]] = []
        #: this staging's file tag: another process or staging writing the same stem
        #: stages under its own name, and each renames only its own files
        self.tag = f"{STAGED}.{os.getpid()}-{secrets.token_hex(3)}"
        self._token: Token[Staging | None] | None = None

    def __enter__(self) -> Staging:
        self._token = _CURRENT.set(self)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._token is not None:
            _CURRENT.reset(self._token)
            self._token = None

    def add(self, rec: Any, stem: Path, earlier_whole: bool) -> None:
        """Noted by ``Recording.save``: ``rec`` is written under ``stem`` + ``self.tag``;
        ``earlier_whole``: ``stem.npz`` is the complete recording of an earlier run."""
        self.staged.append((rec, Path(stem), earlier_whole))

    def commit(self) -> None:
        """Every staged recording renamed into place, one after the other."""
        for rec, stem, _ in self.staged:
            self._move(rec, stem, "")
        self.staged = []

    def set_aside(self) -> list[Any]:
        """The set did not finish: each staged recording beside its stem's earlier complete
        recording (``.aborted``), or into place where there is none.  Returns the
        recordings moved."""
        moved = []
        for rec, stem, earlier_whole in self.staged:
            if earlier_whole:
                self._move(rec, stem, ".aborted")
                rec.kept_whole = stem.with_suffix(".npz")
            else:
                self._move(rec, stem, "")
            moved.append(rec)
        self.staged = []
        return moved

    @staticmethod
    def _move(rec: Any, stem: Path, tag: str) -> None:
        done = []
        for p in getattr(rec, "saved", None) or ():
            target = stem.with_suffix(tag + p.suffix)
            os.replace(p, target)
            done.append(target)
        rec.saved = done
        if not tag:  # a whole recording in place: an earlier abort's rows go
            for old in (stem.with_suffix(".aborted.npz"), stem.with_suffix(".aborted.csv")):
                old.unlink(missing_ok=True)
            remove_stale(stem)


def remove_stale(stem: Path) -> list[Path]:
    """Delete the staged files of ``stem`` whose process is gone (a set that a ``kill -9``
    stopped before its rename); those of a live process stay.  Returns the files deleted."""
    stem = Path(stem)
    removed = []
    for p in stem.parent.glob(glob.escape(stem.name) + STAGED + ".*"):
        pid = p.name[len(stem.name) + len(STAGED) + 1 :].partition("-")[0]
        if p.suffix not in (".npz", ".csv") or not pid.isdigit():
            continue
        if int(pid) == os.getpid() or fsio.process_alive(int(pid)):
            continue
        p.unlink(missing_ok=True)
        removed.append(p)
    return removed
