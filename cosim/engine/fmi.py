"""The raw FMU layer under the master: one FMU instance through fmpy's ctypes bindings.

What the loop skeleton of ``cosim.engine.master`` stands on: safe extraction (one per FMU file
and process), the model description and variable table, the instance's lifetime,
typed parameter setting, the raw FMI functions for the hot loop (``FmuComponent.bare``:
argtypes-free, through ``ctypes.PyDLL`` for pythonfmu FMUs so the GIL stays taken), status
checks that name the component, the call and the time, and the FMUs' log messages,
routed to the instance that logged them.  It knows nothing of the closed loop.

fmpy's public API does the loading, the extraction's model description, the instance
(``FMU2Slave``), the memory callbacks (``fmpy.fmi2.defaultCallbacks``) and every call
outside the hot loop.  What the hot loop needs beyond it is in one labelled place,
``_hot_loop_functions`` (the FMU library's own functions opened a second time, without
fmpy's per-call wrappers).  Tested with fmpy 0.3.32 (``fmpy>=0.3.32,<0.4``).
"""

from __future__ import annotations

import atexit
import ctypes
import logging
import os
import shutil
import tempfile
import weakref
from pathlib import Path

import fmpy
from fmpy import read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    defaultCallbacks,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from cosim.base.archive import ArchiveError, safe_extract
from cosim.base.errors import CosimError
from cosim.base.fsio import process_alive
from cosim.base.values import ValueRefused, check_int32
from cosim.engine.hostcheck import path_problem
from cosim.system.description import SystemError_
from fmu_build.stock_library import is_stock_library

log = logging.getLogger(__name__)

#: the names of the FMI 2.0 status codes
STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}


_LOADED: list = []  # FMU libraries are never unloaded (see FmuComponent.close)
_BARE: dict = {}  # library path -> its FMI functions without argtypes (hot loop)
_LOADED_PATHS: list = []


def libraries_loaded() -> bool:
    """True once this process has loaded an FMU's library (they stay loaded)."""
    return bool(_LOADED)


def loaded_library_paths() -> list[Path]:
    """The files of the FMU libraries this process loaded."""
    return list(_LOADED_PATHS)


#: the hot loop's FMI functions (``_hot_loop_functions``)
HOT_LOOP_FUNCTIONS = (
    "fmi2SetReal",
    "fmi2GetReal",
    "fmi2GetInteger",
    "fmi2SetInteger",
    "fmi2GetBoolean",
    "fmi2SetBoolean",
    "fmi2DoStep",
)


def _hot_loop_functions(library: Path, embeds_python: bool) -> dict:
    """BEYOND FMPY'S PUBLIC API, the one place: the FMU library's hot-loop functions
    (``HOT_LOOP_FUNCTIONS``) from a second ``ctypes`` handle of the library fmpy loaded
    (the same mapping: dlopen of a loaded path returns it), without argtypes.

    fmpy's ``FMU2Slave.setReal`` and friends convert their arguments and wrap every
    call; called instead with ctypes objects built once (handle, sizes, buffers), these
    skip the per-call conversion, about 0.7 us of the 1.5-2.5 us of an FMI call here.
    A pythonfmu FMU runs its model in this interpreter and takes the GIL first thing in
    every call: its functions are called holding the GIL (``ctypes.PyDLL``) instead of
    releasing it for the call only to have it taken straight back.  The library path is
    fmpy's layout of an extracted FMU (``binaries/<fmpy.platform>/<modelIdentifier>``
    ``<fmpy.sharedLibraryExtension>``)."""
    key = str(library)
    bare = _BARE.get(key)
    if bare is None:
        lib = (ctypes.PyDLL if embeds_python else ctypes.CDLL)(key)
        _LOADED.append(lib)
        bare = _BARE[key] = {name: getattr(lib, name) for name in HOT_LOOP_FUNCTIONS}
    return bare


_EXTRACTED: dict = {}
_EXTRACT_ROOT: list = []


