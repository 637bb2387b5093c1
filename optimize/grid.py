"""Grid mode: the paper's 11 x 11 grid over S (step 0.8 on [-4, 4]^2), and its phi and Z maps (Fig. 7).

Every grid point is evaluated once, through the same store as the search (so a killed grid run
resumes, and a search reuses a grid simulation when it proposes a grid point exactly).
``result.json`` has the search's fields plus ``grid``: the axes ``z3`` (n,), ``z4`` (n,) and the
maps ``phi``, ``Z`` and ``value`` as (n, n) nested lists, ``[j][i]`` at (z3[i], z4[j]), None where
the decode failed.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from optimize.evaluate import EvaluationRunner
from optimize.objective import Evaluator
from optimize.parallel import make_executor
from optimize.recording import SearchRecorder
from optimize.results import best_entry, history_entry
from optimize.search import (
    PACKINGS_DIR,
    RECORDING_FILE,
    STORE_FILE,
    SearchConfig,
    _progress_bar,
    _write_result,
)
from optimize.space import GRID_SIZE, S_BOUNDS, grid_points
from optimize.store import open_store

FIGURE_FILE = "fig7_latent_maps.png"


def grid_maps(result: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """(z3 (n,), z4 (n,), {"phi", "Z", "value"}: (n, n) float64 with NaN for broken decodes) of a
    grid run's result.json dict."""
    g = result["grid"]
    maps = {
        k: np.array([[np.nan if v is None else v for v in row] for row in g[k]], dtype=np.float64)
        for k in ("phi", "Z", "value")
    }
    return np.asarray(g["z3"], dtype=np.float64), np.asarray(g["z4"], dtype=np.float64), maps


def run_grid(
    evaluator: Evaluator,
    out_dir: str,
    *,
    objective: str = "phi",
    weight: float = 0.5,
    bounds: np.ndarray = S_BOUNDS,
    size: int = GRID_SIZE,
    store: Any = None,
    executor: Any = None,
    workers: int = 1,
    scheduler: str | None = None,
    progress: bool = False,
    record: bool = True,
    figure: bool = True,
) -> dict[str, Any]:
    """Evaluate the ``size`` x ``size`` grid over ``bounds``; write result.json (and the Fig. 7 PNG,
    ``fig7_latent_maps.png``, and the run's recording); return the result dict."""
    cfg = SearchConfig(
        objective=objective,
        weight=weight,
        budget=size * size,
        batch=max(1, workers),
        bounds=np.asarray(bounds, dtype=np.float64),
    ).checked()
    t0 = time.perf_counter()
    os.makedirs(out_dir, exist_ok=True)
    own_store = store is None
    store = store if store is not None else open_store(os.path.join(out_dir, STORE_FILE))
    own_executor = executor is None
    executor = executor if executor is not None else make_executor(workers, scheduler)
    runner = EvaluationRunner(evaluator, store, executor, os.path.join(out_dir, PACKINGS_DIR))
    z3, z4, points = grid_points(cfg.bounds, size)
    recorder = (
        SearchRecorder(os.path.join(out_dir, RECORDING_FILE), cfg.bounds, objective) if record else None
    )
    bar = _progress_bar(len(points), progress, "grid")
    history: list[dict[str, Any]] = []
    records: list[dict[str, Any]] = []
    chunk = max(1, getattr(executor, "n_workers", workers))
    try:
        for start in range(0, len(points), chunk):
            for rec, cached in runner.run(list(points[start : start + chunk])):
                entry = history_entry(len(history), rec, cached, "grid", cfg.objective, cfg.weight)
                history.append(entry)
                records.append(rec)
                best = best_entry(history)
                if recorder is not None:
                    recorder.log_evaluation(entry["i"], entry, best, vertices=rec.get("vertices"))
                if bar is not None:
                    bar.update(1)
                    if best is not None:
                        bar.set_postfix_str(f"best {cfg.objective} {best['value']:.4g}", refresh=False)
    except BaseException:
        if recorder is not None:
            recorder.abort()
        raise
    finally:
        if bar is not None:
            bar.close()
        if own_executor:
            executor.close()
        if own_store:
            store.close()

    def as_map(field: str) -> list[list[float | None]]:
        flat = [e.get(field) if e["valid"] else None for e in history]
        return [flat[j * size : (j + 1) * size] for j in range(size)]

    grid = {
        "z3": z3.tolist(),
        "z4": z4.tolist(),
        "phi": as_map("phi"),
        "Z": as_map("Z"),
        "value": as_map("value"),
    }
    extra: dict[str, Any] = {"grid": grid}
    if figure:
        from warpgrain.plots import plot_latent_maps

        outlines = {(k // size, k % size): r["vertices"] for k, r in enumerate(records) if r.get("vertices")}
        fig_path = os.path.join(out_dir, FIGURE_FILE)
        maps = {"phi": _nan(grid["phi"]), "Z": _nan(grid["Z"])}
        n = evaluator.config().get("n")
        title = f"S grid {size} x {size}" + (
            f", {n} grains, preset {evaluator.config().get('preset')}" if n else ""
        )
        plot_latent_maps(z3, z4, maps, fig_path, grains=outlines, title=title)
        extra["paths"] = {"figure": fig_path}
    result = _write_result(
        out_dir,
        cfg,
        history,
        records,
        runner,
        t0,
        finished=True,
        recorder=recorder,
        model=None,
        mode="grid",
        extra=extra,
    )
    return result


def _nan(rows: list[list[float | None]]) -> np.ndarray:
    return np.array([[np.nan if v is None else v for v in row] for row in rows], dtype=np.float64)
