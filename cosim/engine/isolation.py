"""Supervised runs: a foreign FMU cannot take the command down with it.

A user's FMU (an SSP archive's components, a scenario's ``[components.<role>]``) is native
code loaded into the process that steps it.  It can segfault, call ``exit()``, spin
forever in ``fmi2DoStep`` (where Python's Ctrl-C handler cannot run) or ``abort()``.  So
such a run steps in a child process (``multiprocessing``, forked: the child inherits the
master the parent has already checked, no FMU library is loaded before the fork), and the
parent supervises it:

* the child streams every recorded row, as it is recorded, into a file mapped into memory
  (``<out>/<stem>.partial.f64`` beside the recording, or a scratch file without --out),
  and counts the rows in shared memory; its FMI calls mark, in the same shared memory,
  which component is in which FMI call at which communication point;
* the parent waits for the child's answer, and meanwhile for its death, for the wall-clock
  limit (``timeout``) and for Ctrl-C.  A child that dies (a signal, or ``exit()`` inside an
  FMU) or does not answer in time gives ``SimulationAborted`` naming the component, the
  FMI call and the simulation time; Ctrl-C kills the child at once (whatever it is doing)
  and gives ``RunInterrupted``.  Either way the rows up to the last completed step come
  with the exception and are saved to ``output``, as an in-process run does.

Our own FMUs run in-process by default (``benchmarks/bench_isolation.py`` measures what the
isolation costs per step); ``Supervision(isolate=True)`` (``--isolate``) isolates them too.
An in-process run still honours ``timeout``, between steps.
"""

from __future__ import annotations

import ctypes
import json
import mmap
import os
import signal
import time
from pathlib import Path

import numpy as np

from cosim.base.errors import CosimError, RunInterrupted, SimulationAborted
from cosim.base.fsio import OutputError
from cosim.engine.fmi import scratch_folder
from cosim.engine.supervision import RunTimeout, Supervision
from cosim.results.recording import Recording

#: how often the parent looks at the child [s]
_POLL_S = 0.05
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
)


_CODE = {name: i for i, name in enumerate(CALLS)}


# shared slots: rows recorded, component index (-1: none), call code, time, in a call (0/1)
_ROWS, _COMP, _CALL, _TIME, _BUSY = range(5)


_SIGNAL_WHAT: dict[int, str] = {
    signal.SIGSEGV: "a segmentation fault",
    signal.SIGABRT: "abort()",
    signal.SIGBUS: "a bus error",
    signal.SIGFPE: "a floating-point exception",
    signal.SIGILL: "an illegal instruction",
    signal.SIGKILL: "SIGKILL",
    signal.SIGTERM: "SIGTERM",
}


def run_master(
    master,
    duration: float,
    *,
    foreign: bool,
    supervision: Supervision | None,
    output=None,
    formats=("npz",),
    progress=None,
    progress_every: int = 1000,
    parameters=None,
) -> Recording:
    """``master.run(...)``, in a supervised child process when ``foreign`` (a user's FMU
    is in the system) or ``supervision.isolate``; in-process otherwise."""
    sup = supervision or Supervision()
    if foreign or sup.isolate:
        return _run_isolated(
            master,
            duration,
            sup.timeout,
            output=output,
            formats=formats,
            progress=progress,
            progress_every=progress_every,
            parameters=parameters,
        )
    if sup.timeout is None:
        return master.run(
            duration,
            parameters=parameters,
            progress=progress,
            progress_every=progress_every,
            output=output,
            formats=formats,
        )
    deadline = time.monotonic() + sup.timeout
    every = max(1, min(progress_every, int(round(0.1 / master.h)) or 1))

    def watched(k, n):
        if time.monotonic() > deadline:
            raise RunTimeout(
                f"no end within --timeout {sup.timeout:g} s (wall clock); "
                f"stopped at t={k * master.h:.6f} s"
            )
        if progress is not None and k % progress_every == 0:
            progress(k, n)

    try:
        return master.run(
            duration,
            parameters=parameters,
            progress=watched,
            progress_every=every,
            output=output,
            formats=formats,
        )
    except SimulationAborted as exc:
        if isinstance(exc.__cause__, RunTimeout) or "RunTimeout" in str(exc):
            raise RunTimeout(str(exc.__cause__ or exc), exc.result) from None
        raise


