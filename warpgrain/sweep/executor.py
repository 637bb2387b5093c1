"""Run many independent simulations: one interface, three backends.

- ``"local"`` (default): a pool of worker processes on this machine, one per core, started with
  the ``spawn`` context (or ``forkserver``) because Warp and torch hold threads and device state
  that must not be forked.
- ``"dask"``: Dask distributed. ``scheduler="tcp://host:8786"`` uses an existing cluster (for
  example one started by dask-jobqueue on SLURM, or ``dask scheduler`` + ``dask worker``);
  without it a ``LocalCluster`` of ``n_workers`` single-threaded worker processes is started and
  torn down with the executor.
- ``"serial"``: everything in the calling process, one task at a time (debugging, tiny runs).

Usage::

    with make_executor("local", n_workers=2) as ex:
        for task, outcome in ex.map_unordered(simulate, tasks):
            if isinstance(outcome, BaseException):
                ...  # this task failed (raised, or its worker died); the others go on
            else:
                ...  # outcome is simulate(task)

Task functions must be top-level (importable, picklable) callables of one argument; tasks and
results must be picklable. Only the driver (the process iterating ``map_unordered``) should write
results anywhere durable (see `warpgrain.sweep.store` and `run_tasks`), so a killed worker can lose
nothing but the task it was running, and that task is retried.

Worker deaths: a task whose worker process dies (segfault, OOM kill, ``os._exit``) is retried on a
fresh worker; a task that kills its worker on every try is given up after ``max_worker_deaths``
deaths and surfaces as a `WorkerDiedError` outcome for that task alone. Both backends learn which
task killed a worker by re-running suspects one at a time ("quarantine"): the local backend reruns
the tasks that were in flight during a crash as usual, and quarantines those in flight during a
second one; Dask quarantines the tasks its own retries (``distributed.scheduler.allowed-failures``)
gave up on because they shared a dying worker.
"""

from __future__ import annotations

import functools
import logging
import multiprocessing
import os
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

from warpgrain.errors import UserError

if TYPE_CHECKING:
    from warpgrain.sweep.store import ResultKey, ResultStore

T = TypeVar("T")
R = TypeVar("R")

BACKENDS = ("local", "dask", "serial")

