"""Speed of granular cloning on the paper's (R, C, A) grid, one process (one core).

For each grid point it runs: converged grains per second (converged grains / wall time spent at the
point, failed runs included; also per CPU second, which a machine shared with other jobs inflates
less), mean generations of the converged runs, and the convergence rate. The summary pools the
points where the GA converged at least once (the issue's target: >= 1 grain/s per core on those
points); the mean of the per-point rates is printed too but is dominated by the trivial points.

    python benchmarks/bench_clone.py                      # 24 random grid points x 3 seeds
    python benchmarks/bench_clone.py --points 0-35 --seeds 2
    python benchmarks/bench_clone.py --all --seeds 1 --json scratch/bench_clone.json
    python benchmarks/bench_clone.py --profile            # cProfile of the runs, top 25 by tottime
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from warpgrain.clone import CloneParams, clone
from warpgrain.clone.library import grid_points, task_seed


def parse_points(spec: str) -> list[int]:
    """'0-35,40' -> [0..35, 40]."""
    out: list[int] = []
    for part in spec.split(","):
        lo, _, hi = part.strip().partition("-")
        out.extend(range(int(lo), int(hi) + 1) if hi else [int(lo)])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", default="", help="grid-point indices, e.g. '0-35,40'")
    ap.add_argument("--all", action="store_true", help="all 324 grid points")
    ap.add_argument("--sample", type=int, default=24, help="random grid points when --points/--all not given")
    ap.add_argument("--seeds", type=int, default=3, help="GA runs (seeds) per grid point")
    ap.add_argument("--max-generations", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0, help="base seed (for the point sample and run seeds)")
    ap.add_argument("--json", default="", help="also write per-point results here")
    ap.add_argument("--profile", action="store_true", help="profile with cProfile and print hot spots")
    args = ap.parse_args()

    grid = grid_points()
    if args.all:
        pts = list(range(len(grid)))
    elif args.points:
        pts = parse_points(args.points)
    else:
        pts = sorted(np.random.default_rng(args.seed).choice(len(grid), args.sample, replace=False).tolist())
    params = CloneParams(max_generations=args.max_generations)

    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()
    clone((0.5, 1.0, 0.5), seed=0, params=CloneParams(max_generations=2))  # warm-up (imports, caches)

    rows = []
    head = ("point", "R", "C", "A", "conv", "gen", "evals", "wall_s", "grains/s", "cpu_s", "grains/cpu_s")
    widths = (5, 4, 4, 4, 6, 6, 7, 7, 8, 7, 12)
    print(" ".join(f"{h:>{w}}" for h, w in zip(head, widths, strict=True)))
    for p in pts:
        target = grid[p]
        conv, gens, evals, wall, cpu = 0, [], 0, 0.0, 0.0
        for s in range(args.seeds):
            t0 = time.perf_counter()
            c0 = time.process_time()
            if prof is not None:
                prof.enable()
            _, rep = clone(target, seed=task_seed(args.seed, p, s, 0), params=params)
            if prof is not None:
                prof.disable()
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
            evals += rep.evaluations
            if rep.converged:
                conv += 1
                gens.append(rep.generations)
        row = {"point": p, "target": list(target), "runs": args.seeds, "converged": conv,
               "rate": conv / args.seeds, "mean_generations": float(np.mean(gens)) if gens else None,
               "evaluations": evals, "wall_s": wall, "cpu_s": cpu, "grains_per_s": conv / wall,
               "grains_per_cpu_s": conv / cpu}
        rows.append(row)
        mg = f"{row['mean_generations']:6.1f}" if gens else "     -"
        print(f"{p:5d} {target[0]:4.1f} {target[1]:4.1f} {target[2]:4.1f} {conv:3d}/{args.seeds:<2d} {mg} "
              f"{evals:7d} {wall:7.2f} {row['grains_per_s']:8.3f} {cpu:7.2f} {row['grains_per_cpu_s']:12.3f}",
              flush=True)

    hit = [r for r in rows if r["converged"] > 0]
    total_runs = sum(r["runs"] for r in rows)
    total_conv = sum(r["converged"] for r in rows)
    total_evals = sum(r["evaluations"] for r in rows)
    total_wall = sum(r["wall_s"] for r in rows)
    total_cpu = sum(r["cpu_s"] for r in rows)
    summary = {
        "points": len(rows),
        "points_converging": len(hit),
        "convergence_rate": total_conv / total_runs if total_runs else None,
        "grains_per_s_pooled_on_converging_points": (
            sum(r["converged"] for r in hit) / sum(r["wall_s"] for r in hit) if hit else None),
        "grains_per_s_mean_over_converging_points": (
            float(np.mean([r["grains_per_s"] for r in hit])) if hit else None),
        "grains_per_cpu_s_pooled_on_converging_points": (
            sum(r["converged"] for r in hit) / sum(r["cpu_s"] for r in hit) if hit else None),
        "grains_per_s_overall": total_conv / total_wall if total_wall else None,
        "mean_generations_converged": (
            float(np.mean([r["mean_generations"] for r in hit])) if hit else None),
        "ms_per_evaluation": 1e3 * total_wall / total_evals if total_evals else None,
        "cpu_ms_per_evaluation": 1e3 * total_cpu / total_evals if total_evals else None,
        "wall_s": total_wall,
        "cpu_s": total_cpu,
    }
    print(json.dumps(summary, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"summary": summary, "points": rows}, f, indent=1)
    if prof is not None:
        import pstats

        pstats.Stats(prof).sort_stats("tottime").print_stats(25)


if __name__ == "__main__":
    main()
