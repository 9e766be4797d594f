"""Supervised runs: a foreign FMU cannot take the command down with it.

A user's FMU (an SSP archive's components, a scenario's ``[components.<role>]``) is native
code loaded into the process that steps it.  It can segfault, call ``exit()``, spin
forever in ``fmi2DoStep`` (where Python's Ctrl-C handler cannot run) or ``abort()``.  So
such a run steps in a child process (``multiprocessing``, forked: the child inherits the
master the parent has already checked, no FMU library is loaded before the fork), and the
parent supervises it:

* the child streams every recorded row, as it is recorded, into a file mapped into memory
  (``<out>/<stem>.partial.f64`` beside the recording, or a scratch file without --out;
  ``cosim.engine.streamed``: one writer per stem, the row count in the file's header) and
  counts the rows in shared memory; its FMI calls, and the load of each library, mark in
  the same shared memory which component is in which call at which communication point
  (``cosim.engine.probe``);
* the child runs in a process group of its own, its stdout and stderr pipes the parent
  relays, and the parent is a child subreaper for the run (``cosim.engine.proctree``):
  whatever a user's FMU forks, a daemon that left the group too, is ended with the run
  and never holds the caller's output.  The child is a keeper (``_keeper``, a subreaper
  too) that forks the process stepping the FMUs and ends as it did; when the parent is
  killed (``kill -9``) the keeper ends everything below it;
* the parent waits for the child's answer, and meanwhile for its death, for the wall-clock
  limit (``timeout``) and for SIGINT or SIGTERM.  A child that dies (a signal, or
  ``exit()`` inside an FMU) or does not answer in time gives ``SimulationAborted`` naming
  the component, the FMI call and the simulation time (a crash between calls blames no
  component); a signal kills the child's whole tree at once (whatever it is doing) and
  gives ``RunInterrupted``; a copy of the child that an FMU forked and that went on
  running the co-simulation stops the run too (``SimulationAborted`` naming the FMU); a
  child that does not end within ``_CLOSE_GRACE_S`` of its answer (an FMU hanging in
  fmi2Terminate) is stopped, naming the call.  Either way the rows up
  to the last completed step come with the exception and are saved to ``output``, as an
  in-process run does; a signal after the last step still saves the whole run.

Our own FMUs run in-process by default (``benchmarks/bench_isolation.py`` measures what the
isolation costs per step); ``Supervision(isolate=True)`` (``--isolate``) isolates them too.
An in-process run still honours ``timeout``, between steps.
"""

from __future__ import annotations

import ctypes
import mmap
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from cosim.base.errors import CosimError, RunInterrupted, SimulationAborted
from cosim.engine import proctree, streamed
from cosim.engine.lifecycle import _HELD, _SIGINT_SEEN, _install_sigint, _restore_sigint
from cosim.engine.probe import (
    _BUSY,
    _CALL,
    _COMP,
    _FORK,
    _FORK_CALL,
    _FORK_T,
    _ROWS,
    _SLOTS,
    _TIME,
    CALLS,
    probe,
)
from cosim.engine.proctree import Tree, wait_for_exit
from cosim.engine.supervision import RunTimeout, Supervision
from cosim.results.recording import PARTIAL_HEADER, Recording

#: how often the parent looks at the child [s]
_POLL_S = 0.05
#: how long the child may take to terminate and free its FMUs after the run [s]
_CLOSE_GRACE_S = 1.0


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


