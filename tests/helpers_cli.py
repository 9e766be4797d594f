"""Shared code of the tests of what a run keeps and refuses (test_results_kept.py,
test_archive_guard.py, test_scenario_and_option_values.py,
test_checkpoints_and_interrupts.py, test_signals_keep_rows.py, test_byo_processes.py): a
tiny scenario, its file, the command line, the live processes naming a path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


TINY = (
    'duration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
    'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n'
)


def cli(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], cwd=REPO, capture_output=True, text=True, **kw
    )


def scenario(tmp_path, text, name="s"):
    p = tmp_path / f"{name}.toml"
    p.write_text(f'name = "{name}"\n' + text)
    return p


def processes_naming(text: str) -> list[int]:
    """The live processes whose command line holds ``text`` (a test's own path or marker)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if text in cmd and state != "Z":
            found.append(int(d.name))
    return found
