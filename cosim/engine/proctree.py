"""The process tree of a supervised run (``cosim.engine.isolation``): the child in a
process group of its own, so that whatever a user's FMU forks (a helper, a server) is
ended with it; its stdout and stderr pipes whose bytes the supervisor relays to its own,
so that no process of the tree ever holds the caller's output (``$(emla-cosim run ...)``
returns when the run ends, not when a helper does).
"""

from __future__ import annotations

import os
import select
import signal
import sys
import time


class Tree:
    """Made in the supervisor before the fork; ``in_child()`` first thing in the child,
    ``started(pid)`` in the supervisor after it."""

    def __init__(self) -> None:
        self.out = os.pipe()  # the child's stdout
        self.err = os.pipe()  # the child's stderr
        self.pgid: int | None = None
        self.readers = {self.out[0]: 1, self.err[0]: 2}  # read end -> our fd to relay to

    def in_child(self, keep_closed=()) -> None:
        """Own process group; stdin from /dev/null, stdout and stderr into the pipes; the
        fds in ``keep_closed`` (the supervisor's locks) closed."""
        os.setpgid(0, 0)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        # (multiprocessing flushed our streams before the fork: nothing of the parent's is
        # buffered here to be written twice)
        os.dup2(self.out[1], 1)
        os.dup2(self.err[1], 2)
        for fd in (*self.out, *self.err, *keep_closed):
            try:
                os.close(fd)
            except OSError:
                pass

    def started(self, pid: int) -> None:
        try:
            os.setpgid(pid, pid)  # also here: the group exists before we may signal it
        except OSError:  # the child did it first (EACCES), or is gone already
            pass
        self.pgid = pid
        os.close(self.out[1])
        os.close(self.err[1])

    def fds(self) -> list[int]:
        """The read ends still open (for ``multiprocessing.connection.wait``)."""
        return list(self.readers)

    def relay(self, ready=None) -> None:
        """Copy what the child wrote (the ready read ends; all of them without blocking
        when ``ready`` is None) to our own stdout and stderr."""
        fds = list(self.readers) if ready is None else [f for f in ready if f in self.readers]
        if ready is None and fds:
            fds = select.select(fds, [], [], 0)[0]
        for fd in fds:
            try:
                data = os.read(fd, 1 << 16)
            except OSError:
                data = b""
            if not data:  # every writer gone
                os.close(fd)
                del self.readers[fd]
                continue
            stream = sys.stdout if self.readers[fd] == 1 else sys.stderr
            try:
                stream.flush()  # what we wrote ourselves goes first
                stream.buffer.write(data)
            except (AttributeError, ValueError):  # a text-only stream (tests)
                stream.write(data.decode(errors="replace"))
            stream.flush()

    def kill(self) -> None:
        """SIGKILL to the whole group: the child and everything it forked that stayed in
        the group."""
        if self.pgid is not None:
            try:
                os.killpg(self.pgid, signal.SIGKILL)
            except OSError:  # nothing left in the group
                pass

    def close(self, child) -> None:
        """End the tree: the group killed, the child reaped (``child.is_alive`` waits on
        its pid, not on a pipe a helper may still hold), what it wrote relayed, the read
        ends closed."""
        self.kill()
        deadline = time.monotonic() + 5
        while child.is_alive() and time.monotonic() < deadline:
            time.sleep(0.005)
        for _ in range(64):  # drain: a helper outside the group may hold a pipe open
            before = len(self.readers)
            self.relay()
            if not self.readers or (
                len(self.readers) == before and not select.select(self.fds(), [], [], 0)[0]
            ):
                break
        for fd in list(self.readers):
            os.close(fd)
        self.readers.clear()


def wait_for_exit(child, seconds: float) -> bool:
    """True once ``child`` has exited, False if it has not within ``seconds``."""
    deadline = time.monotonic() + seconds
    while child.is_alive():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True
