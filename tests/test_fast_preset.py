"""The `fast` preset is the setting the speed-vs-error benchmark chose, by the benchmark's rule."""

import dataclasses
import json
import math
import sys
from pathlib import Path

import pytest

from warpgrain.sim import get_preset

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"
SUMMARY = BENCH / "results" / "speed_vs_error" / "summary.json"
sys.path.insert(0, str(BENCH))
import speed_vs_error as sve  # noqa: E402


def row(scene, setting, dphi, dz, cpu, seeds=3, failed=0):
    return {
        "scene": scene,
        "setting": setting,
        "seeds": seeds,
        "at_rest": seeds,
        "paired_seeds": seeds,
        "failed": failed,
        "dphi_mean": dphi,
        "dZ_mean": dz,
        "cpu_s": cpu,
    }


def rows_for(setting, dphi, dz, cpu, **kw):
    return [row(sc, setting, dphi, dz, cpu, **kw) for sc in sve.SCENES]


def test_rule_picks_the_cheapest_setting_within_both_tolerances():
    rows = (
        rows_for("paper", 0.0, 0.0, 900.0)
        + rows_for("k1e10", 0.002, 0.05, 300.0)
        + rows_for("k1e9", 0.004, 0.08, 100.0)
        + rows_for("k1e9_dt0.5", 0.02, 0.05, 40.0)
        + rows_for("k1e9_dt0.3_nodes50", 0.0, 0.0, 10.0)
    )
    choice = sve.choose_fast(rows)
    assert choice["setting"] == "k1e9" and choice["rule"] == "phi and Z" and not choice["provisional"]
    assert choice["total_cpu_s"] == 300.0
    # too coarse in phi; node count is a grain property, never a preset
    assert "k1e9_dt0.5" in choice["candidates"] and "k1e9_dt0.3_nodes50" in choice["rejected"]


def test_rule_says_when_it_falls_back():
    rows = (
        rows_for("paper", 0.0, 0.0, 900.0)
        + rows_for("k1e10", 0.002, 0.3, 300.0)
        + rows_for("k1e9", 0.004, 0.3, 100.0)
    )
    choice = sve.choose_fast(rows)
    assert choice["setting"] == "k1e9" and choice["rule"].startswith("phi only")
    few = rows_for("paper", 0.0, 0.0, 900.0, seeds=1) + rows_for("k1e9", 0.004, 0.05, 100.0, seeds=1)
    choice = sve.choose_fast(few)
    assert choice["setting"] == "k1e9" and choice["provisional"]
    # a setting that blew up on a scene is never chosen
    bad = rows_for("k1e9", 0.004, 0.05, 100.0)
    bad[0]["failed"] = 1
    choice = sve.choose_fast(rows_for("paper", 0.0, 0.0, 900.0) + bad)
    assert choice["setting"] is None and "blew up" in choice["rejected"]["k1e9"]
    # nor one that did not settle on some pour
    slow = rows_for("k1e9", 0.004, 0.05, 100.0)
    slow[1]["at_rest"] = 2
    choice = sve.choose_fast(rows_for("paper", 0.0, 0.0, 900.0) + slow)
    assert choice["setting"] is None and "rest" in choice["rejected"]["k1e9"]


def test_fast_preset_is_the_committed_benchmarks_choice():
    choice = json.loads(SUMMARY.read_text())["choice"]
    assert choice["setting"], "the committed benchmark made no choice"
    params = choice["params"]
    fast, paper = get_preset("fast"), get_preset("paper")
    assert fast.material.k_n == fast.material.k_s == pytest.approx(params["k"])
    assert fast.solver.dt_factor == pytest.approx(params["dt_factor"])
    # Both parts, field for field, are what the benchmark ran under the chosen setting's name
    # (the paper preset with that setting's changes), so nothing else differs from "paper".
    chosen = sve.SETTINGS[choice["setting"]].material()
    assert fast.material == chosen.material
    assert fast.solver == chosen.solver
    varied = {"k_n", "k_s", "dt_factor"}
    for part in ("material", "solver"):
        for f in dataclasses.fields(getattr(paper, part)):
            if f.name not in varied:
                assert getattr(getattr(fast, part), f.name) == getattr(getattr(paper, part), f.name), f.name
    assert math.isinf(fast.material.damping_speed)
