"""Surrogate-guided search over S: Sobol start, then GP + log expected improvement, in batches of q.

The loop (`run_search`):
1. The first ``n_init`` points are a scrambled Sobol sequence (seeded) over the bounds.
2. Then, batch after batch: fit the GP to every valid point so far, and propose the q points that
   maximise (q)LogEI. Invalid points (their decode failed) are kept out of the GP's data and given
   to the acquisition as *pending* points, which removes the improvement of proposing them again.
   A proposal closer than ``min_distance`` (a fraction of the box) to a point already tried is
   replaced by the next point of a second Sobol sequence: re-evaluating a point would only return
   the stored result and waste budget.
3. Each batch runs in parallel through the executor; finished evaluations go to the store at once.

Resume: the proposals are written to ``search_state.json`` before they are evaluated. A rerun with
the same settings replays them in order (finished ones come from the store, with no simulation),
then continues; a larger ``budget`` extends a finished run. Invalid points count toward the budget
(each is a proposal tried), so the loop always ends.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from optimize.evaluate import EvaluationRunner
from optimize.objective import Evaluator, check_objective
from optimize.parallel import make_executor
from optimize.recording import SearchRecorder, surrogate_grid
from optimize.results import best_entry, history_entry, write_best_grain, write_json
from optimize.space import S_BOUNDS, check_bounds, check_point
from optimize.store import config_hash, open_store
from optimize.surrogate import fit_surrogate, posterior_mean, posterior_mean_std, propose
from warpgrain.errors import UserError

STATE_FILE = "search_state.json"
RESULT_FILE = "result.json"
RECORDING_FILE = "search.rrd"
STORE_FILE = "store.sqlite"
PACKINGS_DIR = "packings"
BEST_GRAIN_FILE = "best_grain.csv"


@dataclass
class SearchConfig:
    """Settings of one search. ``bounds`` (2, 2) float64 within [-4, 4]^2."""

    objective: str = "phi"
    weight: float = 0.5
    budget: int = 20
    batch: int = 1
    seed: int = 0
    bounds: np.ndarray = field(default_factory=lambda: S_BOUNDS.copy())
    n_init: int | None = None
    """Sobol points before the GP takes over; default `default_n_init`."""
    num_restarts: int = 8
    raw_samples: int = 256
    mc_samples: int = 128
    min_distance: float = 1e-3
    """Proposals closer than this fraction of the box diagonal to a tried point are replaced."""
    image_res: int = 48
    """Pixels per side of the surrogate-mean image in the recording."""

    def checked(self) -> SearchConfig:
        """Validate every field; raise `UserError` with the fix."""
        self.objective, self.weight = check_objective(self.objective, self.weight)
        self.bounds = check_bounds(self.bounds)
        if not isinstance(self.budget, (int, np.integer)) or self.budget < 1:
            raise UserError(f"--budget must be an integer >= 1, got {self.budget!r}")
        if not isinstance(self.batch, (int, np.integer)) or self.batch < 1:
            raise UserError(f"--batch must be an integer >= 1, got {self.batch!r}")
        if self.n_init is not None and self.n_init < 1:
            raise UserError(f"n_init must be >= 1, got {self.n_init}")
        return self

    def resolved_n_init(self) -> int:
        return min(self.budget, self.n_init if self.n_init is not None else default_n_init(self.batch))

    def state_config(self, evaluator_config: dict[str, Any]) -> dict[str, Any]:
        """What must match for a rerun to replay saved proposals (the budget may differ)."""
        d = asdict(self)
        d.pop("budget")
        d.pop("image_res")
        d["bounds"] = np.asarray(self.bounds).tolist()
        d["n_init"] = self.n_init if self.n_init is not None else default_n_init(self.batch)
        d["evaluator"] = evaluator_config
        return d


def default_n_init(batch: int) -> int:
    """Space-filling start: 2d + 1 = 5 points in 2D, rounded up to whole batches."""
    return max(5, -(-5 // batch) * batch)


class _Proposals:
    """The ordered list of proposed points, persisted before evaluation (see module docstring)."""

    def __init__(self, path: str, state_config: dict[str, Any], seed: int) -> None:
        self.path = path
        self.config = state_config
        self.items: list[dict[str, Any]] = []
        self.replayed = 0
        # Second Sobol sequence for replacement points; how far it was drawn is saved, so a
        # resumed run continues it exactly where the killed one stopped.
        self.fallback = torch.quasirandom.SobolEngine(2, scramble=True, seed=seed + 7919)
        self.fallback_drawn = 0
        if os.path.exists(path):
            try:
                with open(path) as f:
                    saved = json.load(f)
            except (OSError, json.JSONDecodeError):
                saved = None
            if saved and saved.get("config") == json.loads(json.dumps(state_config, default=str)):
                self.items = list(saved.get("proposals", []))
                self.replayed = len(self.items)
                self.fallback_drawn = int(saved.get("fallback_drawn", 0))
                if self.fallback_drawn:
                    self.fallback.fast_forward(self.fallback_drawn)
            elif saved:
                print(
                    f"note: {path} belongs to a run with other settings; starting a new search "
                    "(stored simulations are still reused)",
                    file=sys.stderr,
                )

    def draw_fallback(self) -> np.ndarray:
        """Next point (2,) in the unit square of the replacement sequence."""
        self.fallback_drawn += 1
        return self.fallback.draw(1, dtype=torch.float64).numpy()[0]

    def save(self) -> None:
        write_json(
            self.path, {"config": self.config, "proposals": self.items, "fallback_drawn": self.fallback_drawn}
        )


def _scale(unit: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    return bounds[:, 0] + unit * (bounds[:, 1] - bounds[:, 0])


def run_search(
    evaluator: Evaluator,
    config: SearchConfig,
    out_dir: str,
    *,
    store: Any = None,
    executor: Any = None,
    workers: int = 1,
    scheduler: str | None = None,
    progress: bool = False,
    record: bool = True,
) -> dict[str, Any]:
    """Run (or resume) a search; write ``out_dir/result.json`` and return the same dict.

    ``store`` defaults to ``out_dir/store.sqlite``; ``executor`` to `make_executor(workers, scheduler)`.
    Files: ``result.json`` (``best_z``, ``best_value``, ``history``, ``evaluations``, ...),
    ``search.rrd`` (the search), ``packings/*.rrd`` (one per simulated packing, written by the
    evaluator), ``best_grain.csv`` (when the evaluator returns grain vertices), ``search_state.json``.
    """
    cfg = config.checked()
    t0 = time.perf_counter()
    # The GP has tens of points: threads only add overhead, and the cores belong to the simulations.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    os.makedirs(out_dir, exist_ok=True)
    own_store = store is None
    store = store if store is not None else open_store(os.path.join(out_dir, STORE_FILE))
    own_executor = executor is None
    executor = executor if executor is not None else make_executor(workers, scheduler)
    runner = EvaluationRunner(evaluator, store, executor, os.path.join(out_dir, PACKINGS_DIR))
    bounds = cfg.bounds
    span = float(np.hypot(*(bounds[:, 1] - bounds[:, 0])))
    state = _Proposals(os.path.join(out_dir, STATE_FILE), cfg.state_config(runner.config), cfg.seed)

    n_init = cfg.resolved_n_init()
    sobol = torch.quasirandom.SobolEngine(2, scramble=True, seed=cfg.seed)
    init_pts = _scale(sobol.draw(n_init, dtype=torch.float64).numpy(), bounds)

    recorder = None
    if record:
        rid = config_hash({"search": cfg.state_config(runner.config), "budget": cfg.budget})
        recorder = SearchRecorder(
            os.path.join(out_dir, RECORDING_FILE), bounds, cfg.objective, recording_id=rid,
            image_res=cfg.image_res,
        )
    bar = _progress_bar(cfg.budget, progress, "search")

    history: list[dict[str, Any]] = []
    records: list[dict[str, Any]] = []
    image_grid = surrogate_grid(bounds, cfg.image_res)
    model = None
    try:
        while len(history) < cfg.budget:
            start = len(history)
            k = min(cfg.batch, cfg.budget - start)
            batch = list(state.items[start : start + k])
            while len(batch) < k and start + len(batch) < n_init:
                batch.append({"z": init_pts[start + len(batch)].tolist(), "source": "sobol"})
            model = None
            if len(batch) < k or (recorder is not None and start >= n_init):
                # Refit even when the batch is replayed, so a resumed recording shows the same surrogate.
                model = _fit(history, bounds, cfg.seed * 100_003 + start)
            if len(batch) < k:
                tried = [e["z"] for e in history] + [b["z"] for b in batch]
                batch.extend(
                    _gp_proposals(model, history, tried, k - len(batch), cfg, bounds, span, state, start)
                )
            if len(batch) > len(state.items) - start:
                state.items = state.items[:start] + batch
                state.save()
            if recorder is not None and model is not None:
                _log_surrogate(recorder, start, model, image_grid, cfg.image_res)
            points = [check_point(np.array(b["z"]), bounds) for b in batch]
            results = runner.run(points)
            for (rec, cached), b in zip(results, batch, strict=True):
                entry = history_entry(len(history), rec, cached, b["source"], cfg.objective, cfg.weight)
                history.append(entry)
                records.append(rec)
                best = best_entry(history)
                if recorder is not None:
                    recorder.log_evaluation(entry["i"], entry, best, vertices=rec.get("vertices"))
                if bar is not None:
                    bar.update(1)
                    if best is not None:
                        bar.set_postfix_str(f"best {cfg.objective} {best['value']:.4g}", refresh=False)
            _write_result(
                out_dir, cfg, history, records, runner, t0, finished=False, recorder=None, model=None
            )
        # A last fit on everything: the surrogate's own best guess, and the final image.
        model = _fit(history, bounds, cfg.seed * 100_003 + len(history))
        if recorder is not None and model is not None:
            _log_surrogate(recorder, len(history), model, image_grid, cfg.image_res)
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
        torch.set_num_threads(threads)
    return _write_result(
        out_dir,
        cfg,
        history,
        records,
        runner,
        t0,
        finished=True,
        recorder=recorder,
        model=model,
        extra={"n_replayed": state.replayed},
    )


def _fit(history: list[dict[str, Any]], bounds: np.ndarray, seed: int) -> Any:
    """GP on the valid entries, or None when there are fewer than 2 of them or the fit fails."""
    X = np.array([e["z"] for e in history if e["valid"]], dtype=np.float64)
    Y = np.array([e["value"] for e in history if e["valid"]], dtype=np.float64)
    if len(X) < 2:
        return None
    try:
        return fit_surrogate(X, Y, bounds, seed=seed)
    except Exception as err:  # a GP that cannot be fitted must not end the search
        print(
            f"warning: GP fit failed ({type(err).__name__}: {err}); proposing a space-filling point",
            file=sys.stderr,
        )
        return None


def _log_surrogate(recorder: SearchRecorder, i: int, model: Any, grid: np.ndarray, res: int) -> None:
    """The surrogate's mean and uncertainty over the image grid, into the recording."""
    mean, std = posterior_mean_std(model, grid)
    recorder.log_surrogate(i, mean.reshape(res, res), std.reshape(res, res))


def _gp_proposals(
    model: Any,
    history: list[dict[str, Any]],
    tried: list[list[float]],
    need: int,
    cfg: SearchConfig,
    bounds: np.ndarray,
    span: float,
    state: _Proposals,
    step: int,
) -> list[dict[str, Any]]:
    """``need`` new proposals from the GP ``model`` (or from the fallback Sobol sequence when there
    is no model, the acquisition fails, or a proposal repeats a point already tried)."""
    cands: np.ndarray = np.empty((0, 2))
    if model is not None:
        invalid = np.array([e["z"] for e in history if not e["valid"]], dtype=np.float64).reshape(-1, 2)
        best_f = max(e["value"] for e in history if e["valid"])
        try:
            cands = propose(
                model,
                best_f,
                bounds,
                need,
                cfg.seed * 100_003 + step,
                pending=invalid,
                num_restarts=cfg.num_restarts,
                raw_samples=cfg.raw_samples,
                mc_samples=cfg.mc_samples,
            )
        except Exception as err:
            print(
                f"warning: acquisition failed ({type(err).__name__}: {err}); proposing a space-filling point",
                file=sys.stderr,
            )
    out: list[dict[str, Any]] = []
    seen = [np.asarray(t, dtype=np.float64) for t in tried]
    tol = cfg.min_distance * span
    for z in list(cands) + [None] * (need - len(cands)):
        source = "gp"
        if z is None or any(np.hypot(*(z - s)) < tol for s in seen):
            while True:
                z = _scale(state.draw_fallback(), bounds)
                if not any(np.hypot(*(z - s)) < tol for s in seen):
                    break
            source = "random"
        seen.append(z)
        out.append({"z": [float(z[0]), float(z[1])], "source": source})
    return out


def _progress_bar(total: int, enabled: bool, desc: str) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="eval", file=sys.stderr, dynamic_ncols=True)


def _write_result(
    out_dir: str,
    cfg: SearchConfig,
    history: list[dict[str, Any]],
    records: list[dict[str, Any]],
    runner: EvaluationRunner,
    t0: float,
    finished: bool,
    recorder: SearchRecorder | None,
    model: Any,
    mode: str = "search",
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble and write result.json (atomically)."""
    best = best_entry(history)
    best_record = records[best["i"]] if best is not None else None
    paths: dict[str, Any] = {
        "result": os.path.join(out_dir, RESULT_FILE),
        "packings_dir": os.path.join(out_dir, PACKINGS_DIR),
        "packings": [e["rrd"] for e in history if e.get("rrd")],
        "store": str(getattr(runner.store, "path", "")) or None,
    }
    if extra and "paths" in extra:
        extra = dict(extra)
        paths.update(extra.pop("paths"))
    if finished:
        paths["best_grain_csv"] = write_best_grain(os.path.join(out_dir, BEST_GRAIN_FILE), best_record)
        if recorder is not None:
            paths["recording"] = recorder.close()
    predicted = None
    if model is not None:
        grid = surrogate_grid(cfg.bounds, 81)
        mean = posterior_mean(model, grid)
        j = int(np.argmax(mean))
        predicted = {"z": grid[j].tolist(), "mean": float(mean[j])}
    result: dict[str, Any] = {
        "mode": mode,
        "finished": finished,
        "objective": cfg.objective,
        "weight": cfg.weight if cfg.objective == "mix" else None,
        "best_z": best["z"] if best else None,
        "best_z_L": _latent(best["z"]) if best else None,
        "best_value": best["value"] if best else None,
        "best": {k: best.get(k) for k in ("i", "z", "value", "phi", "Z", "rrd", "source")} if best else None,
        "evaluations": len(history),
        "n_simulated": runner.n_simulated,
        "n_cached": runner.n_cached,
        "n_invalid": sum(1 for e in history if not e["valid"]),
        # where each point came from: the initial Sobol design, the GP's acquisition, or a
        # space-filling fallback where the acquisition failed or repeated a point already tried
        "n_by_source": {
            src: sum(1 for e in history if e.get("source") == src) for src in ("sobol", "gp", "random")
        },
        "budget": cfg.budget,
        "batch": cfg.batch,
        "seed": cfg.seed,
        "bounds": np.asarray(cfg.bounds).tolist(),
        "n_init": cfg.resolved_n_init(),
        "evaluator": runner.config,
        "surrogate_best": predicted,
        "paths": paths,
        "wall_s": time.perf_counter() - t0,
        "history": history,
    }
    if extra:
        result.update(extra)
    write_json(os.path.join(out_dir, RESULT_FILE), result)
    return result


def _latent(z: list[float]) -> list[float]:
    from optimize.space import subspace_point

    return subspace_point(z[0], z[1]).tolist()
