"""pythonfmu's export library, the native FMI bridge every FMU ships, built from its source.

Every FMU built with pythonfmu carries ``binaries/<platform>/<model>.so``, a copy of
pythonfmu's C++ export library (``libpythonfmu-export``), which turns FMI calls into calls
of the slave's Python methods.  The build replaces pythonfmu 0.7.0's prebuilt binary with
one compiled here from pythonfmu's published source and a small series of patches
(docs/fmi-build.md, "The FMU binary"):

    pythonfmu_export/upstream/   the export library of the pythonfmu 0.6.9 sdist (MIT
                                 licence, ``LICENSE``), unchanged (``UPSTREAM.sha256``)
    pythonfmu_export/patches/    the patches, applied in name order (``git format-patch``
                                 files, each one a change that could go upstream)

``bridge_binary("patched")`` returns the patched library, built with CMake and the system
C++ compiler once per set of inputs (sources, patches, compiler, CMake, the Python headers)
into ``build/bridge/<key>/`` and reused after that.  Where no C++ compiler or no CMake is
found the build says so in one line and uses pythonfmu's stock binary instead; the stock
binary can also be chosen (``--bridge stock``, ``EMLA_COSIM_BRIDGE=stock``) to compare.

Standard library only.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .specs import REPO, FmuBuildError

__all__ = [
    "BRIDGES", "BRIDGE_ENV", "Bridge", "PatchError", "SOURCE", "UPSTREAM_VERSION",
    "apply_patch", "bridge_binary", "bridge_of", "build_patched", "check_upstream",
    "default_bridge", "is_stock_library",
    "patched_tree", "stock_binary", "toolchain",
]

#: the pythonfmu release whose export-library source is vendored (the last sdist with it:
#: 0.7.0's has the Python side and prebuilt binaries only); its sdist on PyPI has this
#: SHA-256 (``pip download --no-deps --no-binary :all: pythonfmu==0.6.9``)
UPSTREAM_VERSION = "0.6.9"
UPSTREAM_SDIST_SHA256 = "13eab981d3c86704ab19b35ebcee9347b2dcc378bbe8d0b43c9ae1fe35bc9fa7"
SOURCE = Path(__file__).resolve().parent / "pythonfmu_export"
#: the choices of the build option; "patched" is the default
BRIDGES = ("patched", "stock")
BRIDGE_ENV = "EMLA_COSIM_BRIDGE"
#: where built binaries are kept: build/bridge of a source checkout; for an installed
#: package (its folder may be read-only or shared) the user's cache folder
CACHE = (REPO / "build" / "bridge" if (REPO / "pyproject.toml").is_file() else
         Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "emla-cosim"
         / "bridge")
#: the binary's name in pythonfmu's resources and the platform folder of an FMU
LIBRARY = "libpythonfmu-export.so"
PLATFORM = "linux64"


class PatchError(FmuBuildError):
    """A patch of the series does not apply to the vendored source."""


@dataclass(frozen=True)
class Bridge:
    """The binary an FMU gets: ``kind`` "patched" or "stock", and where it is."""

    kind: str
    path: Path


def default_bridge() -> str:
    """The bridge the build uses: ``$EMLA_COSIM_BRIDGE`` or "patched"."""
    kind = os.environ.get(BRIDGE_ENV, "patched").strip() or "patched"
    if kind not in BRIDGES:
        raise FmuBuildError(f"{BRIDGE_ENV}={kind!r} is not one of {', '.join(BRIDGES)}")
    return kind


def stock_binary() -> Path:
    """pythonfmu's prebuilt export library (what its builder copies into every FMU)."""
    import pythonfmu

    path = Path(pythonfmu.__file__).parent / "resources" / "binaries" / PLATFORM / LIBRARY
    if not path.is_file():
        raise FmuBuildError(f"pythonfmu's binary {path} is missing (pythonfmu imported from "
                            "a loaded FMU's temporary copy? build before loading FMUs)")
    return path


