"""fmpy-based co-simulation master: fixed step, Jacobi or Gauss-Seidel, load injection,
recording.

Algorithm (docs/cosim.md).  Time is t_k = k h from an integer step counter.  After
initialization every component's outputs are read.  Then, for each step k:

  1. inputs are set from the outputs of their sources (and from the master's injection
     schedules at t_k):
     - Gauss-Seidel (``system.algorithm == "gauss-seidel"``), and both algorithms at
       k = 0: in the system's component order; a component with direct feedthrough
       (ModelStructure: an output depends on an input) has its outputs read again right
       after, so the components after it see its response to the inputs of t_k;
     - Jacobi (the default), k >= 1: every input from the outputs as read after the
       previous step, nothing read in between;
  2. the recorder stores the row for t_k (every ``record_every`` steps);
  3. every component does fmi2DoStep(t_k, h);
  4. outputs are read (values at t_k+1): Gauss-Seidel reads the components without
     direct feedthrough, Jacobi every component.

For trajectory -> controller -> plant, Gauss-Seidel is the zero-delay loop: the
controller sees the references and sensors at t_k and the plant integrates [t_k, t_k+1]
with the command of t_k.  Jacobi is the drive's timing: the controller's outputs are held
between samples (``fmu_src.base.FeedthroughSlave``), so the plant integrates [t_k, t_k+1]
with the command computed from the samples of t_k-1 (of t_0 for the first step: the
initial values are propagated once, as ecos and libcosim do).  A recorded controller
output at t_k is the value the plant received there.  Both equal ``cosim.direct_loop``
with the same ``algorithm``.

The hot loop calls fmpy's raw ctypes functions with value references resolved once and
preallocated arrays, and checks each status itself.  An FMU error stops the run with a
message naming the component, the FMI call and the time (plus the FMU's log lines); the
rows recorded so far come with the exception (``SimulationAborted.result``), also on Ctrl-C.
"""

from __future__ import annotations

import array
import atexit
import ctypes
import logging
import math
import shutil
import tempfile
import time as _time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from plant_model.load import LoadProfile

from .archive import ArchiveError, safe_extract
from .errors import CosimError, RunInterrupted, SimulationAborted
from .hostcheck import path_problem
from .recording import Recording
from .system import SystemDescription, SystemError_

log = logging.getLogger(__name__)

_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
_libc = ctypes.CDLL(None)
_calloc = _libc.calloc
_calloc.restype = ctypes.c_void_p
_calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_free = _libc.free
_free.argtypes = [ctypes.c_void_p]


_LIVE: weakref.WeakSet = weakref.WeakSet()
_LOADED: list = []  # FMU libraries are never unloaded (see FmuComponent.close)
_BARE: dict = {}   # library path -> its FMI functions without argtypes (hot loop)


def fmu_libraries_loaded() -> bool:
    """True once this process has instantiated an FMU (see ``cosim.cli.main``)."""
    return bool(_LOADED) or any(fc.handle is not None for m in _LIVE for fc in m.components)


@atexit.register
def _close_live_masters() -> None:
    """Free FMU instances a caller left open before the interpreter finalizes (pythonfmu
    instances torn down during finalization corrupt the heap)."""
    for m in list(_LIVE):
        m.close()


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
        if not _EXTRACT_ROOT:
            root = Path(tempfile.mkdtemp(prefix="emla_fmus_"))
            _EXTRACT_ROOT.append(root)
            atexit.register(remove_extractions)
        folder = Path(tempfile.mkdtemp(prefix=fmu.stem + "_", dir=_EXTRACT_ROOT[0]))
        try:
            safe_extract(fmu, folder, required="modelDescription.xml")
        except BaseException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        _EXTRACTED[key] = folder
    return folder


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
_BY_TOKEN: dict = {}          # token -> weakref to FmuComponent
_NEXT_TOKEN = [1]


