"""Is "at rest" at rest? Pour to the rest rule, measure, pour 5 s more, measure again (issue 13).

For each scene of the speed-vs-error benchmark (900 grains: disks, the convex library grain, the
non-convex library grain) and seed: pour from the paper's gas with a preset until the solver's rest
rule (`warpgrain.sim.solver.quiet`, held for `SolverSettings.rest_time`) stops it, measure phi and Z in
the 50 m RVE, continue the same state for 5 s of simulated time with the rest rule off, and measure
again. docs/architecture.md asks |dphi| < 0.002 and |dZ| < 0.02.

    python benchmarks/rest_rule.py run [--scenes disk,convex,nonconvex] [--seeds 0] [--preset fast]
    python benchmarks/rest_rule.py report

Resumable: one JSON per (scene, preset, seed) under benchmarks/results/rest_rule/runs/; `report`
writes benchmarks/results/rest_rule/summary.md. Runs as many processes as --workers (default 2).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from speed_vs_error import SCENES, code_version, machine, scene_grain  # noqa: E402

from warpgrain.paths import write_json_atomic  # noqa: E402
from warpgrain.pool import make_pool  # noqa: E402

RESULTS = HERE / "results" / "rest_rule"
EXTRA_TIME = 5.0
"""s of simulated time poured after the rest rule fired."""
PHI_TOL = 0.002
Z_TOL = 0.02
RVE_DIAMETER = 50.0
"""m, the paper's RVE (given: never resized)."""


def measure(model: Any, state: Any, result: dict[str, Any]) -> dict[str, float]:
    """The fields this benchmark keeps of a `pour` result, and how many grains still move faster
    than the rest rule's speed (``state`` as the pour left it)."""
    import numpy as np

    snap = state.numpy()
    speed = np.hypot(*snap["velocities"].T) + np.abs(snap["omegas"]) * model.radii
    keys = ("phi", "phi_clipped", "Z", "Z_no_rattlers", "Z_geometric", "rattlers", "n_in_rve")
    out = {k: result[k] for k in keys if k in result}
    out["max_speed"] = float(speed.max())
    out["grains_above_rest_speed"] = int(np.count_nonzero(speed > model.preset.solver.rest_speed))
    return out


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """Pour to rest and 5 s beyond, by the experiment layer's `warpgrain.experiment.run.pour` (the
    same state twice: once until the rest rule fires, then on with it off), measured after each."""
    import warp as wp

    from warpgrain.experiment.run import pour
    from warpgrain.sim import Solver, get_preset
    from warpgrain.sim.scenes import pluviation

    wp.config.quiet = True
    code = code_version()  # the tree the engine was imported from (at the start of the pour)
    grain = scene_grain(task["scene"])
    model, state = pluviation([grain], 900, seed=int(task["seed"]), params=get_preset(task["preset"]))
    solver = Solver(model)  # one solver for both pours: the second goes on as one longer run would
    report = pour(model, state, RVE_DIAMETER, t_max=float(task["t_max"]), warn=False, solver=solver)
    later = pour(model, state, RVE_DIAMETER, t_max=EXTRA_TIME, until_rest=False, warn=False, solver=solver)
    at_rest, after = measure(model, state, report), measure(model, state, later)
    return {
        **task,
        "at_rest": bool(report["at_rest"]),
        "rest_time_s": float(report["sim_time_s"]),
        "steps": int(report["steps"]),
        "cpu_s": float(report["cpu_s"]),
        "extra_time_s": float(later["sim_time_s"]),
        "rest": at_rest,
        "after": after,
        "dphi": after["phi"] - at_rest["phi"],
        "dZ": after["Z"] - at_rest["Z"],
        "machine": machine(),
        "code": code,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def cmd_run(args: argparse.Namespace) -> None:
    scenes = args.scenes.split(",")
    unknown = set(scenes) - set(SCENES)
    if unknown:
        raise SystemExit(f"unknown scenes {sorted(unknown)}; choose from {', '.join(SCENES)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    tasks = []
    for scene in scenes:
        for seed in seeds:
            path = RESULTS / "runs" / f"{scene}__{args.preset}__s{seed}.json"
            if not path.exists():
                tasks.append({"scene": scene, "preset": args.preset, "seed": seed, "t_max": args.t_max,
                              "path": str(path)})
    print(f"{len(tasks)} pours to run ({len(scenes) * len(seeds) - len(tasks)} done)", flush=True)
    # The project's pool (spawned workers that start Warp; one worker runs here); each run is
    # written as it arrives, so a stopped benchmark keeps what finished.
    with make_pool(max(1, args.workers), warp_device="cpu") as pool:
        for _, rec in pool.map_unordered(run_one, tasks):
            if isinstance(rec, BaseException):
                raise rec
            path = Path(rec.pop("path"))
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(path, rec)
            print(f"{rec['scene']} s{rec['seed']}: rest {rec['at_rest']} at {rec['rest_time_s']:.1f} s, "
                  f"dphi {rec['dphi']:+.4f}, dZ {rec['dZ']:+.3f}", flush=True)


def cmd_report(_: argparse.Namespace) -> None:
    runs = [json.loads(p.read_text()) for p in sorted((RESULTS / "runs").glob("*.json"))]
    lines = [
        "# Rest rule: phi and Z at rest and 5 s later",
        "",
        f"`python benchmarks/rest_rule.py run` then `report`; 900 grains, 50 m RVE; tolerance |dphi| < "
        f"{PHI_TOL}, |dZ| < {Z_TOL} (docs/architecture.md). One row per pour (file under runs/).",
        "",
        "| scene | preset | seed | at rest | rest at (s) | CPU (s) | phi | phi +5 s | dphi | Z | Z +5 s | dZ "
        "| grains > rest speed at the stop | ok (at rest and within both) | code |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        ok = r["at_rest"] and abs(r["dphi"]) < PHI_TOL and abs(r["dZ"]) < Z_TOL
        lines.append(
            f"| {r['scene']} | {r['preset']} | {r['seed']} | {r['at_rest']} | {r['rest_time_s']:.1f} | "
            f"{r['cpu_s']:.0f} | {r['rest']['phi']:.4f} | {r['after']['phi']:.4f} | {r['dphi']:+.4f} | "
            f"{r['rest']['Z']:.3f} | {r['after']['Z']:.3f} | {r['dZ']:+.3f} | "
            f"{r['rest']['grains_above_rest_speed']} | {'yes' if ok else 'NO'} | {r['code']} |"
        )
    if runs:
        lines += ["", f"Machine: {runs[0]['machine']}, Warp device cpu, one process per pour."]
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="pour, measure at rest and 5 s later (resumable)")
    r.add_argument("--scenes", default=",".join(SCENES))
    r.add_argument("--seeds", default="0")
    r.add_argument("--preset", default="fast")
    r.add_argument("--t-max", type=float, default=60.0)
    r.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    r.set_defaults(func=cmd_run)
    sub.add_parser("report", help="write results/rest_rule/summary.md").set_defaults(func=cmd_report)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