def _stream_file(output, n_rows: int, width: int) -> tuple[Path, bool]:
    """The mapped row file: beside the recording (kept if the parent is killed), else in the
    scratch folder; its space reserved up front (a full disk is an error here, not a
    SIGBUS in the child)."""

    if output is not None:
        stem = Path(output)
        path, scratch = stem.with_name(stem.name + ".partial.f64"), False
    else:
        path, scratch = scratch_folder("rows_") / "rows.f64", True
    size = max(1, n_rows * width * 8)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            os.ftruncate(fd, size)
            if hasattr(os, "posix_fallocate"):
                try:
                    os.posix_fallocate(fd, 0, size)
                except OSError as exc:
                    if exc.errno not in (95, 22):  # EOPNOTSUPP/EINVAL: the FS cannot
                        raise
        finally:
            os.close(fd)
    except OSError as exc:
        raise OutputError(
            f"cannot reserve {size / 1024**2:.1f} MiB for the rows in {path}: {exc.strerror or exc}"
        ) from None
    return path, scratch


def _run_isolated(
    master, duration, timeout, *, output, formats, progress, progress_every, parameters
) -> Recording:
    import multiprocessing as mp

    n_steps, _ = master._check_run(duration, parameters, output)
    names = master.channels + master.inj_channels + master.int_channels
    width = len(names)
    n_rows = -(-n_steps // master.record_every)
    path, scratch = _stream_file(output, n_rows, width)
    if output is not None:
        Path(str(path)[:-4] + ".json").write_text(
            json.dumps(
                {
                    "names": names,
                    "dtype": "float64",
                    "row_width": width,
                    "note": "rows streamed while the run was going; rows recorded = the count of "
                    "complete rows (file size / 8 / row_width holds reserved space)",
                }
            )
        )
    ctx = mp.get_context("fork")
    shared = ctx.RawArray(ctypes.c_double, 5)
    shared[_COMP] = -1
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(
        target=_child,
        name="emla-cosim run",
        daemon=True,
        args=(
            master,
            duration,
            parameters,
            progress,
            progress_every,
            path,
            n_rows * width * 8,
            shared,
            send,
        ),
    )
    t_wall = time.perf_counter()
    child.start()
    send.close()
    msg, why, interrupted = None, None, False
    try:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if recv.poll(_POLL_S):
                try:
                    msg = recv.recv()
                except EOFError:  # the child closed its end without a word
                    msg = None
                break
            if not child.is_alive():
                if recv.poll(0):
                    msg = recv.recv()
                break
            if deadline is not None and time.monotonic() > deadline:
                child.kill()
                why = (
                    f"no end within --timeout {timeout:g} s (wall clock): "
                    f"{_where(master, shared, 'was in')}; the run was stopped"
                )
                break
    except KeyboardInterrupt:
        child.kill()
        interrupted = True
    finally:
        child.join(5)
        if child.is_alive():
            child.kill()
            child.join(5)
        recv.close()
    wall = time.perf_counter() - t_wall
    data = _rows(path, int(shared[_ROWS]), width)
    done_steps = min(n_steps, int(round(shared[_TIME] / master.h)))
    exc: type[SimulationAborted] | None = None
    if interrupted:
        why = (
            f"interrupted at t={shared[_TIME]:.3f} s ({_where(master, shared, 'was in')}); "
            f"{len(data)} rows kept"
        )
        exc = RunInterrupted
    elif why is not None:
        exc = RunTimeout
    elif msg is None:
        code = child.exitcode
        how = (
            f"the process ended with exit status {code} inside the FMU (exit() called?)"
            if code is not None and code >= 0
            else f"the process was killed by {_SIGNAL_WHAT.get(-code, f'signal {-code}')}"
            if code is not None
            else "the process vanished"
        )
        why = f"{_where(master, shared, 'in')}: {how}; the run did not finish"
        exc = SimulationAborted
    elif msg[0] == "error":
        _cleanup(path, scratch, output)
        raise msg[1]
    elif msg[0] == "aborted":
        why, meta, interrupted_child = msg[1], msg[2], msg[3]
        rec = Recording(names, data, meta)
        _save(rec, output, formats, path, scratch)
        raise (RunInterrupted if interrupted_child else SimulationAborted)(why, rec)
    if exc is not None:
        assert why is not None  # each branch that sets exc says why
        rec = master._recording(data, n_steps, done_steps, wall, aborted=why)
        _save(rec, output, formats, path, scratch)
        raise exc(why, rec)
    assert msg is not None  # exc is set where the child sent nothing
    rec = Recording(names, data, msg[1])
    _save(rec, output, formats, path, scratch)
    return rec


def _where(master, shared, verb: str) -> str:
    ci, code, t = int(shared[_COMP]), int(shared[_CALL]), shared[_TIME]
    if ci < 0 or ci >= len(master.components):
        return f"no FMI call under way (t={t:.6f} s)"
    fc = master.components[ci]
    call = CALLS[code] if 0 <= code < len(CALLS) else "an FMI call"
    busy = "" if shared[_BUSY] else " (just returned)"
    return f"component {fc.name!r} ({fc.path.name}) {verb} {call}{busy} at t={t:.6f} s"


def _rows(path: Path, n: int, width: int) -> np.ndarray:
    if n <= 0 or width <= 0:
        return np.empty((0, width))
    return np.fromfile(path, dtype=np.float64, count=n * width).reshape(n, width)


def _save(rec, output, formats, path, scratch) -> None:
    if output is not None:
        rec.save(Path(output), formats)
    _cleanup(path, scratch, output)


def _cleanup(path: Path, scratch: bool, output) -> None:
    for p in (path, Path(str(path)[:-4] + ".json")):
        try:
            p.unlink()
        except OSError:
            pass
    if scratch:
        try:
            path.parent.rmdir()
        except OSError:
            pass


class _StreamRows:
    """What the master's loop appends its rows to (``extend``): the mapped file, the count
    in shared memory after each whole row."""

    def __init__(self, mm, shared, row_bytes: int):
        self.mm, self.shared, self.row_bytes = mm, shared, row_bytes
        self.pos = 0

    def extend(self, row) -> None:
        end = self.pos + self.row_bytes
        self.mm[self.pos : end] = row
        self.pos = end
        self.shared[_ROWS] += 1.0

    def __len__(self) -> int:
        return self.pos


def _child(
    master, duration, parameters, progress, progress_every, path, size, shared, conn
) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent takes Ctrl-C and kills us
    try:
        libc = ctypes.CDLL(None)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: die with the parent
    except Exception:  # pragma: no cover - not Linux
        pass
    status = 0
    try:
        with open(path, "r+b") as fh:
            mm = mmap.mmap(fh.fileno(), max(size, 1))
        _probe(master, shared, mm)
        try:
            rec = master.run(
                duration, parameters=parameters, progress=progress, progress_every=progress_every
            )
            conn.send(("done", rec.meta))
        except SimulationAborted as exc:
            meta = exc.result.meta if exc.result is not None else {}
            conn.send(("aborted", str(exc), meta, isinstance(exc, RunInterrupted)))
        except BaseException as exc:  # set-up errors: the same exception in the parent
            try:
                import pickle

                pickle.loads(pickle.dumps(exc))
                conn.send(("error", exc))
            except Exception:
                conn.send(("error", CosimError(f"{type(exc).__name__}: {exc}")))
        mm.flush()
    except BaseException:  # pragma: no cover - the pipe itself failed
        status = 1
    finally:
        try:
            master.close()
        except BaseException:
            pass
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)


