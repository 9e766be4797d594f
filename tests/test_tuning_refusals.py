"""What the tuning commands refuse: replacing gains files (the committed ones of
``cosim/params`` above all) without ``--overwrite``, checked before any evaluation; and
writing "tuned" gains when no evaluation gave a finite cost (a random candidate)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.base.errors import TuningError
from cosim.tuning.outputs import check_replaceable, output_paths
from cosim.tuning.tune import tune

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "cosim" / "params"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    p = tmp_path_factory.mktemp("scn") / "tiny.toml"
    p.write_text(
        'name = "tiny"\nduration = 0.3\ncontrollers = ["drs-blf", "pid"]\n'
        '[trajectory]\nwaypoints = "0:0.05; 0.3:0.05"\n'
        "[plant]\nx0 = 0.049\nseed = 3\n"
    )
    return p


def cli(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        env=env,
    )


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_the_files_a_tuning_writes_are_checked_before_any_work(tmp_path):
    paths = output_paths("pid", tmp_path)
    assert [p.name for p in paths] == [
        "pid_gains.json",
        "pid_gains.ssv",
        "pid_history.csv",
        "pid_objective.png",
    ]
    check_replaceable(paths, overwrite=False, what="--out")  # none there: fine
    paths[0].write_text("{}")
    with pytest.raises(
        TuningError,
        match=rf"--params {tmp_path} already holds pid_gains.json: give --overwrite to replace",
    ):
        check_replaceable(paths, overwrite=False, what="--params")
    check_replaceable(paths, overwrite=True, what="--params")


def test_study_refuses_to_replace_committed_gains_without_overwrite(fmu_dir, tiny, tmp_path):
    """The command of docs/tuning.md into a copy of cosim/params: refused before the first
    evaluation, every committed file as it was."""
    params = tmp_path / "params"
    shutil.copytree(PARAMS, params)
    before = _snapshot(params)
    r = cli(
        "study", tiny, "--tuning-scenario", tiny, "--seeds", "1,2", "--population", "2",
        "--generations", "0", "--fmu-dir", fmu_dir, "--params", params,
        "--out", tmp_path / "study", "-q",
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert f"--params {params} already holds drs-blf_gains.json, drs-blf_gains.ssv" in r.stderr
    assert "give --overwrite to replace them" in r.stderr
    assert _snapshot(params) == before
    assert not (tmp_path / "study" / "checkpoints").exists() or not any(
        (tmp_path / "study" / "checkpoints").iterdir()
    )


def test_tune_refuses_to_replace_gains_in_its_out_without_overwrite(fmu_dir, tiny, tmp_path):
    """Also with its checkpoint elsewhere (the checkpoint rule alone does not see them)."""
    out = tmp_path / "params"
    out.mkdir()
    committed = out / "pid_gains.json"
    committed.write_text(json.dumps({"controller": "pid", "parameters": {}}))
    r = cli(
        "tune", tiny, "--controller", "pid", "--population", "2", "--generations", "0",
        "--fmu-dir", fmu_dir, "--out", out, "--checkpoint", tmp_path / "ck.json", "-q",
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert f"--out {out} already holds pid_gains.json: give --overwrite" in r.stderr
    assert committed.read_text() == json.dumps({"controller": "pid", "parameters": {}})
    assert not (tmp_path / "ck.json").exists()


def test_a_tuning_with_no_finite_evaluation_fails_and_writes_nothing(fmu_dir, tiny, tmp_path):
    """Every candidate fails (the plant refuses a garbage step choice): exit 2, no gains."""
    import os

    env = {**os.environ, "EMLA_COSIM_STEP": "garbage"}
    out = tmp_path / "tuning"
    r = cli(
        "tune", tiny, "--controller", "pid", "--population", "2", "--generations", "0",
        "--fmu-dir", fmu_dir, "--out", out, "-q", env=env,
    )  # fmt: skip
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "pid: none of the 2 evaluations gave a finite cost" in r.stderr
    assert "none are written" in r.stderr
    assert not list(out.glob("pid_*gains*")) and not list(out.glob("pid_history*"))


def test_tune_with_every_candidate_failing_raises(fmu_dir, tiny, monkeypatch):
    monkeypatch.setenv("EMLA_COSIM_STEP", "garbage")
    with pytest.raises(TuningError, match="none of the 2 evaluations gave a finite cost"):
        tune(tiny, "pid", fmu_dir, population=2, generations=0, seed=1, progress=False)


def test_compare_load_refuses_gains_of_the_other_interface(fmu_dir, tiny, tmp_path):
    """``compare --load`` reads the gains as ``--gains`` does: the voltage interface's
    committed tunings are refused for a torque run, naming both interfaces."""
    r = cli(
        "compare", tiny, "--load", PARAMS, "--interface", "torque", "--fmu-dir", fmu_dir,
        "--out", tmp_path / "compare", "-q",
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    want = "holds gains tuned for the voltage interface, but this run uses the torque"
    assert want in r.stderr
