"""pythonfmu3's export library, the FMI 3.0 binary every FMI 3.0 FMU ships, built from its
source with the project's patches, as the FMI 2.0 binary is (``fmu_build.bridge``;
docs/fmi3.md, "The FMI 3.0 binary"):

    pythonfmu3 0.3.4's sdist      fetched from PyPI with pip into ``<cache>/sdist/`` once,
                                  checked against ``pythonfmu3_export/UPSTREAM.sha256``; its
                                  ``pythonfmu3/pythonfmu-export/`` folder is the source
    pythonfmu3_export/patches/    the project's patches (exit abort, resource path, start
                                  time, refusals, libpython), applied in name order with
                                  ``git apply``
                                  (or GNU ``patch``, no fuzz)

``fmi3_binary("patched")`` returns the patched library, built with CMake and the system
C++ compiler once per set of inputs into ``<cache>/fmi3-<key>/`` and reused after that;
where no compiler, CMake or patch tool is found, or the sdist is neither cached nor
fetchable, the build says so in one line and uses pythonfmu3's prebuilt binary.
``fmi3_binary("stock")`` is pythonfmu3's binary.  Standard library only.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .bridge import (
    BRIDGES,
    CACHE,
    LIBRARY,
    Bridge,
    PatchError,
    SourceUnavailable,
    ToolchainMissing,
    _extract_export,
    apply_patches,
    default_bridge,
    patches,
    toolchain,
)
from .scratch import artefact_record, cache_mismatch, reusable, run_tool, scratch_dir
from .specs import FmuBuildError

__all__ = ["SOURCE3", "UPSTREAM3_VERSION", "build_patched3", "fetch_sdist3", "fmi3_binary"]

UPSTREAM3_VERSION = "0.3.4"
SOURCE3 = Path(__file__).resolve().parent / "pythonfmu3_export"
PLATFORM3 = "x86_64-linux"


def _recorded() -> tuple[str, str]:
    digest, name = (SOURCE3 / "UPSTREAM.sha256").read_text().split()
    return name.lstrip("*"), digest


SDIST3_NAME, SDIST3_SHA256 = _recorded()
SDIST3_EXPORT = f"pythonfmu3-{UPSTREAM3_VERSION}/pythonfmu3/pythonfmu-export/"
SDIST3_LICENSE = f"pythonfmu3-{UPSTREAM3_VERSION}/LICENSE"


def check_sdist3(path: Path) -> None:
    """FmuBuildError unless *path* has the SHA-256 recorded in UPSTREAM.sha256."""
    got = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    if got != SDIST3_SHA256:
        raise FmuBuildError(
            f"{path} has SHA-256 {got}, not the {SDIST3_SHA256} of pythonfmu3 "
            f"{UPSTREAM3_VERSION}'s sdist recorded in {SOURCE3 / 'UPSTREAM.sha256'}; "
            "delete it to fetch it again"
        )


def fetch_sdist3(cache: Path | None = None) -> Path:
    """pythonfmu3's sdist in ``<cache>/sdist/``: the cached file, or fetched now with pip
    (``--require-hashes``, so that pip checks it before it unpacks anything); its SHA-256
    checked either way."""
    folder = Path(cache or CACHE) / "sdist"
    path = folder / SDIST3_NAME
    if path.is_file():
        check_sdist3(path)
        return path
    folder.mkdir(parents=True, exist_ok=True)
    print(
        f"build_fmu: fetching pythonfmu3 {UPSTREAM3_VERSION}'s source (sdist, "
        f"{SDIST3_SHA256[:12]}...) with pip into {folder}",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix=".sdist3-", dir=folder) as tmp:
        req = Path(tmp) / "requirements.txt"
        req.write_text(f"pythonfmu3=={UPSTREAM3_VERSION} --hash=sha256:{SDIST3_SHA256}\n")
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", ":all:"]
        cmd += ["--require-hashes", "-r", str(req), "-d", str(Path(tmp) / "out")]
        cmd += ["--disable-pip-version-check", "--no-input", "--retries", "2", "-q"]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        except (OSError, subprocess.SubprocessError) as exc:
            raise SourceUnavailable(f"pip download of pythonfmu3 failed ({exc})") from exc
        got = Path(tmp) / "out" / SDIST3_NAME
        if r.returncode != 0 or not got.is_file():
            lines = [ln.strip() for ln in (r.stderr + r.stdout).splitlines() if ln.strip()]
            why = next((ln for ln in reversed(lines) if ln.startswith("ERROR")), None)
            raise SourceUnavailable(
                f"pythonfmu3 {UPSTREAM3_VERSION}'s source is not in {folder} and pip "
                f"cannot fetch it ({why or f'exit status {r.returncode}'})"
            )
        check_sdist3(got)
        os.replace(got, path)
    return path


def patched_tree3(dest: Path, sdist: Path | None = None) -> Path:
    """pythonfmu3's export library extracted to *dest* with the patches applied."""
    sdist = fetch_sdist3() if sdist is None else Path(sdist)
    check_sdist3(sdist)
    _extract_export(sdist, Path(dest), SDIST3_EXPORT, SDIST3_LICENSE)
    try:
        apply_patches(Path(dest), SOURCE3)
    except PatchError as exc:  # (its message names pythonfmu's release)
        raise PatchError(
            str(exc).split(" does not apply")[0]
            + f" does not apply to pythonfmu3 {UPSTREAM3_VERSION}'s source"
            + str(exc).split("'s source", 1)[-1]
        ) from None
    return Path(dest)


