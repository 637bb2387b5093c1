"""Shapes with known answers, shared by the shape tests (not a test module itself)."""

from __future__ import annotations

import numpy as np


def ellipse(a: float, b: float, n: int = 1000, phase: float = 0.0) -> np.ndarray:
    """(n, 2) vertices of an ellipse with semi-axes a (x) and b (y), uniform in the parametric
    angle, counter-clockwise. As an affine image of a regular n-gon, its second-moment tensor is
    exactly diag(a^2, b^2) * const, so A = b/a to round-off."""
    t = phase + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.stack([a * np.cos(t), b * np.sin(t)], axis=1)


def disk(r: float = 1.0, n: int = 1000) -> np.ndarray:
    """(n, 2) regular n-gon inscribed in the circle of radius r."""
    return ellipse(r, r, n)


def regular_polygon(n: int, circumradius: float = 1.0) -> np.ndarray:
    """(n, 2) regular n-gon, counter-clockwise, a vertex on +x. Inradius = R cos(pi/n)."""
    t = np.arange(n) * 2.0 * np.pi / n
    return circumradius * np.stack([np.cos(t), np.sin(t)], axis=1)


def rounded_rectangle(a: float, b: float, rc: float, n_arc: int = 32) -> np.ndarray:
    """Rectangle [-a, a] x [-b, b] with corners rounded to radius rc (quarter arcs of n_arc
    segments); straight sides are single edges. Counter-clockwise."""
    centres = [(a - rc, b - rc), (-a + rc, b - rc), (-a + rc, -b + rc), (a - rc, -b + rc)]
    pts = []
    for k, (cx, cy) in enumerate(centres):
        t = k * np.pi / 2 + np.linspace(0.0, np.pi / 2, n_arc + 1)
        pts.append(np.stack([cx + rc * np.cos(t), cy + rc * np.sin(t)], axis=1))
    return np.concatenate(pts)


def rounded_regular_polygon(n: int, apothem: float, rc: float, n_arc: int = 24) -> np.ndarray:
    """Regular n-gon with inradius ``apothem`` whose corners are arcs of radius rc (tangent to the
    sides). Counter-clockwise."""
    pts = []
    for k in range(n):
        mid = 2.0 * np.pi * (k + 0.5) / n  # direction of corner k
        centre = (apothem - rc) / np.cos(np.pi / n) * np.array([np.cos(mid), np.sin(mid)])
        t = mid + np.linspace(-np.pi / n, np.pi / n, n_arc + 1)
        pts.append(centre + rc * np.stack([np.cos(t), np.sin(t)], axis=1))
    return np.concatenate(pts)


def star(n: int, r_out: float, r_in: float) -> np.ndarray:
    """Star polygon alternating radii r_out and r_in (2n vertices). Its hull is the regular n-gon
    of the tips when r_in <= r_out cos(pi/n)."""
    t = np.arange(2 * n) * np.pi / n
    r = np.where(np.arange(2 * n) % 2 == 0, r_out, r_in)
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1)


def notched_square(side: float = 2.0, notch_w: float = 0.6, notch_d: float = 0.8) -> np.ndarray:
    """Square [0, side]^2 with a rectangular notch (width notch_w, depth notch_d) cut into the
    middle of its top side. Hull = the square, so C = 1 - notch_w notch_d / side^2."""
    s, w, d = side, notch_w, notch_d
    x0, x1 = (s - w) / 2, (s + w) / 2
    return np.array([[0, 0], [s, 0], [s, s], [x1, s], [x1, s - d], [x0, s - d], [x0, s], [0, s]], float)


def c_shape(rc: float = 1.0, w: float = 0.6, half_open: float = np.pi / 4, n: int = 400) -> np.ndarray:
    """A 'C': annular sector of centre-line radius rc and width w, open by +-half_open about +x,
    with semicircular end caps. Counter-clockwise."""
    ro, ri = rc + w / 2, rc - w / 2
    a0, a1 = half_open, 2 * np.pi - half_open
    lengths = np.array([ro * (a1 - a0), np.pi * w / 2, ri * (a1 - a0), np.pi * w / 2])
    k = np.maximum(8, np.round(n * lengths / lengths.sum()).astype(int))

    def arc(c: np.ndarray, r: float, t0: float, t1: float, m: int) -> np.ndarray:
        t = np.linspace(t0, t1, m, endpoint=False)
        return np.stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)], axis=1)

    e1 = rc * np.array([np.cos(a1), np.sin(a1)])
    e0 = rc * np.array([np.cos(a0), np.sin(a0)])
    return np.concatenate(
        [
            arc(np.zeros(2), ro, a0, a1, k[0]),
            arc(e1, w / 2, a1, a1 + np.pi, k[1]),
            arc(np.zeros(2), ri, a1, a0, k[2]),
            arc(e0, w / 2, a0 + np.pi, a0 + 2 * np.pi, k[3]),
        ]
    )


def ga_like_control_points(n_shapes: int, seed: int, sigma: float = 1.5, k: int = 8) -> np.ndarray:
    """(n_shapes, k, 2) control points like the GA's: k points on a circle of radius 10 (area ~300),
    radii and angles perturbed (sigma in length units, 0.05 rad)."""
    rng = np.random.default_rng(seed)
    th = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False) + rng.normal(0.0, 0.05, (n_shapes, k))
    r = np.maximum(10.0 + rng.normal(0.0, sigma, (n_shapes, k)), 1.0)
    return np.stack([r * np.cos(th), r * np.sin(th)], axis=2)


def rotate(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return v @ np.array([[c, -s], [s, c]]).T
