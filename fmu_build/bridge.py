"""pythonfmu's export library, the native FMI bridge every FMU ships, built from its source.

Every FMU built with pythonfmu carries ``binaries/<platform>/<model>.so``, a copy of
pythonfmu's C++ export library (``libpythonfmu-export``), which turns FMI calls into calls
of the slave's Python methods.  The build replaces pythonfmu 0.7.0's prebuilt binary with
one compiled here from pythonfmu's published source and a small series of patches
(docs/fmi-build.md, "The FMU binary"):

    pythonfmu 0.6.9's sdist       fetched from PyPI with pip into ``<cache>/sdist/`` once,
                                  checked against ``pythonfmu_export/UPSTREAM.sha256``; its
                                  ``pythonfmu/pythonfmu-export/`` folder is the source
    pythonfmu_export/patches/     the project's patches, applied in name order with
                                  ``git apply`` (or GNU ``patch``, no fuzz)

``bridge_binary("patched")`` returns the patched library, built with CMake and the system
C++ compiler once per set of inputs (the sdist's hash, the patches, compiler, CMake, the
Python headers) into ``<cache>/<key>/`` and reused after that.  Where no C++ compiler, no
CMake or no patch tool is found, or the sdist is neither cached nor fetchable (offline),
the build says so in one line and uses pythonfmu's stock binary instead; the stock
binary can also be chosen (``--bridge stock``, ``EMLA_COSIM_BRIDGE=stock``) to compare.
The pinned release and the check of its sdist are in ``fmu_build.upstream_sdist``; how a
host tells the stock library from the patched one is ``fmu_build.stock_library``.

Standard library only.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

from .scratch import (
    artefact_record,
    cache_mismatch,
    find_tool,
    reusable,
    run_tool,
    scratch_dir,
    tool_version,
)
from .specs import REPO, FmuBuildError, verified_bytes
from .upstream_sdist import (
    SDIST_EXPORT,
    SDIST_LICENSE,
    SDIST_NAME,
    SOURCE,
    UPSTREAM_SDIST_SHA256,
    UPSTREAM_VERSION,
    check_sdist,
)

__all__ = [
    "BRIDGES",
    "BRIDGE_CACHE_ENV",
    "BRIDGE_ENV",
    "Bridge",
    "PatchError",
    "SourceUnavailable",
    "ToolchainMissing",
    "apply_patches",
    "bridge_binary",
    "bridge_of",
    "build_patched",
    "default_bridge",
    "fetch_sdist",
    "patch_tool",
    "patched_tree",
    "stock_binary",
    "toolchain",
]

#: the choices of the build option; "patched" is the default
BRIDGES = ("patched", "stock")
BRIDGE_ENV = "EMLA_COSIM_BRIDGE"
#: where built binaries (``<key>/``) and the fetched sdist (``sdist/``) are kept:
#: build/bridge of a source checkout; for an installed package (its folder may be
#: read-only or shared) the user's cache folder; ``$EMLA_COSIM_BRIDGE_CACHE`` if set
BRIDGE_CACHE_ENV = "EMLA_COSIM_BRIDGE_CACHE"
CACHE = Path(
    os.environ.get(BRIDGE_CACHE_ENV)
    or (
        REPO / "build" / "bridge"
        if (REPO / "pyproject.toml").is_file()
        else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        / "emla-cosim"
        / "bridge"
    )
)
#: about how long the one-time compile of the patched library takes (2-core machine)
COMPILE_ESTIMATE = "about 15-30 s on 2 cores"
#: the binary's name in pythonfmu's resources and the platform folder of an FMU
LIBRARY = "libpythonfmu-export.so"
PLATFORM = "linux64"


class PatchError(FmuBuildError):
    """A patch of the series does not apply to pythonfmu's source."""


