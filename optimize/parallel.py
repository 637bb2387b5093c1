"""Executors for batches of evaluations: the project's (`warpgrain.sweep.executor`).

One local worker runs in this process (``serial``: no start-up cost, and tests can count calls);
more workers are spawned processes (``local``); a scheduler address sends the work to a Dask cluster.
"""

from __future__ import annotations

from warpgrain.errors import UserError
from warpgrain.sweep.executor import Executor
from warpgrain.sweep.executor import make_executor as sweep_make_executor


def make_executor(workers: int = 1, scheduler: str | None = None) -> Executor:
    """An executor running ``workers`` evaluations at once, or one on the Dask cluster at ``scheduler``."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise UserError(f"--workers must be an integer >= 1, got {workers!r}")
    if scheduler:
        return sweep_make_executor("dask", n_workers=workers, scheduler=scheduler)
    if workers == 1:
        return sweep_make_executor("serial")
    return sweep_make_executor("local", n_workers=workers)
