"""Running independent jobs (the fragments of a file) here, in local processes, or on a Dask cluster.

:func:`run_ordered` calls ``fn(context, *inputs)`` for every item of ``inputs`` and yields the results
**in input order**, whatever finishes first, so a writer can append them as they come. Existing engines
do the work: ``concurrent.futures.ProcessPoolExecutor`` (``workers=N``, processes started with
"spawn") or ``dask.distributed`` (``scheduler=ADDRESS`` or a ``Client``; the context is scattered to
every worker once). At most ``2 x workers`` jobs are in flight, so the inputs (a fragment's frames)
are read lazily and memory stays bounded. The results depend only on the inputs: the jobs' code
builds everything it needs single-threaded and deterministically, so the output is byte-identical for
any worker count or scheduler.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator

from ..errors import ParameterError

DASK_EXTRA = 'the "dask" extra is needed for --scheduler: pip install "meshlab-motion[dask]"'


def check_workers(workers, scheduler) -> None:
    """Validate ``workers`` / ``scheduler`` (a bad call raises ``ParameterError``)."""
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ParameterError(f"workers must be an integer >= 1, got {workers!r}")
    if scheduler is not None and workers not in (None, 1):
        raise ParameterError("give workers (local processes) or scheduler (a Dask cluster), not both")
    if scheduler is not None and not isinstance(scheduler, str):
        try:
            from dask.distributed import Client
        except ImportError:
            raise ParameterError(DASK_EXTRA) from None
        if not isinstance(scheduler, Client):
            raise ParameterError(
                f"scheduler must be an address or a dask.distributed.Client, got {type(scheduler).__name__}"
            )


def run_ordered(
    fn: Callable, context, inputs: Iterable[tuple], workers: int | None = None, scheduler=None
) -> Iterator:
    """Yield ``fn(context, *item)`` for every ``item`` of ``inputs``, in order.

    Parameters
    ----------
    fn : callable
        A module-level function (worker processes import it by name).
    context : picklable object
        Shared by every job (sent once per worker process / Dask worker).
    inputs : iterable of tuples
        Consumed lazily, at most ``2 x workers`` items ahead of the results.
    workers : int, optional
        Local processes (None or 1: run here, one job at a time).
    scheduler : str or dask.distributed.Client, optional
        A Dask scheduler address ("tcp://host:8786") or a client.
    """
    check_workers(workers, scheduler)
    if scheduler is not None:
        yield from _run_dask(fn, context, inputs, scheduler)
    elif workers is None or workers == 1:
        for item in inputs:
            yield fn(context, *item)
    else:
        yield from _run_processes(fn, context, inputs, workers)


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


_CONTEXT = None


def _init_worker(context) -> None:
    global _CONTEXT
    _CONTEXT = context


def _call_with_context(fn, *item):
    return fn(_CONTEXT, *item)


def _run_processes(fn, context, inputs, workers: int) -> Iterator:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(context,)
    ) as pool:
        try:
            yield from _bounded(
                lambda item: pool.submit(_call_with_context, fn, *item),
                inputs,
                2 * workers,
                lambda f: f.result(),
            )
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _run_dask(fn, context, inputs, scheduler) -> Iterator:
    try:
        from dask.distributed import Client
    except ImportError:
        raise ParameterError(DASK_EXTRA) from None
    own = isinstance(scheduler, str)
    client = Client(scheduler) if own else scheduler
    try:
        n = max(1, len(client.scheduler_info().get("workers", {})))
        # unique keys (hash=False): a later run scattering the same context must not share its key
        ctx_future = client.scatter(context, broadcast=True, hash=False)

        def submit(item):
            data = [
                client.scatter(x, hash=False) if hasattr(x, "nbytes") and x.nbytes > 1 << 20 else x
                for x in item
            ]
            # keep the scattered inputs referenced until the result is back (else Dask may drop them)
            return client.submit(fn, ctx_future, *data, pure=False), data

        yield from _bounded(submit, inputs, 2 * n, lambda pair: pair[0].result())
    finally:
        if own:
            client.close()
