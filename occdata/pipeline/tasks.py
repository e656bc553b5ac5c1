"""Running independent tasks: in this process, in worker processes, or on dask.distributed.

The one runner of the conversion loop (:mod:`occdata.pipeline.loop`: KITTI parts, Waymo segments, label-set
parts of ``occdata labels``). A task is a picklable module-level function called as
``fn(job, progress=callback)``, the job one object (a frozen dataclass of what the task needs);
``progress(n)`` says that n more items (frames) are done, and the task
returns a SMALL picklable summary: what it makes goes to the file system (a part staged with
:class:`occdata.store.parts.PartBuilder`), not back through a pipe.
:func:`run_tasks` runs the tasks and yields ``(job index, summary)`` to the process holding the store's
writer, which publishes the parts; meanwhile it moves the caller's progress bar:

* serial (``workers <= 1``, or a single job): each task runs here, the bar moves per item;
* worker processes (``workers > 1``): a pool of ``workers`` processes started by ``forkserver`` (``spawn``
  where there is none; never ``fork``: the parent holds the store's lock, threads and other locks, which
  forked workers would inherit), one task per process at a time, OpenCV on one thread in each; the tasks
  report progress through a multiprocessing queue that this process drains while it waits, so the bar still
  moves per item. As always with these start methods, a script that starts a conversion with workers must
  do so under ``if __name__ == "__main__":`` (each worker imports the main module). The workers die with
  this process (SIGKILL included): each watches a pipe only this process writes to, and exits at its end of
  file, its task unfinished; without that they would finish their task and then wait on the pool's queue
  forever (it never reaches end of file: the workers hold its write end too), as would the forkserver;
* dask (``dask=`` a scheduler address, or ``"local"`` for a LocalCluster of ``workers`` workers): one dask
  task per job; the bar moves when a task ends, by ``count(summary)`` items. A task whose worker dies is
  run again on another worker by the scheduler (a worker death is not a task error; the killed attempt's
  staged output is a leftover the caller removes); a task that has killed ``allowed-failures`` workers
  (dask's setting, 3 by default) is reported as an :class:`OccDataError` naming the task.

``ordered=True`` yields the summaries in job order (a summary that arrives early waits for those before it),
else as the tasks finish. An exception raised by a task is raised here as soon as it arrives. Closing the
generator (``.close()``, which a ``for`` loop left by an exception does not do by itself: call it in a
``finally``) cancels the tasks not started and waits for the running ones of the worker processes; dask
cannot interrupt a running task.
"""

from __future__ import annotations

import multiprocessing
import os
import queue as queue_module
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from occdata.errors import OccDataError

__all__ = ["check_runner", "run_tasks"]

_WORKER_QUEUE = None


def _single_thread() -> None:
    """One OpenCV thread: the parallelism is across tasks, one per core."""
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover - OpenCV is a dependency
        pass


def _die_with_the_caller(alive) -> None:
    """Exit this worker as soon as the caller is gone: ``alive`` is the read end of a pipe whose only write
    end the caller holds, so it reaches end of file when the caller closes it or dies, SIGKILL included.
    (The forkserver's own liveness pipe is no use: every worker holds its write end.)"""

    def watch() -> None:
        try:
            alive.recv_bytes()
        except (EOFError, OSError):
            pass
        os._exit(1)  # the running task's staged output is a leftover the next writer removes

    threading.Thread(target=watch, name="occdata-caller-watch", daemon=True).start()


def _init_worker(q, alive) -> None:
    global _WORKER_QUEUE
    _WORKER_QUEUE = q
    _die_with_the_caller(alive)
    _single_thread()


def _queue_progress(n: int) -> None:
    if _WORKER_QUEUE is not None:
        _WORKER_QUEUE.put(n)


def _pool_call(fn: Callable, job: object):
    return fn(job, progress=_queue_progress)


def _dask_call(fn: Callable, job: object):
    _single_thread()
    return fn(job, progress=None)


def check_runner(dask: str | None) -> None:
    """Refuse, before anything is written, a runner that cannot start: ``dask`` without dask.distributed.

    Raises
    ------
    OccDataError
        ``dask`` given and ``distributed`` cannot be imported.
    """
    if not dask:
        return
    try:
        import distributed  # noqa: F401
    except ImportError as e:
        raise OccDataError(
            f"--dask needs the 'dask' extra (dask and distributed; pip install \"occdata[dask]\"): {e}"
        ) from None


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass


def run_tasks(
    fn: Callable,
    jobs: Sequence[object],
    *,
    workers: int = 1,
    bar=None,
    ordered: bool = False,
    dask: str | None = None,
    dask_processes: bool = True,
    count: Callable[[object], int] | None = None,
    name: Callable[[object], str] | None = None,
) -> Iterator[tuple[int, object]]:
    """Run ``fn(job, progress=...)`` for every job; yield ``(index of the job, its result)``.

    Parameters
    ----------
    fn : a module-level function (it is pickled by reference to the worker processes).
    jobs : each call's job, one object (picklable).
    workers : processes (1: here, serially).
    bar : anything with ``update(n)`` (a tqdm bar), moved per item; None for none.
    ordered : yield in job order (else in order of completion).
    dask : a dask.distributed scheduler address, or "local" (a LocalCluster of ``workers`` workers, processes
        or threads as ``dask_processes`` says).
    count : with dask, the items a result stands for (moves the bar when the task ends; default 0).
    name : with dask, a readable name of a job for the task's key.

    Raises
    ------
    OccDataError
        ``dask`` without dask and distributed installed.
    """
    bar = bar if bar is not None else _NoBar()
    jobs = list(jobs)
    if dask:
        results = _run_dask(fn, jobs, dask, workers, bar, dask_processes, count, name)
        if ordered:
            results = _in_order(results)
        yield from results
    elif workers > 1 and len(jobs) > 1:
        yield from _run_processes(fn, jobs, workers, bar, ordered)
    else:
        for i, job in enumerate(jobs):
            yield i, fn(job, progress=bar.update)


def _in_order(results: Iterator[tuple[int, object]]) -> Iterator[tuple[int, object]]:
    ready: dict[int, object] = {}
    nxt = 0
    try:
        for i, r in results:
            ready[i] = r
            while nxt in ready:
                yield nxt, ready.pop(nxt)
                nxt += 1
    finally:
        results.close()


def _run_processes(fn: Callable, jobs: list, workers: int, bar, ordered: bool) -> Iterator[tuple[int, object]]:
    ctx = multiprocessing.get_context(
        "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    )
    q = ctx.Queue()
    alive_r, alive_w = ctx.Pipe(duplex=False)  # alive_w stays here: the workers see EOF when this process dies

    def drain() -> None:
        while True:
            try:
                bar.update(q.get_nowait())
            except queue_module.Empty:
                return

    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)), mp_context=ctx, initializer=_init_worker, initargs=(q, alive_r)
    )
    try:
        pending = {pool.submit(_pool_call, fn, job): i for i, job in enumerate(jobs)}
        ready: dict[int, object] = {}
        nxt = 0
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            drain()
            for fut in done:
                i = pending.pop(fut)
                result = fut.result()  # a task's exception, raised here
                if not ordered:
                    yield i, result
                else:
                    ready[i] = result
            while nxt in ready:
                yield nxt, ready.pop(nxt)
                nxt += 1
        drain()
    finally:
        # tasks not started are cancelled; the running ones are waited for (their staged output is then
        # complete or removed by the task itself, and the caller removes what nobody published)
        pool.shutdown(wait=True, cancel_futures=True)
        q.close()
        alive_w.close()
        alive_r.close()


def _run_dask(
    fn: Callable,
    jobs: list,
    address: str,
    workers: int,
    bar,
    processes: bool,
    count: Callable[[object], int] | None,
    name: Callable[[tuple], str] | None,
) -> Iterator[tuple[int, object]]:
    check_runner(address)
    from distributed import Client, KilledWorker, LocalCluster, as_completed

    cluster = None
    if address == "local":
        cluster = LocalCluster(
            n_workers=max(1, workers), threads_per_worker=1, processes=processes, dashboard_address=None
        )
        client = Client(cluster)
    else:
        client = Client(address)
    futures = []
    index = {}
    try:
        for i, job in enumerate(jobs):
            label = name(job) if name is not None else str(i)
            fut = client.submit(
                _dask_call,
                fn,
                job,
                key=f"occdata-{label}-{os.getpid()}-{time.monotonic_ns()}",
                pure=False,
                retries=0,
            )
            futures.append(fut)
            index[fut.key] = i
        for fut in as_completed(futures):
            try:
                result = fut.result()
            except KilledWorker as e:
                raise OccDataError(
                    f"dask: every worker that ran task {fut.key} died while running it (out of memory, or "
                    f"killed), as many times as the scheduler allows ({e})"
                ) from None
            if count is not None:
                bar.update(count(result))
            yield index[fut.key], result
    finally:
        client.cancel(futures)
        client.close()
        if cluster is not None:
            cluster.close()
