"""Hostile FMUs (tests/fixtures/hostile, a C FMU that misbehaves in fmi2DoStep): crashes,
exits, hangs, Ctrl-C, fatal errors and NaN named and their rows kept; `check` over
several scenarios and its JUnit report."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from helpers_byo import (
    _cli,
    _hostile_ssp,
)

from cosim.results.recording import Recording


def _rows_kept(out: Path, stem="h") -> int:
    return len(Recording.load(out / f"{stem}.npz"))


@pytest.mark.parametrize(
    "mode,how",
    [
        ("segfault", "killed by a segmentation fault"),
        ("abort", "killed by abort()"),
        ("exit", "ended with exit status 0 inside the FMU"),
    ],
)
def test_crashing_fmu_in_run_is_named_and_its_rows_kept(hostile, tmp_path, mode, how):
    """The child dies inside fmi2DoStep at t = 0.05 s: the message names the component, the
    call and the time; the 51 rows before (t = 0 ... 0.05) are in --out; exit 2."""
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", mode)
    r = _cli("run", ssp, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert (
        "h.ssp: component 'bad' (Hostile.fmu) in fmi2DoStep at t=0.050000 s: the "
        f"process {'was ' if mode != 'exit' else ''}{how}" in r.stderr
    ), r.stderr
    assert "Traceback" not in r.stderr and "51 recorded rows were saved" in r.stderr
    assert _rows_kept(tmp_path / "o") == 51
    assert not list((tmp_path / "o").glob("*.partial*"))


def test_exit_inside_an_fmu_never_passes_check(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "exit")
    r = _cli("check", ssp, cwd=tmp_path)
    assert r.returncode == 2 and "PASS" not in r.stdout
    assert re.search(
        r"ERROR .*h.ssp: the run did not finish: .*fmi2DoStep at t=0.050000 s: "
        r"the process ended with exit status 0",
        r.stdout,
    ), r.stdout
    assert "not saved (no --out)" in r.stdout


def test_hanging_fmu_is_stopped_at_the_timeout(hostile, tmp_path):
    import time as _t

    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "hang")
    t0 = _t.perf_counter()
    r = _cli("check", ssp, "--timeout", "2", "--out", tmp_path / "o", cwd=tmp_path)
    assert _t.perf_counter() - t0 < 30
    assert r.returncode == 2
    assert re.search(
        r"no end within --timeout 2 s \(wall clock\): component 'bad' "
        r"\(Hostile.fmu\) was in fmi2DoStep at t=0.050000 s",
        r.stdout,
    ), r.stdout
    assert _rows_kept(tmp_path / "o") == 51


def test_ctrl_c_stops_a_spinning_native_fmu_at_once(hostile, tmp_path):
    import signal
    import time as _t

    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "hang")
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "run",
            str(ssp),
            "--out",
            str(tmp_path / "o"),
            "-q",
            "--no-plots",
        ],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = _t.monotonic() + 60
    while not (tmp_path / "o" / "h.partial.f64").exists() and _t.monotonic() < deadline:
        _t.sleep(0.1)
    _t.sleep(1.5)  # the FMU is spinning by now (it starts at t = 0.05 s of simulation)
    t0 = _t.monotonic()
    p.send_signal(signal.SIGINT)
    _out, err = p.communicate(timeout=30)
    # at once: a spinning native FMU ignores Python's signal handling, so without the
    # supervisor's kill the run would hang until communicate's 30 s; 5 s leaves room for a
    # loaded machine (2.2 s measured with a load average of 7 on 2 cores)
    assert _t.monotonic() - t0 < 5.0
    assert p.returncode == 130, err
    assert "component 'bad' (Hostile.fmu) was in fmi2DoStep at t=0.050000 s" in err
    assert _rows_kept(tmp_path / "o") == 51


def test_fatal_in_dostep_keeps_the_rows_of_an_ssp_run(hostile, tmp_path):
    """run SYSTEM.ssp passes its output to the run: the rows of an aborted run are saved
    (before, the message said so and nothing was written)."""
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fatal")
    r = _cli("run", ssp, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 2
    assert "h.ssp: component 'bad': fmi2DoStep(t=0.050000, h=0.001) returned Fatal" in r.stderr
    assert "the model's state is corrupt" in r.stderr
    rec = Recording.load(tmp_path / "o" / "h.npz")
    assert len(rec) == 51 and "returned Fatal" in rec.meta["aborted"]


def test_nan_outputs_warn_in_run_and_fail_check(hostile, tmp_path):
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "nan")
    r = _cli("run", ssp, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 0
    assert "warning: " in r.stderr and "non-finite values (NaN or inf) in bad.y, bad.F" in r.stderr
    r = _cli("check", ssp, cwd=tmp_path)
    assert r.returncode == 1 and "FAIL" in r.stdout and "bad.y, bad.F" in r.stdout


def test_crashing_user_fmu_in_a_scenario_is_isolated(hostile, fmu_dir, tmp_path):
    """A scenario's own FMU ([components.load]) steps in the child process too."""
    import shutil as sh

    fmu = tmp_path / "Hostile.fmu"
    sh.copy(hostile, fmu)
    scn = tmp_path / "s.toml"
    scn.write_text(
        'name = "s"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n'
        f'[components.load]\nfmu = "{fmu}"\nparameters = {{ mode = 1 }}\n'
        'inputs = {}\noutputs = { F = "plant.F_L" }\n'
    )
    r = _cli(
        "run", scn, "--fmu-dir", fmu_dir, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path
    )
    assert r.returncode == 2, r.stderr
    assert (
        "component 'load' (Hostile.fmu) in fmi2DoStep at t=0.050000 s: the process was "
        "killed by a segmentation fault" in r.stderr
    )
    assert len(Recording.load(tmp_path / "o" / "s_pid.npz")) == 51