def _probe(master, shared, mm) -> None:
    """Mark every FMI call of ``master``'s components in ``shared`` (component, call, time)
    and stream the loop's rows into ``mm``: this process only (the forked child)."""
    for ci, fc in enumerate(master.components):
        original_call = fc.call

        def call(what, fn, t=None, _ci=ci, _orig=original_call):
            shared[_COMP] = _ci
            shared[_CALL] = _CODE.get(what.partition("(")[0], -1)
            if t is not None:
                shared[_TIME] = t
            shared[_BUSY] = 1.0
            try:
                return _orig(what, fn, t)
            finally:
                shared[_BUSY] = 0.0

        fc.call = call
    plan = master._loop_plan
    steps = master._steps

    def loop_plan(n_steps):
        for ci, fc in enumerate(master.components):
            fc.bare = {name: _wrap(fn, ci, _CODE[name], shared) for name, fn in fc.bare.items()}
        return plan(n_steps)

    def run_steps(loop, n_steps, rows, state, progress, progress_every):
        stream = _StreamRows(mm, shared, loop.row_bytes)
        try:
            return steps(loop, n_steps, stream, state, progress, progress_every)
        finally:
            rows.extend(mm[: stream.pos])

    master._loop_plan = loop_plan
    master._steps = run_steps


def _wrap(fn, ci: int, code: int, shared):
    if code == _CODE["fmi2DoStep"]:

        def do_step(handle, t, h, np_, _fn=fn, _s=shared):
            _s[_COMP] = ci
            _s[_CALL] = code
            _s[_TIME] = t.value
            _s[_BUSY] = 1.0
            st = _fn(handle, t, h, np_)
            _s[_BUSY] = 0.0
            _s[_TIME] = t.value + h.value
            return st

        return do_step

    def other(*args, _fn=fn, _s=shared):
        _s[_COMP] = ci
        _s[_CALL] = code
        _s[_BUSY] = 1.0
        st = _fn(*args)
        _s[_BUSY] = 0.0
        return st

    return other
