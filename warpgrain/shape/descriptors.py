"""Shape descriptors of a grain: roundness R, convexity C, aspect ratio A (definitions: docs/architecture.md).

- C = area / convex-hull area.
- A = sqrt(lambda_min / lambda_max) of the area second-moment tensor (b/a for an ellipse).
- R: a periodic cubic spline through the boundary is smoothed (below) and 500 points are taken on
  the smoothed curve, at uniform arc length, with the radius of curvature rho = 1/|kappa| at each; a
  corner is a point whose rho is the minimum over the 20 points ahead and behind (ties count) and
  below r_max, the radius of the largest inscribed circle of the grain itself (not of the smoothed
  curve); R = mean(rho_corner) / r_max, and R = 1 for a shape without corners (a disk).

Smoothing (the paper, Sect. 2.1: "the spline is then smoothed"; docs/architecture.md). What: the spline is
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

Speed (issue 15: the cost of a population is the GA's whole budget). The GA costs about 30 new curves
of 500 points per generation. Per curve, the work runs in compiled NVIDIA Warp CPU kernels
(`warpgrain.shape._kernels`; one thread, compiled once into Warp's kernel cache): centring, the
spline solve, the area moments, arc-length resampling, the self-intersection test, the convex hull
(Melkman's linear algorithm where the curve is simple), the whole inscribed-circle search and the
bisection for the smoothing width; numpy keeps the FFTs, curvature and corner counts, a few calls
per batch. Every kernel repeats numpy's (and LAPACK's) floating-point operations in the same order,
numpy's pairwise sums included, and every shortcut in them is a bound that only skips work whose
result could not matter (a run of constraint points that cannot beat the best ball so far, a chain
of edges that cannot hold a nearer edge, a tangent place that cannot be the best one, a smoothing
decision that is clear by a margin), so R, C and A are those of the plain algorithm above to the
bit; tests/test_descriptors_fast.py compares them with a frozen copy of the code before these
kernels. `batch_hull_area_numpy` keeps a pure-numpy hull as the reference the tests compare the
kernel with.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import minimum_filter1d

from warpgrain.shape.grain import Grain, ShapeError, _check_vertices, polygon_area

N_POINTS = 500
"""Points on the spline at which curvature is measured (docs/architecture.md)."""
CORNER_WINDOW = 20
"""A corner is a curvature-radius minimum over this many points ahead and behind (docs/architecture.md)."""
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
class _Spline:
    """The periodic C2 cubic splines through closed curves ``points`` (B, K, 2), parametrised by
    cumulative chord length: chords ``delta`` (B, K, 2) = p_{i+1} - p_i, chord lengths ``h`` (B, K),
    and segment coefficients: segment i is
    p_i + c1_i u + c2_i u^2 + c3_i u^3 for u in [0, h_i] (``c1`` is the first derivative at the knot).
    The B cyclic tridiagonal systems are solved in one Warp kernel (`_kernels.spline_fit`)."""

    def __init__(self, points: np.ndarray) -> None:
        from warpgrain.shape import _kernels

        B, K, _ = points.shape
        if K < 3:
            raise ShapeError(f"a closed spline needs at least 3 points per curve, got {K}")
        self.p = points
        self.delta = np.roll(points, -1, axis=1) - points
        h = np.hypot(self.delta[..., 0], self.delta[..., 1])
        # Coincident consecutive points would divide by zero; a tiny chord keeps the solve finite (the
        # curve just has a cusp there, which the validity checks and the corner count then see).
        floor = 1e-12 * np.maximum(h.mean(axis=1, keepdims=True), np.finfo(float).tiny)
        self.h = np.maximum(h, floor)
        self.c1, self.c2, self.c3, bad = _kernels.spline_fit(points, self.delta, self.h)
        if bad.any():
            raise ShapeError("spline system is singular; the curve has coincident points")

    def evaluate(self, seg: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Points (B, Q, 2) at local parameter ``u`` (B, Q) on segments ``seg`` (B, Q) int."""
        take = lambda c: np.take_along_axis(c, seg[..., None], axis=1)  # noqa: E731
        uu = u[..., None]
        return take(self.p) + uu * (take(self.c1) + uu * (take(self.c2) + uu * take(self.c3)))

    def sample(self, n: int) -> np.ndarray:
        """``n`` points (B, n, 2) uniform in the chord-length parameter, the first at knot 0."""
        from warpgrain.shape import _kernels

        total = self.h.sum(axis=1)
        return _kernels.spline_sample(self.p, self.h, self.c1, self.c2, self.c3, total / int(n), int(n))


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
    return _Spline(cp).sample(int(n))


