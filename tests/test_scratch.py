"""A killed build leaves no trace (fmu_build.scratch): its scratch folders go at the next
build, and no compiler it started runs on."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fmu_build.scratch import remove_stale, run_tool, scratch_dir

REPO = Path(__file__).resolve().parents[1]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_scratch_folders_of_gone_processes_are_removed(tmp_path):
    dead = tmp_path / f".build_{_dead_pid()}-abc"
    (dead / "sub").mkdir(parents=True)
    (dead / "sub" / "half.fmu").write_bytes(b"x" * 100)
    mine = tmp_path / f".build_{os.getpid()}-keep"
    mine.mkdir()
    other = tmp_path / ".build_notapid"
    other.mkdir()
    new = scratch_dir(tmp_path, ".build_")
    assert not dead.exists()  # a killed build's folder
    assert mine.exists() and other.exists()  # a live process's, and not a scratch name
    assert new.name.startswith(f".build_{os.getpid()}-") and new.is_dir()
    assert remove_stale(tmp_path, ".build_") == []


def test_build_fmu_removes_a_killed_build_s_folder(fmu_dir, tmp_path):
    """The next FMU build into the folder removes what a SIGKILLed one left."""
    import fmu_build

    dest = tmp_path / "fmus"
    dest.mkdir()
    left = dest / f".build_{_dead_pid()}-x"
    left.mkdir()
    fmu_build.build_spec(fmu_build.FMUS[-1], dest)
    assert not left.exists()
    assert not [p for p in dest.iterdir() if p.name.startswith(".build_")]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG")
def test_a_tool_dies_with_the_build(tmp_path):
    """A build process killed with SIGKILL takes its compiler with it."""
    marker = tmp_path / "tool.pid"
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); from fmu_build.scratch import "
        "run_tool; run_tool([sys.executable, '-c', 'import os, time, pathlib; "
        f'pathlib.Path(r"{marker}").write_text(str(os.getpid())); time.sleep(60)\'])'
    )
    build = subprocess.Popen([sys.executable, "-c", code, str(REPO)])
    for _ in range(200):
        if marker.exists() and marker.read_text():
            break
        time.sleep(0.05)
    tool = int(marker.read_text())
    build.kill()
    build.wait()
    for _ in range(100):
        try:
            os.kill(tool, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(tool, 9)
        pytest.fail("the tool ran on after the build was killed")
    # and a finished tool's result is what subprocess.run gives
    r = run_tool([sys.executable, "-c", "print(42)"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "42"
