"""`python -m optimize` end to end with real pluviations (tiny scenes, tiny budgets).

The first test replaces only the VAE's decoder (by an ellipse whose aspect ratio follows z3), so it
runs whether or not trained weights are shipped; the second uses the shipped VAE itself.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from optimize.objective import PackingEvaluator
from optimize.search import SearchConfig, run_search
from warpgrain.shape.grain import Grain, ShapeError, read_polygon_csv

# 24 grains in a 12 m wide box (scene_for(24)), at most 4 s of simulated time: seconds per pour.
TINY = {"n": 24, "preset": "fast", "t_max": 4.0}


class EllipseDecoder:
    """Stand-in for the VAE: z_L -> an ellipse of area ~4 m^2 whose aspect ratio grows with z3;
    z3 < -3 'breaks' (ShapeError), like a decode into pieces."""

    def decode(self, z_latent: np.ndarray) -> Grain:
        z3 = float(z_latent[2])
        if z3 < -3.0:
            raise ShapeError("decoded image has 2 pieces")
        a = 1.0 + 0.1 * (z3 + 4.0)
        t = np.linspace(0.0, 2.0 * np.pi, 60, endpoint=False)
        v = np.c_[a * np.cos(t), np.sin(t) / a] * 1.13
        return Grain.from_polygon(v, n_nodes=24)


@pytest.fixture
def ellipse_vae(monkeypatch):
    import warpgrain.vae.latent as latent

    monkeypatch.setattr(latent, "load_vae", lambda path=None: EllipseDecoder())


def test_real_search_tiny_scenes_writes_result_and_one_rrd_per_packing(tmp_path, ellipse_vae):
    ev = PackingEvaluator(**TINY)  # type: ignore[arg-type]
    res = run_search(ev, SearchConfig(objective="phi", budget=3, seed=0, n_init=2), str(tmp_path))
    on_disk = json.loads((tmp_path / "result.json").read_text())
    for k in ("best_z", "best_value", "history", "evaluations"):
        assert k in on_disk
    assert on_disk["evaluations"] == 3
    valid = [e for e in res["history"] if e["valid"]]
    assert valid, res["history"]
    for e in valid:
        assert e["rrd"] and os.path.getsize(e["rrd"]) > 0  # one recording per simulated packing
    # what the search stored for a point is that point's pour: a fresh evaluator, same seed, same
    # numbers (a mix-up of points, of phi and Z, or of seeds would show)
    again = PackingEvaluator(**TINY)(np.array(valid[-1]["z"]))  # type: ignore[arg-type]
    assert (again["phi"], again["Z"]) == (valid[-1]["phi"], valid[-1]["Z"])
    assert len(os.listdir(tmp_path / "packings")) == len(valid)
    best = read_polygon_csv(str(tmp_path / "best_grain.csv"))
    assert best.shape[1] == 2 and len(best) >= 3
    assert os.path.getsize(tmp_path / "search.rrd") > 0


def test_real_search_with_the_shipped_vae(tmp_path):
    from warpgrain.vae.latent import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip(f"no trained VAE weights at {DEFAULT_WEIGHTS} yet")
    from optimize.__main__ import main

    main(
        [
            "--budget",
            "2",
            "--n",
            str(TINY["n"]),
            "--preset",
            "fast",
            "--workers",
            "1",
            "--t-max",
            "4",
            "--remeasure",
            "2",
            "--remeasure-points",
            "1",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    res = json.loads((tmp_path / "result.json").read_text())
    assert res["evaluations"] == 2 and res["evaluator"]["kind"] == "vae-pluviation"
    rrds = [e["rrd"] for e in res["history"] if e["valid"]]
    assert all(os.path.getsize(p) > 0 for p in rrds)
    # the best point, re-measured: two more pours of it with seeds the search did not use
    if res["best"] is not None:
        rm = res["remeasured"][0]
        assert rm["z"] == res["best_z"] and rm["n"] + rm["failed"] == 2
        assert not set(res["seeds"]["remeasure"]) & {e["seed"] for e in res["history"]}
        assert all(os.path.getsize(p) > 0 for p in rm["rrd"])