@dataclass(frozen=True)
class Bridge:
    """The binary an FMU gets: ``kind`` "patched" or "stock", and where it is."""

    kind: str
    path: Path

    def read(self) -> bytes:
        """The bytes an FMU gets; a patched binary's checked against its build record."""
        return self.path.read_bytes() if self.kind == "stock" else verified_bytes(self.path)


def default_bridge() -> str:
    """The bridge the build uses: ``$EMLA_COSIM_BRIDGE`` or "patched"."""
    kind = os.environ.get(BRIDGE_ENV, "patched").strip() or "patched"
    if kind not in BRIDGES:
        raise FmuBuildError(f"{BRIDGE_ENV}={kind!r} is not one of {', '.join(BRIDGES)}")
    return kind


def stock_binary() -> Path:
    """pythonfmu's prebuilt export library (what its builder copies into every FMU)."""
    import pythonfmu  # not at import time: the build package is stdlib-only until it builds

    path = Path(pythonfmu.__file__).parent / "resources" / "binaries" / PLATFORM / LIBRARY
    if not path.is_file():
        raise FmuBuildError(
            f"pythonfmu's binary {path} is missing (pythonfmu imported from "
            "a loaded FMU's temporary copy? build before loading FMUs)"
        )
    return path


# --- pythonfmu's source (the sdist from PyPI) and the project's patches --------------------
class SourceUnavailable(FmuBuildError):
    """pythonfmu's sdist is not in the cache and pip cannot fetch it (offline, no index)."""


def fetch_sdist(cache: Path | None = None) -> Path:
    """pythonfmu's sdist in ``<cache>/sdist/``: the cached file, or fetched now with pip
    (``pip download --no-deps --no-binary :all: pythonfmu==0.6.9``, with the recorded hash
    so that pip checks it before it unpacks anything).  Its SHA-256 is checked either way.

    Raises SourceUnavailable when pip cannot fetch it (no network, no index), and
    FmuBuildError when a file with another hash is there."""
    folder = Path(cache or CACHE) / "sdist"
    path = folder / SDIST_NAME
    if path.is_file():
        check_sdist(path)
        return path
    folder.mkdir(parents=True, exist_ok=True)
    print(
        f"build_fmu: fetching pythonfmu {UPSTREAM_VERSION}'s source (sdist, "
        f"{UPSTREAM_SDIST_SHA256[:12]}...) with pip into {folder}",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix=".sdist-", dir=folder) as tmp:
        req = Path(tmp) / "requirements.txt"
        req.write_text(f"pythonfmu=={UPSTREAM_VERSION} --hash=sha256:{UPSTREAM_SDIST_SHA256}\n")
        cmd = [
            sys.executable,
            "-m",
            "pip",
            "download",
            "--no-deps",
            "--no-binary",
            ":all:",
            "--require-hashes",
            "-r",
            str(req),
            "-d",
            str(Path(tmp) / "out"),
            "--disable-pip-version-check",
            "--no-input",
            "--retries",
            "2",
            "--timeout",
            "20",
            "-q",
        ]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        except (OSError, subprocess.SubprocessError) as exc:
            raise SourceUnavailable(
                f"pip download of pythonfmu {UPSTREAM_VERSION} failed ({exc})"
            ) from exc
        got = Path(tmp) / "out" / SDIST_NAME
        if r.returncode != 0 or not got.is_file():
            lines = [ln.strip() for ln in (r.stderr + r.stdout).splitlines() if ln.strip()]
            why = next(
                (ln for ln in reversed(lines) if ln.startswith("ERROR")),
                lines[-1] if lines else f"exit status {r.returncode}",
            )
            raise SourceUnavailable(
                f"pythonfmu {UPSTREAM_VERSION}'s source is not in "
                f"{folder} and pip cannot fetch it ({why})"
            )
        check_sdist(got)
        os.replace(got, path)
    return path


