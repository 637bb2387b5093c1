"""Validity checks: every failure raises `ShapeError` naming the problem, and the batched GA
booleans agree exactly with independent references (shapely's is_simple for self-intersection,
brute force over all point pairs for bottlenecks) on hundreds of random curves.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shape_cases import ellipse, ga_like_control_points, regular_polygon, rounded_rectangle

from warpgrain.shape import Grain, ShapeError
from warpgrain.shape.descriptors import batch_spline
from warpgrain.shape.validity import (
    BOTTLENECK_ARC_FACTOR,
    BOTTLENECK_REL,
    batch_bottleneck,
    batch_bottleneck_numpy,
    batch_self_intersects,
    batch_self_intersects_numpy,
    bottleneck_threshold,
    check_grain,
    check_polygon,
)


def peanut(waist: float, n: int = 500) -> np.ndarray:
    """A closed peanut: two lobes of radius 1 joined by a neck of half-width ``waist``."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 1.0 + (1.0 - waist) * (np.cos(2 * t) - 1.0) / 2.0 * 1.0  # r(0) = 1, r(pi/2) = waist
    return np.stack([1.6 * r * np.cos(t), r * np.sin(t)], axis=1)


def brute_bottleneck(c: np.ndarray, thr: float, factor: float = BOTTLENECK_ARC_FACTOR) -> bool:
    seg = np.hypot(*(np.roll(c, -1, axis=0) - c).T)
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    perim = seg.sum()
    d = np.sqrt(((c[:, None] - c[None]) ** 2).sum(-1))
    arc = np.abs(s[:, None] - s[None])
    arc = np.minimum(arc, perim - arc)
    return bool(((d < thr) & (arc > factor * thr)).any())


# ------------------------------------------------------------------------------ check_polygon
def test_valid_shapes_pass():
    for v in (ellipse(2.0, 1.0, 300), rounded_rectangle(1.0, 0.5, 0.25), peanut(0.8)):
        out = check_polygon(v)
        assert out.shape == v.shape
    check_grain(Grain.from_polygon(ellipse(1.0, 0.3, 200)))


@pytest.mark.parametrize(
    "vertices,match",
    [
        (np.array([[0.0, 0.0], [1.0, 0.0]]), "at least 3"),
        (np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]), "at least 3"),
        (np.array([[0.0, 0.0], [1.0, np.nan], [1.0, 1.0]]), "NaN"),
        (np.array([[0.0, 0.0], [1.0, np.inf], [1.0, 1.0]]), "NaN or infinite"),
        (np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]), "collinear"),
        (np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]), "self-intersects"),
        (np.zeros((3, 3)), "shape"),
    ],
)
def test_structural_errors(vertices, match):
    with pytest.raises(ShapeError, match=match):
        check_polygon(vertices)


def test_self_intersection_names_where():
    bow = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]])
    with pytest.raises(ShapeError, match=r"self-intersects.*\[1 1\]"):
        check_polygon(bow)
    # Touching itself at a vertex counts as well.
    touch = np.array([[0, 0], [2, 0], [1, 1], [2, 2], [0, 2], [1, 1]], float)
    with pytest.raises(ShapeError, match="self-intersects"):
        check_polygon(touch)


def test_bottleneck_error_and_threshold_scale_free():
    v = peanut(0.15)
    with pytest.raises(ShapeError, match="bottleneck"):
        check_polygon(v)
    with pytest.raises(ShapeError, match="bottleneck"):
        check_polygon(v * 1e-3 + 50.0)  # the default threshold follows sqrt(area)
    check_polygon(v, bottleneck=False, sharp_corners=False)  # can be switched off
    check_polygon(v, bottleneck_distance=1e-3)  # or given explicitly
    assert bottleneck_threshold(300.0) == pytest.approx(7.0)


