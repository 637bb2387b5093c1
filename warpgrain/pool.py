"""The one process pool: every parallel job of warpgrain runs its tasks through it.

Sweeps (`warpgrain.sweep.executor`, which adds a Dask backend and the resumable store driver),
repeats of a pour (`warpgrain.experiment.run.run_repeats`), the shape-library builder
(`warpgrain.clone.library`) and the optimiser's batches all take an `Executor` from here, so they
share one set of answers to the questions a pool raises:

- start method: ``spawn`` (default) or ``forkserver``, never ``fork``: Warp and torch hold threads
  and device state that a forked child inherits half-initialised (a deadlock, not an error);
- Warp in each worker: started by `warpgrain.warp_runtime.init_warp` before the first task, so a
  machine without a GPU prints no CUDA-driver notice per worker;
- worker deaths (segfault, OOM kill, ``os._exit``): the tasks that were in flight are rerun on a
  fresh pool; one that kills its worker on every try is given up alone (`WorkerDiedError`);
- the driver writes: results come back to the process iterating `Executor.map_unordered`, which
  commits each as it arrives, so a killed run loses only the tasks in flight;
- Ctrl-C / SIGTERM (`warpgrain.signals`) or any early exit from the iteration terminates the
  workers and drops what was queued;
- one worker runs in the calling process (`make_pool(1)`: `SerialExecutor`), with no start-up
  cost and nothing to pickle.

Usage::

    with make_pool(workers) as pool:
        for task, outcome in pool.map_unordered(fn, tasks):
            if isinstance(outcome, BaseException):
                ...  # this task failed (raised, or its worker kept dying); the others go on
            else:
                ...  # outcome is fn(task): commit it now

Task functions must be top-level (importable, picklable) callables of one argument; tasks and
results must be picklable. Results are whatever ``fn`` returns for its task, so they do not depend
on which worker ran it or when it finished; callers that need an order use `Executor.map` or
`results_in_order` (never the arrival order).

Worker deaths: a task whose worker process dies is retried on a fresh worker; the tasks in flight
during one crash are rerun as usual, those in flight during a second one are rerun one at a time
("quarantine"), and a task that kills its worker ``max_worker_deaths`` times while running alone
surfaces as a `WorkerDiedError` outcome for that task alone.

A leaf module (standard library, `warpgrain.errors`, and `warpgrain.warp_runtime` in the workers):
every layer may use it.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from warpgrain.errors import UserError

T = TypeVar("T")
R = TypeVar("R")

MP_CONTEXTS = ("spawn", "forkserver")
"""Start methods a pool may use ("fork" is refused: see the module docstring)."""
AUTO = "auto"
"""``warp_device`` default: start Warp (on the CPU) in each worker only if the driver imported it."""

__all__ = [
    "AUTO",
    "MP_CONTEXTS",
    "Executor",
    "LocalExecutor",
    "SerialExecutor",
    "WorkerDiedError",
    "default_n_workers",
    "make_pool",
    "results_in_order",
]


class WorkerDiedError(RuntimeError):
    """The worker process running a task died (it did not raise: it vanished) too many times."""


def default_n_workers() -> int:
    """Number of usable cores (the CPU affinity mask where the OS exposes it), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