def _extract_export(
    sdist: Path, dest: Path, export: str = SDIST_EXPORT, license_file: str = SDIST_LICENSE
) -> None:
    """The export library's folder *export* of the sdist (and its LICENSE, *license_file*)
    into *dest*: regular files and folders only, no path outside *dest*.  pythonfmu's by
    default; ``bridge3`` extracts pythonfmu3's with its own folder names."""
    dest.mkdir(parents=True)
    with tarfile.open(sdist, "r:gz") as tar:
        for member in tar.getmembers():
            name = member.name
            if name == license_file:
                rel = "LICENSE"
            elif name.startswith(export) and name != export:
                rel = name[len(export) :]
            else:
                continue
            parts = Path(rel).parts
            if Path(rel).is_absolute() or ".." in parts:
                raise FmuBuildError(f"{sdist}: member {name!r} points outside its folder")
            target = dest.joinpath(*parts)
            if member.isdir():
                target.mkdir(parents=True, exist_ok=True)
            elif member.isfile():
                target.parent.mkdir(parents=True, exist_ok=True)
                # (a regular file's member has its data: extractfile gives None for others)
                target.write_bytes(tar.extractfile(member).read())  # type: ignore[union-attr]
            else:
                raise FmuBuildError(f"{sdist}: member {name!r} is not a regular file")
    if not (dest / "CMakeLists.txt").is_file():
        raise FmuBuildError(f"{sdist} has no {export}CMakeLists.txt")


def patches(root: Path = SOURCE) -> list[Path]:
    return sorted((root / "patches").glob("*.patch"))


def patch_tool() -> tuple[list[str] | None, str | None]:
    """(the command that applies one patch file strictly, None), or (None, why not).

    ``git apply`` (run outside any repository: ``GIT_CEILING_DIRECTORIES``), else GNU
    ``patch`` with no fuzz.  Both refuse a hunk whose context does not match;
    :func:`apply_patches` checks each patch first (``--check``, ``--dry-run``), so that
    none is applied in part."""
    git = shutil.which("git")
    if git:
        return [git, "apply", "--whitespace=nowarn", "-p1"], None
    gnu = shutil.which("patch")
    if gnu:
        return [
            gnu,
            "-p1",
            "--fuzz=0",
            "--forward",
            "--batch",
            "--no-backup-if-mismatch",
            "--reject-file=-",
            "-i",
        ], None
    return None, "neither git nor GNU patch found (apt-get install git)"


def apply_patches(
    tree: Path, root: Path = SOURCE, upto: int | None = None, tool: list[str] | None = None
) -> list[str]:
    """Apply the patch series (the first *upto* patches) to *tree*, in name order, with
    :func:`patch_tool` (or *tool*).  PatchError naming the patch and the tool's message
    when one does not apply.  Returns the names applied."""
    if tool is None:
        tool, missing = patch_tool()
        if missing:
            raise ToolchainMissing(missing)
        assert tool is not None  # patch_tool gives the command or why there is none
    tree = Path(tree).resolve()
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    # never the repository the build folder may lie in: git would apply the paths relative
    # to that repository's top and skip them
    env["GIT_CEILING_DIRECTORIES"] = str(tree.parent)
    done = []
    name = Path(tool[0]).name
    check = (
        [*tool[:2], "--check", *tool[2:]] if name == "git" else [tool[0], "--dry-run", *tool[1:]]
    )
    for patch in patches(root)[:upto]:
        for cmd in (check, tool):
            r = subprocess.run(
                [*cmd, str(patch.resolve())],
                cwd=tree,
                env=env,
                capture_output=True,
                text=True,
                timeout=120,
            )
            if r.returncode != 0:
                msg = " ".join((r.stderr + r.stdout).split())
                raise PatchError(
                    f"{patch.name} does not apply to pythonfmu "
                    f"{UPSTREAM_VERSION}'s source ({name}: {msg})"
                )
        done.append(patch.name)
    return done


