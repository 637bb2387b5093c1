"""The fast shape path (issue 15, "GA speed") computes what the code before it computed.

The reference is a frozen copy of the descriptors, validity wrappers, GA cost and their Warp
kernels as of commit 064ca0c (`_reference_shape`, `_reference_kernels`: not production code).
Everything is compared on random GA individuals (the GA's own mutation steps from its start
ellipses, and `shape_cases.ga_like_control_points` up to wild, self-intersecting ones) and on
library-like polygons (analytic shapes, the example files, grains of the shipped library).

Tolerances: R, C, A, r_max, area, min_corner_ratio and costs within 1e-9 relative (the issue's bar);
corner counts, sharp-corner counts, self-intersection and bottleneck flags exactly. Measured: the
numbers are equal to the last bit on every case here (the kernels repeat numpy's operations in
numpy's order, numpy's pairwise sums included, and every shortcut is a bound that only skips work
whose result could not matter). The one known difference: the old `batch_spline` found each
sample's segment with one `searchsorted` over all rows shifted apart, so a sample within rounding
of a knot could fall in the neighbouring segment depending on the row's place in the batch (a
difference of ~1e-15 in position); the new one gives every row what the old one gave it alone.
"""

from __future__ import annotations

import math
from pathlib import Path

import _reference_shape as ref
import numpy as np
import pytest
from shape_cases import (
    c_shape,
    disk,
    ellipse,
    ga_like_control_points,
    notched_square,
    regular_polygon,
    rounded_rectangle,
    rounded_regular_polygon,
    star,
)

from warpgrain.clone import CloneParams, clone
from warpgrain.clone import ga as ga_module
from warpgrain.clone.ga import curve_costs, polar_to_cartesian, start_ellipse
from warpgrain.shape import Grain, _kernels, validity
from warpgrain.shape import descriptors as fast
from warpgrain.shape.grain import read_polygon_csv

ROOT = Path(__file__).resolve().parents[1]
FLOAT_KEYS = ("R", "C", "A", "r_max", "area", "min_corner_ratio")
INT_KEYS = ("n_corners", "n_sharp")
RTOL = 1e-9


def _mutated_individuals(n: int, seed: int) -> np.ndarray:
    """(n, 8, 2) Cartesian control points of GA individuals: start ellipses of random aspect ratio
    moved by the GA's own mutation (each point with p = 0.5 by dr ~ N(0, 1), dtheta ~ N(0, 0.05)),
    1 to 60 times over."""
    rng = np.random.default_rng(seed)
    params = CloneParams()
    out = []
    for _ in range(n):
        polar = start_ellipse(float(rng.uniform(0.2, 1.0)), params)
        for _ in range(int(rng.integers(1, 61))):
            step = rng.normal(0.0, 1.0, polar.shape) * np.array([params.sigma_r, params.sigma_theta])
            polar = polar + step * (rng.random(len(polar)) < 0.5)[:, None]
        out.append(polar_to_cartesian(polar))
    return np.array(out)


def _ga_batches() -> list[np.ndarray]:
    batches = [_mutated_individuals(60, seed) for seed in range(12)]
    for seed in range(12):
        for sigma, k in ((0.5, 8), (1.5, 8), (2.5, 8), (4.0, 8), (2.0, 16)):
            batches.append(ga_like_control_points(25, 100 + seed, sigma=sigma, k=k))
    return batches


@pytest.fixture(scope="module")
def ga_batches() -> list[np.ndarray]:
    return _ga_batches()


def _assert_same_descriptors(new: dict, old: dict, where: str) -> None:
    for key in FLOAT_KEYS:
        a, b = np.asarray(new[key], float), np.asarray(old[key], float)
        assert np.array_equal(np.isnan(a), np.isnan(b)), (where, key)
        ok = ~np.isnan(b)
        np.testing.assert_allclose(a[ok], b[ok], rtol=RTOL, atol=0.0, err_msg=f"{where}: {key}")
    for key in INT_KEYS:
        np.testing.assert_array_equal(new[key], old[key], err_msg=f"{where}: {key}")


