"""Independent jobs on local processes or a Dask cluster, results in submission order.

``run_jobs(fn, jobs, workers=N)`` runs ``fn(job)`` for every job: in this process when ``N <= 1``, in
``N`` local processes otherwise (``concurrent.futures.ProcessPoolExecutor``), or on a Dask distributed
cluster with ``scheduler=ADDRESS`` (``"tcp://host:8786"``, or a ``distributed.Client``/``LocalCluster``
object). No home-made pool, queue or sockets: the engines are the standard library's and Dask's. ``fn``
and the jobs must be picklable (module-level functions, plain values); results come back in the order
of ``jobs`` whatever order they finish in, so output built from them does not depend on the engine.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor

from .errors import ParameterError

__all__ = ["check_workers", "dask_client", "run_jobs"]


def check_workers(workers) -> int:
    """``workers`` as an int >= 1 (``ParameterError`` otherwise)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"workers must be an integer >= 1, got {workers!r}")
    return workers


def dask_client(scheduler):
    """A ``distributed.Client`` for ``scheduler`` (an address, a cluster, or a client), or a clear error."""
    try:
        from distributed import Client
    except ImportError:
        raise ParameterError(
            "--scheduler needs Dask distributed: pip install 'meshlab-motion[dask]'"
        ) from None
    if isinstance(scheduler, Client):
        return scheduler
    try:
        return Client(scheduler, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ParameterError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None


def run_jobs(
    fn: Callable,
    jobs: Iterable,
    *,
    workers: int = 1,
    scheduler=None,
    on_done: Callable[[int, object], None] | None = None,
) -> list:
    """``[fn(job) for job in jobs]``, possibly in parallel; exceptions propagate.

    Parameters
    ----------
    fn : picklable callable
    jobs : iterable of picklable values
    workers : int
        Local processes (1: run here, in order).
    scheduler : str, distributed.Client or cluster, optional
        Run on this Dask cluster instead of local processes.
    on_done : callable, optional
        ``on_done(index, result)`` as each job finishes (for progress bars).
    """
    jobs = list(jobs)
    workers = check_workers(workers)
    results: list = [None] * len(jobs)
    if scheduler is not None:
        client = dask_client(scheduler)
        own = client is not scheduler
        try:
            from distributed import as_completed

            futures = client.map(fn, jobs, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for fut in as_completed(futures):
                i = index[fut.key]
                results[i] = fut.result()
                if on_done is not None:
                    on_done(i, results[i])
        finally:
            if own:
                client.close()
        return results
    if workers == 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            results[i] = fn(job)
            if on_done is not None:
                on_done(i, results[i])
        return results
    # spawn: a clean interpreter per worker (no inherited BLAS threads, locks or open files)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
        futures = [pool.submit(fn, job) for job in jobs]
        from concurrent.futures import as_completed as cf_completed

        where = {f: i for i, f in enumerate(futures)}
        for fut in cf_completed(futures):
            i = where[fut]
            results[i] = fut.result()
            if on_done is not None:
                on_done(i, results[i])
    return results
