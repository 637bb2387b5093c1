"""The one process pool (`warpgrain.pool`, issue 17): what every parallel job relies on.

Must show: one worker runs in this process and more are spawned; fork is refused; results come
back in task order whatever order they finish in, and the earliest failure is the one raised;
library tasks run through the pool give the serial rows even when a worker dies mid-task; repeats
of a pour give the same numbers on one worker and on two.

Task functions are top level so spawned workers can import this module.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from warpgrain.clone import CloneParams, grid_points
from warpgrain.clone.library import run_task
from warpgrain.errors import UserError
from warpgrain.pool import LocalExecutor, SerialExecutor, make_pool, results_in_order

FAST = CloneParams(max_generations=25)
GRID = grid_points()


def slow_square(args: tuple[int, float]) -> int:
    """``i * i`` after ``delay`` s; raises for negative ``i``."""
    i, delay = args
    time.sleep(delay)
    if i < 0:
        raise ValueError(f"task {i} refuses")
    return i * i


def library_task(args: tuple) -> dict:
    """`run_task` on ``args``; the first try at the task named by a marker path kills its worker."""
    marker, task_args = args
    if marker:
        try:
            os.close(os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            pass
        else:
            time.sleep(0.3)  # mid-task, with the other worker busy too
            os.kill(os.getpid(), signal.SIGKILL)
    return run_task(*task_args)


def test_one_worker_runs_here_more_are_spawned_and_fork_is_refused() -> None:
    assert isinstance(make_pool(1), SerialExecutor)
    with make_pool(2) as pool:
        assert isinstance(pool, LocalExecutor) and pool.n_workers == 2
    for bad in (0, -1, True):
        with pytest.raises(UserError, match="workers must be >= 1"):
            make_pool(bad)
    with pytest.raises(UserError, match="mp_context"):
        make_pool(1, mp_context="fork")  # refused even where it would not be used
    with pytest.raises(UserError, match="mp_context"):
        LocalExecutor(2, mp_context="fork")


def test_results_come_in_task_order_whatever_order_they_finish() -> None:
    # Later tasks are quicker, so they finish first on two workers.
    tasks = [(i, 0.05 * (5 - i)) for i in range(6)]
    arrived: list[int] = []
    with make_pool(2) as pool:
        out = results_in_order(pool, slow_square, tasks, on_result=lambda i, r: arrived.append(i))
    assert out == [i * i for i in range(6)]
    assert sorted(arrived) == list(range(6)) and arrived != list(range(6))  # really out of order
    with make_pool(1) as pool:
        assert results_in_order(pool, slow_square, tasks) == out


def test_the_earliest_failure_is_raised_on_every_pool() -> None:
    # Task 3 fails first in time (no delay), task 1 fails later: task 1's error is the one raised.
    tasks = [(0, 0.0), (-1, 0.4), (2, 0.0), (-3, 0.0)]
    for workers in (1, 2):
        with make_pool(workers) as pool, pytest.raises(ValueError, match="task -1 refuses"):
            results_in_order(pool, slow_square, tasks)


def test_library_tasks_keep_their_rows_when_a_worker_dies(tmp_path: Path) -> None:
    points = [GRID.index((0.5, 1.0, 0.5)), GRID.index((0.8, 1.0, 0.8)), GRID.index((0.6, 0.9, 0.6))]
    task_args = [(p, r, GRID[p], 0, 1, FAST) for p in points for r in range(2)]
    want = [run_task(*a) for a in task_args]
    marker = tmp_path / "killed"
    tasks = [(str(marker) if k == 2 else "", a) for k, a in enumerate(task_args)]
    with make_pool(2, warp_device="cpu") as pool:
        got = results_in_order(pool, library_task, tasks)
        assert pool.restarts >= 1
    assert marker.exists()  # the worker really died, and its task was rerun on a fresh one
    for row, ref in zip(got, want, strict=True):
        row.pop("wall_s"), ref.pop("wall_s")  # seconds spent: the one column that may differ
        assert row == ref


def test_repeats_give_the_same_numbers_on_one_and_two_workers() -> None:
    from warpgrain.experiment.run import run_repeats
    from warpgrain.sim.scenes import disk_grain

    grain = disk_grain(radius=float(np.sqrt(6.0 / np.pi)))  # 6 m^2, the paper's grain area
    kw = {"n": 30, "preset": "fast", "seed": 3, "repeats": 2, "box": (12.0, 60.0), "rve_diameter": 6.0,
          "t_max": 3.0}
    one = run_repeats(grain, workers=1, **kw)
    two = run_repeats(grain, workers=2, **kw)
    assert [r["seed"] for r in two["repeats"]] == [3, 4]  # in repeat order, not arrival order
    timings = {"wall_s", "pour_wall_s", "cpu_s", "steps_per_s"}

    def numbers(result: dict) -> str:
        # JSON text: every value compared exactly, NaN (Z without rattlers of a tiny pile) included
        return json.dumps({k: v for k, v in result.items() if k not in timings}, sort_keys=True)

    for a, b in zip(one["repeats"], two["repeats"], strict=True):
        assert numbers(a) == numbers(b)
    for key in ("phi", "Z", "phi_mean", "Z_std", "steps", "sim_time_s"):
        assert one[key] == two[key], key
