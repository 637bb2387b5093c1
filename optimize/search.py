"""Surrogate-guided search over S: Sobol start, then GP + log noisy expected improvement, in
batches of q, and at the end a re-measurement of the best point with fresh seeds.

The loop (`run_search`):
1. The first ``n_init`` points are a scrambled Sobol sequence (seeded) over the bounds.
2. Then, batch after batch: fit the GP to every valid pour so far (it learns the pour-to-pour
   noise, `optimize.surrogate`), and propose the q points that maximise qLogNEI. Invalid points
   (their decode failed) are kept out of the GP's data and given to the acquisition as *pending*
   points, which removes the improvement of proposing them again.
   Noise (``incumbent_pours`` > 1, the main job's setting): the *incumbent*, the evaluated point
   with the largest posterior mean, is poured again with a fresh seed until it has
   ``incumbent_pours`` pours (a lucky pour that became the incumbent is checked at once, and the
   repeats tell the GP the noise); a proposal on top of an evaluated point becomes a repeat of that
   point too (the acquisition asks for another pour there). Without noise handling
   (``incumbent_pours`` 1), such a proposal is replaced by the next point of a second Sobol
   sequence, as re-evaluating would only return the stored result.
3. Each batch runs in parallel through the executor; finished evaluations go to the store at once.
   Results are taken in proposal order, never in the order the workers finish, and every point is
   rounded to `Z_ROUND` decimals, so the proposals and the best do not depend on worker timing or
   on the last bits of the acquisition's optimiser.
4. The answer: the best point is the evaluated point with the largest posterior mean of the last
   fit (not the single luckiest pour, which with noisy pours is mostly luck). The top
   ``remeasure_points`` points by posterior mean (the best and the runner-up) are poured
   ``remeasure`` more times with fresh seeds (seeds no search evaluation used, `pour_seed`); their
   mean, std, n and 95 % t-interval are the reported value (``best_value``), chosen before these
   pours were seen, so the winner's curse does not inflate it.

Seeds: every new point is poured with the run's ``seed`` (common random numbers: differences
between points come from the shape); repeats and re-measurements take seeds from their own
streams (`pour_seed`), so they never reuse a pour.

Resume: the proposals are written to ``search_state.json`` before they are evaluated. A rerun with
the same settings replays them in order (finished ones come from the store, with no simulation),
then continues; a larger ``budget`` extends a finished run, a larger ``remeasure`` only adds pours.
Invalid points count toward the budget (each is a proposal tried), so the loop always ends.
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
from optimize.objective import Evaluator, check_objective, objective_value
from optimize.parallel import make_executor
from optimize.recording import SearchRecorder, surrogate_grid
from optimize.results import (
    best_entry,
    history_entry,
    mean_interval,
    pooled_std,
    write_best_grain,
    write_json,
)
from optimize.space import S_BOUNDS, check_bounds, check_point
from optimize.store import config_hash, open_store
from optimize.surrogate import fit_surrogate, noise_std, posterior_mean, posterior_mean_std, propose
from warpgrain.errors import UserError

STATE_FILE = "search_state.json"
RESULT_FILE = "result.json"
RECORDING_FILE = "search.rrd"
STORE_FILE = "store.sqlite"
PACKINGS_DIR = "packings"
BEST_GRAIN_FILE = "best_grain.csv"
Z_ROUND = 4
"""Decimals every point of a search is rounded to (1e-4 latent units; the paper's grid step is
0.8): a proposal that differs in its last bits on another machine (BLAS, SIMD) is the same point."""
SEED_STREAMS = {"repeat": 1, "remeasure": 2}
"""Seed streams of the pours that are not a new point's first (`pour_seed`)."""


