"""FROZEN REFERENCE, not production code: warpgrain/shape/descriptors.py as of commit 064ca0c (with
the batched self-intersection and bottleneck wrappers of warpgrain/shape/validity.py and the cost
of warpgrain/clone/ga.py at the end), before the GA-speed work of issue 15.

tests/test_descriptors_fast.py computes R, C, A (and the GA's cost terms) with this code and with
the production code and requires the same numbers. The only changes from the originals: this
docstring, the kernels come from the frozen `_reference_kernels`, and the appended functions at the
end (copied unchanged in substance). Do not change it otherwise (a change would move the reference).

Original docstring follows.

Shape descriptors of a grain: roundness R, convexity C, aspect ratio A (DESIGN.md definitions).

- C = area / convex-hull area.
- A = sqrt(lambda_min / lambda_max) of the area second-moment tensor (b/a for an ellipse).
- R: a periodic cubic spline through the boundary is smoothed (below) and 500 points are taken on
  the smoothed curve, at uniform arc length, with the radius of curvature rho = 1/|kappa| at each; a
  corner is a point whose rho is the minimum over the 20 points ahead and behind (ties count) and
  below r_max, the radius of the largest inscribed circle of the grain itself (not of the smoothed
  curve); R = mean(rho_corner) / r_max, and R = 1 for a shape without corners (a disk).

Smoothing (DESIGN.md: "the spline is then smoothed", the paper Sect. 2.1). What: the spline is
sampled at M = 500 points of uniform arc length and the closed curve z = x + iy is low-pass filtered
in arc length with a Gaussian of width sigma, then rescaled about its centroid so that a circle is
left exactly as it was (in Fourier terms harmonic n is multiplied by exp(-sigma^2 w0^2 (n^2 - 1) / 2),
w0 = 2 pi / perimeter, and harmonics 0 and +-1 are untouched); rho comes from spectral derivatives of
the filtered series, so it is the exact curvature of the smoothed curve at the 500 points. How
strong: per curve, sigma is the widest width whose RMS displacement of the boundary stays within
``SMOOTH_BUDGET`` = 5e-4 sqrt(area), clipped to [perimeter / 500, perimeter / (8 pi)] (the upper end
is d/8 on a disk, the coarse end of the paper's "about d/10"). Why this and not a fixed width: the
ripples an interpolating spline puts between 8 control points (+-4% in curvature on a circle, R =
0.948 unsmoothed) are at the control-point scale P/8, and so are the GA's real corners, and an
ellipse of b/a = 0.3 has tips of radius 0.08 d, finer than d/10: a fixed linear filter that removes
the ripples (it needs sigma ~ P/30) rounds real corners and ellipse tips by the same factor. The
ripples, though, move the boundary by 1e-3 of the radius while corners and tips are large
displacements; a displacement budget removes the first and barely touches the second. Measured
(tests/test_descriptors.py): 8-point interpolating splines of circles R >= 0.98 (sigma at its cap);
1000-vertex ellipses R - b/a = +0.017 at b/a = 0.2, +0.011 at 0.3, +0.003 at 0.9; regular n-gons
R = 0.01 (triangle) to 0.06 (octagon); the disk R = 1 exactly. The lower clip keeps the spectral
derivatives clean on sharp polygons (a square spends its whole budget at once).

Curvature sign: rho is 1/|kappa|, so sharp concave bends count as corners as well as convex ones.
This is what the authors' cloning code does (``abs(1/curvature)`` in GE.py) and it is what the GA
needs: the sharp-corner penalty must also catch a crease folded inwards. On convex shapes it makes
no difference.

Two entry points share one implementation:

- `batch_descriptors` takes B closed curves of M points each (the GA's 500 spline samples per
  individual) and treats those points as the boundary: the spline through them (periodic,
  chord-length cubic, as the authors' code re-fits a spline to its samples) is what gets smoothed
  and what r_max is measured on. It is vectorised over B.
- `describe` turns an arbitrary polygon into such 500 points first (`boundary_points`) and then calls
  the same code, so on a curve of 500 evenly spaced points (the GA's curve, ``Grain.from_curve(cp,
  n_samples=500)``) both give the same numbers to round-off (tested to 1e-9).

How a polygon becomes the spline (`boundary_points`). A polygon file may be a true polygon (a
4-vertex square: a spline through its vertices alone would turn it into a disk) or a sample of a
smooth outline (a 400-vertex ellipse, a GA grain resampled at 50 points). A polygon with fewer than
``SAMPLED_MIN_VERTICES`` = 32 vertices has straight edges; one with more is a sample, except along
edges longer than ``LONG_EDGE`` = 3 times its median edge (the straight sides of a rounded rectangle).
The spline starts through the vertices, and a straight edge gets a knot at its midpoint when the
spline leaves it by more than ``SPLINE_TOLERANCE * sqrt(area)``, and any edge when it is more than
``GRADING`` times as long as a neighbouring edge (so that knot spacing changes gently), repeatedly,
until neither holds; the 500 points are then uniform in that spline's chord-length parameter. A
square stays a square whose corners are rounded below the 500-point resolution, and a polygon that
already has exactly 500 evenly spaced vertices (largest edge at most twice the mean: the GA's curve)
is taken as the 500 points themselves. (Before the smoothing existed, every edge the spline left was
straightened, so a 50-point sample of a smooth grain had a polygon corner at every vertex of high
curvature and R fell by up to 0.24; the sample reading keeps R within 0.03 of the 1000-point value.)
For `describe`, C and A are those of the polygon itself and r_max is the distance from the inscribed
centre found on the 500 points to the polygon itself.

Where curvature jumps (a straight side meeting a circular arc), a C2 cubic interpolant overshoots the
jump by ~12%, and the smoothing takes part of that back: a rounded rectangle's R comes out 0.88-1.0
times corner radius / half side, depending on how its arcs are sampled.

r_max is the radius of the largest circle inside the polygon of the points, found with shrinking
balls: the largest circle tangent at a boundary point p with inward normal n that contains no point
p_j has curvature max_j 2 n.(p_j - p) / |p_j - p|^2, and r_max is the largest such radius over the
boundary. A coarse pass (every M/50-th tangent point against every M/125-th point) scores each gap
between coarse tangent points, including the narrow peak where the binding point jumps (a circle
touching three places); the four best gaps are searched with tangent points moving along the spline
(steps of 1 sample against the coarse points, then 2/5, 2/25 and 1/50 samples against
full-resolution windows about the binding points), and the radius is the exact distance from the
centre found to the polygon, so it is a true inscribed circle. Measured against
shapely.maximum_inscribed_circle on thousands of random GA-like curves: never more than 1e-3 below
it, typically 1e-4 (see tests/test_descriptors.py).

Speed. The GA costs 50 curves of 500 points per generation. The all-pairs inner loops (shrinking-ball
curvatures, centre-to-polygon distances, convex hulls) run as compiled NVIDIA Warp CPU kernels
(`warpgrain.shape._kernels`; one thread, compiled once into Warp's kernel cache); everything else is
vectorised numpy over the batch, with no Python loop over individuals. `batch_hull_area_numpy` keeps
a pure-numpy hull as the reference the tests compare the kernel with.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack
from scipy.ndimage import minimum_filter1d

from warpgrain.shape.grain import Grain, ShapeError, _check_vertices, polygon_area

N_POINTS = 500
"""Points on the spline at which curvature is measured (DESIGN.md)."""
CORNER_WINDOW = 20
"""A corner is a curvature-radius minimum over this many points ahead and behind (DESIGN.md)."""
SHARP_RATIO = 0.08
"""Corners with rho / r_max below this are 'sharp' (the GA's penalty, paper eq. 4)."""
SPLINE_TOLERANCE = 2.0e-3
"""Largest departure of the spline from a polygon edge, relative to sqrt(area), before knots are
inserted on that edge (see the module docstring). A regular n-gon's spline departs by about
2.8 / n^2, so polygons with more than ~40 vertices on a circle count as smooth curves."""
GRADING = 2.0
"""Knot refinement also halves an edge longer than this times a neighbouring edge."""
SAMPLED_MIN_VERTICES = 32
"""A polygon with at least this many vertices is taken as samples of a smooth outline (the spline
runs through its vertices), except along its long edges; one with fewer has straight edges."""
LONG_EDGE = 3.0
"""An edge longer than this times the polygon's median edge is a straight side."""
SMOOTH_BUDGET = 5.0e-4
"""Smoothing budget: the largest RMS distance the smoothing may move the boundary, relative to
sqrt(area) (module docstring, "Smoothing")."""
SMOOTH_SIGMA_MIN = 1.0
"""Narrowest smoothing Gaussian, in spacings of the 500 points (perimeter / 500)."""
SMOOTH_SIGMA_MAX = 1.0 / (8.0 * np.pi)
"""Widest smoothing Gaussian as a fraction of the perimeter: perimeter / (10 pi), which is d/10 on a
disk (the paper's scale; see the module docstring)."""
EVEN_SPACING = 2.0
"""A polygon with exactly N_POINTS vertices whose largest edge is at most this times the mean is
taken as the N_POINTS points as it is."""

HULL_DIRECTIONS = 32
"""Directions whose extreme points seed the batched convex hull (more: fewer rounds, more setup)."""

DESCRIPTOR_KEYS = ("R", "C", "A", "area", "r_max", "n_corners")
"""The keys `describe` returns first, in this order (the CLI contract)."""


# =============================================================================== batched spline
def _spline_system(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The periodic C2 cubic spline through closed curves ``points`` (B, K, 2), parametrised by
    cumulative chord length.

    Returns ``delta`` (B, K, 2) = p_{i+1} - p_i, chord lengths ``h`` (B, K) and the second derivatives
    ``m`` (B, K, 2) at the knots. The B cyclic tridiagonal systems are solved as ONE tridiagonal
    system of size B*K (LAPACK gtsv, blocks decoupled) plus a Sherman-Morrison correction per block
    for the two periodic corner entries.
    """
    B, K, _ = points.shape
    if K < 3:
        raise ShapeError(f"a closed spline needs at least 3 points per curve, got {K}")
    delta = np.roll(points, -1, axis=1) - points
    h = np.hypot(delta[..., 0], delta[..., 1])
    # Coincident consecutive points would divide by zero; a tiny chord keeps the solve finite (the
    # curve just has a cusp there, which the validity checks and the corner count then see).
    floor = 1e-12 * np.maximum(h.mean(axis=1, keepdims=True), np.finfo(float).tiny)
    h = np.maximum(h, floor)
    hp = np.roll(h, 1, axis=1)  # h_{i-1}
    slope = delta / h[..., None]
    rhs = 6.0 * (slope - np.roll(slope, 1, axis=1))
    diag = 2.0 * (hp + h)
    corner = h[:, -1]  # A[0, K-1] = A[K-1, 0] = h_{K-1}
    gamma = -diag[:, 0]
    d_mod = diag.copy()
    d_mod[:, 0] -= gamma
    d_mod[:, -1] -= corner * corner / gamma
    off = h.copy()
    off[:, -1] = 0.0  # decouple consecutive blocks
    off = off.ravel()[:-1]
    u = np.zeros((B, K))
    u[:, 0] = gamma
    u[:, -1] = corner
    b = np.concatenate([rhs, u[..., None]], axis=2).reshape(B * K, 3)
    _, _, _, x, info = lapack.dgtsv(off.copy(), d_mod.ravel(), off.copy(), b)
    if info != 0:
        raise ShapeError("spline system is singular; the curve has coincident points")
    x = x.reshape(B, K, 3)
    y, z = x[..., :2], x[..., 2]
    ratio = corner / gamma
    vy = y[:, 0, :] + ratio[:, None] * y[:, -1, :]
    vz = z[:, 0] + ratio * z[:, -1]
    m = y - z[..., None] * (vy / (1.0 + vz)[:, None])[:, None, :]
    return delta, h, m


def _spline_coefficients(points: np.ndarray, delta: np.ndarray, h: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Per-segment polynomial coefficients (4, 2, B * K): segment i of curve b is
    c0 + c1 u + c2 u^2 + c3 u^3 for u in [0, h_i], flattened row-major over (b, i). Coordinates
    lead and segments trail, so that evaluation runs numpy's inner loops over long axes."""
    m1 = np.roll(m, -1, axis=1)
    hh = h[..., None]
    slope = delta / hh - hh * (2.0 * m + m1) / 6.0
    coef = np.stack([points, slope, 0.5 * m, (m1 - m) / (6.0 * hh)])  # (4, B, K, 2)
    return np.ascontiguousarray(coef.transpose(0, 3, 1, 2).reshape(4, 2, -1))


def _spline_eval(coef: np.ndarray, K: int, seg: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and first derivative (B, ..., 2) at local parameter ``u`` (B, ...) on segment
    ``seg`` (B, ...) int of the splines whose `_spline_coefficients` are ``coef`` (K knots each)."""
    B = seg.shape[0]
    base = (np.arange(B) * K).reshape((B,) + (1,) * (seg.ndim - 1))
    c0, c1, c2, c3 = coef[:, :, (seg + base).ravel()]  # one gather: 4 x (2, Q)
    uu = u.ravel()
    pos = c0 + uu * (c1 + uu * (c2 + uu * c3))
    d1 = c1 + uu * (2.0 * c2 + 3.0 * uu * c3)
    return np.moveaxis(pos, 0, -1).reshape(seg.shape + (2,)), np.moveaxis(d1, 0, -1).reshape(seg.shape + (2,))


def batch_spline(control_points: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """``n`` points on the periodic interpolating cubic spline through each of B closed control
    polygons, parametrised by cumulative chord length and sampled uniformly in that parameter.

    control_points: (B, K, 2) float, K >= 3, not closed (the last point is not repeated).
    Returns (B, n, 2) float64, the same curve `warpgrain.shape.grain.periodic_spline` draws (to
    round-off), for all B at once.
    """
    cp = np.asarray(control_points, dtype=np.float64)
    if cp.ndim != 3 or cp.shape[2] != 2:
        raise ShapeError(f"control points must be a (B, K, 2) array, got shape {cp.shape}")
    if not np.all(np.isfinite(cp)):
        raise ShapeError("control points contain NaN or infinite values")
    B, K, _ = cp.shape
    delta, h, m = _spline_system(cp)
    t = np.concatenate([np.zeros((B, 1)), np.cumsum(h, axis=1)[:, :-1]], axis=1)  # knot parameters
    total = h.sum(axis=1)
    s = np.arange(int(n))[None, :] * (total / int(n))[:, None]  # as np.linspace(0, T, n, endpoint=False)
    # One searchsorted for all rows: shift row b by b * (2 max T + 1) so the rows do not overlap.
    shift = (np.arange(B) * (2.0 * total.max() + 1.0))[:, None]
    flat = np.searchsorted((t + shift).ravel(), (s + shift).ravel(), side="right") - 1
    seg = np.clip(flat.reshape(B, -1) - np.arange(B)[:, None] * K, 0, K - 1)
    u = s - np.take_along_axis(t, seg, axis=1)
    pos, _ = _spline_eval(_spline_coefficients(cp, delta, h, m), K, seg, u)
    return pos


# =============================================================================== batched geometry
def _moments(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Signed area (B,), central second moments ixx, iyy, ixy (B,) of closed polygons (B, M, 2) whose
    vertices are already centred near the origin; the moments have the sign of the area."""
    x, y = p[..., 0], p[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = ((x + xn) * cross).sum(axis=1) / (6.0 * area)
        cy = ((y + yn) * cross).sum(axis=1) / (6.0 * area)
    ixx = ((x * x + x * xn + xn * xn) * cross).sum(axis=1) / 12.0 - area * cx * cx
    iyy = ((y * y + y * yn + yn * yn) * cross).sum(axis=1) / 12.0 - area * cy * cy
    ixy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum(axis=1) / 24.0 - area * cx * cy
    return area, ixx, iyy, ixy


def _aspect_from_moments(ixx: np.ndarray, iyy: np.ndarray, ixy: np.ndarray) -> np.ndarray:
    """sqrt(lambda_min / lambda_max) of the symmetric 2x2 tensors [[ixx, ixy], [ixy, iyy]]."""
    mean = 0.5 * (ixx + iyy)
    dev = np.hypot(0.5 * (ixx - iyy), ixy)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(np.clip((mean - dev) / (mean + dev), 0.0, 1.0))


def batch_hull_area(points: np.ndarray) -> np.ndarray:
    """Exact convex-hull area (B,) of B point sets (B, M, 2): Andrew's monotone chain per set, in
    one compiled Warp CPU kernel (`warpgrain.shape._kernels`); `batch_hull_area_numpy` is the same
    number in pure numpy."""
    import _reference_kernels as _kernels

    return _kernels.hull_area(np.asarray(points, dtype=np.float64))


def batch_hull_area_numpy(points: np.ndarray) -> np.ndarray:
    """Exact convex-hull area (B,) of B point sets (B, M, 2), vectorised over B in numpy.

    Quickhull on points sorted by angle about their mean (which lies inside the hull). The extreme
    points in ``HULL_DIRECTIONS`` directions are hull vertices; between consecutive ones lie
    intervals of points, kept flat as ``[a, points..., b]`` with a and b hull vertices. In every
    round, each interval's point farthest outside the chord a-b becomes a hull vertex and splits
    it in two; points on the inner side of the chord (inside the triangle it makes with the mean)
    are dropped; an interval with nothing outside its chord is a hull edge and adds its triangle
    with the mean to the area. A round is a few flat array operations over the points still in
    play and a segmented max (``np.maximum.reduceat``), so the few slow intervals of the last
    rounds cost little.
    """
    p = np.asarray(points, dtype=np.float64)
    B, M, _ = p.shape
    q = p - p.mean(axis=1, keepdims=True)
    dirs = np.linspace(0.0, 2.0 * np.pi, HULL_DIRECTIONS, endpoint=False)
    support = q @ np.stack([np.cos(dirs), np.sin(dirs)])  # (B, M, D)
    # Every point on a supporting line is on the hull (ties included); max + == is much cheaper
    # than argmax here.
    seed = (support == support.max(axis=1, keepdims=True)).any(axis=2)
    # Sort by angle, each row rotated to start at a seed; hull vertices first among points at the
    # same angle (so a row never starts inside the hull).
    ang = np.arctan2(q[..., 1], q[..., 0])
    ang0 = np.where(seed, ang, np.inf).min(axis=1, keepdims=True)
    order = np.lexsort((~seed, (ang - ang0) % (2.0 * np.pi)), axis=1)
    q = np.take_along_axis(q, order[..., None], axis=1)
    seed = np.take_along_axis(seed, order, axis=1)
    seed[:, 0] = True
    # Close every row with a copy of its first point and double the seeds inside it, so that the
    # flat array is a run of intervals [seed, points..., seed].
    qx = np.concatenate([q[..., 0], q[:, :1, 0]], axis=1).ravel()
    qy = np.concatenate([q[..., 1], q[:, :1, 1]], axis=1).ravel()
    inner = np.concatenate([seed, np.zeros((B, 1), dtype=bool)], axis=1)
    inner[:, 0] = False
    counts = 1 + inner.ravel()
    x, y = np.repeat(qx, counts), np.repeat(qy, counts)
    row = np.repeat(np.repeat(np.arange(B), M + 1), counts)
    first = np.cumsum(counts) - counts  # position of each original element's first copy
    starts = np.sort(np.concatenate([first[:: M + 1], first[inner.ravel()] + 1]))
    area = np.zeros(B)
    for _ in range(M + 1):
        if len(starts) == 0:
            break
        lengths = np.diff(np.append(starts, len(x)))
        ends = starts + lengths - 1
        ax, ay = np.repeat(x[starts], lengths), np.repeat(y[starts], lengths)
        bx, by = np.repeat(x[ends], lengths), np.repeat(y[ends], lengths)
        out = (x - ax) * (by - ay) - (y - ay) * (bx - ax)  # > 0: right of a->b, i.e. outside
        endpoint = np.zeros(len(x), dtype=bool)
        endpoint[starts] = True
        endpoint[ends] = True
        cand = ~endpoint & (out > 0.0)
        seg_max = np.maximum.reduceat(np.where(cand, out, -1.0), starts)
        done = seg_max <= 0.0
        if done.any():
            s0, e0 = starts[done], ends[done]
            area += np.bincount(row[s0], weights=x[s0] * y[e0] - x[e0] * y[s0], minlength=B)
        far = cand & (out == np.repeat(seg_max, lengths))
        keep = np.repeat(~done, lengths) & (endpoint | cand)
        counts = keep.astype(np.int64) + far
        pos = np.cumsum(counts) - counts
        starts = np.sort(np.concatenate([pos[starts[~done]], pos[far] + 1]))
        x, y, row = np.repeat(x, counts), np.repeat(y, counts), np.repeat(row, counts)
    return 0.5 * area


def _point_segment_distance(
    c: np.ndarray, p: np.ndarray, skip: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Distance (B, C) from centres ``c`` (B, C, 2) to the closed polygons ``p`` (B, M, 2), and the
    index (B, C) of the nearest edge (edge k joins points k and k + 1). Where ``skip`` (B, C, M)
    bool is given, the nearest edge is chosen among the others (the distance is over all edges)."""
    ax, ay = p[:, None, :, 0], p[:, None, :, 1]
    ex = np.roll(p[..., 0], -1, axis=1)[:, None, :] - ax
    ey = np.roll(p[..., 1], -1, axis=1)[:, None, :] - ay
    cx, cy = c[..., 0][..., None] - ax, c[..., 1][..., None] - ay
    len2 = np.maximum(ex * ex + ey * ey, np.finfo(float).tiny)
    t = np.clip((cx * ex + cy * ey) / len2, 0.0, 1.0)
    dx, dy = cx - t * ex, cy - t * ey
    d2 = dx * dx + dy * dy
    dist = np.sqrt(d2.min(axis=2))
    k = np.argmin(d2 if skip is None else np.where(skip, np.inf, d2), axis=2)
    return dist, k


def _inside(c: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test (B, C) bool of centres ``c`` (B, C, 2) in polygons (B, M, 2)."""
    ax, ay = p[:, None, :, 0], p[:, None, :, 1]
    bx, by = np.roll(p[..., 0], -1, axis=1)[:, None, :], np.roll(p[..., 1], -1, axis=1)[:, None, :]
    px, py = c[..., 0][..., None], c[..., 1][..., None]
    straddle = (ay > py) != (by > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = ax + (py - ay) * (bx - ax) / (by - ay)
    return (np.count_nonzero(straddle & (px < xc), axis=2) % 2) == 1


class _Spline:
    """The periodic chord-length cubic spline through closed curves (B, M, 2), evaluable at
    fractional sample indices (index k + f is the parameter t_k + f h_k)."""

    def __init__(self, points: np.ndarray) -> None:
        self.p = points
        self.delta, self.h, self.m = _spline_system(points)
        self.coef = _spline_coefficients(points, self.delta, self.h, self.m)

    def knot_derivatives(self) -> tuple[np.ndarray, np.ndarray]:
        """First and second derivatives (B, M, 2) of the spline at its knots (the points)."""
        m1 = np.roll(self.m, -1, axis=1)
        d1 = self.delta / self.h[..., None] - self.h[..., None] * (2.0 * self.m + m1) / 6.0
        return d1, self.m

    def at(self, s: np.ndarray, orient: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Point and inward unit normal (B, ..., 2) at fractional indices ``s`` (B, ...); ``orient``
        (B,) is +1 for counter-clockwise curves, -1 for clockwise ones."""
        B, M = self.p.shape[:2]
        shape = s.shape
        s2 = s.reshape(B, -1)
        k = np.floor(s2)
        f = s2 - k
        k = k.astype(np.int64) % M
        u = f * self.h.ravel()[(k + (np.arange(B) * M)[:, None]).ravel()].reshape(k.shape)
        pos, d1 = _spline_eval(self.coef, M, k, u)
        d1 = d1 / np.linalg.norm(d1, axis=-1, keepdims=True)
        nrm = orient[:, None, None] * np.stack([-d1[..., 1], d1[..., 0]], axis=-1)
        return pos.reshape(shape + (2,)), nrm.reshape(shape + (2,))


def _ball_curvature_matrix(pi: np.ndarray, ni: np.ndarray, pj: np.ndarray, tol2: np.ndarray) -> np.ndarray:
    """Inverse shrinking-ball radii (B, Q, J) for tangent points pi with inward normals ni (B, Q, 2)
    and constraint points pj (B, J, 2): (2 n.d - tol) / |d|^2 with d = pj - pi, the curvature of
    the circle tangent at pi through pj. Non-positive where pj is behind the tangent line (no
    constraint). Written with matrix products, |d|^2 = |pi|^2 + |pj|^2 - 2 pi.pj (on centred
    curves float64 keeps the cancellation at ~1e-12 relative). ``tol2`` (B,), the square of a length
    ~1e-10 of the size, keeps the tangent point itself (0/0 up to round-off) from counting.
    Inverse radii, rather than radii, so that no inf is ever produced (numpy's inf/NaN paths are
    several times slower)."""
    pjt = np.swapaxes(pj, 1, 2)
    num = (np.einsum("bqk,bqk->bq", pi, pi)[..., None] - 2.0 * np.matmul(pi, pjt)) + np.einsum(
        "bjk,bjk->bj", pj, pj
    )[:, None]
    tol = np.sqrt(tol2)
    den = np.matmul(2.0 * ni, pjt) - (2.0 * np.einsum("bqk,bqk->bq", ni, pi) + tol[:, None])[..., None]
    return den / np.maximum(num, tol2[:, None, None])


def _ball_curvature(pi: np.ndarray, ni: np.ndarray, pj: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """`_ball_curvature_matrix` with batch shape (B, C): pi, ni (B, C, S, 2) and pj (B, C, J, 2) ->
    (B, C, S, J). Direct differences (these arrays are small)."""
    dx = pj[..., None, :, 0] - pi[..., :, None, 0]
    dy = pj[..., None, :, 1] - pi[..., :, None, 1]
    t = tol[:, None, None, None]
    den = 2.0 * (ni[..., :, None, 0] * dx + ni[..., :, None, 1] * dy) - t
    return den / (dx * dx + dy * dy + t * t)


def _pair_curvature(pi: np.ndarray, ni: np.ndarray, pj: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Inverse shrinking-ball radius (B, Q) for matched tangent/constraint pairs (B, Q, 2)."""
    dx, dy = pj[..., 0] - pi[..., 0], pj[..., 1] - pi[..., 1]
    t = tol[:, None]
    return (2.0 * (ni[..., 0] * dx + ni[..., 1] * dy) - t) / (dx * dx + dy * dy + t * t)


def _ball_max(
    pt: np.ndarray, nn: np.ndarray, pj: np.ndarray, tol: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Largest inverse shrinking-ball radius over the constraint points, and which point, for
    tangent points pt with normals nn (B, C, S, 2) against pj (B, J, 2) (shared by the C
    candidates) or (B, C, J, 2): two (B, C, S) arrays. One Warp kernel (`_kernels.ball_max`)."""
    import _reference_kernels as _kernels

    B, C, S, _ = pt.shape
    if pj.ndim == 3:
        k, j = _kernels.ball_max(pt.reshape(B, C * S, 2), nn.reshape(B, C * S, 2), pj, tol)
    else:
        k, j = _kernels.ball_max(
            pt.reshape(B * C, S, 2), nn.reshape(B * C, S, 2), pj.reshape(B * C, -1, 2), np.repeat(tol, C)
        )
    return k.reshape(B, C, S), j.reshape(B, C, S)


def _best_tangent(
    spline: _Spline,
    orient: np.ndarray,
    pj: np.ndarray,
    tol: np.ndarray,
    s: np.ndarray,
    half: float,
    steps: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Search tangent positions ss = s + linspace(-half, half, steps) (s: (B, C) fractional indices)
    for the largest ball against constraint points ``pj`` (B, C, J, 2), or (B, J, 2) shared by all
    candidates.

    Returns the best s (B, C), its inverse radius (B, C) and the index into J of the binding point
    at every searched position (B, C, steps), with the best position's index at ``steps // 2`` of a
    recentred copy: ``binding[..., 0:3]`` are the binding points at best - 1 step, best, best + 1."""
    ss = s[..., None] + np.linspace(-half, half, steps)  # (B, C, S)
    pt, nn = spline.at(ss, orient)
    k, bind = _ball_max(pt, nn, pj, tol)  # (B, C, S)
    k = np.where(k > 0.0, k, np.inf)  # <= 0: no constraint at all (degenerate), never the best
    best = np.argmin(k, axis=-1)[..., None]
    near = np.clip(best + np.array([-1, 0, 1]), 0, steps - 1)
    return (
        np.take_along_axis(ss, best, axis=-1)[..., 0],
        np.take_along_axis(k, best, axis=-1)[..., 0],
        np.take_along_axis(bind, near, axis=-1),
    )


def _inscribed(spline: _Spline, orient: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radius (B,) and centre (B, 2) of the largest circle in each polygon ``spline.p``; see
    `batch_inscribed_radius`."""
    import _reference_kernels as _kernels

    p = spline.p
    B, M, _ = p.shape
    tol = 1e-10 * np.sqrt(np.einsum("bmk,bmk->b", p, p) / M)  # length scale of round-off
    si = max(1, M // 50)
    sj = max(1, M // 125)
    I = np.arange(0, M, si)
    J = np.arange(0, M, sj)
    k_i, ja = _ball_max(p[:, None, I], normals[:, None, I], p[:, J], tol)  # (B, 1, nI)
    k_i, ja = k_i[:, 0], ja[:, 0]
    r_i = np.where(k_i > 0.0, 1.0 / np.where(k_i > 0.0, k_i, 1.0), 0.0)
    # Score each gap between coarse tangent points i and i+1. The ball is bound by the point that
    # binds at i (A) or the one that binds at i+1 (B); with the inverse radii against A and B taken
    # as linear across the gap, the largest ball in the gap is where they cross. Where the binding
    # point jumps (a third contact), that peak can be narrow and far above both ends.
    nI = len(I)
    rows = np.arange(B)[:, None]
    i1 = np.broadcast_to((np.arange(nI) + 1) % nI, (B, nI))
    jb = np.roll(ja, -1, axis=1)
    ka0, kb1 = k_i, np.roll(k_i, -1, axis=1)
    pI, nrmI = p[:, I], normals[:, I]
    pJ = p[:, J]
    kb0 = _pair_curvature(pI, nrmI, pJ[rows, jb], tol)  # tangent i against what binds at i + 1
    ka1 = _pair_curvature(pI[rows, i1], nrmI[rows, i1], pJ[rows, ja], tol)  # and i + 1 against i's
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (kb0 - ka0) / ((ka1 - ka0) - (kb1 - kb0))
        kx = ka0 + (ka1 - ka0) * t
        est = np.where((t >= 0.0) & (t <= 1.0) & (kx > 0.0), 1.0 / kx, 0.0)
    r1 = np.roll(r_i, -1, axis=1)
    sampled = np.maximum(r_i, r1)
    score = np.maximum(sampled, est)
    at = np.where(est >= sampled, t, np.where(r_i >= r1, 0.0, 1.0))  # place in the gap
    # Four candidate gaps from distinct places: the three best by the crossing estimate, and the
    # best by sampled radius (never an overestimate; it matters on a plateau along parallel sides,
    # where crossing estimates near the ends overshoot).
    idx = np.arange(nI)[None, :]
    picks = []
    taken = np.zeros((B, nI), dtype=bool)
    for sc in (score, score, score, sampled):
        k = np.argmax(np.where(taken, -1.0, sc), axis=1)
        picks.append(k)
        d = np.abs(idx - k[:, None])
        taken |= np.minimum(d, nI - d) <= 2
    cand = np.stack(picks, axis=1)  # (B, 4) gaps
    pos = np.where(np.arange(4) < 3, np.take_along_axis(at, cand, axis=1), 0.5)
    s = (I[cand] + si * pos).astype(np.float64)
    rows3 = np.arange(B)[:, None, None]
    # Fine 1: tangent points every sample over +-si, against every sj-th point (all of the
    # boundary, so no constraining place is missed; the coarse spacing overestimates by its sagitta).
    pj = p[:, J]
    s, k1, bind = _best_tangent(spline, orient, pj, tol, s, float(si), 2 * si + 1)
    # All four go on: a peak narrower than fine 1's step (a circle touching three places, one of
    # them sharply curved) can rank low here and still be the largest.
    # Their centres are inscribed-circle candidates already (a plateau, e.g. between parallel
    # sides, is best left where fine 1 put it: windows there can mislead the finer searches).
    pt, nn = spline.at(s, orient)
    centres = pt + np.where(np.isfinite(k1), 1.0 / k1, 0.0)[..., None] * nn
    window = np.arange(-2 * sj, 2 * sj + 1)
    own = 2 * sj + 2
    best_dist, _, inside = _kernels.centre_distance(p, centres, s, own)
    best_dist = np.where(inside, best_dist, 0.0)
    best_centre = centres
    # Fine 2-4 against full-resolution windows about the points that bind the balls at the best
    # position and its neighbours (the ones the ball meets as its tangent point moves). The exact
    # distance of the centre to the polygon is the radius; the polygon's nearest place to the
    # centre (away from the tangent point) then joins the windows and fine 2-4 run again, which
    # catches a constraint that fell between the windows.
    jf = (J[bind][..., None] + window).reshape(B, cand.shape[1], -1) % M
    for sweep in range(2):
        pj = p[rows3, jf]
        if sweep == 0:
            s, _, _ = _best_tangent(spline, orient, pj, tol, s, 2.0, 11)
        s, _, _ = _best_tangent(spline, orient, pj, tol, s, 0.4, 11)
        s, k, _ = _best_tangent(spline, orient, pj, tol, s, 0.04, 5)
        pt, nn = spline.at(s, orient)
        centres = pt + np.where(np.isfinite(k), 1.0 / k, 0.0)[..., None] * nn  # (B, 2, 2)
        dist, edge, inside = _kernels.centre_distance(p, centres, s, own)
        # A centre outside the polygon (only for degenerate input) scores 0.
        dist = np.where(inside, dist, 0.0)
        better = dist > best_dist
        best_dist = np.where(better, dist, best_dist)
        best_centre = np.where(better[..., None], centres, best_centre)
        if sweep == 0:
            jf = np.concatenate([jf, (edge[..., None] + window) % M], axis=2)
    dist, centres = best_dist, best_centre
    pick = np.argmax(dist, axis=1)
    rows = np.arange(B)
    return dist[rows, pick], centres[rows, pick]


def batch_inscribed_radius(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radius (B,) and centre (B, 2) of the largest circle inside each closed polygon ``curves``
    (B, M, 2) (either winding), using the spline through the points for tangents.

    Shrinking balls, as the module docstring describes: a coarse pass scores every gap between
    coarse tangent points (including narrow three-contact peaks); the four best gaps are searched
    with the tangent point moving along the spline, first against the coarse points, then against
    full-resolution windows about the binding points; the radius is the exact distance from the
    centre to the polygon (a true inscribed circle), after which the polygon's nearest place to the
    centre joins the windows and the last searches run once more.
    """
    p = np.asarray(curves, dtype=np.float64)
    shift = p.mean(axis=1, keepdims=True)
    p = p - shift
    spline = _Spline(p)
    d1, _ = spline.knot_derivatives()
    orient = np.where(_moments(p)[0] >= 0.0, 1.0, -1.0)
    t = d1 / np.linalg.norm(d1, axis=-1, keepdims=True)
    normals = orient[:, None, None] * np.stack([-t[..., 1], t[..., 0]], axis=-1)
    r, c = _inscribed(spline, orient, normals)
    return r, c + shift[:, 0]


def _arc_length_resample(spline: _Spline) -> tuple[np.ndarray, np.ndarray]:
    """M points (B, M, 2) at uniform arc length on the splines through the M points of ``spline``
    (starting at point 0), and the perimeters (B,). The spline's chord-length parameter stands in
    for arc length: on M = 500 points a chord is shorter than its arc by h^2 kappa^2 / 24 of itself,
    below 1e-3 even at the sharpest corners the GA allows, far below the smoothing scale."""
    p = spline.p
    B, M, _ = p.shape
    cum = np.concatenate([np.zeros((B, 1)), np.cumsum(spline.h, axis=1)], axis=1)
    total = cum[:, -1]
    s = np.arange(M)[None, :] * (total / M)[:, None]
    shift = (np.arange(B) * (2.0 * total.max() + 1.0))[:, None]
    flat = np.searchsorted((cum[:, :-1] + shift).ravel(), (s + shift).ravel(), side="right") - 1
    k = np.clip(flat.reshape(B, M) - np.arange(B)[:, None] * M, 0, M - 1)
    f = np.clip((s - np.take_along_axis(cum, k, axis=1)) / np.take_along_axis(spline.h, k, axis=1), 0.0, 1.0)
    pos, _ = spline.at(k + f, np.ones(B))
    return pos, total


def _smoothing_gain(sigma: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Gain (B, M) of the smoothing on each Fourier harmonic for widths ``sigma`` (B,) in samples:
    exp(-sigma^2 omega / 2) with omega = (2 pi / M)^2 (n^2 - 1) (0 for n = 0): a Gaussian in arc
    length followed by the rescaling about the centroid that undoes what it does to a circle."""
    return np.exp(-0.5 * sigma[:, None] ** 2 * omega[None, :])


def smooth_curves(curves: np.ndarray, budget: float | None = None) -> dict[str, np.ndarray]:
    """The smoothed curves on which corners are found (see the module docstring, "Smoothing").

    ``curves`` (B, M, 2): closed curves, M points each (the 500 points). Returns ``points`` (B, M, 2),
    the M points at uniform arc length on the smoothed curve; ``rho`` (B, M), its radius of curvature
    there (exact: spectral derivatives of the smoothed Fourier series); ``sigma`` (B,), the Gaussian
    width used, as a length; ``displacement`` (B,), the RMS distance the smoothing moved the points.
    """
    p = np.asarray(curves, dtype=np.float64)
    shift = p.mean(axis=1, keepdims=True)
    p = p - shift
    budget = SMOOTH_BUDGET if budget is None else budget
    return _smooth(_Spline(p), np.abs(_moments(p)[0]), budget, shift)


def _smooth(
    spline: _Spline, area: np.ndarray, budget: float, shift: np.ndarray | float = 0.0
) -> dict[str, np.ndarray]:
    B, M, _ = spline.p.shape
    pts, perimeter = _arc_length_resample(spline)
    z = pts[..., 0] + 1j * pts[..., 1]
    Z = np.fft.fft(z, axis=1) / M
    n = np.fft.fftfreq(M) * M
    step = 2.0 * np.pi / M
    omega = step**2 * np.maximum(n * n - 1.0, 0.0)
    omega[0] = 0.0
    power = np.abs(Z) ** 2
    allowed = budget * np.sqrt(area)

    def displacement(sigma: np.ndarray) -> np.ndarray:
        return np.sqrt((power * (1.0 - _smoothing_gain(sigma, omega)) ** 2).sum(axis=1))

    # Largest width in [SMOOTH_SIGMA_MIN, SMOOTH_SIGMA_MAX] samples whose RMS displacement stays
    # within the budget; the displacement grows monotonically with the width, so bisect (in log
    # width: 16 halvings of a factor 20 leave a relative error of 5e-5).
    lo = np.full(B, np.log(SMOOTH_SIGMA_MIN))
    hi = np.full(B, np.log(SMOOTH_SIGMA_MAX * M))
    top = displacement(np.exp(hi)) <= allowed
    for _ in range(16):
        mid = 0.5 * (lo + hi)
        over = displacement(np.exp(mid)) > allowed
        hi = np.where(over, mid, hi)
        lo = np.where(over, lo, mid)
    sigma = np.where(top, np.exp(hi), np.exp(lo))
    Zs = Z * _smoothing_gain(sigma, omega)
    k = 1j * step * n
    if M % 2 == 0:
        k[M // 2] = 0.0  # the Nyquist harmonic has no well-defined derivative
    zs = np.fft.ifft(Zs, axis=1) * M
    d1 = np.fft.ifft(Zs * k, axis=1) * M
    d2 = np.fft.ifft(Zs * (-(step * n) ** 2), axis=1) * M
    speed = np.abs(d1)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = (np.conj(d1) * d2).imag / speed**3
        rho = np.where(kappa != 0.0, 1.0 / np.abs(kappa), np.inf)
    return {
        "points": np.stack([zs.real, zs.imag], axis=-1) + shift,
        "rho": rho,
        "kappa": kappa,
        "sigma": sigma * perimeter / M,
        "displacement": displacement(sigma),
    }


def _analyse(
    curves: np.ndarray,
    corner_window: int,
    sharp_ratio: float,
    polygon: np.ndarray | None = None,
    budget: float | None = None,
) -> dict[str, np.ndarray]:
    """Everything about B curves (B, M, 2): the summary descriptors, the M points of the smoothed
    curve (``points``), their radius of curvature ``rho`` (B, M) and ``corner`` mask (B, M). With
    ``polygon`` (V, 2) (B = 1 only), r_max is the distance from the centre found on the curve to
    that polygon: the grain's own inscribed circle, when the curve is the spline that follows it."""
    p = np.asarray(curves, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2:
        raise ShapeError(f"curves must be a (B, M, 2) array, got shape {p.shape}")
    B, M, _ = p.shape
    if M < 3:
        raise ShapeError(f"a closed curve needs at least 3 points, got {M}")
    # Translation invariance up to round-off, and no precision loss far from the origin.
    shift = p.mean(axis=1, keepdims=True)
    p = p - shift
    spline = _Spline(p)
    d1, _ = spline.knot_derivatives()
    speed = np.hypot(d1[..., 0], d1[..., 1])
    area, ixx, iyy, ixy = _moments(p)
    orient = np.where(area >= 0.0, 1.0, -1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        tangent = d1 / speed[..., None]
    normal = orient[:, None, None] * np.stack([-tangent[..., 1], tangent[..., 0]], axis=-1)  # inward
    r_max, centre = _inscribed(spline, orient, normal)
    centre = centre + shift[:, 0]
    if polygon is not None:
        poly = np.asarray(polygon, dtype=np.float64)[None]
        r_max, _ = _point_segment_distance(centre[:, None], poly)
        r_max = np.where(_inside(centre[:, None], poly), r_max, 0.0)[:, 0]
    with np.errstate(all="ignore"):
        sm = _smooth(spline, np.abs(area), SMOOTH_BUDGET if budget is None else budget, shift)
    rho = sm["rho"]
    w = int(corner_window)
    if 2 * w + 1 >= M:
        window_min = rho.min(axis=1, keepdims=True)
    else:
        window_min = minimum_filter1d(rho, size=2 * w + 1, axis=1, mode="wrap")
    corner = (rho <= window_min) & (rho < r_max[:, None])
    n_corners = corner.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = rho / r_max[:, None]
        R = np.where(n_corners > 0, np.where(corner, ratio, 0.0).sum(axis=1) / n_corners, 1.0)
        hull = batch_hull_area(p)
        C = np.abs(area) / hull
    n_sharp = (corner & (ratio < sharp_ratio)).sum(axis=1)
    # The global minimum of rho is a window minimum, hence a corner whenever it is below r_max.
    min_ratio = ratio.min(axis=1)
    A = _aspect_from_moments(orient * ixx, orient * iyy, orient * ixy)  # moments carry the area's sign
    return {
        "R": R,
        "C": C,
        "A": A,
        "r_max": r_max,
        "n_corners": n_corners,
        "n_sharp": n_sharp,
        "area": np.abs(area),
        "min_corner_ratio": min_ratio,
        "hull_area": hull,
        "rho": rho,
        "corner": corner,
        "centre": centre,
        "points": sm["points"],
        "sigma": sm["sigma"],
        "displacement": sm["displacement"],
    }


def batch_descriptors(
    curves: np.ndarray, corner_window: int = CORNER_WINDOW, sharp_ratio: float = SHARP_RATIO
) -> dict[str, np.ndarray]:
    """R, C, A and friends of B closed curves at once (the GA's cost path).

    curves: (B, M, 2) float, M points per curve (typically `batch_spline`'s 500), closed but the
    last point not repeated, either winding, any length unit.
    Returns a dict of (B,) arrays: ``R``, ``C``, ``A`` (dimensionless), ``r_max`` (length, radius of
    the largest inscribed circle), ``n_corners`` (int), ``n_sharp`` (int, corners with
    rho / r_max < ``sharp_ratio``), ``area`` (length^2, positive), and ``min_corner_ratio`` (smallest
    rho / r_max on the curve; below 1 it is the sharpest corner's ratio).
    A degenerate curve (zero area, coincident points) gives NaN or inf entries rather than raising.
    """
    full = _analyse(curves, corner_window, sharp_ratio)
    keys = ("R", "C", "A", "r_max", "n_corners", "n_sharp", "area", "min_corner_ratio")
    return {k: full[k] for k in keys}


# =============================================================================== one polygon
def _spline_departure(knots: np.ndarray) -> np.ndarray:
    """Distance (K,) between the spline through ``knots`` (K, 2) at each chord's mid-parameter and
    the chord's midpoint: how far the spline leaves each polygon edge."""
    p = knots[None]
    delta, h, m = _spline_system(p)
    seg = np.arange(knots.shape[0])[None]
    mid, _ = _spline_eval(_spline_coefficients(p, delta, h, m), knots.shape[0], seg, 0.5 * h)
    chord_mid = p + 0.5 * delta
    return np.hypot(*(mid - chord_mid)[0].T)


def _refined_knots(vertices: np.ndarray, n: int) -> np.ndarray | None:
    """Knots (K, 2) of the spline that follows polygon ``vertices``, or None when the polygon is
    already ``n`` evenly spaced points (then those points are the ``n`` points themselves)."""
    v = _check_vertices(vertices)
    area = abs(polygon_area(v))
    if area == 0.0:
        raise ShapeError("polygon has zero area; give at least 3 vertices that are not collinear")
    edges = np.hypot(*(np.roll(v, -1, axis=0) - v).T)
    if len(v) == n and edges.max() <= EVEN_SPACING * edges.mean():
        return None
    tol = SPLINE_TOLERANCE * np.sqrt(area)
    min_edge = edges.sum() / (4.0 * n)
    # A polygon with few vertices is a polygon: every edge is straight. One with many is a sample of
    # a smooth outline, except along edges much longer than the typical one (straight sides).
    straight = 0.0 if len(v) < SAMPLED_MIN_VERTICES else LONG_EDGE * float(np.median(edges))
    knots = v
    for _ in range(40):
        dep = _spline_departure(knots)
        e = np.hypot(*(np.roll(knots, -1, axis=0) - knots).T)
        split = (dep > tol) & (e > min_edge) & (e > straight)
        # Grade the knots: an edge more than twice as long as a neighbour is halved too, so that
        # spacing changes gently where a straight side meets a finely sampled arc (abrupt
        # changes of knot spacing there make the spline's curvature ring more).
        split |= (e > GRADING * np.minimum(np.roll(e, 1), np.roll(e, -1))) & (e > min_edge)
        if not split.any():
            break
        mids = knots + 0.5 * (np.roll(knots, -1, axis=0) - knots)
        # Interleave: each knot followed by its edge's midpoint where that edge is split.
        out = np.empty((len(knots) + int(split.sum()), 2))
        pos = np.arange(len(knots)) + np.concatenate([[0], np.cumsum(split)[:-1]])
        out[pos] = knots
        out[pos[split] + 1] = mids[split]
        knots = out
    return knots


def _boundary_samples(vertices: np.ndarray, n: int) -> tuple[np.ndarray, bool]:
    """The ``n`` points (n, 2) of `boundary_points`, and whether they come from a spline through the
    polygon (False: the polygon is taken as the points themselves)."""
    knots = _refined_knots(vertices, n)
    if knots is None:
        return _check_vertices(vertices).copy(), False
    p = knots[None]
    delta, h, m = _spline_system(p)
    K = p.shape[1]
    t = np.concatenate([[0.0], np.cumsum(h[0])[:-1]])
    s = np.arange(int(n)) * (h[0].sum() / int(n))
    seg = np.clip(np.searchsorted(t, s, side="right") - 1, 0, K - 1)
    u = s - t[seg]
    pos, _ = _spline_eval(_spline_coefficients(p, delta, h, m), K, seg[None], u[None])
    return pos[0], True


def describe_points(vertices: np.ndarray, n: int = N_POINTS, corner_window: int = CORNER_WINDOW,
                    sharp_ratio: float = SHARP_RATIO) -> dict[str, np.ndarray]:
    """`_analyse` of a polygon's ``n`` boundary points (B = 1 arrays): what `describe` reports, plus
    the smoothed points, their radius of curvature and the corner mask (validity checks use it)."""
    pts, splined = _boundary_samples(vertices, n)
    return _analyse(pts[None], corner_window, sharp_ratio, polygon=np.asarray(vertices) if splined else None)


def boundary_points(vertices: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """The ``n`` points (n, 2) on the periodic cubic spline that follows polygon ``vertices`` (V, 2).

    Knots start at the vertices; straight edges (all edges of a polygon with fewer than
    ``SAMPLED_MIN_VERTICES`` vertices, else those longer than ``LONG_EDGE`` times the median edge)
    that the spline leaves by more than ``SPLINE_TOLERANCE * sqrt(area)`` get a knot at their
    midpoint, repeatedly (at most until edges are perimeter / (4n) long); the points are then uniform
    in the spline's chord-length parameter, starting at vertex 0. These are the points whose spline
    is smoothed for R (module docstring). A polygon of exactly ``n`` evenly spaced vertices (largest
    edge at most ``EVEN_SPACING`` times the mean) is returned as it is. Same winding as the input.
    """
    return _boundary_samples(vertices, n)[0]


def describe(
    grain: Grain,
    n_points: int = N_POINTS,
    corner_window: int = CORNER_WINDOW,
    sharp_ratio: float = SHARP_RATIO,
) -> dict:
    """Descriptors of one grain as a JSON-ready dict.

    Keys, in order: ``R``, ``C``, ``A`` (dimensionless), ``area`` (m^2, exact polygon area),
    ``r_max`` (m, largest inscribed circle), ``n_corners`` (int); then ``min_corner_ratio`` (smallest
    rho / r_max on the spline), ``n_sharp`` (corners below ``sharp_ratio``) and ``perimeter`` (m).
    C and A are exact for the polygon (hull and second moments of its vertices); R, r_max and the
    corners come from the ``n_points`` spline points (`boundary_points`).
    """
    d = describe_points(grain.vertices, n_points, corner_window, sharp_ratio)
    area = float(grain.area)
    tensor = grain.second_moment
    A = float(_aspect_from_moments(tensor[0, 0], tensor[1, 1], tensor[0, 1]))
    hull = float(batch_hull_area(np.asarray(grain.vertices)[None])[0])
    return {
        "R": float(d["R"][0]),
        "C": area / hull,
        "A": A,
        "area": area,
        "r_max": float(d["r_max"][0]),
        "n_corners": int(d["n_corners"][0]),
        "min_corner_ratio": float(d["min_corner_ratio"][0]),
        "n_sharp": int(d["n_sharp"][0]),
        "perimeter": float(grain.perimeter),
    }


def roundness(grain: Grain) -> float:
    """Roundness R of a grain (see `describe`)."""
    return describe(grain)["R"]


def convexity(grain: Grain) -> float:
    """Convexity C = area / convex-hull area of a grain's polygon."""
    return float(grain.area / batch_hull_area(np.asarray(grain.vertices)[None])[0])


def aspect_ratio(grain: Grain) -> float:
    """Aspect ratio A = sqrt(lambda_min / lambda_max) of a grain's area second-moment tensor."""
    t = grain.second_moment
    return float(_aspect_from_moments(t[0, 0], t[1, 1], t[0, 1]))


# =============================================================================== from validity.py
def batch_self_intersects(curves: np.ndarray) -> np.ndarray:
    """warpgrain.shape.validity.batch_self_intersects as of 064ca0c."""
    from warpgrain.shape.validity import CHAIN, batch_self_intersects_numpy

    p = np.asarray(curves, dtype=np.float64)
    if -(-p.shape[1] // CHAIN) < 4:
        return batch_self_intersects_numpy(p)
    import _reference_kernels as _kernels

    return _kernels.self_intersects(p - p.mean(axis=1, keepdims=True), CHAIN)


def batch_bottleneck(
    curves: np.ndarray, threshold: float | np.ndarray, arc_factor: float = np.pi
) -> np.ndarray:
    """warpgrain.shape.validity.batch_bottleneck as of 064ca0c."""
    import _reference_kernels as _kernels

    p = np.asarray(curves, dtype=np.float64)
    B, M, _ = p.shape
    thr = np.broadcast_to(np.asarray(threshold, dtype=np.float64), (B,))
    seg = np.hypot(*(np.roll(p, -1, axis=1) - p).transpose(2, 0, 1))
    s = np.concatenate([np.zeros((p.shape[0], 1)), np.cumsum(seg, axis=1)[:, :-1]], axis=1)
    perim = seg.sum(axis=1)
    return _kernels.bottleneck(p - p.mean(axis=1, keepdims=True), s, perim, thr, arc_factor, max(1, M // 50))


# =============================================================================== from clone/ga.py
def curve_costs(
    curves: np.ndarray, target: tuple[float, float, float], params: object
) -> dict[str, np.ndarray]:
    """warpgrain.clone.ga.curve_costs as of 064ca0c (the terms as a dict)."""
    curves = np.asarray(curves, dtype=np.float64)
    d = batch_descriptors(
        curves, corner_window=int(params.corner_window), sharp_ratio=float(params.sharp_ratio)
    )
    R, C, A = (np.asarray(d[k], dtype=np.float64) for k in "RCA")
    n_sharp = np.asarray(d["n_sharp"]).astype(np.int64)
    area = np.abs(np.asarray(d["area"], dtype=np.float64))
    si = np.asarray(batch_self_intersects(curves), dtype=bool)
    threshold = params.bottleneck_distance * np.sqrt(area / params.start_area)
    threshold = np.where(np.isfinite(threshold), threshold, 0.0)
    bn = np.asarray(batch_bottleneck(curves, threshold), dtype=bool)
    R_t, C_t, A_t = target
    cost = (
        (R - R_t) ** 2
        + (C - C_t) ** 2
        + (A - A_t) ** 2
        + params.sharp_penalty * n_sharp
        + params.self_intersection_penalty * si
        + params.bottleneck_penalty * bn
    )
    cost = np.where(np.isfinite(cost), cost, 1.0e9)
    return {"cost": cost, "R": R, "C": C, "A": A, "n_sharp": n_sharp, "self_intersects": si, "bottleneck": bn}
