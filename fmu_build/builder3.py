"""The FMI 3.0 variants of the product FMUs, built with pythonfmu3 from the FMI 2.0 FMUs'
slave classes and variable tables (docs/fmi3.md).

Per FMU the build writes a slave script of four lines (:func:`slave_script`: the FMI 2.0
class with ``fmu_src.fmi3.Fmi3Front`` in front and pythonfmu3's ``Fmi3Slave`` behind, the
table with FMI 3.0's ``time`` after its variables), has pythonfmu3's ``FmuBuilder`` package
it, and then does what the FMI 2.0 build does: the model description completed from the
table (``fmu_build.model_description3``), the compiled modules, documentation/index.html,
a GUID (``instantiationToken``) from the content, a reproducible zip, fmpy's validation.
The FMU binary is pythonfmu3's (``binaries/x86_64-linux``), or pythonfmu3's export library
built from its source with the project's FMI 3.0 patches (``fmu_build.bridge3``).

Built in a private folder beside the destination and renamed into place when it passed:
a failed build leaves no FMU behind.  Standard library only at import time.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path

from emla_spec import registry

from .bridge3 import PLATFORM3, fmi3_binary, stock_binary3
from .builder import _record_built, check_replaceable, load_table
from .compiled import fmu_resources
from .documentation import render_index
from .model_description import rewrite_model_description
from .model_description3 import postprocess_model_description3
from .scratch import scratch_dir
from .specs import ALWAYS_BUNDLED, DEFAULT_CAPABILITIES, REPO, FmuBuildError, FmuSpec
from .validation import validate

__all__ = [
    "FMI3_DEST",
    "PLATFORM3",
    "REQUIREMENTS3",
    "build_fmu3",
    "fmi3_binary",
    "slave_script",
    "stock_binary3",
]

#: where ``python build_fmu.py --fmi 3`` / ``emla-cosim build --fmi 3`` put the FMUs
FMI3_DEST = REPO / "build" / "fmus3"
#: what every FMI 3.0 FMU's documentation page says about running it
REQUIREMENTS3 = (
    "A pythonfmu3 FMU: the binary runs the Python sources in <code>resources/</code> in "
    "the Python interpreter of the importing process, which must be <b>CPython 3.10 to "
    "3.13</b> with the project's dependencies.  A Python host (fmpy) has its libpython "
    "loaded already.  In a native host the binary the project builds (the default) finds "
    "and loads a shared libpython itself (<code>$PYTHONFMU_LIBPYTHON</code>, else that of "
    "<code>python3</code> on PATH); pythonfmu3's prebuilt binary (<code>--bridge "
    "stock</code>) needs it preloaded (<code>LD_PRELOAD</code>).  What the project "
    "measured of pythonfmu3's binary and patched is in docs/fmi3.md.  The x86_64-linux "
    "binary needs the glibc and libstdc++ of the machine that built it; the x86_64-windows "
    "binary is pythonfmu3's and is not tested."
)


def _entry(spec: FmuSpec) -> registry.FmuEntry:
    for e in registry.FMUS:
        if e.script == spec.script:
            return e
    raise FmuBuildError(f"{spec.script} is not a product FMU of emla_spec.registry")


def slave_script(spec: FmuSpec) -> tuple[str, str]:
    """(module name, source) of the FMI 3.0 slave script of a product FMU."""
    entry = _entry(spec)
    stem = Path(spec.script).stem
    module = ".".join(Path(spec.script).with_suffix("").parts)  # fmu_src.drs_blf_fmu
    packages = ", ".join(repr(p) for p in (*ALWAYS_BUNDLED, *spec.packages))
    source = f'''"""FMI 3.0 form of {spec.script}, written by the build (fmu_build.builder3)."""

import fmu_src

fmu_src.use_bundled_packages(__file__, {packages})

from pythonfmu3 import Fmi3Slave  # noqa: E402

from fmu_src.fmi3 import Fmi3Front  # noqa: E402
from {module} import {entry.model} as Fmi2Form  # noqa: E402


class {entry.model}(Fmi3Front, Fmi2Form, Fmi3Slave):
    TABLE = Fmi3Front.table_of(Fmi2Form)


TABLE = {entry.model}.TABLE
'''
    return f"{stem}3", source


def _pythonfmu_members() -> dict[str, bytes]:
    """pythonfmu's own Python files (the FMI 2.0 base classes of the adapters), as its
    builder puts them into the FMI 2.0 FMUs: ``resources/pythonfmu/*.py``."""
    import pythonfmu

    folder = Path(pythonfmu.__file__).parent
    return {f"resources/pythonfmu/{p.name}": p.read_bytes() for p in sorted(folder.glob("*.py"))}


def missing_binary3(fmu: Path) -> list[str]:
    with zipfile.ZipFile(fmu) as zf:
        if f"binaries/{PLATFORM3}/{fmu.stem}.so" in zf.namelist():
            return []
    return [f"binaries/{PLATFORM3}/{fmu.stem}.so is missing"]


def build_fmu3(spec: FmuSpec, dest_dir, binary: bytes | None = None) -> Path:
    """Build the FMI 3.0 variant of *spec* into ``dest_dir/<Model>.fmu``; *binary*: the
    x86_64-linux library it carries (None: pythonfmu3's).  FmuBuildError on any problem,
    with nothing left in *dest_dir*."""
    final_dir = Path(dest_dir)
    final_dir.mkdir(parents=True, exist_ok=True)
    work = scratch_dir(final_dir, ".build3_")
    try:
        return _build_into(spec, work, final_dir, binary)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _build_into(spec: FmuSpec, work: Path, final_dir: Path, binary: bytes | None) -> Path:
    try:
        from pythonfmu3.builder import FmuBuilder
    except ImportError as exc:
        raise FmuBuildError(
            f"the FMI 3.0 build needs pythonfmu3 (pip install 'emla-cosim[fmi3]'): {exc}"
        ) from None
    module, source = slave_script(spec)
    script_dir = Path(tempfile.mkdtemp(prefix="script-", dir=work))
    script = script_dir / f"{module}.py"
    script.write_text(source)
    table = load_table(script)
    if table is None:
        raise FmuBuildError(f"the FMI 3.0 slave script of {spec.script} has no TABLE")
    files = [REPO / p for p in (*ALWAYS_BUNDLED, *spec.packages)]
    out = work / "out"
    try:
        fmu = Path(FmuBuilder.build_FMU(script, dest=out, project_files=[str(f) for f in files]))
    except Exception as exc:
        raise FmuBuildError(f"pythonfmu3 failed to build {spec.script}: {exc!r}") from exc
    caps = dict(DEFAULT_CAPABILITIES, **spec.capabilities)
    compiled = spec.compiled
    add = fmu_resources(files, only=compiled)
    add.update(_pythonfmu_members())
    rewrite_model_description(
        fmu,
        lambda xml: postprocess_model_description3(xml, table, caps),
        extra=lambda md: {"documentation/index.html": render_index(md, table, REQUIREMENTS3)},
        replace={} if binary is None else {f"binaries/{PLATFORM3}/{fmu.stem}.so": binary},
        add=add,
        # pythonfmu3's C++ sources: they build only against a Python, and with the
        # project's patches they are not the binary's
        drop=("sources/",),
        token=b"instantiationToken",
    )
    problems = validate(fmu) + missing_binary3(fmu)
    if problems:
        raise FmuBuildError(f"fmpy validation of {fmu} failed:\n  " + "\n  ".join(problems))
    target = final_dir / fmu.name
    check_replaceable(target)
    os.replace(fmu, target)
    _record_built(target)
    return target
