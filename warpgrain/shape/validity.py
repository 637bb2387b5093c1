"""Is a closed curve a usable grain? Self-intersection, bottleneck and sharp-corner checks.

Two faces of the same checks:

- `check_polygon` / `check_grain` raise `ShapeError` with a one-line message naming the problem
  and where it is (for user input, the CLI, the shape library);
- `batch_self_intersects` / `batch_bottleneck` return (B,) booleans for B curves at once (the
  genetic algorithm's cost terms, paper eq. 4), vectorised over B.

Definitions:

- Self-intersection: two edges of the closed polygon that are not neighbours share a point
  (touching counts). On a curve of spline samples this is the polygon of the samples; a loop
  smaller than the sample spacing is not seen.
- Bottleneck: two boundary points closer than ``threshold`` although the boundary between them,
  the shorter way round, is longer than ``BOTTLENECK_ARC_FACTOR * threshold`` (pi by default).
  The arc condition is what "non-adjacent" means: it leaves out the pairs on either side of a
  rounded tip, whose arc is at most pi/2 times their distance, and flags a waist, a neck or a thin
  finger. The paper's threshold is 7 at grain area 300 (Sect. 2.1; ``docs/architecture.md``);
  the scale-free default is ``BOTTLENECK_REL * sqrt(area)`` with BOTTLENECK_REL = 7 / sqrt(300)
  = 0.404. An ellipse of aspect ratio 0.2 (the GA's most elongated target) is not a bottleneck by
  this rule; a peanut
  whose waist is narrower than 0.404 sqrt(area) is; so is a finger thinner than that and longer
  than about 1.5 times its width.
- Sharp corner: a corner (see `warpgrain.shape.descriptors`) with rho / r_max < 0.08.

Cost: the hierarchical tests are exact (no pair is missed: tests compare them with shapely and
with brute force on hundreds of random curves) while testing only a few thousand segment or point
pairs per smooth curve. They run as Warp CPU kernels, one thread per curve, stopping at the first
hit (`batch_*_numpy` are the same tests in vectorised numpy, kept as references); distances are
compared squared and turning angles bounded before they are computed, deciding exactly as the
plain test does. The GA gets the self-intersection test from `batch_descriptors`, which runs it
anyway (the convex hull needs it).
"""

from __future__ import annotations

import math
import os

import numpy as np

from warpgrain.shape.descriptors import CORNER_WINDOW, N_POINTS, SHARP_RATIO, describe_points
from warpgrain.shape.grain import (
    Grain,
    ShapeError,
    _check_vertices,
    polygon_area,
    read_polygon_csv,
    resample_closed,
)

BOTTLENECK_DISTANCE = 7.0
"""The paper's bottleneck distance, at grain area ``BOTTLENECK_AREA``."""
BOTTLENECK_AREA = 300.0
"""The grain area (GA units^2) at which the paper's bottleneck distance applies."""
BOTTLENECK_REL = BOTTLENECK_DISTANCE / math.sqrt(BOTTLENECK_AREA)
"""Scale-free bottleneck distance: threshold = BOTTLENECK_REL * sqrt(area) (0.404)."""
BOTTLENECK_ARC_FACTOR = math.pi
"""Two close points are 'non-adjacent' when the boundary between them is longer than this times
the threshold."""
CHECK_POINTS = 500
"""Points on the boundary at which `check_polygon` looks for bottlenecks."""
CHAIN = 10
"""Edges per chain in the hierarchical self-intersection test."""


def bottleneck_threshold(area: float | np.ndarray) -> float | np.ndarray:
    """The scale-free bottleneck distance for a grain of ``area`` (length^2) -> length."""
    return BOTTLENECK_REL * np.sqrt(np.abs(area))


