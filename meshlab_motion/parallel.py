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

from .errors import MeshlabMotionError, ParameterError
from .extras import require
from .validation import check_workers

__all__ = ["DASK_RETRIES", "Runner", "check_workers", "dask_client", "run_jobs", "run_ordered"]

_NO_CONTEXT = object()
#: A Dask job that raises (a transient failure: storage, memory) runs again up to this many times
#: (``Client.submit(retries=)``); a job whose worker is lost is rescheduled by Dask itself (up to
#: ``distributed.scheduler.allowed-failures``). Bad input (``errors.MeshlabMotionError``) is not retried:
#: it is returned as a value and raised here.
DASK_RETRIES = 2
#: A job's context kept per worker process (the newest; a call's contexts are few).
CONTEXTS_KEPT = 4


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
    in order (one :class:`Runner` for this call).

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
    with Runner(workers, scheduler) as runner:
        yield from runner.run_ordered(fn, inputs, context=context)


class Runner:
    """Workers kept for several calls (the passes of one encode): local processes or a Dask client.

    ``run_ordered(fn, inputs, context=, affinity=)`` is :func:`run_ordered` on these workers. A
    context is sent once per worker and kept there for the runner's life, so what a job leaves in it
    (the codec's per-worker memo: bases, the first pass's coders) serves the next call's jobs;
    ``affinity(item) -> key`` sends an item to the worker that last ran an item of the same key (the
    second pass of a fragment where its first pass ran: Dask's ``workers=`` hint with
    ``allow_other_workers``, or the same local process when it is not busy). Local workers are
    ``workers`` single-process pools (spawned: a clean interpreter), started on first use and stopped
    by :meth:`close` (``with Runner(...)``). Results never depend on where a job ran.

    Parameters
    ----------
    workers : int, optional
        Local processes (None or 1: every job runs in this process).
    scheduler : str, distributed.Client or cluster, optional
        A Dask scheduler (not with ``workers`` > 1).
    """

    def __init__(self, workers: int | None = None, scheduler=None):
        self.workers = check_workers(workers, scheduler)
        self.scheduler = scheduler
        self._pools: list = []
        self._client = None
        self._own_client = False
        self._contexts: dict = {}  # id(context) -> (key, context, workers that have it / Dask future)
        self._placed: dict = {}  # affinity key -> worker (index or Dask address)
        self.placements: list = []  # (affinity key, worker) of every job run, in order (for tests)

    @property
    def local(self) -> bool:
        """Jobs run in this process."""
        return self.scheduler is None and (self.workers is None or self.workers == 1)

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc) -> None:
        self.close(cancel=exc[0] is not None)

    def close(self, cancel: bool = False) -> None:
        for pool in self._pools:
            pool.shutdown(wait=not cancel, cancel_futures=cancel)
        self._pools = []
        if self._client is not None and self._own_client:
            self._client.close()
        self._client = None
        self._contexts.clear()

    def run_ordered(self, fn: Callable, inputs: Iterable[tuple], *, context=_NO_CONTEXT,
                    affinity: Callable | None = None) -> Iterator:
        """Yield ``fn(context, *item)`` (``fn(*item)`` without a context) for every item, in order."""
        if self.scheduler is not None:
            yield from self._run_dask(fn, context, inputs, affinity)
        elif self.local:
            for item in inputs:
                yield fn(*item) if context is _NO_CONTEXT else fn(context, *item)
        else:
            yield from self._run_processes(fn, context, inputs, affinity)

    # -- local processes --------------------------------------------------------------------------
    def _context_key(self, context) -> int | None:
        if context is _NO_CONTEXT:
            return None
        entry = self._contexts.get(id(context))
        if entry is None:
            entry = (len(self._contexts) + 1, context, set())  # the context is kept: its id stays unique
            self._contexts[id(context)] = entry
        return entry[0]

    def _pick(self, key, load: list[int]) -> int:
        w = self._placed.get(key) if key is not None else None
        if w is not None and load[w] < 2:
            return w
        return min(range(len(load)), key=lambda i: (load[i], i))

    def _run_processes(self, fn, context, inputs, affinity) -> Iterator:
        if not self._pools:
            ctx = multiprocessing.get_context("spawn")
            self._pools = [ProcessPoolExecutor(max_workers=1, mp_context=ctx) for _ in range(self.workers)]
        key = self._context_key(context)
        have = self._contexts[id(context)][2] if key is not None else set()
        load = [0] * len(self._pools)
        pending: deque = deque()
        it = iter(inputs)
        done = False
        try:
            while True:
                while not done and len(pending) < 2 * len(self._pools):
                    try:
                        item = next(it)
                    except StopIteration:
                        done = True
                        break
                    a = None if affinity is None else affinity(item)
                    w = self._pick(a, load)
                    if key is not None and w not in have:  # the context once per worker (pools are FIFO)
                        self._pools[w].submit(_set_context, key, context)
                        have.add(w)
                    pending.append((self._pools[w].submit(_call, key, fn, *item), w, a))
                    load[w] += 1
                if not pending:
                    return
                future, w, a = pending.popleft()
                result = future.result()
                load[w] -= 1
                if a is not None:
                    self._placed[a] = w
                self.placements.append((a, w))
                yield result
        except BaseException:
            for f, _, _ in pending:
                f.cancel()
            raise

    # -- Dask ---------------------------------------------------------------------------------------
    def _run_dask(self, fn, context, inputs, affinity) -> Iterator:
        if self._client is None:
            self._client, self._own_client = dask_client(self.scheduler)
        client = self._client
        n = max(1, len(client.scheduler_info().get("workers", {})))
        ctx_future = None
        if context is not _NO_CONTEXT:
            entry = self._contexts.get(id(context))
            if entry is None:
                # unique keys (hash=False): a later run scattering the same context must not share its key
                entry = (0, context, client.scatter(context, broadcast=True, hash=False))
                self._contexts[id(context)] = entry
            ctx_future = entry[2]

        def submit(item):
            data = [
                client.scatter(x, hash=False) if hasattr(x, "nbytes") and x.nbytes > 1 << 20 else x
                for x in item
            ]
            args = data if ctx_future is None else [ctx_future, *data]
            a = None if affinity is None else affinity(item)
            hint = self._placed.get(a) if a is not None else None
            where = {} if hint is None else {"workers": [hint], "allow_other_workers": True}
            future = client.submit(_dask_call, fn, *args, pure=False, retries=DASK_RETRIES, **where)
            # keep the scattered inputs referenced until the result is back (else Dask may drop them)
            return future, data, a

        def result(entry):
            future, _, a = entry
            value, where = future.result()
            if isinstance(value, _Failed):
                raise value.error
            if a is not None:
                self._placed[a] = where
            self.placements.append((a, where))
            return value

        yield from _bounded(submit, inputs, 2 * n, result)


class _Failed:
    """A job's bad-input error, carried back as a value (so Dask does not retry it)."""

    def __init__(self, error: BaseException):
        self.error = error


def _dask_call(fn, *args):
    """``(fn(*args), this worker's address)``; a ``MeshlabMotionError`` (bad input) comes back as a
    :class:`_Failed` value rather than raised: a retry would fail the same way."""
    from distributed import get_worker

    try:
        value = fn(*args)
    except MeshlabMotionError as e:
        value = _Failed(e)
    return value, get_worker().address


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


#: A worker process's copies of the contexts of the runner using it, by key (set by ``_set_context``,
#: submitted to the process before the first job that needs it): the process, and so this value,
#: lives for one :class:`Runner`.
_WORKER_CONTEXTS: dict = {}


def _set_context(key: int, context) -> None:
    while len(_WORKER_CONTEXTS) >= CONTEXTS_KEPT:
        _WORKER_CONTEXTS.pop(next(iter(_WORKER_CONTEXTS)))
    _WORKER_CONTEXTS[key] = context


def _call(key, fn, *item):
    return fn(*item) if key is None else fn(_WORKER_CONTEXTS[key], *item)
