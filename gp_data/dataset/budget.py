"""Per-garment time and memory budgets inside a build worker.

A garment whose inputs pass every check may still ask for absurd work (the checks in
:mod:`gp_data.pattern.spec` refuse what can be estimated before meshing). :func:`garment_budget`
bounds what is left: while one garment runs, the process's address space may grow by at most
``garment_memory_mb`` (``RLIMIT_AS``: an allocation past it raises ``MemoryError`` in that
garment, not in the machine), and a wall-clock timer raises :class:`~gp_data.errors.BudgetExceeded`
after ``garment_seconds``. Both are restored when the garment ends, so the worker goes on with
the next garment of its chunk and the driver (``jobs=1`` runs garments in-process) is left as it
was.

The timer is a ``SIGALRM`` interval timer, so it needs the process's main thread (in-process,
loky and Ray workers run tasks there; Dask runs them in threads, where only the memory budget
applies). It interrupts Python code, not a single long call into C; the up-front estimates are
what keep those calls small.
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading

from gp_data.errors import BudgetExceeded


def _address_space_bytes() -> int | None:
    """The current virtual size of this process (bytes), or None where /proc is absent."""
    try:
        with open(f"/proc/{os.getpid()}/statm", "rb") as f:
            return int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


@contextlib.contextmanager
def garment_budget(seconds: float, memory_mb: float, what: str = "garment"):
    """Run the body under a wall-clock and an address-space budget (0 disables either).

    Raises
    ------
    BudgetExceeded
        When ``seconds`` pass before the body ends (main thread only).
    MemoryError
        From the allocation that would exceed ``memory_mb`` above the current address space.
    """
    restore = []
    if memory_mb > 0 and sys.platform.startswith("linux"):
        import resource

        now = _address_space_bytes()
        if now is not None:
            soft, hard = resource.getrlimit(resource.RLIMIT_AS)
            want = now + int(memory_mb * 2**20)
            if hard != resource.RLIM_INFINITY:
                want = min(want, hard)
            if soft == resource.RLIM_INFINITY or want < soft:
                resource.setrlimit(resource.RLIMIT_AS, (want, hard))
                restore.append(lambda: resource.setrlimit(resource.RLIMIT_AS, (soft, hard)))
    if seconds > 0 and threading.current_thread() is threading.main_thread() and hasattr(__import__("signal"),
                                                                                         "setitimer"):
        import signal

        def expired(signum, frame):
            raise BudgetExceeded(f"{what} ran longer than garment_seconds={seconds:g}")

        old_handler = signal.signal(signal.SIGALRM, expired)
        old_timer = signal.setitimer(signal.ITIMER_REAL, seconds)

        def stop():
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old_handler)
            if old_timer[0] > 0:  # someone else's timer was running: give it back
                signal.setitimer(signal.ITIMER_REAL, *old_timer)

        restore.append(stop)
    try:
        yield
    finally:
        for undo in reversed(restore):
            undo()


_ORPHAN_GUARD = {"pid": None}


def exit_with_parent() -> None:
    """In a loky worker: ask the kernel to kill this process when its parent dies.

    A driver killed with ``kill -9`` cannot stop its workers; loky's own idle timeout lets them
    run on for minutes (issue 16: 18 alive 2 minutes later). ``PR_SET_PDEATHSIG`` is Linux only
    and applies to loky workers only (Dask and Ray manage their own workers). Once per process.
    """
    import multiprocessing

    if _ORPHAN_GUARD["pid"] == os.getpid() or not sys.platform.startswith("linux"):
        return
    _ORPHAN_GUARD["pid"] = os.getpid()
    if not multiprocessing.current_process().name.startswith("LokyProcess"):
        return
    import ctypes
    import signal

    parent = os.getppid()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the request: no signal will come
        os._exit(1)
