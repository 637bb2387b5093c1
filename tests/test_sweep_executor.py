"""The executor backends and the resumable driver loop.

Must show: the same small sweep on every backend stores identical rows (Dask on a LocalCluster);
a sweep whose driver is SIGKILLed part-way, or one of whose workers kills itself, resumes with
every task stored exactly once and nothing lost or duplicated.

The task functions below are top-level so spawned workers (and Dask's) can import this module:
spawn hands the parent's sys.path to its children.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.sweep import (
    ResultKey,
    ResultStore,
    Task,
    config_hash,
    make_executor,
    run_tasks,
)

CONFIG = {"task": "cheap", "n": 7}
CHASH = config_hash(CONFIG)


# ------------------------------------------------------------------------------- task functions
def _log(payload: dict, event: str) -> None:
    if payload.get("log"):
        line = f"{payload.get('phase', '-')} {event} {payload['shape_id']} {payload['seed']} {os.getpid()}\n"
        fd = os.open(payload["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())  # one small O_APPEND write: lines never interleave
        finally:
            os.close(fd)


def cheap_task(payload: dict) -> dict:
    """Deterministic stand-in for a pluviation: a few numbers from the seed, optional mischief."""
    _log(payload, "start")
    if payload.get("sleep"):
        time.sleep(payload["sleep"])
    marker = payload.get("kill_once")
    if marker or payload.get("always_kill"):
        # Die mid-task, not the instant a fresh worker gets its first task: a Dask nanny does
        # not restart a worker that dies before it finished starting (distributed 2026.11).
        time.sleep(0.5)
    if marker:
        try:
            os.close(os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            pass
        else:
            os.kill(os.getpid(), signal.SIGKILL)  # the first try takes its worker down with it
    if payload.get("always_kill"):
        os.kill(os.getpid(), signal.SIGKILL)
    if payload.get("raise"):
        raise ValueError(f"task {payload['shape_id']}/{payload['seed']} refuses")
    rng = np.random.default_rng([payload["seed"], sum(map(ord, payload["shape_id"]))])
    x = rng.random(64)
    _log(payload, "done")
    return {"phi": float(x.mean()), "Z": float(3 + x.std()), "steps": int(rng.integers(1000, 9999))}


def make_tasks(n: int, **extra: object) -> list[Task]:
    """``n`` tasks over 3 shapes; ``extra`` goes into every payload."""
    tasks = []
    for i in range(n):
        shape_id = f"shape{i % 3}"
        payload = {"shape_id": shape_id, "seed": i, **extra}
        tasks.append(Task(ResultKey(shape_id, i, CHASH), payload, CONFIG))
    return tasks


def expected_rows(tasks: list[Task]) -> dict[ResultKey, dict]:
    return {t.key: cheap_task({"shape_id": t.payload["shape_id"], "seed": t.payload["seed"]}) for t in tasks}


def read_log(path: Path) -> list[tuple[str, str, str, int, int]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        phase, event, shape_id, seed, pid = line.split()
        out.append((phase, event, shape_id, int(seed), int(pid)))
    return out


def stored(path: Path) -> dict[ResultKey, dict]:
    with ResultStore(path, kind="test", readonly=True) as store:
        rows = list(store.rows())
    keys = [k for k, _ in rows]
    assert len(keys) == len(set(keys))  # the PRIMARY KEY makes this impossible; check anyway
    return dict(rows)


# ------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def dask_cluster():
    """One LocalCluster (2 single-threaded spawned workers) shared by this module's Dask tests."""
    import dask
    from distributed import LocalCluster

    # allowed-failures 0: Dask gives up on every task of a dying worker at once, so one death
    # exercises the executor's own retry (rerun alone), the case that otherwise takes 4 deaths.
    # lost-worker-timeout: see DaskExecutor (a worker killed repeatedly is not culled).
    settings = {"distributed.scheduler.allowed-failures": 0, "distributed.deploy.lost-worker-timeout": "1h"}
    with dask.config.set(settings):
        cluster = LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50
        )
        yield cluster
        cluster.close()


def _executor(backend: str, cluster) -> object:
    if backend == "dask":
        return make_executor("dask", scheduler=cluster.scheduler_address)
    return make_executor(backend, n_workers=2)


