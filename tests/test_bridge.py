"""The FMU binary (fmu_build.bridge, docs/fmi-build.md "The FMU binary"): pythonfmu's
export library built from pythonfmu 0.6.9's sdist (fetched with pip, hash-checked) with
the project's patches.

No third-party source is in the tree, only the sdist's recorded hash and the patches,
each naming its upstream issue; a download with another hash is refused; the patches apply
in order with git or GNU patch (the same tree), and one that does not fit is an error
naming it; the build falls back to pythonfmu's stock binary in one line where no C++
compiler is found or, offline, no sdist; the patched library has no undefined Python
symbol, runs in ecos without LD_PRELOAD, names what is missing when no libpython can be
found, survives the exit of a process that used all five FMUs, and is rebuilt byte for
byte from the same sources.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from helpers_wheel import tracked_files

from fmu_build import bridge

REPO = Path(__file__).resolve().parents[1]
XC = REPO / "cross-check" / "fmus" / "2.0" / "cs" / "linux64" / "emla-cosim" / "0.1.0"
GNU_PATCH = [
    "-p1",
    "--fuzz=0",
    "--forward",
    "--batch",
    "--no-backup-if-mismatch",
    "--reject-file=-",
    "-i",
]


def _patched_or_skip(fmu_bridge):
    if fmu_bridge != "patched":
        pytest.skip("no C++ compiler or CMake here: the FMUs carry pythonfmu's stock binary")


@pytest.fixture(scope="module")
def sdist():
    """pythonfmu 0.6.9's sdist from the build's cache (fetched with pip if it is not
    there); skipped offline on a developer machine, a failure in CI."""
    try:
        return bridge.fetch_sdist()
    except bridge.SourceUnavailable as exc:
        if os.environ.get("CI"):
            pytest.fail(str(exc))
        pytest.skip(str(exc))


def _tools():
    tools = {}
    if shutil.which("git"):
        tools["git"] = [shutil.which("git"), "apply", "--whitespace=nowarn", "-p1"]
    if shutil.which("patch"):
        tools["patch"] = [shutil.which("patch"), *GNU_PATCH]
    return tools


def _tree_files(root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_no_third_party_source_in_the_tree():
    """Only the sdist's name and SHA-256 (sha256sum format) and the project's patches."""
    assert not (bridge.SOURCE / "upstream").exists()
    names = sorted(
        p.relative_to(bridge.SOURCE).as_posix() for p in bridge.SOURCE.rglob("*") if p.is_file()
    )
    assert names == ["UPSTREAM.sha256", *(f"patches/{p.name}" for p in bridge.patches())]
    assert (bridge.SOURCE / "UPSTREAM.sha256").read_text() == (
        f"{bridge.UPSTREAM_SDIST_SHA256}  pythonfmu-{bridge.UPSTREAM_VERSION}.tar.gz\n"
    )
    assert re.fullmatch(r"[0-9a-f]{64}", bridge.UPSTREAM_SDIST_SHA256)


def test_the_fetched_sdist_has_the_recorded_hash(sdist):
    assert sdist.name == "pythonfmu-0.6.9.tar.gz"
    assert hashlib.sha256(sdist.read_bytes()).hexdigest() == bridge.UPSTREAM_SDIST_SHA256


def test_an_sdist_with_another_hash_is_refused_not_replaced_by_the_stock_binary(tmp_path):
    bad = tmp_path / "sdist" / "pythonfmu-0.6.9.tar.gz"
    bad.parent.mkdir()
    bad.write_bytes(b"not the sdist")
    digest = hashlib.sha256(b"not the sdist").hexdigest()
    with pytest.raises(
        bridge.FmuBuildError,
        match=f"pythonfmu-0.6.9.tar.gz has SHA-256 {digest}, not the "
        f"{bridge.UPSTREAM_SDIST_SHA256} of pythonfmu 0.6.9's sdist",
    ) as exc:
        bridge.fetch_sdist(tmp_path)
    assert not isinstance(exc.value, bridge.SourceUnavailable)  # an error, not a fallback
    with pytest.raises(bridge.FmuBuildError, match="delete it to fetch it again"):
        bridge.patched_tree(tmp_path / "tree", sdist=bad)


def test_every_patch_names_its_upstream_issue():
    for p in bridge.patches():
        head = p.read_text().split("\n---\n", 1)[0]
        lines = [ln for ln in head.splitlines() if ln.startswith("Upstream: ")]
        assert len(lines) == 1, p.name
        assert (
            re.match(r"Upstream: NTNU-IHB/PythonFMU#\d+", lines[0])
            or lines[0] == "Upstream: not filed upstream."
        ), (p.name, lines[0])


def test_every_patch_applies_in_order_and_each_is_a_commit(tmp_path, sdist):
    patches = bridge.patches()
    assert [p.name[:4] for p in patches] == [
        "0001",
        "0002",
        "0003",
        "0004",
        "0005",
        "0006",
        "0007",
        "0008",
    ]
    for p in patches:  # git format-patch files: a subject and an explanation each
        text = p.read_text()
        assert text.startswith("From 0000000000000000000000000000000000000000")
        assert "\nSubject: [PATCH] " in text and "\n---\n" in text
    tree = bridge.patched_tree(tmp_path / "tree", sdist=sdist)
    assert (tree / "LICENSE").read_text().startswith("MIT License")  # pythonfmu's licence
    src = tree / "src" / "pythonfmu"
    assert not (src / "IPyState.hpp").exists()  # 0002 removed the static state
    assert "__attribute__((destructor))" not in (src / "PySlaveInstance.cpp").read_text()
    assert "(dOO)" not in (src / "PySlaveInstance.cpp").read_text()  # called with objects
    fmi2 = (src / "fmi2.cpp").read_text()
    assert "regex_replace" not in fmi2 and "resource_path(fmuResourceLocation)" in fmi2  # 0007
    assert "if (s >= fmi2Error) {" in (src / "Logger.hpp").read_text()  # 0008
    assert (
        "pSetupExperiment_, pyStart, pyStop, pyTolerance"
        in (src / "PySlaveInstance.cpp").read_text()
    )
    assert (src / "PyLibrary.hpp").is_file() and (src / "PyApi.cpp").is_file()
    assert "status_error" in (src / "fmu_except.hpp").read_text()


def test_git_and_gnu_patch_give_the_same_tree(tmp_path, sdist):
    tools = _tools()
    if len(tools) < 2:
        pytest.skip(f"only {sorted(tools)} here")
    trees = {}
    for name, tool in tools.items():
        tree = tmp_path / name
        bridge._extract_export(sdist, tree)
        assert bridge.apply_patches(tree, tool=tool) == [p.name for p in bridge.patches()]
        trees[name] = _tree_files(tree)
    assert trees["git"] == trees["patch"]


@pytest.mark.parametrize("tool_name", ["git", "patch"])
def test_a_patch_that_does_not_fit_is_an_error_naming_it(tmp_path, sdist, tool_name):
    tool = _tools().get(tool_name)
    if tool is None:
        pytest.skip(f"no {tool_name} here")
    root = tmp_path / "src"
    shutil.copytree(bridge.SOURCE, root)
    first = bridge.patches(root)[0]
    first.write_text(
        first.read_text().replace(
            '-            auto f = PyObject_CallMethod(pInstance_, "setup_experiment", "(d)"',
            '-            auto f = PyObject_CallMethod(pInstance_, "setup", "(d)"',
        )
    )
    tree = tmp_path / "tree"
    bridge._extract_export(sdist, tree)
    before = _tree_files(tree)
    with pytest.raises(
        bridge.PatchError,
        match=rf"{re.escape(first.name)} does not apply to pythonfmu 0\.6\.9's "
        rf"source \({tool_name}: .*PySlaveInstance\.cpp",
    ):
        bridge.apply_patches(tree, root, tool=tool)
    assert _tree_files(tree) == before  # nothing of the patch applied


def test_without_git_or_patch_the_build_says_what_is_missing(monkeypatch):
    monkeypatch.setattr(bridge.shutil, "which", lambda name, path=None: None)
    assert bridge.patch_tool() == (None, "neither git nor GNU patch found (apt-get install git)")


def test_bridge_option_values():
    assert bridge.BRIDGES == ("patched", "stock")
    with pytest.raises(bridge.FmuBuildError, match="bridge 'fast' is not one of patched, stock"):
        bridge.bridge_binary("fast")


def test_unknown_bridge_in_the_environment_is_an_error(monkeypatch):
    monkeypatch.setenv(bridge.BRIDGE_ENV, "newest")
    with pytest.raises(
        bridge.FmuBuildError, match="EMLA_COSIM_BRIDGE='newest' is not one of patched, stock"
    ):
        bridge.default_bridge()


def test_without_a_compiler_the_build_says_so_in_one_line_and_uses_the_stock_binary(tmp_path):
    env = dict(os.environ, CXX="no-such-compiler-here")
    env.pop(bridge.BRIDGE_ENV, None)
    r = subprocess.run(
        [sys.executable, str(REPO / "build_fmu.py"), "--dest", str(tmp_path), "lag_fmu"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(
        "build_fmu: no C++ compiler found (no-such-compiler-here): the "
        "FMUs get pythonfmu's stock binary"
    )
    assert "FMU binary: stock" in r.stdout
    assert bridge.bridge_of(tmp_path / "LagFmu.fmu") == "stock"


def test_offline_without_a_cached_sdist_the_build_says_so_in_one_line(tmp_path):
    """No cached binary, no cached sdist, and pip finds no index (PIP_NO_INDEX): one line on
    stderr, and the FMU gets pythonfmu's stock binary."""
    env = dict(os.environ, PIP_NO_INDEX="1")
    env[bridge.BRIDGE_CACHE_ENV] = str(tmp_path / "cache")
    env.pop(bridge.BRIDGE_ENV, None)
    env.pop("CXX", None)
    r = subprocess.run(
        [sys.executable, str(REPO / "build_fmu.py"), "--dest", str(tmp_path / "fmus"), "lag_fmu"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    tools, missing = bridge.toolchain()
    if missing:  # no compiler here: that is the line
        assert len(lines) == 1 and missing in lines[0], r.stderr
        return
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(
        f"build_fmu: pythonfmu 0.6.9's source is not in {tmp_path / 'cache' / 'sdist'} and "
        "pip cannot fetch it (ERROR: "
    ), lines[0]
    assert lines[0].endswith(
        ": the FMUs get pythonfmu's stock binary instead of the patched "
        'one (docs/fmi-build.md, "The FMU binary")'
    ), lines[0]
    assert "FMU binary: stock" in r.stdout
    assert bridge.bridge_of(tmp_path / "fmus" / "LagFmu.fmu") == "stock"
    assert not list((tmp_path / "cache").glob("*/" + bridge.LIBRARY))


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
    out = subprocess.run(
        [nm, "-D", "--undefined-only", str(lib)], capture_output=True, text=True, check=True
    ).stdout
    undefined = [ln.split()[-1] for ln in out.splitlines() if ln.strip()]
    assert not [s for s in undefined if s.lstrip("_").startswith("Py")], undefined
    stock = subprocess.run(
        [nm, "-D", "--undefined-only", str(bridge.stock_binary())],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "PyGILState_Ensure" in stock  # what the stock binary expects from the host


@pytest.mark.slow
def test_the_library_build_is_reproducible(tmp_path, fmu_bridge, capsys):
    """Two builds in different folders give the same bytes (and the cached one); each
    says what it compiles and how long it took."""
    _patched_or_skip(fmu_bridge)
    cached = bridge.fetch_sdist()
    for name in ("a", "b"):  # the sdist from the cache: no second download
        (tmp_path / name / "sdist").mkdir(parents=True)
        shutil.copyfile(cached, tmp_path / name / "sdist" / cached.name)
    capsys.readouterr()
    a = bridge.build_patched(cache=tmp_path / "a")
    b = bridge.build_patched(cache=tmp_path / "b")
    assert a.read_bytes() == b.read_bytes() == bridge.build_patched().read_bytes()
    out = capsys.readouterr().out
    assert (
        out.count(
            "build_fmu: compiling the FMU binary once for this toolchain (pythonfmu "
            "0.6.9's C++ export library with 8 patches, "
        )
        == 2
    ), out
    assert len(re.findall(r"build_fmu: FMU binary compiled in \d+ s", out)) == 2, out
    assert "fetching" not in out  # the sdist came from the cache


def _ecos(native_tool):
    run_native = native_tool("run_native")
    try:
        run_native.install()
    except (run_native.NativeHostError, OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"native FMI host unavailable: {exc}")
    return run_native


@pytest.mark.slow
def test_ecos_runs_the_fmus_without_ld_preload(
    fmu_dir, fmu_bridge, native_tool, tmp_path, monkeypatch
):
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
def test_no_libpython_is_a_message_naming_what_was_tried(
    fmu_dir, fmu_bridge, native_tool, tmp_path, monkeypatch
):
    """With PYTHONFMU_LIBPYTHON naming a library that is not there, fmi2Instantiate fails
    with a message naming it (ecos 0.7.2 then crashes in its own cleanup, rc -11)."""
    _patched_or_skip(fmu_bridge)
    run_native = _ecos(native_tool)
    monkeypatch.delenv("LD_PRELOAD", raising=False)
    missing = tmp_path / "libpython3.99.so.1.0"
    real_env = run_native.host_env
    monkeypatch.setattr(
        run_native,
        "host_env",
        lambda extra=None, fmus=(): real_env({"PYTHONFMU_LIBPYTHON": str(missing)}, fmus),
    )
    with pytest.raises(run_native.NativeHostError) as exc:
        run_native.run(
            fmu_dir / "EmlaPlant.fmu",
            XC / "EmlaPlant" / "EmlaPlant_in.csv",
            tmp_path / "out.csv",
            stop_time=0.01,
        )
    assert (
        "pythonfmu: cannot load the libpython named by PYTHONFMU_LIBPYTHON: "
        f"{missing} ($PYTHONFMU_LIBPYTHON: {missing}: cannot open shared object "
        "file"
    ) in str(exc.value)


@pytest.mark.slow
def test_processes_that_used_all_five_fmus_exit_cleanly(fmu_bridge):
    """The CI version of benchmarks/stress_teardown.py (200 runs there): 12 processes,
    each using the five FMUs through fmpy's simulate_fmu, all exit 0."""
    _patched_or_skip(fmu_bridge)
    r = subprocess.run(
        [
            sys.executable,
            str(REPO / "benchmarks" / "stress_teardown.py"),
            "--runs",
            "12",
            "--bridge",
            "patched",
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("patched  0 of 12 runs failed"), r.stdout


@pytest.mark.slow
def test_the_installed_package_carries_the_patches_and_no_third_party_source(wheel):
    """``pip install .`` (the README's first command) builds the patched binary from the
    installed package: its wheel holds the sdist's recorded hash and every patch, and no
    file of pythonfmu's source."""
    files = tracked_files()
    assert files is not None  # the wheel fixture skips outside a git checkout
    names = set(zipfile.ZipFile(wheel).namelist())
    root = "fmu_build/pythonfmu_export/"
    assert sorted(n for n in names if n.startswith(root)) == sorted(
        [root + "UPSTREAM.sha256", *(root + "patches/" + p.name for p in bridge.patches())]
    )
    assert not [n for n in names if n.endswith((".cpp", ".hpp", ".h", "CMakeLists.txt"))]
    # the C types of every compiled form: without one, the installed package's first
    # build stops ("the compiled step's source ... is missing")
    pxds = {n for n in files if n.endswith(".pxd")}
    assert pxds and pxds <= names, sorted(pxds - names)