def patched_tree(
    dest: Path, root: Path = SOURCE, upto: int | None = None, sdist: Path | None = None
) -> Path:
    """The export library of pythonfmu's sdist (*sdist*, else :func:`fetch_sdist`)
    extracted to *dest*, with the patches (the first *upto* of them) applied."""
    sdist = fetch_sdist() if sdist is None else Path(sdist)
    check_sdist(sdist)
    _extract_export(sdist, Path(dest))
    apply_patches(Path(dest), root, upto)
    return Path(dest)


# --- the toolchain and the build ----------------------------------------------------------
def toolchain() -> tuple[dict, str | None]:
    """({"cmake": path, "cxx": path, ...versions}, None), or ({}, why not) in one line.

    CMake: on PATH, or the ``cmake`` package from PyPI beside this interpreter.  The C++
    compiler: ``$CXX``, else c++, g++ or clang++ on PATH.  The patch tool: git or GNU
    patch (:func:`patch_tool`; it does not change the library's bytes)."""
    cmake = shutil.which("cmake") or shutil.which("cmake", path=str(Path(sys.executable).parent))
    cxx, cxx_names = find_tool("CXX", ("c++", "g++", "clang++"))
    if cxx is None:
        return {}, f"no C++ compiler found ({', '.join(cxx_names)})"
    if cmake is None:
        return {}, "no cmake found (apt-get install cmake, or pip install cmake)"
    cmake_v = tool_version([cmake, "--version"])
    cxx_v = tool_version([cxx, "--version"])
    if cmake_v is None:
        return {}, f"{cmake} --version failed"
    if cxx_v is None:
        return {}, f"{cxx} --version failed"
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        return {}, (
            f"no Python.h in {include} (the Python development headers, e.g. "
            f"apt-get install python3-dev)"
        )
    patch, missing = patch_tool()
    if missing:
        return {}, missing
    assert patch is not None  # patch_tool gives the command or why there is none
    version = sysconfig.get_config_var("py_version") or platform.python_version()
    return {
        "patch": patch[0],
        "cmake": cmake,
        "cmake_version": cmake_v,
        "cxx": cxx,
        "cxx_version": cxx_v,
        "python_include": include,
        "python_version": version,
    }, None


def _inputs_key(tools: dict, root: Path) -> str:
    """The cache key: pythonfmu's sdist (its recorded hash), the patches, the compiler,
    CMake and the Python headers (not the patch tool: any applies the same text)."""
    h = hashlib.sha256(f"sdist={SDIST_NAME}:{UPSTREAM_SDIST_SHA256}\0".encode())
    for p in patches(root):
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    for key in ("cmake_version", "cxx", "cxx_version", "python_include", "python_version"):
        h.update(f"{key}={tools[key]}\0".encode())
    return h.hexdigest()[:16]


