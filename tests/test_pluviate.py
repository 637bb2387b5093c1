"""`warpgrain pluviate` end to end on a tiny scene, its bad inputs, the measured pile, the shape
inputs (files, library), and the study outputs (CSV + PNG) rebuilt from stored pours."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.experiment.inputs import load_shapes, parse_floats
from warpgrain.experiment.run import summarize_repeats
from warpgrain.experiment.studies import ellipse, ellipse_outputs, rve_outputs
from warpgrain.measure.rve import rve_diameters
from warpgrain.paths import write_json_atomic
from warpgrain.record import read_recording
from warpgrain.shape import write_polygon_csv

TINY = ["--n", "30", "--preset", "fast", "--box", "20,60", "--rve-diameter", "10", "--t-max", "20"]


def cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "warpgrain.cli", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def shape_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("shape") / "ellipse.csv"
    write_polygon_csv(
        str(path), ellipse(0.7, area=1.0, vertices=64).vertices * 3.0
    )  # not area 6: --area scales
    return path


# =============================================================================== inputs (no engine)
def test_shape_inputs(shape_csv, tmp_path) -> None:
    (g,) = load_shapes([shape_csv])
    assert g.area == pytest.approx(6.0, rel=1e-9)
    (raw,) = load_shapes([shape_csv], area=0)
    assert raw.area == pytest.approx(9.0, rel=1e-6)
    assert len(load_shapes([shape_csv, shape_csv], area=2.0)) == 2
    with pytest.raises(UserError, match="not found"):
        load_shapes([tmp_path / "nope.csv"])
    with pytest.raises(UserError, match="at least one"):
        load_shapes([])
    with pytest.raises(UserError, match="not both"):
        load_shapes([shape_csv], library=tmp_path / "lib.sqlite", rca="1,1,1")
    with pytest.raises(UserError, match="--rca"):
        load_shapes(library=tmp_path / "lib.sqlite")
    with pytest.raises(UserError, match="--area"):
        load_shapes([shape_csv], area=-3.0)
    with pytest.raises(UserError, match="3 comma-separated"):
        parse_floats("0.7,1.0", 3, "--rca")


def test_library_grid_point(tmp_path) -> None:
    from warpgrain.clone import CloneParams, grid_points
    from warpgrain.clone.library import build_grid_library

    path = tmp_path / "lib.sqlite"
    point = (0.8, 1.0, 0.8)
    build_grid_library(
        path,
        realisations=2,
        workers=1,
        probe=1,
        params=CloneParams(max_generations=25),
        points=[grid_points().index(point)],
    )
    shapes = load_shapes(library=path, rca="0.8,1.0,0.8")
    assert 1 <= len(shapes) <= 2
    assert all(g.area == pytest.approx(6.0, rel=1e-6) for g in shapes)
    with pytest.raises(UserError, match="no converged grain"):
        load_shapes(library=path, rca="0.2,0.7,0.2")


def test_repeat_summary() -> None:
    runs = [
        {"phi": 0.80, "phi_clipped": 0.81, "Z": 3.0, "n_in_rve": 100},
        {"phi": 0.82, "phi_clipped": 0.83, "Z": 4.0, "n_in_rve": 110},
    ]
    s = summarize_repeats(runs)
    assert s["phi_mean"] == pytest.approx(0.81) and s["phi_std"] == pytest.approx(np.std([0.8, 0.82], ddof=1))
    assert s["Z_mean"] == pytest.approx(3.5) and s["n_in_rve_mean"] == pytest.approx(105)


# =============================================================================== study outputs (no engine)
def test_rve_study_outputs_from_stored_pours(tmp_path) -> None:
    """Fig. 9 from stored final packings: a uniform lattice with Z = 4 everywhere has no fluctuation."""
    (tmp_path / "runs").mkdir()
    pos = np.array([(2.0 * i, 2.0 * j) for j in range(30) for i in range(30)], dtype=float)
    idx = np.arange(900).reshape(30, 30)
    pairs = np.concatenate(
        [np.c_[idx[:, :-1].ravel(), idx[:, 1:].ravel()], np.c_[idx[:-1].ravel(), idx[1:].ravel()]]
    )
    for k in range(2):
        np.savez(
            tmp_path / "runs" / f"run_{k:02d}.npz",
            positions=pos,
            angles=np.zeros(900),
            pairs=pairs,
            type_of_grain=np.zeros(900, dtype=int),
        )
        write_json_atomic(
            tmp_path / "runs" / f"run_{k:02d}.json",
            {
                "phi": 0.8,
                "Z": 4.0,
                "at_rest": True,
                "wall_s": 1.0,
                "box": [60.0, 400.0],
                "settings": {"n": 900, "preset": "fast", "shapes": "lattice"},
            },
        )
    s = rve_outputs(tmp_path, d_max=40.0)
    rows = np.genfromtxt(tmp_path / "rve.csv", delimiter=",", names=True)
    assert len(rows) == 2 * len(rve_diameters(40.0))
    # Interior circles (away from the lattice edge, where Z < 4) see Z = 4 exactly.
    inner = (rows["D_m"] >= 4) & (rows["D_m"] <= 25)
    assert np.allclose(rows["Z"][inner], 4.0) and np.allclose(rows["fluctuation"][inner], 0.0)
    assert (tmp_path / "rve.png").stat().st_size > 10_000
    assert s["runs"] == 2


def test_ellipse_study_outputs_from_stored_pours(tmp_path) -> None:
    (tmp_path / "runs").mkdir()
    settings = {"n": 900, "preset": "fast"}
    for a, phis in ((1.0, (0.89, 0.90)), (0.5, (0.88, 0.87)), (0.3, (0.84, 0.85))):
        for r, phi in enumerate(phis):
            write_json_atomic(
                tmp_path / "runs" / f"A{a:.2f}_r{r}.json",
                {
                    "A": a,
                    "repeat": r,
                    "seed": r,
                    "phi": phi,
                    "phi_clipped": phi + 0.001,
                    "Z": 4.0,
                    "n_in_rve": 300,
                    "n_open": 0,
                    "at_rest": True,
                    "steps": 10,
                    "sim_time_s": 1.0,
                    "wall_s": 1.0,
                    "settings": settings,
                },
            )
    s = ellipse_outputs(tmp_path)
    table = {round(t["A"], 2): t for t in s["table"]}
    assert table[0.5]["phi_mean"] == pytest.approx(0.875) and table[0.5]["n_runs"] == 2
    assert table[1.0]["phi_std"] == pytest.approx(np.std([0.89, 0.9], ddof=1))
    assert (tmp_path / "ellipses.csv").read_text().startswith("A,phi_mean,phi_std")
    assert len((tmp_path / "ellipses_runs.csv").read_text().strip().splitlines()) == 7
    assert (tmp_path / "ellipses.png").stat().st_size > 10_000


def test_ellipse_figure_marks_pours_that_never_came_to_rest(tmp_path, monkeypatch) -> None:
    """Issue 18 item 6: a pour that ended at t_max is circled and named on the figure, and a study
    whose pours all rested says nothing of the kind."""
    import warpgrain.plots as plots

    seen = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, out, **kw: seen.append(fig) or Path(out))
    (tmp_path / "runs").mkdir()
    for a, r, rested in ((1.0, 0, True), (1.0, 1, False), (0.5, 0, True), (0.5, 1, True)):
        write_json_atomic(tmp_path / "runs" / f"A{a:.2f}_r{r}.json",
                          {"A": a, "repeat": r, "seed": r, "phi": 0.88 + 0.01 * r, "phi_clipped": 0.88,
                           "Z": 4.0, "n_in_rve": 300, "n_open": 0, "at_rest": rested, "steps": 10,
                           "sim_time_s": 1.0, "wall_s": 1.0, "settings": {"n": 900, "preset": "fast"}})
    ellipse_outputs(tmp_path)
    ax = seen[-1].axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lbl.startswith("NOT at rest at t_max (1 pours)") for lbl in labels)
    assert "1 pour(s) NOT at rest" in ax.get_title()
    (tmp_path / "runs" / "A1.00_r1.json").unlink()
    ellipse_outputs(tmp_path)
    ax = seen[-1].axes[0]
    assert not any("NOT at rest" in t.get_text() for t in ax.get_legend().get_texts())
    assert "NOT at rest" not in ax.get_title()


# =============================================================================== with the engine
def test_bad_inputs_give_clear_errors(shape_csv, tmp_path) -> None:
    """Each bad argument: exit 2, one `error:` line, before any work (no output folder made)."""
    cases = [
        (["--shape", str(shape_csv), "--preset", "nope"], "unknown preset"),
        (["--shape", str(shape_csv), "--n", "0"], "--n must be at least 1"),
        (["--shape", str(tmp_path / "missing.csv")], "not found"),
        (["--shape", str(shape_csv), "--rve-diameter", "-3"], "--rve-diameter must be a positive"),
        (["--shape", str(shape_csv), "--box", "20,60", "--rve-diameter", "25"], "cannot fit in a 20 m"),
        (["--shape", str(shape_csv), "--t-max", "nan"], "--t-max must be a positive"),
    ]
    for args, message in cases:
        p = cli("pluviate", *args, "--out", str(tmp_path / "o"))
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], p.stderr
        assert "Traceback" not in p.stderr
        assert not (tmp_path / "o").exists(), args


def test_pluviate_end_to_end(shape_csv, tmp_path) -> None:
    out = tmp_path / "run"
    p = cli("pluviate", "--shape", str(shape_csv), *TINY, "--seed", "3", "--no-progress", "--out", str(out))
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "result.json").read_text())
    for key in (
        "phi",
        "Z",
        "n_grains",
        "n_in_rve",
        "steps",
        "sim_time_s",
        "wall_s",
        "preset",
        "seed",
        "at_rest",
        "phi_clipped",
        # issue 13 (Z) and issue 18 (RVE inside the packing)
        "Z_no_rattlers",
        "Z_geometric",
        "Z_geometric_no_rattlers",
        "rattlers",
        "rattler_fraction",
        "gap_tol",
        "gap_tol_source",
        "pairs_disagree",
        "rve_inside",
        "rve_miss_m",
        "rve_sizing",
    ):
        assert key in res, key
    assert res["n_grains"] == 30 and res["preset"] == "fast" and res["seed"] == 3
    assert res["rve_sizing"] == "given" and res["rve_diameter"] == 10.0  # --rve-diameter 10: kept
    assert res["gap_tol"] > 0 and res["gap_tol_source"] in ("engine", "fallback")
    assert 0 <= res["rattlers"] <= res["n_in_rve"]
    # Not inside <=> exactly one warning line on stderr saying so (TINY's 10 m circle over an
    # 11 m pile is at the edge: either way the output must agree with the result).
    warned = [ln for ln in p.stderr.splitlines() if ln.startswith("warning: the RVE circle")]
    assert len(warned) == (0 if res["rve_inside"] else 1), p.stderr
    assert (res["rve_miss_m"] > 0) == (not res["rve_inside"])
    assert res["steps"] > 0 and 0 < res["sim_time_s"] <= 20.0 + 1e-6
    assert json.loads(p.stdout)["phi"] == res["phi"]
    info = read_recording(out / "packing.rrd")
    grains = info["entities"]["/packing/grains/type_0"]
    assert grains["static_rows"] == 1 and grains["rows"] >= 2  # first and final frames at least
    assert info["entities"]["/metrics/kinetic_energy"]["rows"] == grains["rows"]
    assert "/packing/rve" in info["entities"] and "/packing/box" in info["entities"]


@pytest.fixture(scope="module")
def small_pile():
    from warpgrain.experiment.run import run_pluviation
    from warpgrain.sim import Box

    kw = dict(box=Box(20.0, 60.0), rve_diameter=10.0, t_max=20.0, keep_packing=True)
    return [run_pluviation([ellipse(0.7)], 30, "fast", seed=5, **kw) for _ in range(2)]


def test_small_pile_measure_is_finite_in_range_and_repeatable(small_pile) -> None:
    import shapely

    first, again = small_pile
    assert np.isfinite(first["phi"]) and np.isfinite(first["Z"]) and np.isfinite(first["phi_clipped"])
    assert 0.5 < first["phi"] < 0.92  # a random pile: looser than hexagonal, denser than a gas
    assert 1.0 < first["Z"] < 6.0
    # The RVE and its clipped phi, recomputed from the final packing another way: the circle about
    # the mean centroid, the grains whose centroid is inside it, and the fraction of a 2 cm grid of
    # sample points in the circle that lie in some grain (no polygon clipping, no union).
    pack = first["packing"]
    pos, ang = pack["positions"], pack["angles"]
    centre, r = pos.mean(axis=0), 0.5 * first["rve_diameter"]
    assert np.allclose(first["rve_center"], centre, rtol=0, atol=1e-9) and first["rve_diameter"] == 10.0
    assert first["n_in_rve"] == int(np.count_nonzero(np.hypot(*(pos - centre).T) < r)) > 3
    ax = np.arange(-r, r, 0.02) + 0.01
    gx, gy = (c.ravel() for c in np.meshgrid(centre[0] + ax, centre[1] + ax))
    in_circle = np.hypot(gx - centre[0], gy - centre[1]) < r
    gx, gy = gx[in_circle], gy[in_circle]
    solid = np.zeros(len(gx), dtype=bool)
    grain = ellipse(0.7)
    for p, a in zip(pos, ang, strict=True):
        solid |= shapely.contains_xy(shapely.Polygon(grain.placed(p, a)), gx, gy)
    assert first["phi_clipped"] == pytest.approx(solid.mean(), abs=2e-3)
    for key in ("phi", "phi_clipped", "Z", "n_in_rve", "steps", "sim_time_s", "at_rest"):
        assert first[key] == again[key], key  # same seed on CPU -> the same packing
    # The geometric cross-check of Z on a real (tiny, fast-preset) pile: same order as Z.
    assert 0.0 < first["Z_geometric"] < 6.0 and not first["Z_no_rattlers"] < first["Z"]


def test_repeats_average_and_spread(shape_csv, tmp_path) -> None:
    out = tmp_path / "rep"
    p = cli(
        "pluviate",
        "--shape",
        str(shape_csv),
        *TINY,
        "--repeats",
        "2",
        "--workers",
        "1",
        "--no-record",
        "--no-progress",
        "--out",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "result.json").read_text())
    assert [r["seed"] for r in res["repeats"]] == [0, 1]
    assert res["phi"] == pytest.approx(np.mean([r["phi"] for r in res["repeats"]]))
    # sample standard deviations (ddof 1) of the repeats, as result.json documents them
    for key in ("phi", "Z"):
        assert res[f"{key}_std"] == pytest.approx(np.std([r[key] for r in res["repeats"]], ddof=1), abs=1e-12)
    assert not (out / "packing.rrd").exists()
