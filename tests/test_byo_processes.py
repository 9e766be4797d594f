"""A user's FMU and the processes around it (tests/fixtures/hostile): one writer per
recording stem, helper processes ended with the run and never holding the caller's
output, an FMU that forks, a crash while a library loads, a hang in fmi2Terminate, the
streamed rows of a killed master kept and readable, an aborted rerun beside a complete
recording."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from helpers_byo import _cli, _hostile_ssp
from helpers_cli import processes_naming

from cosim.results.recording import Recording


def _popen(*args, cwd):
    return subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", *map(str, args)],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(cond, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def _partials(out: Path) -> list[Path]:
    return sorted(out.glob("*.partial.f64")) if out.is_dir() else []


def _spinning(ssp: Path, out: Path, tmp_path: Path, *extra):
    """A run of ``ssp`` whose FMU spins from t = 0.05 s, started and spinning."""
    p = _popen("run", ssp, "--out", out, "-q", "--no-plots", *extra, cwd=tmp_path)
    _wait_for(lambda: bool(_partials(out)))
    time.sleep(1.5)  # at t = 0.05 s of simulation by now
    return p


def test_two_runs_of_one_stem_in_one_out_never_share_its_rows(hostile, tmp_path):
    """N1: the second run into the same --out and stem is refused (one writer per stem),
    naming the first; the first keeps its rows, not zeros."""
    out = tmp_path / "o"
    first = _spinning(_hostile_ssp(hostile, tmp_path / "h.ssp", "hang"), out, tmp_path)
    try:
        (tmp_path / "b").mkdir()
        other = _hostile_ssp(hostile, tmp_path / "b" / "h.ssp", "fine")
        r = _cli("run", other, "--out", out, "-q", "--no-plots", cwd=tmp_path)
        assert r.returncode == 2, r.stderr
        assert "is being written by another run (process " in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
    finally:
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=30)
    assert first.returncode == 130, err
    rec = Recording.load(out / "h.npz")
    assert len(rec) == 51 and rec["time"][-1] == 0.05 and rec["bad.y"][-1] == 1.0
    assert not _partials(out)


def test_a_crash_outside_any_fmi_call_blames_no_component():
    """N1/N10: the last component's call had returned: the message says so and blames
    nobody."""
    from types import SimpleNamespace

    from cosim.engine.isolation import _where

    comp = SimpleNamespace(name="controller", path=Path("PidController.fmu"))
    master = SimpleNamespace(components=[comp])
    shared = [0.0, 0.0, 12.0, 0.25, 0.0]  # rows, component 0, fmi2DoStep, t, returned
    text = _where(master, shared, "in")
    assert text.startswith("no FMI call under way at t=0.250000 s")
    assert "'controller' (PidController.fmu) had returned from fmi2DoStep" in text
    shared[4] = 1.0
    assert _where(master, shared, "in").startswith(
        "component 'controller' (PidController.fmu) in fmi2DoStep at t=0.250000 s"
    )


def test_a_helper_process_ends_with_the_run_and_never_holds_the_callers_output(hostile, tmp_path):
    """N3: an FMU forks a helper (it sleeps 60 s holding what it inherited); the run stops
    at --timeout and returns at once, capturing its output; the helper is gone."""
    ssp = _hostile_ssp(hostile, tmp_path / "helper_hang.ssp", "helper_hang")
    t0 = time.monotonic()
    r = _cli("run", ssp, "--timeout", "3", "--out", tmp_path / "o", "-q", cwd=tmp_path, timeout=40)
    assert time.monotonic() - t0 < 30
    assert r.returncode == 2, r.stderr
    assert "no end within --timeout 3 s" in r.stderr and "fmi2DoStep" in r.stderr
    _wait_for(lambda: not processes_naming(str(ssp)), timeout=10)
    fine = _hostile_ssp(hostile, tmp_path / "helper.ssp", "helper")
    t0 = time.monotonic()
    r = _cli("run", fine, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path, timeout=40)
    assert r.returncode == 0, r.stderr
    assert time.monotonic() - t0 < 30
    _wait_for(lambda: not processes_naming(str(fine)), timeout=10)


def test_a_helper_that_leaves_the_process_group_ends_with_the_run(hostile, tmp_path):
    """N3: the FMU's helper calls setsid() and forks again (a daemon, out of the child's
    process group, its parent gone): it is ended and reaped at --timeout, at Ctrl-C and
    at the end of a whole run."""
    ssp = _hostile_ssp(hostile, tmp_path / "daemon_hang.ssp", "daemon_hang")
    r = _cli("run", ssp, "--timeout", "3", "--out", tmp_path / "o", "-q", cwd=tmp_path, timeout=40)
    assert r.returncode == 2 and "no end within --timeout 3 s" in r.stderr, r.stderr
    _wait_for(lambda: not processes_naming(str(ssp)), timeout=10)
    p = _spinning(ssp, tmp_path / "i", tmp_path)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    _wait_for(lambda: not processes_naming(str(ssp)), timeout=10)
    fine = _hostile_ssp(hostile, tmp_path / "daemon.ssp", "daemon")
    r = _cli("run", fine, "--out", tmp_path / "f", "-q", "--no-plots", cwd=tmp_path, timeout=40)
    assert r.returncode == 0, r.stderr
    _wait_for(lambda: not processes_naming(str(fine)), timeout=10)


def test_kill_9_of_the_master_ends_the_helpers_too(hostile, tmp_path):
    """N3: the supervisor killed with SIGKILL (nothing of it runs): the run's keeper ends
    the FMU's helpers, the one in the child's group and the daemon that left it."""
    for mode in ("helper_hang", "daemon_hang"):
        ssp = _hostile_ssp(hostile, tmp_path / f"{mode}.ssp", mode)
        p = _spinning(ssp, tmp_path / mode, tmp_path)
        assert len(processes_naming(str(ssp))) >= 3  # the master, its child, the helper
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=20)
        _wait_for(lambda: not processes_naming(str(ssp)), timeout=10)  # noqa: B023


def test_sigterm_ends_a_user_fmus_whole_process_tree(hostile, tmp_path):
    """N3/N8: SIGTERM of the command: the child and the FMU's helper ended, a message,
    the rows kept, exit 143."""
    ssp = _hostile_ssp(hostile, tmp_path / "term.ssp", "helper_hang")
    out = tmp_path / "o"
    p = _spinning(ssp, out, tmp_path)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=20)
    assert p.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "fmi2DoStep at t=0.050000 s" in err
    assert len(Recording.load(out / "term.npz")) == 51
    _wait_for(lambda: not processes_naming(str(ssp)), timeout=10)


def test_an_fmu_that_forks_and_goes_on_is_named(hostile, tmp_path):
    """N9: only the run's own process writes rows; a forked copy going on is an error
    naming the FMU, the rows before it are saved, no partial file left."""
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fork")
    r = _cli("run", ssp, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "reshape" not in r.stderr and "Traceback" not in r.stderr
    assert (
        "component 'bad' (Hostile.fmu) forked a process that went on running the "
        "co-simulation, in fmi2DoStep at t=0.050000 s" in r.stderr
    ), r.stderr
    rec = Recording.load(tmp_path / "o" / "h.npz")
    assert 0 < len(rec) <= 101 and rec["time"][50] == 0.05
    assert not _partials(tmp_path / "o")


def test_a_crash_while_a_user_fmus_library_loads_names_it(hostile, fmu_dir, tmp_path):
    """N10: the load FMU's library constructor crashes: that component is named, not the
    controller instantiated before it."""
    import shutil as sh

    fmu = tmp_path / "Hostile.fmu"
    sh.copy(hostile, fmu)
    scn = tmp_path / "s.toml"
    scn.write_text(
        'name = "s"\nduration = 0.2\ncontrollers = ["pid"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.1:0.05; 0.2:0.051"\n'
        f'[components.load]\nfmu = "{fmu}"\n'
        'inputs = {}\noutputs = { F = "plant.F_L" }\n'
    )
    env = {"HOSTILE_CRASH_ON_LOAD": "1"}
    r = _cli("run", scn, "--fmu-dir", fmu_dir, "-q", "--no-plots", cwd=tmp_path, env=env)
    assert r.returncode == 2, r.stderr
    assert (
        "component 'load' (Hostile.fmu) in the load of its library (dlopen) at t=0.000000 s: "
        "the process was killed by a segmentation fault" in r.stderr
    ), r.stderr
    assert "PidController" not in r.stderr


def test_a_hang_in_fmi2terminate_is_cut_short_and_named(hostile, tmp_path):
    """Low: the run is whole; the child that spins in fmi2Terminate is stopped after a
    short grace, naming the call."""
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "terminate_hang")
    r = _cli("run", ssp, "--out", tmp_path / "o", "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "component 'bad' (Hostile.fmu) did not return from fmi2Terminate" in r.stderr
    assert len(Recording.load(tmp_path / "o" / "h.npz")) == 100


def test_rows_streamed_before_a_kill_are_counted_readable_and_kept(hostile, tmp_path):
    """N8: kill -9 of the master: the streamed rows and their count are on disk; the
    partial recording loads (and plot reads it); the next run moves it aside, saying so."""
    out = tmp_path / "o"
    p = _spinning(_hostile_ssp(hostile, tmp_path / "h.ssp", "hang"), out, tmp_path)
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=20)
    (partial,) = _partials(out)
    rec = Recording.load(partial)
    assert len(rec) == 51 and rec["time"][-1] == 0.05 and "did not end" in rec.aborted
    r = _cli("plot", partial, "--out", tmp_path / "p", cwd=tmp_path)
    assert r.returncode == 2 and "not a closed-loop recording" in r.stderr, r.stderr
    _wait_for(lambda: not processes_naming(str(tmp_path / "h.ssp")), timeout=10)
    r = _cli(
        "run", tmp_path / "h.ssp", "--out", out, "-q", "--no-plots", "--timeout", "2", cwd=tmp_path
    )
    assert r.returncode == 2
    kept = [q for q in _partials(out) if q != partial]
    assert len(kept) == 1 and f"kept as {kept[0]}" in r.stderr, r.stderr
    assert len(Recording.load(kept[0])) == 51
    assert os.path.exists(str(kept[0])[: -len(".f64")] + ".json")


def test_an_aborted_rerun_keeps_the_complete_recording_and_its_outputs(hostile, tmp_path):
    """N14: a rerun that aborts writes its rows beside the earlier complete recording
    (``<stem>.aborted.npz``) and says so; the earlier set (recording, metrics) stays whole."""
    out = tmp_path / "o"
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fine")
    assert _cli("run", ssp, "--out", out, "-q", "--no-plots", cwd=tmp_path).returncode == 0
    metrics = (out / "h_metrics.json").read_text()
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "segfault")
    r = _cli("run", ssp, "--out", out, "-q", "--no-plots", cwd=tmp_path)
    assert r.returncode == 2
    assert f"51 recorded rows were saved: {out / 'h.aborted.npz'}" in r.stderr, r.stderr
    assert f"the complete recording of an earlier run is kept: {out / 'h.npz'}" in r.stderr
    whole = Recording.load(out / "h.npz")
    assert len(whole) == 100 and whole.aborted is None
    assert (out / "h_metrics.json").read_text() == metrics
    assert len(Recording.load(out / "h.aborted.npz")) == 51
    ssp = _hostile_ssp(hostile, tmp_path / "h.ssp", "fine")  # a whole rerun: the whole set
    assert _cli("run", ssp, "--out", out, "-q", "--no-plots", cwd=tmp_path).returncode == 0
    assert not (out / "h.aborted.npz").exists()


def test_a_rerun_whose_later_controller_aborts_keeps_the_earlier_set(hostile, fmu_dir, tmp_path):
    """N14 with two controllers: the second's run aborts; every file of the earlier whole
    run (both recordings, the metrics, the page) stays as it was, the first controller's
    new recording goes beside it (``.aborted.npz``) with the second's rows; a whole rerun
    replaces the set."""
    import shutil as sh

    fmu = tmp_path / "Hostile.fmu"
    sh.copy(hostile, fmu)
    scn = tmp_path / "s.toml"
    scn.write_text(
        'name = "s"\nduration = 0.1\ncontrollers = ["pid", "drs-blf"]\n[trajectory]\n'
        'waypoints = "0:0.05; 0.05:0.05; 0.1:0.051"\n'
        f'[components.load]\nfmu = "{fmu}"\n'
        'inputs = {}\noutputs = { F = "plant.F_L" }\n'
    )
    first, env = tmp_path / "first", {"HOSTILE_SECOND_SEGFAULTS": str(tmp_path / "f0")}
    r = _cli("run", scn, "--fmu-dir", fmu_dir, "--out", first, "-q", cwd=tmp_path, env=env)
    assert r.returncode == 2, r.stderr  # no earlier set: what finished goes into place
    assert Recording.load(first / "s_pid.npz").aborted is None
    assert Recording.load(first / "s_drs-blf.npz").aborted
    assert sorted(p.name for p in first.iterdir()) == ["s_drs-blf.npz", "s_pid.npz"]
    out = tmp_path / "o"
    args = ("run", scn, "--fmu-dir", fmu_dir, "--out", out, "-q", "--no-plots")
    r = _cli(*args, cwd=tmp_path)
    assert r.returncode in (0, 1), r.stderr
    names = ("s_pid.npz", "s_drs-blf.npz", "s_metrics.json", "index.html")
    before = {n: (out / n).read_bytes() for n in names}
    env = {"HOSTILE_SECOND_SEGFAULTS": str(tmp_path / "flag")}
    r = _cli(*args, cwd=tmp_path, env=env)
    assert r.returncode == 2 and "segmentation fault" in r.stderr, r.stderr
    assert {n: (out / n).read_bytes() for n in names} == before
    assert Recording.load(out / "s_pid.aborted.npz").aborted is None  # whole, set aside
    assert len(Recording.load(out / "s_drs-blf.aborted.npz")) == 51
    assert f"{out / 's_pid.aborted.npz'}" in r.stderr, r.stderr
    assert not list(out.glob("*.staged.*")) and not _partials(out)
    r = _cli(*args, cwd=tmp_path)
    assert r.returncode in (0, 1), r.stderr
    assert not list(out.glob("*.aborted.*"))
    assert (out / "s_pid.npz").read_bytes() != before["s_pid.npz"]


def test_ctrl_c_of_check_reports_the_interrupted_run_and_those_not_run(hostile, tmp_path):
    """Low: the JUnit report of an interrupted check holds the run it interrupted (an
    error saying so) and the scenarios it did not reach (skipped)."""
    from junitparser import Error, JUnitXml, Skipped

    hang = _hostile_ssp(hostile, tmp_path / "hang.ssp", "hang")
    good = _hostile_ssp(hostile, tmp_path / "good.ssp", "fine")
    out, report = tmp_path / "o", tmp_path / "check.xml"
    p = _popen("check", hang, good, "--out", out, "--junit-xml", report, cwd=tmp_path)
    _wait_for(lambda: bool(_partials(out)))
    time.sleep(1.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    results = {(s.name, c.name): c.result for s in JUnitXml.fromfile(str(report)) for c in s}
    (hung,) = results[(str(hang), "run")]
    assert isinstance(hung, Error) and "interrupted" in hung.message
    assert "51 rows recorded" in hung.message
    (skipped,) = results[(str(good), "run")]
    assert isinstance(skipped, Skipped) and "check was interrupted" in skipped.message
