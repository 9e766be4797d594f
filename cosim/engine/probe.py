"""The supervised child's side of a run (``cosim.engine.isolation``): every FMI call of
its components, and the load of each library, marked in shared memory (which component,
which call, the time, in the call or returned); the rows streamed into the mapped row file
(``cosim.engine.streamed``) with their count in its header; a copy of the process that an
FMU forked and that returned into the co-simulation stopped at once and said.
"""

from __future__ import annotations

import os

from cosim.results.recording import PARTIAL_HEADER

#: the FMI calls the probe names (index = code in shared memory)
CALLS = (
    "fmi2Instantiate",
    "fmi2Reset",
    "fmi2SetupExperiment",
    "fmi2SetReal",
    "fmi2SetInteger",
    "fmi2SetBoolean",
    "fmi2SetString",
    "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode",
    "fmi2GetReal",
    "fmi2GetInteger",
    "fmi2GetBoolean",
    "fmi2DoStep",
    "fmi2Terminate",
    "fmi2FreeInstance",
    "the load of its library (dlopen)",
)
#: the pseudo-call of a library's load (fmpy loads it as it makes the instance)
LOAD = CALLS[-1]


_CODE = {name: i for i, name in enumerate(CALLS)}


# shared slots: rows recorded, component index (-1: none), call code, time, in a call (0/1);
# a forked copy that returned into the co-simulation: its component + 1, call, time
_ROWS, _COMP, _CALL, _TIME, _BUSY, _FORK, _FORK_CALL, _FORK_T = range(8)
_SLOTS = 8


class StreamRows:
    """What the master's loop appends its rows to (``extend``): the mapped file after its
    header, the count in the header and in shared memory after each whole row; only in
    the run's own process (a copy an FMU forked is stopped, ``forked``)."""

    def __init__(self, mm, shared, row_bytes: int):
        self.mm, self.shared, self.row_bytes = mm, shared, row_bytes
        self.pos, self.n, self.pid = 0, 0, os.getpid()
        self.count = memoryview(mm)[8:16].cast("q")

    def extend(self, row) -> None:
        if os.getpid() != self.pid:
            forked(self.shared, int(self.shared[_COMP]), int(self.shared[_CALL]))
        end = self.pos + self.row_bytes
        self.mm[PARTIAL_HEADER + self.pos : PARTIAL_HEADER + end] = row
        self.pos = end
        self.n += 1
        self.count[0] = self.n
        self.shared[_ROWS] = self.n

    def __len__(self) -> int:
        return self.pos


def forked(shared, ci: int, code: int, t: float | None = None) -> None:
    """In a copy of the child an FMU forked that returned into the co-simulation: say so
    in shared memory (once) and end this copy without touching anything else."""
    if not shared[_FORK]:
        shared[_FORK_CALL] = code if 0 <= code < len(CALLS) else _CODE["fmi2DoStep"]
        shared[_FORK_T] = shared[_TIME] if t is None else t
        shared[_FORK] = ci + 1
    os._exit(0)


def probe(master, shared, mm) -> None:
    """Mark every FMI call of ``master``'s components in ``shared`` (component, call, time),
    and the load of each library (fmpy loads it as it makes the instance), and stream the
    loop's rows into ``mm``: this process only (the forked child)."""
    pid = os.getpid()
    for ci, fc in enumerate(master.components):
        original_call = fc.call
        original_instantiate = fc.instantiate

        def call(what, fn, t=None, _ci=ci, _orig=original_call):
            code = _CODE.get(what.partition("(")[0], -1)
            shared[_COMP] = _ci
            shared[_CALL] = code
            if t is not None:
                shared[_TIME] = t
            shared[_BUSY] = 1.0
            try:
                return _orig(what, fn, t)
            finally:
                if os.getpid() != pid:
                    forked(shared, _ci, code)
                shared[_BUSY] = 0.0

        def instantiate(_ci=ci, _orig=original_instantiate):
            shared[_COMP] = _ci
            shared[_CALL] = _CODE[LOAD]
            shared[_BUSY] = 1.0
            try:
                return _orig()
            finally:
                shared[_BUSY] = 0.0

        fc.call = call
        fc.instantiate = instantiate
    plan = master._loop_plan
    steps = master._steps

    def loop_plan(n_steps):
        for ci, fc in enumerate(master.components):
            fc.bare = {
                name: _wrap(fn, ci, _CODE[name], shared, pid) for name, fn in fc.bare.items()
            }
        return plan(n_steps)

    def run_steps(loop, n_steps, rows, state, progress, progress_every):
        stream = StreamRows(mm, shared, loop.row_bytes)
        try:
            return steps(loop, n_steps, stream, state, progress, progress_every)
        finally:
            rows.extend(mm[PARTIAL_HEADER : PARTIAL_HEADER + stream.pos])

    master._loop_plan = loop_plan
    master._steps = run_steps


def _wrap(fn, ci: int, code: int, shared, pid: int):
    getpid = os.getpid
    if code == _CODE["fmi2DoStep"]:

        def do_step(handle, t, h, np_, _fn=fn, _s=shared):
            _s[_COMP] = ci
            _s[_CALL] = code
            _s[_TIME] = t.value
            _s[_BUSY] = 1.0
            st = _fn(handle, t, h, np_)
            if getpid() != pid:
                forked(_s, ci, code, t.value)
            _s[_BUSY] = 0.0
            _s[_TIME] = t.value + h.value
            return st

        return do_step

    def other(*args, _fn=fn, _s=shared):
        _s[_COMP] = ci
        _s[_CALL] = code
        _s[_BUSY] = 1.0
        st = _fn(*args)
        if getpid() != pid:
            forked(_s, ci, code)
        _s[_BUSY] = 0.0
        return st

    return other
