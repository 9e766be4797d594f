"""Shared by the benchmark scripts: the same benchmark run on another revision of the
project, side by side with this tree, so that a speed-up is a ratio measured in one run
on one machine (wall figures from different days move by tens of percent here).

    with Worktree("fb06e67") as old:
        old.run(["benchmarks/bench_tuning.py", "--rate-only"])   # that revision's script

``Worktree`` checks the revision out into a temporary git worktree (``git worktree add
--detach``), builds its FMUs and compiled forms there with its own ``build_fmu.py``, and
runs its scripts with that tree first on ``PYTHONPATH``, so that its packages, not this
tree's editable install, are imported.  The worktree is removed on exit.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


class Worktree:
    """A revision of this repository checked out and built in a temporary folder."""

    def __init__(self, rev: str) -> None:
        self.rev = rev
        self.path: Path | None = None
        self._tmp: str | None = None

    def __enter__(self) -> Worktree:
        if shutil.which("git") is None:
            raise RuntimeError("--against needs git")
        r = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--verify", "--quiet", f"{self.rev}^{{commit}}"],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            raise ValueError(f"--against {self.rev!r}: not a revision of {REPO}")
        self.commit = r.stdout.strip()
        self._tmp = tempfile.mkdtemp(prefix="emla-against-")
        self.path = Path(self._tmp) / "tree"
        subprocess.run(
            [
                "git",
                "-C",
                str(REPO),
                "worktree",
                "add",
                "--detach",
                "--quiet",
                str(self.path),
                self.commit,
            ],
            check=True,
        )
        try:
            self.run(["build_fmu.py"], quiet=True)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def env(self) -> dict:
        """The environment its scripts run in: its tree first on the import path."""
        old = os.environ.get("PYTHONPATH")
        return {**os.environ, "PYTHONPATH": str(self.path) + (os.pathsep + old if old else "")}

    def run(self, argv: list[str], quiet: bool = False) -> str:
        """``python argv...`` in the worktree; its standard output (RuntimeError naming
        the command and the end of its output if it fails)."""
        r = subprocess.run(
            [sys.executable, *argv],
            cwd=self.path,
            env=self.env(),
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
            raise RuntimeError(f"{' '.join(argv)} at {self.rev} failed:\n{tail}")
        return "" if quiet else r.stdout

    def __exit__(self, *exc) -> None:
        if self.path is not None:
            subprocess.run(
                ["git", "-C", str(REPO), "worktree", "remove", "--force", str(self.path)],
                capture_output=True,
            )
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
        self.path = self._tmp = None
