"""The FMU binary (fmu_build.bridge, docs/fmi-build.md "The FMU binary"): pythonfmu's
export library built from its vendored source with the project's patches.

The vendored source is pythonfmu 0.6.9's, unchanged; the patches apply strictly and in
order; the build falls back to pythonfmu's stock binary in one line where no C++ compiler
is found; the patched library has no undefined Python symbol, runs in ecos without
LD_PRELOAD, names what is missing when no libpython can be found, survives the exit of a
process that used all five FMUs, and is rebuilt byte for byte from the same sources.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmu_build import bridge

REPO = Path(__file__).resolve().parents[1]
XC = REPO / "cross-check" / "fmus" / "2.0" / "cs" / "linux64" / "emla-cosim" / "0.1.0"


def _patched_or_skip(fmu_bridge):
    if fmu_bridge != "patched":
        pytest.skip("no C++ compiler or CMake here: the FMUs carry pythonfmu's stock binary")


def test_vendored_source_is_pythonfmu_0_6_9_unchanged():
    assert bridge.check_upstream() == []
    assert (bridge.SOURCE / "upstream" / "LICENSE").read_text().startswith("MIT License")


def test_a_changed_vendored_file_is_refused(tmp_path):
    root = tmp_path / "src"
    shutil.copytree(bridge.SOURCE, root)
    cpp = root / "upstream" / "src" / "pythonfmu" / "fmi2.cpp"
    cpp.write_text(cpp.read_text() + "\n// local edit\n")
    assert bridge.check_upstream(root) == [
        "src/pythonfmu/fmi2.cpp differs from pythonfmu 0.6.9"]
    with pytest.raises(bridge.FmuBuildError, match="changes belong in patches/"):
        bridge.patched_tree(tmp_path / "tree", root)


def test_every_patch_applies_in_order_and_each_is_a_commit(tmp_path):
    patches = bridge.patches()
    assert [p.name[:4] for p in patches] == ["0001", "0002", "0003", "0004", "0005", "0006",
                                          "0007"]
    for p in patches:  # git format-patch files: a subject and an explanation each
        text = p.read_text()
        assert text.startswith("From 0000000000000000000000000000000000000000")
        assert "\nSubject: [PATCH] " in text and "\n---\n" in text
    tree = bridge.patched_tree(tmp_path / "tree")
    src = tree / "src" / "pythonfmu"
    assert not (src / "IPyState.hpp").exists()  # 0002 removed the static state
    assert "__attribute__((destructor))" not in (src / "PySlaveInstance.cpp").read_text()
    assert "(dOO)" not in (src / "PySlaveInstance.cpp").read_text()  # called with objects
    fmi2 = (src / "fmi2.cpp").read_text()
    assert "regex_replace" not in fmi2 and "resource_path(fmuResourceLocation)" in fmi2  # 0007
    assert "pSetupExperiment_, pyStart, pyStop, pyTolerance" in (
        src / "PySlaveInstance.cpp").read_text()
    assert (src / "PyLibrary.hpp").is_file() and (src / "PyApi.cpp").is_file()
    assert "status_error" in (src / "fmu_except.hpp").read_text()


def test_a_patch_that_does_not_fit_is_an_error_naming_the_hunk(tmp_path):
    tree = tmp_path / "tree"
    shutil.copytree(bridge.SOURCE / "upstream", tree)
    patch = (bridge.patches()[0]).read_text().replace(
        '-            auto f = PyObject_CallMethod(pInstance_, "setup_experiment", "(d)"',
        '-            auto f = PyObject_CallMethod(pInstance_, "setup", "(d)"')
    with pytest.raises(bridge.PatchError,
                       match=r"x\.patch: hunk 1 of src/pythonfmu/PySlaveInstance\.cpp does "
                             r"not apply at line \d+: expected"):
        bridge.apply_patch(patch, tree, "x.patch")
    with pytest.raises(bridge.PatchError, match="no file diff"):
        bridge.apply_patch("just text\n", tree, "empty.patch")


def test_bridge_option_values():
    assert bridge.BRIDGES == ("patched", "stock")
    with pytest.raises(bridge.FmuBuildError, match="bridge 'fast' is not one of patched, stock"):
        bridge.bridge_binary("fast")


def test_unknown_bridge_in_the_environment_is_an_error(monkeypatch):
    monkeypatch.setenv(bridge.BRIDGE_ENV, "newest")
    with pytest.raises(bridge.FmuBuildError,
                       match="EMLA_COSIM_BRIDGE='newest' is not one of patched, stock"):
        bridge.default_bridge()


def test_without_a_compiler_the_build_says_so_in_one_line_and_uses_the_stock_binary(tmp_path):
    env = dict(os.environ, CXX="no-such-compiler-here")
    env.pop(bridge.BRIDGE_ENV, None)
    r = subprocess.run([sys.executable, str(REPO / "build_fmu.py"), "--dest", str(tmp_path),
                        "lag_fmu"], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("build_fmu: no C++ compiler found (no-such-compiler-here): the "
                               "FMUs get pythonfmu's stock binary")
    assert "FMU binary: stock" in r.stdout
    assert bridge.bridge_of(tmp_path / "LagFmu.fmu") == "stock"


def test_the_session_fmus_carry_the_patched_binary(fmu_dir, fmu_bridge):
    _patched_or_skip(fmu_bridge)
    lib = bridge.bridge_binary("patched").path
    for fmu in sorted(fmu_dir.glob("*.fmu")):
        with zipfile.ZipFile(fmu) as zf:
            assert zf.read(f"binaries/linux64/{fmu.stem}.so") == lib.read_bytes(), fmu.name
        assert bridge.bridge_of(fmu) == "patched"


def test_the_stock_binary_stays_selectable(tmp_path):
    import fmu_build

    fmu = fmu_build.build_spec(fmu_build.TEST_FMUS[0], tmp_path, bridge="stock")
    assert bridge.bridge_of(fmu) == "stock"


def test_the_patched_library_has_no_undefined_python_symbol(fmu_bridge):
    """So it loads into a host without Python, also one that binds at load (RTLD_NOW)."""
    _patched_or_skip(fmu_bridge)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm here")
    lib = bridge.bridge_binary("patched").path
    out = subprocess.run([nm, "-D", "--undefined-only", str(lib)], capture_output=True,
                         text=True, check=True).stdout
    undefined = [ln.split()[-1] for ln in out.splitlines() if ln.strip()]
    assert not [s for s in undefined if s.lstrip("_").startswith("Py")], undefined
    stock = subprocess.run([nm, "-D", "--undefined-only", str(bridge.stock_binary())],
                           capture_output=True, text=True, check=True).stdout
    assert "PyGILState_Ensure" in stock  # what the stock binary expects from the host


@pytest.mark.slow
def test_the_library_build_is_reproducible(tmp_path, fmu_bridge):
    """Two builds in different folders give the same bytes (and the cached one)."""
    _patched_or_skip(fmu_bridge)
    a = bridge.build_patched(cache=tmp_path / "a")
    b = bridge.build_patched(cache=tmp_path / "b")
    assert a.read_bytes() == b.read_bytes() == bridge.build_patched().read_bytes()


def _ecos(native_tool):
    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"native FMI host unavailable: {exc}")
    return run_native


@pytest.mark.slow
def test_ecos_runs_the_fmus_without_ld_preload(fmu_dir, fmu_bridge, native_tool, tmp_path,
                                               monkeypatch):
    """The plant on its cross-check input in the ecos CLI (a C++ process) with no
    LD_PRELOAD: the bridge loads libpython itself; the result equals the one with the
    preload, bit for bit (ecos prints 6 decimals)."""
    _patched_or_skip(fmu_bridge)
    run_native = _ecos(native_tool)
    fmu = fmu_dir / "EmlaPlant.fmu"
    assert not run_native.needs_preload([fmu])
    monkeypatch.delenv("LD_PRELOAD", raising=False)
    assert "LD_PRELOAD" not in run_native.host_env(fmus=[fmu])
    inp = XC / "EmlaPlant" / "EmlaPlant_in.csv"
    bare = run_native.run(fmu, inp, tmp_path / "bare.csv", stop_time=0.2)
    forced = tmp_path / "preloaded.csv"
    real_env = run_native.host_env
    monkeypatch.setattr(run_native, "host_env", lambda extra=None, fmus=(): real_env(extra))
    run_native.run(fmu, inp, forced, stop_time=0.2)
    assert bare.read_text() == forced.read_text()
    assert len(bare.read_text().splitlines()) == 1 + 201  # header, t = 0 .. 0.2


@pytest.mark.slow
def test_no_libpython_is_a_message_naming_what_was_tried(fmu_dir, fmu_bridge, native_tool,
                                                         tmp_path, monkeypatch):
    """With PYTHONFMU_LIBPYTHON naming a library that is not there, fmi2Instantiate fails
    with a message naming it (ecos 0.7.2 then crashes in its own cleanup, rc -11)."""
    _patched_or_skip(fmu_bridge)
    run_native = _ecos(native_tool)
    monkeypatch.delenv("LD_PRELOAD", raising=False)
    missing = tmp_path / "libpython3.99.so.1.0"
    real_env = run_native.host_env
    monkeypatch.setattr(run_native, "host_env", lambda extra=None, fmus=(): real_env(
        {"PYTHONFMU_LIBPYTHON": str(missing)}, fmus))
    with pytest.raises(run_native.NativeHostError) as exc:
        run_native.run(fmu_dir / "EmlaPlant.fmu", XC / "EmlaPlant" / "EmlaPlant_in.csv",
                       tmp_path / "out.csv", stop_time=0.01)
    assert ("pythonfmu: cannot load the libpython named by PYTHONFMU_LIBPYTHON: "
            f"{missing} ($PYTHONFMU_LIBPYTHON: {missing}: cannot open shared object "
            "file") in str(exc.value)


@pytest.mark.slow
def test_processes_that_used_all_five_fmus_exit_cleanly(fmu_bridge):
    """The CI version of benchmarks/stress_teardown.py (200 runs there): 12 processes,
    each using the five FMUs through fmpy's simulate_fmu, all exit 0."""
    _patched_or_skip(fmu_bridge)
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "stress_teardown.py"),
                        "--runs", "12", "--bridge", "patched"], capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("patched  0 of 12 runs failed"), r.stdout


@pytest.mark.slow
def test_the_installed_package_carries_the_source_and_patches(tmp_path):
    """``pip install .`` (the README's first command) builds the patched binary from the
    installed package: its wheel holds every vendored file ``UPSTREAM.sha256`` lists (dot
    files too) and every patch."""
    # from a copy of the tracked files: a checkout's egg-info (an editable install's)
    # lists files of its own, which setuptools would add to the wheel
    files = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z"], capture_output=True,
                           timeout=60)
    if files.returncode != 0:
        pytest.skip("not a git checkout: the tracked files are not known")
    src = tmp_path / "src"
    for name in files.stdout.decode().split("\0"):
        if name and (REPO / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, src / name)
    out = tmp_path / "wheel"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                        str(out), str(src)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = out.glob("emla_cosim-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    root = "fmu_build/pythonfmu_export/"
    listed = [line.split(None, 1)[1].removeprefix("./") for line in
              (bridge.SOURCE / "UPSTREAM.sha256").read_text().splitlines()]
    assert listed and root + "UPSTREAM.sha256" in names
    missing = [n for n in listed if root + "upstream/" + n not in names]
    assert not missing, missing
    for patch in bridge.patches():
        assert root + "patches/" + patch.name in names