# =============================================================================== segment tests
def _segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Do segments a-b and c-d (arrays (..., 2)) share a point (touching and overlap count)?"""

    def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (
            r[..., 0] - p[..., 0]
        )

    o1, o2 = orient(a, b, c), orient(a, b, d)
    o3, o4 = orient(c, d, a), orient(c, d, b)
    # The bounding-box test settles the collinear case (all four orientations zero).
    box = np.all((np.minimum(a, b) <= np.maximum(c, d)) & (np.minimum(c, d) <= np.maximum(a, b)), axis=-1)
    return (o1 * o2 <= 0.0) & (o3 * o4 <= 0.0) & box


def _pairs_cross(p: np.ndarray, rows: np.ndarray, k1: np.ndarray, k2: np.ndarray) -> np.ndarray:
    """For curves ``p`` (B, M, 2): does edge k1 of curve ``rows`` cross edge k2? Edges that share a
    vertex (or are the same edge) never count. All index arrays broadcast together."""
    M = p.shape[1]
    diff = np.abs(k1 - k2) % M
    neighbours = (diff <= 1) | (diff == M - 1)
    hit = _segments_cross(p[rows, k1], p[rows, (k1 + 1) % M], p[rows, k2], p[rows, (k2 + 1) % M])
    return hit & ~neighbours


def batch_self_intersects(curves: np.ndarray) -> np.ndarray:
    """(B,) bool: does each closed curve (B, M, 2) cross or touch itself?

    The test of `batch_self_intersects_numpy`, run as one compiled Warp CPU kernel (one thread
    per curve, which stops testing at the first crossing).
    """
    p = np.asarray(curves, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2:
        raise ShapeError(f"curves must be a (B, M, 2) array, got shape {p.shape}")
    if -(-p.shape[1] // CHAIN) < 4:
        return batch_self_intersects_numpy(p)
    from warpgrain.shape import _kernels

    return _kernels.self_intersects(_kernels.centre(p)[0], CHAIN)


def batch_self_intersects_numpy(curves: np.ndarray) -> np.ndarray:
    """(B,) bool: does each closed curve (B, M, 2) cross or touch itself? (vectorised numpy)

    Exact for the polygon of the points, and hierarchical so that a smooth curve costs O(M):
    the edges are cut into chains of ``CHAIN`` edges. Two chains that are not neighbours can only
    cross if their bounding circles (about the chord midpoint) overlap; only those pairs have their
    CHAIN x CHAIN edges tested. A pair of neighbouring chains whose total absolute turning is below
    pi is monotone in some direction, hence simple; only the others (tight loops) are tested edge
    by edge.
    """
    p = np.asarray(curves, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2:
        raise ShapeError(f"curves must be a (B, M, 2) array, got shape {p.shape}")
    B, M, _ = p.shape
    result = np.zeros(B, dtype=bool)
    if M < 4:
        return result  # a triangle cannot cross itself
    G = -(-M // CHAIN)
    if G < 4:
        # Short curves: test every pair of edges.
        k1, k2 = np.triu_indices(M, 1)
        return _pairs_cross(p, np.arange(B)[:, None], k1[None], k2[None]).any(axis=1)
    seg = np.minimum(np.arange(G * CHAIN).reshape(G, CHAIN), M - 1)  # (G, L) edge ids, last chain padded
    vid = np.minimum(np.arange(G * CHAIN + 1)[: G * CHAIN].reshape(G, CHAIN), M - 1)
    ends = np.minimum(np.arange(1, G + 1) * CHAIN, M) % M
    chain_pts = np.concatenate([p[:, vid], p[:, ends][:, :, None]], axis=2)  # (B, G, L + 1, 2)
    centre = 0.5 * (p[:, vid[:, 0]] + p[:, ends])  # (B, G, 2)
    radius = np.sqrt(((chain_pts - centre[:, :, None]) ** 2).sum(-1).max(axis=2))  # (B, G)
    # Non-neighbouring chain pairs whose bounding circles overlap.
    g1, g2 = np.triu_indices(G, 2)
    keep = ~((g1 == 0) & (g2 == G - 1))
    g1, g2 = g1[keep], g2[keep]
    gap = np.hypot(*(centre[:, g1] - centre[:, g2]).transpose(2, 0, 1))
    b_idx, pair = np.nonzero(gap <= radius[:, g1] + radius[:, g2])
    if len(b_idx):
        e1 = seg[g1[pair]][:, :, None]  # (n, L, 1)
        e2 = seg[g2[pair]][:, None, :]  # (n, 1, L)
        hit = _pairs_cross(p, b_idx[:, None, None], e1, e2).any(axis=(1, 2))
        result[b_idx[hit]] = True
    # Neighbouring chains: total absolute turning of the two together.
    e = np.roll(p, -1, axis=1) - p  # edge k vectors
    ep = np.roll(e, 1, axis=1)  # edge k - 1
    turn = np.abs(
        np.arctan2(ep[..., 0] * e[..., 1] - ep[..., 1] * e[..., 0], (ep * e).sum(-1))
    )  # at vertex k
    turn_pad = np.concatenate([turn, np.zeros((B, G * CHAIN - M))], axis=1).reshape(B, G, CHAIN)
    per_chain = turn_pad.sum(axis=2)  # vertices g*L .. g*L + L - 1 (a superset of the interior ones)
    pair_turn = per_chain + np.roll(per_chain, -1, axis=1)
    b_idx, g = np.nonzero(pair_turn >= math.pi)
    if len(b_idx):
        both = np.concatenate([seg[g], seg[(g + 1) % G]], axis=1)  # (n, 2L)
        i1, i2 = np.triu_indices(2 * CHAIN, 1)
        hit = _pairs_cross(p, b_idx[:, None], both[:, i1], both[:, i2]).any(axis=1)
        result[b_idx[hit]] = True
    return result


# =============================================================================== bottleneck
def _arc_positions(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative arc length (B, M) at each point and perimeter (B,) of closed polygons."""
    seg = np.hypot(*(np.roll(p, -1, axis=1) - p).transpose(2, 0, 1))
    s = np.concatenate([np.zeros((p.shape[0], 1)), np.cumsum(seg, axis=1)[:, :-1]], axis=1)
    return s, seg.sum(axis=1)


