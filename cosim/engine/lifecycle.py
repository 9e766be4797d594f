"""The masters alive in this process and how a run meets the process's end: FMU
instances freed before the interpreter finalizes, the stock pythonfmu binary's exit, and
SIGINT and SIGTERM held until the end of a step (a run stops between FMI calls, never
inside one) and, after the last step, until the recording is saved.
"""

from __future__ import annotations

import atexit
import logging
import os
import sys
import weakref

from cosim.engine.fmi import (  # the raw FMU layer
    libraries_loaded,
    loaded_library_paths,
    remove_extractions,
)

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
    from fmu_build.stock_library import is_stock_library  # the build's module: only on this path

    if fmu_libraries_loaded() and any(is_stock_library(path) for path in loaded_library_paths()):
        _close_live_masters()
        remove_extractions()
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)


#: the signal noted during a run (SIGINT or SIGTERM; 0: none), read by the run loops
_SIGINT_SEEN: list = [0]
#: True once the run's last step is done: a signal is noted, never raised, until the
#: recording is saved (docs/cosim.md, "During the run")
_HELD = [False]


def _on_sigint(signum, frame):
    """SIGINT or SIGTERM during a run: remembered; the run loop raises KeyboardInterrupt at
    the end of the step, between FMI calls.  Raised inside an FMU's own Python code (a
    pythonfmu FMU runs in this interpreter), it would become fmi2Fatal there and leave the
    instance in pythonfmu's broken state; a second signal raises at once, except after
    the last step, while the recording is saved (``_HELD``)."""
    if _SIGINT_SEEN[0] and not _HELD[0]:
        raise KeyboardInterrupt
    if not _SIGINT_SEEN[0]:
        _SIGINT_SEEN[0] = signum


def _install_sigint():
    """Our handler for SIGINT and SIGTERM during a run, if SIGINT has Python's default
    handler here (main thread; worker processes that ignore SIGINT keep ignoring it, and
    keep the SIGTERM their pool stops them with).  SIGTERM (``timeout``, ``kill``, a CI
    cancel) is taken as SIGINT is, where nothing else handles it.  Returns what to
    restore."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return None
    previous = {signal.SIGINT: signal.signal(signal.SIGINT, _on_sigint)}
    if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        previous[signal.SIGTERM] = signal.signal(signal.SIGTERM, _on_sigint)
    return previous


def _restore_sigint(previous) -> None:
    if previous is not None:
        import signal

        for signum, handler in previous.items():
            signal.signal(signum, handler)


def signal_name(signum: int) -> str:
    """ "SIGINT", "SIGTERM", ... of a signal number."""
    import signal

    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"
