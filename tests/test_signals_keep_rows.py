"""What a signal after the last step, a SIGTERM or a kill keeps: the finished run saved
whatever arrives after its last step (in-process and isolated), SIGTERM taken like Ctrl-C
(rows kept, a message, exit 143), the streamed rows of a killed run plotted, a recording
without rows refused by plot in one line, a stopped build's tools ended with it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from helpers_cli import REPO, TINY, cli, processes_naming, scenario
from helpers_master import _system

from cosim.base.errors import RunInterrupted
from cosim.engine.isolation import run_master
from cosim.engine.master import Master
from cosim.engine.supervision import Supervision
from cosim.results.recording import Recording


@pytest.mark.parametrize("isolate", [False, True])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_finished_run_is_saved_keeps_it(
    fmu_dir, tmp_path, monkeypatch, isolate, signum
):
    """N5: the signal arrives as the recording is being saved (after the last step): the
    recording is saved whole and the run ends as interrupted, naming the signal."""
    save = Recording.save
    sent = []

    def save_with_a_signal(self, stem, formats=("csv", "npz")):
        if not sent:
            sent.append(True)
            os.kill(os.getpid(), signum)
        return save(self, stem, formats)

    monkeypatch.setattr(Recording, "save", save_with_a_signal)
    with Master(_system(fmu_dir)) as m:
        with pytest.raises(RunInterrupted) as info:
            run_master(
                m,
                0.05,
                foreign=False,
                supervision=Supervision(isolate=isolate),
                output=tmp_path / "r",
            )
    assert info.value.signum == signum
    assert "at the end of the run" in str(info.value) and "all 50 rows kept" in str(info.value)
    assert len(Recording.load(tmp_path / "r.npz")) == 50


def test_sigterm_of_an_in_process_run_keeps_its_rows(fmu_dir, tmp_path):
    """N8: SIGTERM (timeout, kill, a CI cancel) is taken like Ctrl-C: exit 143, a message,
    the rows up to that step saved."""
    scn = scenario(tmp_path, TINY.replace("0.2\n", "60.0\n", 1), "long")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "run",
            str(scn),
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            str(tmp_path / "o"),
            "--no-plots",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.time()
    while time.time() - t0 < 60 and "PID" not in (proc.stderr.readline() or ""):
        pass  # the first progress line: the run loop is going
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "emla-cosim: terminated (SIGTERM): interrupted at t=" in err
    assert "Traceback" not in err
    rec = Recording.load(tmp_path / "o" / "long_pid.npz")
    assert 0 < len(rec) < 60_000 and rec.aborted.startswith("interrupted")


def test_plot_of_a_recording_without_rows_says_so(tmp_path):
    """N17: a 0-row recording (a run stopped before its first recorded step)."""
    names = ["time", "trajectory.x_ref", "trajectory.v_ref", "plant.x", "plant.v"]
    Recording(names, [], {"aborted": "x"}).save(tmp_path / "empty", ("npz",))
    r = cli("plot", str(tmp_path / "empty.npz"), "--window", "0:1", "--out", str(tmp_path / "p"))
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert f"recording {tmp_path / 'empty.npz'} has no rows: nothing to plot" in r.stderr


def test_sigint_of_the_build_ends_the_tools_it_started_and_theirs():
    """Low: Ctrl-C (SIGINT to the build's process alone, as a CI runner sends it) while a
    tool runs: the tool and the processes it started (a compiler driver's cc1, make's
    jobs) are ended with it, not left running."""
    marker = f"{60 + os.getpid() % 1000 / 1000:.3f}"
    code = (
        "from fmu_build.scratch import run_tool\n"
        f"run_tool(['sh', '-c', 'sleep {marker} & sleep {marker}; wait'])\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 30
    while len(processes_naming(f"sleep {marker}")) < 2:
        assert time.monotonic() < deadline and p.poll() is None
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=20)
    time.sleep(0.5)
    assert processes_naming(f"sleep {marker}") == []


def test_plot_reads_the_rows_of_a_killed_closed_loop_run(fmu_dir, tmp_path):
    """N8: kill -9 of an isolated run of our closed loop: the streamed rows, counted in
    their file's header, are a recording ``emla-cosim plot`` draws."""
    scn = scenario(tmp_path, TINY.replace("0.2\n", "60.0\n", 1), "long")
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "run", str(scn), "--fmu-dir", str(fmu_dir)]
        + ["--out", str(out), "--no-plots", "--isolate"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.time()
    while time.time() - t0 < 60 and "PID" not in (proc.stderr.readline() or ""):
        pass  # the child's first progress line, relayed: the loop is going
    proc.kill()
    proc.communicate(timeout=30)
    partial = out / "long_pid.partial.f64"
    rec = Recording.load(partial)
    assert 1000 <= len(rec) < 60_000 and rec["time"][-1] == (len(rec) - 1) * 0.001
    r = cli("plot", str(partial), "--window", "0:0.5", "--out", str(tmp_path / "p"))
    assert r.returncode == 0, r.stderr
    assert list((tmp_path / "p").glob("*.png"))


def test_a_signal_as_an_isolated_child_ends_its_run_keeps_the_run_whole(
    fmu_dir, tmp_path, monkeypatch
):
    """N5: Ctrl-C while the supervised child makes its recording after the last step:
    the parent waits for the child's answer and saves the run whole, not as aborted."""
    parent, original = os.getpid(), Master._recording

    def slow(self, *args, **kw):
        if os.getpid() != parent:  # the child, after its last step
            os.kill(parent, signal.SIGINT)
            time.sleep(0.5)
        return original(self, *args, **kw)

    monkeypatch.setattr(Master, "_recording", slow)
    with Master(_system(fmu_dir)) as m:
        with pytest.raises(RunInterrupted) as info:
            run_master(
                m, 0.05, foreign=False, supervision=Supervision(isolate=True), output=tmp_path / "r"
            )
    assert "at the end of the run" in str(info.value)
    rec = Recording.load(tmp_path / "r.npz")
    assert len(rec) == 50 and rec.aborted is None
