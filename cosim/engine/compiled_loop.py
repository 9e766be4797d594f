"""Which hot loop a run takes: the compiled one (``cosim/engine/_hot_loop.py`` compiled) or the
Python one (``Master._steps``), the same numbers either way (docs/cosim.md, "The compiled
loop").

``cosim.engine._hot_loop_compiled`` is built with Cython by ``fmu_build.compiled`` in
``emla-cosim build`` (``prepare``) or on the first run that wants it, into the build cache
(``build/compiled/`` of a source checkout, the user's cache folder otherwise), and loaded
from there; it is used when it was compiled
from this ``_hot_loop.py`` (the hash it carries).  Without Cython, a C compiler or
Python's headers this is said once, in one line, and the Python loop runs.
``$EMLA_COSIM_LOOP`` (``LOOP_CHOICES``) forces either.  A run whose FMI functions are not
all the FMU libraries' own C functions (``cosim.engine.fmi._hot_loop_functions``) takes the
Python loop, as does a master whose ``_steps`` was replaced (``cosim.engine.isolation`` hooks it).
"""

from __future__ import annotations

import ctypes
import importlib.util
import logging
import sys
from pathlib import Path
from types import ModuleType

from emla_spec.compiled_forms import CHOICES, env_choice, file_sha256
from fmu_build.compiled import CompiledForm, compiled_module

log = logging.getLogger(__name__)

LOOP_ENV = "EMLA_COSIM_LOOP"
LOOP_CHOICES = CHOICES
SOURCE = Path(__file__).with_name("_hot_loop.py")
#: the hot loop's compiled form, which this module tells the build (``fmu_build.compiled``
#: names nothing of cosim)
HOT_LOOP = CompiledForm(
    __package__ or "cosim.engine",
    SOURCE.stem,
    "_hot_loop_compiled",
    "emla-cosim: {why}: the master runs its Python loop instead of the compiled "
    'one (docs/cosim.md, "The compiled loop")',
)
MODULE = f"{HOT_LOOP.package}.{HOT_LOOP.name}"

_LOADED: dict = {}  # "module": the compiled module or None, "why": why not


def _load():
    """(the compiled module, None) or (None, why not): built or found once per process."""
    if "module" not in _LOADED:
        module: ModuleType | None = None
        why: str | None = None
        try:
            lib = compiled_module(HOT_LOOP)  # None: no compiler, said once on stderr
        except Exception as exc:  # a failed build: the Python loop, said once
            lib = None
            why = f"the compiled loop failed to build: {str(exc).splitlines()[0]}"
            print(f"emla-cosim: {why}; the master runs its Python loop", file=sys.stderr)
        if lib is not None:
            try:
                module = sys.modules.get(MODULE)
                if module is None:
                    spec = importlib.util.spec_from_file_location(MODULE, lib)
                    if spec is None or spec.loader is None:  # not a file Python can load
                        raise ImportError(f"{lib}: no loader for this file")
                    module = importlib.util.module_from_spec(spec)
                    spec.loader.exec_module(module)
                    sys.modules[MODULE] = module
            except ImportError as exc:
                module, why = None, f"the compiled loop does not load: {exc}"
            else:
                source = file_sha256(SOURCE)
                if source is None or getattr(module, "SOURCE_SHA256", None) != source:
                    why = f"the compiled loop {module.__file__} is of another {SOURCE.name}"
                    module = None
        elif why is None:
            why = "no compiled loop (it cannot be built here)"
        _LOADED["module"], _LOADED["why"] = module, why
    return _LOADED["module"], _LOADED["why"]


def prepare() -> str:
    """Build (or find) the compiled loop now, not on the first run that wants it
    (``emla-cosim build``): one line saying which loop the master will run."""
    module, why = _load()
    if module is None:
        return f"master loop: Python ({why})"
    return f"master loop: compiled ({module.__file__})"


def choice() -> str:
    """``$EMLA_COSIM_LOOP`` (default "auto"), checked."""
    return env_choice(LOOP_ENV)


def _raw(fn) -> bool:
    """True for a C function of a loaded library (a ctypes function pointer)."""
    try:
        return bool(ctypes.cast(fn, ctypes.c_void_p).value)
    except (ctypes.ArgumentError, TypeError):
        return False


def not_raw(loop) -> str | None:
    """None if every FMI function and handle of the loop plan is a raw C one, else which
    is not (that run takes the Python loop)."""
    calls = [(r.plan, r.get_real, r.handle) for r in loop.reads]
    calls += [(s.plan, s.set_real, s.handle) for s in loop.first_setters]
    calls += [(d.plan, d.do_step, d.handle) for d in loop.doers]
    calls += [(r.plan, r.get_integer, r.handle) for r in loop.int_reads]
    calls += [(e.src, e.get, e.src_handle) for e in loop.discrete]
    calls += [(e.dst, e.put, e.dst_handle) for e in loop.discrete]
    for plan, fn, handle in calls:
        if not (_raw(fn) and isinstance(handle, ctypes.c_void_p) and handle.value):
            return f"component {plan.comp.name!r} is not called through its C functions"
    return None


def for_run(master, loop):
    """(``CompiledLoop`` of this run, "compiled") or (None, "interpreted (why)")."""
    wanted = choice()
    if wanted == "interpreted":
        return None, f"interpreted ({LOOP_ENV}=interpreted)"
    why: str | None
    if "_steps" in vars(master):  # replaced (cosim.engine.isolation's supervised child): run it
        module, why = None, "Master._steps is replaced for this master"
    else:
        module, why = _load()
    if module is not None:
        why = not_raw(loop)
        if why is None:
            return module.CompiledLoop(master, loop), "compiled"
    if wanted == "compiled":
        raise ImportError(f"{LOOP_ENV}=compiled: {why}")
    log.debug("the Python loop runs: %s", why)
    return None, f"interpreted ({why})"
