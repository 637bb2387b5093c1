"""Shape descriptors of a grain: roundness R, convexity C, aspect ratio A (DESIGN.md definitions).

- C = area / convex-hull area.
- A = sqrt(lambda_min / lambda_max) of the area second-moment tensor (b/a for an ellipse).
- R: a periodic cubic spline through the boundary gives 500 points and the radius of curvature
  rho = 1/|kappa| at each; a corner is a point whose rho is the minimum over the 20 points ahead and
  behind (ties count) and below r_max, the radius of the largest inscribed circle;
  R = mean(rho_corner) / r_max, and R = 1 for a shape without corners (a disk).

Curvature sign: rho is 1/|kappa|, so sharp concave bends count as corners as well as convex ones.
This is what the authors' cloning code does (``abs(1/curvature)`` in GE.py) and it is what the GA
needs: the sharp-corner penalty must also catch a crease folded inwards. On convex shapes it makes
no difference.

Two entry points share one implementation:

- `batch_descriptors` takes B closed curves of M points each (the GA's 500 spline samples per
  individual) and treats those points as "the 500 points": the curvature at each is that of the
  periodic chord-length cubic spline through them, evaluated at the points themselves (as the
  authors' code re-fits a spline to its samples). It is vectorised over B.
- `describe` turns an arbitrary polygon into such 500 points first (`boundary_points`) and then calls
  the batched path, so on a curve of 500 evenly spaced points (the GA's curve, ``Grain.from_curve(cp,
  n_samples=500)``) both give the same numbers to round-off.

How a polygon becomes the spline (`boundary_points`). A polygon file is the grain boundary with
straight edges (the level set and mass properties use it so), yet it may be a dense sample of a
smooth curve (a 400-vertex ellipse) or a true polygon (a 4-vertex square). A spline through the
vertices alone would turn the square into a disk. So the spline starts through the vertices and knots
are inserted at the midpoints of the edges that the spline leaves by more than
``SPLINE_TOLERANCE * sqrt(area)`` (long straight edges, sharp corners), until it follows every edge;
then 500 points are taken uniformly in the spline's chord-length parameter. A 64-vertex bean or a
400-vertex ellipse is thus splined through its vertices as given, a square stays a square whose
corners are rounded below the 500-point resolution (R ~ 0), and a polygon that already has exactly
500 evenly spaced vertices (largest edge at most twice the mean) is taken as the 500 points.

r_max is the radius of the largest circle inside the polygon of the points. It is found by the
shrinking-ball construction: the largest circle tangent at boundary point i with inward normal n_i
that contains no other point has radius min_j |d_ij|^2 / (2 n_i . d_ij) over points j with
n_i . d_ij > 0 (d_ij = p_j - p_i); r_max is the largest such radius over the boundary. A coarse pass
(every 8th tangent point against every 4th point) locates the best two candidates, a fine pass
moves the tangent point along the boundary in steps of 1/40 point spacing against the points near
the constraining ones, and the final radius is the exact distance from the centre found to the
polygon, so it is a true inscribed circle (an underestimate by at most a few 1e-4 relative; see the
tests for the measured error against shapely's maximum_inscribed_circle).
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
EVEN_SPACING = 2.0
"""A polygon with exactly N_POINTS vertices whose largest edge is at most this times the mean is
taken as the N_POINTS points as it is."""

OWN_GAP = 3
"""Constraint points closer than this many samples to a ball's tangent point are ignored."""
HULL_DIRECTIONS = 32
"""Directions whose extreme points seed the batched convex hull (any number >= 8 is exact)."""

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


