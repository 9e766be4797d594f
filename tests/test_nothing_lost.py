"""Results written atomically, outputs and inputs checked first, log messages routed to
their FMU, archives and XML guarded, checkpoints protected, interrupts reported."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim import archive, fsio
from cosim.archive import ArchiveError, open_archive, parse_xml, safe_extract
from cosim.errors import CosimError, SimulationAborted
from cosim.master import Master
from cosim.recording import Recording
from cosim.scenario import ScenarioError, load_scenario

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


# --- 1. atomic result files ------------------------------------------------------------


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


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    target = tmp_path / "r.json"
    fsio.write_text(target, "old")
    with pytest.raises(RuntimeError), fsio.atomic_write(target, "w") as fh:
        fh.write("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


# --- 2. no load ---------------------------------------------------------------------------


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


# --- 3. output folders and inputs checked first --------------------------------------------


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
    from cosim import campaign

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


# --- 4. log messages reach their FMU ---------------------------------------------------------


def test_controller_reason_reaches_the_controller_error(fmu_dir, fmu_bridge, tmp_path):
    from cosim.fmi import FmuCallError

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


# --- 5. archives and XML -----------------------------------------------------------------------


def _zip(path, entries, compress=zipfile.ZIP_DEFLATED):
    with zipfile.ZipFile(path, "w", compress) as zf:
        for name, data in entries:
            zf.writestr(name, data)
    return path


ENTITY_MD = (
    '<?xml version="1.0" encoding="UTF-16"?>\n<!DOCTYPE fmiModelDescription '
    '[<!ENTITY a "aaaaaaaaaa">]>\n<fmiModelDescription fmiVersion="2.0" '
    'modelName="&a;" guid="x"/>\n'
)


def test_doctype_refused_in_utf16(tmp_path):
    data = ENTITY_MD.encode("utf-16")
    assert b"<!DOCTYPE" not in data.upper()  # what the old byte check looked for
    with pytest.raises(ArchiveError, match="declares a DOCTYPE/ENTITY"):
        parse_xml(data, "md")
    fmu = _zip(tmp_path / "e.fmu", [("modelDescription.xml", data)])
    with pytest.raises(ArchiveError, match=r"modelDescription.xml: declares a DOCTYPE"):
        safe_extract(fmu)
    ssv = tmp_path / "g.ssv"
    ssv.write_bytes(data)
    from cosim.ssp import read_parameter_set

    with pytest.raises(ArchiveError, match="declares a DOCTYPE"):
        read_parameter_set(ssv)


def test_zip_bomb_refused_by_the_size_limits(tmp_path, monkeypatch):
    bomb = _zip(
        tmp_path / "bomb.fmu",
        [("modelDescription.xml", "<a/>"), ("resources/zeros.bin", b"\0" * (20 * 1024**2))],
    )
    assert bomb.stat().st_size < 100_000
    with pytest.raises(
        ArchiveError,
        match=r"zeros.bin' unpacks to 20.0 MiB from .* ratio "
        r"over the limit of 200:1",
    ):
        safe_extract(bomb)
    monkeypatch.setattr(archive, "MAX_MEMBER_BYTES", 1024**2)
    with pytest.raises(ArchiveError, match=r"over the limit of 1.0 MiB per entry"):
        open_archive(bomb)
    monkeypatch.setattr(archive, "MAX_MEMBER_BYTES", 256 * 1024**2)
    monkeypatch.setattr(archive, "MAX_RATIO", 10**9)
    monkeypatch.setattr(archive, "MAX_TOTAL_BYTES", 10 * 1024**2)
    with pytest.raises(ArchiveError, match=r"more than 10.0 MiB in all, the limit"):
        open_archive(bomb)


def test_crc_corrupt_member_and_file_folder_clash(tmp_path):
    good = _zip(
        tmp_path / "c.fmu",
        [("modelDescription.xml", "<a/>"), ("resources/data.txt", b"hello world " * 50)],
        zipfile.ZIP_STORED,
    )
    raw = bytearray(good.read_bytes())
    i = raw.find(b"hello world")
    raw[i] ^= 0xFF
    good.write_bytes(bytes(raw))
    with pytest.raises(ArchiveError, match=r"entry 'resources/data.txt' is corrupt"):
        safe_extract(good)
    clash = _zip(
        tmp_path / "d.fmu",
        [("modelDescription.xml", "<a/>"), ("resources", "x"), ("resources/a.txt", "y")],
    )
    with pytest.raises(ArchiveError, match=r"'resources' is both a file and a folder"):
        safe_extract(clash)
    slip = _zip(tmp_path / "s.fmu", [("modelDescription.xml", "<a/>"), ("../evil", "x")])
    with pytest.raises(ArchiveError, match="escapes the extraction folder"):
        safe_extract(slip)


def _repack(src: Path, dst: Path, drop=(), add=()) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            if not any(info.filename.startswith(d) for d in drop):
                zout.writestr(info, zin.read(info))
        for info, data in add:
            zout.writestr(info, data)
    return dst


def test_fmu_without_binary_is_a_clear_error(fmu_dir, tmp_path):
    from cosim.fmi import FmuComponent

    fmu = _repack(
        fmu_dir / "PidController.fmu", tmp_path / "PidController.fmu", drop=("binaries/",)
    )
    with pytest.raises(
        CosimError,
        match=r"component 'c': .*PidController.fmu has no binary "
        r"for this platform \(binaries/linux64/"
        r"PidController.so is missing\)",
    ):
        FmuComponent("c", fmu)


def test_export_ssp_reads_fmus_through_the_guard(fmu_dir, tmp_path):
    from cosim.ssp import SspExportError, export_ssp, read_parameter_sets

    bad_dir = tmp_path / "fmus"
    bad_dir.mkdir()
    for f in fmu_dir.glob("*.fmu"):
        (bad_dir / f.name).write_bytes(f.read_bytes())
    link = zipfile.ZipInfo("resources/link")
    link.external_attr = 0o120777 << 16
    _repack(
        fmu_dir / "PidController.fmu", bad_dir / "PidController.fmu", add=[(link, "/etc/passwd")]
    )
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    with pytest.raises(
        SspExportError,
        match=r"component 'controller': .*entry "
        r"'resources/link' is a symbolic link",
    ):
        export_ssp(scn, "pid", bad_dir, tmp_path / "x.ssp")
    assert not (tmp_path / "x.ssp").exists()
    good = export_ssp(scn, "pid", fmu_dir, tmp_path / "good.ssp")
    assert read_parameter_sets(good)["controller"] == scn.controller_parameters["pid"]
    bad = _repack(
        good,
        tmp_path / "bad.ssp",
        drop=("parameters/controller.ssv",),
        add=[("parameters/controller.ssv", ENTITY_MD.encode("utf-16"))],
    )
    with pytest.raises(ArchiveError, match=r"parameters/controller.ssv: declares a DOCTYPE"):
        read_parameter_sets(bad)


# --- 6. scenario names ------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["../../x", "/abs/x", "a/b", "..", "a\\\\b", ""])
def test_scenario_name_cannot_leave_out(tmp_path, name):
    p = tmp_path / "n.toml"
    p.write_text(f'name = "{name}"\nduration = 1.0\n')
    with pytest.raises(ScenarioError, match=r"n.toml: name = .*no path separators, no '\.\.'"):
        load_scenario(p)


# --- 7. huge runs -----------------------------------------------------------------------------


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


# --- 8. gains files ----------------------------------------------------------------------------


def test_gains_for_another_controller_and_bad_values(fmu_dir, tmp_path):
    scn = scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]'), "g")
    pid = tmp_path / "pid_gains.json"
    pid.write_text(json.dumps({"controller": "pid", "parameters": {"Kp_x": 1.0}}))
    r = cli(
        "run",
        str(scn),
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(tmp_path / "o"),
        "--gains",
        str(pid),
        "--no-plots",
        "-q",
    )
    assert r.returncode == 2
    assert (
        f"--gains {pid} holds gains for controller 'pid', but this command runs "
        "'drs-blf'" in r.stderr
    )
    nan = tmp_path / "nan_gains.json"
    nan.write_text('{"controller": "drs-blf", "parameters": {"epsilon_1": NaN}}')
    r = cli("run", str(scn), "--fmu-dir", str(fmu_dir), "--gains", str(nan), "-q")
    assert r.returncode == 2 and "epsilon_1 = nan is not a finite number" in r.stderr
    neg = tmp_path / "neg_gains.json"
    neg.write_text('{"controller": "drs-blf", "parameters": {"epsilon_1": -1.0}}')
    r = cli(
        "run",
        str(scn),
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(tmp_path / "o"),
        "--gains",
        str(neg),
        "--no-plots",
        "-q",
    )
    assert r.returncode == 2
    assert "component 'controller'" in r.stderr and "epsilon_1=-1.0 must be > 0" in r.stderr


# --- 9. checkpoints, SIGINT, SIGKILL -------------------------------------------------------------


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


# --- 10. a user's own FMUs ----------------------------------------------------------------------


def test_rebuild_never_replaces_a_users_fmu(fmu_dir, tmp_path):
    import fmu_build as build_fmu
    from cosim.experiment import ensure_fmus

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


# --- low: scenario types, limits, huge load ------------------------------------------------------


@pytest.mark.parametrize(
    "text,match",
    [
        ("duration = [1]\n", r"duration = \[1\] \(a list\): expected a number > 0"),
        ('duration = "abc"\n', r"duration = 'abc' \(a string\): expected a number > 0"),
        ("duration = true\n", r"duration = True \(a boolean\): expected a number > 0"),
        (
            "duration = 1.0\nrecord_every = 2.5\n",
            r"record_every = 2.5 \(a float\): expected an "
            r"integer >= 1",
        ),
        (
            "duration = 1.0\nplant = 5\n",
            r"plant = 5 \(an integer\): expected a table \(\[plant\]\)",
        ),
        (
            "duration = 1.0\ncontrollers = []\n",
            r"controllers = \[\] \(a list\): expected a "
            r"non-empty list",
        ),
        (
            "duration = 1.0\n[plant]\nseed = 1.7\n",
            r"\[plant\] seed = 1.7 \(a float\): expected an "
            r"integer",
        ),
        (
            "duration = 1.0\ntrajectory = [1, 2]\n",
            r"trajectory = \[1, 2\] \(a list\): expected a "
            r"table",
        ),
        ("duration = 1.0\n[load]\nkind = [1]\n", r"kind = \[1\]: expected one of none"),
        (
            "duration = 1.0\n[load]\nkind = 'step'\ntime = 'x'\nvalue = 1\n",
            r"\[load\]: time = 'x' \(a string\): expected a number",
        ),
        (
            "duration = 1.0\n[drs-blf]\nrho_1 = true\n",
            r"\[drs-blf\] rho_1 = True \(a boolean\): "
            r"expected a number",
        ),
    ],
)
def test_scenario_type_errors_name_file_key_value(tmp_path, text, match):
    p = tmp_path / "typed.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError, match=str(p).replace(".", r"\.") + ".*" + match):
        load_scenario(p)


@pytest.mark.parametrize(
    "wps,match",
    [
        (
            "0:0.05; 1:-1",
            r"waypoint 1 \(t=1.0 s\) at x = -1.0 m is outside the plant's stroke "
            r"\[0.0, 1.5\] m",
        ),
        ("0:0.05; 1:5", r"waypoint 1 \(t=1.0 s\) at x = 5.0 m is outside the plant's stroke"),
        ("0:0.05; 0.1:1.45", r"peak speed of 26.25 m/s, over the plant's speed limit v_max = 0.1"),
    ],
)
def test_waypoints_checked_against_stroke_and_speed(tmp_path, wps, match):
    p = tmp_path / "w.toml"
    p.write_text(f'duration = 1.0\n[trajectory]\nwaypoints = "{wps}"\n')
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)
    p.write_text(
        f'duration = 1.0\n[trajectory]\nwaypoints = "{wps}"\n[plant]\nx_min = -2.0\n'
        "x_max = 6.0\nv_max = 100.0\n"
    )
    load_scenario(p)  # a plant with that stroke and speed may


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


# --- 2. archive paths (issue: an SSP reaching outside its archive) ----------------------

_SSD_ONE = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  version="1.0" name="evil"><ssd:System name="s"><ssd:Elements>
  <ssd:Component name="c" source="{source}"/></ssd:Elements></ssd:System>
  <ssd:DefaultExperiment stopTime="0.01"/></ssd:SystemStructureDescription>"""


