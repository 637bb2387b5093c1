"""Granular cloning GA (warpgrain.clone.ga): convergence, cost terms, seeds, bad and unreachable targets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from warpgrain.clone import CloneParams, clone
from warpgrain.clone.ga import (
    curve_costs,
    polar_to_cartesian,
    population_costs,
    start_ellipse,
)
from warpgrain.errors import UserError
from warpgrain.shape.descriptors import batch_spline, describe
from warpgrain.shape.grain import periodic_spline

TOL = CloneParams().tolerance

# Easy targets: near the start ellipse (whose R is about its A) or one small step away; each
# converges within a few tens of generations for the seeds used.
EASY = [(0.5, 1.0, 0.5), (0.6, 0.9, 0.6), (0.8, 1.0, 0.8)]


def _at_area(cp: np.ndarray, area: float = 300.0) -> np.ndarray:
    """Scale control points (K, 2) so that their spline encloses ``area``."""
    c = periodic_spline(cp, 500)
    x, y = c[:, 0], c[:, 1]
    a = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    return cp * math.sqrt(area / a)


def _polar(r, th) -> np.ndarray:
    r, th = np.asarray(r, float), np.asarray(th, float)
    return np.stack([r * np.cos(th), r * np.sin(th)], axis=1)


ANG = np.arange(8) * np.pi / 4


@pytest.fixture(scope="module")
def easy_results():
    return [clone(t, seed=i, params=CloneParams(max_generations=150)) for i, t in enumerate(EASY)]


def test_easy_targets_converge_within_tolerance(easy_results):
    for target, (grain, rep) in zip(EASY, easy_results, strict=True):
        assert rep.converged, rep
        assert rep.cost < TOL
        err2 = (rep.R - target[0]) ** 2 + (rep.C - target[1]) ** 2 + (rep.A - target[2]) ** 2
        assert err2 <= rep.cost + 1e-12  # the cost contains the squared errors
        assert err2 < TOL
        assert rep.n_sharp == 0 and not rep.self_intersects and not rep.bottleneck
        assert rep.generations <= 150
        assert math.isclose(grain.area, 6.0, rel_tol=1e-9)  # the paper's simulation area


def test_report_descriptors_equal_describe_of_returned_grain(easy_results):
    for _, (grain, rep) in zip(EASY, easy_results, strict=True):
        d = describe(grain)
        assert (d["R"], d["C"], d["A"]) == (rep.R, rep.C, rep.A)


def test_grain_meta_control_points_redraw_the_grain(easy_results):
    from warpgrain.shape import Grain

    grain, rep = easy_results[1]
    cp = np.asarray(grain.meta["control_points"])
    assert cp.shape == (8, 2)
    again = Grain.from_curve(cp, n_samples=grain.meta["spline_samples"])
    np.testing.assert_allclose(again.vertices, grain.vertices, atol=1e-9 * math.sqrt(grain.area))
    assert grain.meta["seed"] == rep.seed and grain.meta["target"] == list(rep.target)


def test_grain_is_the_spline_the_ga_costed():
    # The GA costs batch_spline(control points, 500); the returned grain's boundary must be that
    # very curve, moved to the grain's local frame and scaled to its area.
    from warpgrain.clone.ga import grain_from_control_points

    cp = polar_to_cartesian(start_ellipse(0.6, CloneParams()))
    cp[2] *= 1.2
    cp[5] *= 0.8
    grain = grain_from_control_points(cp, CloneParams(), area=6.0)
    local_cp = np.asarray(grain.meta["control_points"])  # cp under the same rigid motion + scale
    np.testing.assert_allclose(batch_spline(local_cp[None], n=500)[0], grain.vertices, atol=1e-9)
    ga_curve = batch_spline(cp[None], n=500)[0]
    scale = math.sqrt(6.0 / (0.5 * abs(np.dot(ga_curve[:, 0], np.roll(ga_curve[:, 1], -1))
                                      - np.dot(np.roll(ga_curve[:, 0], -1), ga_curve[:, 1]))))
    # same shape: pairwise distances of the GA's curve, scaled, equal those of the grain
    d_ga = np.hypot(*(ga_curve[::25, None] - ga_curve[None, ::25]).transpose(2, 0, 1)) * scale
    d_gr = np.hypot(*(grain.vertices[::25, None] - grain.vertices[None, ::25]).transpose(2, 0, 1))
    np.testing.assert_allclose(d_gr, d_ga, atol=1e-9)


def test_start_shape_is_the_papers_ellipse():
    p = CloneParams()
    for A in (0.2, 0.5, 1.0):
        polar = start_ellipse(A, p)
        assert polar.shape == (8, 2)
        xy = polar_to_cartesian(polar)
        a = math.sqrt(300.0 / (math.pi * A))
        b = A * a
        np.testing.assert_allclose((xy[:, 0] / a) ** 2 + (xy[:, 1] / b) ** 2, 1.0, atol=1e-12)  # on it
        # equally spaced in arc length: the 8 chords are close to equal (exactly so for the disk)
        chords = np.hypot(*np.diff(np.vstack([xy, xy[:1]]), axis=0).T)
        assert chords.max() / chords.min() < (1.0001 if A == 1.0 else 1.1)
        assert np.all(np.diff(polar[:, 1]) > 0)  # counter-clockwise


# ------------------------------------------------------------------------------- cost terms
def _shapes() -> dict[str, np.ndarray]:
    r0 = math.sqrt(300.0 / math.pi)
    disk = _polar(np.full(8, r0), ANG)
    # A spike: one control point 2.2 times further out than the others, its neighbours drawn
    # towards it; the tip's radius of curvature is about 0.03 r_max, the spike too wide to be a
    # bottleneck (a thin finger is one).
    spike = _at_area(_polar([2.2, 1, 1, 1, 1, 1, 1, 1], ANG + 0.2 * np.array([0, -1, 0, 0, 0, 0, 0, 1])))
    # Swapping two neighbouring points makes the spline cross itself.
    crossed = disk[[0, 2, 1, 3, 4, 5, 6, 7]]
    # A peanut whose waist (about 5.6 wide at area 300) is narrower than the bottleneck distance 7.
    peanut = _at_area(_polar([2.0, 1.5, 0.28, 1.5, 2.0, 1.5, 0.28, 1.5], ANG))
    return {"disk": disk, "spike": spike, "crossed": crossed, "peanut": peanut}


@pytest.fixture(scope="module")
def shape_costs():
    shapes = _shapes()
    names = list(shapes)
    terms = population_costs(np.stack([shapes[n] for n in names]), (1.0, 1.0, 1.0), CloneParams())
    return names, terms


def _term(names, terms, name):
    i = names.index(name)
    err = (terms.R[i] - 1.0) ** 2 + (terms.C[i] - 1.0) ** 2 + (terms.A[i] - 1.0) ** 2
    return i, err


def test_disk_has_no_penalty_and_cost_is_the_squared_errors(shape_costs):
    names, terms = shape_costs
    i, err = _term(names, terms, "disk")
    assert terms.n_sharp[i] == 0 and not terms.self_intersects[i] and not terms.bottleneck[i]
    assert terms.cost[i] == pytest.approx(err, abs=1e-12)
    # 8 points on a circle: C = A = 1; the spline's curvature wobbles a little, so R is just below 1
    assert terms.C[i] == pytest.approx(1.0, abs=1e-9) and terms.A[i] == pytest.approx(1.0, abs=1e-9)
    assert 0.9 < terms.R[i] < 1.0
    assert terms.cost[i] < 0.01


def test_sharp_corner_costs_100_per_corner(shape_costs):
    names, terms = shape_costs
    i, err = _term(names, terms, "spike")
    assert terms.n_sharp[i] >= 1
    assert not terms.self_intersects[i] and not terms.bottleneck[i]
    assert terms.cost[i] == pytest.approx(err + 100.0 * terms.n_sharp[i], abs=1e-9)


def test_self_intersection_costs_100(shape_costs):
    names, terms = shape_costs
    i, err = _term(names, terms, "crossed")
    assert terms.self_intersects[i]
    expected = err + 100.0 * terms.n_sharp[i] + 100.0 + 100.0 * terms.bottleneck[i]
    assert terms.cost[i] == pytest.approx(expected, abs=1e-9)
    assert terms.cost[i] >= 100.0


def test_bottleneck_costs_100_and_is_scale_free(shape_costs):
    names, terms = shape_costs
    i, err = _term(names, terms, "peanut")
    assert terms.bottleneck[i]
    assert not terms.self_intersects[i] and terms.n_sharp[i] == 0
    assert terms.cost[i] == pytest.approx(err + 100.0, abs=1e-9)
    # The same shape at another size is the same bottleneck (the threshold means 7 at area 300) ...
    curve = batch_spline(_shapes()["peanut"][None], n=500)
    for f in (0.01, 1.0, 50.0):
        assert curve_costs(curve * f, (1.0, 1.0, 1.0), CloneParams()).bottleneck[0]
    # ... and a wider waist is none.
    wide = _at_area(_polar([2.0, 1.5, 0.6, 1.5, 2.0, 1.5, 0.6, 1.5], ANG))
    assert not population_costs(wide[None], (1.0, 1.0, 1.0), CloneParams()).bottleneck[0]


def test_penalty_weights_are_parameters(shape_costs):
    names, terms = shape_costs
    shapes = _shapes()
    p = CloneParams(sharp_penalty=1.0, self_intersection_penalty=2.0, bottleneck_penalty=3.0)
    t2 = population_costs(np.stack([shapes[n] for n in names]), (1.0, 1.0, 1.0), p)
    i, err = _term(names, terms, "peanut")
    assert t2.cost[i] == pytest.approx(err + 3.0, abs=1e-9)
    i, err = _term(names, terms, "spike")
    assert t2.cost[i] == pytest.approx(err + 1.0 * terms.n_sharp[i], abs=1e-9)


# ------------------------------------------------------------------------------- seeds
def test_same_seed_same_grain_different_seed_different_grain():
    p = CloneParams(max_generations=15, tolerance=1e-12)  # never converges early: full 15 generations
    g1, r1 = clone((0.4, 0.85, 0.6), seed=7, params=p)
    g2, r2 = clone((0.4, 0.85, 0.6), seed=7, params=p)
    g3, r3 = clone((0.4, 0.85, 0.6), seed=8, params=p)
    np.testing.assert_array_equal(g1.vertices, g2.vertices)
    assert (r1.R, r1.C, r1.A, r1.cost, r1.evaluations) == (r2.R, r2.C, r2.A, r2.cost, r2.evaluations)
    assert g1.vertices.shape == g3.vertices.shape
    assert not np.allclose(g1.vertices, g3.vertices)


def test_seed_does_not_touch_global_random_state():
    import random

    random.seed(1)
    np.random.seed(1)
    a = (random.random(), np.random.random())
    random.seed(1)
    np.random.seed(1)
    clone((0.4, 0.85, 0.6), seed=3, params=CloneParams(max_generations=3))
    assert (random.random(), np.random.random()) == a


# ------------------------------------------------------------------------------- bad / unreachable
@pytest.mark.parametrize(
    ("target", "words"),
    [
        ((float("nan"), 0.9, 0.5), "R is nan"),
        ((0.5, 1.2, 0.5), "C = 1.2 is outside [0, 1]"),
        ((0.5, 0.9, -0.1), "A = -0.1 is outside [0, 1]"),
        ((0.5, 0.9, float("inf")), "A is inf"),
        ((0.5, 0.9), "three numbers"),
        ("abc", "three numbers"),
    ],
)
def test_bad_target_is_refused_clearly(target, words):
    with pytest.raises(UserError, match=words.replace("[", r"\[").replace("]", r"\]")):
        clone(target, seed=0)


def test_bad_params_are_refused():
    with pytest.raises(UserError, match="mutation_pb"):
        CloneParams(mutation_pb=1.5)
    with pytest.raises(UserError, match="population"):
        CloneParams(population=0)
    with pytest.raises(UserError, match="finite"):
        CloneParams(sigma_r=float("nan"))


def test_unreachable_target_returns_not_converged_quickly():
    # C = 0.05 (a grain that is 95 % concavity) cannot be met; neither can R = 0 with A = 0.05.
    p = CloneParams(max_generations=8)
    for target in [(0.0, 0.05, 0.05), (1.0, 0.7, 1.0)]:
        grain, rep = clone(target, seed=0, params=p)
        assert rep.converged is False
        assert rep.cost >= TOL
        assert rep.generations == 8
        assert grain.area == pytest.approx(6.0)
        assert tuple(describe(grain)[k] for k in "RCA") == (rep.R, rep.C, rep.A)


def test_degenerate_individual_gets_invalid_cost_without_raising():
    from warpgrain.clone.ga import INVALID_COST, Individual, _clone, _evaluate

    p = CloneParams()
    good = Individual(start_ellipse(0.5, p))
    collapsed = _clone(good)
    collapsed[:, 0] = 0.0  # every point at the origin: no area
    del good.fitness.values
    assert _evaluate([good, collapsed], (0.5, 1.0, 0.5), p) == 2
    assert collapsed.fitness.values[0] == INVALID_COST
    assert good.fitness.values[0] < 1.0


def test_report_is_json_ready(easy_results):
    d = easy_results[0][1].to_dict()
    s = json.loads(json.dumps(d))
    for k in ("R", "C", "A", "cost", "generations", "converged", "seed", "target", "wall_s"):
        assert k in s
    assert s["converged"] is True


# ------------------------------------------------------------------------------- CLI
def test_cli_clone_writes_grain_and_json(tmp_path):
    from typer.testing import CliRunner

    from warpgrain.cli import app
    from warpgrain.shape import Grain, read_polygon_csv

    out = tmp_path / "g.csv"
    res = CliRunner().invoke(app, ["clone", "--R", "0.5", "--C", "1.0", "--A", "0.5", "--seed", "0",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert d["converged"] is True and d["cost"] < TOL and "generations" in d
    g = Grain.from_polygon(read_polygon_csv(str(out)))
    desc = describe(g)
    assert g.area == pytest.approx(6.0, rel=1e-6)
    for k in "RCA":  # the CSV round trip (10 significant digits) keeps the descriptors
        assert desc[k] == pytest.approx(d[k], abs=1e-5)


def test_cli_clone_bad_target_is_one_clear_line():
    import subprocess
    import sys

    res = subprocess.run(
        [sys.executable, "-m", "warpgrain.cli", "clone", "--R", "nan", "--C", "0.9", "--A", "0.5",
         "--out", "x.csv"], capture_output=True, text=True, timeout=120,
    )
    assert res.returncode == 2
    assert res.stderr.strip().startswith("error: target R is nan")
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
