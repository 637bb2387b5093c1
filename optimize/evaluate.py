"""Evaluating batches of points: store look-up first, then parallel evaluation, then the store.

A *record* is the JSON-able dict stored per evaluation: the evaluator's measurements (``phi``,
``Z``, ... and for real packings ``vertices`` (V, 2) m of the decoded grain, ``area`` m^2 and
``rrd``, the packing's recording) plus ``z`` [z3, z4], ``valid`` (bool), ``reason`` (why not valid)
and ``stage`` (``decode`` for a point that decodes to no grain). Invalid decodes are stored too:
decoding is deterministic, so there is no point in trying again. Failures of the evaluation itself
(an exception in the simulation) are returned with ``transient: true`` and not stored, so a rerun
tries them again.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from optimize.objective import Evaluator, with_seed
from optimize.store import evaluation_key, split_config
from warpgrain.errors import UserError
from warpgrain.shape.grain import ShapeError
from warpgrain.sweep.store import ResultKey

MAX_CONSECUTIVE_FAILURES = 3
"""Stop the run after this many evaluations in a row fail with an exception (a broken setup)."""


def evaluate_point(evaluator: Evaluator, z: Sequence[float], record_path: str | None) -> dict[str, Any]:
    """Evaluate one point z (2,) and return its record (runs in a worker process). Never raises for
    a broken shape or a failed simulation; `UserError`s other than `ShapeError` (bad settings that
    would fail every point) and KeyboardInterrupt do propagate."""
    zz = np.asarray(z, dtype=np.float64)
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        metrics = dict(evaluator(zz, record_path))
    except ShapeError as err:
        return {
            "valid": False,
            "reason": str(err),
            "stage": "decode",
            "eval_wall_s": time.perf_counter() - t0,
        }
    except UserError:
        raise
    except Exception as err:
        return {
            "valid": False,
            "reason": f"{type(err).__name__}: {err}",
            "stage": "evaluation",
            "transient": True,
            "eval_wall_s": time.perf_counter() - t0,
        }
    metrics["valid"] = True
    for name in ("phi", "Z"):
        v = metrics.get(name)
        if v is None or not math.isfinite(float(v)):
            metrics["valid"] = False
            metrics["reason"] = f"measurement {name} is not a finite number ({v!r})"
            metrics["stage"] = "measurement"
    if record_path and os.path.exists(record_path):
        metrics["rrd"] = record_path
    metrics["eval_wall_s"] = time.perf_counter() - t0
    # CPU seconds of this process: on a shared, oversubscribed machine the wall time above says
    # more about the neighbours than about the evaluation (Warp's CPU kernels use one thread).
    metrics["eval_cpu_s"] = time.process_time() - c0
    return metrics


Task = tuple[int, list[float], str | None, int | None]
"""(index in the batch, z, recording path, seed or None for the evaluator's own)."""


def _evaluate_task(evaluator: Evaluator, task: Task) -> dict[str, Any]:
    # Top level so functools.partial(_evaluate_task, evaluator) pickles for worker processes.
    _, z, record_path, seed = task
    return evaluate_point(evaluator if seed is None else with_seed(evaluator, seed), z, record_path)


class EvaluationRunner:
    """Evaluates batches of points through a store and an executor.

    ``packings_dir`` receives one .rrd per simulated point (the evaluator writes it). Counters:
    ``n_simulated`` (evaluations run this time), ``n_cached`` (store hits).
    """

    def __init__(self, evaluator: Evaluator, store: Any, executor: Any, packings_dir: str | None) -> None:
        self.evaluator = evaluator
        self.config = evaluator.config()
        self.store = store
        self.executor = executor
        self.packings_dir = packings_dir
        self.n_simulated = 0
        self.n_cached = 0
        self._consecutive_failures = 0
        if packings_dir:
            os.makedirs(packings_dir, exist_ok=True)

    def record_path(self, z: np.ndarray, key: ResultKey) -> str | None:
        """Where the packing of z is recorded: a readable name plus a hash suffix for uniqueness."""
        if not self.packings_dir:
            return None
        tag = hashlib.sha256(repr(tuple(key)).encode()).hexdigest()[:8]
        return os.path.join(self.packings_dir, f"packing_z3_{z[0]:+.3f}_z4_{z[1]:+.3f}_{tag}.rrd")

    def key(self, z: np.ndarray, seed: int | None = None) -> ResultKey:
        """Store key of the evaluation of z (2,) with ``seed`` (None: the evaluator's own)."""
        config = self.config if seed is None else {**self.config, "seed": int(seed)}
        return evaluation_key(config, z)

    def run(
        self,
        points: Sequence[np.ndarray],
        seeds: Sequence[int | None] | None = None,
        on_result: Callable[[], None] | None = None,
    ) -> list[tuple[dict[str, Any], bool]]:
        """Evaluate ``points`` (each (2,) float64); returns ``(record, cached)`` in input order.

        ``seeds`` (one per point, None for the evaluator's own seed): pour a point with another
        seed (`with_seed`), stored under that seed. ``on_result`` is called once per point as it is
        done (a progress bar). Each finished evaluation is put in the store as
        soon as it completes, so a kill loses only evaluations still running; what is returned,
        and the stop after `MAX_CONSECUTIVE_FAILURES` failures in a row, follow the input order,
        never the order in which the workers finish.
        """
        seeds = list(seeds) if seeds is not None else [None] * len(points)
        out: list[tuple[dict[str, Any], bool] | None] = [None] * len(points)
        keys: dict[int, ResultKey] = {}
        tasks: list[Task] = []
        for i, (z, seed) in enumerate(zip(points, seeds, strict=True)):
            z = np.asarray(z, dtype=np.float64)
            key = self.key(z, seed)
            stored = self.store.get(key)
            if stored is not None:
                out[i] = (stored, True)
                self.n_cached += 1
                if on_result is not None:
                    on_result()
                continue
            keys[i] = key
            tasks.append((i, [float(z[0]), float(z[1])], self.record_path(z, key), seed))
        fn = functools.partial(_evaluate_task, self.evaluator)
        _, rest = split_config(self.config)
        for task, outcome in self.executor.map_unordered(fn, tasks):
            i, z, _, _ = task
            if isinstance(outcome, UserError):
                raise outcome  # bad settings: every point would fail the same way
            if isinstance(outcome, BaseException):  # the worker died, or the executor failed the task
                outcome = {
                    "valid": False,
                    "reason": f"{type(outcome).__name__}: {outcome}",
                    "stage": "evaluation",
                    "transient": True,
                }
            record = dict(outcome)
            record["z"] = z
            self.n_simulated += 1
            if record.get("transient"):
                self.store.log_failure(keys[i], record["reason"])
            else:
                self.store.put(keys[i], record, config=rest, if_exists="skip")
            out[i] = (record, False)
            if on_result is not None:
                on_result()
        for i in sorted(keys):  # failures in input order: the same stop whatever finished first
            record = out[i][0]  # type: ignore[index]
            if record.get("transient"):
                self._consecutive_failures += 1
                print(f"warning: evaluation at z = {record['z']} failed: {record['reason']}", file=sys.stderr)
                if self._consecutive_failures >= MAX_CONSECUTIVE_FAILURES:
                    raise RuntimeError(
                        f"{self._consecutive_failures} evaluations in a row failed; last: {record['reason']}"
                    )
            else:
                self._consecutive_failures = 0
        return [o for o in out if o is not None]
