"""The masters alive in this process and how a run meets the process's end: FMU
instances freed before the interpreter finalizes, the stock pythonfmu binary's exit, and
SIGINT held until the end of a step (a run stops between FMI calls, never inside one).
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