def _ssd_only(path: Path, source: str) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", _SSD_ONE.format(source=source))
    return path


@pytest.mark.parametrize(
    "encode,why",
    [
        (lambda p: "%2F" + str(p).lstrip("/").replace("/", "%2F"), "an absolute path"),
        (
            lambda p: "resources/%2e%2e/%2E%2E/" + "../" * 12 + str(p).lstrip("/"),
            "escapes the extraction folder",
        ),
        (lambda p: "resources%5C..%5C" + p.name, "backslash"),
        (lambda p: "C:%2F" + p.name, "holds a ':'"),
        (lambda p: "file://" + str(p), "not a URI with a scheme"),
    ],
)
def test_ssp_source_outside_the_archive_is_refused_after_decoding(fmu_dir, tmp_path, encode, why):
    """Every escape is refused by the rule on the decoded path, and the message is the same
    whether or not the outside file exists (it tells nothing about the machine)."""
    from cosim.ssp_import import SspImportError, load_ssp

    real = fmu_dir / "EmlaPlant.fmu"
    absent = fmu_dir / "NoSuchThing.fmu"
    msgs = []
    for target in (real, absent):
        ssp = _ssd_only(tmp_path / f"{target.stem}.ssp", encode(target))
        with pytest.raises(SspImportError, match=re.escape(why)) as ei:
            load_ssp(ssp)
        msgs.append(str(ei.value).replace(target.stem, "X"))
        assert "no such file" not in str(ei.value) and "readable ZIP" not in str(ei.value)
    assert msgs[0] == msgs[1]
    r = cli("run", str(tmp_path / "EmlaPlant.ssp"), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "name,why",
    [
        ("resources/%2e%2e", None),
        ("a\\b", "backslash"),
        ("c:/x", "holds a ':'"),
        ("/etc/x", "absolute path"),
        ("a/../../x", "escapes the extraction folder"),
        ("a/\x01b", "control character"),
    ],
)
def test_one_path_rule_for_entry_names(tmp_path, name, why):
    """ZIP entry names follow the same rule (a literal '%2e%2e' is a plain name inside)."""
    z = tmp_path / "e.fmu"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("modelDescription.xml", "<a/>")
        zf.writestr(name, "x")
    if why is None:
        assert (safe_extract(z, tmp_path / "x") / name).is_file()
    else:
        with pytest.raises(ArchiveError, match=re.escape(why)):
            safe_extract(z, tmp_path / "x")