def _route_log(env, instance, status, category, message):
    text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
    ref = _BY_TOKEN.get(env or 0)
    comp = ref() if ref is not None else None
    if comp is None:  # not one of ours (or already freed): keep it in the Python log
        name = instance.decode("utf-8", "replace") if isinstance(instance, bytes) else instance
        log.debug("FMU %s [%s]: %s", name, _STATUS.get(status, status), text)
        return
    comp.messages.append(f"[{_STATUS.get(status, status)}] {text}")
    del comp.messages[:-50]


_ROUTE_LOG = fmi2CallbackLoggerTYPE(_route_log)  # kept alive for the life of the process


def _register_log_target() -> None:
    """Make ``_route_log`` fmpy's proxy target (again: fmpy's own simulate_fmu, or another
    library in this process, may have registered its logger since)."""
    try:
        from fmpy.logging import addLoggerProxy
    except Exception:  # pragma: no cover - fmpy without its native proxy
        return
    cb = fmi2CallbackFunctions()
    cb.logger = _ROUTE_LOG
    addLoggerProxy(ctypes.byref(cb))


_SIGINT_SEEN = [False]


def _on_sigint(signum, frame):
    """SIGINT during a run: remembered (an FMU that catches the KeyboardInterrupt reports
    fmi2Fatal; the run is still reported as interrupted), then raised as usual."""
    _SIGINT_SEEN[0] = True
    raise KeyboardInterrupt