def build_patched(cache: Path = CACHE, root: Path = SOURCE, quiet: bool = True) -> Path:
    """The patched export library: from the cache, or built now (the sdist fetched first
    if it is not cached; the compile says what it does and how long it took).  Raises
    FmuBuildError (with the compiler's output) when the build fails, ToolchainMissing when
    no compiler, CMake or patch tool is there, SourceUnavailable when the sdist is neither
    cached nor fetchable."""
    tools, missing = toolchain()
    if missing:
        raise ToolchainMissing(missing)
    key = _inputs_key(tools, root)
    out_dir = Path(cache) / key
    lib = out_dir / LIBRARY
    if reusable(out_dir, lib):  # its size and SHA-256 as recorded in build.json
        return lib
    sdist = fetch_sdist(cache)
    Path(cache).mkdir(parents=True, exist_ok=True)
    work = scratch_dir(cache, f".{key}-")  # a killed build's folder goes next time
    t0 = time.perf_counter()
    print(
        f"build_fmu: compiling the FMU binary once for this toolchain (pythonfmu "
        f"{UPSTREAM_VERSION}'s C++ export library with {len(patches(root))} patches, "
        f"{Path(tools['cxx']).name} and CMake; {COMPILE_ESTIMATE}) into {out_dir}",
        flush=True,
    )
    try:
        tree = patched_tree(work / "src", root, sdist=sdist)
        # the library is written to <tree>/../resources/binaries/<platform>/ (upstream's
        # CMakeLists); paths of the build folder are mapped away (same bytes wherever built)
        flags = f"-ffile-prefix-map={work}=."
        cmd = [
            tools["cmake"],
            "-S",
            str(tree),
            "-B",
            str(work / "build"),
            "-DCMAKE_BUILD_TYPE=Release",
            f"-DCMAKE_CXX_COMPILER={tools['cxx']}",
            f"-DCMAKE_CXX_FLAGS={flags}",
            f"-DPython3_INCLUDE_DIR={tools['python_include']}",
        ]
        for step in (cmd, [tools["cmake"], "--build", str(work / "build"), "--config", "Release"]):
            r = run_tool(step, capture_output=True, text=True, timeout=1800)
            if r.returncode != 0:
                tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-30:])
                raise FmuBuildError(
                    f"building pythonfmu's export library failed "
                    f"({' '.join(step[:2])} ...):\n{tail}"
                )
            if not quiet:
                print(r.stdout, end="")
        built = work / "resources" / "binaries" / PLATFORM / LIBRARY
        if not built.is_file():
            raise FmuBuildError(f"the build of pythonfmu's export library gave no {built}")
        staged = work / "out"
        staged.mkdir()
        shutil.copyfile(built, staged / LIBRARY)
        (staged / "build.json").write_text(
            json.dumps(
                {
                    "pythonfmu": UPSTREAM_VERSION,
                    "sdist_sha256": UPSTREAM_SDIST_SHA256,
                    "patches": [p.name for p in patches(root)],
                    **{k: v for k, v in tools.items() if k != "python_include"},
                    "artefact": artefact_record(staged / LIBRARY),
                },
                indent=1,
            )
            + "\n"
        )
        try:
            os.replace(staged, out_dir)  # atomic: a concurrent build may have won the race
        except OSError:
            if cache_mismatch(lib) is not None:
                raise
        print(
            f"build_fmu: FMU binary compiled in {time.perf_counter() - t0:.0f} s "
            "(reused from now on)",
            flush=True,
        )
        return lib
    finally:
        shutil.rmtree(work, ignore_errors=True)


class ToolchainMissing(FmuBuildError):
    """No C++ compiler or no CMake: the patched bridge cannot be built here."""


_said_fallback: set[str] = set()


def bridge_binary(kind: str | None = None) -> Bridge:
    """The binary the FMUs get for the build option *kind* (None: ``default_bridge()``).

    "patched" without a compiler, CMake or patch tool, or offline with no cached sdist,
    prints one line and gives the stock binary."""
    kind = default_bridge() if kind is None else kind
    if kind not in BRIDGES:
        raise FmuBuildError(f"bridge {kind!r} is not one of {', '.join(BRIDGES)}")
    if kind == "stock":
        return Bridge("stock", stock_binary())
    try:
        return Bridge("patched", build_patched())
    except (ToolchainMissing, SourceUnavailable) as exc:
        if str(exc) not in _said_fallback:
            _said_fallback.add(str(exc))
            print(
                f"build_fmu: {exc}: the FMUs get pythonfmu's stock binary instead of the "
                'patched one (docs/fmi-build.md, "The FMU binary")',
                file=sys.stderr,
            )
        return Bridge("stock", stock_binary())


def bridge_of(fmu) -> str:
    """ "stock" if the FMU's linux64 binary is pythonfmu's prebuilt one, else "patched"."""
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zf:
        data = zf.read(f"binaries/{PLATFORM}/{fmu.stem}.so")
    return "stock" if data == stock_binary().read_bytes() else "patched"