def test_file_folder_clash_guard_is_linear(tmp_path):
    """24 k entries in well under the 90 s the quadratic scan took (the benchmark
    benchmarks/bench_archive_guard.py prints the figures); the clash is still found."""
    z = tmp_path / "many.fmu"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("modelDescription.xml", "<a/>")
        for i in range(24000):
            zf.writestr(f"resources/d{i % 97}/f{i}", b"")
        zf.writestr("resources/d5/f5/deeper", b"")
    with pytest.raises(ArchiveError, match=r"'resources/d5/f5' is both a file and a folder"):
        open_archive(z)


# --- 3. values: gains files, options, checkpoints ------------------------------------------


@pytest.mark.parametrize(
    "content,match",
    [
        ("[1, 2]", r"expected a JSON object .*, not list"),
        ('"abc"', r"expected a JSON object .*, not str"),
        ('{"parameters": null}', r'"parameters" must be a JSON object .*, not NoneType'),
        ('{"parameters": 5}', r'"parameters" must be a JSON object .*, not int'),
        ('{"controller": ["pid"]}', r"controller \['pid'\] is not one of"),
        ("{}", r"its parameters \(none\) are not those of any controller"),
        ('{"parameters": {"Kp": 1}}', r"its parameters \(Kp\) are not those of any controller"),
        (
            '{"parameters": {"epsilon_1": true}}',
            r"drs-blf parameter epsilon_1 = True: expected a number",
        ),
        (
            '{"parameters": {"epsilon_1": "0.01"}}',
            r"drs-blf parameter epsilon_1 = '0.01': expected a number",
        ),
    ],
)
def test_every_gains_json_shape_gets_a_message(fmu_dir, tmp_path, content, match):
    scn = scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]'), "g")
    g = tmp_path / "gains.json"
    g.write_text(content)
    r = cli(
        "run",
        str(scn),
        "--fmu-dir",
        str(fmu_dir),
        "--gains",
        str(g),
        "-q",
        "--out",
        str(tmp_path / "o"),
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert re.search(rf"--gains {re.escape(str(g))}: " + match, r.stderr), r.stderr


@pytest.mark.parametrize(
    "root",
    [
        '<ssv:ParameterSet xmlns:ssv="http://example.com/other" version="1.0" name="x"/>',
        '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"'
        ' version="2.0" name="x"/>',
        "<Something/>",
    ],
)
def test_ssv_gains_of_another_kind_are_refused(fmu_dir, tmp_path, root):
    scn = scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]'), "g")
    g = tmp_path / "gains.ssv"
    g.write_text(root)
    r = cli("run", str(scn), "--fmu-dir", str(fmu_dir), "--gains", str(g), "-q")
    assert r.returncode == 2 and "is not an SSP 1.0 ssv:ParameterSet" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_gains_file_too_large_is_refused_before_it_is_read(fmu_dir, tmp_path):
    scn = scenario(tmp_path, TINY.replace('["pid"]', '["drs-blf"]'), "g")
    g = tmp_path / "huge.json"
    with open(g, "wb") as fh:
        fh.truncate(1024**3)  # sparse: 1 GiB that would be read whole
    r = cli("run", str(scn), "--fmu-dir", str(fmu_dir), "--gains", str(g), "-q")
    assert r.returncode == 2 and "more than a gains file's limit" in r.stderr


