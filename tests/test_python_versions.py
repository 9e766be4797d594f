"""Requirements (docs/fmus/README.md, "Requirements"): the CPython versions, a folder the
FMU binary can run from, and what a native host needs.

The version matrix installs the package with pip into a venv of every CPython 3.10+ this
machine has (pyenv's, or ``python3.X`` on PATH; skipped with the reason where one is
absent), builds the FMUs with it and runs half a second of the short scenario through
them, two interpreters at a time: the result must equal this interpreter's bit for bit.
The venvs are kept in
``build/pyversions`` (re-created when pyproject.toml changes), so a repeated run costs
about 10 s per interpreter and the first one on a clean machine about a minute.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
import threading
import zipfile
from pathlib import Path

import pytest

from cosim.engine.hostcheck import (
    CHECK_LINE,
    SUPPORTED_PYTHON,
    libpython,
    path_problem,
    python_problem,
    python_warning,
)

REPO = Path(__file__).resolve().parents[1]
VENVS = REPO / "build" / "pyversions"
VERSIONS = [f"3.{m}" for m in range(SUPPORTED_PYTHON[0][1], SUPPORTED_PYTHON[1][1] + 1)]

RUN = textwrap.dedent(
    """
    import json, sys, tempfile
    from pathlib import Path
    import fmu_build
    from cosim.engine.master import Master
    from cosim.experiment.scenario import load_scenario
    fmus = Path(tempfile.mkdtemp())
    for spec in fmu_build.FMUS:
        fmu_build.build_spec(spec, fmus)
    scn = load_scenario(Path(sys.argv[1]) / "scenarios" / "short.toml")
    scn.duration = 0.5
    out = {"python": sys.version.split()[0]}
    for controller in ("drs-blf", "pid"):
        with Master(scn.system(fmus, controller),
                    record=["plant.x_true", "controller.u_q"]) as m:
            rec = m.run(scn.duration)
        out[controller] = [len(rec), rec["x_true"].tolist()[-5:], rec["u_q"].tolist()[-5:]]
    print(json.dumps(out))
    """
)


def interpreter(version: str) -> str | None:
    """A CPython ``version`` ("3.12") of this machine: pyenv's, else on PATH."""
    root = os.environ.get("PYENV_ROOT", os.path.expanduser("~/.pyenv"))
    found = sorted(
        glob.glob(os.path.join(root, "versions", f"{version}.*", "bin", f"python{version}"))
    )
    return found[-1] if found else shutil.which(f"python{version}")


def venv_python(version: str, base: str) -> Path:
    """The venv of *base* with the package installed (editable, with pip from the
    package registry), created once per pyproject.toml."""
    key = hashlib.sha256((REPO / "pyproject.toml").read_bytes() + base.encode()).hexdigest()
    venv = VENVS / f"{version}-{key[:12]}"
    python = venv / "bin" / "python"
    if not (venv / ".installed").is_file():
        shutil.rmtree(venv, ignore_errors=True)
        for old in VENVS.glob(f"{version}-*"):
            shutil.rmtree(old, ignore_errors=True)
        VENVS.mkdir(parents=True, exist_ok=True)
        subprocess.run([base, "-m", "venv", str(venv)], check=True, timeout=300)
        r = subprocess.run(
            [str(python), "-m", "pip", "install", "-q", "-e", str(REPO)],
            capture_output=True,
            text=True,
            timeout=1200,
        )
        assert r.returncode == 0, f"pip install into {venv} failed:\n{r.stdout}\n{r.stderr}"
        (venv / ".installed").write_text(sys.version)
    return python


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """This interpreter's result of RUN."""
    r = subprocess.run(
        [sys.executable, "-c", RUN, str(REPO)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path_factory.mktemp("ref"),
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.splitlines()[-1])


_INSTALLING = threading.Lock()


def _install_and_run(version: str, cwd: Path):
    """(None, why) where CPython ``version`` is absent; else (the completed RUN, None)."""
    base = interpreter(version)
    if base is None:
        return None, f"CPython {version} is not installed on this machine"
    with _INSTALLING:  # one pip at a time: editable installs share the tree's egg-info
        python = venv_python(version, base)
    return subprocess.run(
        [str(python), "-c", RUN, str(REPO)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=cwd,
    ), None


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    """Every version's install and run, two at a time (the machine's cores): one version's
    run beside the next one's install.  {version: future of ``_install_and_run``}."""
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=2)
    futures = {v: pool.submit(_install_and_run, v, tmp_path_factory.mktemp(v)) for v in VERSIONS}
    yield futures
    pool.shutdown(wait=True, cancel_futures=True)


@pytest.mark.slow
@pytest.mark.parametrize("version", VERSIONS)
def test_install_build_and_cosimulate_with_each_python(version, reference, matrix):
    r, absent = matrix[version].result()
    if absent:
        pytest.skip(absent)
    assert r.returncode == 0, (version, r.stdout[-2000:], r.stderr[-3000:])
    got = json.loads(r.stdout.splitlines()[-1])
    assert got["python"].startswith(version + ".")
    for controller in ("drs-blf", "pid"):
        assert got[controller][0] == 500
        assert got[controller] == reference[controller], (version, controller)


def test_requires_python_states_the_tested_range():
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    lo, hi = SUPPORTED_PYTHON
    assert meta["requires-python"] == f">={lo[0]}.{lo[1]},<{hi[0]}.{hi[1] + 1}"


def test_python_version_messages():
    assert python_problem((3, 9)).startswith("Python 3.9 is too old for these FMUs")
    assert "segfault" in python_problem((3, 8))
    assert python_problem((3, 10)) is None and python_problem((3, 13)) is None
    assert python_warning((3, 14)).startswith("Python 3.14 is newer than")
    assert python_warning((3, 13)) is None


@pytest.mark.parametrize(
    "name, bad",
    [
        ("plain_dir-1.x", None),
        ("with space", None),
        ("caf\u00e9", "'\u00e9'"),
        ("a#b", "'#'"),
        ("50%", "'%'"),
    ],
)
def test_folder_names_the_fmu_binary_cannot_run_from(tmp_path, name, bad):
    problem = path_problem(tmp_path / name)
    if bad is None:
        assert problem is None
    else:
        assert f"has {bad} (the resource URI escapes them" in problem


_ODD = "r\u00e9sultats #2 50% a+b"  # a non-ASCII letter, '#', '%', '+' and spaces


def _in_odd_tmpdir(code: str, tmp_path):
    """Run *code* in a fresh Python whose TMPDIR (where FMUs are extracted) is ``_ODD``."""
    tmp = tmp_path / _ODD
    tmp.mkdir()
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=180,
        env=dict(os.environ, TMPDIR=str(tmp)),
    )


