"""Compiled forms of the project's typed Python modules, built with Cython at build time.

The plant's step (``plant_model/fast.py``) is written once, in plain Python that runs as
it is.  Cython compiles that same file (pure-Python mode: the C types are in the
augmenting ``fast.pxd`` beside it) into an extension module on CPython's stable ABI
(Limited API 3.10: one binary for CPython 3.10 to 3.13), with ``-O2 -ffp-contract=off``
(no fused multiply-add: every operation rounds as Python's does, so the compiled step
gives the interpreted step's numbers to the last bit; tests/test_compiled_step_bits.py).

    plant_model/fast.py + fast.pxd  ->  plant_model/_fast_compiled.abi3.so
    emla_controller_fmu/drs_blf_law.py + .pxd
                                    ->  emla_controller_fmu/_drs_blf_law_compiled.abi3.so

    emla_controller_fmu/quintic_eval.py + .pxd
                                    ->  emla_controller_fmu/_quintic_eval_compiled.abi3.so
    fmu_src/hot_path.py + .pxd      ->  fmu_src/_hot_path_compiled.abi3.so

(the DRS-BLF law of one sample, ``drs_blf.law_module``'s guarded import, and the planner's
segment lookup and quintic evaluation, ``planner.evaluation_module``'s, and the adapters'
doStep bookkeeping and repeated-list fast paths, ``fmu_src.base.hot_path_module``'s, the
same way; every FMU carries the last)

``compiled_module()`` returns the binary, built once per set of inputs (source, .pxd,
Cython, the C compiler, the flags) into ``build/compiled/<key>/`` of a source checkout (or
the user's cache folder for an installed package) and reused after that.  The build puts
it into the plant FMU's ``resources/plant_model/`` (``fmu_resources``), where
``plant_model.step_choice.step_module`` imports it, and falls back to the interpreted file on
any ImportError.  Where Cython, a C compiler or Python's headers are missing, the build
says so in one line and the FMUs run the interpreted step (docs/fmi-build.md, "The
compiled step").  ``activate()`` makes the compiled step importable in this process (the
direct loop of the tuner).

The master's hot loop is the third module built here: ``cosim/engine/_hot_loop.py`` with its
``_hot_loop.pxd`` into ``cosim.engine._hot_loop_compiled``, by ``emla-cosim build`` or on the
first run that wants it (``cosim.engine.compiled_loop``; docs/cosim.md, "The compiled loop");
without a compiler the master says so in one line and runs its Python loop.

Cython is needed at build time only (the ``compiled`` extra); the FMUs and the plant run
without it.  Standard library only.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import shutil
import sys
import sysconfig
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

__all__ = [
    "CACHE",
    "COMPILED",
    "CompilerMissing",
    "activate",
    "build_compiled",
    "compiled_module",
    "compiler",
    "fmu_resources",
]


@dataclass(frozen=True)
class CompiledForm:
    """One module compiled from its typed Python source.

    package   the dotted package that holds ``<module>.py`` and ``<module>.pxd``
    module    the source module's name
    name      the compiled module's name (``<package>.<name>``)
    fallback  the one line said where it cannot be built (``{why}``: the reason)
    """

    package: str
    module: str
    name: str
    fallback: str


#: the compiled modules of the packages an FMU bundles (the plant's step, the DRS-BLF law,
#: the planner's evaluation).
#: A package above the build (the master's hot loop, ``cosim.engine.compiled_loop``) passes
#: its own :class:`CompiledForm` to :func:`compiled_module`: this package names none of it.
COMPILED = (
    CompiledForm(
        "plant_model",
        "fast",
        "_fast_compiled",
        "build_fmu: {why}: the plant runs its interpreted step instead of the "
        'compiled one (docs/fmi-build.md, "The compiled step")',
    ),
    CompiledForm(
        "emla_controller_fmu",
        "drs_blf_law",
        "_drs_blf_law_compiled",
        "build_fmu: {why}: the DRS-BLF controllers run their interpreted "
        'law instead of the compiled one (docs/controller.md, "The compiled law")',
    ),
    CompiledForm(
        "emla_controller_fmu",
        "quintic_eval",
        "_quintic_eval_compiled",
        "build_fmu: {why}: the planner runs its interpreted evaluation instead of the "
        'compiled one (docs/fmi-build.md, "The compiled step")',
    ),
    CompiledForm(
        "fmu_src",
        "hot_path",
        "_hot_path_compiled",
        "build_fmu: {why}: the FMU adapters run their interpreted hot path instead of the "
        'compiled one (docs/fmi-build.md, "The compiled hot path")',
    ),
)
#: the packages every FMU runs the compiled modules of (the adapters' hot path), whatever
#: its entry's ``compiled`` names
EVERY_FMU = ("fmu_src",)
#: the Limited API version the binaries are built for (CPython 3.10 and later load them)
LIMITED_API = "0x030A0000"
CFLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
#: Cython's compiler directives.  SPEED: ``binding=False`` makes the extension types'
#: methods plain method descriptors instead of Cython function objects: on the Limited
#: API (no vectorcall before 3.12) a call of a Cython function object packs its
#: arguments into a tuple and slices ``self`` off into a second one, a method
#: descriptor packs them once (docs/benchmarks.md, "Methods as method descriptors")
DIRECTIVES = ("binding=False",)
#: where built binaries are kept (as ``fmu_build.bridge.CACHE``)
CACHE = (
    REPO / "build" / "compiled"
    if (REPO / "pyproject.toml").is_file()
    else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    / "emla-cosim"
    / "compiled"
)
SUFFIX = ".abi3.so"


class CompilerMissing(FmuBuildError):
    """No Cython, no C compiler or no Python headers: the compiled step cannot be built."""


def compiler() -> tuple[dict, str | None]:
    """({"cython": version, "cc": path, ...}, None), or ({}, why not) in one line.

    The C compiler: ``$CC``, else cc, gcc or clang on PATH."""
    try:
        import Cython  # an optional build tool: its absence is the answer
    except ImportError:
        return {}, "no Cython (pip install 'emla-cosim[compiled]', or pip install cython)"
    cc, cc_names = find_tool("CC", ("cc", "gcc", "clang"))
    if cc is None:
        return {}, f"no C compiler found ({', '.join(cc_names)})"
    cc_v = tool_version([cc, "--version"])
    if cc_v is None:
        return {}, f"{cc} --version failed"
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        return {}, (
            f"no Python.h in {include} (the Python development headers, e.g. "
            f"apt-get install python3-dev)"
        )
    return {
        "cython": Cython.__version__,
        "cc": cc,
        "cc_version": cc_v,
        "python_include": include,
    }, None


def _sources(package: str, module: str) -> tuple[Path, Path]:
    root = REPO.joinpath(*package.split("."))
    return root / f"{module}.py", root / f"{module}.pxd"


def _inputs_key(tools: dict, package: str, module: str, name: str) -> str:
    h = hashlib.sha256()
    for p in _sources(package, module):
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    for key in ("cython", "cc", "cc_version"):
        h.update(f"{key}={tools[key]}\0".encode())
    h.update(f"{package}.{name}\0{LIMITED_API}\0{' '.join(CFLAGS)}\0".encode())
    h.update(f"{' '.join(DIRECTIVES)}\0".encode())
    return h.hexdigest()[:16]


def build_compiled(
    package: str = "plant_model",
    module: str = "fast",
    name: str = "_fast_compiled",
    cache: Path = CACHE,
) -> Path:
    """``package/module.py`` compiled into ``<cache>/<key>/<name>.abi3.so``: from the
    cache, or built now.  Raises CompilerMissing when a tool is missing, FmuBuildError
    (with the compiler's output) when the build fails."""
    tools, missing = compiler()
    if missing:
        raise CompilerMissing(missing)
    source, pxd = _sources(package, module)
    if not (source.is_file() and pxd.is_file()):
        raise FmuBuildError(f"the compiled step's source {source} or {pxd} is missing")
    key = _inputs_key(tools, package, module, name)
    out_dir = Path(cache) / key
    lib = out_dir / f"{name}{SUFFIX}"
    if reusable(out_dir, lib):  # its size and SHA-256 as recorded in build.json
        return lib
    Path(cache).mkdir(parents=True, exist_ok=True)
    work = scratch_dir(cache, f".{key}-")  # a killed build's folder goes next time
    try:
        # the module's own name: Cython takes it from the file, the package from its
        # __init__.py; the .pxd is found beside the .py under the same name
        pkg = work / "src"
        for part in package.split("."):
            pkg = pkg / part
            pkg.mkdir(parents=True)
            (pkg / "__init__.py").write_text("")
        # the compiled module carries the hash of its source, which the plant checks
        # against the interpreted file it runs beside (plant_model.step_choice.step_module)
        text = source.read_bytes()
        (pkg / f"{name}.py").write_bytes(
            text + f'\nSOURCE_SHA256 = "{hashlib.sha256(text).hexdigest()}"\n'.encode()
        )
        shutil.copyfile(pxd, pkg / f"{name}.pxd")
        c_file = work / f"{name}.c"
        steps = [
            [
                *(sys.executable, "-m", "cython", "-3"),
                *(a for d in DIRECTIVES for a in ("-X", d)),
                *(str(pkg / f"{name}.py"), "-o", str(c_file)),
            ],
            [
                tools["cc"],
                *CFLAGS,
                f"-DPy_LIMITED_API={LIMITED_API}",
                "-DCYTHON_LIMITED_API=1",
                f"-I{tools['python_include']}",
                f"-ffile-prefix-map={work}=.",
                str(c_file),
                "-o",
                str(work / lib.name),
                "-lm",
            ],
        ]
        for step in steps:
            r = run_tool(step, capture_output=True, text=True, timeout=600, cwd=work)
            if r.returncode != 0:
                tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-30:])
                raise FmuBuildError(
                    f"compiling {source.name} failed ({Path(step[0]).name} ...):\n{tail}"
                )
        staged = work / "out"
        staged.mkdir()
        shutil.copyfile(work / lib.name, staged / lib.name)
        (staged / "build.json").write_text(
            json.dumps(
                {
                    "module": f"{package}.{name}",
                    "source": f"{package.replace('.', '/')}/{module}.py",
                    "limited_api": LIMITED_API,
                    "cflags": list(CFLAGS),
                    "directives": list(DIRECTIVES),
                    **{k: v for k, v in tools.items() if k != "python_include"},
                    "artefact": artefact_record(staged / lib.name),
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
        return lib
    finally:
        shutil.rmtree(work, ignore_errors=True)


_said_fallback: set[str] = set()


def _forms(package: str) -> list[CompiledForm]:
    """The forms :data:`COMPILED` names by *package*: a package (all of its forms) or one
    compiled module's dotted name (``emla_controller_fmu._quintic_eval_compiled``)."""
    return [f for f in COMPILED if package in (f.package, f"{f.package}.{f.name}")]


def compiled_module(package: str | CompiledForm = "plant_model") -> Path | None:
    """The compiled module of *package* (one of :data:`COMPILED`'s, by its dotted name, or
    the first of a package's; or a caller's own :class:`CompiledForm`); None: it has none,
    or it cannot be built here, which is said once, in one line, on stderr."""
    if isinstance(package, CompiledForm):
        form: CompiledForm | None = package
    else:
        form = next(iter(_forms(package)), None)
    if form is None:
        return None
    try:
        return build_compiled(form.package, form.module, form.name)
    except CompilerMissing as exc:
        said = form.fallback.format(why=exc)
        if said not in _said_fallback:
            _said_fallback.add(said)
            print(said, file=sys.stderr)
        return None


def fmu_resources(package_dirs, only=None) -> dict[str, bytes]:
    """{member name: bytes} of the compiled modules of the packages an FMU bundles
    (``resources/<package>/<name>.abi3.so``), of those *only* names (packages or compiled
    modules' dotted names, ``emla_spec.registry.FmuEntry.compiled``; None: all): only bytes
    that match their build record (FmuBuildError naming the file otherwise)."""
    out = {}
    for p in package_dirs:
        package = Path(p).name
        for form in _forms(package):
            if (
                only is not None
                and package not in EVERY_FMU
                and not {package, f"{package}.{form.name}"} & set(only)
            ):
                continue
            lib = compiled_module(f"{form.package}.{form.name}")
            if lib is not None:
                out[f"resources/{package}/{lib.name}"] = verified_bytes(lib)
    return out


def activate(package: str = "plant_model") -> bool:
    """Make the compiled modules of *package* importable in this process (their cache
    folders on the package's ``__path__``); True if there is one.  The plants built after
    this run the compiled step (``plant_model.step_choice.step_module``), the controllers
    and planners the compiled law and evaluation."""
    found = False
    for form in _forms(package):
        lib = compiled_module(f"{form.package}.{form.name}")
        if lib is None:
            continue
        found = True
        pkg = importlib.import_module(form.package)
        folder = str(lib.parent)
        if folder not in list(pkg.__path__):
            pkg.__path__.append(folder)
    return found
