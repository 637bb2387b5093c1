"""Sweeps at scale: an executor (local processes, Dask distributed), a results store, the RCA sweep.

- `warpgrain.sweep.executor`: `make_executor`, `Executor.map_unordered`, `run_tasks`, `Task`.
- `warpgrain.sweep.store`: `ResultStore`, `ResultKey`, `config_hash`.
- `warpgrain.sweep.rca`: the paper's (R, C, A) sweep (Fig. 5) built on the two above.

The executor and store are generic: the optimiser's batch evaluations use them too.
"""

from warpgrain.sweep.executor import (
    BACKENDS,
    Executor,
    RunSummary,
    Task,
    WorkerDiedError,
    default_n_workers,
    make_executor,
    run_tasks,
)
from warpgrain.sweep.store import (
    DuplicateResultError,
    ResultKey,
    ResultStore,
    StoreError,
    canonical_json,
    config_hash,
)

__all__ = [
    "BACKENDS",
    "DuplicateResultError",
    "Executor",
    "ResultKey",
    "ResultStore",
    "RunSummary",
    "StoreError",
    "Task",
    "WorkerDiedError",
    "canonical_json",
    "config_hash",
    "default_n_workers",
    "make_executor",
    "run_tasks",
]
