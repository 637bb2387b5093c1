"""Level sets against analytic signed distances, at several grid spacings.

The grid stores the exact signed distance of the polygon at its nodes, so what is left is the
error of bilinear interpolation of a smooth function: O(h^2) for the value (|error| <= h^2/8 *
max|D^2 phi|), O(h) for the gradient of the interpolant. Both are measured away from the medial
axis, where phi is smooth: a disk (phi = |x| - r, singular only at the centre) and an ellipse
(singular on its medial axis, the segment |x| <= (a^2 - b^2)/a of the major axis; the exact
distance is computed by bisection on the closest-point equation). Measured orders: value 2.0,
gradient 1.0; asserted: value order in [1.8, 2.3] and every halving of h cuts the error by > 3;
gradient order >= 0.8, | |grad phi| - 1 | <= 0.6 h / r_min.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shape_cases import disk, ellipse

from warpgrain.shape.levelset import build_levelset, polygon_signed_distance

SPACINGS = np.array([0.2, 0.1, 0.05, 0.025])


def ellipse_signed_distance(a: float, b: float, pts: np.ndarray) -> np.ndarray:
    """Exact signed distance to the ellipse x^2/a^2 + y^2/b^2 = 1 (a >= b), by bisection.

    The closest point of p = (x0, y0) (first quadrant by symmetry) is (a^2 x0 / (t + a^2),
    b^2 y0 / (t + b^2)) for the largest root t > -b^2 of F(t) = (a x0/(t + a^2))^2 + (b y0/(t +
    b^2))^2 - 1, which is decreasing there (Eberly, 'Distance from a point to an ellipse')."""
    x0, y0 = np.abs(pts[:, 0]), np.maximum(np.abs(pts[:, 1]), 1e-300)
    lo = np.full(len(pts), -b * b + 1e-15)
    hi = np.full(len(pts), np.hypot(a * x0, b * y0))  # f(hi) <= 0

    def f(t: np.ndarray) -> np.ndarray:
        return (a * x0 / (t + a * a)) ** 2 + (b * y0 / (t + b * b)) ** 2 - 1.0

    for _ in range(200):
        mid = 0.5 * (lo + hi)
        pos = f(mid) > 0
        lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
    t = 0.5 * (lo + hi)
    cx, cy = a * a * x0 / (t + a * a), b * b * y0 / (t + b * b)
    d = np.hypot(x0 - cx, y0 - cy)
    inside = (x0 / a) ** 2 + (y0 / b) ** 2 < 1.0
    return np.where(inside, -d, d)


def _orders(errors: np.ndarray) -> np.ndarray:
    return np.log2(errors[:-1] / errors[1:])


def _study(vertices, exact, keep, rng, pad=0.6):
    lo, hi = vertices.min(axis=0) - pad / 2, vertices.max(axis=0) + pad / 2
    pts = rng.uniform(lo, hi, size=(40000, 2))
    phi = exact(pts)
    pts, phi = pts[keep(pts, phi)], phi[keep(pts, phi)]
    val, grad = [], []
    for h in SPACINGS:
        ls = build_levelset(vertices, float(h), pad)
        val.append(np.abs(ls.sample(pts) - phi).max())
        grad.append(np.abs(np.linalg.norm(ls.gradient(pts), axis=1) - 1.0).max())
    return np.array(val), np.array(grad), len(pts)


def test_disk_value_second_order_gradient_unit_length():
    r = 1.0
    rng = np.random.default_rng(1)
    v = disk(r, 2048)  # the polygon departs from the circle by r pi^2 / (2 n^2) = 1.2e-6
    val, grad, n = _study(
        v,
        lambda p: np.hypot(p[:, 0], p[:, 1]) - r,
        lambda p, phi: (phi > -0.6 * r) & (phi < 0.5 * r),  # |x| >= 0.4 r: away from the centre
        rng,
    )
    assert n > 10000
    orders = _orders(val)
    assert np.all(val[:-1] / val[1:] > 3.0), val
    assert 1.8 <= np.polyfit(np.log(SPACINGS), np.log(val), 1)[0] <= 2.3, orders
    assert val[-1] < 1e-3 * r
    assert np.all(grad <= 0.6 * SPACINGS / (0.4 * r)), grad
    assert np.polyfit(np.log(SPACINGS), np.log(grad), 1)[0] >= 0.8


def test_ellipse_value_second_order_gradient_unit_length():
    a, b = 2.0, 1.0
    rng = np.random.default_rng(2)
    v = ellipse(a, b, 2048)
    focal = (a * a - b * b) / a  # medial axis: |x| <= focal on y = 0

    def keep(p, phi):
        # Inside, stay shallower than 0.3 (the tips' curvature radius is b^2/a = 0.5, where the
        # inner level sets become singular) and 0.15 away from the medial axis.
        dist_axis = np.hypot(np.maximum(np.abs(p[:, 0]) - focal, 0.0), p[:, 1])
        return (phi > -0.3) & (phi < 0.5) & (dist_axis > 0.15)

    val, grad, n = _study(v, lambda p: ellipse_signed_distance(a, b, p), keep, rng)
    assert n > 10000
    assert np.all(val[:-1] / val[1:] > 3.0), val
    assert 1.8 <= np.polyfit(np.log(SPACINGS), np.log(val), 1)[0] <= 2.3, _orders(val)
    assert np.all(grad <= 0.6 * SPACINGS / 0.2), grad  # smallest radius of curvature in the band: 0.2
    assert np.polyfit(np.log(SPACINGS), np.log(grad), 1)[0] >= 0.8


def test_exact_distance_check_of_the_reference():
    # The bisection reference against shapely on a fine polygon of the same ellipse.
    rng = np.random.default_rng(3)
    pts = rng.uniform([-3, -2], [3, 2], size=(300, 2))
    ref = ellipse_signed_distance(2.0, 1.0, pts)
    ring = shapely.LinearRing(ellipse(2.0, 1.0, 20000))
    d = shapely.distance(ring, shapely.points(pts))
    np.testing.assert_allclose(np.abs(ref), d, atol=2e-8)


def test_polygon_signed_distance_is_exact():
    rng = np.random.default_rng(4)
    v = np.array([[0, 0], [3, 0], [3, 2], [1.5, 0.8], [0, 2]], float)  # non-convex
    pts = rng.uniform(-1, 4, size=(2000, 2))
    poly = shapely.Polygon(v)
    d = shapely.distance(poly.exterior, shapely.points(pts))
    inside = shapely.contains(poly, shapely.points(pts))
    np.testing.assert_allclose(polygon_signed_distance(v, pts), np.where(inside, -d, d), atol=1e-12)


def test_sample_and_gradient_conventions():
    v = disk(1.0, 256)
    ls = build_levelset(v, 0.1, 0.3)
    ny, nx = ls.shape
    # values[j, i] is phi at origin + (i h, j h)
    j, i = 7, 11
    p = ls.origin + np.array([i * ls.spacing, j * ls.spacing])
    assert ls.sample(p[None])[0] == pytest.approx(ls.values[j, i], abs=1e-14)
    # The gradient is the derivative of the bilinear interpolant (central difference inside a cell).
    q = np.array([[0.33, -0.41]])
    e = 1e-6
    fd = [
        (ls.sample(q + [e, 0]) - ls.sample(q - [e, 0]))[0] / (2 * e),
        (ls.sample(q + [0, e]) - ls.sample(q - [0, e]))[0] / (2 * e),
    ]
    np.testing.assert_allclose(ls.gradient(q)[0], fd, atol=1e-6)
    # Off the grid: still positive, growing with the distance.
    far = ls.sample(np.array([[10.0, 0.0], [20.0, 0.0]]))
    assert 0 < far[0] < far[1]
    assert ls.values.min() < -0.9 and ls.values[0, 0] > 0
    with pytest.raises(ValueError):
        build_levelset(v, 0.0, 0.1)
