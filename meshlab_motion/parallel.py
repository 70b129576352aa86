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

Failures are handled alike on both engines. Bad input (``errors.MeshlabMotionError``, e.g. a garbled
frame) fails the run at once with the error the job raised (it names the fragment and the frame); it
is not retried, a retry would fail the same way. Anything else is retried: on Dask up to
``DASK_RETRIES`` times (a lost worker is rescheduled by Dask itself); a local job whose worker process
dies (killed, out of memory: ``BrokenProcessPool``) runs again once in a new process
(``LOCAL_RETRIES``), as does one that raises another exception, and the results are the same bytes. A
local job lost twice raises ``errors.WorkerError`` naming the job (``describe``: the fragment and its
frames).

Test hook (tests only; nothing else sets it): ``MESHLAB_MOTION_TEST_KILL_WORKER="NAME:K[:N]"`` makes a
local worker process kill itself (``SIGKILL``, as the out-of-memory killer does) when it starts the
``K``-th item (0-based) of a ``run_ordered`` call of the function named ``NAME``, on that item's first
``N`` attempts (default 1: the retry succeeds). It is read only by :func:`_test_kill_hook`, in the
worker processes of :meth:`Runner.run_ordered`.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from .errors import MeshlabMotionError, ParameterError, WorkerError
from .extras import require
from .validation import check_workers

__all__ = [
    "DASK_RETRIES", "LOCAL_RETRIES", "Runner", "check_workers", "dask_client", "run_jobs", "run_ordered",
]

_NO_CONTEXT = object()
#: A Dask job that raises (a transient failure: storage, memory) runs again up to this many times
#: (``Client.submit(retries=)``); a job whose worker is lost is rescheduled by Dask itself (up to
#: ``distributed.scheduler.allowed-failures``). Bad input (``errors.MeshlabMotionError``) is not retried:
#: it is returned as a value and raised here.
DASK_RETRIES = 2
#: A local job whose worker process dies (``BrokenProcessPool``: killed, out of memory) or that raises
#: something other than bad input runs again this many times, in a new process when its own died.
LOCAL_RETRIES = 1
#: The test hook's environment variable (module docstring).
KILL_WORKER_ENV = "MESHLAB_MOTION_TEST_KILL_WORKER"
#: A job's context kept per worker process (the newest; a call's contexts are few).
CONTEXTS_KEPT = 4
#: Dask's nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536`` (its default
#: ``distributed.nanny.pre-spawn-environ``). Setting that threshold also turns glibc's dynamic mmap
#: threshold off, so every numpy temporary over 128 kB is mapped, faulted in and unmapped again: on
#: 1,000 x 50k (``benchmarks/workers.py --modes dask=2``) a LocalCluster of 2 took 174.8 s and its
#: workers 279 CPU-s, against 130.6 s and 211 CPU-s with that variable left out (the local workers:
#: 127.8 s, 205 CPU-s). A job on a worker started with Dask's value sets glibc's thresholds to where
#: its own dynamic rule ends (``M_MMAP_THRESHOLD`` 32 MiB, its maximum on 64-bit; ``M_TRIM_THRESHOLD``
#: twice that), once per process: ``(M_TRIM_THRESHOLD, M_MMAP_THRESHOLD)`` values of glibc's
#: ``mallopt``. The price: freed memory goes back to the system less eagerly (the largest worker's peak
#: RSS 2,296 -> 2,550 MB on that run), for the rest of the worker's life. Any other value of the
#: variable is someone's choice, and kept.
MALLOC_THRESHOLDS = (64 << 20, 32 << 20)
DASK_MALLOC_TRIM = "65536"  # distributed.nanny.pre-spawn-environ's MALLOC_TRIM_THRESHOLD_
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
_malloc_tuned: list = []  # [whether mallopt took them] once tried in this process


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
        self._submitted = 0  # local jobs submitted (their order on each worker)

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
            if cancel:  # a failed run: its workers stopped now, then joined -- a pool left to shut down on
                # its own races the interpreter's exit (concurrent.futures' exit hook then prints
                # "OSError: Bad file descriptor" after the run's one-line error)
                for proc in list((getattr(pool, "_processes", None) or {}).values()):
                    proc.terminate()
            pool.shutdown(wait=True, cancel_futures=cancel)
        self._pools = []
        if self._client is not None and self._own_client:
            self._client.close()
        self._client = None
        self._contexts.clear()

    def run_ordered(self, fn: Callable, inputs: Iterable[tuple], *, context=_NO_CONTEXT,
                    affinity: Callable | None = None, describe: Callable | None = None) -> Iterator:
        """Yield ``fn(context, *item)`` (``fn(*item)`` without a context) for every item, in order.
        ``describe(item) -> str`` names an item in the error of a local job lost twice (default
        ``"job K"``)."""
        if self.scheduler is not None:
            yield from self._run_dask(fn, context, inputs, affinity)
        elif self.local:
            for item in inputs:
                yield fn(*item) if context is _NO_CONTEXT else fn(context, *item)
        else:
            yield from self._run_processes(fn, context, inputs, affinity, describe)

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

    def _run_processes(self, fn, context, inputs, affinity, describe) -> Iterator:
        if not self._pools:
            self._pools = [_new_pool() for _ in range(self.workers)]
        key = self._context_key(context)
        load = [0] * len(self._pools)
        pending: deque = deque()  # [future, worker, affinity key, item, ordinal, attempts, submitted]
        it = iter(inputs)
        done = False
        count = 0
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
                    entry = [None, w, a, item, count, 0, 0]
                    self._submit(entry, fn, key, context)
                    pending.append(entry)
                    load[w] += 1
                    count += 1
                if not pending:
                    return
                entry = pending[0]
                try:
                    result = entry[0].result()
                except MeshlabMotionError:  # bad input: a retry would fail the same way
                    raise
                except BrokenProcessPool:  # the process died: its jobs go to a new one
                    self._replace_pool(entry[1], pending, fn, key, context, describe)
                    continue
                except Exception:  # noqa: BLE001 - anything else runs again once (Dask: retries)
                    if entry[5] >= LOCAL_RETRIES:
                        raise
                    entry[5] += 1
                    self._submit(entry, fn, key, context)
                    continue
                pending.popleft()
                _, w, a = entry[:3]
                load[w] -= 1
                if a is not None:
                    self._placed[a] = w
                self.placements.append((a, w))
                yield result
        except BaseException:
            for entry in pending:
                entry[0].cancel()
            raise

    def _submit(self, entry: list, fn, key, context) -> None:
        """Submit ``entry``'s item to its worker (the context first when that worker lacks it)."""
        w = entry[1]
        if key is not None:
            have = self._contexts[id(context)][2]
            if w not in have:  # the context once per worker (pools are FIFO)
                self._pools[w].submit(_set_context, key, context)
                have.add(w)
        entry[0] = self._pools[w].submit(_call, key, fn, entry[4], entry[5], *entry[3])
        self._submitted += 1
        entry[6] = self._submitted  # a pool of one process runs its jobs in this order

    def _replace_pool(self, w: int, pending: deque, fn, key, context, describe) -> None:
        """Worker ``w``'s process died: a new process in its place, and its unfinished jobs submitted to
        it in order -- the first (the one that was running: a pool of one process runs its jobs in
        order) counted as an attempt; ``WorkerError`` naming it after ``LOCAL_RETRIES`` attempts."""
        lost = sorted((e for e in pending if e[1] == w and _unfinished(e[0])), key=lambda e: e[6])
        # joined, not left to the interpreter's exit: a broken pool's manager thread is gone quickly, and
        # one left behind made concurrent.futures' exit hook print "OSError: Bad file descriptor" (its
        # wake-up pipe closed) after the one-line error below
        self._pools[w].shutdown(wait=True, cancel_futures=True)
        culprit = lost[0]
        if culprit[5] >= LOCAL_RETRIES:  # (close() shuts the dead pool down again: a no-op)
            what = describe(culprit[3]) if describe is not None else f"job {culprit[4] + 1}"
            raise WorkerError(
                f"{what}: its worker process died on {culprit[5] + 1} attempts (killed, or out of memory); "
                f"try fewer --workers"
            )
        self._pools[w] = _new_pool()
        for _, _, have in self._contexts.values():  # the new process holds no context yet
            have.discard(w)
        culprit[5] += 1
        for entry in lost:
            self._submit(entry, fn, key, context)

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

    numpy_malloc()
    try:
        value = fn(*args)
    except MeshlabMotionError as e:
        value = _Failed(e)
    return value, get_worker().address


