"""docs/tools.md ("Use the FMUs in your tool"): every Python recipe of the page run as it is
written, from a fresh folder laid out as a user's checkout would be (the session's FMUs as
build/fmus, the scenarios and the cross-check inputs beside them)."""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "tools.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)


def test_the_page_has_its_recipes_and_names_the_untested_hosts():
    text = PAGE.read_text()
    assert len(_blocks()) == 3
    for host in ("fmpy", "ecos", "libcosim", "OpenModelica", "Simulink"):
        assert f"## {host}" in text or "## OpenModelica, Simulink" in text, host
    assert "*Not tested here.*" in text


@pytest.fixture
def checkout(fmu_dir, tmp_path, monkeypatch):
    shutil.copytree(fmu_dir, tmp_path / "build" / "fmus")
    (tmp_path / "scenarios").symlink_to(REPO / "cosim" / "scenarios")
    (tmp_path / "cross-check").symlink_to(REPO / "cross-check")
    monkeypatch.chdir(tmp_path)
    # the recipes call emla-cosim: the venv's scripts first, as in an activated venv
    monkeypatch.setenv("PATH", f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    return tmp_path


@pytest.mark.slow
@pytest.mark.parametrize("k", range(3))
def test_every_python_recipe_runs(k, checkout, capsys):
    code = _blocks()[k]
    if "libcosimpy" in code and importlib.util.find_spec("libcosimpy") is None:
        pytest.skip("libcosimpy is not installed (.ci/run installs it)")
    if "ours/short_pid.csv" in code:  # the page says how that file is made: make it so
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "cosim.cli",
                "run",
                "scenarios/short.toml",
                "--controller",
                "pid",
                "--csv",
                "--out",
                "ours",
                "-q",
                "--no-plots",
                "--fmu-dir",
                "build/fmus",
            ],
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert r.returncode == 0, r.stdout + r.stderr
    if "libcosimpy" in code:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "cosim.cli",
                "export-ssp",
                "scenarios/short.toml",
                "--controller",
                "pid",
                "-o",
                "short.ssp",
                "--fmu-dir",
                "build/fmus",
            ],
            check=True,
            capture_output=True,
            timeout=900,
        )
    exec(compile(code, f"docs/tools.md block {k + 1}", "exec"), {})
    out = capsys.readouterr().out
    if k == 0:
        assert out.strip().splitlines()[-1] == "0.0"  # as the page's comment says
    if k == 1:
        m = re.search(r"max \|x_true\| difference (\S+) m, after 1 s (\S+) m", out)
        assert m, out
        # the page's figures: within 2.3e-5 m (PID), within 6.8e-6 m after 1 s
        assert float(m.group(1)) < 3e-5 and float(m.group(2)) < 1e-5, out
