"""pythonfmu adapters of the project's FMUs and their build-time variable tables.

Stdlib only at import time (``fmu_src.vartable`` must stay cheap to import; pythonfmu is
imported by the adapter modules themselves).
"""

from __future__ import annotations

import os
import sys

#: the CPython versions the FMUs run in (cosim.engine.hostcheck.SUPPORTED_PYTHON, requires-python)
if sys.version_info < (3, 10):  # noqa: UP036 - the FMU runs in the host's interpreter
    # reached when pythonfmu's binary in an older interpreter gets as far as importing the
    # slave (where it crashes before, only the host can tell): the import error becomes
    # pythonfmu's fmi2Instantiate message instead of a later, obscure failure
    raise ImportError(
        f"the emla-cosim FMUs need CPython 3.10 to 3.13, not {sys.version.split()[0]} "
        f"({sys.executable or 'embedded interpreter'})"
    )


def use_bundled_packages(script_file: str, *packages: str) -> None:
    """Let already-imported *packages* also find submodules in this FMU's ``resources/``.

    All pythonfmu FMUs in a process share one interpreter.  When an earlier FMU imported
    a package (``fmu_src``, ``plant_model``, ...), the package keeps the ``__path__`` of
    *that* FMU's ``resources/`` folder, which the host may already have deleted (fmpy's
    ``simulate_fmu`` removes its extraction folder when it finishes).  A submodule that
    the earlier FMU did not import (e.g. ``plant_model.load``) would then fail to import
    and the instantiation with it.  Appending this FMU's copy to the package's
    ``__path__`` makes the import fall back to it.  Call this at the top of every FMU
    script, before importing the packages' submodules.
    """
    resources = os.path.dirname(os.path.abspath(script_file))
    for name in packages:
        module = sys.modules.get(name)
        path = getattr(module, "__path__", None)
        if path is None:
            continue  # not imported yet: it will be imported from sys.path[0] = resources/
        mine = os.path.join(resources, name)
        if os.path.isdir(mine) and mine not in list(path):
            path.append(mine)
