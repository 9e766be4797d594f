"""The FMI cross-check tree (docs/fmus/README.md, "FMI cross-check artifacts"): the
exported-FMU entries follow the rules (quoted headers, StartTime 0, files under 1 MB,
references that pass fmpy's validate_result), and the results of the importing tools
(fmpy, ecos, libcosim) are what tools/cross_check_results.py writes when it runs them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy.cross_check import validate_result
from fmpy.cross_check.validate_vendor_repo import read_csv, validate_repo
from fmpy.util import read_ref_opt_file

import fmu_build
from emla_spec import registry
from fmu_build.cross_check_tree import check_case, fmpy_runner_interval

REPO = Path(__file__).resolve().parents[1]
XC = REPO / "cross-check"
SCRIPT = REPO / "tools" / "cross_check_results.py"
CASES = {c.model: c for c in fmu_build.CROSS_CHECK_CASES}


def _skip_or_fail(reason: str) -> None:
    """Skip on a developer machine without the hosts; in CI (.ci/run installs them) fail."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


def _hosts(native_tool) -> None:
    try:
        native_tool("run_native").install()
        native_tool("run_libcosim").install()
    except Exception as exc:  # noqa: BLE001 - any failure to install: no hosts here
        _skip_or_fail(f"native FMI hosts (ecos, libcosim) unavailable: {exc}")


def model_dir(root, model):
    return fmu_build.cross_check_model_dir(root, model)


@pytest.mark.parametrize("model", list(CASES))
def test_entries_follow_the_cross_check_rules(model):
    mdir = model_dir(XC, model)
    opts = read_ref_opt_file(str(mdir / f"{model}_ref.opt"))
    assert opts["StartTime"] == 0.0
    check_case(CASES[model])
    for suffix in ("_in.csv", "_ref.csv"):
        path = mdir / f"{model}{suffix}"
        assert path.stat().st_size < 1e6
        header = path.read_text().splitlines()[0].split(",")
        assert header[0] == '"time"' and all(h[0] == h[-1] == '"' for h in header), header
    ref = read_csv(str(mdir / f"{model}_ref.csv"))
    assert ref["time"][0] == opts["StartTime"] and ref["time"][-1] == opts["StopTime"]
    assert validate_result(ref, ref, opts["StartTime"], opts["StopTime"]) is None
    # fmpy's runner reaches the stop time with its own output interval
    n = round(opts["StopTime"] / fmpy_runner_interval(CASES[model]))
    assert n <= 1000 and n * fmpy_runner_interval(CASES[model]) == pytest.approx(opts["StopTime"])


def test_check_case_refuses_what_importers_cannot_reproduce():
    import dataclasses

    from fmu_build.specs import FmuBuildError

    c = CASES["QuinticTrajectory"]
    with pytest.raises(FmuBuildError, match="StartTime 4.5 must be 0.0"):
        check_case(dataclasses.replace(c, start_time=4.5))
    with pytest.raises(FmuBuildError, match="StopTime 6.5 is not a whole number of fmpy"):
        check_case(dataclasses.replace(c, stop_time=6.5))  # fmpy's runner: 8 ms steps
    with pytest.raises(FmuBuildError, match="not a whole number of StepSize 0.25"):
        check_case(dataclasses.replace(CASES["LoadProfile"], step_size=0.25))