# ------------------------------------------------------------------------------- tests
def test_backends_store_identical_rows(tmp_path: Path) -> None:
    tasks = make_tasks(12)
    want = expected_rows(tasks)
    results = {}
    for backend in ("serial", "local", "dask"):
        path = tmp_path / f"{backend}.sqlite"
        # The Dask run starts its own LocalCluster: the path a user without a cluster takes.
        with ResultStore(path, kind="test") as store, make_executor(backend, n_workers=2) as ex:
            summary = run_tasks(cheap_task, tasks, store, ex, progress=False)
            assert ex.backend == backend
        assert (summary.total, summary.done, summary.skipped, summary.failed) == (12, 12, 0, 0)
        results[backend] = stored(path)
    assert results["serial"] == want
    assert results["local"] == want
    assert results["dask"] == want
    with ResultStore(tmp_path / "dask.sqlite", kind="test", readonly=True) as store:
        assert store.config(CHASH) == CONFIG


@pytest.mark.parametrize("backend", ["local", "dask"])
def test_task_errors_are_outcomes_and_retried_on_rerun(backend: str, tmp_path: Path, dask_cluster) -> None:
    tasks = make_tasks(6)
    bad = Task(tasks[2].key, {**tasks[2].payload, "raise": True}, CONFIG)
    tasks_with_bad = tasks[:2] + [bad] + tasks[3:]
    path = tmp_path / "s.sqlite"
    with ResultStore(path, kind="test") as store, _executor(backend, dask_cluster) as ex:
        summary = run_tasks(cheap_task, tasks_with_bad, store, ex, progress=False)
        assert (summary.done, summary.failed) == (5, 1)
        assert summary.failures[0][0] == bad.key
        assert "ValueError: task shape2/2 refuses" in summary.failures[0][1]
        assert [f[0] for f in store.failures()] == [bad.key]
        # The rerun (the bug fixed, so no "raise") runs only the task that failed.
        again = run_tasks(cheap_task, tasks, store, ex, progress=False)
        assert (again.skipped, again.done, again.failed) == (5, 1, 0)
    assert stored(path) == expected_rows(tasks)


@pytest.mark.parametrize("backend", ["local", "dask"])
def test_worker_killed_once_every_task_stored_once(backend: str, tmp_path: Path, dask_cluster) -> None:
    log = tmp_path / "log.txt"
    tasks = make_tasks(8, log=str(log), sleep=0.05)
    victim = tasks[3]
    tasks[3] = Task(victim.key, {**victim.payload, "kill_once": str(tmp_path / "killed")}, CONFIG)
    path = tmp_path / "s.sqlite"
    with ResultStore(path, kind="test") as store, _executor(backend, dask_cluster) as ex:
        summary = run_tasks(cheap_task, tasks, store, ex, progress=False)
        if backend == "local":
            assert ex.restarts >= 1
    assert (tmp_path / "killed").exists()  # the worker really died
    assert (summary.done, summary.failed) == (8, 0)
    assert stored(path) == expected_rows(tasks)
    events = read_log(log)
    victim_starts = [e for e in events if e[1] == "start" and e[3] == victim.key.seed]
    assert len(victim_starts) >= 2  # killed on the first try, rerun on a fresh worker
    assert len({e[4] for e in victim_starts}) >= 2  # ... in another process


@pytest.mark.parametrize("backend", ["local", "dask"])
def test_task_that_always_kills_its_worker_fails_alone(backend: str, tmp_path: Path, dask_cluster) -> None:
    # The innocent tasks sleep so they are often on a worker when it dies, and get blamed by Dask.
    tasks = make_tasks(5, sleep=0.2)
    tasks[0] = Task(tasks[0].key, {**tasks[0].payload, "always_kill": True}, CONFIG)
    path = tmp_path / "s.sqlite"
    with ResultStore(path, kind="test") as store, _executor(backend, dask_cluster) as ex:
        summary = run_tasks(cheap_task, tasks, store, ex, progress=False)
    assert (summary.done, summary.failed) == (4, 1)
    assert summary.failures[0][0] == tasks[0].key and "WorkerDiedError" in summary.failures[0][1]
    assert stored(path) == expected_rows(tasks[1:])


