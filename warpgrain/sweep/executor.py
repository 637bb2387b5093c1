"""Run many independent simulations: one interface, three backends.

- ``"local"`` (default): the project's process pool (`warpgrain.pool.LocalExecutor`), one worker
  per core, started with the ``spawn`` context (or ``forkserver``) because Warp and torch hold
  threads and device state that must not be forked.
- ``"dask"``: Dask distributed. ``scheduler="tcp://host:8786"`` uses an existing cluster (for
  example one started by dask-jobqueue on SLURM, or ``dask scheduler`` + ``dask worker``);
  without it a ``LocalCluster`` of ``n_workers`` single-threaded worker processes is started and
  torn down with the executor.
- ``"serial"``: everything in the calling process, one task at a time (`warpgrain.pool.SerialExecutor`).

The pool itself (the `Executor` interface, the local and serial backends, `WorkerDiedError`,
`default_n_workers`) lives in the leaf module `warpgrain.pool`, so layers to the left of the sweep
(the library builder, `run_repeats`) share it; it is re-exported here unchanged. This module adds
the Dask backend, `make_executor` and the resumable store driver `run_tasks`.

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
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

from warpgrain.errors import UserError
from warpgrain.pool import (
    Executor,
    LocalExecutor,
    SerialExecutor,
    WorkerDiedError,
    default_n_workers,
)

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
