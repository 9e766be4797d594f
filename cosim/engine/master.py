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
output at t_k is the value the plant received there.  Both equal ``cosim.engine.direct_loop``
with the same ``algorithm``.

The hot loop calls fmpy's raw ctypes functions with value references resolved once and
preallocated arrays, and checks each status itself.  Where it can, a run takes the same
loop compiled (``cosim/engine/_hot_loop.py``, chosen by ``cosim.engine.compiled_loop``: the same
recording, docs/cosim.md "The compiled loop"); ``_steps`` is the reference.  An FMU
error stops the run with a message naming the component, the FMI call and the time (plus
the FMU's log lines); the rows recorded so far come with the exception
(``SimulationAborted.result``), also on Ctrl-C.
"""

from __future__ import annotations

import ctypes
import logging
import math
import time as _time
from pathlib import Path

from cosim.base.errors import RunInterrupted, SimulationAborted
from cosim.engine import compiled_loop
from cosim.engine.fmi import (  # the raw FMU layer
    STATUS,
    FmuCallError,
    FmuComponent,
    register_log_target,
)
from cosim.engine.lifecycle import (
    _HELD,
    _LIVE,
    _SIGINT_SEEN,
    _install_sigint,
    _restore_sigint,
)
from cosim.engine.plan import (
    _SCHEDULE_TEMPORARIES,
    MEMORY_ENV,
    Discrete,
    LoopPlanner,
    _Exchange,
    _LoopPlan,
    _Plan,
    _Progress,
    _rows_array,
    memory_budget,
)
from cosim.engine.wiring import Wiring
from cosim.results.recording import Recording
from cosim.system.description import SystemDescription, SystemError_

log = logging.getLogger(__name__)


class Master(Wiring, LoopPlanner):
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
        self.discrete: list[Discrete] = []  # Integer/Boolean connections (_discrete_connection)
        self.loop_kind: str | None = None  # the hot loop of the last run (_hot_loop)
        _LIVE.add(self)
        try:
            self._open(record)
        except BaseException:
            self.close()
            raise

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
        # Ctrl-C (and SIGTERM) from here on is taken between FMI calls (_on_sigint): also
        # during the instances' reset and initialization, where pythonfmu would turn a
        # KeyboardInterrupt raised in the FMU's own Python code into fmi2Fatal; after the
        # last step it is held until the recording is saved
        _SIGINT_SEEN[0], _HELD[0] = 0, False
        previous_sigint = _install_sigint()
        try:
            return self._run(n_steps, overrides, progress, progress_every, output, formats)
        finally:
            _HELD[0] = False
            _restore_sigint(previous_sigint)

    def _run(self, n_steps, overrides, progress, progress_every, output, formats) -> Recording:
        self._initialize(n_steps, overrides)
        loop = self._loop_plan(n_steps)
        steps = self._hot_loop(loop)
        rows = bytearray()
        state = _Progress()
        t_wall = _time.perf_counter()
        try:
            steps(loop, n_steps, rows, state, progress, progress_every)
        except (Exception, KeyboardInterrupt) as exc:
            _HELD[0] = True  # the rows are saved whatever signal comes now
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
                raise RunInterrupted(why, rec, _SIGINT_SEEN[0] or 2) from None
            raise SimulationAborted(why, rec) from (
                None if isinstance(exc, (FmuCallError, KeyboardInterrupt)) else exc
            )
        _HELD[0] = True  # the finished run is saved whatever signal comes now
        wall = _time.perf_counter() - t_wall
        rec = self._recording(
            _rows_array(rows, len(rows) // loop.row_bytes, loop.width), n_steps, n_steps, wall
        )
        if output is not None:
            rec.save(Path(output), formats)
        if _SIGINT_SEEN[0]:  # a signal after the last step: the run is whole, but it was said
            raise RunInterrupted(
                f"interrupted at the end of the run (t={n_steps * self.h:.3f}"
                f" s); all {len(rec)} rows kept",
                rec,
                _SIGINT_SEEN[0],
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

    def _hot_loop(self, loop: _LoopPlan):
        """The loop of this run: the compiled one (``cosim/engine/_hot_loop.py`` compiled, the
        same steps over the same FMI functions) where it can run, else ``_steps``, the
        reference (``cosim.engine.compiled_loop``).  Which one ran is in the recording (meta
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
