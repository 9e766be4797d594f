"""Building an FMU with pythonfmu: the slave script, its variable table and the bundled
packages in, a post-processed and validated ``<Model>.fmu`` out."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from fmu_src.vartable import Var, check_table

from .model_description import postprocess_model_description, rewrite_model_description
from .specs import ALWAYS_BUNDLED, DEFAULT_CAPABILITIES, REPO, FmuBuildError, FmuSpec
from .validation import missing_binary, validate


def load_table(script: Path, attr: str = "TABLE") -> tuple[Var, ...] | None:
    """Import *script* (under a private module name) and return its ``attr``.

    The script's folder is importable while it runs, as ``resources/`` is in the FMU.
    """
    name = f"_build_fmu_{script.stem}"
    spec = importlib.util.spec_from_file_location(name, script)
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
) -> Path:
    """Build *script* into ``dest_dir/<ClassName>.fmu`` and return its path.

    project_files: extra files/package dirs for resources/ (``fmu_src`` is always
    bundled).  table: the Var table, or the name of the table in the script module
    (``None`` -> ``"TABLE"`` if the script defines it).  Raises FmuBuildError.
    """
    from pythonfmu.builder import FmuBuilder

    script = Path(script).resolve()
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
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

    rewrite_model_description(
        fmu, lambda xml: postprocess_model_description(xml, table, caps, default_experiment)
    )
    problems = validate(fmu) + missing_binary(fmu)
    if problems:
        raise FmuBuildError(f"fmpy validation of {fmu} failed:\n  " + "\n  ".join(problems))
    return fmu


def build_spec(spec: FmuSpec, dest_dir) -> Path:
    """Build one :class:`FmuSpec` (script and packages relative to the repository)."""
    script = REPO / spec.script
    return build_fmu(script, dest_dir, spec.packages, spec.table, spec.capabilities)
