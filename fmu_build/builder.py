"""Building an FMU with pythonfmu: the slave script, its variable table and the bundled
packages in, a post-processed and validated ``<Model>.fmu`` out."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import shutil
import sys
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from fmu_src.vartable import Var, check_table

from .bridge import PLATFORM, bridge_binary
from .compiled import activate, fmu_resources
from .documentation import render_index
from .model_description import postprocess_model_description, rewrite_model_description
from .scratch import scratch_dir
from .specs import ALWAYS_BUNDLED, DEFAULT_CAPABILITIES, REPO, FmuBuildError, FmuSpec
from .validation import missing_binary, validate

#: FMI 3.0-only members of fmu_src: left out of the FMI 2.0 FMUs (their bytes stay as
#: they were; fmu_build.builder3)
FMI3_ONLY = ("resources/fmu_src/fmi3.py",)


def load_table(script: Path, attr: str = "TABLE") -> tuple[Var, ...] | None:
    """Import *script* (under a private module name) and return its ``attr``.

    The script's folder is importable while it runs, as ``resources/`` is in the FMU.  The
    adapters' compiled hot path is made importable first (``compiled.activate``): the
    script imports ``fmu_src.base``, which chooses its hot path once per process, and a
    process that builds and then runs the FMUs (``emla-cosim run`` on a fresh checkout)
    would otherwise run them all interpreted.
    """
    activate("fmu_src")
    name = f"_build_fmu_{script.stem}"
    spec = importlib.util.spec_from_file_location(name, script)
    assert spec is not None and spec.loader is not None  # a .py file: the source loader
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(script.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(script.parent))
    table = getattr(module, attr, None)
    return None if table is None else check_table(table)


def build_fmu(
    script,
    dest_dir,
    project_files: Iterable = (),
    table: Sequence[Var] | str | None = None,
    capabilities: Mapping[str, bool] | None = None,
    default_experiment: Mapping[str, float] | None = None,
    bridge: str | None = None,
    compiled: Iterable[str] | None = None,
) -> Path:
    """Build *script* into ``dest_dir/<ClassName>.fmu`` and return its path.

    project_files: extra files/package dirs for resources/ (``fmu_src`` is always
    bundled).  table: the Var table, or the name of the table in the script module
    (``None`` -> ``"TABLE"`` if the script defines it).  bridge: the FMU binary,
    "patched" (pythonfmu's export library built from source with the project's patches)
    or "stock" (pythonfmu's prebuilt one); None: ``fmu_build.bridge.default_bridge()``.
    Raises FmuBuildError, also when ``dest_dir`` holds an FMU of that name this build did
    not write (``check_replaceable``).  compiled: the bundled packages whose compiled
    modules (``fmu_build.compiled``) go into resources/, or single compiled modules by their
    dotted names (``emla_controller_fmu._quintic_eval_compiled``; None: every bundled
    package's).
    """
    script = Path(script).resolve()
    final_dir = Path(dest_dir)
    final_dir.mkdir(parents=True, exist_ok=True)
    # built in a private folder beside the destination, checked, then renamed into place:
    # a concurrent reader never sees a half-written FMU, a user's own file is not touched
    work = scratch_dir(final_dir, ".build_")  # a killed build's folder goes next time
    try:
        return _build_into(
            script,
            work,
            final_dir,
            project_files,
            table,
            capabilities,
            default_experiment,
            bridge,
            compiled,
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _build_into(
    script,
    dest_dir,
    final_dir,
    project_files,
    table,
    capabilities,
    default_experiment,
    bridge,
    compiled,
) -> Path:
    from pythonfmu.builder import FmuBuilder  # slow import, only when used (stdlib-only at import)

    if table is None or isinstance(table, str):
        table = load_table(script, table or "TABLE")
    else:
        table = check_table(table)

    files = [REPO / p for p in ALWAYS_BUNDLED]
    for p in project_files:
        p = Path(p)
        p = p if p.is_absolute() else REPO / p
        if not p.exists():
            raise FmuBuildError(f"project file {p} does not exist")
        if p.resolve() not in [f.resolve() for f in files]:
            files.append(p)

    caps = dict(DEFAULT_CAPABILITIES, **(capabilities or {}))
    # pythonfmu writes only its own option names; the rest is set in post-processing
    try:
        fmu = Path(
            FmuBuilder.build_FMU(
                script, dest=dest_dir, project_files=[str(f) for f in files], **caps
            )
        )
    except Exception as exc:
        raise FmuBuildError(f"pythonfmu failed to build {script}: {exc!r}") from exc

    binary = bridge_binary(bridge)
    rewrite_model_description(
        fmu,
        lambda xml: postprocess_model_description(xml, table, caps, default_experiment),
        extra=lambda md: {"documentation/index.html": render_index(md, table)},
        replace={f"binaries/{PLATFORM}/{fmu.stem}.so": binary.read()},
        # the compiled forms of the bundled packages' typed modules (the plant's step)
        add=fmu_resources(files, only=compiled),
        drop=FMI3_ONLY,  # the FMI 3.0 front: not in an FMI 2.0 FMU
    )
    problems = validate(fmu) + missing_binary(fmu)
    if problems:
        raise FmuBuildError(f"fmpy validation of {fmu} failed:\n  " + "\n  ".join(problems))
    target = Path(final_dir) / fmu.name
    check_replaceable(target)
    os.replace(fmu, target)
    _record_built(target)
    return target


#: the build's record of the FMUs it wrote into a folder: {"files": {name: sha256}}
MANIFEST = ".emla-cosim-build.json"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(dest_dir) -> dict:
    path = Path(dest_dir) / MANIFEST
    try:
        doc = json.loads(path.read_text())
        files = doc.get("files", {})
        return {str(k): str(v) for k, v in files.items()} if isinstance(files, dict) else {}
    except (OSError, ValueError, AttributeError):
        return {}


def check_replaceable(target) -> None:
    """Refuse to replace ``target`` unless this build wrote it (its name and SHA-256 are in
    the folder's manifest, or, in a folder without a record of it, it is an earlier build
    of this project: ``_is_earlier_build``): a user's own FMU is never overwritten."""
    target = Path(target)
    if not target.exists():
        return
    if target.is_dir() or target.is_symlink():
        raise FmuBuildError(
            f"{target} is in the way of the build (a folder or a link); "
            "move it away, or build into another folder"
        )
    known = read_manifest(target.parent).get(target.name)
    if known is None and _is_earlier_build(target):
        return
    if known is None or known != _sha256(target):
        why = (
            "changed since this project built it"
            if known
            else f"not built by this project's build (not in {target.parent / MANIFEST})"
        )
        raise FmuBuildError(
            f"{target} exists and was {why}: it is not replaced; move it "
            "away, or build into another folder (--fmu-dir / --dest)"
        )


def _is_earlier_build(fmu: Path) -> bool:
    """An FMU this project built before it kept a manifest: a pythonfmu archive whose
    modelDescription names this project as author and the model its file name says.  A
    user's own FMU (another author or tool, or no readable description) is not one."""
    # fmu_src.base imports pythonfmu: loaded only when an FMU of that name is in the way
    from fmu_src.base import CoreSlave

    try:
        with zipfile.ZipFile(fmu) as zf:
            names = set(zf.namelist())
            head = zf.read("modelDescription.xml")[:4096].decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile, RuntimeError):
        return False
    return (
        "resources/slavemodule.txt" in names
        and f'author="{CoreSlave.author}"' in head
        and f'modelName="{fmu.stem}"' in head
        and 'generationTool="PythonFMU' in head
    )


def _record_built(fmu: Path) -> None:
    files = read_manifest(fmu.parent)
    files[fmu.name] = _sha256(fmu)
    tmp = fmu.parent / f".{MANIFEST}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps({"files": dict(sorted(files.items()))}, indent=1) + "\n")
    os.replace(tmp, fmu.parent / MANIFEST)


def build_spec(spec: FmuSpec, dest_dir, bridge: str | None = None) -> Path:
    """Build one :class:`FmuSpec` (script and packages relative to the repository)."""
    script = REPO / spec.script
    return build_fmu(
        script,
        dest_dir,
        spec.packages,
        spec.table,
        spec.capabilities,
        bridge=bridge,
        compiled=spec.compiled,
    )
