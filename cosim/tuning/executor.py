"""Where candidates are evaluated:
- ``serial``: in this process;
- ``processes``: a pool of worker processes; each keeps its FMU instances (one Master)
  and resets them (fmi2Reset) between candidates;
- ``dask``: the same function on a Dask distributed cluster (``scheduler`` address);
  workers cache their Master the same way.  Workers need this package importable and the
  FMU folder readable at the same path.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

from cosim.base.errors import TuningError

#: seconds between a worker's checks that the driving process is still there
PARENT_POLL_S = 0.5


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:  # the driving process died (e.g. SIGKILL): leave too
            os._exit(70)


def _worker_init(parent: int) -> None:
    """In each local worker: SIGINT ignored (the driving process handles Ctrl-C and stops
    the workers), and a watcher that ends the worker when the driving process is gone."""
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="parent-watch").start()


class Executor:
    """Maps a picklable function over items: serial, local processes or Dask.

    Used for tuning candidates and for robustness samples alike.  Results come back in
    the order of the items (``imap``: one by one as they are ready, in that order).

    Local workers ignore SIGINT and end themselves within ``PARENT_POLL_S`` when the
    driving process dies; on an exception in the driving process (Ctrl-C) the pool's
    queued work is cancelled and its workers are terminated, so none is left behind.
    """

    def __init__(self, *, workers: int = 1, scheduler: str | None = None):
        self.kind = "dask" if scheduler else ("processes" if workers > 1 else "serial")
        self._pool = None
        self._client = None
        if scheduler:
            try:
                from distributed import Client
            except ImportError:
                raise TuningError(
                    "--scheduler needs Dask distributed: pip install 'emla-cosim[dask]'"
                ) from None
            try:
                self._client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise TuningError(
                    f"cannot reach the Dask scheduler at {scheduler!r} ({exc}). Hint: start "
                    "one with 'dask scheduler' and workers with 'dask worker "
                    f"{scheduler}', and check the address (tcp://host:8786)"
                ) from None
        elif workers > 1:
            self._pool = ProcessPoolExecutor(
                max_workers=int(workers),
                mp_context=get_context("spawn"),
                initializer=_worker_init,
                initargs=(os.getpid(),),
            )

    def imap(self, fn, items):
        """``fn(item)`` for each item, yielded in order as each is ready."""
        items = list(items)
        if self._client is not None:
            for fut in self._client.map(fn, items, pure=False):
                yield fut.result()
        elif self._pool is not None:
            yield from self._pool.map(fn, items)
        else:
            for i in items:
                yield fn(i)

    def map(self, fn, items) -> list:
        return list(self.imap(fn, items))

    def close(self, *, abort: bool = False) -> None:
        if self._pool is not None:
            if abort:
                procs = list((getattr(self._pool, "_processes", None) or {}).values())
                self._pool.shutdown(wait=False, cancel_futures=True)
                for p in procs:
                    p.terminate()
                for p in procs:
                    p.join(5.0)
            else:
                self._pool.shutdown()
        if self._client is not None:
            self._client.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        self.close(abort=exc_type is not None)
