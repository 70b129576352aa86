"""The one job runner: independent jobs here, in local processes or on a Dask cluster, results in order.

:func:`run_ordered` calls ``fn(*item)`` (or ``fn(context, *item)``) for every item of ``inputs`` and
yields the results **in submission order**, whatever finishes first, so a writer can append them as
they come (the fragments of a file) and a table lists them in order (the sequences of ``batch``).
:func:`run_jobs` is the same as a list. Existing engines do the work, no home-made pool, queue or
sockets: in this process when ``workers`` is None or 1; ``concurrent.futures.ProcessPoolExecutor``
(``workers=N``, processes started with "spawn": a clean interpreter, no inherited BLAS threads, locks
or open files); or ``dask.distributed`` (``scheduler=`` an address ``"tcp://host:8786"``, a ``Client``
or a cluster object). The context is sent once per worker process (scattered to every Dask worker),
at most ``2 x workers`` jobs are in flight, so the inputs (a fragment's frames) are read lazily and
memory stays bounded. ``fn`` must be a module-level function and the items picklable. The results
depend only on the inputs, so what is built from them is byte-identical for any worker count or
scheduler.
"""

from __future__ import annotations

import multiprocessing
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor

from .errors import ParameterError
from .extras import require
from .validation import check_workers

__all__ = ["check_workers", "dask_client", "run_jobs", "run_ordered"]

_NO_CONTEXT = object()


def dask_client(scheduler):
    """``(client, owned)`` for ``scheduler`` (an address, a cluster, or a client): a clear
    ``MissingDependencyError`` without Dask, ``ParameterError`` when the scheduler cannot be reached."""
    Client = require("distributed", "a Dask scheduler (--scheduler)").Client
    if isinstance(scheduler, Client):
        return scheduler, False
    try:
        return Client(scheduler, timeout="10s", set_as_default=False), True
    except (OSError, TimeoutError) as exc:
        raise ParameterError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None


def run_ordered(
    fn: Callable,
    inputs: Iterable[tuple],
    *,
    context=_NO_CONTEXT,
    workers: int | None = None,
    scheduler=None,
) -> Iterator:
    """Yield ``fn(context, *item)`` (``fn(*item)`` without a context) for every ``item`` of ``inputs``,
    in order.

    Parameters
    ----------
    fn : callable
        A module-level function (worker processes import it by name).
    inputs : iterable of tuples
        Consumed lazily, at most ``2 x workers`` items ahead of the results.
    context : picklable object, optional
        Shared by every job: sent once per worker process / Dask worker, not once per job.
    workers : int, optional
        Local processes (None or 1: run here, one job at a time).
    scheduler : str, distributed.Client or cluster, optional
        A Dask scheduler to run the jobs on (not with ``workers`` > 1).
    """
    workers = check_workers(workers, scheduler)
    if scheduler is not None:
        yield from _run_dask(fn, context, inputs, scheduler)
    elif workers is None or workers == 1:
        for item in inputs:
            yield fn(*item) if context is _NO_CONTEXT else fn(context, *item)
    else:
        yield from _run_processes(fn, context, inputs, workers)


def run_jobs(
    fn: Callable,
    jobs: Iterable,
    *,
    workers: int | None = 1,
    scheduler=None,
    on_done: Callable[[int, object], None] | None = None,
) -> list:
    """``[fn(job) for job in jobs]`` through :func:`run_ordered`; ``on_done(index, result)`` as each
    result comes back (in order, for progress lines); exceptions propagate."""
    jobs = list(jobs)
    if len(jobs) <= 1 and scheduler is None:
        check_workers(workers)
        workers = 1  # no process to start for one job
    results = []
    results_in_order = run_ordered(fn, [(job,) for job in jobs], workers=workers, scheduler=scheduler)
    for i, result in enumerate(results_in_order):
        results.append(result)
        if on_done is not None:
            on_done(i, result)
    return results


def _bounded(submit, inputs: Iterable[tuple], depth: int, result) -> Iterator:
    pending: deque = deque()
    it = iter(inputs)
    done = False
    while True:
        while not done and len(pending) < depth:
            try:
                item = next(it)
            except StopIteration:
                done = True
                break
            pending.append(submit(item))
        if not pending:
            return
        yield result(pending.popleft())


#: A worker process's copy of the context of the call running it, as ``(context,)`` (``()``: none), set
#: by the pool's initializer: the pool, and so this value, lives for one call.
_WORKER_CONTEXT: tuple = ()


def _init_worker(context: tuple) -> None:
    global _WORKER_CONTEXT
    _WORKER_CONTEXT = context


def _call(fn, *item):
    return fn(*_WORKER_CONTEXT, *item)


def _run_processes(fn, context, inputs, workers: int) -> Iterator:
    shared = () if context is _NO_CONTEXT else (context,)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(shared,)
    ) as pool:
        try:
            submit = lambda item: pool.submit(_call, fn, *item)  # noqa: E731
            yield from _bounded(submit, inputs, 2 * workers, lambda f: f.result())
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _run_dask(fn, context, inputs, scheduler) -> Iterator:
    client, own = dask_client(scheduler)
    try:
        n = max(1, len(client.scheduler_info().get("workers", {})))
        # unique keys (hash=False): a later run scattering the same context must not share its key
        ctx_future = None if context is _NO_CONTEXT else client.scatter(context, broadcast=True, hash=False)

        def submit(item):
            data = [
                client.scatter(x, hash=False) if hasattr(x, "nbytes") and x.nbytes > 1 << 20 else x
                for x in item
            ]
            args = data if ctx_future is None else [ctx_future, *data]
            # keep the scattered inputs referenced until the result is back (else Dask may drop them)
            return client.submit(fn, *args, pure=False), data

        yield from _bounded(submit, inputs, 2 * n, lambda pair: pair[0].result())
    finally:
        if own:
            client.close()
