"""Where a time step's time goes: each kernel of a settled 900-grain packing timed on its own.

    python benchmarks/profile_step.py [--scene disk|convex|nonconvex] [--preset fast] [--steps 500]
                                      [--out FILE.json]

Pours the scene (the grains of `benchmarks/speed_vs_error.py`) to rest, then times, on the settled
packing: a whole step as `Solver.run` replays it (graph chunks), and each launch of the step alone
(pair forces = narrowphase + contact law, wall forces, integration, the monitor reduction), plus a
neighbour-list rebuild (broadphase) and how often a run rebuilds. Each launch is synchronised and
repeated ``--steps`` times; CPU seconds (time.process_time) and wall seconds are both reported, and
the work counters (node checks, level-set samples, pairs listed, pairs in contact) per step.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed_vs_error import code_version, machine, scene_grain  # noqa: E402

from warpgrain.paths import write_json_atomic  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="convex", choices=["disk", "convex", "nonconvex"])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--n", type=int, default=900)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    import warp as wp

    from warpgrain.sim import Solver, get_preset
    from warpgrain.sim.scenes import pluviation

    wp.config.quiet = True
    grain = scene_grain(args.scene)
    model, state = pluviation(
        [grain], args.n, seed=args.seed, params=get_preset(args.preset), device=args.device
    )
    solver = Solver(model)
    rep = solver.run(state, t_max=60.0, until_rest=True)
    settle = {
        "at_rest": rep.at_rest,
        "steps": rep.steps,
        "pair_rebuilds": rep.pair_rebuilds,
        "steps_per_rebuild": rep.steps / max(rep.pair_rebuilds, 1),
    }

    solver.run(state, max_steps=256, until_rest=False)
    rep = solver.run(state, max_steps=args.steps, until_rest=False)
    n_steps = rep.steps
    t0, c0 = time.perf_counter(), time.process_time()
    rep = solver.run(state, max_steps=args.steps, until_rest=False)
    whole = {
        "ms_wall": 1e3 * (time.perf_counter() - t0) / n_steps,
        "ms_cpu": 1e3 * (time.process_time() - c0) / n_steps,
    }
    work = {
        "node_checks_per_step": rep.node_checks / rep.steps,
        "ls_samples_per_step": rep.ls_samples / rep.steps,
        "listed_pairs": int(state.contacts.n_pairs),
        "pairs_in_contact": int(len(solver.contact_pairs(state))),
        "rebuilds_in_settled_run": rep.pair_rebuilds,
    }

    # Each kernel of a step, timed one launch at a time: wp.launch is wrapped so that every launch
    # is synchronised and its time charged to its kernel (CPU launches run synchronously anyway).
    twin = state.twin()
    pair = [state, twin]
    per_kernel: dict[str, list[float]] = {}
    launch = wp.launch

    def timed_launch(kernel, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202 - wraps wp.launch
        t0, c0 = time.perf_counter(), time.process_time()
        out = launch(kernel, *a, **kw)
        wp.synchronize()
        acc = per_kernel.setdefault(kernel.key.split("__")[-1], [0.0, 0.0, 0])
        acc[0] += time.perf_counter() - t0
        acc[1] += time.process_time() - c0
        acc[2] += 1
        return out

    wp.launch = timed_launch
    try:
        # Solver.step: the step's kernels plus the monitor (its neighbour-list check), as run's chunks
        solver.step(pair[0], pair[1])  # warm
        pair.reverse()
        per_kernel.clear()
        for _ in range(args.steps):
            solver.step(pair[0], pair[1])
            pair.reverse()
        step_kernels = {
            k: {
                "ms_wall": 1e3 * v[0] / args.steps,
                "ms_cpu": 1e3 * v[1] / args.steps,
                "launches_per_step": v[2] / args.steps,
            }
            for k, v in per_kernel.items()
        }
        per_kernel.clear()
        n_builds = 20
        for _ in range(n_builds):
            solver.build_pairs(state)
        rebuild = {
            k: {"ms_wall": 1e3 * v[0] / n_builds, "ms_cpu": 1e3 * v[1] / n_builds}
            for k, v in per_kernel.items()
        }
    finally:
        wp.launch = launch
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(20):
        solver.build_pairs(state)
    rebuild_total = {
        "ms_wall": 1e3 * (time.perf_counter() - t0) / 20,
        "ms_cpu": 1e3 * (time.process_time() - c0) / 20,
    }
    prof = {
        "per_step_kernels": step_kernels,
        "broadphase_rebuild_kernels": rebuild,
        "broadphase_rebuild_total": rebuild_total,
        "broadphase_per_step_amortised_ms_cpu": rebuild_total["ms_cpu"] / max(settle["steps_per_rebuild"], 1),
    }
    result = {
        "benchmark": "profile_step",
        "scene": args.scene,
        "preset": args.preset,
        "n": args.n,
        "device": args.device,
        "dtype": model.dtype,
        "machine": machine(),
        "code": code_version(),
        "load_average": os.getloadavg(),
        "nodes_per_grain": int(len(grain.nodes)),
        "settle": settle,
        "whole_step_graph": whole,
        "work": work,
        "parts": prof,
        "command": "python benchmarks/profile_step.py " + " ".join(argv or sys.argv[1:]),
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        write_json_atomic(Path(args.out), result)
    return result


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
