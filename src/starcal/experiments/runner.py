"""Run tasks here, in worker processes, or on a Dask cluster; same results in every case.

Each task carries its own seeds (:meth:`Task.seeds`), and results are put back in task order,
so neither the number of workers nor the order in which they finish changes any number.

An interrupted run (Ctrl-C, SIGTERM turned into an exception by the command line, any error)
ends its worker processes before the exception goes on: nothing outlives the run.  Workers
ignore SIGINT (Ctrl-C reaches the whole process group; the parent decides) and die at once on
SIGTERM, which is how the parent ends them.
"""

from __future__ import annotations

import os
import signal
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Sequence

from ..errors import InputError, StarcalError
from ..io.atomic import pause_point
from .trials import Task, TaskResult, run_batch

Progress = Callable[[int, int], None]


def default_workers() -> int:
    """Processes to use by default: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _batches(tasks: Sequence[Task], n_workers: int) -> list[list[Task]]:
    # About 20 batches per worker: few enough to keep the hand-over cheap, enough to balance
    # slow and fast experiments and to move the progress bar.
    size = max(1, len(tasks) // (20 * max(1, n_workers)))
    return [list(tasks[i:i + size]) for i in range(0, len(tasks), size)]


def run_tasks(tasks: Sequence[Task], *, workers: int = 1, dask_address: str | None = None,
              dask_client=None, progress: Progress | None = None,
              dask_timeout_s: float = 10.0) -> list[TaskResult]:
    """Run every task and return their results in task order.

    Parameters
    ----------
    tasks : sequence of Task
    workers : int
        Worker processes (1: run here, in this process).  Ignored with Dask.
    dask_address : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); needs ``starcal[dask]``.
    dask_client : distributed.Client, optional
        An existing client (takes precedence over ``dask_address``).
    progress : callable(done, total), optional
        Called after each finished batch with the number of tasks done.
    dask_timeout_s : float
        How long to try to reach the scheduler at ``dask_address``.

    Raises
    ------
    InputError
        ``workers`` < 1, Dask not installed, or the scheduler cannot be reached.
    """
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    total = len(tasks)
    if dask_client is not None or dask_address is not None:
        return _run_dask(tasks, dask_address, dask_client, progress, dask_timeout_s)
    batches = _batches(tasks, workers)
    out: list[list[TaskResult] | None] = [None] * len(batches)
    done = 0
    if workers == 1:
        for i, b in enumerate(batches):
            out[i] = run_batch(b)
            done += len(b)
            if progress:
                progress(done, total)
    else:
        ex = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)
        try:
            futures = {ex.submit(run_batch, b): i for i, b in enumerate(batches)}
            for fut in as_completed(futures):
                i = futures[fut]
                out[i] = fut.result()
                done += len(batches[i])
                if progress:
                    progress(done, total)
                pause_point("trials")
        except BrokenProcessPool:
            stop_pool(ex)
            raise StarcalError("a worker process died (killed from outside, or by the system "
                               "when memory ran out); nothing was written: run again, perhaps "
                               "with fewer --workers") from None
        except BaseException:
            stop_pool(ex)
            raise
        ex.shutdown(wait=True)
    return [r for batch in out for r in batch]  # type: ignore[union-attr]


def _worker_init() -> None:
    # Forked workers inherit the parent's handlers (which raise in the parent's main thread).
    # A terminal's SIGINT and SIGHUP reach the whole process group: the parent ends the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def stop_pool(ex: ProcessPoolExecutor, timeout_s: float = 2.0) -> None:
    """End a process pool now: cancel the waiting batches and terminate every worker.

    ``shutdown(wait=False)`` alone would let the running batches finish (minutes), and
    ``shutdown(wait=True)`` waits for all of them; a worker that survives SIGTERM for
    ``timeout_s`` gets SIGKILL.

    Parameters
    ----------
    ex : ProcessPoolExecutor
    timeout_s : float
        How long to wait for each worker to exit.
    """
    procs = list((getattr(ex, "_processes", None) or {}).values())
    if hasattr(ex, "terminate_workers"):  # Python 3.14+
        ex.terminate_workers()
    else:
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            try:
                if p.is_alive():
                    p.terminate()
            except (ValueError, ProcessLookupError):  # closed, or already gone
                pass
    for p in procs:
        try:
            p.join(timeout_s)
            if p.is_alive():
                p.kill()
                p.join(timeout_s)
        except (ValueError, ProcessLookupError):
            pass


def dask_client(address: str, timeout_s: float = 10.0):
    """A ``distributed.Client`` of the scheduler at ``address`` (``tcp://host:8786``).

    Raises
    ------
    InputError
        Dask is not installed (``starcal[dask]``), or no scheduler answers there within
        ``timeout_s``.
    """
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--dask needs the optional Dask support: pip install 'starcal[dask]'") \
            from None
    try:
        return Client(address, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError) as e:
        raise InputError(f"--dask {address}: cannot reach a Dask scheduler there ({e})") \
            from None


def _run_dask(tasks: Sequence[Task], address: str | None, client, progress: Progress | None,
              timeout_s: float) -> list[TaskResult]:
    own = client is None
    if own:
        client = dask_client(address, timeout_s)
    from distributed import as_completed as dask_completed

    try:
        n = max(1, sum(client.nthreads().values()))  # worker threads on the cluster
        batches = _batches(tasks, n)
        futures = client.map(run_batch, batches, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out: list[list[TaskResult] | None] = [None] * len(batches)
        done = 0
        for fut in dask_completed(futures):
            i = index[fut.key]
            out[i] = fut.result()
            done += len(batches[i])
            if progress:
                progress(done, len(tasks))
        return [r for batch in out for r in batch]  # type: ignore[union-attr]
    finally:
        if own:
            client.close()