class Executor(ABC):
    """Common interface of the backends; use as a context manager (``close`` on exit)."""

    #: Name of the backend: "local", "dask" or "serial".
    backend: str = ""

    @property
    @abstractmethod
    def n_workers(self) -> int:
        """Number of tasks that can run at once (worker processes x threads; >= 1)."""

    @abstractmethod
    def map_unordered(
        self, fn: Callable[[T], R], tasks: Iterable[T], *, max_in_flight: int | None = None
    ) -> Iterator[tuple[T, R | BaseException]]:
        """Run ``fn(task)`` for every task; yield ``(task, outcome)`` pairs as they finish.

        ``outcome`` is the return value, or the exception the task raised, or a `WorkerDiedError`
        when its worker process kept dying. One task failing never stops the others and never
        raises here. ``tasks`` is consumed lazily: at most ``max_in_flight`` tasks (default
        twice `n_workers`) are submitted at a time, so a long generator costs no memory.
        The yielded ``task`` is the very object taken from ``tasks``. Stopping the iteration
        early (``break``) cancels what has not started.
        """

    def map(self, fn: Callable[[T], R], tasks: Iterable[T]) -> list[R | BaseException]:
        """Like `map_unordered`, but wait for everything and return the outcomes in task order."""
        items = list(tasks)
        index = {id(t): i for i, t in enumerate(items)}
        out: list[Any] = [None] * len(items)
        for task, outcome in self.map_unordered(fn, items):
            out[index[id(task)]] = outcome
        return out

    def close(self) -> None:  # noqa: B027 - optional hook, not abstract
        """Release the workers (idempotent)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ----------------------------------------------------------------------------------------- serial
class SerialExecutor(Executor):
    """Runs each task in the calling process, in order. No isolation: a crash kills the driver."""

    backend = "serial"

    @property
    def n_workers(self) -> int:
        return 1

    def map_unordered(
        self, fn: Callable[[T], R], tasks: Iterable[T], *, max_in_flight: int | None = None
    ) -> Iterator[tuple[T, R | BaseException]]:
        for task in tasks:
            try:
                outcome: Any = fn(task)
            except Exception as err:  # noqa: BLE001 - a failed task is an outcome, not a crash
                outcome = err
            yield task, outcome


# ----------------------------------------------------------------------------------------- local
def _watch_parent(parent_pid: int) -> None:
    # A worker whose driver was SIGKILLed would otherwise wait on its task queue forever
    # (every worker holds both ends of the queue's pipe, so it never sees EOF).
    while True:
        if os.getppid() != parent_pid:
            os._exit(3)
        time.sleep(1.0)


def _init_worker(parent_pid: int, warp_device: str | None = None) -> None:
    # One task per core: keep numerical libraries from each starting a thread per core.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="watch-parent").start()
    if warp_device is not None:
        # Started here, before any task, so the native CUDA-driver notice of a machine without a GPU
        # is dropped once per worker instead of printed by each (`warpgrain.warp_runtime`).
        from warpgrain.warp_runtime import init_warp

        init_warp(warp_device)


class LocalExecutor(Executor):
    """A `concurrent.futures.ProcessPoolExecutor` that survives worker deaths.

    Args:
        n_workers: worker processes (default: one per usable core).
        mp_context: "spawn" (default, portable) or "forkserver" (POSIX; faster start). "fork" is
            refused: a forked Warp/torch runtime can deadlock.
        max_worker_deaths: a task is given up (outcome `WorkerDiedError`) after killing this many
            workers while running alone (after it was in flight during two crashes).
        warp_device: the device each worker starts Warp for (`warpgrain.warp_runtime.init_warp`)
            before its first task: a device name ("cpu", "cuda:0"), None for no Warp, or `AUTO`
            (default): "cpu" if the driver has imported Warp, else none (analytic stand-ins and
            tests do not make their workers pay Warp's start-up).
    """

    backend = "local"

    def __init__(
        self,
        n_workers: int | None = None,
        mp_context: str = "spawn",
        max_worker_deaths: int = 3,
        warp_device: str | None = AUTO,
    ) -> None:
        if mp_context not in MP_CONTEXTS:
            raise UserError(f"mp_context must be 'spawn' or 'forkserver', got {mp_context!r}")
        if n_workers is not None and n_workers < 1:
            raise UserError(f"n_workers must be >= 1, got {n_workers}")
        if max_worker_deaths < 1:
            raise UserError(f"max_worker_deaths must be >= 1, got {max_worker_deaths}")
        self._n = n_workers or default_n_workers()
        self._ctx = multiprocessing.get_context(mp_context)
        self._max_deaths = max_worker_deaths
        self._warp_device = warp_device
        self._pool: ProcessPoolExecutor | None = None
        #: Number of times the pool was rebuilt after a worker died (diagnostics, tests).
        self.restarts = 0

    @property
    def n_workers(self) -> int:
        return self._n

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            device = self._warp_device
            if device == AUTO:
                # Decided when the pool starts, not when it is made: a driver that uses Warp by now
                # sends tasks that will.
                device = "cpu" if "warp" in sys.modules else None
            self._pool = ProcessPoolExecutor(
                max_workers=self._n, mp_context=self._ctx, initializer=_init_worker,
                initargs=(os.getpid(), device),
            )
        return self._pool

    def _discard_pool(self, terminate: bool) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if terminate:
            # Running tasks would otherwise keep their cores busy after we stopped caring.
            for proc in list(getattr(pool, "_processes", {}).values()):
                if proc.is_alive():
                    proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)

    def map_unordered(
        self, fn: Callable[[T], R], tasks: Iterable[T], *, max_in_flight: int | None = None
    ) -> Iterator[tuple[T, R | BaseException]]:
        limit = max_in_flight or 2 * self._n
        source = iter(tasks)
        exhausted = False
        inflight: dict[Future, T] = {}
        retry: deque[T] = deque()  # in flight during one crash: rerun first, in parallel as usual
        quarantine: deque[T] = deque()  # in flight during two crashes: rerun alone, to find culprits
        suspicion: dict[int, int] = {}  # id(task) -> crashes it was in flight for (not alone)
        deaths: dict[int, int] = {}  # id(task) -> crashes while running alone
        finished = False

        def take() -> T | None:
            nonlocal exhausted
            if retry:
                return retry.popleft()
            if exhausted:
                return None
            try:
                return next(source)
            except StopIteration:
                exhausted = True
                return None

        def submit(task: T, back: deque[T]) -> bool:
            try:
                inflight[self._get_pool().submit(fn, task)] = task
            except BrokenProcessPool:  # a worker died since the last look: submit after the rebuild
                back.appendleft(task)
                return False
            return True

        def outcomes(futures: Iterable[Future], crashed: list[T]) -> Iterator[tuple[T, Any]]:
            for fut in futures:
                task = inflight.pop(fut)
                err = fut.exception()
                if err is None:
                    yield task, fut.result()
                elif isinstance(err, BrokenProcessPool):
                    crashed.append(task)
                else:
                    yield task, err

        try:
            while True:
                broken = False
                if quarantine:
                    # Alone in the pool, a crash is attributable to this very task.
                    if not inflight:
                        broken = not submit(quarantine.popleft(), quarantine)
                else:
                    while len(inflight) < limit:
                        task = take()
                        if task is None:
                            break
                        if not submit(task, retry):
                            broken = True
                            break
                crashed: list[T] = []
                alone = False
                if inflight:
                    done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                    yield from outcomes(done, crashed)
                    if crashed or broken:
                        # A worker died: the pool is unusable, every other in-flight task fails too.
                        alone = not inflight and len(crashed) == 1 and not broken
                        yield from outcomes(list(inflight), crashed)
                elif not broken:
                    if exhausted and not retry and not quarantine:
                        break
                    continue
                if not (crashed or broken):
                    continue
                self._discard_pool(terminate=True)
                self.restarts += 1
                if alone:
                    task = crashed[0]
                    deaths[id(task)] = deaths.get(id(task), 0) + 1
                    if deaths[id(task)] >= self._max_deaths:
                        yield (
                            task,
                            WorkerDiedError(
                                f"worker process died {deaths[id(task)]} times running this task "
                                f"(crash, out of memory or os._exit); giving up on it"
                            ),
                        )
                    else:
                        quarantine.append(task)
                    continue
                logging.getLogger(__name__).warning(
                    "a worker process died; rerunning the %d task(s) that were in flight", len(crashed)
                )
                for task in crashed:
                    suspicion[id(task)] = suspicion.get(id(task), 0) + 1
                    # Once is bad luck (or a task that fails once); twice, find out who it is.
                    (quarantine if suspicion[id(task)] >= 2 else retry).append(task)
            finished = True
        finally:
            if not finished:
                # Early exit (break, exception, Ctrl-C): drop what is queued, stop what runs.
                self._discard_pool(terminate=True)

    def close(self) -> None:
        self._discard_pool(terminate=False)


# ----------------------------------------------------------------------------------------- helpers
def make_pool(
    workers: int | None = None,
    *,
    warp_device: str | None = AUTO,
    mp_context: str = "spawn",
    max_worker_deaths: int = 3,
) -> Executor:
    """The pool for ``workers`` parallel tasks: one runs in this process (`SerialExecutor`), more
    are spawned processes (`LocalExecutor`; ``warp_device``, ``mp_context``, ``max_worker_deaths``
    as there). ``workers`` None: one per usable core (`default_n_workers`).

    Raises:
        UserError: ``workers`` < 1, or a start method other than spawn / forkserver.
    """
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise UserError(f"workers must be >= 1, got {workers!r}")
    n = default_n_workers() if workers is None else int(workers)
    if mp_context not in MP_CONTEXTS:  # refused the same whatever the worker count
        raise UserError(f"mp_context must be 'spawn' or 'forkserver', got {mp_context!r}")
    if n == 1:
        return SerialExecutor()
    return LocalExecutor(n_workers=n, mp_context=mp_context, max_worker_deaths=max_worker_deaths,
                         warp_device=warp_device)


def results_in_order(
    executor: Executor,
    fn: Callable[[T], R],
    tasks: Sequence[T],
    on_result: Callable[[int, R], None] | None = None,
) -> list[R]:
    """``[fn(t) for t in tasks]`` run on ``executor``: the results in task order, whatever order
    they finished in.

    A failure raises the exception of the *earliest* failing task, as soon as every task before it
    has finished (at once on a serial executor), so which error a caller sees does not depend on
    worker timing either; leaving raises stops the tasks still running. ``on_result(index,
    result)`` is called in this process as each result arrives (progress bars).
    """
    items = list(tasks)
    index = {id(t): i for i, t in enumerate(items)}
    if len(index) != len(items):
        raise ValueError("results_in_order needs distinct task objects (the same object twice)")
    outcomes: dict[int, Any] = {}
    next_i = 0
    for task, outcome in executor.map_unordered(fn, items):
        i = index[id(task)]
        outcomes[i] = outcome
        if on_result is not None and not isinstance(outcome, BaseException):
            on_result(i, outcome)
        while next_i in outcomes:
            if isinstance(outcomes[next_i], BaseException):
                raise outcomes[next_i]
            next_i += 1
    return [outcomes[i] for i in range(len(items))]