def test_patched_fmus_run_from_a_folder_whose_uri_needs_escapes(fmu_dir, fmu_bridge, tmp_path):
    """The patched binary decodes every percent-escape of the resource URI (patch 0007):
    fmpy (which escapes the URI as RFC 3986 asks) and the master run the plant FMU
    extracted under a path with a non-ASCII letter, '#', '%' and '+', with the results
    of a plain folder."""
    if fmu_bridge != "patched":
        pytest.skip("the session's FMUs carry the stock binary (no C++ compiler)")
    code = f"""
        import os, tempfile
        from fmpy import extract, simulate_fmu
        from cosim.engine.master import FmuComponent
        fmu = {str(fmu_dir / "EmlaPlant.fmu")!r}
        odd = tempfile.mkdtemp()
        assert {_ODD!r} in odd, odd
        runs = [simulate_fmu(extract(fmu, d), stop_time=0.02, output_interval=0.001)
                for d in (odd, {str(tmp_path / "plain")!r})]
        assert (runs[0] == runs[1]).all()
        print("FMPY", runs[0]["x"][-1], runs[0]["i_q"][-1])
        comp = FmuComponent("plant", fmu)
        assert {_ODD!r} in str(comp.unzipdir)
        print("MASTER", comp.unzipdir)
        os._exit(0)
        """
    r = _in_odd_tmpdir(code, tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "FMPY 0.0" in r.stdout and "MASTER" in r.stdout


def test_master_refuses_a_folder_the_stock_binary_would_crash_in(tmp_path):
    """pythonfmu's stock binary decodes only %20 and segfaults under any other escape
    (exit 139, docs/fmi-build.md): for an FMU that carries it, the master stops with a
    message before fmi2Instantiate."""
    import fmu_build

    fmu = fmu_build.build_spec(fmu_build.FMUS[0], tmp_path / "stock", bridge="stock")
    code = f"""
        from cosim.base.errors import CosimError
        from cosim.engine.master import FmuComponent
        try:
            FmuComponent("plant", {str(fmu)!r})
        except CosimError as exc:
            print("REFUSED", exc)
        """
    r = _in_odd_tmpdir(code, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "REFUSED component 'plant' (EmlaPlant.fmu): " in r.stdout
    assert "r\u00e9sultats" in r.stdout and "cannot run from a folder" in r.stdout
    assert "stock binary" in r.stdout


def test_the_check_line_prints_the_libpython_to_preload():
    r = subprocess.run(
        ["bash", "-c", CHECK_LINE.replace("python3", sys.executable, 1)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    lib = libpython()
    assert r.stdout.strip() == (str(lib) if lib else "none")


def test_native_host_runner_refuses_a_python_outside_the_range(native_tool, monkeypatch):
    """The runner preloads its own interpreter's libpython into ecos: with a Python the
    FMUs crash in, it stops with the reason instead of starting the host."""
    import cosim.engine.hostcheck

    run_native = native_tool("run_native")
    assert run_native.libpython() == libpython()
    monkeypatch.setattr(
        cosim.engine.hostcheck, "python_problem", lambda version=None: python_problem((3, 9))
    )
    with pytest.raises(run_native.NativeHostError, match="Python 3.9 is too old for these FMUs"):
        run_native.libpython()


@pytest.mark.slow
@pytest.mark.parametrize("version", ["3.8", "3.9"])
def test_pip_refuses_a_python_the_fmus_crash_in(version, tmp_path):
    """On 3.8/3.9 (where pythonfmu's binary segfaults) the package does not install: pip
    stops with requires-python's message instead."""
    base = interpreter(version)
    if base is None:
        pytest.skip(f"CPython {version} is not installed on this machine")
    venv = tmp_path / "venv"
    subprocess.run([base, "-m", "venv", str(venv)], check=True, timeout=300)
    r = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--dry-run", "--no-deps", str(REPO)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode != 0
    assert "Package 'emla-cosim' requires a different Python: " + version in r.stderr, r.stderr


@pytest.mark.parametrize("version", ["3.9"])
def test_the_fmu_python_side_names_a_too_old_interpreter(version, fmu_dir, tmp_path):
    """Imported by an older interpreter, the FMU's bundled fmu_src (the first thing its
    slave imports) stops with the versions it needs."""
    base = interpreter(version)
    if base is None:
        pytest.skip(f"CPython {version} is not installed on this machine")
    with zipfile.ZipFile(fmu_dir / "EmlaPlant.fmu") as zf:
        zf.extractall(tmp_path)
    r = subprocess.run(
        [base, "-I", "-c", "import sys; sys.path.insert(0, 'resources'); import fmu_src"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1
    assert f"the emla-cosim FMUs need CPython 3.10 to 3.13, not {version}." in r.stderr