@pytest.fixture
def tree(fmu_dir, tmp_path):
    """A copy of the committed exported-FMU entries with this build's FMUs in them."""
    root = tmp_path / "cross-check"
    shutil.copytree(XC / "fmus", root / "fmus", ignore=shutil.ignore_patterns("*.fmu"))
    for model in CASES:
        shutil.copyfile(fmu_dir / f"{model}.fmu", model_dir(root, model) / f"{model}.fmu")
    return root


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.mark.slow
def test_results_script_reproduces_the_committed_results(tree, native_tool):
    """tools/cross_check_results.py runs every FMU in fmpy, ecos and libcosim and writes
    the committed results tree byte for byte (all passed); fmpy's vendor-repository
    validator finds no problem in the tree."""
    _hosts(native_tool)
    r = subprocess.run(
        [sys.executable, str(SCRIPT), "--tree", str(tree)],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count(" passed") == 15, r.stdout
    got, committed = _files(tree / "results"), _files(XC / "results")
    assert sorted(got) == sorted(committed)
    for name, data in committed.items():
        assert got[name] == data, name
    verdicts = [n for n in committed if Path(n).name in ("passed", "failed", "rejected")]
    assert len(verdicts) == 15 and all(Path(n).name == "passed" for n in verdicts)
    fmus, results, problems = validate_repo(str(tree))
    assert (fmus, results, problems) == (5, 15, [])


@pytest.mark.slow
def test_a_wrong_reference_is_not_passed(tree):
    """The verdict comes from the validation: a reference whose u_q is off by 50 % gives
    `failed`, the problem in the README, and a non-zero exit status."""
    model = "PidController"
    ref = model_dir(tree, model) / f"{model}_ref.csv"
    lines = ref.read_text().splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    for row in rows:
        row[1] = repr(1.5 * float(row[1]) + 1.0)
    ref.write_text("\n".join([lines[0], *(",".join(r) for r in rows)]) + "\n")
    r = subprocess.run(
        [sys.executable, str(SCRIPT), "--tree", str(tree), "--tool", "fmpy", "--model", model],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    out = next((tree / "results").rglob(model))
    assert (out / "failed").is_file() and not (out / "passed").exists()
    assert 'samples outside epsilon band for variable "u_q"' in (out / "README.md").read_text()


@pytest.mark.slow
def test_fmpy_cross_check_runner_passes_every_entry(tree, tmp_path, fmu_bridge):
    """fmpy's own runner (``python -m fmpy.cross_check --simulate``) on the tree: every
    entry valid, simulated, and scored at least 90 % (its threshold for ``passed``).  It
    runs the FMUs from t = 0 at an output interval of its own choice."""
    import re

    report = tmp_path / "report.html"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "fmpy.cross_check",
            "--fmus_dir",
            str(tree / "fmus"),
            "--simulate",
            "--report",
            str(report),
        ],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=tmp_path,
    )
    # fmpy's runner loads our five FMUs into one process; pythonfmu 0.7.0's stock binary
    # may then abort that process at exit, after the work is done and reported
    # ("corrupted double-linked list", SIGABRT: docs/fmus/README.md, "Several pythonfmu
    # FMUs in one process"). With the stock binary only, that exit is accepted after
    # "Done." with the report written; the patched binary must exit 0.
    teardown_abort = (
        fmu_bridge == "stock"
        and r.returncode == -6
        and "corrupted double-linked list" in r.stderr
        and r.stdout.rstrip().endswith("Done.")
        and report.is_file()
    )
    assert r.returncode == 0 or teardown_abort, r.stdout + r.stderr
    rows = report.read_text().split("<tr>")[2:]
    scores = {}
    for row in rows:
        model = re.search(r"0\.1\.0/(\w+)", row).group(1)
        assert "label-danger" not in row, model  # nothing invalid, no failed simulation
        assert row.count('label-success">valid') == 2, model  # modelDescription, _ref.opt
        scores[model] = int(re.search(r">(\d+) %<", row).group(1))
    assert set(scores) == set(CASES)
    assert all(score >= 90 for score in scores.values()), scores
    assert scores["QuinticTrajectory"] == scores["LoadProfile"] == 100


@pytest.mark.slow
def test_build_cross_check_completes_a_fresh_clone_s_tree(tmp_path):
    """A fresh clone's tree (its tracked files: no .fmu) fails fmpy's validate_vendor_repo
    with one problem per model; ``emla-cosim build --cross-check``, run in the folder that
    holds it, builds each FMU once and writes the tree there (not beside the package), which
    then passes with 0 problems; the regenerated inputs, options and READMEs are the
    tracked ones."""
    files = subprocess.run(
        ["git", "-C", str(REPO), "ls-files", "-z", "cross-check"], capture_output=True, timeout=60
    )
    if files.returncode != 0:
        pytest.skip("not a git checkout: the tracked files are not known")
    work = tmp_path / "clone"
    for name in files.stdout.decode().split("\0"):
        if name:
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(REPO / name, work / name)
    fmus, results, problems = validate_repo(str(work / "cross-check"))
    assert (fmus, results) == (5, 15) and len(problems) == 5, problems
    assert all(".fmu" in p for p in problems), problems
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "from cosim.cli import console_main; console_main()",
            "build",
            "--cross-check",
        ],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    built = [ln for ln in r.stdout.splitlines() if ln.startswith("built ")]
    assert sorted(Path(ln.split()[1]).name for ln in built) == sorted(
        f"{m}.fmu" for m in registry.MODELS
    )  # each FMU of the build once
    assert all(Path(ln.split()[1]).parent == Path("build") / "fmus" for ln in built), built
    assert (validate_repo(str(work / "cross-check"))) == (5, 15, [])
    for model in CASES:
        new, old = model_dir(work / "cross-check", model), model_dir(XC, model)
        for name in (f"{model}_in.csv", f"{model}_ref.opt", "README.md"):
            assert (new / name).read_bytes() == (old / name).read_bytes(), name
        assert (new / f"{model}.fmu").read_bytes() == (
            work / "build" / "fmus" / f"{model}.fmu"
        ).read_bytes()


def test_the_cross_check_tree_goes_to_the_current_folder_by_default():
    from cosim import cli

    assert fmu_build.CROSS_CHECK_DIR == Path("cross-check")  # relative: the current folder
    parser = cli.build_parser()
    assert parser.parse_args(["build", "--cross-check"]).out == Path("cross-check")
    assert parser.parse_args(["build", "--cross-check", "--out", "x"]).out == Path("x")


def test_a_bad_cross_check_folder_is_refused_before_anything_is_built(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "from cosim.cli import console_main; console_main()",
            "build",
            "--cross-check",
            "--fmu-dir",
            str(tmp_path / "fmus"),
            "--out",
            str(blocker / "sub"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"--out {blocker / 'sub'} cannot be created: a file is in the way" in r.stderr
    assert "Traceback" not in r.stderr and not list((tmp_path / "fmus").glob("*.fmu"))