# =============================================================================== batched geometry
def _moments(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Signed area (B,), central second moments ixx, iyy, ixy (B,) of closed polygons (B, M, 2) whose
    vertices are already centred near the origin; the moments have the sign of the area.

    With x, y the vertices and xn, yn the next ones, cross = x yn - xn y, the row sums S of cross,
    (x + xn) cross, (y + yn) cross, (x^2 + x xn + xn^2) cross, (y^2 + y yn + yn^2) cross and
    (x yn + 2 x y + 2 xn yn + xn y) cross (one Warp kernel, summed as numpy sums) give area = S / 2,
    the centroid, and the moments about it."""
    from warpgrain.shape import _kernels

    s = _kernels.moment_sums(p)
    area = 0.5 * s[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = s[:, 1] / (6.0 * area)
        cy = s[:, 2] / (6.0 * area)
    ixx = s[:, 3] / 12.0 - area * cx * cx
    iyy = s[:, 4] / 12.0 - area * cy * cy
    ixy = s[:, 5] / 24.0 - area * cx * cy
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
    from warpgrain.shape import _kernels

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


def _knot_normals(d1: np.ndarray, orient: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Inward unit normals (B, n, 2) at knots with first derivatives ``d1`` (B, n, 2) of lengths
    ``speed`` (B, n)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tangent = d1 / speed[..., None]
    return orient[:, None, None] * np.stack([-tangent[..., 1], tangent[..., 0]], axis=-1)


def _geometry(
    spline: _Spline, orient: np.ndarray, normals: np.ndarray | None, hull: bool
) -> dict[str, np.ndarray]:
    """`_kernels.analyse` of centred curves: resampled points and perimeter; r_max and centre (the
    shrinking-ball search of the module docstring) when ``normals`` are given; self-intersection
    and convex-hull area when ``hull``."""
    from warpgrain.shape import _kernels
    from warpgrain.shape.validity import CHAIN, batch_self_intersects

    p = spline.p
    B, M, _ = p.shape
    tol = 1e-10 * np.sqrt(np.einsum("bmk,bmk->b", p, p) / M)  # length scale of round-off
    kernel_hull = hull and -(-M // CHAIN) >= 4
    out = _kernels.analyse(
        p, spline.h, spline.c1, spline.c2, spline.c3, normals, orient, tol,
        inscribed=normals is not None, hull=kernel_hull, chain=CHAIN,
    )
    if hull:
        if not kernel_hull:
            out["self_intersects"] = batch_self_intersects(p)
            out["hull"] = np.full(B, np.nan)
        # Melkman's hull needs a simple curve: the others take the general monotone chain.
        todo = np.flatnonzero(np.isnan(out["hull"]))
        if len(todo):
            out["hull"][todo] = batch_hull_area(p[todo])
    return out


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
    from warpgrain.shape import _kernels

    p, shift = _kernels.centre(np.asarray(curves, dtype=np.float64))
    spline = _Spline(p)
    orient = np.where(_moments(p)[0] >= 0.0, 1.0, -1.0)
    d1 = spline.c1[:, :: _kernels.coarse_step(p.shape[1])]
    normals = _knot_normals(d1, orient, np.linalg.norm(d1, axis=-1))
    out = _geometry(spline, orient, normals, hull=False)
    return out["r_max"], out["centre"] + shift[:, 0]


def _fold(M: int) -> np.ndarray | None:
    """Indices (M,) into harmonics 0..M//2 such that omega[k] == omega[fold[k]] exactly (harmonics
    n and -n share the smoothing gain), or None if the frequencies are not exactly symmetric."""
    n = np.fft.fftfreq(M) * M
    k = np.arange(M)
    fold = np.minimum(k, M - k)
    return fold if np.array_equal(np.abs(n), np.abs(n[fold])) else None


def smooth_curves(curves: np.ndarray, budget: float | None = None) -> dict[str, np.ndarray]:
    """The smoothed curves on which corners are found (see the module docstring, "Smoothing").

    ``curves`` (B, M, 2): closed curves, M points each (the 500 points). Returns ``points`` (B, M, 2),
    the M points at uniform arc length on the smoothed curve; ``rho`` (B, M), its radius of curvature
    there (exact: spectral derivatives of the smoothed Fourier series); ``sigma`` (B,), the Gaussian
    width used, as a length; ``displacement`` (B,), the RMS distance the smoothing moved the points.
    """
    from warpgrain.shape import _kernels

    p, shift = _kernels.centre(np.asarray(curves, dtype=np.float64))
    budget = SMOOTH_BUDGET if budget is None else budget
    spline = _Spline(p)
    geo = _geometry(spline, np.ones(len(p)), None, hull=False)
    return _smooth(geo["resampled"], geo["perimeter"], np.abs(_moments(p)[0]), budget, shift)


def _smooth(
    pts: np.ndarray,
    perimeter: np.ndarray,
    area: np.ndarray,
    budget: float,
    shift: np.ndarray | float = 0.0,
    points: bool = True,
) -> dict[str, np.ndarray]:
    """Smooth curves given as M points at uniform arc length ``pts`` (B, M, 2) (centred; ``shift``
    is added back to the returned points), with perimeters (B,) and areas (B,). Without
    ``points`` the smoothed points and their displacement are not formed (the GA needs only rho)."""
    B, M, _ = pts.shape
    # Complex arithmetic is done on the (real, imaginary) float pairs where it only scales, which
    # is what numpy's complex product and quotient compute there (x * (c + 0j) and x / (c + 0j) are
    # x * c and x * (1 / c) on both parts), at a fraction of the cost of numpy's complex loops.
    z = np.ascontiguousarray(pts, dtype=np.float64).view(np.complex128)[..., 0]  # x + iy
    Z = np.fft.fft(z, axis=1)
    Zf = Z.view(np.float64).reshape(B, M, 2)
    Zf *= 1.0 / M
    n = np.fft.fftfreq(M) * M
    step = 2.0 * np.pi / M
    omega = step**2 * np.maximum(n * n - 1.0, 0.0)
    omega[0] = 0.0
    power = np.abs(Z) ** 2
    allowed = budget * np.sqrt(area)
    # Harmonics n and -n have the same gain: exponentials of the M // 2 + 1 distinct ones only.
    fold = _fold(M)
    distinct = omega if fold is None else omega[: M // 2 + 1]

    def gain(sigma: np.ndarray) -> np.ndarray:
        # exp(-sigma^2 omega / 2) for widths sigma (B,) in samples: a Gaussian in arc length
        # followed by the rescaling about the centroid that undoes what it does to a circle.
        g = np.exp(-0.5 * sigma[:, None] ** 2 * distinct[None, :])
        return g if fold is None else g[:, fold]

    def displacement(sigma: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        return np.sqrt((power[rows] * (1.0 - gain(sigma)) ** 2).sum(axis=1))

    # Largest width in [SMOOTH_SIGMA_MIN, SMOOTH_SIGMA_MAX] samples whose RMS displacement stays
    # within the budget; the displacement grows monotonically with the width, so bisect (in log
    # width: 16 halvings of a factor 20 leave a relative error of 5e-5). The Warp kernel takes the
    # decisions that are clear by a margin (all of them, nearly always) and gives back the same
    # bounds; a curve with a decision too close to call is bisected here, by the definition.
    lo0, hi0 = np.log(SMOOTH_SIGMA_MIN), np.log(SMOOTH_SIGMA_MAX * M)
    if fold is None:
        todo = np.arange(B)
        lo, hi, top = np.full(B, lo0), np.full(B, hi0), np.zeros(B, dtype=bool)
    else:
        from warpgrain.shape import _kernels

        lo, hi, top, sure = _kernels.bisect(power, step, allowed, lo0, hi0, 16)
        todo = np.flatnonzero(~sure)
    if len(todo):
        sub_lo, sub_hi = np.full(len(todo), lo0), np.full(len(todo), hi0)
        top[todo] = displacement(np.exp(sub_hi), todo) <= allowed[todo]
        for _ in range(16):
            mid = 0.5 * (sub_lo + sub_hi)
            over = displacement(np.exp(mid), todo) > allowed[todo]
            sub_hi = np.where(over, mid, sub_hi)
            sub_lo = np.where(over, sub_lo, mid)
        lo[todo], hi[todo] = sub_lo, sub_hi
    sigma = np.where(top, np.exp(hi), np.exp(lo))
    Zs = Zf * gain(sigma)[..., None]  # Z * gain
    k = step * n  # the derivative is multiplication by i k
    if M % 2 == 0:
        k[M // 2] = 0.0  # the Nyquist harmonic has no well-defined derivative
    ik = np.empty_like(Zs)
    np.multiply(Zs[..., 1], k, out=ik[..., 0])
    np.negative(ik[..., 0], out=ik[..., 0])
    np.multiply(Zs[..., 0], k, out=ik[..., 1])
    d1 = np.fft.ifft(ik.view(np.complex128)[..., 0], axis=1)
    d1.view(np.float64)[...] *= M
    d2 = np.fft.ifft((Zs * (-(step * n) ** 2)[:, None]).view(np.complex128)[..., 0], axis=1)
    d2.view(np.float64)[...] *= M
    speed = np.abs(d1)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = (np.conj(d1) * d2).imag / speed**3
        rho = np.where(kappa != 0.0, 1.0 / np.abs(kappa), np.inf)
    out = {"rho": rho, "kappa": kappa, "sigma": sigma * perimeter / M}
    if points:
        out["displacement"] = displacement(sigma)
        zs = np.fft.ifft(Zs.view(np.complex128)[..., 0], axis=1)
        zs.view(np.float64)[...] *= M
        out["points"] = zs.view(np.float64).reshape(B, M, 2) + shift
    return out


def _analyse(
    curves: np.ndarray,
    corner_window: int,
    sharp_ratio: float,
    polygon: np.ndarray | None = None,
    budget: float | None = None,
    points: bool = True,
) -> dict[str, np.ndarray]:
    """Everything about B curves (B, M, 2): the summary descriptors, whether each curve crosses
    itself (``self_intersects``, the test of `warpgrain.shape.validity.batch_self_intersects`), the
    M points of the smoothed curve (``points``, unless ``points`` is False), their radius of
    curvature ``rho`` (B, M) and ``corner`` mask (B, M). With ``polygon`` (V, 2) (B = 1 only), r_max
    is the distance from the centre found on the curve to that polygon: the grain's own inscribed
    circle, when the curve is the spline that follows it."""
    p = np.asarray(curves, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2:
        raise ShapeError(f"curves must be a (B, M, 2) array, got shape {p.shape}")
    B, M, _ = p.shape
    if M < 3:
        raise ShapeError(f"a closed curve needs at least 3 points, got {M}")
    from warpgrain.shape import _kernels

    # Translation invariance up to round-off, and no precision loss far from the origin.
    p, shift = _kernels.centre(p)
    spline = _Spline(p)
    area, ixx, iyy, ixy = _moments(p)
    orient = np.where(area >= 0.0, 1.0, -1.0)
    # Normals are only needed at the coarse tangent points of the inscribed-circle search.
    d1 = spline.c1[:, :: _kernels.coarse_step(M)]
    normal = _knot_normals(d1, orient, np.hypot(d1[..., 0], d1[..., 1]))  # inward
    geo = _geometry(spline, orient, normal, hull=True)
    r_max, centre = geo["r_max"], geo["centre"] + shift[:, 0]
    if polygon is not None:
        poly = np.asarray(polygon, dtype=np.float64)[None]
        r_max, _ = _point_segment_distance(centre[:, None], poly)
        r_max = np.where(_inside(centre[:, None], poly), r_max, 0.0)[:, 0]
    with np.errstate(all="ignore"):
        sm = _smooth(geo["resampled"], geo["perimeter"], np.abs(area),
                     SMOOTH_BUDGET if budget is None else budget, shift, points)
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
        hull = geo["hull"]
        C = np.abs(area) / hull
    n_sharp = (corner & (ratio < sharp_ratio)).sum(axis=1)
    # The global minimum of rho is a window minimum, hence a corner whenever it is below r_max.
    min_ratio = ratio.min(axis=1)
    A = _aspect_from_moments(orient * ixx, orient * iyy, orient * ixy)  # moments carry the area's sign
    out = {
        "R": R,
        "C": C,
        "A": A,
        "r_max": r_max,
        "n_corners": n_corners,
        "n_sharp": n_sharp,
        "area": np.abs(area),
        "min_corner_ratio": min_ratio,
        "hull_area": hull,
        "self_intersects": geo["self_intersects"],
        "rho": rho,
        "corner": corner,
        "centre": centre,
        "sigma": sm["sigma"],
    }
    if points:
        out["points"] = sm["points"]
        out["displacement"] = sm["displacement"]
    return out


def batch_descriptors(
    curves: np.ndarray, corner_window: int = CORNER_WINDOW, sharp_ratio: float = SHARP_RATIO
) -> dict[str, np.ndarray]:
    """R, C, A and friends of B closed curves at once (the GA's cost path).

    curves: (B, M, 2) float, M points per curve (typically `batch_spline`'s 500), closed but the
    last point not repeated, either winding, any length unit.
    Returns a dict of (B,) arrays: ``R``, ``C``, ``A`` (dimensionless), ``r_max`` (length, radius of
    the largest inscribed circle), ``n_corners`` (int), ``n_sharp`` (int, corners with
    rho / r_max < ``sharp_ratio``), ``area`` (length^2, positive), ``min_corner_ratio`` (smallest
    rho / r_max on the curve; below 1 it is the sharpest corner's ratio) and ``self_intersects``
    (bool, `warpgrain.shape.validity.batch_self_intersects` of the curves, which the hull needs
    anyway).
    A degenerate curve (zero area, coincident points) gives NaN or inf entries rather than raising.
    """
    full = _analyse(curves, corner_window, sharp_ratio, points=False)
    keys = ("R", "C", "A", "r_max", "n_corners", "n_sharp", "area", "min_corner_ratio", "self_intersects")
    return {k: full[k] for k in keys}


# =============================================================================== one polygon
def _spline_departure(knots: np.ndarray) -> np.ndarray:
    """Distance (K,) between the spline through ``knots`` (K, 2) at each chord's mid-parameter and
    the chord's midpoint: how far the spline leaves each polygon edge."""
    spline = _Spline(knots[None])
    mid = spline.evaluate(np.arange(knots.shape[0])[None], 0.5 * spline.h)
    chord_mid = spline.p + 0.5 * spline.delta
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
    return _Spline(knots[None]).sample(n)[0], True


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
