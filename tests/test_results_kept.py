"""What a run writes and keeps: result files written atomically, plots of what exists,
output folders checked before anything runs, log messages routed to their FMU, the rows
before an abort, recordings and logs read back, a user's own FMUs never replaced."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest
from helpers_cli import REPO, TINY, cli, scenario

from cosim.base import fsio
from cosim.base.errors import CosimError, SimulationAborted
from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.results.recording import Recording

# --- atomic result files, no load ---------------------------------------------------


def test_concurrent_runs_into_one_folder_leave_whole_files(fmu_dir, tmp_path):
    scn = scenario(tmp_path, TINY.replace("0.2\n", "1.0\n", 1), "same")
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "cosim.cli",
        "run",
        str(scn),
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(out),
        "--csv",
        "-q",
    ]
    procs = [
        subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(3)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    rec = Recording.load(out / "same_pid.npz")
    csv = Recording.load(out / "same_pid.csv")
    assert len(rec) == 1000 and csv.data.shape == rec.data.shape
    # the NPZ holds float32 channels and the exact time; the CSV full precision
    np.testing.assert_array_equal(csv.data[:, 1:].astype(np.float32), rec.data[:, 1:])
    np.testing.assert_array_equal(csv["time"], rec["time"])
    json.loads((out / "same_metrics.json").read_text())
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]


def test_sets_staged_at_once_use_their_own_files_and_stale_ones_go(tmp_path):
    """Two sets staging one stem at once (as two processes into one folder do) never share
    a staged file: each renames only its own.  A whole run deletes the staged files of a
    process that is gone (a ``kill -9`` before the rename), never those of a live one."""
    from cosim.results import staging

    stem = tmp_path / "same_pid"
    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    dead = stem.with_name(f"same_pid.staged.{int(gone.stdout)}-abcdef.npz")
    live = stem.with_name(f"same_pid.staged.{os.getppid()}-abcdef.npz")
    for p in (dead, live):
        p.write_bytes(b"left by a stopped set")
    recs = [Recording(["time", "x"], [[0.0, k], [0.001, k]]) for k in (1.0, 2.0)]
    with staging.Staging() as first:
        recs[0].save(stem, ("npz",))
        with staging.Staging() as second:
            recs[1].save(stem, ("npz",))
        assert first.tag != second.tag and recs[0].saved != recs[1].saved
        first.commit()
        assert Recording.load(stem.with_suffix(".npz"))["x"][0] == 1.0
        second.commit()
    assert Recording.load(stem.with_suffix(".npz"))["x"][0] == 2.0
    assert not dead.exists() and live.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, "same_pid.npz"])


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    target = tmp_path / "r.json"
    fsio.write_text(target, "old")
    with pytest.raises(RuntimeError), fsio.atomic_write(target, "w") as fh:
        fh.write("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


@pytest.mark.parametrize("load", ["", '[load]\nkind = "none"\n'])
def test_scenario_without_load_plots_what_exists(fmu_dir, tmp_path, load):
    scn = scenario(tmp_path, TINY + load, "noload")
    r = cli("run", str(scn), "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 0, r.stderr
    pngs = sorted(p.name for p in (tmp_path / "o").glob("*.png"))
    assert pngs == [
        "noload_electrical.png",
        "noload_errors.png",
        "noload_torque.png",
        "noload_tracking.png",
    ]


def test_recording_load_of_truncated_npz(tmp_path):
    rec = Recording(["time", "a"], np.arange(20.0).reshape(10, 2))
    (path,) = rec.save(tmp_path / "r", ("npz",))
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CosimError, match=r"recording .*r.npz cannot be read"):
        Recording.load(path)


def test_append_log_lines_survive(tmp_path):
    with fsio.AppendLog(tmp_path / "l.jsonl") as log:
        log.write_line('{"a": 1}')
        log.write_line('{"a": 2}\n')
    assert (tmp_path / "l.jsonl").read_text() == '{"a": 1}\n{"a": 2}\n'
    assert io.StringIO((tmp_path / "l.jsonl").read_text()).readlines()[1] == '{"a": 2}\n'


# --- output folders and inputs checked first -----------------------------------------


@pytest.mark.parametrize(
    "command",
    [
        ["run"],
        ["robustness", "--samples", "2"],
        ["tune", "--generations", "1"],
        ["compare"],
        ["check", "scenarios/short.toml"],
        ["plot", "nothing.npz"],
        ["build"],
    ],
)
def test_every_command_refuses_a_bad_output_folder_first(fmu_dir, tmp_path, command):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    if command[0] == "plot":
        rec_dir = tmp_path / "rec"
        rec_dir.mkdir()
        Recording(
            ["time", "trajectory.x_ref", "trajectory.v_ref", "plant.x", "plant.v"], np.zeros((2, 5))
        ).save(rec_dir / "r", ("npz",))
        command = ["plot", str(rec_dir / "r.npz")]
    opt = "--fmu-dir" if command[0] == "build" else "--out"
    extra = [] if command[0] in ("build", "plot") else ["--fmu-dir", str(fmu_dir)]
    t0 = time.perf_counter()
    r = cli(*command, opt, str(blocker / "sub"), *extra)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert f"{opt} {blocker / 'sub'} cannot be created: a file is in the way" in r.stderr
    assert time.perf_counter() - t0 < 60  # refused before any sample or generation ran


def test_plot_of_a_missing_or_foreign_file_is_one_line(tmp_path):
    r = cli("plot", str(tmp_path / "none.npz"), "--out", str(tmp_path))
    assert r.returncode == 2 and "recording" in r.stderr and "no such file" in r.stderr
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    r = cli("plot", str(bad), "--out", str(tmp_path))
    assert r.returncode == 2 and f"recording {bad} cannot be read" in r.stderr
    assert "Traceback" not in r.stderr


def test_campaign_writes_each_sample_as_it_finishes(fmu_dir, tmp_path, monkeypatch):
    from cosim.studies import campaign

    scn = scenario(tmp_path, TINY, "camp")
    real = campaign.evaluate_sample
    calls = []

    def failing_late(spec, sample):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("late failure")
        return real(spec, sample)

    monkeypatch.setattr(campaign, "evaluate_sample", failing_late)
    with pytest.raises(RuntimeError, match="late failure"):
        campaign.run_campaign(
            scn, fmu_dir, controllers=("pid",), samples=3, seed=1, out_dir=tmp_path / "rob"
        )
    lines = (tmp_path / "rob" / campaign.SAMPLES_LOG).read_text().splitlines()
    assert [json.loads(x)["sample"] for x in lines] == [0, 1]
    assert all("position_error" in json.loads(x)["metrics"] for x in lines)


def test_huge_run_refused_before_the_first_step(fmu_dir, tmp_path):
    scn = scenario(
        tmp_path,
        'duration = 1e6\ncontrollers = ["pid"]\n[load]\nkind = "step"\n'
        "time = 1.0\nvalue = 1000.0\n",
        "huge",
    )
    t0 = time.perf_counter()
    r = cli("run", str(scn), "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2
    assert time.perf_counter() - t0 < 60
    assert "a run of 1000000000 steps (1e+06 s at 0.001 s) needs about" in r.stderr
    assert "the memory budget is 4.00 GiB" in r.stderr and "no step was taken" in r.stderr
    s = load_scenario(scenario(tmp_path, TINY, "small"))
    with Master(s.system(fmu_dir, "pid")) as m:
        est = m.memory_estimate(20_000_000)
        assert est["rows"] == 20_000_000 and est["recording"] == 2 * 8 * est["width"] * 2e7
        os.environ["EMLA_COSIM_MEMORY_GIB"] = "0.001"
        try:
            with pytest.raises(CosimError, match=r"budget is 0.00 GiB"):
                m.run(200.0)
        finally:
            del os.environ["EMLA_COSIM_MEMORY_GIB"]
        assert len(m.run(0.2)) == 200


# --- log messages reach their FMU, the plant's reason ---------------------------------


def test_controller_reason_reaches_the_controller_error(fmu_dir, fmu_bridge, tmp_path):
    from cosim.engine.fmi import FmuCallError

    scn = load_scenario(
        scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]') + "[drs-blf]\nrho_1 = -0.01\n")
    )
    # the patched bridge: fmi2ExitInitializationMode returns fmi2Error; the stock bridge
    # returns fmi2OK there and the first doStep is refused (Discard)
    with Master(scn.system(fmu_dir, "drs-blf")) as m:
        with pytest.raises(FmuCallError if fmu_bridge == "patched" else SimulationAborted) as info:
            m.run(0.01)
        plant = next(c for c in m.components if c.name == "plant")
        ctrl = next(c for c in m.components if c.name == "controller")
        assert not any("rho_1" in msg for msg in plant.messages)
        assert any("rho_1=-0.01 must be > 0" in msg for msg in ctrl.messages)
    msg = str(info.value)
    if fmu_bridge == "patched":
        assert msg.startswith("component 'controller': fmi2ExitInitializationMode failed")
        assert "status 3 (error)" in msg
    else:
        assert msg.startswith("component 'controller': fmi2DoStep")
        assert "returned Discard" in msg
    assert "rho_1=-0.01 must be > 0" in msg


def test_huge_load_gives_the_plants_reason(fmu_dir, tmp_path):
    scn = load_scenario(
        scenario(tmp_path, TINY + '[load]\nkind = "step"\ntime = 0.1\nvalue = 1e9\n', "big")
    )
    with Master(scn.system(fmu_dir, "pid")) as m, pytest.raises(SimulationAborted) as info:
        m.run(0.2)
    msg = str(info.value)
    assert "component 'plant'" in msg and "the plant state diverged" in msg
    assert "F_L=1000000000.0 N" in msg and "internal error" not in msg
    assert len(info.value.result) > 100  # the rows before it are kept


# --- a user's own FMUs ----------------------------------------------------------------


def test_rebuild_never_replaces_a_users_fmu(fmu_dir, tmp_path):
    import fmu_build as build_fmu
    from cosim.experiment.runner import ensure_fmus

    mine = tmp_path / "fmus"
    mine.mkdir()
    for f in fmu_dir.glob("*.fmu"):
        (mine / f.name).write_bytes(f.read_bytes())
    (mine / "EmlaPlant.fmu").write_bytes(b"my own plant")
    with pytest.raises(
        CosimError,
        match=r"EmlaPlant.fmu exists and was not built by this "
        r"project's build .* it is not replaced",
    ):
        ensure_fmus(mine, force=True)
    assert (mine / "EmlaPlant.fmu").read_bytes() == b"my own plant"
    # an FMU of ours from before the build kept a record is an earlier build: replaced
    assert build_fmu.main(["--dest", str(mine), "pid_fmu"]) == 0
    assert (mine / "EmlaPlant.fmu").read_bytes() == b"my own plant"
    # a user's FMU of the same name (another author) is not
    theirs = mine / "QuinticTrajectory.fmu"
    with (
        zipfile.ZipFile(fmu_dir / "QuinticTrajectory.fmu") as src,
        zipfile.ZipFile(theirs, "w") as dst,
    ):
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'author="emla-cosim"', b'author="their lab"')
            dst.writestr(item, data)
    before = theirs.read_bytes()
    assert build_fmu.main(["--dest", str(mine), "quintic_trajectory_fmu"]) == 2
    assert theirs.read_bytes() == before


def test_rebuild_replaces_what_it_built(tmp_path):
    import fmu_build as build_fmu

    dest = tmp_path / "f"
    assert build_fmu.main(["--dest", str(dest), "pid_fmu"]) == 0
    manifest = json.loads((dest / build_fmu.MANIFEST).read_text())
    assert set(manifest["files"]) == {"PidController.fmu"}
    assert build_fmu.main(["--dest", str(dest), "pid_fmu"]) == 0
    with open(dest / "PidController.fmu", "ab") as fh:
        fh.write(b"edited")
    assert build_fmu.main(["--dest", str(dest), "pid_fmu"]) == 2
