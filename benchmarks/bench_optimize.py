"""Search vs grid: how many evaluations does the GP search need to come within 1% of the grid's best?

The paper evaluates an 11 x 11 grid over S (121 pluviations) and reads the maxima off it. This
benchmark runs the surrogate-guided search (``optimize.search``, its default settings) and counts
the evaluations until the best value found is within 1% of the grid's best (goal: <= 25).

What is measured, honestly:

- ``--grid DIR`` (default): the search runs against a *bicubic interpolation of a stored grid
  run* (`GridSurfaceEvaluator`), not against new simulations, so each seed costs seconds, not
  hours. That surface is smooth and noise-free; real measurements are noisy (one pour per shape),
  which the GP has to average out, so real searches can need more evaluations.
- ``--real``: additionally one search against the real simulator with the grid's own settings
  (n, preset, seed, box, VAE weights), through the same store (a proposal that hits a grid point
  exactly reuses its simulation). Costs ``--budget`` pluviations.
- ``--synthetic``: no stored grid; the "grid" is the analytic stand-in surfaces of
  `optimize.objective` sampled at the 121 points (for trying the benchmark out).

A random-search baseline (uniform points, same surfaces, same seeds) is shown beside it.

Usage::

    python benchmarks/bench_optimize.py --grid runs/optimize/grid           # a grid run's folder
    python benchmarks/bench_optimize.py --synthetic --seeds 10
    python benchmarks/bench_optimize.py --grid runs/optimize/grid --real --budget 25

Writes ``--out`` (default data/optimize/bench_optimize.json) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from typing import Any

import numpy as np

from optimize.grid import grid_maps
from optimize.objective import (
    FunctionEvaluator,
    GridSurfaceEvaluator,
    PackingEvaluator,
    bump_coordination,
    bump_phi,
)
from optimize.search import SearchConfig, run_search
from optimize.space import S_BOUNDS, grid_points
from optimize.store import open_store
from warpgrain.errors import UserError
from warpgrain.paths import write_text_atomic

TOLERANCE = 0.01
"""Within 1% of the grid's best value: value >= best - 0.01 |best|."""


def first_within(values: list[float | None], target: float, tol: float) -> int | None:
    """1-based number of evaluations until the running best reaches ``target - tol``; None if never."""
    best = -np.inf
    for k, v in enumerate(values, 1):
        if v is not None:
            best = max(best, v)
        if best >= target - tol:
            return k
    return None


def load_grid(path: str) -> dict[str, Any]:
    """A grid run's result.json (``path`` is the file or its folder)."""
    f = os.path.join(path, "result.json") if os.path.isdir(path) else path
    if not os.path.isfile(f):
        raise UserError(f"no grid run at {path}: run `python -m optimize --mode grid --out {path}` first")
    with open(f) as fh:
        res = json.load(fh)
    if res.get("mode") != "grid" or not res.get("finished"):
        raise UserError(f"{f} is not a finished grid run (mode {res.get('mode')!r})")
    return res


def synthetic_grid() -> dict[str, Any]:
    """A 'grid run' of the analytic stand-in surfaces (no simulation)."""
    z3, z4, pts = grid_points()
    phi = np.array([bump_phi(p) for p in pts]).reshape(11, 11)
    Z = np.array([bump_coordination(p) for p in pts]).reshape(11, 11)
    return {
        "grid": {"z3": z3.tolist(), "z4": z4.tolist(), "phi": phi.tolist(), "Z": Z.tolist()},
        "evaluator": FunctionEvaluator().config(),
    }


def bench_objective(
    surface: GridSurfaceEvaluator,
    maps: dict[str, np.ndarray],
    objective: str,
    seeds: int,
    budget: int,
    workdir: str,
) -> dict[str, Any]:
    """Search and random search on the surface, ``seeds`` times; evaluations to within 1%."""
    grid = maps[objective]
    best = float(np.nanmax(grid))
    span = float(np.nanmax(grid) - np.nanmin(grid))
    j, i = np.unravel_index(int(np.nanargmax(grid)), grid.shape)
    rows = []
    for seed in range(seeds):
        t0 = time.perf_counter()
        res = run_search(
            surface,
            SearchConfig(objective=objective, budget=budget, seed=seed),
            os.path.join(workdir, f"{objective}_{seed}"),
            record=False,
        )
        wall = time.perf_counter() - t0
        values = [e["value"] for e in res["history"]]
        rng = np.random.default_rng(seed)
        rand = [surface(p)[objective] for p in rng.uniform(S_BOUNDS[:, 0], S_BOUNDS[:, 1], size=(budget, 2))]
        rows.append(
            {
                "seed": seed,
                "search_evals_to_1pct": first_within(values, best, TOLERANCE * abs(best)),
                "search_evals_to_1pct_of_range": first_within(values, best, TOLERANCE * span),
                "random_evals_to_1pct": first_within(rand, best, TOLERANCE * abs(best)),
                "search_best": res["best_value"],
                "search_best_z": res["best_z"],
                "search_wall_s": wall,
            }
        )

    def stats(key: str) -> dict[str, Any]:
        v = [r[key] for r in rows]
        hit = [x for x in v if x is not None]
        med = float(np.median([x if x is not None else np.inf for x in v])) if v else None
        return {
            "median": med if med is not None and np.isfinite(med) else None,
            "max": max(hit) if len(hit) == len(v) else None,
            "reached": f"{len(hit)}/{len(v)}",
        }

    return {
        "objective": objective,
        "grid_best": best,
        "grid_best_z": [float(surface.z3[i]), float(surface.z4[j])],
        "grid_range": span,
        "grid_evaluations": int(np.isfinite(grid).sum() + (~np.isfinite(grid)).sum()),
        "search": stats("search_evals_to_1pct"),
        "search_range": stats("search_evals_to_1pct_of_range"),
        "random": stats("random_evals_to_1pct"),
        "runs": rows,
    }