def test_batch_spline_equals_reference_row_by_row(ga_batches):
    for cp in ga_batches[::4]:
        curves = fast.batch_spline(cp, 500)
        for k in range(0, len(cp), 7):
            assert np.array_equal(curves[k], ref.batch_spline(cp[k : k + 1], 500)[0])
        # The reference's batched form differs from its row-by-row form at round-off (docstring).
        np.testing.assert_allclose(curves, ref.batch_spline(cp, 500), rtol=0.0, atol=1e-12 * np.abs(cp).max())


def test_batch_descriptors_equal_reference_on_ga_individuals(ga_batches):
    n = 0
    for i, cp in enumerate(ga_batches):
        curves = ref.batch_spline(cp, 500)
        with np.errstate(all="ignore"):
            old = ref.batch_descriptors(curves)
        new = fast.batch_descriptors(curves)
        _assert_same_descriptors(new, old, f"batch {i}")
        n += len(cp)
    assert n >= 2000


def test_self_intersection_and_bottleneck_equal_reference(ga_batches):
    hits = [0, 0]
    for cp in ga_batches:
        curves = ref.batch_spline(cp, 500)
        si = ref.batch_self_intersects(curves)
        np.testing.assert_array_equal(fast.batch_descriptors(curves)["self_intersects"], si)
        np.testing.assert_array_equal(validity.batch_self_intersects(curves), si)
        area = np.abs(fast.batch_descriptors(curves)["area"])
        for scale in (0.8, 1.0, 1.25):  # thresholds about the GA's: many close calls
            thr = scale * validity.bottleneck_threshold(area)
            bn = ref.batch_bottleneck(curves, thr)
            np.testing.assert_array_equal(validity.batch_bottleneck(curves, thr), bn)
            hits[1] += int(bn.sum())
        hits[0] += int(si.sum())
    assert hits[0] > 50 and hits[1] > 100  # both flags are exercised, not only their absence


def test_ga_costs_equal_reference(ga_batches):
    params = CloneParams()
    rng = np.random.default_rng(5)
    for cp in ga_batches[::3]:
        target = tuple(float(v) for v in rng.uniform([0.2, 0.7, 0.2], [1.0, 1.0, 1.0]))
        curves = ref.batch_spline(cp, 500)
        with np.errstate(all="ignore"):
            old = ref.curve_costs(curves, target, params)
            new = curve_costs(curves, target, params)
        np.testing.assert_allclose(new.cost, old["cost"], rtol=RTOL, atol=0.0)
        for key in ("n_sharp", "self_intersects", "bottleneck"):
            np.testing.assert_array_equal(getattr(new, key), old[key])