def test_check_runs_every_scenario_and_writes_junit(hostile, tmp_path):
    """A broken file, a crashing archive and a good one: all three reported, the worst
    verdict is the exit status, the JUnit report parses (junitparser) with the counts,
    and under GITHUB_ACTIONS every failure is an ::error annotation naming its file."""
    from junitparser import Error, Failure, JUnitXml

    bad = tmp_path / "bad.toml"
    bad.write_text("duration = 'x'\n")
    crash = _hostile_ssp(hostile, tmp_path / "crash.ssp", "segfault")
    nan = _hostile_ssp(hostile, tmp_path / "nan.ssp", "nan")
    good = _hostile_ssp(hostile, tmp_path / "good.ssp", "fine")
    report = tmp_path / "reports" / "check.xml"
    r = _cli(
        "check",
        bad,
        crash,
        nan,
        good,
        "--junit-xml",
        report,
        cwd=tmp_path,
        env={"GITHUB_ACTIONS": "true"},
    )
    assert r.returncode == 2
    lines = r.stdout.splitlines()
    assert any(ln.startswith(f"ERROR {bad}") and "cannot be loaded" in ln for ln in lines)
    assert any(ln.startswith(f"ERROR {crash}") and "segmentation fault" in ln for ln in lines)
    assert any(ln.startswith(f"FAIL {nan}") for ln in lines)
    assert any(ln.startswith(f"PASS {good}") for ln in lines)
    notes = [ln for ln in lines if ln.startswith("::error ")]
    assert len(notes) == 3 and all(f"file={p}" in "".join(notes) for p in (bad, crash, nan))
    xml = JUnitXml.fromfile(str(report))
    suites = {s.name: s for s in xml}
    assert set(suites) == {str(p) for p in (bad, crash, nan, good)}
    assert (xml.tests, xml.failures, xml.errors) == (6, 1, 2)
    results = {(s.name, c.name): c.result for s in xml for c in s}
    assert isinstance(results[(str(crash), "run")][0], Error)
    fail = results[(str(nan), "finite_signals")][0]
    assert isinstance(fail, Failure) and "bad.y" in fail.message
    assert results[(str(good), "finite_signals")] == []
    import xml.etree.ElementTree as ET

    props = {
        p.get("name"): p.get("value")
        for p in ET.parse(report).iter("property")
        if p.get("name") in ("measured", "limit")
    }
    assert set(props) == {"measured", "limit"}


def test_check_junit_has_measured_value_and_limit_per_criterion(fmu_dir, tmp_path):
    """Our own scenario: a testcase per controller and criterion, measured and limit."""
    from junitparser import JUnitXml

    scn = tmp_path / "c.toml"
    scn.write_text(
        'name = "c"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n[criteria]\n'
        "max_abs_e1 = 1.0\npeak_i_q = 1e-9\n"
    )
    report = tmp_path / "j.xml"
    r = _cli("check", scn, "--fmu-dir", fmu_dir, "--junit-xml", report, cwd=tmp_path)
    assert r.returncode == 1 and "peak_i_q" in r.stdout
    xml = JUnitXml.fromfile(str(report))
    cases = {c.name: c for s in xml for c in s}
    assert set(cases) == {"run", "max_abs_e1", "peak_i_q"}
    assert all(c.classname == "c.pid" and c.time > 0 for c in cases.values())
    assert cases["max_abs_e1"].is_passed and not cases["peak_i_q"].is_passed
    import xml.etree.ElementTree as ET

    tc = next(t for t in ET.parse(report).iter("testcase") if t.get("name") == "peak_i_q")
    props = {p.get("name"): float(p.get("value")) for p in tc.iter("property")}
    assert props["limit"] == 1e-9 and props["measured"] > 1e-9