def test_sharp_corner_error():
    with pytest.raises(ShapeError, match=r"sharp corner.*r/r_max = 0\.0\d+ < 0\.08"):
        check_polygon(regular_polygon(4))
    check_polygon(regular_polygon(4), sharp_corners=False)
    check_polygon(rounded_rectangle(1.0, 0.5, 0.1))  # rounded corners: r/r_max ~ 0.18 passes


# ------------------------------------------------------------------------------ batched booleans
def _random_curves(seed: int, n: int, sigma: float, k: int = 8) -> np.ndarray:
    return batch_spline(ga_like_control_points(n, seed, sigma=sigma, k=k), 500)


@pytest.mark.parametrize("seed,sigma,k", [(0, 2.0, 8), (1, 4.0, 8), (2, 3.0, 16), (3, 5.0, 8)])
def test_batch_self_intersects_matches_shapely(seed, sigma, k):
    curves = _random_curves(seed, 150, sigma, k)
    got = batch_self_intersects(curves)
    ref = np.array([not shapely.LinearRing(c).is_simple for c in curves])
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(batch_self_intersects_numpy(curves), ref)
    if sigma >= 4.0:
        assert ref.sum() >= 5 and (~ref).sum() >= 5  # both kinds are present


def test_batch_self_intersects_special_curves():
    t = np.linspace(0, 2 * np.pi, 500, endpoint=False)
    figure8 = np.stack([np.sin(t), np.sin(t) * np.cos(t)], axis=1)
    # A disk with a tiny loop: the boundary runs back over itself within two chains.
    loop = ellipse(1.0, 1.0, 500)
    loop[100:104] = loop[100] + 0.01 * np.array([[0, 0], [1, 1], [1, -1], [0, 0.5]])
    curves = np.stack([figure8, loop, ellipse(2.0, 0.5, 500)])
    assert batch_self_intersects(curves).tolist() == [True, True, False]
    assert batch_self_intersects_numpy(curves).tolist() == [True, True, False]
    # Short curves (fewer than 4 chains) take the all-pairs path.
    bow = np.array([[[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]]])
    assert batch_self_intersects(bow).tolist() == [True]
    assert batch_self_intersects(regular_polygon(12)[None]).tolist() == [False]
    assert not shapely.LinearRing(loop).is_simple


@pytest.mark.parametrize("seed,sigma,k", [(4, 1.0, 8), (5, 4.0, 8), (6, 5.0, 8), (7, 3.0, 16)])
def test_batch_bottleneck_matches_brute_force(seed, sigma, k):
    curves = _random_curves(seed, 120, sigma, k)
    thr = 7.0 * np.sqrt(np.abs(np.array([shapely.Polygon(c).area for c in curves])) / 300.0)
    got = batch_bottleneck(curves, thr)
    ref = np.array([brute_bottleneck(c, t) for c, t in zip(curves, thr, strict=True)])
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(batch_bottleneck_numpy(curves, thr), ref)
    if sigma >= 3.0:
        assert ref.sum() >= 10 and (~ref).sum() >= 10  # both kinds are present


def test_batch_bottleneck_shapes():
    area = lambda c: abs(shapely.Polygon(c).area)  # noqa: E731
    # The GA's most elongated target, an ellipse of aspect ratio 0.2, is not a bottleneck ...
    e = ellipse(1.0, 0.2, 500)
    assert not batch_bottleneck(e[None], BOTTLENECK_REL * math.sqrt(area(e)))[0]
    # ... a narrow-waisted peanut is, at any size, and a wide one is not.
    for f in (1e-3, 1.0, 1e3):
        narrow, wide = peanut(0.15) * f, peanut(0.8) * f
        out = batch_bottleneck(np.stack([narrow, wide]), BOTTLENECK_REL * np.sqrt([area(narrow), area(wide)]))
        assert out.tolist() == [True, False]
    # Scalar thresholds broadcast.
    assert batch_bottleneck(np.stack([e, e]), 1e-9).tolist() == [False, False]