def numpy_malloc() -> bool:
    """Undo the trimming threshold a Dask nanny gives its workers (``MALLOC_THRESHOLDS``): on glibc,
    once per process and only where ``MALLOC_TRIM_THRESHOLD_`` is Dask's ``DASK_MALLOC_TRIM``; whether
    glibc took the values (False elsewhere: another C library, macOS, Windows, the variable unset or
    set to another value)."""
    if not _malloc_tuned:
        ok = False
        if sys.platform.startswith("linux") and os.environ.get("MALLOC_TRIM_THRESHOLD_") == DASK_MALLOC_TRIM:
            try:
                libc = ctypes.CDLL("libc.so.6")
                trim, mmap = MALLOC_THRESHOLDS
                ok = bool(libc.mallopt(_M_TRIM_THRESHOLD, trim))
                ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, mmap)) and ok
            except (OSError, AttributeError):  # not glibc
                ok = False
        _malloc_tuned.append(ok)
    return _malloc_tuned[0]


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


def _unfinished(future) -> bool:
    """A future that has not delivered a result (running, queued, cancelled or failed)."""
    return not future.done() or future.cancelled() or future.exception() is not None


def _new_pool() -> ProcessPoolExecutor:
    """One local worker: a pool of one spawned process (a clean interpreter)."""
    return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))


def _call(key, fn, ordinal: int, attempt: int, *item):
    numpy_malloc()  # (a local worker inherits the parent's environment: usually unset, then nothing)
    _test_kill_hook(fn, ordinal, attempt)
    return fn(*item) if key is None else fn(_WORKER_CONTEXTS[key], *item)


def _test_kill_hook(fn, ordinal: int, attempt: int) -> None:
    """The tests' lost worker (``KILL_WORKER_ENV``, module docstring): this process kills itself with
    ``SIGKILL`` when it starts item ``ordinal`` of ``fn`` on one of the attempts asked. Unset: nothing."""
    spec = os.environ.get(KILL_WORKER_ENV)
    if not spec:
        return
    name, _, rest = spec.partition(":")
    k, _, n = rest.partition(":")
    if name == getattr(fn, "__name__", None) and k.isdigit() and int(k) == ordinal and attempt < int(n or 1):
        os.kill(os.getpid(), signal.SIGKILL)
