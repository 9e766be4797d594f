"""Scenarios and the command line (`emla-cosim run`, `emla-cosim check`): the shipped
scenarios pass, a violation fails, --algorithm, bad scenario files, errors without a
traceback."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers_master import REPO

from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError
from cosim.results.recording import Recording


def run_cli(*args, cwd=REPO):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], cwd=cwd, capture_output=True, text=True
    )


@pytest.mark.slow
def test_check_passes_on_shipped_scenarios_and_fails_on_violation(fmu_dir, tmp_path):
    shipped = sorted((REPO / "scenarios").glob("*.toml"))
    assert {p.name for p in shipped} >= {"paper.toml", "short.toml", "tuning.toml"}
    # two `check` processes, each on every other scenario: the run uses both cores
    halves = [shipped[0::2], shipped[1::2]]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "cosim.cli", "check", *map(str, h), "--fmu-dir", str(fmu_dir)],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for h in halves
    ]
    outs = [p.communicate() for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, out + err
    runs = sum(len(load_scenario(p).controllers) for p in shipped)  # a verdict a run
    verdicts = [line for out, _ in outs for line in out.splitlines() if line.startswith("PASS ")]
    assert len(verdicts) == runs
    strict = tmp_path / "strict.toml"
    text = (
        (REPO / "scenarios" / "short.toml")
        .read_text()
        .replace('"../params/', f'"{REPO / "cosim" / "params"}/')
    )  # the committed gains, from tmp
    strict.write_text(text.replace("max_abs_e1 = 0.010", "max_abs_e1 = 0.0001"))
    r = run_cli("check", str(strict), "--fmu-dir", str(fmu_dir))
    assert r.returncode == 1
    assert (
        "FAIL" in r.stdout and "max_abs_e1 =" in r.stdout and "exceeds the bound 0.0001" in r.stdout
    )


def test_cli_algorithm_option_overrides_the_scenario(fmu_dir, tmp_path):
    """--algorithm on run (and the other commands): the recording says which was run, and
    the zero-delay run differs from the default (Jacobi) one."""
    scn = tmp_path / "a.toml"
    scn.write_text(
        (REPO / "scenarios" / "short.toml")
        .read_text()
        .replace("duration = 20.0", "duration = 0.5")
        .replace('"../params/', f'"{REPO / "cosim" / "params"}/')
    )
    recs = {}
    for alg in ("gauss-seidel", None):
        out = tmp_path / (alg or "default")
        extra = ["--algorithm", alg] if alg else []
        r = run_cli(
            "run",
            str(scn),
            "--controller",
            "pid",
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            str(out),
            "--no-plots",
            "-q",
            *extra,
        )
        assert r.returncode == 0, r.stderr
        assert f"[{alg or 'jacobi'}]" in r.stdout
        recs[alg] = Recording.load(out / "short_pid.npz")
        assert recs[alg].meta["algorithm"] == (alg or "jacobi")
    assert not np.array_equal(recs[None]["plant.i_q"], recs["gauss-seidel"]["plant.i_q"])
    r = run_cli("check", str(scn), "--fmu-dir", str(fmu_dir), "--algorithm", "seidel")
    assert r.returncode == 2 and "invalid choice: 'seidel'" in r.stderr


@pytest.mark.parametrize(
    "text,match",
    [
        (
            "duration = 1.0\n[load]\nkind = 'sine'\n",
            r"kind = 'sine': expected one of none, paper, step, ramp, table",
        ),
        ("duration = -1.0\n", r"duration = -1.0 \(a float\): expected a finite number > 0"),
        ("duration = 1.0\ncontrollers = ['lqr']\n", "unknown controller 'lqr'"),
        ("duration = 1.0\n[criteria]\nspeed = 1\n", "unknown criterion 'speed'"),
        ("duration = 1.0\n[trajectory]\nwaypoints = '0:0; 1:x'\n", "waypoints"),
        ("duration = [\n", "not valid TOML"),
        ("duration = 1.0005\n", "not a whole number of step_size = 0.001 steps"),
    ],
)
def test_bad_scenarios(tmp_path, text, match):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)


def test_cli_reports_errors_without_traceback(tmp_path):
    r = run_cli("run", str(tmp_path / "missing.toml"))
    assert r.returncode == 2
    assert "does not exist" in r.stderr and "Traceback" not in r.stderr
