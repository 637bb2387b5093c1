"""Does a small pile come to rest? One JSON line per pour (issue 13).

    python benchmarks/pile_rest.py --scene nonconvex --n 100 --width 20 --seeds 0,1,2,3 [--mu 0.5]
        >> benchmarks/results/pile_rest.jsonl

Pours ``--n`` grains of a speed-vs-error scene (``fast`` preset, friction ``--mu``) from the paper's
gas into a box ``--width`` m wide and runs the solver's rest rule for at most ``--t-max`` s. A pile
whose contact potential jumps somewhere rings at the time step and never rests: before
tests/test_sim_continuity.py passed, 2 of 3 such non-convex piles were still moving after 40 s.
Each line: whether and when it rested, CPU seconds, steps (of which sub-steps) and pair-list
rebuilds, grains above rest speed at the stop, the code. With ``--n 900 --width 108`` it is the
paper's pour, which ``benchmarks/results/pour_plan.jsonl`` holds before and after the chunk planner
of issue 14 (run with ``PYTHONPATH`` at a worktree of the older commit for "before").
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed_vs_error import SCENES, code_version, machine, scene_grain  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="nonconvex", choices=SCENES)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--width", type=float, default=20.0)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--mu", type=float, default=0.5)
    ap.add_argument("--t-max", type=float, default=40.0)
    args = ap.parse_args()
    import numpy as np
    import warp as wp

    from warpgrain.sim import Box, Solver, get_preset
    from warpgrain.sim.scenes import pluviation

    wp.config.quiet = True
    grain = scene_grain(args.scene)
    material = get_preset("fast").replace(mu=args.mu)
    for seed in (int(s) for s in args.seeds.split(",")):
        model, state = pluviation([grain], args.n, box=Box(args.width, 402.0), seed=seed, params=material)
        solver = Solver(model)
        c0 = time.process_time()
        report = solver.run(state, t_max=args.t_max, until_rest=True)
        cpu = time.process_time() - c0
        snap = state.numpy()
        speed = np.hypot(*snap["velocities"].T) + np.abs(snap["omegas"]) * model.radii
        print(json.dumps({
            "scene": args.scene, "n": args.n, "width_m": args.width, "mu": args.mu, "seed": seed,
            "preset": "fast", "at_rest": bool(report.at_rest), "sim_time_s": round(report.sim_time_s, 3),
            "t_max_s": args.t_max, "cpu_s": round(cpu, 1), "steps": report.steps,
            "substeps": getattr(report, "substeps", None), "pair_rebuilds": report.pair_rebuilds,
            "grains_above_rest_speed": int(np.count_nonzero(speed > material.solver.rest_speed)),
            "max_speed": float(speed.max()), "code": code_version(), "machine": machine(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        }), flush=True)


if __name__ == "__main__":
    main()