def _spline_eval(
    points: np.ndarray, delta: np.ndarray, h: np.ndarray, m: np.ndarray, seg: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Position (B, Q, 2) and first derivative (B, Q, 2) of the spline at local parameter ``u`` (B, Q)
    on segment ``seg`` (B, Q) int."""
    K = points.shape[1]
    take = np.take_along_axis
    seg1 = (seg + 1) % K
    y0 = take(points, seg[..., None], axis=1)
    m0 = take(m, seg[..., None], axis=1)
    m1 = take(m, seg1[..., None], axis=1)
    hi = take(h, seg, axis=1)[..., None]
    di = take(delta, seg[..., None], axis=1)
    uu = u[..., None]
    slope = di / hi - hi * (2.0 * m0 + m1) / 6.0
    cubic = (m1 - m0) / (6.0 * hi)
    pos = y0 + uu * (slope + uu * (0.5 * m0 + uu * cubic))
    d1 = slope + uu * (m0 + 3.0 * uu * cubic)
    return pos, d1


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
    pos, _ = _spline_eval(cp, delta, h, m, seg, u)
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
    """Exact convex-hull area (B,) of B point sets (B, M, 2), vectorised over B.

    Quickhull on points sorted by angle about their mean (which lies inside the hull): the extreme
    points in ``HULL_DIRECTIONS`` directions are hull vertices and split each row into angular
    intervals; in every round, each interval's point farthest outside the chord between its two
    bracketing hull vertices becomes a hull vertex, and points on the inner side of that chord
    (inside the triangle the chord makes with the mean) are dropped. A round is a few flat array
    operations over the points still in play plus a segmented max (``np.maximum.reduceat``);
    rounds stop when no point is undecided, about log2(M / HULL_DIRECTIONS) + 2 for a smooth grain.
    """
    p = np.asarray(points, dtype=np.float64)
    B, M, _ = p.shape
    q = p - p.mean(axis=1, keepdims=True)
    dirs = np.linspace(0.0, 2.0 * np.pi, HULL_DIRECTIONS, endpoint=False)
    support = np.einsum("bmk,kd->bdm", q, np.stack([np.cos(dirs), np.sin(dirs)]))
    is_hull = np.zeros((B, M), dtype=bool)
    is_hull[np.arange(B)[:, None], np.argmax(support, axis=2)] = True
    # Sort by angle, each row rotated to start at a hull vertex, so no interval wraps inside a row.
    ang = np.arctan2(q[..., 1], q[..., 0])
    ang0 = np.where(is_hull, ang, np.inf).min(axis=1, keepdims=True)
    # Hull vertices first among points at the same angle (so a row never starts inside the hull).
    order = np.lexsort((~is_hull, (ang - ang0) % (2.0 * np.pi)), axis=1)
    flat = (order + (np.arange(B) * M)[:, None]).ravel()
    x, y = q[..., 0].ravel()[flat], q[..., 1].ravel()[flat]
    hull = is_hull.ravel()[flat]
    # The row start must be a hull vertex even if two extreme points tie at the same angle.
    hull[np.arange(B) * M] = True
    row = np.repeat(np.arange(B), M)
    undecided = ~hull
    for _ in range(M):
        starts = np.flatnonzero(hull)
        lengths = np.diff(np.append(starts, len(x)))
        srow = row[starts]
        first = np.append(True, srow[1:] != srow[:-1])  # first hull vertex of each row
        head = np.maximum.accumulate(np.where(first, starts, 0))
        nxt = np.where(np.append(~first[1:], False), np.append(starts[1:], 0), head)
        ax, ay = np.repeat(x[starts], lengths), np.repeat(y[starts], lengths)
        bx, by = np.repeat(x[nxt], lengths), np.repeat(y[nxt], lengths)
        out = (x - ax) * (by - ay) - (y - ay) * (bx - ax)  # > 0: right of a->b, i.e. outside
        undecided &= out > 0.0
        if not undecided.any():
            break
        out = np.where(undecided, out, -np.inf)
        seg_max = np.repeat(np.maximum.reduceat(out, starts), lengths)
        new = undecided & (out == seg_max)
        hull |= new
        keep = hull | (undecided & ~new)
        x, y, row, hull = x[keep], y[keep], row[keep], hull[keep]
        undecided = ~hull
    starts = np.flatnonzero(hull)
    srow = row[starts]
    first = np.append(True, srow[1:] != srow[:-1])
    head = np.maximum.accumulate(np.where(first, starts, 0))
    nxt = np.where(np.append(~first[1:], False), np.append(starts[1:], 0), head)
    cross = x[starts] * y[nxt] - x[nxt] * y[starts]
    return 0.5 * np.bincount(srow, weights=cross, minlength=B)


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


def _ball_matrix(pi: np.ndarray, ni: np.ndarray, pj: np.ndarray) -> np.ndarray:
    """`_ball_radius` for pi, ni (B, Q, 2) and pj (B, J, 2) -> (B, Q, J), written with two matrix
    products, |d|^2 = |pi|^2 + |pj|^2 - 2 pi.pj and 2 n.d = 2 n.pj - 2 n.pi (on centred curves
    float64 keeps the cancellation at ~1e-12 relative)."""
    pjt = np.swapaxes(pj, 1, 2)
    num = (np.einsum("bqk,bqk->bq", pi, pi)[..., None] - 2.0 * np.matmul(pi, pjt)) + np.einsum(
        "bjk,bjk->bj", pj, pj
    )[:, None]
    den = np.matmul(2.0 * ni, pjt) - 2.0 * np.einsum("bqk,bqk->bq", ni, pi)[..., None]
    # Round-off makes num and den of the tangent point itself (and of points on its tangent line)
    # tiny and of either sign; a real constraint has den ~ kappa h^2 >> 1e-10 of the size^2.
    tol = 1e-10 * np.einsum("bjk,bjk->b", pj, pj)[:, None, None] / pj.shape[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > tol, np.maximum(num, 0.0) / den, np.inf)  # behind the tangent: +inf


def _ball_radius(pi: np.ndarray, ni: np.ndarray, pj: np.ndarray) -> np.ndarray:
    """Shrinking-ball radii: for tangent points ``pi`` (..., Q, 2) with inward unit normals ``ni``
    and constraint points ``pj`` (..., J, 2), the radius (..., Q, J) of the largest circle tangent at
    pi containing pj (inf where pj lies behind the tangent line)."""
    dx = pj[..., None, :, 0] - pi[..., :, None, 0]
    dy = pj[..., None, :, 1] - pi[..., :, None, 1]
    den = ni[..., :, None, 0] * dx + ni[..., :, None, 1] * dy
    num = dx * dx + dy * dy
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0.0, num / (2.0 * den), np.inf)


def _interp_boundary(p: np.ndarray, n: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit normal at fractional index ``s`` (B, ...) along the polygon, linearly between
    samples (normals renormalised)."""
    M = p.shape[1]
    lo = np.floor(s).astype(np.int64)
    f = (s - lo)[..., None]
    lo %= M
    hi = (lo + 1) % M
    B = p.shape[0]
    rows = np.arange(B).reshape((B,) + (1,) * (s.ndim - 1))
    pt = p[rows, lo] * (1 - f) + p[rows, hi] * f
    nn = n[rows, lo] * (1 - f) + n[rows, hi] * f
    nn /= np.linalg.norm(nn, axis=-1, keepdims=True)
    return pt, nn


def _best_tangent(
    p: np.ndarray, nrm: np.ndarray, jf: np.ndarray, s: np.ndarray, half: float, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Search fractional tangent positions s + linspace(-half, half, steps) (s: (B, C)) for the
    largest ball against the points of index ``jf`` (B, C, J); returns the best s and radius (B, C).

    Points within ``OWN_GAP`` samples of the tangent point are left out: between samples the
    interpolated tangent line cuts the polygon's chords, and they would collapse the ball. The
    curvature limit they stand for is still seen through the points just beyond the gap."""
    B, M = p.shape[:2]
    ss = s[..., None] + np.linspace(-half, half, steps)  # (B, C, S)
    pt, nn = _interp_boundary(p, nrm, ss)
    pj = p[np.arange(B)[:, None, None], jf]  # (B, C, J, 2)
    r = _ball_radius(pt, nn, pj)  # (B, C, S, J)
    gap = np.abs(jf[:, :, None, :] - ss[..., None]) % M
    r = np.where(np.minimum(gap, M - gap) < OWN_GAP, np.inf, r)
    r = r.min(axis=-1)
    k = np.argmax(r, axis=-1)[..., None]
    return np.take_along_axis(ss, k, axis=-1)[..., 0], np.take_along_axis(r, k, axis=-1)[..., 0]


def batch_inscribed_radius(points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radius (B,) and centre (B, 2) of the largest circle inside each closed polygon ``points``
    (B, M, 2), given the inward unit normals (B, M, 2) of the smooth curve at the points.

    Shrinking balls (see the module docstring): a coarse pass, every ``si``-th tangent point against
    every ``sj``-th point, picks the two best tangent points from distinct places (two lobes of a
    bean may nearly tie) and, for each, the six most constraining places on the boundary; the tangent
    point then moves in steps of 1, 1/10 and 1/100 point spacing against full-resolution windows
    about those places. The exact distance from each centre to the polygon is the radius (so the
    circle is truly inscribed); the nearest place to the centre joins the constraints and the search
    runs once more, which catches a constraint the coarse pass ranked too low.
    """
    p, nrm = points, normals
    B, M, _ = p.shape
    si = max(1, M // 64)
    sj = max(1, M // 128)
    I = np.arange(0, M, si)
    J = np.arange(0, M, sj)
    rc = _ball_matrix(p[:, I], nrm[:, I], p[:, J])  # (B, nI, nJ)
    r_i = rc.min(axis=2)
    r_i = np.where(np.isfinite(r_i), r_i, 0.0)
    best = np.argmax(r_i, axis=1)
    nI, nJ = len(I), len(J)
    gap = np.abs(np.arange(nI)[None, :] - best[:, None])
    gap = np.minimum(gap, nI - gap)
    second = np.argmax(np.where(gap > 2, r_i, -np.inf), axis=1)
    cand = np.stack([best, second], axis=1)  # (B, 2) coarse tangent indices
    rows = np.arange(B)[:, None]
    rj = rc[rows, cand]  # (B, 2, nJ)
    jj = np.arange(nJ)
    picks = []
    for _ in range(6):  # non-maximum suppression: six distinct constraining places
        k = np.argmin(rj, axis=2)
        picks.append(J[k])
        dist = np.abs(jj[None, None, :] - k[..., None])
        rj = np.where(np.minimum(dist, nJ - dist) <= 2, np.inf, rj)
    window = np.arange(-sj - 1, sj + 2)
    jf = (np.stack(picks, axis=2)[..., None] + window).reshape(B, 2, -1) % M
    s = I[cand].astype(np.float64)
    best_dist = np.full((B, 2), -np.inf)
    best_centre = np.zeros((B, 2, 2))
    for sweep in range(2):
        s, _ = _best_tangent(p, nrm, jf, s, float(si), 2 * si + 1)
        s, _ = _best_tangent(p, nrm, jf, s, 1.0, 21)
        s, r = _best_tangent(p, nrm, jf, s, 0.1, 21)
        pt, nn = _interp_boundary(p, nrm, s)
        centres = pt + np.where(np.isfinite(r), np.maximum(r, 0.0), 0.0)[..., None] * nn  # (B, 2, 2)
        # The nearest edge away from the tangent point is the constraint most likely missed.
        gap = np.abs(np.arange(M)[None, None, :] - s[..., None]) % M
        own = np.minimum(gap, M - gap) < OWN_GAP + len(window)
        dist, edge = _point_segment_distance(centres, p, skip=own)
        # A centre outside the polygon (only for degenerate input) scores 0.
        dist = np.where(_inside(centres, p), dist, 0.0)
        better = dist > best_dist
        best_dist = np.where(better, dist, best_dist)
        best_centre = np.where(better[..., None], centres, best_centre)
        if sweep == 0:
            jf = np.concatenate([jf, (edge[..., None] + window) % M], axis=2)
    dist, centres = best_dist, best_centre
    pick = np.argmax(dist, axis=1)
    return dist[np.arange(B), pick], centres[np.arange(B), pick]


def _analyse(curves: np.ndarray, corner_window: int, sharp_ratio: float) -> dict[str, np.ndarray]:
    """Everything about B curves (B, M, 2): the summary descriptors and the per-point radius of
    curvature ``rho`` (B, M) and ``corner`` mask (B, M)."""
    p = np.asarray(curves, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2:
        raise ShapeError(f"curves must be a (B, M, 2) array, got shape {p.shape}")
    B, M, _ = p.shape
    if M < 3:
        raise ShapeError(f"a closed curve needs at least 3 points, got {M}")
    # Translation invariance up to round-off, and no precision loss far from the origin.
    p = p - p.mean(axis=1, keepdims=True)
    delta, h, m = _spline_system(p)
    m1 = np.roll(m, -1, axis=1)
    d1 = delta / h[..., None] - h[..., None] * (2.0 * m + m1) / 6.0  # spline derivative at the knots
    speed = np.hypot(d1[..., 0], d1[..., 1])
    cross = d1[..., 0] * m[..., 1] - d1[..., 1] * m[..., 0]
    area, ixx, iyy, ixy = _moments(p)
    orient = np.where(area >= 0.0, 1.0, -1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = orient[:, None] * cross / speed**3  # > 0 where the boundary is convex
        rho = np.where(kappa != 0.0, 1.0 / np.abs(kappa), np.inf)
        tangent = d1 / speed[..., None]
    normal = orient[:, None, None] * np.stack([-tangent[..., 1], tangent[..., 0]], axis=-1)  # inward
    r_max, centre = batch_inscribed_radius(p, normal)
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
    A = _aspect_from_moments(ixx, iyy, ixy)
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
    mid, _ = _spline_eval(p, delta, h, m, seg, 0.5 * h)
    chord_mid = p + 0.5 * delta
    return np.hypot(*(mid - chord_mid)[0].T)


def boundary_points(vertices: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """The ``n`` points (n, 2) on the periodic cubic spline that follows polygon ``vertices`` (V, 2).

    Knots start at the vertices; edges the spline leaves by more than ``SPLINE_TOLERANCE *
    sqrt(area)`` get a knot at their midpoint, repeatedly (at most until edges are perimeter / (4n)
    long); the points are then uniform in the spline's chord-length parameter, starting at vertex 0.
    A polygon of exactly ``n`` evenly spaced vertices is returned as it is. Same winding as the input.
    """
    v = _check_vertices(vertices)
    area = abs(polygon_area(v))
    if area == 0.0:
        raise ShapeError("polygon has zero area; give at least 3 vertices that are not collinear")
    edges = np.hypot(*(np.roll(v, -1, axis=0) - v).T)
    if len(v) == n and edges.max() <= EVEN_SPACING * edges.mean():
        return v.copy()
    tol = SPLINE_TOLERANCE * np.sqrt(area)
    min_edge = edges.sum() / (4.0 * n)
    knots = v
    for _ in range(40):
        dep = _spline_departure(knots)
        e = np.hypot(*(np.roll(knots, -1, axis=0) - knots).T)
        split = (dep > tol) & (e > min_edge)
        if not split.any():
            break
        mids = knots + 0.5 * (np.roll(knots, -1, axis=0) - knots)
        # Interleave: each knot followed by its edge's midpoint where that edge is split.
        out = np.empty((len(knots) + int(split.sum()), 2))
        pos = np.arange(len(knots)) + np.concatenate([[0], np.cumsum(split)[:-1]])
        out[pos] = knots
        out[pos[split] + 1] = mids[split]
        knots = out
    return batch_spline(knots[None], n)[0]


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
    pts = boundary_points(grain.vertices, n_points)
    d = _analyse(pts[None], corner_window, sharp_ratio)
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
