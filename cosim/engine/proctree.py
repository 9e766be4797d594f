"""The process tree of a supervised run (``cosim.engine.isolation``): the child in a
process group of its own, so that whatever a user's FMU forks (a helper, a server) is
ended with it; its stdout and stderr pipes whose bytes the supervisor relays to its own,
so that no process of the tree ever holds the caller's output (``$(emla-cosim run ...)``
returns when the run ends, not when a helper does).

A helper can leave the group (``setsid()``, a daemon's double fork): so the supervisor is
also a child subreaper for the run (``prctl(PR_SET_CHILD_SUBREAPER)``, Linux), the
orphans of the tree are reparented to it rather than to init, and at the run's end every
descendant of the supervisor that the run made (found by the parent links of
``/proc/<pid>/stat``) is killed and reaped.  Elsewhere the subreaper is a no-op (a debug
log) and the process group is what ends the tree.
"""

from __future__ import annotations

import ctypes
import logging
import os
import select
import signal
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)

_PR_SET_CHILD_SUBREAPER, _PR_GET_CHILD_SUBREAPER = 36, 37
#: how long ending the tree's stray descendants may take [s]
_END_S = 5.0


def _prctl(option: int, arg) -> bool:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(option, arg, 0, 0, 0) == 0
    except (OSError, AttributeError):  # not Linux: no prctl
        return False


def subreaper(on: bool) -> bool:
    """Make this process a child subreaper (``on``) or not; False where it is not possible
    (not Linux), with a debug log."""
    if not sys.platform.startswith("linux") or not _prctl(_PR_SET_CHILD_SUBREAPER, int(on)):
        log.debug(
            "no child subreaper on this platform: a helper that leaves the run's process "
            "group is not ended with the run"
        )
        return False
    return True


def is_subreaper() -> bool:
    flag = ctypes.c_int(0)
    return sys.platform.startswith("linux") and (
        _prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(flag)) and bool(flag.value)
    )


def processes() -> dict[int, tuple[int, int, str]]:
    """pid -> (ppid, pgid, state) of every process in /proc (empty without /proc)."""
    table: dict[int, tuple[int, int, str]] = {}
    try:
        entries = list(Path("/proc").iterdir())
    except OSError:
        return table
    for d in entries:
        if not d.name.isdigit():
            continue
        try:  # "pid (comm) state ppid pgrp ...": comm may hold spaces and parentheses
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            table[int(d.name)] = (int(fields[1]), int(fields[2]), fields[0])
        except (OSError, IndexError, ValueError):  # gone meanwhile
            continue
    return table


def descendants(table, roots) -> set[int]:
    """``roots`` and every process below them in ``table`` (``processes()``)."""
    below: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in table.items():
        below.setdefault(ppid, []).append(pid)
    found, todo = set(), [r for r in roots if r in table]
    while todo:
        pid = todo.pop()
        if pid not in found:
            found.add(pid)
            todo.extend(below.get(pid, ()))
    return found


def end_below(me: int, spare: int | None = None) -> None:
    """SIGKILL to every process below ``me`` (but ``spare``) until none is left, those
    that are ``me``'s children reaped."""
    deadline = time.monotonic() + _END_S
    while True:
        left = descendants(processes(), [me]) - {me, spare}
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
            try:
                os.waitpid(pid, os.WNOHANG)
            except OSError:  # not our child
                pass
        if not left or time.monotonic() > deadline:
            return
        time.sleep(0.005)


def keep(pid: int, supervisor: int) -> int:
    """The keeper of a run (a subreaper between the supervisor and the run's child
    ``pid``): wait for the child, then end whatever it left below us; if the supervisor
    dies first (``kill -9``: nothing of it runs), end the child and all below us.
    Returns the child's wait status (as ``os.waitpid`` gives it)."""
    while True:
        try:
            done, status = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            done, status = pid, 0
        if done:
            break
        if os.getppid() != supervisor:
            end_below(os.getpid())
            return signal.SIGKILL  # as if killed
        time.sleep(0.02)
    end_below(os.getpid())
    return status


def exit_as(status: int) -> None:
    """End this process as the wait status ``status`` says the child ended: the same exit
    code, or killed by the same signal (no core file of ours)."""
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            import resource

            resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
            signal.signal(sig, signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_UNBLOCK, [sig])
            os.kill(os.getpid(), sig)
        except (OSError, ValueError):
            pass
        os._exit(128 + sig)
    os._exit(os.WEXITSTATUS(status) if os.WIFEXITED(status) else 1)


class Tree:
    """Made in the supervisor before the fork; ``in_child()`` first thing in the child,
    ``started(pid)`` in the supervisor after it."""

    def __init__(self) -> None:
        self.out = os.pipe()  # the child's stdout
        self.err = os.pipe()  # the child's stderr
        self.pgid: int | None = None
        self.readers = {self.out[0]: 1, self.err[0]: 2}  # read end -> our fd to relay to
        # a subreaper from before the fork: an orphan of the tree comes to us, not to init;
        # our children from before the run are not the run's
        me = self.supervisor = os.getpid()
        self.before = {p for p, (pp, _, _) in processes().items() if pp == me}
        self.was_subreaper = is_subreaper()
        self.subreaper = self.was_subreaper or subreaper(True)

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

    def strays(self, child_pid: int | None) -> set[int]:
        """The run's processes still in /proc besides the child: its descendants, and the
        orphans reparented to us (our new children outside our own process group: what
        another thread of ours started stays in it)."""
        me, table = os.getpid(), processes()
        mine = os.getpgrp()
        roots = {
            p
            for p, (pp, pg, _) in table.items()
            if pp == me and p not in self.before and (pg != mine or p == child_pid)
        }
        return descendants(table, roots) - {child_pid}

    def end_strays(self, child_pid: int | None) -> None:
        """SIGKILL to every stray of the run, until none is left; those reparented to us
        reaped (the child itself is reaped by ``multiprocessing``)."""
        deadline = time.monotonic() + _END_S
        while True:
            left = self.strays(child_pid)
            for pid in left:
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
                try:
                    os.waitpid(pid, os.WNOHANG)  # ours (an orphan reparented to us) or not
                except OSError:
                    pass
            if not left or time.monotonic() > deadline:
                break
            time.sleep(0.005)

    def release(self) -> None:
        """The subreaper undone (if we made it)."""
        if self.subreaper and not self.was_subreaper:
            subreaper(False)
            self.subreaper = False

    def close(self, child) -> None:
        """End the tree: the group killed, the child reaped (``child.is_alive`` waits on
        its pid, not on a pipe a helper may still hold), every stray of the run killed and
        reaped, what it wrote relayed, the read ends closed."""
        self.kill()
        deadline = time.monotonic() + 5
        while child.is_alive() and time.monotonic() < deadline:
            time.sleep(0.005)
        try:
            self.end_strays(child.pid)
        finally:
            self.release()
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