@pytest.mark.parametrize(
    "args,match",
    [
        (
            ["run", "x.ssp", "--stop-time", "inf"],
            r"argument --stop-time: 'inf': expected a positive finite number",
        ),
        (
            ["run", "x.ssp", "--stop-time", "nan"],
            r"argument --stop-time: 'nan': expected a positive finite number",
        ),
        (
            ["run", "x.ssp", "--step-size", "-1"],
            r"argument --step-size: '-1': expected a positive finite number",
        ),
        (
            ["tune", "--generations", "-1"],
            r"argument --generations: '-1': expected an integer >= 0",
        ),
        (["tune", "--workers", "0"], r"argument --workers: '0': expected a positive integer"),
        (["robustness", "--workers", "-5"], r"argument --workers: '-5': expected a positive"),
        (
            ["check", "x.toml", "--timeout", "0"],
            r"argument --timeout: '0': expected a positive number of seconds",
        ),
    ],
)
def test_bad_option_values_name_the_option(args, match):
    r = cli(*args)
    assert r.returncode == 2 and re.search(match, r.stderr), r.stderr
    assert "Traceback" not in r.stderr


def test_stop_time_of_too_many_steps_is_refused(tmp_path):
    from cosim.byo import run_ssp
    from cosim.ssp_import import SspSystem
    from cosim.system import SystemDescription

    ssp = SspSystem(
        "x", tmp_path / "x.ssp", SystemDescription([], [], step_size=1e-300), duration=1e300
    )
    with pytest.raises(
        CosimError,
        match=r"a stop time of 1e\+300 s with a step of 1e-300 s "
        r"is inf steps",
    ):
        run_ssp(ssp, None, progress=False)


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