def _library_like() -> list[np.ndarray]:
    shapes = [
        disk(1.0, 1000), ellipse(1.0, 0.3), ellipse(1.0, 0.7, n=400), ellipse(2.0, 0.4, n=50),
        rounded_rectangle(2.0, 1.0, 0.3), rounded_rectangle(1.0, 0.5, 0.1, n_arc=128),
        rounded_regular_polygon(5, 1.0, 0.3), regular_polygon(3), regular_polygon(4), regular_polygon(8),
        star(5, 1.0, 0.6), star(7, 1.0, 0.8), c_shape(), notched_square(),
    ]
    shapes += [read_polygon_csv(p) for p in sorted((ROOT / "data" / "examples").glob("*.csv"))]
    from warpgrain.clone.library import load_library, record_to_grain

    records = load_library(ROOT / "data" / "library" / "rca.sqlite")
    shapes += [np.asarray(record_to_grain(r).vertices) for r in records[:: max(1, len(records) // 25)]]
    return shapes


def test_describe_equals_reference_on_library_like_shapes():
    shapes = _library_like()
    assert len(shapes) > 30
    for k, v in enumerate(shapes):
        grain = Grain.from_polygon(v)
        new, old = fast.describe(grain), ref.describe(grain)
        assert list(new) == list(old)
        for key, value in old.items():
            if isinstance(value, float):
                assert math.isclose(new[key], value, rel_tol=RTOL, abs_tol=0.0), (k, key, new[key], value)
            else:
                assert new[key] == value, (k, key)


def test_smoothed_curves_equal_reference(ga_batches):
    for cp in ga_batches[::6]:
        curves = ref.batch_spline(cp, 500)
        new, old = fast.smooth_curves(curves), ref.smooth_curves(curves)
        for key in ("points", "rho", "sigma", "displacement"):
            np.testing.assert_allclose(new[key], old[key], rtol=RTOL, atol=0.0, err_msg=key)
        r_new, c_new = fast.batch_inscribed_radius(curves)
        r_old, c_old = ref.batch_inscribed_radius(curves)
        np.testing.assert_allclose(r_new, r_old, rtol=RTOL, atol=0.0)
        np.testing.assert_allclose(c_new, c_old, rtol=0.0, atol=1e-12 * np.abs(curves).max())


def test_a_curve_gets_the_same_numbers_in_any_batch(ga_batches):
    # The kernels keep their buffers between calls (sized for the largest batch so far); a curve's
    # descriptors must not depend on the batch it comes in, its place there, or what ran before.
    curves = fast.batch_spline(np.concatenate(ga_batches[:3]), 500)
    whole = fast.batch_descriptors(curves)
    for lo, hi in ((0, 1), (5, 12), (0, 40), (3, 140), (100, 180)):
        part = fast.batch_descriptors(curves[lo:hi][::-1])
        for key in (*FLOAT_KEYS, *INT_KEYS, "self_intersects"):
            assert np.array_equal(part[key][::-1], whole[key][lo:hi], equal_nan=True), (lo, hi, key)


def test_hull_of_simple_curves_is_the_monotone_chain_area(ga_batches):
    for cp in ga_batches[::5]:
        curves = fast.batch_spline(cp, 500)
        d = fast._analyse(curves, fast.CORNER_WINDOW, fast.SHARP_RATIO, points=False)
        simple = ~d["self_intersects"]
        centred = curves - curves.mean(axis=1, keepdims=True)
        np.testing.assert_allclose(d["hull_area"][simple], fast.batch_hull_area(centred)[simple], rtol=1e-12)


def test_smoothing_width_does_not_depend_on_who_decides(ga_batches, monkeypatch):
    # The bisection kernel leaves decisions within MARGIN of the budget to numpy: with an infinite
    # margin every curve goes to numpy, and the results must be the same.
    curves = ref.batch_spline(ga_batches[0], 500)
    base = fast.smooth_curves(curves)
    monkeypatch.setattr(_kernels, "MARGIN", math.inf)
    forced = fast.smooth_curves(curves)
    for key in ("rho", "sigma", "points"):
        assert np.array_equal(forced[key], base[key]), key


@pytest.mark.parametrize("target,seed", [((0.4, 0.8, 0.7), 3), ((0.5, 0.75, 0.3), 2)])
def test_ga_run_is_the_reference_run(target, seed, monkeypatch):
    # The whole GA, costed by the reference: the same generations, evaluations and grain (the
    # first converges after 24 generations, the second runs all 40 without converging).
    params = CloneParams(max_generations=40)
    _, fast_report = clone(target, seed=seed, params=params)

    def reference_costs(control_points, target, params):  # noqa: ANN001, ANN202
        with np.errstate(all="ignore"):
            curves = ref.batch_spline(np.asarray(control_points, dtype=np.float64), int(params.n_spline))
            t = ref.curve_costs(curves, target, params)
        return ga_module.CostTerms(**t)

    monkeypatch.setattr(ga_module, "population_costs", reference_costs)
    _, ref_report = clone(target, seed=seed, params=params)
    for key in ("generations", "evaluations", "converged", "cost", "R", "C", "A"):
        assert getattr(fast_report, key) == getattr(ref_report, key), key