def extracted(fmu: Path) -> Path:
    """The folder this process extracted ``fmu`` to (checked by ``safe_extract``).

    Every instance of one FMU file in this process shares one extraction, hence one
    loaded copy of its shared library: pythonfmu FMUs embed into this interpreter, and
    many loaded copies of pythonfmu's library (one per master, as a per-master
    extraction gave) corrupted the heap at interpreter exit.  A changed file (new size
    or modification time) is extracted anew.
    """
    fmu = Path(fmu)
    if not fmu.exists():
        raise ArchiveError(f"{fmu}: no such file")
    st = fmu.stat()
    key = (str(fmu.resolve()), st.st_size, st.st_mtime_ns)
    folder = _EXTRACTED.get(key)
    if folder is None or not folder.exists():
        folder = scratch_folder(fmu.stem + "_")
        try:
            safe_extract(fmu, folder, required="modelDescription.xml")
        except BaseException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        _EXTRACTED[key] = folder
    return folder


def scratch_folder(prefix: str) -> Path:
    """A new folder under this process's extraction root, deleted with the extracted FMUs
    (``remove_extractions``: at exit, and by ``emla-cosim`` before it leaves)."""
    if not _EXTRACT_ROOT:
        remove_stale_extractions()
        root = Path(tempfile.mkdtemp(prefix=f"emla_fmus_{os.getpid()}_"))
        _EXTRACT_ROOT.append(root)
        atexit.register(remove_extractions)
    return Path(tempfile.mkdtemp(prefix=prefix, dir=_EXTRACT_ROOT[0]))


def remove_stale_extractions(tmp=None) -> list:
    """Delete the extraction roots (``emla_fmus_<pid>_*`` in the temporary folder) of
    processes that are gone (killed, or crashed, before they could clean up); returns them."""
    removed = []
    for folder in Path(tmp or tempfile.gettempdir()).glob("emla_fmus_*_*"):
        pid_text = folder.name[len("emla_fmus_") :].partition("_")[0]
        if not pid_text.isdigit() or int(pid_text) == os.getpid():
            continue
        if process_alive(int(pid_text)):
            continue
        shutil.rmtree(folder, ignore_errors=True)
        removed.append(folder)
    return removed


def remove_extractions() -> None:
    """Delete this process's extracted FMUs (loaded libraries stay mapped; Linux allows)."""
    while _EXTRACT_ROOT:
        shutil.rmtree(_EXTRACT_ROOT.pop(), ignore_errors=True)
    _EXTRACTED.clear()


# --- FMU log messages, routed to the instance that logged them -----------------------
#
# fmpy's native logger proxy (it formats the variadic message, which ctypes cannot) keeps
# ONE target function for the whole process: the last one registered.  So every instance
# gets the same target, ``_route_log``, and its own ``componentEnvironment`` token; the
# target looks the token up and appends the message to that FmuComponent's messages.
# The routing happens only when an FMU logs (pythonfmu flushes its log at the end of a
# call); the run loop does no extra work per step.
_BY_TOKEN: dict = {}  # token -> weakref to FmuComponent
_NEXT_TOKEN = [1]


def _route_log(env, instance, status, category, message):
    text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
    ref = _BY_TOKEN.get(env or 0)
    comp = ref() if ref is not None else None
    if comp is None:  # not one of ours (or already freed): keep it in the Python log
        name = instance.decode("utf-8", "replace") if isinstance(instance, bytes) else instance
        log.debug("FMU %s [%s]: %s", name, STATUS.get(status, status), text)
        return
    comp.messages.append(f"[{STATUS.get(status, status)}] {text}")
    del comp.messages[:-50]


_ROUTE_LOG = fmi2CallbackLoggerTYPE(_route_log)  # kept alive for the life of the process


def register_log_target() -> None:
    """Make ``_route_log`` fmpy's proxy target (again: fmpy's own simulate_fmu, or another
    library in this process, may have registered its logger since)."""
    try:
        from fmpy.logging import addLoggerProxy
    except Exception:  # pragma: no cover - fmpy without its native proxy
        return
    cb = fmi2CallbackFunctions()
    cb.logger = _ROUTE_LOG
    addLoggerProxy(ctypes.byref(cb))


class FmuCallError(CosimError):
    """An FMI call returned an error status."""


def unit_of(var) -> str | None:
    """The unit of a model variable (its own, or its declared type's), or None."""
    unit = getattr(var, "unit", None)
    if unit is None and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return unit


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