def bench_real(
    grid_res: dict[str, Any], grid_dir: str, objective: str, budget: int, workers: int
) -> dict[str, Any]:
    """One real search (seed 0) with the grid's simulation settings, sharing the grid's store."""
    cfg = dict(grid_res["evaluator"])
    if cfg.get("kind") != "vae-pluviation":
        raise UserError("--real needs a grid run of real simulations (not a stand-in)")
    ev = PackingEvaluator(
        n=cfg["n"],
        preset=cfg["preset"],
        seed=cfg["seed"],
        box=tuple(cfg["box"]),
        rve_diameter=cfg.get("rve_diameter"),
        t_max=cfg.get("t_max"),
    )
    if ev.config() != cfg:
        raise UserError("the VAE weights changed since the grid run; its simulations cannot be compared")
    _, _, maps = grid_maps(grid_res)
    best = float(np.nanmax(maps[objective]))
    out = os.path.join(grid_dir, f"bench_real_{objective}")
    store = open_store(grid_res["paths"]["store"])
    try:
        res = run_search(
            ev,
            SearchConfig(objective=objective, budget=budget, batch=workers, seed=0),
            out,
            store=store,
            workers=workers,
            progress=True,
        )
    finally:
        store.close()
    values = [e["value"] for e in res["history"]]
    return {
        "objective": objective,
        "grid_best": best,
        "search_best": res["best_value"],
        "search_best_z": res["best_z"],
        "evals_to_1pct": first_within(values, best, TOLERANCE * abs(best)),
        "n_simulated": res["n_simulated"],
        "wall_s": res["wall_s"],
        "out": out,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--grid", default=os.path.join("runs", "optimize", "grid"), help="a grid run's folder")
    p.add_argument(
        "--synthetic", action="store_true", help="analytic stand-in surfaces instead of a grid run"
    )
    p.add_argument("--objective", default="both", help="phi, Z or both (default)")
    p.add_argument("--seeds", type=int, default=10, help="search seeds (default 10)")
    p.add_argument("--budget", type=int, default=40, help="evaluations per search (default 40)")
    p.add_argument("--real", action="store_true", help="also one search against the real simulator")
    p.add_argument("--workers", type=int, default=2, help="parallel simulations of --real (default 2)")
    p.add_argument("--out", default=os.path.join("data", "optimize", "bench_optimize.json"))
    args = p.parse_args(argv)
    grid_res = synthetic_grid() if args.synthetic else load_grid(args.grid)
    g = grid_res["grid"]
    z3, z4, maps = (
        np.asarray(g["z3"]),
        np.asarray(g["z4"]),
        {
            k: np.array([[np.nan if v is None else v for v in row] for row in g[k]], dtype=float)
            for k in ("phi", "Z")
        },
    )
    surface = GridSurfaceEvaluator(
        tuple(z3), tuple(z4), tuple(map(tuple, maps["phi"].tolist())), tuple(map(tuple, maps["Z"].tolist()))
    )
    objectives = ["phi", "Z"] if args.objective == "both" else [args.objective]
    report: dict[str, Any] = {
        "what": "GP search (optimize.search defaults) against a bicubic interpolation of the grid's values"
        + (" (analytic stand-in surfaces, no simulation)" if args.synthetic else f" ({args.grid})"),
        "grid_evaluator": grid_res["evaluator"],
        "tolerance": TOLERANCE,
        "budget": args.budget,
        "results": [],
    }
    with tempfile.TemporaryDirectory(prefix="bench_optimize_") as work:
        for obj in objectives:
            report["results"].append(bench_objective(surface, maps, obj, args.seeds, args.budget, work))
    if args.real:
        report["real"] = [
            bench_real(grid_res, args.grid, obj, args.budget, args.workers) for obj in objectives
        ]
    write_text_atomic(args.out, json.dumps(report, indent=1))

    print(report["what"])
    print(
        f"evaluations to come within {TOLERANCE:.0%} of the grid's best "
        f"({args.seeds} seeds, budget {args.budget}):"
    )
    print(
        "| objective | grid best (at z) | grid | search median / max | random median | search, 1% of range |"
    )
    print("|---|---|---|---|---|---|")
    for r in report["results"]:
        s, rnd, sr = r["search"], r["random"], r["search_range"]
        worst = s["max"] if s["max"] is not None else f">{args.budget}"

        def med(x: dict[str, Any]) -> str:
            return f"{x['median']:.0f}" if x["median"] is not None else f">{args.budget}"

        zb = r["grid_best_z"]
        print(
            f"| {r['objective']} | {r['grid_best']:.4g} at ({zb[0]:.1f}, {zb[1]:.1f}) "
            f"| {r['grid_evaluations']} "
            f"| {med(s)} / {worst} ({s['reached']}) | {med(rnd)} ({rnd['reached']}) "
            f"| {med(sr)} ({sr['reached']}) |"
        )
    for r in report.get("real", []):
        print(
            f"real search ({r['objective']}): best {r['search_best']:.4g} vs grid {r['grid_best']:.4g}, "
            f"within 1% after {r['evals_to_1pct']} of {r['n_simulated']} simulated evaluations"
        )
    print(f"written: {args.out}")


if __name__ == "__main__":
    try:
        main()
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