def _key(tools: dict) -> str:
    h = hashlib.sha256(f"sdist={SDIST3_NAME}:{SDIST3_SHA256}\0".encode())
    for p in patches(SOURCE3):
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    for key in ("cmake_version", "cxx", "cxx_version", "python_include", "python_version"):
        h.update(f"{key}={tools[key]}\0".encode())
    return "fmi3-" + h.hexdigest()[:16]


def build_patched3(cache: Path = CACHE) -> Path:
    """The patched FMI 3.0 library: from the cache, or built now (ToolchainMissing,
    SourceUnavailable or FmuBuildError as ``fmu_build.bridge.build_patched``)."""
    tools, missing = toolchain()
    if missing:
        raise ToolchainMissing(missing)
    key = _key(tools)
    out_dir = Path(cache) / key
    lib = out_dir / LIBRARY
    if reusable(out_dir, lib):
        return lib
    sdist = fetch_sdist3(cache)
    work = scratch_dir(cache, f".{key}-")
    t0 = time.perf_counter()
    print(
        f"build_fmu: compiling the FMI 3.0 binary once for this toolchain (pythonfmu3 "
        f"{UPSTREAM3_VERSION}'s export library with {len(patches(SOURCE3))} patches; about "
        f"15-30 s on 2 cores) into {out_dir}",
        flush=True,
    )
    try:
        tree = patched_tree3(work / "src", sdist)
        cmd = [tools["cmake"], "-S", str(tree), "-B", str(work / "build")]
        cmd += ["-DCMAKE_BUILD_TYPE=Release", f"-DCMAKE_CXX_COMPILER={tools['cxx']}"]
        cmd += [f"-DCMAKE_CXX_FLAGS=-ffile-prefix-map={work}=."]
        cmd += [f"-DPython3_INCLUDE_DIR={tools['python_include']}"]
        for step in (cmd, [tools["cmake"], "--build", str(work / "build"), "--config", "Release"]):
            r = run_tool(step, capture_output=True, text=True, timeout=1800)
            if r.returncode != 0:
                tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-30:])
                raise FmuBuildError(f"building pythonfmu3's export library failed:\n{tail}")
        built = work / "resources" / "binaries" / PLATFORM3 / LIBRARY
        if not built.is_file():
            raise FmuBuildError(f"the build of pythonfmu3's export library gave no {built}")
        staged = work / "out"
        staged.mkdir()
        shutil.copyfile(built, staged / LIBRARY)
        record = {
            "pythonfmu3": UPSTREAM3_VERSION,
            "sdist_sha256": SDIST3_SHA256,
            "patches": [p.name for p in patches(SOURCE3)],
            **{k: v for k, v in tools.items() if k != "python_include"},
            "artefact": artefact_record(staged / LIBRARY),
        }
        (staged / "build.json").write_text(json.dumps(record, indent=1) + "\n")
        try:
            os.replace(staged, out_dir)  # atomic: a concurrent build may have won the race
        except OSError:
            if cache_mismatch(lib) is not None:
                raise
        print(f"build_fmu: FMI 3.0 binary compiled in {time.perf_counter() - t0:.0f} s", flush=True)
        return lib
    finally:
        shutil.rmtree(work, ignore_errors=True)


def stock_binary3() -> Path:
    """pythonfmu3's prebuilt export library (what its builder copies into every FMU)."""
    try:
        import pythonfmu3
    except ImportError as exc:
        raise FmuBuildError(
            f"the FMI 3.0 build needs pythonfmu3 (pip install 'emla-cosim[fmi3]'): {exc}"
        ) from None
    path = Path(pythonfmu3.__file__).parent / "resources" / "binaries" / PLATFORM3 / LIBRARY
    if not path.is_file():
        raise FmuBuildError(f"pythonfmu3's binary {path} is missing")
    return path


_said: set[str] = set()


def fmi3_binary(kind: str | None = None) -> Bridge:
    """The x86_64-linux binary the FMI 3.0 FMUs get for the build option *kind* ("patched"
    or "stock"; None: ``fmu_build.bridge.default_bridge()``)."""
    kind = default_bridge() if kind is None else kind
    if kind not in BRIDGES:
        raise FmuBuildError(f"bridge {kind!r} is not one of {', '.join(BRIDGES)}")
    if kind == "stock":
        return Bridge("stock", stock_binary3())
    try:
        return Bridge("patched", build_patched3())
    except (ToolchainMissing, SourceUnavailable) as exc:
        if str(exc) not in _said:
            _said.add(str(exc))
            print(
                f"build_fmu: {exc}: the FMI 3.0 FMUs get pythonfmu3's prebuilt binary "
                'instead of the patched one (docs/fmi3.md, "The FMI 3.0 binary")',
                file=sys.stderr,
            )
        return Bridge("stock", stock_binary3())
