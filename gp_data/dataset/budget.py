"""Per-garment time and memory budgets inside a build worker.

A garment whose inputs pass every check may still ask for absurd work (the checks in
:mod:`gp_data.pattern.spec` refuse what can be estimated before meshing). :func:`garment_budget`
bounds what is left: while one garment runs, the process's address space may grow by at most
``garment_memory_mb`` (``RLIMIT_AS``: an allocation past it raises ``MemoryError`` in that
garment, not in the machine), and after ``garment_seconds`` a
:class:`~gp_data.errors.BudgetExceeded` is raised in the garment. Both are restored when the
garment ends, so the worker goes on with the next garment of its chunk and the driver
(``jobs=1`` runs garments in-process) is left as it was.

Where the timer comes from depends on the thread: in a process's main thread (in-process, loky
and Ray workers) a ``SIGALRM`` interval timer; in any other thread (Dask workers run tasks in a
thread pool) a watchdog thread that raises the exception asynchronously in the garment's
thread (``PyThreadState_SetAsyncExc``). Either interrupts Python code, not a single long call
into C; the up-front estimates are what keep those calls small. The address-space limit is
per process: with several garments in threads of one process, the first to start sets it and
the last to end restores it.
"""
from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import resource
import signal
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


_AS = {"lock": threading.Lock(), "users": 0, "saved": None}


def _limit_memory(memory_mb: float):
    """Cap the address space at its current size + ``memory_mb``; returns the undo (or None).
    Shared by the garments running in threads of one process (see the module docstring)."""
    if memory_mb <= 0 or not sys.platform.startswith("linux"):
        return None
    with _AS["lock"]:
        if _AS["users"] == 0:
            now = _address_space_bytes()
            if now is None:
                return None
            soft, hard = resource.getrlimit(resource.RLIMIT_AS)
            want = now + int(memory_mb * 2**20)
            if hard != resource.RLIM_INFINITY:
                want = min(want, hard)
            if soft == resource.RLIM_INFINITY or want < soft:
                resource.setrlimit(resource.RLIMIT_AS, (want, hard))
                _AS["saved"] = (soft, hard)
            else:
                _AS["saved"] = None
        _AS["users"] += 1

    def undo():
        with _AS["lock"]:
            _AS["users"] -= 1
            if _AS["users"] == 0 and _AS["saved"] is not None:
                resource.setrlimit(resource.RLIMIT_AS, _AS["saved"])
                _AS["saved"] = None

    return undo


def _expired_error(message: str) -> type[BudgetExceeded]:
    """A BudgetExceeded subclass that carries ``message``: an asynchronous exception is raised
    from its class, without arguments."""
    def init(self, *args):
        BudgetExceeded.__init__(self, message)

    return type("BudgetExceeded", (BudgetExceeded,), {"__init__": init, "__module__": __name__})


def _alarm(seconds: float, message: str):
    """Main thread: a SIGALRM timer raising BudgetExceeded(message); returns the undo (which
    raises it too when the timer fired)."""
    fired = []

    def expired(signum, frame):
        fired.append(True)
        raise BudgetExceeded(message)

    old_handler = signal.signal(signal.SIGALRM, expired)
    old_timer = signal.setitimer(signal.ITIMER_REAL, seconds)

    def stop():
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old_handler)
        if old_timer[0] > 0:  # someone else's timer was running: give it back
            signal.setitimer(signal.ITIMER_REAL, *old_timer)
        if fired:  # the garment ran over, even if something swallowed the exception
            raise BudgetExceeded(message)

    return stop


# PyThreadState_SetAsyncExc(thread id, exception class), and with NULL to withdraw one.
_SET_ASYNC = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_ulong, ctypes.py_object)(
    ("PyThreadState_SetAsyncExc", ctypes.pythonapi))
_CLEAR_ASYNC = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_ulong, ctypes.c_void_p)(
    ("PyThreadState_SetAsyncExc", ctypes.pythonapi))


def _watchdog(seconds: float, message: str):
    """Any other thread: a watchdog thread raising BudgetExceeded(message) in this thread after
    ``seconds``; returns the undo, which withdraws an exception not yet delivered and raises
    it when the timer fired."""
    target = threading.get_ident()
    exc = _expired_error(message)
    state = {"active": True, "fired": False}
    lock = threading.Lock()

    def fire():
        with lock:
            if state["active"]:
                state["fired"] = _SET_ASYNC(target, exc) == 1

    timer = threading.Timer(seconds, fire)
    timer.daemon = True
    timer.start()

    def stop():
        timer.cancel()
        with lock:
            state["active"] = False
            if state["fired"]:  # raised but perhaps not yet delivered: withdraw it (NULL clears)
                _CLEAR_ASYNC(target, None)
        if state["fired"]:  # the garment ran over, even if the exception was swallowed (a destructor)
            raise exc()

    return stop


@contextlib.contextmanager
def garment_budget(seconds: float, memory_mb: float, what: str = "garment"):
    """Run the body under a wall-clock and an address-space budget (0 disables either).

    Raises
    ------
    BudgetExceeded
        When ``seconds`` pass before the body ends (in whichever thread the body runs).
    MemoryError
        From the allocation that would exceed ``memory_mb`` above the current address space.
    """
    restore = []
    undo_memory = _limit_memory(memory_mb)
    if undo_memory is not None:
        restore.append(undo_memory)
    if seconds > 0:
        message = f"{what} ran longer than garment_seconds={seconds:g}"
        if threading.current_thread() is threading.main_thread():
            restore.append(_alarm(seconds, message))
        else:
            restore.append(_watchdog(seconds, message))
    try:
        yield
    finally:
        late = None
        for undo in reversed(restore):  # every undo runs, even if the budget fires during one
            try:
                undo()
            except BudgetExceeded as exc:
                late = late or exc
        if late is not None:
            raise late


_ORPHAN_GUARD = {"pid": None}
_ALLOCATOR = {"pid": None}

# glibc mallopt parameters (malloc.h) and the values a worker sets: a garment's numpy temporaries
# (0.1-5 MB) then come from the heap, and freed memory stays there for the next one. With
# glibc's defaults (dynamic mmap threshold, trim at twice it) most of them were fresh pages
# from the kernel: a garment task spent ~20% of its CPU time in page faults (docs/scale.md).
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
TRIM_THRESHOLD_BYTES = 32 << 20
MMAP_THRESHOLD_BYTES = 8 << 20


def tune_allocator() -> None:
    """Keep freed heap memory in this process (up to :data:`TRIM_THRESHOLD_BYTES` at the top of
    the heap; allocations under :data:`MMAP_THRESHOLD_BYTES` from the heap). Once per process;
    a no-op off glibc. Changes no result, only where memory comes from."""
    if _ALLOCATOR["pid"] == os.getpid() or not sys.platform.startswith("linux"):
        return
    _ALLOCATOR["pid"] = os.getpid()
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
    mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)


def exit_with_parent() -> None:
    """In a loky worker: ask the kernel to kill this process when its parent dies.

    A driver killed with ``kill -9`` cannot stop its workers; loky's own idle timeout lets them
    run on for minutes (issue 16: 18 alive 2 minutes later). ``PR_SET_PDEATHSIG`` is Linux only
    and applies to loky workers only (Dask and Ray manage their own workers). Once per process.
    """
    if _ORPHAN_GUARD["pid"] == os.getpid() or not sys.platform.startswith("linux"):
        return
    _ORPHAN_GUARD["pid"] = os.getpid()
    if not multiprocessing.current_process().name.startswith("LokyProcess"):
        return
    parent = os.getppid()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the request: no signal will come
        os._exit(1)