class FmuComponent:
    """One FMU instance: safe extraction, variable table, lifetime, typed parameter setting."""

    def __init__(self, name: str, fmu_path: Path):
        self.name = name
        self.path = Path(fmu_path)
        try:
            self.unzipdir = extracted(self.path)
        except ArchiveError as exc:
            raise CosimError(f"component {name!r}: {exc}") from None
        try:
            self.md = read_model_description(str(self.unzipdir), validate=False)
        except Exception as exc:  # fmpy raises plain Exception for bad XML
            raise CosimError(
                f"component {name!r}: cannot read {self.path.name}'s modelDescription.xml: {exc}"
            ) from None
        version = str(getattr(self.md, "fmiVersion", ""))
        if version != "2.0":
            raise CosimError(
                f"component {name!r}: {self.path.name} is an FMI {version} FMU: "
                "only FMI 2.0 Co-Simulation FMUs are supported"
            )
        if self.md.coSimulation is None:
            kind = " (model exchange only)" if self.md.modelExchange is not None else ""
            raise CosimError(
                f"component {name!r}: {self.path.name} is not a co-simulation "
                f"FMU{kind}: only FMI 2.0 Co-Simulation FMUs are supported"
            )
        binary = (
            Path("binaries")
            / fmpy.platform
            / (self.md.coSimulation.modelIdentifier + fmpy.sharedLibraryExtension)
        )
        self.library = self.unzipdir / binary
        if not (self.unzipdir / binary).is_file():
            raise CosimError(
                f"component {name!r}: {self.path} has no binary for this platform "
                f"({binary.as_posix()} is missing): it cannot run here"
            )
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.unit_defs = {u.name: u for u in (self.md.unitDefinitions or [])}
        self.messages: list[str] = []
        self.fmu: FMU2Slave | None = None
        self.handle = None
        self.inputs = {n for n, v in self.vars.items() if v.causality == "input"}
        self.outputs = {n for n, v in self.vars.items() if v.causality == "output"}
        self.feedthrough = self._feedthrough()
        # a pythonfmu FMU (its Python model runs in the host's interpreter)
        self.embeds_python = (self.unzipdir / "resources" / "slavemodule.txt").is_file()
        # pythonfmu's stock binary decodes only %20 of the resource URI and would segfault
        # in fmi2Instantiate under any other escape; the patched one decodes it all
        if self.embeds_python and is_stock_library(self.unzipdir / binary):
            problem = path_problem(self.unzipdir)
            if problem:
                raise CosimError(f"component {name!r} ({self.path.name}): {problem}")

    def _feedthrough(self) -> bool:
        if not self.inputs:
            return False
        for unknown in self.md.outputs:
            deps = unknown.dependencies
            if deps is None:  # not declared: may depend on everything
                return True
            if any(d.causality == "input" for d in deps):
                return True
        return False

    def var(self, name: str, *, causality: str | None = None):
        v = self.vars.get(name)
        if v is None:
            raise SystemError_(
                f"component {self.name!r} ({self.path.name}) has no variable {name!r}"
            )
        if causality is not None and v.causality != causality:
            raise SystemError_(
                f"{self.name}.{name} is {_article(v.causality)} "
                f"{v.causality}, not {_article(causality)} {causality}"
            )
        return v

    # --- lifetime ---------------------------------------------------------
    def instantiate(self) -> None:
        cs = self.md.coSimulation
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=str(self.unzipdir),
            modelIdentifier=cs.modelIdentifier,
            instanceName=self.name,
        )
        token = _NEXT_TOKEN[0]
        _NEXT_TOKEN[0] += 1
        _BY_TOKEN[token] = weakref.ref(self)
        self._log_token: int | None = token
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = _ROUTE_LOG
        self._cb.allocateMemory = defaultCallbacks.allocateMemory  # fmpy's calloc and free
        self._cb.freeMemory = defaultCallbacks.freeMemory
        self._cb.componentEnvironment = token
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self._cb))
        except Exception:  # pragma: no cover - fmpy without its native proxy
            pass
        self.call(
            "fmi2Instantiate", lambda: self.fmu.instantiate(callbacks=self._cb, loggingOn=True)
        )
        self.handle = self.fmu.component
        _LOADED.append(self.fmu.dll)
        if self.library not in _LOADED_PATHS:
            _LOADED_PATHS.append(self.library)
        self.bare = _hot_loop_functions(self.library, self.embeds_python)
        self.c_handle = ctypes.c_void_p(self.handle)

    def error(
        self, what: str, outcome: str, t: float | None = None, detail: str = ""
    ) -> FmuCallError:
        """The error of a failed FMI call, the one message of every such failure: the
        component, the call, what it returned or raised, the time, the FMU's last log
        lines (``call`` here, ``Master._check`` on the hot loop's status codes)."""
        when = "" if t is None else f" at t={t:.6f} s"
        why = f" ({detail})" if detail else ""
        tail = "; FMU log: " + " | ".join(self.messages[-5:]) if self.messages else ""
        return FmuCallError(f"component {self.name!r}: {what} {outcome}{when}{why}{tail}")

    def call(self, what: str, fn, t: float | None = None):
        try:
            return fn()
        except Exception as exc:
            raise self.error(what, "failed", t, str(exc)) from None

    def check_value(self, name: str, value) -> None:
        """A value for variable ``name`` the FMI call can carry: an Integer within 32 bits
        (``fmi2Integer``), refused naming the component, the parameter and the value."""
        v = self.vars.get(name)
        if v is not None and v.type in ("Integer", "Enumeration"):
            try:
                check_int32(f"component {self.name!r}", f"parameter {name}", value)
            except ValueRefused as exc:
                raise SystemError_(str(exc)) from None

    def _slave(self, what: str) -> FMU2Slave:
        """The fmpy instance (``instantiate``); before it, the error of the call ``what``."""
        if self.fmu is None:
            raise self.error(what, "failed", None, "the FMU is not instantiated")
        return self.fmu

    def set_parameters(self, params: dict) -> None:
        fmu = self._slave("fmi2Set*")
        for name, value in params.items():
            self.check_value(name, value)
            v = self.vars.get(name)
            if v is None:
                raise SystemError_(f"component {self.name!r}: unknown parameter name {name!r}")
            if v.causality not in ("parameter", "input") and v.variability != "tunable":
                raise SystemError_(
                    f"component {self.name!r}: {name!r} is a {v.causality}, not a parameter"
                )
            vr = [v.valueReference]
            if v.type == "Real":
                self.call(
                    f"fmi2SetReal({name}={value!r})",
                    lambda vr=vr, value=value: fmu.setReal(vr, [float(value)]),
                )
            elif v.type in ("Integer", "Enumeration"):
                self.call(
                    f"fmi2SetInteger({name}={value!r})",
                    lambda vr=vr, value=value: fmu.setInteger(vr, [int(value)]),
                )
            elif v.type == "Boolean":
                self.call(
                    f"fmi2SetBoolean({name}={value!r})",
                    lambda vr=vr, value=value: fmu.setBoolean(vr, [bool(value)]),
                )
            elif v.type == "String":
                self.call(
                    f"fmi2SetString({name}={value!r})",
                    lambda vr=vr, value=value: fmu.setString(vr, [str(value)]),
                )
            else:
                raise SystemError_(
                    f"component {self.name!r}: {name!r} has unsupported type {v.type}"
                )

    def initialize(self, params: dict, start: float, stop: float) -> None:
        fmu = self._slave("fmi2SetupExperiment")
        self.call(
            "fmi2SetupExperiment", lambda: fmu.setupExperiment(startTime=start, stopTime=stop)
        )
        self.set_parameters(params)
        self.call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        self.call("fmi2ExitInitializationMode", fmu.exitInitializationMode)

    def close(self) -> None:
        """fmi2Terminate + fmi2FreeInstance; the shared library stays loaded.

        fmpy's ``freeInstance()`` also unloads the library (dlclose).  A pythonfmu FMU's
        library embeds into this process's interpreter, and objects made through it live
        on until the interpreter finalizes: unloading it corrupted the heap at exit
        (seen as "corrupted double-linked list" after several runs).  So the library is
        kept for the life of the process (``_LOADED``), as a native host would.
        """
        if self.fmu is not None and self.handle is not None:
            fmu, handle = self.fmu, self.handle
            try:  # through call: a supervised child marks which one is under way
                self.call("fmi2Terminate", lambda: fmu.fmi2Terminate(handle))
            except Exception:
                pass
            try:
                self.call("fmi2FreeInstance", lambda: fmu.fmi2FreeInstance(handle))
            except Exception:
                pass
        self.handle = None
        self.fmu = None
        token = getattr(self, "_log_token", None)
        if token is not None:
            _BY_TOKEN.pop(token, None)
            self._log_token = None