# --- the vendored source and its patches ------------------------------------------------
def check_upstream(root: Path = SOURCE) -> list[str]:
    """Differences between ``upstream/`` and ``UPSTREAM.sha256`` (``[]``: unchanged)."""
    problems = []
    listed = {}
    for line in (root / "UPSTREAM.sha256").read_text().splitlines():
        digest, name = line.split(None, 1)
        listed[name.removeprefix("./")] = digest
    tree = root / "upstream"
    present = {p.relative_to(tree).as_posix() for p in tree.rglob("*") if p.is_file()}
    for name in sorted(set(listed) | present):
        if name not in present:
            problems.append(f"{name} is missing")
        elif name not in listed:
            problems.append(f"{name} is not part of pythonfmu {UPSTREAM_VERSION}")
        elif hashlib.sha256((tree / name).read_bytes()).hexdigest() != listed[name]:
            problems.append(f"{name} differs from pythonfmu {UPSTREAM_VERSION}")
    return problems


_HUNK = re.compile(r"^@@ -(\d+)(?:,(\d+))? \+(\d+)(?:,(\d+))? @@")


def _file_diffs(text: str):
    """(old path or None, new path or None, [hunks]) per file of a unified diff; a hunk is
    (old start, [(tag, line)]) with tag " ", "-" or "+"."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        if not lines[i].startswith("--- ") or i + 1 >= len(lines) \
                or not lines[i + 1].startswith("+++ "):
            i += 1
            continue
        old = lines[i][4:].split("\t")[0]
        new = lines[i + 1][4:].split("\t")[0]
        i += 2
        hunks = []
        while i < len(lines) and (m := _HUNK.match(lines[i])):
            n_old = int(m.group(2) or 1)
            n_new = int(m.group(4) or 1)
            i += 1
            body = []
            while n_old > 0 or n_new > 0:
                if i >= len(lines):
                    raise PatchError(f"hunk of {new} ends early")
                line = lines[i]
                tag, rest = (line[:1] or " "), line[1:]
                if line.startswith("\\"):  # "\ No newline at end of file"
                    i += 1
                    continue
                if tag not in " -+":
                    raise PatchError(f"bad line in a hunk of {new}: {line!r}")
                body.append((tag, rest))
                n_old -= tag in " -"
                n_new -= tag in " +"
                i += 1
            hunks.append((int(m.group(1)), body))
        yield _strip(old), _strip(new), hunks


def _strip(path: str) -> str | None:
    """``a/src/x.cpp`` -> ``src/x.cpp``; ``/dev/null`` -> None."""
    return None if path == "/dev/null" else path.split("/", 1)[1]


def apply_patch(text: str, root: Path, name: str = "patch") -> list[str]:
    """Apply the unified diff *text* (``git format-patch`` output) to the tree *root*,
    strictly: every hunk's context must match at its line (no fuzz, no offset), else
    PatchError naming the patch, the file and the hunk.  Returns the files touched."""
    touched = []
    for old, new, hunks in _file_diffs(text):
        target = root / (new or old)
        if old is None:
            src: list[str] = []
        else:
            path = root / old
            if not path.is_file():
                raise PatchError(f"{name}: {old} does not exist in the source")
            src = path.read_text().split("\n")
        out: list[str] = []
        pos = 0  # index into src
        for k, (start, body) in enumerate(hunks, 1):
            begin = max(start - 1, 0) if any(t in " -" for t, _ in body) else start
            if begin < pos:
                raise PatchError(f"{name}: hunk {k} of {new or old} overlaps the one before")
            out.extend(src[pos:begin])
            pos = begin
            for tag, line in body:
                if tag in " -":
                    if pos >= len(src) or src[pos] != line:
                        got = src[pos] if pos < len(src) else "<end of file>"
                        raise PatchError(f"{name}: hunk {k} of {new or old} does not apply "
                                         f"at line {pos + 1}: expected {line!r}, found {got!r}")
                    pos += 1
                if tag in " +":
                    out.append(line)
        out.extend(src[pos:])
        if old is None:  # a new file: its lines, each ended by a newline
            out.append("")
        if new is None:
            (root / old).unlink()
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text("\n".join(out))
        touched.append(new or old)
    if not touched:
        raise PatchError(f"{name}: no file diff in it")
    return touched


def patches(root: Path = SOURCE) -> list[Path]:
    return sorted((root / "patches").glob("*.patch"))


def patched_tree(dest: Path, root: Path = SOURCE, upto: int | None = None) -> Path:
    """Copy ``upstream/`` to *dest* and apply the patches (the first *upto* of them)."""
    problems = check_upstream(root)
    if problems:
        raise FmuBuildError(f"the vendored pythonfmu source in {root / 'upstream'} was "
                            "changed (changes belong in patches/): " + "; ".join(problems))
    shutil.copytree(root / "upstream", dest)
    for patch in patches(root)[:upto]:
        apply_patch(patch.read_text(), dest, patch.name)
    return dest


# --- the toolchain and the build ----------------------------------------------------------
def _first_line(cmd: list[str]) -> str | None:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    return (r.stdout or r.stderr).strip().splitlines()[0] if r.returncode == 0 else None


def toolchain() -> tuple[dict, str | None]:
    """({"cmake": path, "cxx": path, ...versions}, None), or ({}, why not) in one line.

    CMake: on PATH, or the ``cmake`` package from PyPI beside this interpreter.  The C++
    compiler: ``$CXX``, else c++, g++ or clang++ on PATH."""
    cmake = shutil.which("cmake") or shutil.which("cmake", path=str(Path(sys.executable).parent))
    cxx_names = [os.environ["CXX"]] if os.environ.get("CXX") else ["c++", "g++", "clang++"]
    cxx = next((p for p in map(shutil.which, cxx_names) if p), None)
    if cxx is None:
        return {}, f"no C++ compiler found ({', '.join(cxx_names)})"
    if cmake is None:
        return {}, "no cmake found (apt-get install cmake, or pip install cmake)"
    cmake_v = _first_line([cmake, "--version"])
    cxx_v = _first_line([cxx, "--version"])
    if cmake_v is None:
        return {}, f"{cmake} --version failed"
    if cxx_v is None:
        return {}, f"{cxx} --version failed"
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        return {}, (f"no Python.h in {include} (the Python development headers, e.g. "
                    f"apt-get install python3-dev)")
    version = sysconfig.get_config_var("py_version") or platform.python_version()
    return {"cmake": cmake, "cmake_version": cmake_v, "cxx": cxx, "cxx_version": cxx_v,
            "python_include": include, "python_version": version}, None


def _inputs_key(tools: dict, root: Path) -> str:
    h = hashlib.sha256()
    files = sorted(p for p in (root / "upstream").rglob("*") if p.is_file()) + patches(root)
    for p in files:
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    for key in ("cmake_version", "cxx", "cxx_version", "python_include", "python_version"):
        h.update(f"{key}={tools[key]}\0".encode())
    return h.hexdigest()[:16]


def build_patched(cache: Path = CACHE, root: Path = SOURCE, quiet: bool = True) -> Path:
    """The patched export library: from the cache, or built now.  Raises FmuBuildError
    (with the compiler's output) when the build fails, ToolchainMissing when no compiler
    or CMake is there."""
    tools, missing = toolchain()
    if missing:
        raise ToolchainMissing(missing)
    key = _inputs_key(tools, root)
    out_dir = Path(cache) / key
    lib = out_dir / LIBRARY
    if lib.is_file():
        return lib
    Path(cache).mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=cache))
    try:
        tree = patched_tree(work / "src", root)
        # the library is written to <tree>/../resources/binaries/<platform>/ (upstream's
        # CMakeLists); paths of the build folder are mapped away (same bytes wherever built)
        flags = f"-ffile-prefix-map={work}=."
        cmd = [tools["cmake"], "-S", str(tree), "-B", str(work / "build"),
               "-DCMAKE_BUILD_TYPE=Release", f"-DCMAKE_CXX_COMPILER={tools['cxx']}",
               f"-DCMAKE_CXX_FLAGS={flags}",
               f"-DPython3_INCLUDE_DIR={tools['python_include']}"]
        for step in (cmd, [tools["cmake"], "--build", str(work / "build"),
                           "--config", "Release"]):
            r = subprocess.run(step, capture_output=True, text=True, timeout=1800)
            if r.returncode != 0:
                tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-30:])
                raise FmuBuildError(f"building pythonfmu's export library failed "
                                    f"({' '.join(step[:2])} ...):\n{tail}")
            if not quiet:
                print(r.stdout, end="")
        built = work / "resources" / "binaries" / PLATFORM / LIBRARY
        if not built.is_file():
            raise FmuBuildError(f"the build of pythonfmu's export library gave no {built}")
        staged = work / "out"
        staged.mkdir()
        shutil.copyfile(built, staged / LIBRARY)
        (staged / "build.json").write_text(json.dumps(
            {"pythonfmu": UPSTREAM_VERSION, "patches": [p.name for p in patches(root)],
             **{k: v for k, v in tools.items() if k != "python_include"}}, indent=1) + "\n")
        try:
            os.replace(staged, out_dir)  # atomic: a concurrent build may have won the race
        except OSError:
            if not lib.is_file():
                raise
        return lib
    finally:
        shutil.rmtree(work, ignore_errors=True)


class ToolchainMissing(FmuBuildError):
    """No C++ compiler or no CMake: the patched bridge cannot be built here."""


_said_fallback: set[str] = set()


def bridge_binary(kind: str | None = None) -> Bridge:
    """The binary the FMUs get for the build option *kind* (None: ``default_bridge()``).

    "patched" without a compiler or CMake prints one line and gives the stock binary."""
    kind = default_bridge() if kind is None else kind
    if kind not in BRIDGES:
        raise FmuBuildError(f"bridge {kind!r} is not one of {', '.join(BRIDGES)}")
    if kind == "stock":
        return Bridge("stock", stock_binary())
    try:
        return Bridge("patched", build_patched())
    except ToolchainMissing as exc:
        if str(exc) not in _said_fallback:
            _said_fallback.add(str(exc))
            print(f"build_fmu: {exc}: the FMUs get pythonfmu's stock binary instead of the "
                  "patched one (docs/fmi-build.md, \"The FMU binary\")", file=sys.stderr)
        return Bridge("stock", stock_binary())


def bridge_of(fmu) -> str:
    """"stock" if the FMU's linux64 binary is pythonfmu's prebuilt one, else "patched"."""
    import zipfile

    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zf:
        data = zf.read(f"binaries/{PLATFORM}/{fmu.stem}.so")
    return "stock" if data == stock_binary().read_bytes() else "patched"


_STOCK_DIGEST: list[str] = []


def _installed_stock_binary() -> Path:
    """``stock_binary()`` found through the installed distribution's metadata, not through
    ``import pythonfmu``: once a pythonfmu FMU is loaded, ``pythonfmu`` may resolve to the
    FMU's own copy (in its resources), which has no binary."""
    from importlib import metadata

    try:
        dist = metadata.distribution("pythonfmu")
        path = Path(dist.locate_file(f"pythonfmu/resources/binaries/{PLATFORM}/{LIBRARY}"))
    except (metadata.PackageNotFoundError, TypeError):
        return stock_binary()
    return path if path.is_file() else stock_binary()


def is_stock_library(path) -> bool:
    """True if the FMU library at *path* is pythonfmu's stock binary, or if that cannot be
    told (no such file): its exit teardown may abort the process (docs/fmus/README.md,
    "Several pythonfmu FMUs in one process"), and it decodes only %20 of the resource URI
    (``cosim.hostcheck.path_problem``)."""
    try:
        data = Path(path).read_bytes()
        if not _STOCK_DIGEST:
            stock = _installed_stock_binary().read_bytes()
            _STOCK_DIGEST.append(hashlib.sha256(stock).hexdigest())
    except (OSError, TypeError, FmuBuildError):
        return True
    return hashlib.sha256(data).hexdigest() == _STOCK_DIGEST[0]
