"""Tuning checkpoints protected (not overwritten, one tune per checkpoint, malformed ones
named), SIGINT and SIGKILL of tune and run reported and leaving no orphans, --timeout."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers_cli import REPO, TINY, cli, scenario

from cosim.results.recording import Recording


def _tune_args(scn, fmu_dir, out, workers, generations=1):
    return [
        "tune",
        str(scn),
        "--controller",
        "pid",
        "--population",
        "3",
        "--generations",
        str(generations),
        "--workers",
        str(workers),
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(out),
        "-q",
    ]


def test_checkpoint_is_not_overwritten_and_resume_needs_one(fmu_dir, tmp_path):
    scn = scenario(tmp_path, TINY, "ck")
    out = tmp_path / "t"
    r = cli(*_tune_args(scn, fmu_dir, out, 1, generations=0), "--resume")
    assert (
        r.returncode == 2
        and f"--resume: no checkpoint at {out / 'pid_checkpoint.json'}" in r.stderr
    )
    assert cli(*_tune_args(scn, fmu_dir, out, 1)).returncode == 0
    before = (out / "pid_checkpoint.json").read_text()
    r = cli(*_tune_args(scn, fmu_dir, out, 1))
    assert r.returncode == 2
    assert (
        f"checkpoint {out / 'pid_checkpoint.json'} exists (generation 1): continue it "
        "with --resume, or start again with --overwrite" in r.stderr
    )
    assert (out / "pid_checkpoint.json").read_text() == before
    r = cli(*_tune_args(scn, fmu_dir, out, 1), "--overwrite")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(
    "content,match",
    [
        ("[]", r"holds a JSON list, not the object 'emla-cosim tune' writes"),
        ('{"generation": 1}', r"signature"),
    ],
)
def test_malformed_checkpoint_is_named(fmu_dir, tmp_path, content, match):
    scn = scenario(tmp_path, TINY, "t")
    ck = tmp_path / "ck.json"
    ck.write_text(content)
    r = cli(
        "tune",
        str(scn),
        "--controller",
        "pid",
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(tmp_path / "o"),
        "--checkpoint",
        str(ck),
        "--resume",
        "--population",
        "3",
        "--generations",
        "1",
        "--workers",
        "1",
        "-q",
    )
    assert r.returncode == 2 and re.search(match, r.stderr), r.stderr
    assert "Traceback" not in r.stderr


def test_two_tunes_on_one_checkpoint_are_refused(fmu_dir, tmp_path):
    ck = tmp_path / "ck.json"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from cosim.base.fsio import hold_lock; "
            f"hold_lock({str(ck)!r}, 'checkpoint'); print('held', "
            "flush=True); time.sleep(60)",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        scn = scenario(tmp_path, TINY, "t")
        r = cli(
            "tune",
            str(scn),
            "--controller",
            "pid",
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            str(tmp_path / "o"),
            "--checkpoint",
            str(ck),
            "--population",
            "3",
            "--generations",
            "1",
            "--workers",
            "1",
            "-q",
        )
        assert r.returncode == 2
        assert f"checkpoint {ck} is in use by another run (process {holder.pid})" in r.stderr
    finally:
        holder.kill()
        holder.wait()


# --- SIGINT, SIGKILL, timeouts ----------------------------------------------------------


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for_generation(ck: Path, gen: int, proc, timeout=240):
    t0 = time.time()
    while time.time() - t0 < timeout:
        assert proc.poll() is None, "tuning ended before it was interrupted"
        try:
            if json.loads(ck.read_text())["generation"] >= gen:
                return
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError("no checkpoint in time")


@pytest.mark.parametrize("workers", [1, 2])
def test_sigint_and_sigkill_of_tune(fmu_dir, tmp_path, workers):
    scn = scenario(tmp_path, TINY, "sig")
    for how in ("INT", "KILL"):
        out = tmp_path / how
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cosim.cli",
                *_tune_args(scn, fmu_dir, out, workers, generations=100_000),
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        ck = out / "pid_checkpoint.json"
        _wait_for_generation(ck, 1, proc)
        kids = _children(proc.pid)
        proc.send_signal(signal.SIGINT if how == "INT" else signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
        if how == "INT":
            assert proc.returncode == 130, err
            assert "interrupted" in err and "continue with --resume" in err
            assert "Traceback" not in err
        else:
            assert proc.returncode == -signal.SIGKILL
        deadline = time.time() + 15
        while time.time() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.2)
        assert not [k for k in kids if _alive(k)], f"orphaned workers after SIG{how}"
        state = json.loads(ck.read_text())
        assert state["generation"] >= 1
        r = cli(*_tune_args(scn, fmu_dir, out, 1, generations=state["generation"] + 1), "--resume")
        assert r.returncode == 0, r.stderr


def test_sigint_during_run_is_reported_as_interrupted(fmu_dir, tmp_path):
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
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "emla-cosim: interrupted: interrupted at t=" in err
    assert "Fatal" not in err and "KeyboardInterrupt" not in err
    rec = Recording.load(tmp_path / "o" / "long_pid.npz")
    assert 0 < len(rec) < 60_000 and rec.aborted.startswith("interrupted")


def test_timeout_of_our_own_scenario_in_process(fmu_dir, tmp_path):
    """Our own FMUs run in-process (the isolation costs more than 3 %): --timeout is taken
    between steps there, the run is an ERROR and its rows are kept."""
    scn = scenario(
        tmp_path,
        TINY.replace("duration = 0.2", "duration = 60.0").replace("0.2:0.051", "60:0.051"),
        "slow",
    )
    r = cli(
        "check",
        str(scn),
        "--fmu-dir",
        str(fmu_dir),
        "--timeout",
        "0.5",
        "--out",
        str(tmp_path / "o"),
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert re.search(
        r"ERROR .*slow.toml \[PID\]: the run did not finish: no end within "
        r"--timeout 0.5 s \(wall clock\); stopped at t=\d+\.\d+ s; \d+ rows "
        r"recorded, saved: ",
        r.stdout,
    ), r.stdout
    rec = Recording.load(tmp_path / "o" / "slow_pid.npz")
    assert 0 < len(rec) < 60000 and "RunTimeout" in rec.meta["aborted"]
