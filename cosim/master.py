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
between samples (``fmu_src.feedthrough.FeedthroughSlave``), so the plant integrates [t_k, t_k+1]
with the command computed from the samples of t_k-1 (of t_0 for the first step: the
initial values are propagated once, as ecos and libcosim do).  A recorded controller
output at t_k is the value the plant received there.  Both equal ``cosim.direct_loop``
with the same ``algorithm``.

The hot loop calls fmpy's raw ctypes functions with value references resolved once and
preallocated arrays, and checks each status itself.  Where it can, a run takes the same
loop compiled (``cosim/_hot_loop.py``, chosen by ``cosim.compiled_loop``: the same
recording, docs/cosim.md "The compiled loop"); ``_steps`` is the reference.  An FMU
error stops the run with a message naming the component, the FMI call and the time (plus
the FMU's log lines); the rows recorded so far come with the exception
(``SimulationAborted.result``), also on Ctrl-C.
"""

from __future__ import annotations

import atexit
import ctypes
import logging
import math
import os
import sys
import time as _time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import compiled_loop
from .errors import RunInterrupted, SimulationAborted
from .fmi import (  # the raw FMU layer
    STATUS,
    FmuCallError,
    FmuComponent,
    libraries_loaded,
    loaded_library_paths,
    register_log_target,
    remove_extractions,
    unit_of,
)
from .loops import check as check_algebraic_loops
from .recording import Recording
from .schedules import on_grid
from .system import SystemDescription, SystemError_
from .units import UnitMismatch, conversion

log = logging.getLogger(__name__)

_LIVE: weakref.WeakSet = weakref.WeakSet()


def fmu_libraries_loaded() -> bool:
    """True once this process has instantiated an FMU (see ``cosim.cli.main``)."""
    return libraries_loaded() or any(fc.handle is not None for m in _LIVE for fc in m.components)


@atexit.register
def _close_live_masters() -> None:
    """Free FMU instances a caller left open before the interpreter finalizes (pythonfmu
    instances torn down during finalization corrupt the heap)."""
    for m in list(_LIVE):
        m.close()


def exit_if_stock_bridge_loaded(rc: int) -> None:
    """End the process without interpreter finalization once FMUs with pythonfmu's stock
    binary were loaded (``--bridge stock``, or a build without a C++ compiler).

    That binary tears its state down at exit after ``exit()`` destroyed it and
    intermittently corrupted the heap ("corrupted double-linked list", exit -6; pythonfmu
    #228/#229).  The patched binary the build makes by default has no such teardown
    (docs/fmi-build.md, "The FMU binary"): with it the command exits normally.  Every FMU
    has been freed and every file written and closed by now, so the command's work is
    complete: flush and leave with the command's exit code.
    """
    from fmu_build.bridge import is_stock_library  # the build's module: only on this path

    if fmu_libraries_loaded() and any(is_stock_library(path) for path in loaded_library_paths()):
        _close_live_masters()
        remove_extractions()
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)


_SIGINT_SEEN = [False]


def _on_sigint(signum, frame):
    """SIGINT during a run: remembered; the run loop raises KeyboardInterrupt at the end of
    the step, between FMI calls.  Raised inside an FMU's own Python code (a pythonfmu FMU
    runs in this interpreter), it would become fmi2Fatal there and leave the instance in
    pythonfmu's broken state; a second SIGINT raises at once."""
    if _SIGINT_SEEN[0]:
        raise KeyboardInterrupt
    _SIGINT_SEEN[0] = True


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


def _rows_array(rows: bytearray, n_rows: int, width: int) -> np.ndarray:
    """The first ``n_rows`` complete rows of the record buffer, as an owned array."""
    return np.frombuffer(rows, dtype=np.float64, count=n_rows * width).reshape(n_rows, width).copy()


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
        return int(MEMORY_BUDGET_GIB * 1024**3)
    try:
        gib = float(text)
    except ValueError:
        gib = math.nan
    if not (math.isfinite(gib) and gib > 0):
        raise SystemError_(f"{MEMORY_ENV}={text!r}: expected a positive number of GiB")
    return int(gib * 1024**3)


@dataclass
class _Plan:
    """Per-component hot-loop data: value references, buffers, links."""

    comp: FmuComponent
    in_names: list = field(default_factory=list)
    out_names: list = field(default_factory=list)
    int_out_names: list = field(default_factory=list)
    bool_out_names: list = field(default_factory=list)
    links: list = field(default_factory=list)  # (input index, source plan index, out index)
    scaled_links: list = field(default_factory=list)  # the same + (a, b): input = a u + b
    injections: list = field(default_factory=list)  # (input index, schedule)


class _Read(NamedTuple):
    """fmi2GetReal of a component's outputs into its slice of the value row."""

    plan: _Plan
    get_real: object
    handle: object
    vr: object
    out_ptr: object
    n: object


class _Set(NamedTuple):
    """Gather a component's inputs from the row, fmi2SetReal, read back if feedthrough."""

    plan: _Plan
    set_real: object
    handle: object
    vr: object
    buf: object
    n: object
    links: tuple  # (input index, row column)
    read_back: _Read | None
    scaled: tuple = ()  # (input index, row column, a, b): unit conversion / transformation


class _Do(NamedTuple):
    plan: _Plan
    do_step: object
    handle: object


class _IntRead(NamedTuple):
    plan: _Plan
    get_integer: object
    handle: object
    vr: object
    n: object
    buf: object
    cols: tuple  # (buffer index, row column)


class _Exchange(NamedTuple):
    """An Integer/Boolean connection: fmi2Get* of the source, fmi2Set* of the destination."""

    src: _Plan
    get: object
    src_handle: object
    src_vr: object
    dst: _Plan
    put: object
    dst_handle: object
    dst_vr: object
    buf: object
    boolean: bool
    mapping: dict | None
    text: str


@dataclass
class _LoopPlan:
    """Everything the hot loop needs, built once per run (``Master._loop_plan``)."""

    vals: object  # the value row (ctypes double array)
    width: int
    row_bytes: int
    injected: tuple  # (row column, values of every step)
    reads: tuple  # _Read of every component with outputs
    first_setters: tuple  # _Set, with feedthrough read-backs (step 0, Gauss-Seidel)
    setters: tuple  # _Set of steps k >= 1
    doers: tuple  # _Do
    post_reads: tuple  # _Read after doStep
    int_reads: tuple  # _IntRead
    jacobi: bool
    discrete: tuple = ()  # _Exchange: Integer/Boolean connections


@dataclass
class _Progress:
    """Where the loop is (for the abort message and the rows kept)."""

    k: int = 0
    t: float = 0.0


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
        self.discrete: list = []  # Integer/Boolean connections (_discrete_connection)
        self.loop_kind: str | None = None  # the hot loop of the last run (_hot_loop)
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
        # every step is the constant self.h: what an FMU without
        # canHandleVariableCommunicationStepSize needs; its DefaultExperiment stepSize is
        # a default, not a requirement (FMI 2.0), so another constant step is the FMU's call
        for c in sys_.components:
            fc = by_name[c.name]
            for pname in c.parameters:
                v = fc.vars.get(pname)
                if v is None:
                    raise SystemError_(f"component {c.name!r}: unknown parameter name {pname!r}")
                fc.check_value(pname, c.parameters[pname])  # e.g. an Integer past 32 bits
        plans = {fc.name: _Plan(fc) for fc in self.components}
        order = [fc.name for fc in self.components]
        for con in sys_.connections:
            src, dst = by_name[con.src], by_name[con.dst]
            try:
                sv = src.var(con.src_var, causality="output")
                dv = dst.var(con.dst_var, causality="input")
            except SystemError_ as exc:
                raise SystemError_(f"connection {con}: {exc}") from None
            if sv.type != dv.type:
                raise SystemError_(f"connection {con}: types {sv.type} and {dv.type} differ")
            if sv.type != "Real":  # Integer, Enumeration, Boolean: exchanged by value
                self._discrete_connection(con, src, sv, dst, dv)
                continue
            if con.mapping:
                raise SystemError_(
                    f"connection {con}: a mapping transformation applies to "
                    "Integer and Boolean connections, this one is Real"
                )
            su, du = unit_of(sv), unit_of(dv)
            a, b = 1.0, 0.0
            if con.convert_units and (su or du) and su != du:
                try:
                    a, b = conversion(su, src.unit_defs, du, dst.unit_defs)
                except UnitMismatch as exc:
                    raise SystemError_(
                        f"connection {con}: incompatible units {su!r} -> {du!r} ({exc})"
                    ) from None
            a, b = con.factor * a, con.factor * b + con.offset  # SSP: conversion first
            sp, dp = plans[con.src], plans[con.dst]
            if con.src_var not in sp.out_names:
                sp.out_names.append(con.src_var)
            dp.in_names.append(con.dst_var)
            link = (len(dp.in_names) - 1, order.index(con.src), sp.out_names.index(con.src_var))
            if (a, b) == (1.0, 0.0):
                dp.links.append(link)
            else:
                dp.scaled_links.append((*link, a, b))

        check_algebraic_loops(sys_, by_name)  # Gauss-Seidel refuses a cycle, Jacobi warns
        for inj in sys_.injections:
            dp = plans[inj.component]
            try:
                dv = dp.comp.var(inj.variable, causality="input")
            except SystemError_ as exc:
                raise SystemError_(
                    f"the master's load schedule goes into {inj.component}.{inj.variable}: {exc}"
                ) from None
            if dv.type != "Real":
                raise SystemError_(
                    f"injection into {inj.component}.{inj.variable}: only Real "
                    "inputs can be injected"
                )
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
            elif v.type == "Boolean":
                if vname not in plans[cname].bool_out_names:
                    plans[cname].bool_out_names.append(vname)
            elif v.type in ("Integer", "Enumeration"):
                if vname not in plans[cname].int_out_names:
                    plans[cname].int_out_names.append(vname)
            else:
                raise SystemError_(
                    f"record {item!r}: {v.type} outputs cannot be recorded "
                    "(Real, Integer, Enumeration, Boolean)"
                )
        self.plans = [plans[n] for n in order]
        for p in self.plans:
            fc = p.comp
            p.in_vr = (ctypes.c_uint * len(p.in_names))(
                *[fc.vars[n].valueReference for n in p.in_names]
            )
            p.in_buf = (ctypes.c_double * len(p.in_names))()
            p.out_vr = (ctypes.c_uint * len(p.out_names))(
                *[fc.vars[n].valueReference for n in p.out_names]
            )
            p.int_vr = (ctypes.c_uint * len(p.int_out_names))(
                *[fc.vars[n].valueReference for n in p.int_out_names]
            )
            p.int_buf = (ctypes.c_int * len(p.int_out_names))()
            p.bool_vr = (ctypes.c_uint * len(p.bool_out_names))(
                *[fc.vars[n].valueReference for n in p.bool_out_names]
            )
            p.bool_buf = (ctypes.c_int * len(p.bool_out_names))()
        self.channels = ["time"]
        for p in self.plans:
            self.channels += [f"{p.comp.name}.{n}" for n in p.out_names]
        self.inj_channels = [f"{inj.component}.{inj.variable}" for inj in sys_.injections]
        self.int_channels = [
            f"{p.comp.name}.{n}" for p in self.plans for n in (*p.int_out_names, *p.bool_out_names)
        ]

    def _discrete_connection(self, con, src, sv, dst, dv) -> None:
        """An Integer, Enumeration or Boolean connection: the destination's input is set
        from the source's output at the start of every step (values after the previous
        step, in both algorithms), through the connection's mapping (SSP's
        Integer/BooleanMappingTransformation; values not mapped pass unchanged)."""
        if sv.type not in ("Integer", "Enumeration", "Boolean"):
            raise SystemError_(
                f"connection {con}: {sv.type} connections are not supported "
                "(Real, Integer, Enumeration, Boolean)"
            )
        if (con.factor, con.offset) != (1.0, 0.0):
            raise SystemError_(
                f"connection {con}: a linear transformation applies to Real "
                f"connections, this one is {sv.type}"
            )
        mapping = {}
        for a, b in con.mapping:
            if sv.type == "Boolean":
                if not (isinstance(a, bool) and isinstance(b, bool)):
                    raise SystemError_(
                        f"connection {con}: Boolean mapping {a!r} -> {b!r}: expected true/false"
                    )
                mapping[int(a)] = int(b)
            else:
                if (
                    isinstance(a, bool)
                    or isinstance(b, bool)
                    or not (isinstance(a, int) and isinstance(b, int))
                ):
                    raise SystemError_(
                        f"connection {con}: Integer mapping {a!r} -> {b!r}: expected integers"
                    )
                mapping[a] = b
        self.discrete.append((con, src, sv, dst, dv, mapping or None))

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
        raise plan.comp.error(what, f"returned {STATUS.get(status, status)}", t)

    def memory_estimate(self, n_steps: int) -> dict:
        """Bytes a run of ``n_steps`` holds in memory: the recording (its row buffer and the
        array made of it at the end) and the injected schedules (their values and, for a
        piecewise-linear load, numpy's temporaries while they are computed)."""
        width = len(self.channels) + len(self.inj_channels) + len(self.int_channels)
        rows = -(-n_steps // self.record_every)
        n_inj = len(self.system.injections)
        return {
            "rows": rows,
            "width": width,
            "recording": 2 * rows * width * 8,
            "injections": n_inj * n_steps * 8 * (1 + _SCHEDULE_TEMPORARIES),
        }

    def check_memory(self, n_steps: int) -> None:
        """Refuse, before any step, a run whose recording and schedules would exceed
        ``memory_budget()`` (docs/cosim.md, "Memory budget")."""
        est = self.memory_estimate(n_steps)
        need = est["recording"] + est["injections"]
        budget = memory_budget()
        if need > budget:
            gib = 1024**3
            raise SystemError_(
                f"a run of {n_steps} steps ({n_steps * self.h:g} s at {self.h:g} s) needs "
                f"about {need / gib:.2f} GiB: the recording {est['recording'] / gib:.2f} GiB "
                f"({est['rows']} rows x {est['width']} channels x 8 bytes, twice while it is "
                f"saved) and the load schedule {est['injections'] / gib:.2f} GiB; the memory "
                f"budget is {budget / gib:.2f} GiB ({MEMORY_ENV} to change it, record_every "
                "to record fewer rows, or a shorter duration); no step was taken"
            )

    def _read_integers(self, int_reads, vals, t: float) -> None:
        """fmi2GetInteger of the recorded Integer outputs into their row columns."""
        for p, get_int, hdl, vr, c_n, buf, cols in int_reads:
            st = get_int(hdl, vr, c_n, buf)
            if st > 1:
                self._check(st, p, "fmi2GetInteger", t)
            for m, c in cols:
                vals[c] = buf[m]

    def run(
        self,
        duration: float,
        *,
        parameters: dict | None = None,
        progress=None,
        progress_every: int = 1000,
        output: Path | None = None,
        formats=("csv", "npz"),
    ) -> Recording:
        """Initialize every component, run ``round(duration / h)`` steps, return the record.

        A second call resets the instances (fmi2Reset) instead of re-instantiating them.
        ``parameters`` ({component: {name: value}}) override the system's values for this
        run.  ``progress(k, n)`` is called every ``progress_every`` steps.  With ``output``
        (a file stem), the recording is saved there (``formats``: CSV and/or NPZ) also when
        the run aborts.
        """
        n_steps, overrides = self._check_run(duration, parameters, output)
        # Ctrl-C from here on is taken between FMI calls (_on_sigint): also during the
        # instances' reset and initialization, where pythonfmu would turn a
        # KeyboardInterrupt raised in the FMU's own Python code into fmi2Fatal
        _SIGINT_SEEN[0] = False
        previous_sigint = _install_sigint()
        try:
            self._initialize(n_steps, overrides)
            loop = self._loop_plan(n_steps)
            steps = self._hot_loop(loop)
        except BaseException:
            _restore_sigint(previous_sigint)
            raise
        rows = bytearray()
        state = _Progress()
        t_wall = _time.perf_counter()
        try:
            steps(loop, n_steps, rows, state, progress, progress_every)
        except (Exception, KeyboardInterrupt) as exc:
            _restore_sigint(previous_sigint)
            wall = _time.perf_counter() - t_wall
            n_rows = len(rows) // loop.row_bytes
            t = state.t
            interrupted = isinstance(exc, KeyboardInterrupt) or _SIGINT_SEEN[0]
            if interrupted:
                why = f"interrupted at t={t:.3f} s; {n_rows} rows kept"
            elif isinstance(exc, FmuCallError):
                why = str(exc)
            else:  # a Python error out of the loop (a progress callback, an FMU call)
                why = f"run stopped at t={t:.6f} s by {type(exc).__name__}: {exc}"
            rec = self._recording(
                _rows_array(rows, n_rows, loop.width), n_steps, state.k, wall, aborted=why
            )
            if output is not None:
                rec.save(Path(output), formats)
            if interrupted:
                raise RunInterrupted(why, rec) from None
            raise SimulationAborted(why, rec) from (
                None if isinstance(exc, (FmuCallError, KeyboardInterrupt)) else exc
            )
        _restore_sigint(previous_sigint)
        wall = _time.perf_counter() - t_wall
        rec = self._recording(
            _rows_array(rows, len(rows) // loop.row_bytes, loop.width), n_steps, n_steps, wall
        )
        if output is not None:
            rec.save(Path(output), formats)
        if _SIGINT_SEEN[0]:  # Ctrl-C after the last step: the run is whole, but it was said
            raise RunInterrupted(
                f"interrupted at the end of the run (t={n_steps * self.h:.3f}"
                f" s); all {len(rec)} rows kept",
                rec,
            )
        return rec

    # --- the parts of a run ---------------------------------------------------------
    def _check_run(self, duration, parameters, output) -> tuple[int, dict]:
        """Everything checked before an FMU is touched: (n_steps, parameter overrides)."""
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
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
                    raise SystemError_(f"component {cname!r}: unknown parameter name {pname!r}")
        return n_steps, overrides

    def _initialize(self, n_steps: int, overrides: dict) -> None:
        """Instantiate (or fmi2Reset) every component, set its parameters, initialize."""
        register_log_target()
        for p in self.plans:
            p.comp.messages.clear()
            if p.comp.handle is None:
                p.comp.instantiate()
            else:
                p.comp.call("fmi2Reset", p.comp.fmu.reset)
        for p, c in zip(self.plans, self.system.components, strict=True):
            p.comp.initialize({**c.parameters, **overrides.get(c.name, {})}, 0.0, n_steps * self.h)

    def _loop_plan(self, n_steps: int) -> _LoopPlan:
        """What the hot loop needs, built once: the value row, the injected values of
        every step, and per component its raw FMI calls with their ctypes arguments.

        One value row holds everything recorded: [t, every Real output read, every
        injected value, every Integer output].  Each component's fmi2GetReal writes
        straight into its slice and the setters gather inputs from it; a record row is one
        append of the whole row to a bytearray.  The FMI functions are the argtypes-free
        ``bare`` ones, so every argument is a ctypes object of the C type (handle, size_t,
        double), built here.
        """
        h = self.h
        plans = self.plans
        injections = self.system.injections
        n_out_total = sum(len(p.out_names) for p in plans)
        width = 1 + n_out_total + len(injections) + len(self.int_channels)
        vals = (ctypes.c_double * width)()
        ptr = ctypes.cast(vals, ctypes.c_void_p).value
        dsize = ctypes.sizeof(ctypes.c_double)
        start = {}
        col = 1
        for i, p in enumerate(plans):
            start[i] = col
            col += len(p.out_names)
        c_inj = col
        # the injected values of every step, computed before the loop (cosim.schedules)
        inj = []
        for m, injection in enumerate(injections):
            try:
                inj.append((c_inj + m, on_grid(injection.schedule, n_steps, h)))
            except Exception as exc:
                raise SystemError_(
                    f"injection into {injection.component}."
                    f"{injection.variable}: {exc}; no step was taken"
                ) from exc
        reads, setters, doers = [], [], []
        for i, p in enumerate(plans):
            fc = p.comp
            bare = fc.bare
            out_ptr = ctypes.cast(ptr + start[i] * dsize, ctypes.POINTER(ctypes.c_double))
            read = _Read(
                p,
                bare["fmi2GetReal"],
                fc.c_handle,
                p.out_vr,
                out_ptr,
                ctypes.c_size_t(len(p.out_names)),
            )
            if p.out_names:
                reads.append(read)
            if p.in_names:
                links = [(j, start[si] + so) for j, si, so in p.links]
                for j, sched in p.injections:  # injected inputs read the value set this step
                    m = next(
                        m
                        for m, inj_ in enumerate(injections)
                        if inj_.schedule is sched and inj_.component == fc.name
                    )
                    links.append((j, c_inj + m))
                scaled = tuple((j, start[si] + so, a, b) for j, si, so, a, b in p.scaled_links)
                setters.append(
                    _Set(
                        p,
                        bare["fmi2SetReal"],
                        fc.c_handle,
                        p.in_vr,
                        p.in_buf,
                        ctypes.c_size_t(len(p.in_names)),
                        tuple(links),
                        read if p.out_names and fc.feedthrough else None,
                        scaled,
                    )
                )
            doers.append(_Do(p, bare["fmi2DoStep"], fc.c_handle))
        int_reads = []
        col = c_inj + len(injections)
        for p in plans:
            for names, get, vr, buf in (
                (p.int_out_names, "fmi2GetInteger", p.int_vr, p.int_buf),
                (p.bool_out_names, "fmi2GetBoolean", p.bool_vr, p.bool_buf),
            ):
                if names:
                    n = len(names)
                    cols = tuple(enumerate(range(col, col + n)))  # (buffer index, column)
                    int_reads.append(
                        _IntRead(
                            p, p.comp.bare[get], p.comp.c_handle, vr, ctypes.c_size_t(n), buf, cols
                        )
                    )
                    col += n
        by_comp = {p.comp.name: p for p in plans}
        discrete = []
        for con, src, sv, dst, dv, mapping in self.discrete:
            kind = "Boolean" if sv.type == "Boolean" else "Integer"
            discrete.append(
                _Exchange(
                    by_comp[src.name],
                    src.bare[f"fmi2Get{kind}"],
                    src.c_handle,
                    (ctypes.c_uint * 1)(sv.valueReference),
                    by_comp[dst.name],
                    dst.bare[f"fmi2Set{kind}"],
                    dst.c_handle,
                    (ctypes.c_uint * 1)(dv.valueReference),
                    (ctypes.c_int * 1)(),
                    kind == "Boolean",
                    mapping,
                    str(con),
                )
            )
        jacobi = self.system.algorithm == "jacobi"
        return _LoopPlan(
            vals=vals,
            width=width,
            row_bytes=ctypes.sizeof(vals),
            injected=tuple(inj),
            reads=tuple(reads),
            first_setters=tuple(setters),
            # k >= 1: Jacobi sets every input from the values read after the previous step
            setters=tuple(st._replace(read_back=None) for st in setters)
            if jacobi
            else tuple(setters),
            doers=tuple(doers),
            post_reads=tuple(reads)
            if jacobi
            else tuple(r for r in reads if not r.plan.comp.feedthrough),
            int_reads=tuple(int_reads),
            jacobi=jacobi,
            discrete=tuple(discrete),
        )

    def _hot_loop(self, loop: _LoopPlan):
        """The loop of this run: the compiled one (``cosim/_hot_loop.py`` compiled, the
        same steps over the same FMI functions) where it can run, else ``_steps``, the
        reference (``cosim.compiled_loop``).  Which one ran is in the recording (meta
        "loop")."""
        fast, self.loop_kind = compiled_loop.for_run(self, loop)
        if fast is None:
            return self._steps
        return lambda loop, n_steps, rows, state, progress, progress_every: fast.run(
            n_steps, rows, state, progress, progress_every, _SIGINT_SEEN
        )

    def _steps(
        self,
        loop: _LoopPlan,
        n_steps: int,
        rows: bytearray,
        state: _Progress,
        progress,
        progress_every: int,
    ) -> None:
        """The hot loop (module docstring): every value it touches is a local."""
        h = self.h
        vals = loop.vals
        append_row = rows.extend
        inj = loop.injected
        doers, post_reads, int_reads = loop.doers, loop.post_reads, loop.int_reads
        jacobi = loop.jacobi
        later_setters = loop.setters
        active = loop.first_setters  # step 0: initial values propagated in component order
        c_t = ctypes.c_double(0.0)  # the communication point, one object for every doStep
        c_h = ctypes.c_double(h)
        check = self._check
        sigint = _SIGINT_SEEN
        discrete = loop.discrete
        c_one = ctypes.c_size_t(1)
        for p, get_real, hdl, out_vr, out_ptr, n_out in loop.reads:  # after initialization
            st = get_real(hdl, out_vr, n_out, out_ptr)
            if st > 1:
                check(st, p, "fmi2GetReal", 0.0)
        every = self.record_every
        k, t = 0, 0.0
        try:
            for k in range(n_steps):
                t = k * h
                for col, values in inj:
                    vals[col] = values[k]
                for ex in discrete:  # Integer/Boolean connections (_discrete_connection)
                    self._exchange(ex, c_one, t)
                for p, set_real, hdl, in_vr, ib, n_in, links, read_back, scaled in active:
                    for j, src in links:
                        ib[j] = vals[src]
                    for j, src, a, b in scaled:
                        ib[j] = a * vals[src] + b
                    st = set_real(hdl, in_vr, n_in, ib)
                    if st > 1:
                        check(st, p, "fmi2SetReal", t)
                    if read_back is not None:  # direct feedthrough: outputs for these inputs
                        _p, get_real, _h, out_vr, out_ptr, n_out = read_back
                        st = get_real(hdl, out_vr, n_out, out_ptr)
                        if st > 1:
                            check(st, p, "fmi2GetReal", t)
                if k % every == 0:
                    vals[0] = t
                    if k == 0 or not jacobi:  # Jacobi: read with the outputs, after doStep
                        self._read_integers(int_reads, vals, t)
                    append_row(vals)
                c_t.value = t
                for p, do_step, hdl in doers:
                    st = do_step(hdl, c_t, c_h, 1)
                    if st > 1:
                        check(st, p, f"fmi2DoStep(t={t:.6f}, h={h})", t)
                for p, get_real, hdl, out_vr, out_ptr, n_out in post_reads:
                    st = get_real(hdl, out_vr, n_out, out_ptr)
                    if st > 1:
                        check(st, p, "fmi2GetReal", t + h)
                if jacobi and int_reads and (k + 1) % every == 0:
                    self._read_integers(int_reads, vals, t + h)
                if sigint[0]:  # Ctrl-C arrived during the step (_on_sigint)
                    raise KeyboardInterrupt
                active = later_setters
                if progress is not None and (k + 1) % progress_every == 0:
                    progress(k + 1, n_steps)
        finally:  # where the loop was, for an abort message and the rows kept
            state.k, state.t = k, t

    def _exchange(self, ex: _Exchange, c_one, t: float) -> None:
        st = ex.get(ex.src_handle, ex.src_vr, c_one, ex.buf)
        if st > 1:
            self._check(
                st, ex.src, f"fmi2Get{'Boolean' if ex.boolean else 'Integer'} ({ex.text})", t
            )
        if ex.boolean:
            ex.buf[0] = 1 if ex.buf[0] else 0
        if ex.mapping is not None:
            ex.buf[0] = ex.mapping.get(ex.buf[0], ex.buf[0])
        st = ex.put(ex.dst_handle, ex.dst_vr, c_one, ex.buf)
        if st > 1:
            self._check(
                st, ex.dst, f"fmi2Set{'Boolean' if ex.boolean else 'Integer'} ({ex.text})", t
            )

    def _recording(self, data, n_steps, done, wall, aborted=None) -> Recording:
        names = self.channels + self.inj_channels + self.int_channels
        meta = {
            "step_size": self.h,
            "algorithm": self.system.algorithm,
            "n_steps": n_steps,
            "steps_done": done,
            "record_every": self.record_every,
            "wall_time_s": wall,
            "loop": self.loop_kind,
            "components": {c.name: str(c.fmu) for c in self.system.components},
            "parameters": {c.name: c.parameters for c in self.system.components},
            "connections": [str(c) for c in self.system.connections],
        }
        if aborted:
            meta["aborted"] = aborted
        return Recording(names, data, meta)
