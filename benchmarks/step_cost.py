"""CPU time per step of a small settled packing, for before/after comparisons of the engine.

    python benchmarks/step_cost.py --scene disk [--n 200] >> benchmarks/results/step_cost.jsonl

Pours ``--n`` grains of the speed-vs-error scene (``fast`` preset, 40 m wide box, seed 0) for up to
15 s, runs 256 steps (compilation and graph recording), then times 2000 steps (CPU seconds of this
process). One JSON line: ms per step, level-set samples per step, contacts, the code version. To
time an older commit, run this file with PYTHONPATH pointing at a checkout of it (the scene
polygons come from this benchmarks/ folder).
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed_vs_error import code_version, machine, scene_grain  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="disk")
    ap.add_argument("--n", type=int, default=200)
    args = ap.parse_args()
    import warpgrain
    from warpgrain.sim import Box, Solver
    from warpgrain.sim.scenes import pluviation

    grain = scene_grain(args.scene)
    model, state = pluviation([grain], args.n, box=Box(40.0, 200.0), seed=0, params="fast")
    solver = Solver(model)
    solver.run(state, t_max=15.0)
    solver.run(state, max_steps=256, until_rest=False)
    c0 = time.process_time()
    rep = solver.run(state, max_steps=2000, until_rest=False)
    cpu = time.process_time() - c0
    print(json.dumps({
        "scene": args.scene, "n": args.n, "ms_per_step_cpu": 1e3 * cpu / rep.steps,
        "ls_samples_per_step": rep.ls_samples / rep.steps, "contacts": rep.contacts,
        "code": code_version(), "warpgrain": str(Path(warpgrain.__file__).parent), "machine": machine(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }), flush=True)


if __name__ == "__main__":
    main()