def _install_sigint():
    """Our handler for the run, if SIGINT has Python's default handler here (main thread;
    worker processes that ignore SIGINT keep ignoring it).  Returns the one to restore."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return None
    signal.signal(signal.SIGINT, _on_sigint)
    return signal.default_int_handler


def _restore_sigint(previous) -> None:
    if previous is not None:
        import signal

        signal.signal(signal.SIGINT, previous)


class FmuCallError(CosimError):
    """An FMI call returned an error status."""


def _unit_of(var) -> str | None:
    unit = getattr(var, "unit", None)
    if unit is None and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return unit


def _rows_array(rows: bytearray, n_rows: int, width: int) -> np.ndarray:
    """The first ``n_rows`` complete rows of the record buffer, as an owned array."""
    return np.frombuffer(rows, dtype=np.float64, count=n_rows * width).reshape(
        n_rows, width).copy()


#: default memory budget of one run (recording + injected schedules), and its variable
MEMORY_BUDGET_GIB = 4.0
MEMORY_ENV = "EMLA_COSIM_MEMORY_GIB"
#: float64 arrays of n_steps that numpy holds at once while a load table is evaluated
_SCHEDULE_TEMPORARIES = 9


def memory_budget() -> int:
    """The budget in bytes: ``$EMLA_COSIM_MEMORY_GIB`` (GiB, > 0) or ``MEMORY_BUDGET_GIB``."""
    import os

    text = os.environ.get(MEMORY_ENV)
    if text is None:
        return int(MEMORY_BUDGET_GIB * 1024 ** 3)
    try:
        gib = float(text)
    except ValueError:
        gib = math.nan
    if not (math.isfinite(gib) and gib > 0):
        raise SystemError_(f"{MEMORY_ENV}={text!r}: expected a positive number of GiB")
    return int(gib * 1024 ** 3)


def _schedule_values(schedule, n_steps: int, h: float) -> array.array:
    """``schedule(k h)`` for k = 0 .. n_steps - 1: the same floats, 8 bytes each.

    A ``LoadProfile`` (piecewise linear) is evaluated with numpy, operation for operation
    as ``LoadProfile.__call__`` does (held ends, F0 + (F1 - F0) (t - t0) / (t1 - t0) in
    between), so the values are equal to the last bit (tests/test_master.py); any other
    schedule is called at every t_k.
    """
    times = np.arange(n_steps, dtype=np.float64) * h
    if not isinstance(schedule, LoadProfile):
        values = array.array("d")
        for t in times.tolist():
            try:
                values.append(float(schedule(t)))
            except Exception as exc:
                raise ValueError(f"schedule(t={t!r}) raised {exc!r}") from exc
        return values
    ts = np.array([p[0] for p in schedule.points], dtype=np.float64)
    Fs = np.array([p[1] for p in schedule.points], dtype=np.float64)
    if len(ts) == 1:
        out = np.full(n_steps, Fs[0])
    else:
        k = np.clip(np.searchsorted(ts, times, side="right") - 1, 0, len(ts) - 2)
        t0, t1, F0, F1 = ts[k], ts[k + 1], Fs[k], Fs[k + 1]
        mid = F0 + (F1 - F0) * (times - t0) / (t1 - t0)
        out = np.where(times <= ts[0], Fs[0], np.where(times >= ts[-1], Fs[-1], mid))
    values = array.array("d")
    values.frombytes(out.tobytes())
    return values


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
            raise CosimError(f"component {name!r}: cannot read {self.path.name}'s "
                             f"modelDescription.xml: {exc}") from None
        if self.md.coSimulation is None:
            raise CosimError(f"component {name!r}: {self.path.name} is not a co-simulation FMU")
        import fmpy

        binary = (Path("binaries") / fmpy.platform
                  / (self.md.coSimulation.modelIdentifier + fmpy.sharedLibraryExtension))
        if not (self.unzipdir / binary).is_file():
            raise CosimError(f"component {name!r}: {self.path} has no binary for this platform "
                             f"({binary.as_posix()} is missing): it cannot run here")
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.messages: list[str] = []
        self.fmu: FMU2Slave | None = None
        self.handle = None
        self.inputs = {n for n, v in self.vars.items() if v.causality == "input"}
        self.outputs = {n for n, v in self.vars.items() if v.causality == "output"}
        self.feedthrough = self._feedthrough()
        # a pythonfmu FMU (its Python model runs in the host's interpreter)
        self.embeds_python = (self.unzipdir / "resources" / "slavemodule.txt").is_file()
        if self.embeds_python:  # pythonfmu's binary would segfault in fmi2Instantiate
            problem = path_problem(self.unzipdir)
            if problem:
                raise CosimError(f"component {name!r} ({self.path.name}): {problem}")

    def _feedthrough(self) -> bool:
        if not self.inputs:
            return False
        for unknown in self.md.outputs:
            deps = unknown.dependencies
            if deps is None:           # not declared: may depend on everything
                return True
            if any(d.causality == "input" for d in deps):
                return True
        return False

    def var(self, name: str, *, causality: str | None = None):
        v = self.vars.get(name)
        if v is None:
            raise SystemError_(f"component {self.name!r} ({self.path.name}) has no variable "
                               f"{name!r}")
        if causality is not None and v.causality != causality:
            raise SystemError_(f"{self.name}.{name} is a {v.causality}, not an {causality}")
        return v

    # --- lifetime ---------------------------------------------------------
    def instantiate(self) -> None:
        cs = self.md.coSimulation
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(self.unzipdir),
                             modelIdentifier=cs.modelIdentifier, instanceName=self.name)
        token = _NEXT_TOKEN[0]
        _NEXT_TOKEN[0] += 1
        _BY_TOKEN[token] = weakref.ref(self)
        self._log_token = token
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = _ROUTE_LOG
        self._cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(_calloc)
        self._cb.freeMemory = fmi2CallbackFreeMemoryTYPE(_free)
        self._cb.componentEnvironment = token
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(self._cb))
        except Exception:  # pragma: no cover - fmpy without its native proxy
            pass
        self.call("fmi2Instantiate", lambda: self.fmu.instantiate(callbacks=self._cb,
                                                                  loggingOn=True))
        self.handle = self.fmu.component
        self.raw = self.fmu._functions
        _LOADED.append(self.fmu.dll)
        # The same functions without ctypes argtypes, for the hot loop: called with
        # ctypes objects built once (handle, sizes, buffers), they skip the per-call
        # argument conversion, about 0.7 us of the 1.5-2.5 us of an FMI call here.
        # A pythonfmu FMU runs its model in this interpreter and takes the GIL first
        # thing in every call: its functions are called holding the GIL (ctypes.PyDLL)
        # instead of releasing it for the call only to have it taken straight back.
        path = self.fmu.dll._name
        bare = _BARE.get(path)
        if bare is None:
            lib = (ctypes.PyDLL if self.embeds_python else ctypes.CDLL)(path)
            _LOADED.append(lib)
            bare = _BARE[path] = {name: getattr(lib, name) for name in
                                  ("fmi2SetReal", "fmi2GetReal", "fmi2GetInteger",
                                   "fmi2DoStep")}
        self.bare = bare
        self.c_handle = ctypes.c_void_p(self.handle)

    def call(self, what: str, fn, t: float | None = None):
        try:
            return fn()
        except Exception as exc:
            when = "" if t is None else f" at t={t:.6f} s"
            tail = "; FMU log: " + " | ".join(self.messages[-5:]) if self.messages else ""
            raise FmuCallError(f"component {self.name!r}: {what} failed{when} ({exc}){tail}") \
                from None

    def set_parameters(self, params: dict) -> None:
        for name, value in params.items():
            v = self.vars.get(name)
            if v is None:
                raise SystemError_(f"component {self.name!r}: unknown parameter name {name!r}")
            if v.causality not in ("parameter", "input") and v.variability != "tunable":
                raise SystemError_(f"component {self.name!r}: {name!r} is a {v.causality}, "
                                   "not a parameter")
            vr = [v.valueReference]
            if v.type == "Real":
                self.call(f"fmi2SetReal({name}={value!r})",
                          lambda vr=vr, value=value: self.fmu.setReal(vr, [float(value)]))
            elif v.type in ("Integer", "Enumeration"):
                self.call(f"fmi2SetInteger({name}={value!r})",
                          lambda vr=vr, value=value: self.fmu.setInteger(vr, [int(value)]))
            elif v.type == "Boolean":
                self.call(f"fmi2SetBoolean({name}={value!r})",
                          lambda vr=vr, value=value: self.fmu.setBoolean(vr, [bool(value)]))
            elif v.type == "String":
                self.call(f"fmi2SetString({name}={value!r})",
                          lambda vr=vr, value=value: self.fmu.setString(vr, [str(value)]))
            else:
                raise SystemError_(f"component {self.name!r}: {name!r} has unsupported type "
                                   f"{v.type}")

    def initialize(self, params: dict, start: float, stop: float) -> None:
        self.call("fmi2SetupExperiment",
                  lambda: self.fmu.setupExperiment(startTime=start, stopTime=stop))
        self.set_parameters(params)
        self.call("fmi2EnterInitializationMode", self.fmu.enterInitializationMode)
        self.call("fmi2ExitInitializationMode", self.fmu.exitInitializationMode)

    def close(self) -> None:
        """fmi2Terminate + fmi2FreeInstance; the shared library stays loaded.

        fmpy's ``freeInstance()`` also unloads the library (dlclose).  A pythonfmu FMU's
        library embeds into this process's interpreter, and objects made through it live
        on until the interpreter finalizes: unloading it corrupted the heap at exit
        (seen as "corrupted double-linked list" after several runs).  So the library is
        kept for the life of the process (``_LOADED``), as a native host would.
        """
        if self.fmu is not None and self.handle is not None:
            raw = self.raw
            try:
                raw["fmi2Terminate"](self.handle)
            except Exception:
                pass
            try:
                raw["fmi2FreeInstance"](self.handle)
            except Exception:
                pass
        self.handle = None
        self.fmu = None
        token = getattr(self, "_log_token", None)
        if token is not None:
            _BY_TOKEN.pop(token, None)
            self._log_token = None


@dataclass
class _Plan:
    """Per-component hot-loop data: value references, buffers, links."""

    comp: FmuComponent
    in_names: list = field(default_factory=list)
    out_names: list = field(default_factory=list)
    int_out_names: list = field(default_factory=list)
    links: list = field(default_factory=list)       # (input index, source plan index, out index)
    injections: list = field(default_factory=list)  # (input index, schedule)


class Master:
    """Runs a ``SystemDescription``.  Use as a context manager (frees every FMU).

    ``record``: extra outputs to record as "component.variable" (every connected output is
    recorded anyway); ``record_every``: decimation of the recorder.
    """

    def __init__(self, system: SystemDescription, *, record=(), record_every: int = 1):
        if int(record_every) != record_every or record_every < 1:
            raise ValueError(f"record_every={record_every!r} must be a positive integer")
        self.system = system
        self.h = float(system.step_size)
        self.record_every = int(record_every)
        self.components: list[FmuComponent] = []
        _LIVE.add(self)
        try:
            self._open(record)
        except BaseException:
            self.close()
            raise

    # --- set-up: everything checked before any step -------------------------
    def _open(self, record) -> None:
        sys_ = self.system
        for c in sys_.components:
            self.components.append(FmuComponent(c.name, c.fmu))
        by_name = {c.name: c for c in self.components}
        for fc in self.components:
            de = fc.md.defaultExperiment
            step = getattr(de, "stepSize", None) if de is not None else None
            fixed = not getattr(fc.md.coSimulation, "canHandleVariableCommunicationStepSize",
                                True)
            if fixed and step is not None and abs(float(step) - self.h) > 1e-12:
                raise SystemError_(f"component {fc.name!r} runs at a fixed step of {step} s, "
                                   f"the system at {self.h} s")
        for c in sys_.components:
            fc = by_name[c.name]
            for pname in c.parameters:
                v = fc.vars.get(pname)
                if v is None:
                    raise SystemError_(f"component {c.name!r}: unknown parameter name "
                                       f"{pname!r}")
        plans = {fc.name: _Plan(fc) for fc in self.components}
        order = [fc.name for fc in self.components]
        for con in sys_.connections:
            src, dst = by_name[con.src], by_name[con.dst]
            sv = src.var(con.src_var, causality="output")
            dv = dst.var(con.dst_var, causality="input")
            if sv.type != dv.type:
                raise SystemError_(f"connection {con}: types {sv.type} and {dv.type} differ")
            su, du = _unit_of(sv), _unit_of(dv)
            if (su or du) and su != du:
                raise SystemError_(f"connection {con}: incompatible units {su!r} -> {du!r}")
            sp, dp = plans[con.src], plans[con.dst]
            if con.src_var not in sp.out_names:
                sp.out_names.append(con.src_var)
            dp.in_names.append(con.dst_var)
            dp.links.append((len(dp.in_names) - 1, order.index(con.src),
                             sp.out_names.index(con.src_var)))
        for inj in sys_.injections:
            dp = plans[inj.component]
            dv = dp.comp.var(inj.variable, causality="input")
            if dv.type != "Real":
                raise SystemError_(f"injection into {inj.component}.{inj.variable}: only Real "
                                   "inputs can be injected")
            dp.in_names.append(inj.variable)
            dp.injections.append((len(dp.in_names) - 1, inj.schedule))
        for item in record:
            cname, _, vname = str(item).partition(".")
            if cname not in plans:
                raise SystemError_(f"record {item!r}: unknown component {cname!r}")
            v = plans[cname].comp.var(vname)
            if v.causality != "output":
                raise SystemError_(f"record {item!r}: only outputs can be recorded")
            if v.type == "Real":
                if vname not in plans[cname].out_names:
                    plans[cname].out_names.append(vname)
            elif vname not in plans[cname].int_out_names:
                plans[cname].int_out_names.append(vname)
        self.plans = [plans[n] for n in order]
        for p in self.plans:
            fc = p.comp
            p.in_vr = (ctypes.c_uint * len(p.in_names))(
                *[fc.vars[n].valueReference for n in p.in_names])
            p.in_buf = (ctypes.c_double * len(p.in_names))()
            p.out_vr = (ctypes.c_uint * len(p.out_names))(
                *[fc.vars[n].valueReference for n in p.out_names])
            p.int_vr = (ctypes.c_uint * len(p.int_out_names))(
                *[fc.vars[n].valueReference for n in p.int_out_names])
            p.int_buf = (ctypes.c_int * len(p.int_out_names))()
        self.channels = ["time"]
        for p in self.plans:
            self.channels += [f"{p.comp.name}.{n}" for n in p.out_names]
        self.inj_channels = [f"{inj.component}.{inj.variable}" for inj in sys_.injections]
        self.int_channels = [f"{p.comp.name}.{n}" for p in self.plans for n in p.int_out_names]

    # --- lifetime -------------------------------------------------------------
    def __enter__(self) -> Master:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for fc in self.components:
            fc.close()

    # --- running ---------------------------------------------------------------
    def _check(self, status: int, plan: _Plan, what: str, t: float) -> None:
        fc = plan.comp
        tail = "; FMU log: " + " | ".join(fc.messages[-5:]) if fc.messages else ""
        raise FmuCallError(f"component {fc.name!r}: {what} returned "
                           f"{_STATUS.get(status, status)} at t={t:.6f} s{tail}")

    def memory_estimate(self, n_steps: int) -> dict:
        """Bytes a run of ``n_steps`` holds in memory: the recording (its row buffer and the
        array made of it at the end) and the injected schedules (their values and, for a
        piecewise-linear load, numpy's temporaries while they are computed)."""
        width = len(self.channels) + len(self.inj_channels) + len(self.int_channels)
        rows = -(-n_steps // self.record_every)
        n_inj = len(self.system.injections)
        return {"rows": rows, "width": width, "recording": 2 * rows * width * 8,
                "injections": n_inj * n_steps * 8 * (1 + _SCHEDULE_TEMPORARIES)}

    def check_memory(self, n_steps: int) -> None:
        """Refuse, before any step, a run whose recording and schedules would exceed
        ``memory_budget()`` (docs/cosim.md, "Memory budget")."""
        est = self.memory_estimate(n_steps)
        need = est["recording"] + est["injections"]
        budget = memory_budget()
        if need > budget:
            gib = 1024 ** 3
            raise SystemError_(
                f"a run of {n_steps} steps ({n_steps * self.h:g} s at {self.h:g} s) needs "
                f"about {need / gib:.2f} GiB: the recording {est['recording'] / gib:.2f} GiB "
                f"({est['rows']} rows x {est['width']} channels x 8 bytes, twice while it is "
                f"saved) and the load schedule {est['injections'] / gib:.2f} GiB; the memory "
                f"budget is {budget / gib:.2f} GiB ({MEMORY_ENV} to change it, record_every "
                "to record fewer rows, or a shorter duration); no step was taken")

    def _read_integers(self, int_reads, vals, t: float) -> None:
        """fmi2GetInteger of the recorded Integer outputs into their row columns."""
        for p, get_int, hdl, vr, c_n, buf, cols in int_reads:
            st = get_int(hdl, vr, c_n, buf)
            if st > 1:
                self._check(st, p, "fmi2GetInteger", t)
            for m, c in cols:
                vals[c] = buf[m]

    def run(self, duration: float, *, parameters: dict | None = None, progress=None,
            progress_every: int = 1000, output: Path | None = None,
            formats=("csv", "npz")) -> Recording:
        """Initialize every component, run ``round(duration / h)`` steps, return the record.

        A second call resets the instances (fmi2Reset) instead of re-instantiating them.
        ``parameters`` ({component: {name: value}}) override the system's values for this
        run.  ``progress(k, n)`` is called every ``progress_every`` steps.  With ``output``
        (a file stem), the recording is saved there (``formats``: CSV and/or NPZ) also when
        the run aborts.
        """
        if not (isinstance(duration, (int, float)) and math.isfinite(duration)
                and duration > 0):
            raise ValueError(f"duration={duration!r} must be a positive finite number")
        h = self.h
        n_steps = int(round(duration / h))
        if abs(n_steps * h - duration) > 1e-9 * max(1.0, duration):
            raise ValueError(f"duration={duration!r} is not a whole number of {h} s steps")
        if output is not None:
            Recording.check_writable(Path(output))
        self.check_memory(n_steps)
        overrides = parameters or {}
        for cname, vals in overrides.items():
            comp = next((p.comp for p in self.plans if p.comp.name == cname), None)
            if comp is None:
                raise SystemError_(f"parameter override for unknown component {cname!r}")
            for pname in vals:
                if pname not in comp.vars:
                    raise SystemError_(f"component {cname!r}: unknown parameter name "
                                       f"{pname!r}")
        _register_log_target()
        for p in self.plans:
            p.comp.messages.clear()
            if p.comp.handle is None:
                p.comp.instantiate()
            else:
                p.comp.call("fmi2Reset", p.comp.fmu.reset)
        for p, c in zip(self.plans, self.system.components, strict=True):
            p.comp.initialize({**c.parameters, **overrides.get(c.name, {})}, 0.0, n_steps * h)
        plans = self.plans
        # One value row for everything recorded: [t, every Real output read, every
        # injected value, every Integer output].  Each component's fmi2GetReal writes
        # straight into its slice and the setters gather inputs from it; a record row is
        # one append of the whole buffer to a bytearray.
        n_out_total = sum(len(p.out_names) for p in plans)
        injections = self.system.injections
        n_inj = len(injections)
        n_int = len(self.int_channels)
        width = 1 + n_out_total + n_inj + n_int
        vals = (ctypes.c_double * width)()
        rows = bytearray()
        append_row = rows.extend
        row_bytes = ctypes.sizeof(vals)
        ptr = ctypes.cast(vals, ctypes.c_void_p).value
        dsize = ctypes.sizeof(ctypes.c_double)
        start = {}
        col = 1
        for i, p in enumerate(plans):
            start[i] = col
            col += len(p.out_names)
        c_inj = col
        # the injected values of every step, computed before the loop (the same floats as
        # schedule(t_k) calls, see _schedule_values)
        inj = []
        for m, injection in enumerate(injections):
            try:
                inj.append((c_inj + m, _schedule_values(injection.schedule, n_steps, h)))
            except Exception as exc:
                raise SystemError_(f"injection into {injection.component}."
                                   f"{injection.variable}: {exc}; no step was taken") from exc
        inj = tuple(inj)
        # Everything the hot loop needs, as tuples of ctypes objects built once; the FMI
        # functions are the argtypes-free ``bare`` ones, so every
        # argument must be a ctypes object of the C type (handle, size_t, double).
        c_t = ctypes.c_double(0.0)   # the communication point, one object for every doStep
        c_h = ctypes.c_double(h)
        reads = []       # fmi2GetReal of a component's outputs into its slice of vals
        setters = []     # gather inputs, fmi2SetReal, read back if direct feedthrough
        doers = []
        for i, p in enumerate(plans):
            fc = p.comp
            bare = fc.bare
            out_ptr = ctypes.cast(ptr + start[i] * dsize, ctypes.POINTER(ctypes.c_double))
            read = (p, bare["fmi2GetReal"], fc.c_handle, p.out_vr, out_ptr,
                    ctypes.c_size_t(len(p.out_names)))
            if p.out_names:
                reads.append(read)
            if p.in_names:
                links = [(j, start[si] + so) for j, si, so in p.links]
                for j, sched in p.injections:  # injected inputs read the value set this step
                    m = next(m for m, inj in enumerate(injections)
                             if inj.schedule is sched and inj.component == fc.name)
                    links.append((j, c_inj + m))
                setters.append((p, bare["fmi2SetReal"], fc.c_handle, p.in_vr, p.in_buf,
                                ctypes.c_size_t(len(p.in_names)), tuple(links),
                                read if p.out_names and fc.feedthrough else None))
            doers.append((p, bare["fmi2DoStep"], fc.c_handle))
        int_reads = []
        col = c_inj + n_inj
        for p in plans:
            if p.int_out_names:
                n = len(p.int_out_names)
                cols = tuple(enumerate(range(col, col + n)))  # (buffer index, row column)
                int_reads.append((p, p.comp.bare["fmi2GetInteger"], p.comp.c_handle, p.int_vr,
                                  ctypes.c_size_t(n), p.int_buf, cols))
                col += n
        jacobi = self.system.algorithm == "jacobi"
        # k >= 1: Jacobi sets every input from the values read after the previous step
        later_setters = tuple(st[:-1] + (None,) for st in setters) if jacobi else setters
        post_reads = tuple(reads) if jacobi else tuple(
            r for r in reads if not r[0].comp.feedthrough)
        active = setters  # step 0: initial values propagated in component order
        k = 0
        t = 0.0
        _SIGINT_SEEN[0] = False
        previous_sigint = _install_sigint()
        t_wall = _time.perf_counter()
        try:
            for p, get_real, hdl, out_vr, out_ptr, n_out in reads:  # after initialization
                st = get_real(hdl, out_vr, n_out, out_ptr)
                if st > 1:
                    self._check(st, p, "fmi2GetReal", 0.0)
            every = self.record_every
            for k in range(n_steps):
                t = k * h
                for col, values in inj:
                    vals[col] = values[k]
                for p, set_real, hdl, in_vr, ib, n_in, links, read_back in active:
                    for j, src in links:
                        ib[j] = vals[src]
                    st = set_real(hdl, in_vr, n_in, ib)
                    if st > 1:
                        self._check(st, p, "fmi2SetReal", t)
                    if read_back is not None:  # direct feedthrough: outputs for these inputs
                        _p, get_real, _h, out_vr, out_ptr, n_out = read_back
                        st = get_real(hdl, out_vr, n_out, out_ptr)
                        if st > 1:
                            self._check(st, p, "fmi2GetReal", t)
                if k % every == 0:
                    vals[0] = t
                    if k == 0 or not jacobi:  # Jacobi: read with the outputs, after doStep
                        self._read_integers(int_reads, vals, t)
                    append_row(vals)
                c_t.value = t
                for p, do_step, hdl in doers:
                    st = do_step(hdl, c_t, c_h, 1)
                    if st > 1:
                        self._check(st, p, f"fmi2DoStep(t={t:.6f}, h={h})", t)
                for p, get_real, hdl, out_vr, out_ptr, n_out in post_reads:
                    st = get_real(hdl, out_vr, n_out, out_ptr)
                    if st > 1:
                        self._check(st, p, "fmi2GetReal", t + h)
                if jacobi and int_reads and (k + 1) % every == 0:
                    self._read_integers(int_reads, vals, t + h)
                active = later_setters
                if progress is not None and (k + 1) % progress_every == 0:
                    progress(k + 1, n_steps)
        except (Exception, KeyboardInterrupt) as exc:
            _restore_sigint(previous_sigint)
            wall = _time.perf_counter() - t_wall
            n_rows = len(rows) // row_bytes
            interrupted = isinstance(exc, KeyboardInterrupt) or _SIGINT_SEEN[0]
            if interrupted:
                why = f"interrupted at t={t:.3f} s; {n_rows} rows kept"
            elif isinstance(exc, FmuCallError):
                why = str(exc)
            else:  # a Python error out of the loop (a progress callback, an FMU call)
                why = f"run stopped at t={t:.6f} s by {type(exc).__name__}: {exc}"
            rec = self._recording(_rows_array(rows, n_rows, width), n_steps, k, wall,
                                  aborted=why)
            if output is not None:
                rec.save(Path(output), formats)
            if interrupted:
                raise RunInterrupted(why, rec) from None
            raise SimulationAborted(why, rec) from (
                None if isinstance(exc, (FmuCallError, KeyboardInterrupt)) else exc)
        _restore_sigint(previous_sigint)
        wall = _time.perf_counter() - t_wall
        rec = self._recording(_rows_array(rows, len(rows) // row_bytes, width), n_steps,
                              n_steps, wall)
        if output is not None:
            rec.save(Path(output), formats)
        return rec

    def _recording(self, data, n_steps, done, wall, aborted=None) -> Recording:
        names = self.channels + self.inj_channels + self.int_channels
        meta = {"step_size": self.h, "algorithm": self.system.algorithm,
                "n_steps": n_steps, "steps_done": done,
                "record_every": self.record_every, "wall_time_s": wall,
                "components": {c.name: str(c.fmu) for c in self.system.components},
                "parameters": {c.name: c.parameters for c in self.system.components},
                "connections": [str(c) for c in self.system.connections]}
        if aborted:
            meta["aborted"] = aborted
        return Recording(names, data, meta)
