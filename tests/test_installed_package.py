"""The README's first command as a user runs it: the project's wheel, not the checkout,
installed into a fresh virtual environment, builds its FMUs and compiled forms from the
installed files and runs a scenario with the same numbers as the checkout.

The suite itself runs from an editable install, which reads every file from the checkout:
a file the wheel leaves out (a ``.pxd`` a compiled form needs, a patch of the FMU binary, a
scenario or gains file) breaks only the installed package, so only a run of the installed
package shows it.  The venv's packages come from the package index (the pip cache, after
the suite's own install); the FMU binary and the compiled forms come from the user's
build cache where the same sources were built before.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "short.toml"


def _metrics(path: Path) -> dict:
    """The metrics file's figures but the real-time factor (the machine's, not the run's)."""
    data = json.loads(path.read_text())
    for result in data.values():
        if isinstance(result, dict):
            result.get("metrics", {}).pop("real_time_factor", None)
    return data


@pytest.mark.slow
def test_the_installed_wheel_runs_a_scenario_with_the_checkouts_numbers(wheel, tmp_path):
    venv = tmp_path / "venv"
    r = subprocess.run(
        [sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stdout + r.stderr
    bin_dir = venv / "bin"
    # nothing of the checkout or of this environment on the installed package's path
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    r = subprocess.run(
        [str(bin_dir / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check",
         str(wheel)],
        capture_output=True,
        text=True,
        timeout=1200,
        env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    work = tmp_path / "work"
    work.mkdir()
    where = subprocess.run(
        [str(bin_dir / "python"), "-c",
         "import emla_cosim, cosim, fmu_src, plant_model, emla_controller_fmu as c\n"
         "for m in (emla_cosim, cosim, fmu_src, plant_model, c): print(m.__file__)"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=work,
        env=env,
    )  # fmt: skip
    assert where.returncode == 0, where.stderr
    site = str(venv.resolve())
    for line in where.stdout.split():
        assert str(Path(line).resolve()).startswith(site), f"{line} is not the installed package's"

    args = ["run", str(SCENARIO), "--controller", "drs-blf", "--no-plots", "-q"]
    installed = subprocess.run(
        [str(bin_dir / "emla-cosim"), *args, "--out", str(work / "installed")],
        capture_output=True,
        text=True,
        timeout=1200,
        cwd=work,
        env=env,
    )
    assert installed.returncode == 0, installed.stdout[-3000:] + installed.stderr[-3000:]
    assert "criteria passed" in installed.stdout, installed.stdout
    checkout = subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args, "--out", str(tmp_path / "checkout")],
        capture_output=True,
        text=True,
        timeout=1200,
        cwd=REPO,
    )
    assert checkout.returncode == 0, checkout.stdout[-3000:] + checkout.stderr[-3000:]
    got = _metrics(work / "installed" / "short_metrics.json")
    want = _metrics(tmp_path / "checkout" / "short_metrics.json")
    assert got == want
