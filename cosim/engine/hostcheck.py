"""What a process needs to run the project's pythonfmu 0.7.0 FMUs, checked before the
first FMI call so that a missing requirement is a message instead of a segfault
(docs/fmus/README.md, "Requirements").

* CPython 3.10 to 3.13 (pythonfmu's binary segfaults in 3.8 and 3.9; 3.14 is untested).
* With pythonfmu's stock binary (``build_fmu.py --bridge stock``) the FMU's folder must
  survive its URI decoding: it turns the resource URI the host passes into a path by
  replacing only ``%20`` with a space, so a folder whose URI has any other percent-escape
  (a non-ASCII letter, ``#``, ``%``, ``+``, ...) makes ``fmi2Instantiate`` segfault when
  the host escapes the URI as fmpy does (ecos 0.7.2 and libcosim 0.0.6 were seen to run
  such a folder).  The patched binary the build makes by default decodes every escape
  (patch 0007, docs/fmi-build.md): ``path_problem`` is for the stock one.
* A native (non-Python) host must load a shared libpython of such a CPython first
  (``LD_PRELOAD``): the binary does not link it.

Standard library only.
"""

from __future__ import annotations

import os
import re
import sys
import sysconfig
from pathlib import Path

#: the CPython versions the FMUs are tested with (tests/test_python_versions.py)
SUPPORTED_PYTHON = ((3, 10), (3, 13))
_ESCAPE = re.compile(r"%(?!20)[0-9A-Fa-f]{2}")


def python_problem(version=None) -> str | None:
    """Why the running (or the given) Python cannot run the FMUs, or None."""
    v = tuple(version or sys.version_info)[:2]
    lo, hi = SUPPORTED_PYTHON
    if sys.implementation.name != "cpython" and version is None:
        return (
            f"{sys.implementation.name} {sys.version.split()[0]}: pythonfmu FMUs need "
            f"CPython {lo[0]}.{lo[1]} to {hi[0]}.{hi[1]}"
        )
    if v < lo:
        return (
            f"Python {v[0]}.{v[1]} is too old for these FMUs: pythonfmu 0.7.0's binary "
            f"crashes (segfault) in 3.8 and 3.9; use CPython {lo[0]}.{lo[1]} to "
            f"{hi[0]}.{hi[1]}"
        )
    return None


def python_warning(version=None) -> str | None:
    """A note when the Python is newer than the tested range (it may work), or None."""
    v = tuple(version or sys.version_info)[:2]
    lo, hi = SUPPORTED_PYTHON
    if v > hi:
        return (
            f"Python {v[0]}.{v[1]} is newer than the versions these FMUs are tested "
            f"with (CPython {lo[0]}.{lo[1]} to {hi[0]}.{hi[1]})"
        )
    return None


def path_problem(folder) -> str | None:
    """Why pythonfmu 0.7.0's stock binary cannot instantiate an FMU extracted to
    *folder*, or None."""
    folder = Path(folder).absolute()
    uri = folder.as_uri()
    bad = _ESCAPE.search(uri)
    if bad is None:
        return None
    chars = sorted(
        {c for c in str(folder) if Path("/" + c).as_uri() != "file:///" + c and c != " "}
    )
    return (
        f"{folder}: FMUs with pythonfmu 0.7.0's stock binary cannot run from a folder "
        f"whose path has {', '.join(repr(c) for c in chars) or 'characters'} (the "
        f"resource URI escapes them and that binary decodes only %20, then crashes in "
        "fmi2Instantiate); use a folder with only ASCII letters, digits, spaces and "
        "_ . - ~ / (e.g. set TMPDIR, where FMUs are extracted), or FMUs built with the "
        "patched binary (build_fmu.py --bridge patched, the default)"
    )


def libpython() -> Path | None:
    """The shared libpython of the running interpreter, or None if it has none."""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    libdir = sysconfig.get_config_var("LIBDIR")
    if not name or not libdir or not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return None
    path = Path(libdir) / name
    return path if path.is_file() else None


#: the one line that tells whether this machine's python3 can serve a native FMI host:
#: it prints the libpython to preload (LD_PRELOAD) or "none"
CHECK_LINE = (
    "python3 -c \"import sysconfig as s, os; p = os.path.join(s.get_config_var('LIBDIR'), "
    "s.get_config_var('INSTSONAME')); print(p if s.get_config_var('Py_ENABLE_SHARED') "
    "and os.path.isfile(p) else 'none')\""
)


def main() -> int:  # pragma: no cover - exercised by tests/test_python_versions.py
    problems = [p for p in (python_problem(),) if p]
    if python_warning():
        print("note:", python_warning())
    if path_problem(os.getcwd()):  # only FMUs with the stock binary are concerned
        print("note:", path_problem(os.getcwd()))
    lib = libpython()
    print(f"python {sys.version.split()[0]}; libpython: {lib or 'none (no shared library)'}")
    for p in problems:
        print("problem:", p)
    return 1 if problems else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
