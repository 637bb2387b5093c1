"""Z against stiffness: is the coordination number's drop at k = 1e11 real, or contact detection?

    python benchmarks/z_vs_stiffness.py > benchmarks/results/z_vs_stiffness_polygon.jsonl

(benchmarks/results/z_vs_stiffness.jsonl holds the run before issue 13, when the narrowphase
sampled the bilinear level set at the nodes only; z_vs_stiffness_polygon.jsonl the run after it,
with exact polygon distances near the surface and contacts found between nodes.)

150 disks (area 6 m^2, 100 nodes) poured into a 24 m wide box with the paper's material at
k = 1e11, 1e10 and 1e9 (seeds 0 and 1), to rest; Z in a 16 m RVE counted two ways: from the
solver's contacts (pairs that exchange a force: what `measure_packing` uses everywhere here) and
from the exact polygons (pairs closer than a gap tol, `warpgrain.measure.packing.contacts_by_gap`,
including the engine's own `Solver.contact_tolerance`). One JSON line per pour. About 8 CPU minutes.
Each pour and its measurement go through `warpgrain.experiment.run.pour`, as `warpgrain pluviate`'s.
"""

import json
import sys
from pathlib import Path

from warpgrain.experiment.run import pour
from warpgrain.measure.packing import box_walls, contacts_by_gap, measure_packing
from warpgrain.sim import Box, get_preset
from warpgrain.sim.scenes import disk_grain, pluviation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed_vs_error import code_version  # noqa: E402

g = disk_grain(1.0).scaled_to_area(6.0)
for seed in (0, 1):
    for k in (1e11, 1e10, 1e9):
        mat = get_preset("paper").replace(k_n=k, k_s=k)
        model, state = pluviation([g], 150, box=Box(24.0, 300.0), seed=seed, params=mat, per_row=4)
        # The pour and its measurement are the experiment layer's (solver contacts, box walls).
        r = pour(model, state, 16.0, t_max=40.0, keep_packing=True, warn=False)
        pos, ang = r["packing"]["positions"], r["packing"]["angles"]
        walls = box_walls(model.box.width)
        tol_engine = r["gap_tol"]  # the engine's contact tolerance (`Solver.contact_tolerance`)
        row = {
            "seed": seed,
            "k": k,
            "phi": r["phi"],
            "Z": r["Z"],
            "at_rest": r["at_rest"],
            "steps": r["steps"],
            "center": list(map(float, r["rve_center"])),
            "contact_tolerance": tol_engine,
            "code": code_version(),
        }
        for tol in (tol_engine, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2):
            gp = contacts_by_gap([g], pos, ang, tol)
            key = "Z_gap_tol" if tol == tol_engine else f"Z_gap{tol:g}"
            row[key] = measure_packing([g], pos, ang, gp, rve_diameter=16.0, walls=walls).Z
        print(json.dumps(row), flush=True)