def _run_isolated(
    master, duration, timeout, *, output, formats, progress, progress_every, parameters
) -> Recording:
    import multiprocessing as mp

    n_steps, _ = master._check_run(duration, parameters, output)
    names = master.channels + master.inj_channels + master.int_channels
    width = len(names)
    n_rows = -(-n_steps // master.record_every)
    stream = streamed.claim(output, n_rows, width, names)
    ctx = mp.get_context("fork")
    shared = ctx.RawArray(ctypes.c_double, _SLOTS)
    shared[_COMP] = -1
    recv, send = ctx.Pipe(duplex=False)
    tree = Tree()
    child = ctx.Process(
        target=_keeper,
        name="emla-cosim run",
        daemon=True,
        args=(master, duration, parameters, progress, progress_every, stream, shared, send, tree),
    )
    # SIGINT and SIGTERM noted from here until the recording is saved (_on_sigint held):
    # the loop below stops the child's whole tree on the one noted
    _SIGINT_SEEN[0], _HELD[0] = 0, True
    previous = _install_sigint()
    try:
        return _supervise(
            master,
            child,
            tree,
            shared,
            recv,
            send,
            stream,
            timeout,
            n_steps,
            names,
            output=output,
            formats=formats,
        )
    finally:
        _HELD[0] = False
        _restore_sigint(previous)


def _supervise(
    master, child, tree, shared, recv, send, stream, timeout, n_steps, names, *, output, formats
) -> Recording:
    from multiprocessing.connection import wait

    t_wall = time.perf_counter()
    try:
        child.start()
    except BaseException:
        stream.release()
        tree.release()
        raise
    tree.started(child.pid)
    send.close()
    msg: Any = None
    why: str | None = None
    exc: type[CosimError] | None = None
    try:
        try:
            deadline = None if timeout is None else time.monotonic() + timeout
            end, signalled = (n_steps - 0.5) * master.h, None
            while True:
                ready = wait([recv, *tree.fds()], _POLL_S)
                tree.relay([r for r in ready if r is not recv])
                if shared[_FORK]:
                    break
                if recv in ready:
                    try:
                        msg = recv.recv()
                    except EOFError:  # the child closed its end without a word
                        msg = None
                    break
                if not child.is_alive():
                    if recv.poll(0):
                        msg = recv.recv()
                    break
                if _SIGINT_SEEN[0]:  # after the last step: the child's answer, briefly
                    if signalled is None:
                        signalled = time.monotonic()
                    if shared[_TIME] < end or time.monotonic() > signalled + _CLOSE_GRACE_S * 5:
                        break
                if deadline is not None and time.monotonic() > deadline:
                    why = (
                        f"no end within --timeout {timeout:g} s (wall clock): "
                        f"{_where(master, shared, 'was in')}; the run was stopped"
                    )
                    exc = RunTimeout
                    break
        except KeyboardInterrupt:  # a caller's own SIGINT handler (ours only notes it)
            _SIGINT_SEEN[0] = _SIGINT_SEEN[0] or signal.SIGINT
        if (
            msg is not None
            and msg[0] != "error"
            and not wait_for_exit(child, _CLOSE_GRACE_S)
            and shared[_BUSY]
        ):
            print(
                f"emla-cosim: warning: {_where(master, shared, 'did not return from')} "
                f"within {_CLOSE_GRACE_S:g} s of the run's end: its process was stopped",
                file=sys.stderr,
            )
    finally:
        tree.close(child)
        recv.close()
    wall = time.perf_counter() - t_wall
    data = _rows(stream.path, int(shared[_ROWS]), len(names))
    done_steps = min(n_steps, int(round(shared[_TIME] / master.h)))
    signum = _SIGINT_SEEN[0]
    if shared[_FORK]:
        ci = int(shared[_FORK]) - 1
        fc = master.components[ci]
        call = CALLS[int(shared[_FORK_CALL])]
        why = (
            f"component {fc.name!r} ({fc.path.name}) forked a process that went on running "
            f"the co-simulation, in {call} at t={shared[_FORK_T]:.6f} s: a run has one process "
            "(an FMU's own helper process must not return into the co-simulation); the run "
            "was stopped"
        )
        exc = SimulationAborted
    elif signum and (msg is None or msg[0] != "done"):
        why = (
            f"interrupted at t={shared[_TIME]:.3f} s ({_where(master, shared, 'was in')}); "
            f"{len(data)} rows kept"
        )
        exc = RunInterrupted
    elif exc is not None:
        pass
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
        stream.release()
        raise msg[1]
    elif msg[0] == "aborted":
        why, meta, interrupted_child = msg[1], msg[2], msg[3]
        rec = Recording(names, data, meta)
        _save(rec, output, formats, stream)
        raise (RunInterrupted if interrupted_child else SimulationAborted)(why, rec)
    if exc is not None:
        assert why is not None  # each branch that sets exc says why
        rec = master._recording(data, n_steps, done_steps, wall, aborted=why)
        _save(rec, output, formats, stream)
        if exc is RunInterrupted:
            raise RunInterrupted(why, rec, signum)
        raise exc(why, rec)
    assert msg is not None  # exc is set where the child sent nothing
    rec = Recording(names, data, msg[1])
    _save(rec, output, formats, stream)
    signum = _SIGINT_SEEN[0]
    if signum:  # a signal after the last step: the run is whole and saved, but it was said
        raise RunInterrupted(
            f"interrupted at the end of the run (t={n_steps * master.h:.3f} s); "
            f"all {len(rec)} rows kept",
            rec,
            signum,
        )
    return rec


def _where(master, shared, verb: str) -> str:
    """Which component is in which call: only while a call into it is under way (a crash
    between calls is no component's)."""
    ci, code, t = int(shared[_COMP]), int(shared[_CALL]), shared[_TIME]
    if ci < 0 or ci >= len(master.components):
        return f"no FMI call under way at t={t:.6f} s"
    fc = master.components[ci]
    call = CALLS[code] if 0 <= code < len(CALLS) else "an FMI call"
    if not shared[_BUSY]:
        return (
            f"no FMI call under way at t={t:.6f} s (component {fc.name!r} "
            f"({fc.path.name}) had returned from {call})"
        )
    return f"component {fc.name!r} ({fc.path.name}) {verb} {call} at t={t:.6f} s"


def _rows(path: Path, n: int, width: int) -> np.ndarray:
    if n <= 0 or width <= 0:
        return np.empty((0, width))
    data = np.fromfile(path, dtype=np.float64, count=n * width, offset=PARTIAL_HEADER)
    n = len(data) // width  # a file cut short: its whole rows
    return data[: n * width].reshape(n, width)


def _save(rec, output, formats, stream) -> None:
    if output is not None:
        rec.save(Path(output), formats)
    stream.release()


def _keeper(*args) -> None:
    """The supervised process: in the tree's group with its pipes, a subreaper, it forks
    the run's child (``_child``) and ends whatever that leaves, also when the supervisor
    is killed (``proctree.keep``); it ends as the child did."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent takes Ctrl-C and kills us
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    stream, tree = args[5], args[8]
    try:
        tree.in_child(keep_closed=(stream.fd,))
        proctree.subreaper(True)
        pid = os.fork()
    except BaseException:  # pragma: no cover - no process to run in
        os._exit(1)
    if pid == 0:
        _child(*args)
    # (our end of the answer pipe stays open: the parent sees its end when we have ended)
    proctree.exit_as(proctree.keep(pid, tree.supervisor))


def _child(
    master, duration, parameters, progress, progress_every, stream, shared, conn, tree
) -> None:
    status = 0
    try:
        try:
            libc = ctypes.CDLL(None)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: die with the keeper
        except Exception:  # pragma: no cover - not Linux
            pass
        with open(stream.path, "r+b") as fh:
            mm = mmap.mmap(fh.fileno(), stream.size)
        probe(master, shared, mm)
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