def pour_seed(seed: int, stream: str, j: int) -> int:
    """The seed of the ``j``-th repeat (stream ``repeat``) or re-measurement (``remeasure``) pour
    of the run with ``seed``: a 32-bit integer from `numpy.random.SeedSequence` of (seed, stream,
    j), the same on every machine, and (but for a 1 in 4e9 chance, which `run_search` checks)
    never the seed of any other pour of the run."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, SEED_STREAMS[stream], int(j)])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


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
    incumbent_pours: int = 1
    """Pours of the incumbent (the evaluated point of largest posterior mean) before the search
    goes on: repeats with fresh seeds (see the module docstring). 1: no repeats, a noise-free
    objective's setting; `python -m optimize` uses 2 (``optimize.__main__.DEFAULT_INCUMBENT_POURS``)."""
    remeasure: int = 0
    """Fresh-seed pours of each re-measured point after the search (0: none, ``best_value`` is then
    the mean of the best point's search pours); the main job's default is
    ``optimize.__main__.DEFAULT_REMEASURE``."""
    remeasure_points: int = 2
    """How many of the top points by posterior mean are re-measured: the best and the runner-up."""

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
        for name, lo in (("incumbent_pours", 1), ("remeasure", 0), ("remeasure_points", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                flag = "--" + name.replace("_", "-")
                raise UserError(f"{flag} must be an integer >= {lo}, got {v!r}")
        return self

    def resolved_n_init(self) -> int:
        return min(self.budget, self.n_init if self.n_init is not None else default_n_init(self.batch))

    def state_config(self, evaluator_config: dict[str, Any]) -> dict[str, Any]:
        """What must match for a rerun to replay saved proposals (the budget may differ)."""
        d = asdict(self)
        for name in ("budget", "image_res", "remeasure", "remeasure_points"):  # no effect on proposals
            d.pop(name)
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


def _round(z: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """z rounded to `Z_ROUND` decimals, kept inside ``bounds``."""
    return np.clip(np.round(np.asarray(z, dtype=np.float64), Z_ROUND), bounds[:, 0], bounds[:, 1]) + 0.0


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
    Files: ``result.json`` (``best_z``, ``best_value``, ``history``, ``evaluations``, ``best``,
    ``remeasured``, ``noise``, ...), ``search.rrd`` (the search), ``packings/*.rrd`` (one per
    simulated packing, written by the evaluator), ``best_grain.csv`` (when the evaluator returns
    grain vertices), ``search_state.json``.
    """
    cfg = config.checked()
    t0 = time.perf_counter()
    # The GP has tens of points: threads only add overhead, and the cores belong to the
    # simulations; one thread also fixes the order of the GP's float reductions.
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
    init_pts = _round(_scale(sobol.draw(n_init, dtype=torch.float64).numpy(), bounds), bounds)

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
    answer: dict[str, Any] = {}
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
            if len(batch) < k and model is not None and cfg.incumbent_pours > 1:
                inc = _incumbent_repeat(model, history, batch, cfg)
                if inc is not None:
                    batch.append(inc)
            if len(batch) < k:
                batch.extend(
                    _gp_proposals(model, history, batch, k - len(batch), cfg, bounds, span, state, start)
                )
            if len(batch) > len(state.items) - start:
                state.items = state.items[:start] + batch
                state.save()
            if recorder is not None and model is not None:
                _log_surrogate(recorder, start, model, image_grid, cfg.image_res)
            points = [check_point(np.array(b["z"]), bounds) for b in batch]
            results = runner.run(points, [b.get("seed") for b in batch])
            for (rec, cached), b in zip(results, batch, strict=True):
                entry = history_entry(len(history), rec, cached, b["source"], cfg.objective, cfg.weight)
                entry["seed"] = int(b["seed"]) if b.get("seed") is not None else _own_seed(runner)
                history.append(entry)
                records.append(rec)
                best = best_entry(history)
                if recorder is not None:
                    recorder.log_evaluation(entry["i"], entry, best, vertices=rec.get("vertices"))
                if bar is not None:
                    bar.update(1)
                    if best is not None:
                        bar.set_postfix_str(f"best pour {cfg.objective} {best['value']:.4g}", refresh=False)
            _write_result(
                out_dir, cfg, history, records, runner, t0, finished=False, recorder=None, model=None
            )
        # A last fit on everything: the best point by posterior mean, the surrogate's own best
        # guess, the final image; then the re-measurement of the top points with fresh seeds.
        model = _fit(history, bounds, cfg.seed * 100_003 + len(history))
        if recorder is not None and model is not None:
            _log_surrogate(recorder, len(history), model, image_grid, cfg.image_res)
        answer = _answer(model, history, runner, cfg, progress)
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
        extra={"n_replayed": state.replayed, **answer},
    )


def _own_seed(runner: EvaluationRunner) -> int:
    return int(runner.config.get("seed", 0))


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


def _points(history: list[dict[str, Any]]) -> list[tuple[tuple[float, float], list[dict[str, Any]]]]:
    """The distinct valid points of the history, in order of first evaluation, each with its
    entries (one per pour)."""
    groups: dict[tuple[float, float], list[dict[str, Any]]] = {}
    for e in history:
        if e["valid"]:
            groups.setdefault((e["z"][0], e["z"][1]), []).append(e)
    return list(groups.items())


def _ranked(model: Any, history: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The distinct valid points by decreasing posterior mean (ties: the first evaluated first):
    ``z``, ``entries``, ``posterior_mean``, ``posterior_std``."""
    pts = _points(history)
    if not pts:
        return []
    Z = np.array([p for p, _ in pts], dtype=np.float64)
    if model is not None:
        mean, std = posterior_mean_std(model, Z)
    else:  # no GP (fewer than 2 valid points, or the fit failed): the mean of each point's pours
        mean = np.array([np.mean([e["value"] for e in es]) for _, es in pts])
        std = np.full(len(pts), np.nan)
    order = sorted(range(len(pts)), key=lambda j: (-mean[j], j))
    return [
        {"z": list(pts[j][0]), "entries": pts[j][1], "posterior_mean": float(mean[j]),
         "posterior_std": float(std[j]) if np.isfinite(std[j]) else None}
        for j in order
    ]


def _n_repeats(history: list[dict[str, Any]], batch: list[dict[str, Any]]) -> int:
    return sum(1 for e in [*history, *batch] if e.get("source") == "repeat")


def _incumbent_repeat(
    model: Any, history: list[dict[str, Any]], batch: list[dict[str, Any]], cfg: SearchConfig
) -> dict[str, Any] | None:
    """A repeat of the incumbent (largest posterior mean) with a fresh seed, while it has fewer than
    ``incumbent_pours`` pours; else None."""
    ranked = _ranked(model, history)
    if not ranked:
        return None
    z = ranked[0]["z"]
    pours = len(ranked[0]["entries"]) + sum(1 for b in batch if b["z"] == z)
    if pours >= cfg.incumbent_pours:
        return None
    return {"z": z, "source": "repeat", "seed": pour_seed(cfg.seed, "repeat", _n_repeats(history, batch))}


def _gp_proposals(
    model: Any,
    history: list[dict[str, Any]],
    batch: list[dict[str, Any]],
    need: int,
    cfg: SearchConfig,
    bounds: np.ndarray,
    span: float,
    state: _Proposals,
    step: int,
) -> list[dict[str, Any]]:
    """``need`` new proposals from the GP ``model`` (see the module docstring for what replaces a
    proposal that fails or lands on a point already tried)."""
    cands: np.ndarray = np.empty((0, 2))
    if model is not None:
        invalid = np.array([e["z"] for e in history if not e["valid"]], dtype=np.float64).reshape(-1, 2)
        X_base = np.array([e["z"] for e in history if e["valid"]], dtype=np.float64).reshape(-1, 2)
        try:
            cands = propose(
                model,
                X_base,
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
    valid = [np.asarray(p, dtype=np.float64) for p, _ in _points(history)]
    seen = [np.asarray(e["z"], dtype=np.float64) for e in [*history, *batch]]
    tol = cfg.min_distance * span
    for z in list(cands) + [None] * (need - len(cands)):
        if z is not None:
            z = _round(z, bounds)
            if not any(np.hypot(*(z - s)) < tol for s in seen):
                seen.append(z)
                out.append({"z": [float(z[0]), float(z[1])], "source": "gp"})
                continue
            near = [p for p in valid if np.hypot(*(z - p)) < tol]
            if cfg.incumbent_pours > 1 and near and not any(np.hypot(*(z - np.asarray(o["z"]))) < tol
                                                            for o in [*batch, *out]):
                # the acquisition asks for another pour of a point it has: pour it with a fresh seed
                rep = {"z": [float(near[0][0]), float(near[0][1])], "source": "repeat",
                       "seed": pour_seed(cfg.seed, "repeat", _n_repeats(history, [*batch, *out]))}
                out.append(rep)
                continue
        while True:
            z = _round(_scale(state.draw_fallback(), bounds), bounds)
            if not any(np.hypot(*(z - s)) < tol for s in seen):
                break
        seen.append(z)
        out.append({"z": [float(z[0]), float(z[1])], "source": "random"})
    return out


def _answer(
    model: Any,
    history: list[dict[str, Any]],
    runner: EvaluationRunner,
    cfg: SearchConfig,
    progress: bool,
) -> dict[str, Any]:
    """The best point by posterior mean, its re-measurement (and the runner-up's) with fresh
    seeds, and the noise estimates: result.json's ``best``, ``remeasured``, ``noise``, ``seeds``."""
    ranked = _ranked(model, history)
    used = {int(e["seed"]) for e in history if e.get("seed") is not None}
    top = ranked[: cfg.remeasure_points] if cfg.remeasure > 0 else []
    # Fresh seeds: the stream `remeasure`, skipping (a 1 in 4e9 chance) any seed a search pour used.
    fresh: list[int] = []
    j = 0
    while top and len(fresh) < cfg.remeasure:
        s = pour_seed(cfg.seed, "remeasure", j)
        j += 1
        if s not in used:
            fresh.append(s)
    tasks = [(c, s) for c in top for s in fresh]
    bar = _progress_bar(len(tasks), progress and bool(tasks), "re-measure")
    try:
        results = runner.run(
            [np.array(c["z"]) for c, _ in tasks],
            [s for _, s in tasks],
            on_result=None if bar is None else lambda: bar.update(1),
        )
    finally:
        if bar is not None:
            bar.close()
    remeasured = []
    for rank, c in enumerate(top):
        recs = [(rec, s) for (rec, _), (cc, s) in zip(results, tasks, strict=True) if cc is c]
        vals = [objective_value(rec, cfg.objective, cfg.weight) for rec, _ in recs]
        ok = [(rec, s, v) for (rec, s), v in zip(recs, vals, strict=True) if v is not None]
        stats = mean_interval([v for _, _, v in ok])
        item: dict[str, Any] = {
            "rank": rank,
            "z": c["z"],
            "posterior_mean": c["posterior_mean"],
            "posterior_std": c["posterior_std"],
            "search_pours": len(c["entries"]),
            "search_mean": float(np.mean([e["value"] for e in c["entries"]])),
            "seeds": [s for _, s, _ in ok],
            "values": [v for _, _, v in ok],
            **stats,
            "phi": mean_interval([float(r["phi"]) for r, _, _ in ok]),
            "Z": mean_interval([float(r["Z"]) for r, _, _ in ok]),
            "failed": len(recs) - len(ok),
            "rrd": [r.get("rrd") for r, _, _ in ok if r.get("rrd")],
        }
        remeasured.append(item)
    if len(remeasured) > 1 and remeasured[0]["n"] > 1 and remeasured[1]["n"] > 1:
        remeasured[1]["difference_to_best"] = _difference(remeasured[0], remeasured[1])
    # Pour-to-pour noise from replicates: every point with 2 or more pours (search repeats and
    # re-measurements), the std pooled over them; and the GP's own fitted noise.
    extra = {tuple(item["z"]): item["values"] for item in remeasured}
    groups = [[e["value"] for e in es] + extra.get(p, []) for p, es in _points(history)]
    rep_std, rep_dof = pooled_std(groups)
    noise = {
        "gp_noise_std": noise_std(model) if model is not None else None,
        "replicate_std": rep_std,
        "replicate_dof": rep_dof,
        "replicate_points": sum(1 for g in groups if len(g) > 1),
        "what": "std of one pour's objective at a fixed shape: the GP's fitted observation noise, and "
        "the std pooled over every point poured more than once (search repeats, re-measurements)",
    }
    best: dict[str, Any] | None = None
    if ranked:
        c = ranked[0]
        first = c["entries"][0]
        rm = remeasured[0] if remeasured and remeasured[0]["n"] > 0 else None
        search_vals = [e["value"] for e in c["entries"]]
        best = {k: first.get(k) for k in ("i", "z", "phi", "Z", "rrd", "source")}
        best.update(
            selected_by="posterior mean" if model is not None else "mean of its pours",
            posterior_mean=c["posterior_mean"],
            posterior_std=c["posterior_std"],
            search_pours=len(search_vals),
            search_mean=float(np.mean(search_vals)),
        )
        if rm is not None:
            best.update(value=rm["mean"], value_source="remeasured", phi=rm["phi"]["mean"], Z=rm["Z"]["mean"],
                        remeasured={k: rm[k] for k in ("mean", "std", "n", "sem", "ci95_half", "ci95")})
        else:
            best.update(value=float(np.mean(search_vals)), value_source="search pours", remeasured=None)
    observed = best_entry(history)
    return {
        "best": best,
        "best_record_i": best["i"] if best else None,
        "best_observed": {k: observed.get(k) for k in ("i", "z", "value", "phi", "Z", "seed", "source")}
        if observed else None,
        "remeasured": remeasured,
        "noise": noise,
        "seeds": {
            "search": _own_seed(runner),
            "repeats": sorted({int(e["seed"]) for e in history if e.get("source") == "repeat"}),
            "remeasure": fresh,
        },
        "error_bar": "95 % interval of the mean of the re-measured pours: mean +- t(0.975, n - 1) * std / "
        "sqrt(n), std with ddof 1, from fresh seeds only (the search's own pours of the point are not "
        "in it)",
    }


def _difference(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """a's mean - b's mean with its Welch 95 % interval."""
    from scipy.stats import t as student_t

    va, vb = a["std"] ** 2 / a["n"], b["std"] ** 2 / b["n"]
    se = float(np.sqrt(va + vb))
    if se > 0:
        dof = (va + vb) ** 2 / ((va**2 / (a["n"] - 1) if va else 0.0) + (vb**2 / (b["n"] - 1) if vb else 0.0))
        half = float(student_t.ppf(0.975, dof)) * se
    else:
        half = 0.0
    d = a["mean"] - b["mean"]
    return {"mean": d, "ci95_half": half, "ci95": [d - half, d + half]}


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
    """Assemble and write result.json (atomically).

    ``extra`` may carry the answer of a finished search (`_answer`: ``best``, ``remeasured``, ...);
    without one (grid mode, a search still running) the best is the largest single value."""
    extra = dict(extra or {})
    best_i = extra.pop("best_record_i", None)
    if "best" in extra:
        best = extra.pop("best")
    else:
        observed = best_entry(history)
        best = None
        if observed is not None:
            best = {k: observed.get(k) for k in ("i", "z", "value", "phi", "Z", "rrd", "source")}
            best["selected_by"] = "largest value" + ("" if finished else " (search not finished)")
        best_i = best["i"] if best else None
    best_record = records[best_i] if best_i is not None else None
    paths: dict[str, Any] = {
        "result": os.path.join(out_dir, RESULT_FILE),
        "packings_dir": os.path.join(out_dir, PACKINGS_DIR),
        "packings": [e["rrd"] for e in history if e.get("rrd")],
        "store": str(getattr(runner.store, "path", "")) or None,
    }
    if "paths" in extra:
        paths.update(extra.pop("paths"))
    rm_rrd = [p for item in extra.get("remeasured") or [] for p in item.get("rrd", [])]
    if rm_rrd:
        paths["remeasure_packings"] = rm_rrd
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
        "best": best,
        "evaluations": len(history),
        "n_simulated": runner.n_simulated,
        "n_cached": runner.n_cached,
        "n_invalid": sum(1 for e in history if not e["valid"]),
        # where each point came from: the initial Sobol design, the GP's acquisition, a repeat
        # (another pour, fresh seed, of the incumbent or of a point the acquisition asked for
        # again), or a space-filling fallback where the acquisition failed or repeated a point
        "n_by_source": {
            src: sum(1 for e in history if e.get("source") == src)
            for src in ("sobol", "gp", "repeat", "random")
        },
        # GP proposals on the edge of the box (a coordinate at a bound)
        "n_gp_on_edge": sum(
            1
            for e in history
            if e.get("source") == "gp" and np.isclose(np.c_[e["z"], e["z"]], cfg.bounds, atol=1e-9).any()
        ),
        "budget": cfg.budget,
        "batch": cfg.batch,
        "seed": cfg.seed,
        "bounds": np.asarray(cfg.bounds).tolist(),
        "n_init": cfg.resolved_n_init(),
        "incumbent_pours": cfg.incumbent_pours,
        "remeasure": cfg.remeasure,
        "remeasure_points": cfg.remeasure_points,
        "evaluator": runner.config,
        "surrogate_best": predicted,
        "paths": paths,
        "wall_s": time.perf_counter() - t0,
        "history": history,
    }
    result.update(extra)
    write_json(os.path.join(out_dir, RESULT_FILE), result)
    return result


def _latent(z: list[float]) -> list[float]:
    from optimize.space import subspace_point

    return subspace_point(z[0], z[1]).tolist()