def _arc_gap(si: np.ndarray, sj: np.ndarray, perimeter: np.ndarray) -> np.ndarray:
    d = np.abs(si - sj)
    return np.minimum(d, perimeter - d)


def batch_bottleneck(
    curves: np.ndarray, threshold: float | np.ndarray, arc_factor: float = BOTTLENECK_ARC_FACTOR
) -> np.ndarray:
    """(B,) bool: has each closed curve (B, M, 2) two points closer than ``threshold`` (scalar or
    (B,), length) whose boundary separation (shorter way, along the polygon) exceeds
    ``arc_factor * threshold``?

    The test of `batch_bottleneck_numpy`, run as one compiled Warp CPU kernel (one thread per
    curve, which stops at the first qualifying pair).
    """
    p = np.asarray(curves, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2:
        raise ShapeError(f"curves must be a (B, M, 2) array, got shape {p.shape}")
    from warpgrain.shape import _kernels

    B, M, _ = p.shape
    thr = np.broadcast_to(np.asarray(threshold, dtype=np.float64), (B,))
    s, perim = _arc_positions(p)
    return _kernels.bottleneck(_kernels.centre(p)[0], s, perim, thr, arc_factor, max(1, M // 50))


def batch_bottleneck_numpy(
    curves: np.ndarray, threshold: float | np.ndarray, arc_factor: float = BOTTLENECK_ARC_FACTOR
) -> np.ndarray:
    """`batch_bottleneck` in vectorised numpy: (B,) bool.

    Exact for the curve's points, tested in two levels: every ``M // 50``-th point against every
    other gives the answer where it is clear; only pairs within the coarse spacing of the limits
    are re-tested on full-resolution windows.
    """
    p = np.asarray(curves, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2:
        raise ShapeError(f"curves must be a (B, M, 2) array, got shape {p.shape}")
    B, M, _ = p.shape
    thr = np.broadcast_to(np.asarray(threshold, dtype=np.float64), (B,))
    s, perim = _arc_positions(p)
    step = max(1, M // 50)
    idx = np.arange(0, M, step)
    q, sq = p[:, idx], s[:, idx]
    # Any point lies within `slack` (along the boundary, hence also in space) of a coarse point.
    gaps = np.diff(np.concatenate([sq, perim[:, None]], axis=1), axis=1)
    slack = 0.5 * gaps.max(axis=1)
    dist = np.sqrt(((q[:, :, None] - q[:, None]) ** 2).sum(-1))  # (B, Q, Q)
    arc = _arc_gap(sq[:, :, None], sq[:, None], perim[:, None, None])
    t = thr[:, None, None]
    lim = arc_factor * t
    result = ((dist < t) & (arc > lim)).any(axis=(1, 2))
    sl = slack[:, None, None]
    maybe = (dist < t + 2.0 * sl) & (arc > lim - 2.0 * sl) & ~result[:, None, None]
    maybe &= np.triu(np.ones(dist.shape[1:], dtype=bool), 1)[None]
    b_idx, i, j = np.nonzero(maybe)
    if len(b_idx):
        w = np.arange(-step, step + 1)
        fi = (idx[i][:, None, None] + w[None, :, None]) % M  # (n, W, 1)
        fj = (idx[j][:, None, None] + w[None, None, :]) % M  # (n, 1, W)
        bb = b_idx[:, None, None]
        d = np.sqrt(((p[bb, fi] - p[bb, fj]) ** 2).sum(-1))
        a = _arc_gap(s[bb, fi], s[bb, fj], perim[bb])
        hit = ((d < thr[bb]) & (a > arc_factor * thr[bb])).any(axis=(1, 2))
        result[b_idx[hit]] = True
    return result


def _find_bottleneck(
    points: np.ndarray, threshold: float, arc_factor: float
) -> tuple[int, int, float] | None:
    """The closest qualifying pair (i, j, distance) of one closed curve (M, 2), or None."""
    s, perim = _arc_positions(points[None])
    d = np.sqrt(((points[:, None] - points[None]) ** 2).sum(-1))
    a = _arc_gap(s[0][:, None], s[0][None], perim[0])
    d = np.where((a > arc_factor * threshold) & (d < threshold), d, np.inf)
    k = int(np.argmin(d))
    i, j = divmod(k, len(points))
    return (i, j, float(d[i, j])) if np.isfinite(d[i, j]) else None


# =============================================================================== user-facing
def _fmt(pt: np.ndarray) -> str:
    return f"({pt[0]:.6g}, {pt[1]:.6g})"


def check_polygon(
    vertices: np.ndarray,
    *,
    bottleneck: bool = True,
    sharp_corners: bool = True,
    bottleneck_distance: float | None = None,
    sharp_ratio: float = SHARP_RATIO,
) -> np.ndarray:
    """Raise `ShapeError` unless ``vertices`` (V, 2) is a usable grain boundary; return the cleaned
    vertices (V', 2) (closing and consecutive duplicate vertices dropped).

    Always checked: shape of the array, NaN/inf, at least 3 distinct vertices, non-zero area,
    no self-intersection. Optional: bottleneck (``bottleneck_distance`` in the polygon's units,
    default ``BOTTLENECK_REL * sqrt(area)``) and sharp corners (rho / r_max < ``sharp_ratio``).
    The message names the problem, where it is, and what to do.
    """
    v = _check_vertices(vertices)
    centred = v - v.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] <= 1e-12 * sv[0]:
        raise ShapeError("polygon has zero area: its vertices are collinear; give a closed outline")
    import shapely

    ring = shapely.LinearRing(v)
    if not ring.is_simple:
        from shapely.validation import explain_validity

        reason = explain_validity(shapely.Polygon(v))
        raise ShapeError(
            f"polygon self-intersects ({reason}); "
            "list the vertices once around the outline, without crossings"
        )
    area = polygon_area(v)
    if bottleneck:
        thr = float(bottleneck_threshold(area) if bottleneck_distance is None else bottleneck_distance)
        pts, _ = resample_closed(v, CHECK_POINTS)
        if batch_bottleneck(pts[None], thr)[0]:
            found = _find_bottleneck(pts, thr, BOTTLENECK_ARC_FACTOR)
            i, j, d = found if found is not None else (0, 0, float("nan"))
            raise ShapeError(
                f"polygon has a bottleneck: points {_fmt(pts[i])} and {_fmt(pts[j])} are {d:.4g} apart "
                f"(< {thr:.4g}) but far apart along the outline; widen the neck"
            )
    if sharp_corners:
        full = describe_points(v, N_POINTS, CORNER_WINDOW, sharp_ratio)
        pts = full["points"][0]  # the smoothed curve's points, on which the corners were found
        if full["n_sharp"][0] > 0:
            rho = np.where(full["corner"][0], full["rho"][0], np.inf)
            k = int(np.argmin(rho))
            raise ShapeError(
                f"polygon has {int(full['n_sharp'][0])} sharp corner(s): the sharpest, at {_fmt(pts[k])}, "
                f"has r/r_max = {full['min_corner_ratio'][0]:.3g} < {sharp_ratio}; round it off"
            )
    return v



def read_outline(path: str | os.PathLike) -> np.ndarray:
    """The vertices (V, 2) of a polygon CSV file, checked as every command that takes a grain
    boundary from a user checks it (`check_polygon` without the bottleneck and sharp-corner tests:
    a square is a fine grain): one message for one problem whichever command reads the file."""
    return check_polygon(read_polygon_csv(str(path)), bottleneck=False, sharp_corners=False)

def check_grain(grain: Grain, **options: object) -> None:
    """`check_polygon` on a grain's boundary (same options); raises `ShapeError` if it is unusable."""
    check_polygon(grain.vertices, **options)  # type: ignore[arg-type]
