"""Static probe of the contact geometry: two area-6 m^2 disks pressed together by delta.

    python benchmarks/contact_probe.py >> benchmarks/results/contact_probe.jsonl

For polygon disks of 720 vertices (100 nodes; the default disk), overlaps delta of 1e-6 .. 1e-3 m and 20
random orientations each: how many orientations exchange a force, the largest sideways force over
the normal force, and the normal force over k_n times the polygons' true overlap (deepest vertex of
one inside the other). The force is read from one step of dt = 1e-6 s from rest (F = m dv / dt), so
the same file measures any version of the engine (run it with PYTHONPATH at an older checkout).
One JSON line per (polygon, delta), with the code version.
"""

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed_vs_error import code_version  # noqa: E402

from warpgrain.shape.levelset import polygon_signed_distance  # noqa: E402
from warpgrain.sim import Solver, get_preset  # noqa: E402
from warpgrain.sim.scenes import disk_grain, scene  # noqa: E402

R = math.sqrt(6.0 / math.pi)
mat = get_preset("paper").replace(gravity=0.0, mu=0.0, global_damping=0.0)
code = code_version()
for n_vertices in (720,):
    g = disk_grain(R, n_nodes=100, n_vertices=n_vertices)
    rng = np.random.default_rng(1)
    for delta in (1e-6, 1e-5, 1e-4, 1e-3):
        seen, lateral, ratio = 0, [], []
        for _ in range(20):
            ang = rng.uniform(0.0, 2.0 * np.pi, 2)
            centres = np.array([[0.0, 0.0], [2 * R - delta, 0.0]])
            model, state = scene([g], [0, 0], centres, ang, params=mat)
            twin = state.twin()
            Solver(model).step(state, twin, dt=1e-6)
            f = twin.numpy()["velocities"][0] * model.masses[0] / 1e-6
            c, s = np.cos(ang[1]), np.sin(ang[1])
            local = (g.placed(np.zeros(2), ang[0]) - centres[1]) @ np.array([[c, -s], [s, c]])
            depth = -float(np.min(polygon_signed_distance(g.vertices, local)))
            if abs(f[0]) > 0:
                seen += 1
                lateral.append(abs(f[1]) / abs(f[0]))
                if depth > 0:
                    ratio.append(-f[0] / (mat.material.k_n * depth))
        print(json.dumps({
            "n_vertices": n_vertices, "delta": delta, "orientations": 20, "seen": seen,
            "lateral_over_normal_max": max(lateral) if lateral else None,
            "force_over_k_depth": [min(ratio), max(ratio)] if ratio else None,
            "code": code, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        }), flush=True)
