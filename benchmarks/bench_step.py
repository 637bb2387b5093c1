"""Step cost of the LS-DEM engine: a 900-grain pluviation to rest, then a settled packing.

    python benchmarks/bench_step.py [--preset fast] [--shape disk|ellipse|mix] [--n 900]
                                    [--steps 2000] [--device cpu] [--out FILE.json]

Reports (stdout, one JSON object; also written to --out):
- ``to_rest``: wall and CPU seconds, simulated seconds, steps, steps/s and node checks/s of the
  pluviation from the paper's gas state until at rest (or ``--t-max``);
- ``settled``: ms per step (wall and CPU) of the settled packing, steps/s, node checks/s,
  level-set samples/s, listed pairs and contacts; kernels are compiled and the graphs recorded
  before the timed part.
CPU time (``time.process_time``) is reported next to wall time because the benchmark box is
shared: wall time includes waiting for a core, CPU time does not. Warp's CPU backend runs each
kernel on one thread, so one process uses one core.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

from warpgrain.paths import write_text_atomic


def shapes_for(kind: str):
    from warpgrain.shape.grain import Grain
    from warpgrain.sim.scenes import disk_grain

    if kind == "disk":
        return [disk_grain(1.0).scaled_to_area(6.0)]
    rng = np.random.default_rng(1)
    out = []
    for _ in range(10):
        t = np.linspace(0, 2 * np.pi, 9)[:-1]
        r = 1 + 0.15 * rng.standard_normal(8).clip(-2, 2)
        aspect = 0.55 if kind == "ellipse" else rng.uniform(0.5, 1.0)
        cp = np.stack([r * np.cos(t), aspect * r * np.sin(t)], 1)
        out.append(Grain.from_curve(cp).scaled_to_area(6.0))
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--shape", default="disk", choices=["disk", "ellipse", "mix"])
    ap.add_argument("--n", type=int, default=900)
    ap.add_argument("--steps", type=int, default=2000, help="timed steps of the settled packing")
    ap.add_argument("--t-max", type=float, default=120.0, help="simulated-time limit of the pour, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    from warpgrain.sim import Solver, get_preset
    from warpgrain.sim.scenes import pluviation

    model, state = pluviation(shapes_for(args.shape), args.n, seed=args.seed, params=get_preset(args.preset),
                              device=args.device)
    solver = Solver(model)
    # compile every kernel and record the graphs on a throw-away copy
    Solver(model, dt=solver.dt).run(state.copy(), max_steps=256, until_rest=False)

    t0, c0 = time.perf_counter(), time.process_time()
    rep = solver.run(state, t_max=args.t_max, until_rest=True)
    to_rest = {
        "at_rest": rep.at_rest,
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "sim_time_s": rep.sim_time_s,
        "steps": rep.steps,
        "dt": rep.dt,
        "steps_per_s": rep.steps_per_s,
        "node_checks_per_s": rep.node_checks_per_s,
        "pair_rebuilds": rep.pair_rebuilds,
    }

    solver.run(state, max_steps=256, until_rest=False)  # warm: same graphs as the timed part
    t0, c0 = time.perf_counter(), time.process_time()
    rep = solver.run(state, max_steps=args.steps, until_rest=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    pairs = solver.contact_pairs(state)
    settled = {
        "ms_per_step_wall": 1e3 * wall / rep.steps,
        "ms_per_step_cpu": 1e3 * cpu / rep.steps,
        "steps_per_s": rep.steps / wall,
        "node_checks_per_step": rep.node_checks / rep.steps,
        "node_checks_per_s": rep.node_checks / wall,
        "node_checks_per_cpu_s": rep.node_checks / cpu,
        "ls_samples_per_s": rep.ls_samples / wall,
        "listed_pairs": state.contacts.n_pairs,
        "contact_pairs": int(len(pairs)),
        "Z": 2.0 * len(pairs) / model.n_grains,
    }
    result = {
        "benchmark": "bench_step",
        "preset": args.preset,
        "shape": args.shape,
        "n": args.n,
        "device": args.device,
        "dtype": model.dtype,
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores".strip(),
        "load_average": os.getloadavg(),
        "python": sys.version.split()[0],
        "to_rest": to_rest,
        "settled": settled,
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        write_text_atomic(args.out, text + "\n")
    return result


if __name__ == "__main__":
    main()
