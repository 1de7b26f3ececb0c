"""Where a build's work units run: in-process, joblib's loky processes, a Dask cluster or a Ray cluster.

One entry point, :func:`run_tasks`, with the same contract on every backend: each task runs
to completion at least once and its result is handed to ``on_done`` exactly once; a task
whose worker died every time it ran it (the backend gave up on it) is handed to ``on_lost``
instead, so the caller can record it and go on. Tasks must be idempotent (a backend may run
one twice when a worker dies after finishing it): the build's tasks are, since they write
their staging files atomically under fixed names.

Clusters are the ones users start themselves:

- Dask: ``dask scheduler`` + ``dask worker tcp://HOST:PORT`` processes; pass
  ``scheduler="tcp://HOST:PORT"`` (or a ``distributed.Client``). Without a scheduler a
  ``LocalCluster`` of ``jobs`` single-threaded worker processes is started and closed.
  Dask reschedules the tasks of a worker that dies; a task it gives up on (after
  ``distributed.scheduler.allowed-failures`` deaths, default 3) is rerun alone, and reported
  lost when Dask gives up on it again.
- Ray: ``ray start --head`` (then ``ray start --address HOST:PORT`` on each worker machine);
  pass ``scheduler="HOST:PORT"``. Without an address a local Ray is started with ``jobs``
  CPUs (``ray.init``) and shut down afterwards. Ray retries a task whose worker died
  :data:`RAY_RETRIES` times, then it is reported lost.
- loky: ``jobs`` local processes (``jobs == 1``: in the calling process). A worker that dies
  breaks loky's pool; the tasks that were in flight are rerun one at a time, each alone in a
  fresh pool, and one that kills :data:`LOKY_ATTEMPTS` pools of its own is reported lost.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool

from gp_data.errors import GPDataError

BACKENDS = ("loky", "dask", "ray")
RAY_RETRIES = 3
LOKY_ATTEMPTS = 3

OnDone = Callable[[int, object], None]
OnLost = Callable[[int, str], None]


def check_backend(backend: str) -> None:
    """Raise :class:`GPDataError` for a backend name gp_data does not know."""
    if backend not in BACKENDS:
        raise GPDataError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")


def run_tasks(fn: Callable, tasks: Sequence[tuple], on_done: OnDone, on_lost: OnLost | None = None, *,
              jobs: int = 1, backend: str = "loky", scheduler=None) -> None:
    """Run ``fn(*tasks[i])`` for every ``i`` on ``backend``.

    Parameters
    ----------
    fn : a module-level function (pickled by reference, so the workers must import gp_data)
    tasks : argument tuples
    on_done : ``on_done(i, result)``, called in the calling process as each task finishes
        (in completion order, exactly once per finished task)
    on_lost : ``on_lost(i, reason)`` for a task the backend gave up on (its worker died every
        time); None raises :class:`GPDataError` instead
    jobs : worker processes for loky, a local Dask cluster or a local Ray
    scheduler : Dask scheduler address (``tcp://HOST:PORT``) or ``distributed.Client``; Ray
        address (``HOST:PORT``, as ``ray start --head`` prints it). None starts a local one.

    An exception raised by ``fn`` itself (not a lost worker) propagates: the tasks of a build
    never raise for a garment's fault, so one that does is an environment problem (disk full).
    """
    check_backend(backend)
    if not tasks:
        return
    if on_lost is None:
        def on_lost(i, reason):
            raise GPDataError(f"task {i} was lost: {reason}")
    if backend == "loky":
        if jobs == 1 and scheduler is None:
            for i, t in enumerate(tasks):  # in-process: no start-up, easy to debug, same results
                on_done(i, fn(*t))
            return
        _run_loky(fn, tasks, on_done, on_lost, jobs)
    elif backend == "dask":
        _run_dask(fn, tasks, on_done, on_lost, jobs, scheduler)
    else:
        _run_ray(fn, tasks, on_done, on_lost, jobs, scheduler)


# ----------------------------------------------------------------------------- loky
def _run_loky(fn, tasks, on_done, on_lost, jobs) -> None:
    """At most ``2 * jobs`` tasks in flight, so the suspects of a broken pool are those few; a
    suspect is rerun alone (a pool of one), where a crash can only be its own. Two per worker, not
    one: a worker then finds its next task queued while the driver stages the one it finished."""
    # joblib (a hard dependency) is imported here, not at the top: importing it costs ~0.1-0.3 s,
    # which every Dask / Ray worker and every in-process build would pay for nothing (docs/scale.md).
    from joblib.externals.loky import get_reusable_executor

    queue, suspects = deque(range(len(tasks))), deque()
    attempts = [0] * len(tasks)
    while queue or suspects:
        if suspects:
            i = suspects.popleft()
            try:
                res = get_reusable_executor(max_workers=1).submit(fn, *tasks[i]).result()
            except BrokenProcessPool as exc:
                attempts[i] += 1
                if attempts[i] >= LOKY_ATTEMPTS:
                    on_lost(i, f"its worker process died {attempts[i]} times when run alone ({type(exc).__name__})")
                else:
                    suspects.append(i)
                continue
            on_done(i, res)
            continue
        ex = get_reusable_executor(max_workers=jobs)
        inflight: dict = {}
        broken = False
        while (queue and not broken) or inflight:
            while queue and not broken and len(inflight) < 2 * jobs:
                i = queue.popleft()
                inflight[ex.submit(fn, *tasks[i])] = i
            finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for f in finished:
                i = inflight.pop(f)
                try:
                    res = f.result()
                except BrokenProcessPool:  # a worker died; which of the tasks in flight killed it is unknown
                    broken = True
                    suspects.append(i)
                    continue
                on_done(i, res)


# ----------------------------------------------------------------------------- dask
def _run_dask(fn, tasks, on_done, on_lost, jobs, scheduler) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
        from distributed.scheduler import KilledWorker
    except ImportError:
        raise GPDataError("backend='dask' needs dask.distributed: pip install gp_data[dask]") from None
    cluster = client = None
    try:
        if scheduler is None:
            cluster = LocalCluster(n_workers=max(1, jobs), processes=True, threads_per_worker=1,
                                   dashboard_address=None)
            client = Client(cluster)
        elif isinstance(scheduler, str):
            try:
                client = Client(scheduler, timeout="30s")
            except OSError as exc:
                raise GPDataError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        else:
            client = scheduler  # an existing distributed.Client
        def finish(f, i, lost):
            exc = f.exception() if f.status == "error" else None
            if isinstance(exc, KilledWorker):
                lost(i, exc)
            elif exc is not None:
                raise exc
            else:
                on_done(i, f.result())
            f.release()

        # Dask blames every task queued on a worker that dies, so a task it gives up on may be a
        # bystander of the one that kills workers: each is rerun alone, where the blame is its own.
        suspects: list[int] = []
        # pure=False: every submission is a new task, never a cached result of an earlier build
        futures = {client.submit(fn, *t, pure=False, retries=0): i for i, t in enumerate(tasks)}
        for f in as_completed(list(futures)):
            finish(f, futures.pop(f), lambda i, exc: suspects.append(i))
        for i in suspects:
            f = client.submit(fn, *tasks[i], pure=False, retries=0)
            as_completed([f]).next()
            finish(f, i, lambda i, exc: on_lost(i, f"its Dask worker died every time it ran it alone ({exc})"))
    finally:
        if client is not None and client is not scheduler:
            client.close()
        if cluster is not None:
            cluster.close()


# ----------------------------------------------------------------------------- ray
def _run_ray(fn, tasks, on_done, on_lost, jobs, scheduler) -> None:
    try:
        import ray
        from ray import exceptions as rex
    except ImportError:
        raise GPDataError("backend='ray' needs Ray: pip install gp_data[ray]") from None
    started = False
    if not ray.is_initialized():
        try:
            if scheduler:
                ray.init(address=scheduler, log_to_driver=False)
            else:
                # address="local": a new Ray of our own, never a cluster someone else started here
                ray.init(address="local", num_cpus=max(1, jobs), log_to_driver=False, include_dashboard=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise GPDataError(f"cannot start or reach Ray{f' at {scheduler}' if scheduler else ''}: {exc}") from None
        started = True
    lost_errors = tuple(getattr(rex, n) for n in ("WorkerCrashedError", "NodeDiedError", "OutOfMemoryError",
                                                  "ObjectLostError", "TaskUnschedulableError") if hasattr(rex, n))
    try:
        remote = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(fn)
        refs = {remote.remote(*t): i for i, t in enumerate(tasks)}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for r in ready:
                i = refs.pop(r)
                try:
                    res = ray.get(r)
                except lost_errors as exc:
                    on_lost(i, f"its Ray worker died {RAY_RETRIES + 1} times ({type(exc).__name__})")
                    continue
                except rex.RayTaskError as exc:  # fn raised: re-raise the original exception
                    raise exc.as_instanceof_cause() from None
                on_done(i, res)
    finally:
        if started:
            ray.shutdown()
