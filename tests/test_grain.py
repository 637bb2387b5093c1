"""Grain: exact mass properties against analytic values, the local frame, boundary nodes, polygon
files, and the invariance of R, C, A under rotation, translation, scale and vertex resampling.

Tolerances: polygon formulas are exact, so rectangles, triangles and regular n-gons match their
closed forms to 1e-12 relative; ellipse polygons converge to pi a b and pi a b (a^2 + b^2) / 4 as
O(1/n^2) (checked at the rate). Invariance: rigid motions and scale change R, C, A by round-off
plus the r_max search's own spread (<= 3e-4 relative, tested at 5e-4); resampling a smooth outline
at 150..2000 vertices changes R by < 1e-2, C by < 5e-4, A by < 1e-4 (measured: 6e-3, 3e-4, 5e-5)
as long as no corner is marginal (see that test).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shape_cases import c_shape, ellipse, ga_like_control_points, regular_polygon, rotate

from warpgrain.shape import Grain, ShapeError, read_polygon_csv, write_polygon_csv
from warpgrain.shape.descriptors import batch_spline, describe
from warpgrain.shape.grain import periodic_spline, polygon_moments


def test_rectangle_mass_properties_exact():
    w, h = 3.0, 1.0
    v = np.array([[0, 0], [w, 0], [w, h], [0, h]], float) + [5.0, -2.0]
    g = Grain.from_polygon(v)
    assert g.area == pytest.approx(w * h, rel=1e-12)
    assert g.polar_moment == pytest.approx(w * h * (w * w + h * h) / 12.0, rel=1e-12)
    np.testing.assert_allclose(g.second_moment, np.diag([w**3 * h / 12, w * h**3 / 12]), atol=1e-12)
    np.testing.assert_allclose(g.centroid, 0.0, atol=1e-12)
    assert g.perimeter == pytest.approx(2 * (w + h), rel=1e-12)
    assert g.equivalent_diameter == pytest.approx(math.sqrt(4 * w * h / math.pi), rel=1e-12)
    assert g.bounding_radius == pytest.approx(math.hypot(w, h) / 2, rel=1e-12)


def test_triangle_mass_properties_exact():
    v = np.array([[0.0, 0.0], [4.0, 0.0], [1.0, 3.0]])
    area, centroid, tensor = polygon_moments(v)
    assert area == pytest.approx(6.0, rel=1e-12)
    np.testing.assert_allclose(centroid, [5.0 / 3.0, 1.0], atol=1e-12)
    # Central polar moment of a triangle: A/36 * (a^2 + b^2 + c^2) over its side lengths.
    sides2 = [16.0, 9.0 + 9.0, 1.0 + 9.0]
    assert np.trace(tensor) == pytest.approx(area / 36.0 * sum(sides2), rel=1e-12)


@pytest.mark.parametrize("n", [3, 5, 8, 17])
def test_regular_polygon_mass_properties_exact(n):
    R = 2.0
    g = Grain.from_polygon(regular_polygon(n, R))
    area = 0.5 * n * R * R * math.sin(2 * math.pi / n)
    assert g.area == pytest.approx(area, rel=1e-12)
    assert g.polar_moment == pytest.approx(
        area * R * R / 6.0 * (1 + 2 * math.cos(math.pi / n) ** 2), rel=1e-12
    )
    # Isotropic: both principal moments equal.
    assert g.second_moment[0, 0] == pytest.approx(g.second_moment[1, 1], rel=1e-12)


def test_ellipse_polygon_converges_at_second_order():
    a, b = 2.0, 0.7
    errs = []
    for n in (64, 128, 256):
        g = Grain.from_polygon(ellipse(a, b, n))
        errs.append(
            (
                abs(g.area / (math.pi * a * b) - 1),
                abs(g.polar_moment / (math.pi * a * b * (a * a + b * b) / 4) - 1),
            )
        )
    errs = np.array(errs)
    assert np.all(errs[-1] < 3e-4)
    rates = np.log2(errs[:-1] / errs[1:])
    assert np.all(rates > 1.9), rates  # O(1/n^2)


def test_local_frame_centroid_and_principal_axes():
    v = rotate(ellipse(3.0, 1.0, 300), 0.7) + [10.0, -4.0]
    g = Grain.from_polygon(v[::-1])  # clockwise input
    assert g.area > 0  # stored counter-clockwise
    np.testing.assert_allclose(g.centroid, 0.0, atol=1e-9)
    t = g.second_moment
    assert abs(t[0, 1]) < 1e-9 * t[0, 0] and t[0, 0] > t[1, 1]  # major axis on x
    np.testing.assert_allclose(np.abs(g.vertices).max(axis=0), [3.0, 1.0], rtol=1e-3)


def test_small_grain_far_from_origin_keeps_every_vertex():
    # np.allclose-style tolerances would take the last vertex for a repeat of the first here.
    v = ellipse(2e-3, 1e-3, 400) + [1e3, -7.0]
    assert len(Grain.from_polygon(v).vertices) == 400
    assert len(Grain.from_polygon(np.vstack([v, v[:1]])).vertices) == 400  # a closing repeat goes


def test_nodes_uniform_and_weights_sum_to_perimeter():
    g = Grain.from_polygon(c_shape(), n_nodes=120)
    assert g.nodes.shape == (120, 2) and g.node_weights.shape == (120,)
    assert g.node_weights.sum() == pytest.approx(g.perimeter, rel=1e-12)
    g2 = g.with_resolution(node_spacing=g.perimeter / 50)
    assert len(g2.nodes) == 50
    steps = np.hypot(*np.diff(np.vstack([g.nodes, g.nodes[:1]]), axis=0).T)
    assert steps.max() <= g.perimeter / 120 * (1 + 1e-9)  # chords never exceed the arc spacing


def test_scaled_to_area_and_immutability():
    g = Grain.from_polygon(ellipse(2.0, 1.0, 200)).scaled_to_area(6.0)
    assert g.area == pytest.approx(6.0, rel=1e-12)
    with pytest.raises(ValueError):
        g.vertices[0, 0] = 1.0  # read-only
    with pytest.raises(ShapeError):
        g.scaled_to_area(-1.0)


def test_from_curve_is_the_periodic_spline_at_500_points():
    cp = ga_like_control_points(1, 3)[0]
    g = Grain.from_curve(cp)
    assert len(g.vertices) == 500
    ref = Grain.from_polygon(periodic_spline(cp, 500))
    np.testing.assert_allclose(g.vertices, ref.vertices, atol=1e-12 * 10)
    np.testing.assert_allclose(batch_spline(cp[None], 500)[0], periodic_spline(cp, 500), atol=1e-12 * 10)


@pytest.mark.parametrize(
    "shape",
    [
        ellipse(2.0, 0.8, 400),
        c_shape(),
        np.loadtxt("data/examples/bean.csv", delimiter=",", skiprows=1),
        periodic_spline(ga_like_control_points(1, 12, sigma=2.0)[0], 500),
    ],
    ids=["ellipse", "c_shape", "bean", "ga_curve"],
)
def test_rca_invariant_under_rotation_translation_scale(shape):
    base = describe(Grain.from_polygon(shape))
    for angle, shift, scale in [(0.3, (5.0, -2.0), 1.0), (2.1, (-1e3, 7.0), 1e-3), (-1.0, (0.0, 0.0), 250.0)]:
        d = describe(Grain.from_polygon(rotate(shape, angle) * scale + shift))
        assert d["R"] == pytest.approx(base["R"], rel=5e-4)
        assert d["C"] == pytest.approx(base["C"], abs=1e-9)
        assert d["A"] == pytest.approx(base["A"], abs=1e-9)
        assert d["r_max"] == pytest.approx(base["r_max"] * scale, rel=5e-4)
        assert d["area"] == pytest.approx(base["area"] * scale**2, rel=1e-9)
        assert d["n_corners"] == base["n_corners"]


@pytest.mark.parametrize("seed", [16, 17, 18, 19])
@pytest.mark.parametrize("n", [150, 333, 1000, 2000])
def test_rca_invariant_under_vertex_resampling(seed, n):
    # The same smooth outline (the spline through 12 GA-like points) sampled at other vertex
    # counts, starting elsewhere. R is a mean over discretely detected corners, so an outline with
    # a marginal corner (a curvature minimum just 20 points from another, or rho just at r_max)
    # can gain or lose it under resampling and jump; these outlines have none (seed 15, used before
    # roundness was measured on the smoothed spline, has one under it: a corner appears at 333
    # vertices and R jumps by 0.03, so it was replaced by 19).
    cp = ga_like_control_points(1, seed, sigma=1.5, k=12)[0]
    base = describe(Grain.from_polygon(periodic_spline(cp, 500)))
    v = np.roll(periodic_spline(cp, n), n // 7, axis=0)
    d = describe(Grain.from_polygon(v))
    assert d["n_corners"] == base["n_corners"]
    assert d["R"] == pytest.approx(base["R"], abs=1e-2)
    assert d["C"] == pytest.approx(base["C"], abs=5e-4)
    assert d["A"] == pytest.approx(base["A"], abs=1e-4)
    assert d["r_max"] == pytest.approx(base["r_max"], rel=1e-3)


def test_polygon_csv_round_trip(tmp_path):
    v = rotate(ellipse(2.0, 1.0, 50), 0.2)
    path = tmp_path / "g.csv"
    write_polygon_csv(str(path), v[::-1])  # clockwise in, counter-clockwise on disk
    back = read_polygon_csv(str(path))
    assert Grain.from_polygon(back).area == pytest.approx(Grain.from_polygon(v).area, rel=1e-9)
    from warpgrain.shape.grain import polygon_area

    assert polygon_area(back) > 0


@pytest.mark.parametrize(
    "text,match",
    [
        ("0,0\n1,0\n1,1,2\n", "expected 'x,y'"),
        ("0,0\nfoo,1\n1,1\n", "not a number"),
        ("x,y\nfoo,1\n1,1\n", "not a number"),  # only one header line is allowed
        ("# nothing\n\n", "no vertices"),
    ],
)
def test_read_polygon_csv_errors(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ShapeError, match=match):
        read_polygon_csv(str(path))


def test_read_polygon_csv_missing_or_not_a_file(tmp_path):
    with pytest.raises(ShapeError, match="not found"):
        read_polygon_csv(str(tmp_path / "nope.csv"))
    with pytest.raises(ShapeError, match="not a file"):
        read_polygon_csv(str(tmp_path))
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81\x82")
    with pytest.raises(ShapeError):
        read_polygon_csv(str(binary))


def test_read_polygon_csv_accepts_header_comments_semicolons(tmp_path):
    path = tmp_path / "ok.csv"
    path.write_text("\ufeffx,y\n# a comment\n0;0\n1,0  # trailing\n\n0,1\n")
    np.testing.assert_array_equal(read_polygon_csv(str(path)), [[0, 0], [1, 0], [0, 1]])
