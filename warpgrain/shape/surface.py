"""Exact signed distance to a grain's polygon near its surface, for the level-set narrowphase.

Why: the bilinear interpolant of a signed-distance grid is exact on flat faces but on a surface of
radius of curvature r it errs by up to ~h^2 / (8 r) (4e-4 m for the area-6 m^2 disk at h = d/40),
while the static overlaps of a packing at k_n = 1e11 are 1e-6 to 1e-4 m: contacts that the polygons
make are invisible to the grid. Near the surface the engine therefore replaces the grid's value by
the exact distance to the polygon's edges, looked up in a short list of candidate edges per grid
cell (`cell_edge_ranges`), and keeps the bilinear value only to screen out nodes far from contact.

Candidate edges of a cell are exact, not heuristic: for a query point q in a cell of centre c and
half-diagonal rho, the edge nearest to q is at distance <= d(q, e_c) <= |phi(c)| + rho from q
(e_c the edge nearest to c), hence at distance <= |phi(c)| + 2 rho from c. Every edge within that
distance of c is a candidate; the candidates are stored as one cyclic range of edge indices (the
smallest that covers them all).
"""

from __future__ import annotations

import numpy as np

from warpgrain.shape.levelset import LevelSet


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (N, E) from points (N, 2) to segments a->b (E, 2), and the parameter t (N, E)."""
    ab = b - a
    len2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    d = points[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nek,ek->ne", d, ab) / len2, 0.0, 1.0)
    diff = d - t[..., None] * ab[None]
    return np.sqrt(np.sum(diff * diff, axis=-1)), t


def vertex_pseudonormals(vertices: np.ndarray) -> np.ndarray:
    """(V, 2) unit outward normals at the vertices of a counter-clockwise polygon: the normalised
    sum of the two adjacent edges' outward normals. The sign of (q - v) . n_v decides inside or
    outside when a vertex v is the closest point (Baerentzen and Aanaes 2005)."""
    v = np.asarray(vertices, dtype=np.float64)
    e = np.roll(v, -1, axis=0) - v
    n_edge = np.stack([e[:, 1], -e[:, 0]], axis=1)
    n_edge /= np.maximum(np.hypot(*n_edge.T), 1e-300)[:, None]
    n = n_edge + np.roll(n_edge, 1, axis=0)  # edge i-1 and edge i meet at vertex i
    return n / np.maximum(np.hypot(*n.T), 1e-300)[:, None]


def exact_phi(vertices: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (N,) m to the counter-clockwise polygon (V, 2) and its gradient (N, 2), the
    unit vector from the closest boundary point (outward). Reference for the engine's kernel."""
    v = np.asarray(vertices, dtype=np.float64)
    q = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    step = max(1, (1 << 20) // max(len(v), 1))
    if len(q) > step:
        parts = [exact_phi(v, q[k : k + step]) for k in range(0, len(q), step)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    a, b = v, np.roll(v, -1, axis=0)
    dist, t = _segment_distance(q, a, b)
    e = np.argmin(dist, axis=1)
    rows = np.arange(len(q))
    te = t[rows, e]
    ab = (b - a)[e]
    closest = a[e] + te[:, None] * ab
    dvec = q - closest
    side = ab[:, 0] * (q[:, 1] - a[e][:, 1]) - ab[:, 1] * (q[:, 0] - a[e][:, 0])  # > 0: left = inside
    vn = vertex_pseudonormals(v)
    at_a = te <= 0.0
    at_b = te >= 1.0
    outside = side < 0.0
    outside = np.where(at_a, np.sum(dvec * vn[e], axis=1) > 0.0, outside)
    outside = np.where(at_b, np.sum(dvec * vn[(e + 1) % len(v)], axis=1) > 0.0, outside)
    sign = np.where(outside, 1.0, -1.0)
    d = dist[rows, e]
    n_edge = np.stack([ab[:, 1], -ab[:, 0]], axis=1) / np.maximum(np.hypot(*ab.T), 1e-300)[:, None]
    grad = np.where((d > 1e-12)[:, None], sign[:, None] * dvec / np.maximum(d, 1e-300)[:, None], n_edge)
    return sign * d, grad


def cyclic_cover(indices: np.ndarray, n: int) -> tuple[int, int]:
    """Smallest cyclic range (start, count) of 0..n-1 that contains every index in ``indices``."""
    idx = np.unique(np.asarray(indices, dtype=np.int64) % n)
    if len(idx) == 0:
        return 0, 0
    if len(idx) == 1:
        return int(idx[0]), 1
    gaps = np.diff(np.concatenate([idx, idx[:1] + n]))  # gap after each index, wrapping
    k = int(np.argmax(gaps))  # leave out the largest gap
    start = int(idx[(k + 1) % len(idx)])
    return start, int(n - gaps[k] + 1)


def cell_edge_ranges(
    vertices: np.ndarray, ls: LevelSet, band: float, subdivide: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Candidate edges of every cell (of the level set's grid, each cell split into ``subdivide``^2)
    whose centre lies within ``band`` m of the surface.

    Returns ``start`` and ``count``, int32 arrays of shape (s (ny - 1) + 1, s (nx - 1) + 1) for
    s = ``subdivide``, in the node layout of that finer grid (same origin, spacing h / s; cell (i, j)
    has node (i, j) as its lower-left corner; the last row and column are unused): the edges
    start .. start + count - 1 (mod V; edge e joins vertex e to vertex e + 1) contain the edge
    nearest to any point of the cell. Cells farther from the surface have count 0. Finer cells give
    shorter lists (the bound is |phi(centre)| + 2 x the cell's half-diagonal).

    Cost: the distance is 1-Lipschitz, so a cell centre c is farther than ``band`` from the surface
    wherever |phi(n)| - |c - n| > band at a corner n of its coarse cell; only the other centres
    (a thin shell around the surface) are measured against every edge.
    """
    v = np.asarray(vertices, dtype=np.float64)
    V = len(v)
    ny0, nx0 = ls.values.shape
    sub = int(subdivide)
    ny, nx = sub * (ny0 - 1) + 1, sub * (nx0 - 1) + 1
    h0 = ls.spacing
    h = h0 / sub
    start = np.zeros((ny, nx), dtype=np.int32)
    count = np.zeros((ny, nx), dtype=np.int32)
    a, b = v, np.roll(v, -1, axis=0)
    # distance of the coarse nodes (not ls.values: the bound must hold for these very vertices)
    gj, gi = np.meshgrid(np.arange(ny0), np.arange(nx0), indexing="ij")
    nodes = np.asarray(ls.origin) + np.stack([gi.ravel(), gj.ravel()], axis=1) * h0
    node_d = np.concatenate([_segment_distance(nodes[k : k + 4096], a, b)[0].min(axis=1)
                             for k in range(0, len(nodes), 4096)]).reshape(ny0, nx0)
    jj, ii = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    cj, ci = jj.ravel(), ii.ravel()
    centres = np.asarray(ls.origin) + (np.stack([ci, cj], axis=1) + 0.5) * h
    lower = np.full(len(centres), -np.inf)
    for dj in (0, 1):
        for di in (0, 1):
            nj, ni = cj // sub + dj, ci // sub + di
            corner = np.asarray(ls.origin) + np.stack([ni, nj], axis=1) * h0
            lower = np.maximum(lower, node_d[nj, ni] - np.hypot(*(centres - corner).T))
    shell = np.nonzero(lower <= band)[0]
    rho = h / np.sqrt(2.0)
    step = max(1, (1 << 20) // max(V, 1))
    for lo in range(0, len(shell), step):
        rows = shell[lo : lo + step]
        dist, _ = _segment_distance(centres[rows], a, b)
        near = dist.min(axis=1)
        keep = near <= band
        rows, dist, near = rows[keep], dist[keep], near[keep]
        s_, k_ = _cyclic_covers(dist <= (near + 2.0 * rho + 1e-12 * h)[:, None])
        start[cj[rows], ci[rows]] = s_
        count[cj[rows], ci[rows]] = k_
    return start, count


def _cyclic_covers(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`cyclic_cover` of every row of a boolean (N, V) mask (each row with at least one True):
    (start, count) int arrays (N,). Ties between equal largest gaps go to the first, as there."""
    n_rows, V = mask.shape
    if n_rows == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    idx = np.arange(V)
    big = 2 * V
    # next_true[:, j]: the first True at or after column j (big if none)
    next_true = np.minimum.accumulate(np.where(mask, idx, big)[:, ::-1], axis=1)[:, ::-1]
    first = next_true[:, 0]
    after = np.concatenate([next_true[:, 1:], np.full((n_rows, 1), big)], axis=1)
    after = np.where(after >= big, first[:, None] + V, after)  # wrap around to the first True
    gaps = np.where(mask, after - idx, -1)
    k = np.argmax(gaps, axis=1)
    rows = np.arange(n_rows)
    gap = gaps[rows, k]
    return after[rows, k] % V, V - gap + 1


def bilinear_error_bound(vertices: np.ndarray, ls: LevelSet, band: float, samples_per_cell: int = 4) -> float:
    """Largest |bilinear - exact| of phi, m, over a sub-grid of points in the cells within ``band``
    of the surface (``samples_per_cell``^2 per cell, corners excluded). The engine screens nodes
    with it: a node whose bilinear phi exceeds (threshold + this) cannot be within the threshold."""
    ny, nx = ls.values.shape
    h = ls.spacing
    f = (np.arange(samples_per_cell) + 0.5) / samples_per_cell
    fx, fy = np.meshgrid(f, f)
    jj, ii = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    cells = np.stack([ii.ravel(), jj.ravel()], axis=1)
    near = np.abs(ls.values[:-1, :-1].ravel()) <= band + 2.0 * h
    cells = cells[near]
    pts = np.asarray(ls.origin) + (cells[:, None, :] + np.stack([fx.ravel(), fy.ravel()], axis=1)[None]) * h
    pts = pts.reshape(-1, 2)
    exact, _ = exact_phi(vertices, pts)
    keep = np.abs(exact) <= band
    if not np.any(keep):
        return 0.0
    return float(np.max(np.abs(ls.sample(pts[keep]) - exact[keep])))