__all__ = [
    "BACKENDS",
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "RunSummary",
    "SerialExecutor",
    "Task",
    "WorkerDiedError",
    "default_n_workers",
    "make_executor",
    "run_tasks",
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


def _init_worker(parent_pid: int, start_warp: bool = False) -> None:
    # One task per core: keep numerical libraries from each starting a thread per core.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="watch-parent").start()
    if start_warp:
        # Started here, before any task, so the native CUDA-driver notice of a machine without a GPU
        # is dropped once per worker instead of printed by each (`warpgrain.warp_runtime`).
        from warpgrain.warp_runtime import init_warp

        init_warp("cpu")


class LocalExecutor(Executor):
    """A `concurrent.futures.ProcessPoolExecutor` that survives worker deaths.

    Args:
        n_workers: worker processes (default: one per usable core).
        mp_context: "spawn" (default, portable) or "forkserver" (POSIX; faster start). "fork" is
            refused: a forked Warp/torch runtime can deadlock.
        max_worker_deaths: a task is given up (outcome `WorkerDiedError`) after killing this many
            workers while running alone (after it was in flight during two crashes).
    """

    backend = "local"

    def __init__(self, n_workers: int | None = None, mp_context: str = "spawn", max_worker_deaths: int = 3):
        if mp_context not in ("spawn", "forkserver"):
            raise UserError(f"mp_context must be 'spawn' or 'forkserver', got {mp_context!r}")
        if n_workers is not None and n_workers < 1:
            raise UserError(f"n_workers must be >= 1, got {n_workers}")
        if max_worker_deaths < 1:
            raise UserError(f"max_worker_deaths must be >= 1, got {max_worker_deaths}")
        self._n = n_workers or default_n_workers()
        self._ctx = multiprocessing.get_context(mp_context)
        self._max_deaths = max_worker_deaths
        self._pool: ProcessPoolExecutor | None = None
        #: Number of times the pool was rebuilt after a worker died (diagnostics, tests).
        self.restarts = 0

    @property
    def n_workers(self) -> int:
        return self._n

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # A driver that uses Warp sends tasks that will; one that never imported it (analytic
            # stand-ins, tests) does not make its workers pay Warp's start-up.
            start_warp = "warp" in sys.modules
            self._pool = ProcessPoolExecutor(
                max_workers=self._n, mp_context=self._ctx, initializer=_init_worker,
                initargs=(os.getpid(), start_warp),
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


# ----------------------------------------------------------------------------------------- dask
class DaskExecutor(Executor):
    """Tasks on a Dask distributed cluster.

    Args:
        scheduler: address of a running scheduler ("tcp://10.0.0.5:8786"), e.g. from
            dask-jobqueue's ``SLURMCluster().scheduler_address``. None starts a `LocalCluster`.
        n_workers: worker processes of the LocalCluster (default one per core, one thread each).
            Ignored with ``scheduler`` (the cluster's size is whatever it is).
        connect_timeout_s: how long to wait for the scheduler to answer.
    """

    backend = "dask"

    def __init__(
        self, scheduler: str | None = None, n_workers: int | None = None, connect_timeout_s: float = 30.0
    ):
        import dask
        from distributed import Client, LocalCluster

        if n_workers is not None and n_workers < 1:
            raise UserError(f"n_workers must be >= 1, got {n_workers}")
        self._cluster = None
        self._config: Any = None
        if scheduler:
            try:
                self._client = Client(scheduler, timeout=connect_timeout_s, set_as_default=False)
            except (OSError, TimeoutError) as err:
                raise UserError(
                    f"cannot reach the Dask scheduler at {scheduler} ({err}); start one "
                    f"(`dask scheduler` / dask-jobqueue) or drop --scheduler to use local processes"
                ) from err
        else:
            # LocalCluster closes a nanny whose worker stays unregistered for lost-worker-timeout
            # (read when a worker is lost, so hold the setting while the cluster lives): a worker
            # that a bad task kills again and again would be culled for good, and a task waiting
            # for a worker would wait forever. Our nannies restart their workers; let them.
            self._config = dask.config.set({"distributed.deploy.lost-worker-timeout": "7 days"})
            # Spawned, single-threaded workers: the same isolation as the local backend.
            with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
                self._cluster = LocalCluster(
                    n_workers=n_workers or default_n_workers(),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.CRITICAL,  # failures are reported per task
                )
            self._client = Client(self._cluster, set_as_default=False)
        self._n_cache = (0.0, 1)

    @property
    def client(self) -> Any:
        """The `distributed.Client` (for users who need more than `map_unordered`)."""
        return self._client

    @property
    def n_workers(self) -> int:
        now = time.monotonic()
        if now - self._n_cache[0] > 2.0:  # the cluster may scale; don't ask on every task
            self._n_cache = (now, max(1, sum(self._client.nthreads().values())))
        return self._n_cache[1]

    def map_unordered(
        self, fn: Callable[[T], R], tasks: Iterable[T], *, max_in_flight: int | None = None
    ) -> Iterator[tuple[T, R | BaseException]]:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        source = iter(tasks)
        exhausted = False
        inflight: dict[str, tuple[Any, T, bool]] = {}  # key -> (future, task, submitted alone)
        quarantine: deque[T] = deque()  # given up by Dask while sharing a worker: rerun alone
        ac = as_completed(loop=self._client.loop)
        finished = False

        def submit(task: T, alone: bool) -> None:
            # pure=False: a fresh key per submission, so a rerun is never served from cache.
            fut = self._client.submit(fn, task, pure=False)
            inflight[fut.key] = (fut, task, alone)
            ac.add(fut)

        def refill() -> None:
            nonlocal exhausted
            if quarantine:
                if not inflight:
                    submit(quarantine.popleft(), alone=True)
                return
            limit = max_in_flight or 2 * self.n_workers
            while not exhausted and len(inflight) < limit:
                try:
                    task = next(source)
                except StopIteration:
                    exhausted = True
                    return
                submit(task, alone=False)

        try:
            while True:
                refill()
                if not inflight:
                    break
                self._wait_ready(ac)
                fut = next(ac)
                _, task, alone = inflight.pop(fut.key)
                outcome: Any
                if fut.status == "finished":
                    outcome = fut.result()
                elif fut.status == "error":
                    err = fut.exception()
                    if isinstance(err, KilledWorker):
                        if not alone:
                            # Dask blames every task that was on a dying worker; only a task
                            # that keeps killing workers while running alone is the culprit.
                            fut.release()
                            quarantine.append(task)
                            continue
                        wd = WorkerDiedError(f"Dask gave up on this task after its workers died: {err}")
                        wd.__cause__ = err
                        err = wd
                    outcome = err
                else:  # cancelled (scheduler restarted, client lost the task)
                    outcome = WorkerDiedError(f"Dask task ended as {fut.status!r}")
                fut.release()
                yield task, outcome
            finished = True
        finally:
            if not finished:
                futs = [f for f, _, _ in inflight.values()]
                if futs:
                    self._client.cancel(futs)

    def _wait_ready(self, ac: Any, warn_after_s: float = 60.0) -> None:
        # Block until a future is done, saying so when the cluster has no worker at all (a
        # dask-jobqueue cluster waiting for its jobs, or workers that died and did not return).
        t0 = last = time.monotonic()
        while not ac.has_ready():
            time.sleep(0.02)
            now = time.monotonic()
            if now - last >= warn_after_s:
                last = now
                if not self._client.nthreads():
                    logging.getLogger(__name__).warning(
                        "no Dask worker connected to %s for %.0f s; waiting for workers",
                        self._client.scheduler.address,
                        now - t0,
                    )

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None
        if self._config is not None:
            self._config.__exit__(None, None, None)
            self._config = None


def make_executor(
    backend: str = "local",
    n_workers: int | None = None,
    scheduler: str | None = None,
    **kwargs: Any,
) -> Executor:
    """Build an executor.

    Args:
        backend: "local" (processes on this machine), "dask" (Dask distributed) or "serial".
            ``scheduler`` given with backend "local" switches to "dask" (the address says it all).
        n_workers: parallel tasks (default one per usable core). Ignored with an existing cluster.
        scheduler: Dask scheduler address "tcp://host:port" of an existing cluster.
        **kwargs: backend-specific options (`LocalExecutor`: mp_context, max_worker_deaths;
            `DaskExecutor`: connect_timeout_s).

    Raises:
        UserError: unknown backend, bad worker count, unreachable scheduler.
    """
    if scheduler and backend == "local":
        backend = "dask"
    if backend == "local":
        return LocalExecutor(n_workers=n_workers, **kwargs)
    if backend == "dask":
        return DaskExecutor(scheduler=scheduler, n_workers=n_workers, **kwargs)
    if backend == "serial":
        if scheduler:
            raise UserError("--scheduler needs backend 'dask'")
        return SerialExecutor()
    raise UserError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")


# ----------------------------------------------------------------------------------------- driver
@dataclass(frozen=True)
class Task:
    """One simulation to run: where its result goes, and what the task function receives.

    Attributes:
        key: the store key of the result (shape id, seed, config hash).
        payload: the argument of the task function (picklable; plain dicts/lists/numbers are best).
        config: the full configuration that ``key.config_hash`` hashes (recorded once per hash in
            the store so every row can be traced back); None to skip recording it.
    """

    key: ResultKey
    payload: Any
    config: dict | None = None


@dataclass
class RunSummary:
    """What `run_tasks` did. ``failures`` lists (key, "ErrorType: message") of failed tasks."""

    total: int = 0
    skipped: int = 0
    done: int = 0
    failed: int = 0
    failures: list[tuple[Any, str]] = field(default_factory=list)
    wall_s: float = 0.0


def _apply(fn: Callable[[Any], dict], task: Task) -> dict:
    # Top level, so functools.partial(_apply, fn) pickles (a lambda or closure would not).
    return fn(task.payload)


def run_tasks(
    fn: Callable[[Any], dict],
    tasks: Iterable[Task],
    store: ResultStore,
    executor: Executor,
    *,
    progress: bool = True,
    desc: str = "tasks",
    on_result: Callable[[Task, dict], None] | None = None,
) -> RunSummary:
    """Run every task whose key is not yet in ``store``; store each result as it arrives.

    The driver (this function) is the only writer: each finished task is one atomic insert, so
    killing the driver loses at most the tasks still running, and calling `run_tasks` again with
    the same tasks runs exactly the ones missing. Failed tasks are logged in the store's failure
    table (and in the summary) but not stored as results, so a rerun retries them.

    Args:
        fn: top-level picklable function, ``fn(task.payload) -> dict`` (JSON-serialisable record).
        tasks: the full task list (done ones are skipped here, not by the caller).
        store: an open, writable `ResultStore`.
        executor: from `make_executor`.
        progress: show a tqdm bar on stderr.
        desc: label of the bar.
        on_result: called in the driver after each stored result (e.g. for live plots).

    Returns:
        A `RunSummary`.
    """
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    summary = RunSummary()
    pending: list[Task] = []
    seen = set()
    done = store.keys()
    for task in tasks:
        summary.total += 1
        if task.key in seen:
            raise ValueError(f"duplicate task key {task.key}")
        seen.add(task.key)
        if task.key in done:
            summary.skipped += 1
        else:
            pending.append(task)
    bar = tqdm(total=summary.total, initial=summary.skipped, desc=desc, disable=not progress, smoothing=0.1)
    try:
        for task, outcome in executor.map_unordered(functools.partial(_apply, fn), pending):
            if not isinstance(outcome, BaseException):
                try:
                    store.put(task.key, outcome, config=task.config, if_exists="skip")
                except (TypeError, ValueError) as err:  # not a JSON-able dict: the task's bug
                    outcome = err
                else:
                    summary.done += 1
                    if on_result is not None:
                        on_result(task, outcome)
            if isinstance(outcome, BaseException):
                msg = f"{type(outcome).__name__}: {outcome}"
                store.log_failure(task.key, msg)
                summary.failed += 1
                summary.failures.append((task.key, msg))
                bar.set_postfix(failed=summary.failed)
            bar.update(1)
    finally:
        bar.close()
        summary.wall_s = time.perf_counter() - t0
    return summary
