"""Speed of granular cloning, one process (one core): on the paper's (R, C, A) grid, or as a training build.

Grid mode (the default): for each grid point it runs ``--seeds`` GA runs and reports converged grains
per second (converged grains / time spent at the point, failed runs included; also per CPU second,
which a machine shared with other jobs inflates less), mean generations of the converged runs, and
the convergence rate. The summary pools the points where the GA converged at least once; the mean of
the per-point rates is printed too but is dominated by the trivial points.

Training mode (``--training N``): the first N GA tasks of ``warpgrain library build --training``
(seed 1, one attempt, targets uniform in the grid's box, a target whose nearest grid point has no
converged grain in ``--feasible-from`` skipped as the build skips it), each run with
`warpgrain.clone.library.run_task` as the build runs it. The figure of merit is the pooled rate:
converged grains / CPU seconds over all N tasks, failed ones included (issue 15's target: >= 1 per
CPU second of one worker). ``--first`` / ``--count`` run a slice of the N tasks, so that a long build
can be measured in parts; ``--merge`` pools the JSON files of the parts.

    python benchmarks/bench_clone.py                      # 24 random grid points x 3 seeds
    python benchmarks/bench_clone.py --points 0-35 --seeds 2
    python benchmarks/bench_clone.py --all --seeds 1 --json scratch/bench_clone.json
    python benchmarks/bench_clone.py --profile            # cProfile of the runs, top 25 by tottime
    python benchmarks/bench_clone.py --training 200 --first 0 --count 50 --json part0.json
    python benchmarks/bench_clone.py --merge part0.json part1.json ... --json all.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from warpgrain.clone import CloneParams, clone
from warpgrain.clone.library import grid_points, task_seed

DEFAULT_FEASIBLE = Path(__file__).resolve().parents[1] / "data" / "library" / "rca.sqlite"


def parse_points(spec: str) -> list[int]:
    """'0-35,40' -> [0..35, 40]."""
    out: list[int] = []
    for part in spec.split(","):
        lo, _, hi = part.strip().partition("-")
        out.extend(range(int(lo), int(hi) + 1) if hi else [int(lo)])
    return out


def machine() -> dict:
    """Where and with what the numbers were taken."""
    import warpgrain

    info = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "warpgrain": str(Path(warpgrain.__file__).resolve().parent)}
    try:
        import warp

        info["warp"] = warp.__version__
    except ImportError:  # pragma: no cover - warp is a dependency
        pass
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        info["cpu_model"] = names[0] if names else None
    except OSError:
        info["cpu_model"] = None
    return info


def training_tasks(n: int, seed: int, feasible: str | None) -> list[tuple[int, tuple[float, float, float]]]:
    """The first ``n`` (sample index, target) tasks a training build with these settings runs."""
    from warpgrain.clone.library import feasible_grid_points, nearest_grid_point, training_target

    allowed = None if not feasible else set(feasible_grid_points(feasible))
    tasks, i = [], 0
    while len(tasks) < n:
        target = training_target(seed, i)
        if allowed is None or nearest_grid_point(target) in allowed:
            tasks.append((i, target))
        i += 1
    return tasks


def summarize_training(rows: list[dict], n_tasks: int | None = None) -> dict:
    """Pooled rates of training-build task rows (all tasks, failed ones included)."""
    conv = [r for r in rows if r["converged"]]
    cpu = sum(r["cpu_s"] for r in rows)
    wall = sum(r["wall_s"] for r in rows)
    evals = sum(r["evaluations"] for r in rows)
    return {
        "tasks": len(rows),
        "tasks_expected": n_tasks,
        "converged": len(conv),
        "failed": len(rows) - len(conv),
        "grains_per_cpu_s_pooled": len(conv) / cpu if cpu else None,
        "grains_per_s_pooled": len(conv) / wall if wall else None,
        "cpu_s": cpu,
        "wall_s": wall,
        "cpu_s_failed": sum(r["cpu_s"] for r in rows if not r["converged"]),
        "mean_generations_converged": float(np.mean([r["generations"] for r in conv])) if conv else None,
        "evaluations": evals,
        "cpu_ms_per_evaluation": 1e3 * cpu / evals if evals else None,
    }


def run_training(args: argparse.Namespace, params: CloneParams, prof) -> dict:
    from warpgrain.clone import library

    # run_task returns the library row, which has no evaluation count: keep the GA's own reports.
    reports = []

    def clone_and_keep(*a, **kw):  # noqa: ANN002, ANN003, ANN202
        grain, rep = clone(*a, **kw)
        reports.append(rep)
        return grain, rep

    library.clone = clone_and_keep
    feasible = None if args.feasible_from.lower() == "none" else args.feasible_from
    tasks = training_tasks(args.training, args.seed, feasible)
    count = len(tasks) - args.first if args.count is None else args.count
    part = tasks[args.first : args.first + count]
    head = ("task", "index", "R", "C", "A", "conv", "gen", "evals", "wall_s", "cpu_s")
    widths = (5, 6, 5, 5, 5, 5, 5, 7, 7, 7)
    print(" ".join(f"{h:>{w}}" for h, w in zip(head, widths, strict=True)))
    rows = []
    for k, (i, target) in enumerate(part, start=args.first):
        t0, c0 = time.perf_counter(), time.process_time()
        if prof is not None:
            prof.enable()
        reports.clear()
        row = library.run_task(i, 0, target, args.seed, 1, params)
        if prof is not None:
            prof.disable()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        conv = row["status"] == "converged"
        rows.append({"task": k, "index": i, "target": list(target), "seed": row["seed"], "converged": conv,
                     "generations": row["generations"], "evaluations": sum(r.evaluations for r in reports),
                     "cost": row["cost"], "wall_s": wall, "cpu_s": cpu})
        print(f"{k:5d} {i:6d} {target[0]:5.3f} {target[1]:5.3f} {target[2]:5.3f} "
              f"{'yes' if conv else 'no':>5} {row['generations']:5d} {rows[-1]['evaluations']:7d} "
              f"{wall:7.2f} {cpu:7.2f}", flush=True)
    return {"mode": "training", "n": args.training, "seed": args.seed, "feasible_from": feasible,
            "first": args.first, "count": len(part), "summary": summarize_training(rows, len(part)),
            "tasks": rows}


def run_grid(args: argparse.Namespace, params: CloneParams, prof) -> dict:
    grid = grid_points()
    if args.all:
        pts = list(range(len(grid)))
    elif args.points:
        pts = parse_points(args.points)
    else:
        pts = sorted(np.random.default_rng(args.seed).choice(len(grid), args.sample, replace=False).tolist())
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
    return {"mode": "grid", "summary": summary, "points": rows}


def merge(paths: list[str]) -> dict:
    """Pool training-mode parts (JSON files of this script) into one result."""
    parts = [json.loads(Path(p).read_text()) for p in paths]
    if any(p.get("mode") != "training" for p in parts):
        raise SystemExit("--merge pools training-mode results only")
    tasks = sorted((t for p in parts for t in p["tasks"]), key=lambda t: t["task"])
    seen = [t["task"] for t in tasks]
    if len(seen) != len(set(seen)):
        raise SystemExit("--merge: the parts overlap (a task appears twice)")
    first = parts[0]
    return {"mode": "training", "n": first["n"], "seed": first["seed"],
            "feasible_from": first["feasible_from"],
            "parts": [{k: p[k] for k in ("first", "count", "command", "machine", "load_average_start",
                                          "load_average_end") if k in p} for p in parts],
            "summary": summarize_training(tasks, first["n"]), "tasks": tasks}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", default="", help="grid-point indices, e.g. '0-35,40'")
    ap.add_argument("--all", action="store_true", help="all 324 grid points")
    ap.add_argument("--sample", type=int, default=24, help="random grid points when --points/--all not given")
    ap.add_argument("--seeds", type=int, default=3, help="GA runs (seeds) per grid point")
    ap.add_argument("--max-generations", type=int, default=500)
    ap.add_argument("--seed", type=int, default=None,
                    help="base seed (grid: point sample and run seeds, default 0; training: the build's, "
                         "default 1)")
    ap.add_argument("--training", type=int, default=0,
                    help="training mode: the first N tasks of a training build")
    ap.add_argument("--first", type=int, default=0, help="training mode: start at this task (0-based)")
    ap.add_argument("--count", type=int, default=None,
                    help="training mode: run this many tasks (default: the rest)")
    ap.add_argument("--feasible-from", default=str(DEFAULT_FEASIBLE),
                    help="training mode: grid library whose converged points are feasible ('none': all "
                         "targets)")
    ap.add_argument("--merge", nargs="+", default=None, help="pool training-mode JSON parts (no runs)")
    ap.add_argument("--json", default="", help="also write the results here")
    ap.add_argument("--profile", action="store_true", help="profile with cProfile and print hot spots")
    args = ap.parse_args()

    if args.merge:
        result = merge(args.merge)
    else:
        if args.seed is None:
            args.seed = 1 if args.training else 0
        params = CloneParams(max_generations=args.max_generations)
        prof = None
        if args.profile:
            import cProfile

            prof = cProfile.Profile()
        clone((0.5, 1.0, 0.5), seed=0, params=CloneParams(max_generations=2))  # warm-up (imports, caches)
        load0 = list(os.getloadavg())
        result = run_training(args, params, prof) if args.training else run_grid(args, params, prof)
        result.update({"command": "python benchmarks/bench_clone.py " + " ".join(os.sys.argv[1:]),
                       "machine": machine(), "load_average_start": load0,
                       "load_average_end": list(os.getloadavg())})
        if prof is not None:
            import pstats

            pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    print(json.dumps(result["summary"], indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