_DRIVER = """
import sys
from importlib import import_module
mod = import_module(sys.argv[1])
from warpgrain.sweep import ResultStore, make_executor, run_tasks
path, log, backend, scheduler = sys.argv[2:6]
tasks = mod.make_tasks(16, log=log, sleep=0.25, phase="first")
with ResultStore(path, kind="test") as store, make_executor(
    backend, n_workers=2, scheduler=scheduler or None
) as ex:
    run_tasks(mod.cheap_task, tasks, store, ex, progress=False)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purpose (reaped by its parent or init later).
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[-1][:1] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("backend", ["local", "dask"])
def test_driver_killed_then_resumed(backend: str, tmp_path: Path, dask_cluster) -> None:
    path, log = tmp_path / "s.sqlite", tmp_path / "log.txt"
    scheduler = dask_cluster.scheduler_address if backend == "dask" else ""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    driver = subprocess.Popen(
        [sys.executable, "-c", _DRIVER, __name__, str(path), str(log), backend, scheduler], env=env
    )
    try:
        deadline = time.monotonic() + 120
        n_before = 0
        while n_before < 4:
            assert driver.poll() is None, "driver ended before it could be killed"
            assert time.monotonic() < deadline, "driver made no progress"
            time.sleep(0.05)
            if path.exists():
                try:
                    with ResultStore(path, kind="test", readonly=True) as store:
                        n_before = len(store)
                except UserError:
                    pass  # the lock-free reader may race the creation; look again
    finally:
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=30)
    before = stored(path)
    assert 4 <= len(before) < 16  # killed part-way
    if backend == "local":
        # Its orphaned workers notice and exit instead of hogging cores.
        pids = {e[4] for e in read_log(log)}
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(p) for p in pids)
    tasks = make_tasks(16, log=str(log), sleep=0.0, phase="second")
    with ResultStore(path, kind="test") as store, _executor(backend, dask_cluster) as ex:
        summary = run_tasks(cheap_task, tasks, store, ex, progress=False)
    after = stored(path)
    assert (summary.skipped, summary.done, summary.failed) == (len(before), 16 - len(before), 0)
    assert after == expected_rows(tasks)  # all 16, each once, with the right values
    assert all(after[k] == v for k, v in before.items())  # nothing stored before was changed
    second = {(e[2], e[3]) for e in read_log(log) if e[0] == "second"}
    assert not second & {(k.shape_id, k.seed) for k in before}  # what was done was not redone


def test_make_executor_rejects_bad_arguments() -> None:
    with pytest.raises(UserError, match="unknown backend"):
        make_executor("slurm")
    with pytest.raises(UserError, match="n_workers"):
        make_executor("local", n_workers=0)
    with pytest.raises(UserError, match="mp_context"):
        make_executor("local", mp_context="fork")
    with pytest.raises(UserError, match="cannot reach the Dask scheduler"):
        make_executor("dask", scheduler="tcp://127.0.0.1:9", connect_timeout_s=2)


def test_map_orders_and_serial_outcomes() -> None:
    payloads = [{"shape_id": "s", "seed": i, "raise": i == 1} for i in range(3)]
    with make_executor("serial") as ex:
        out = ex.map(cheap_task, payloads)
    assert isinstance(out[1], ValueError)
    assert out[0] == cheap_task({"shape_id": "s", "seed": 0}) and out[2]["phi"] != out[0]["phi"]


def unstorable_task(payload: dict) -> dict:
    """Returns a record the store cannot hold (a set) for odd seeds."""
    return {"seed": payload["seed"], "bad": {1, 2}} if payload["seed"] % 2 else {"seed": payload["seed"]}


def test_unstorable_result_is_a_logged_failure_not_a_crash(tmp_path: Path) -> None:
    tasks = make_tasks(4)
    with ResultStore(tmp_path / "s.sqlite", kind="test") as store, make_executor("serial") as ex:
        summary = run_tasks(unstorable_task, tasks, store, ex, progress=False)
        assert (summary.done, summary.failed) == (2, 2)
        assert all("TypeError" in msg for _, msg in summary.failures)
        assert {k.seed for k, _ in store.rows()} == {0, 2} and len(store.failures()) == 2