# --- 4. what a killed run leaves, sizes across archives, one tune per checkpoint -----------


def test_extraction_roots_of_dead_processes_are_removed(tmp_path):
    from cosim.fmi import remove_stale_extractions

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    stale = tmp_path / f"emla_fmus_{dead}_abc"
    (stale / "x").mkdir(parents=True)
    mine = tmp_path / f"emla_fmus_{os.getpid()}_def"
    mine.mkdir()
    alive = tmp_path / "emla_fmus_1_ghi"  # pid 1 is always running
    alive.mkdir()
    assert remove_stale_extractions(tmp_path) == [stale]
    assert not stale.exists() and mine.exists() and alive.exists()


def test_an_ssp_and_its_fmus_share_one_size_budget(tmp_path):
    from cosim.archive import extraction_budget

    fmus = [
        _zip(
            tmp_path / f"f{i}.fmu",
            [("modelDescription.xml", "<a/>"), ("resources/blob", os.urandom(600 * 1024))],
        )
        for i in range(2)
    ]
    safe_extract(fmus[0], tmp_path / "a")
    safe_extract(fmus[1], tmp_path / "b")  # alone, each is within any per-archive limit
    with extraction_budget("sys.ssp", limit=1024**2):
        safe_extract(fmus[0], tmp_path / "c")
        with pytest.raises(
            ArchiveError,
            match=r"f1.fmu: extracting it \(0.6 MiB\) would put "
            r"more than 1.0 MiB in all into the temporary folder for sys.ssp",
        ):
            safe_extract(fmus[1], tmp_path / "d")


def test_two_tunes_on_one_checkpoint_are_refused(fmu_dir, tmp_path):
    ck = tmp_path / "ck.json"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from cosim.fsio import hold_lock; "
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
