"""The project's wheel, built as ``pip install .`` builds it (tests/test_bridge.py,
tests/test_installed_package.py)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def tracked_files() -> list[str] | None:
    """The checkout's tracked files (None where it is not a git checkout)."""
    r = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z"], capture_output=True, timeout=60)
    if r.returncode != 0:
        return None
    return [n for n in r.stdout.decode().split("\0") if n and (REPO / n).is_file()]


def build_wheel(folder: Path, files: list[str]) -> Path:
    """The wheel of ``files`` (copied first: a checkout's egg-info, an editable install's,
    lists files of its own, which setuptools would add to the wheel), built in
    ``folder``."""
    src = folder / "src"
    for name in files:
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, src / name)
    out = folder / "wheel"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = out.glob("emla_cosim-*.whl")
    return wheel
