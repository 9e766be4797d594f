"""The master's plan of a run, made once before the first step: the value references,
buffers and links of each exchange (``_LoopPlan``, which the hot loop runs, Python or
compiled), the memory budget of the recording and the injected schedules, and the row
buffer's view as an array.
"""

from __future__ import annotations

import array
import ctypes
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, TypeAlias

import numpy as np

from cosim.engine.fmi import (  # the raw FMU layer
    FmuComponent,
)
from cosim.system.description import Connection, SystemDescription, SystemError_
from cosim.system.schedules import on_grid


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
    in_names: list[str] = field(default_factory=list)
    out_names: list[str] = field(default_factory=list)
    int_out_names: list[str] = field(default_factory=list)
    bool_out_names: list[str] = field(default_factory=list)
    #: (input index, source plan index, out index)
    links: list[tuple[int, int, int]] = field(default_factory=list)
    #: the same + (a, b): input = a u + b
    scaled_links: list[tuple[int, int, int, float, float]] = field(default_factory=list)
    injections: list[tuple[int, Callable[[float], float]]] = field(default_factory=list)
    # the value references and buffers, set when the master is wired
    # (``cosim.engine.wiring``); not arguments, not compared, not shown
    in_vr: ctypes.Array[ctypes.c_uint] = field(init=False, repr=False, compare=False)
    in_buf: ctypes.Array[ctypes.c_double] = field(init=False, repr=False, compare=False)
    out_vr: ctypes.Array[ctypes.c_uint] = field(init=False, repr=False, compare=False)
    int_vr: ctypes.Array[ctypes.c_uint] = field(init=False, repr=False, compare=False)
    int_buf: ctypes.Array[ctypes.c_int] = field(init=False, repr=False, compare=False)
    bool_vr: ctypes.Array[ctypes.c_uint] = field(init=False, repr=False, compare=False)
    bool_buf: ctypes.Array[ctypes.c_int] = field(init=False, repr=False, compare=False)


#: an FMI function of the hot loop, called with ctypes arguments (``FmuComponent.bare``:
#: a C function pointer without argtypes, whose restype is C int: the fmi2Status)
FmiFunction: TypeAlias = "Callable[..., int]"
#: a row of the value buffer, and a C array of value references
Doubles: TypeAlias = "ctypes.Array[ctypes.c_double]"
Refs: TypeAlias = "ctypes.Array[ctypes.c_uint]"


class _Read(NamedTuple):
    """fmi2GetReal of a component's outputs into its slice of the value row."""

    plan: _Plan
    get_real: FmiFunction
    handle: ctypes.c_void_p
    vr: Refs
    out_ptr: ctypes._Pointer[ctypes.c_double]
    n: ctypes.c_size_t


class _Set(NamedTuple):
    """Gather a component's inputs from the row, fmi2SetReal, read back if feedthrough."""

    plan: _Plan
    set_real: FmiFunction
    handle: ctypes.c_void_p
    vr: Refs
    buf: Doubles
    n: ctypes.c_size_t
    links: tuple[tuple[int, int], ...]  # (input index, row column)
    read_back: _Read | None
    #: (input index, row column, a, b): unit conversion / transformation
    scaled: tuple[tuple[int, int, float, float], ...] = ()


class _Do(NamedTuple):
    plan: _Plan
    do_step: FmiFunction
    handle: ctypes.c_void_p


class _IntRead(NamedTuple):
    plan: _Plan
    get_integer: FmiFunction
    handle: ctypes.c_void_p
    vr: Refs
    n: ctypes.c_size_t
    buf: ctypes.Array[ctypes.c_int]
    cols: tuple[tuple[int, int], ...]  # (buffer index, row column)


class _Exchange(NamedTuple):
    """An Integer/Boolean connection: fmi2Get* of the source, fmi2Set* of the destination."""

    src: _Plan
    get: FmiFunction
    src_handle: ctypes.c_void_p
    src_vr: Refs
    dst: _Plan
    put: FmiFunction
    dst_handle: ctypes.c_void_p
    dst_vr: Refs
    buf: ctypes.Array[ctypes.c_int]
    boolean: bool
    mapping: dict[int, int] | None
    text: str


#: an Integer/Boolean connection as the wiring resolved it (``Wiring._discrete_connection``):
#: (connection, source, its fmpy ScalarVariable, destination, its variable, value mapping)
Discrete: TypeAlias = (
    "tuple[Connection, FmuComponent, Any, FmuComponent, Any, dict[int, int] | None]"
)


@dataclass
class _LoopPlan:
    """Everything the hot loop needs, built once per run (``Master._loop_plan``)."""

    vals: Doubles  # the value row
    width: int
    row_bytes: int
    injected: tuple[tuple[int, array.array[float]], ...]  # (row column, values of every step)
    reads: tuple[_Read, ...]  # of every component with outputs
    first_setters: tuple[_Set, ...]  # with feedthrough read-backs (step 0, Gauss-Seidel)
    setters: tuple[_Set, ...]  # of steps k >= 1
    doers: tuple[_Do, ...]
    post_reads: tuple[_Read, ...]  # after doStep
    int_reads: tuple[_IntRead, ...]
    jacobi: bool
    discrete: tuple[_Exchange, ...] = ()  # Integer/Boolean connections


@dataclass
class _Progress:
    """Where the loop is (for the abort message and the rows kept)."""

    k: int = 0
    t: float = 0.0


class LoopPlanner:
    """The part of :class:`cosim.engine.master.Master` that turns its open components and
    connections into the run's ``_LoopPlan`` (a mixin: it reads the master's attributes)."""

    # the master's attributes it reads
    h: float
    system: SystemDescription
    plans: list[_Plan]
    int_channels: list[str]
    discrete: list[Discrete]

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
        assert ptr is not None  # a new array is never at NULL
        dsize = ctypes.sizeof(ctypes.c_double)
        start = {}
        col = 1
        for i, p in enumerate(plans):
            start[i] = col
            col += len(p.out_names)
        c_inj = col
        # the injected values of every step, computed before the loop (cosim.system.schedules)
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
