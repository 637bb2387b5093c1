"""Packing fraction phi and coordination number Z of a 2D packing, as plain functions of arrays.

The method is the paper's (Sect. 3): phi comes from a Voronoi tessellation of the points on the
grains' surfaces. Each surface point owns the region of the plane closer to it than to any other
surface point; a grain's *cell* is the union of its points' regions, i.e. (up to the point
spacing) the set of places closer to that grain's boundary than to any other grain's. Over the
grains of the RVE (see `warpgrain.measure.rve`),

    phi = sum of grain areas / sum of cell areas.

Z is the mean, over the RVE's grains, of the number of *distinct other grains* each one touches
(walls do not count; a grain touching no one counts as 0, so rattlers pull Z down, as in the paper).
Contacts are the pairs that exchange a force (the engine's ``solver.contact_pairs``). A *rattler* is
a grain with fewer than 2 contacts (docs/architecture.md); ``Z_no_rattlers`` is the mean over the RVE grains
that are not rattlers, each with all its contacts (its contacts with rattlers included), which is
Thornton's "mechanical coordination number" (2C - N1) / (N - N0 - N1) restricted to the RVE.

Cross-check of Z (as `phi_clipped` is of phi): the same statistics from a purely geometric count,
the pairs whose exact placed polygons are closer than ``gap_tol`` m (`contacts_by_gap`), and the
number of pairs (with at least one RVE grain) on which the two counts disagree. The tolerance is
the engine's bound on the error of its penetration depth near a surface (``Solver.contact_tolerance``)
when the run layer knows it, else `default_gap_tol`. Geometric pairs with a gap in (0, gap_tol]
may be true near-misses the engine rightly ignores, so ``Z_geometric`` is an upper reading and the
disagreement says how much of Z hangs on contacts lighter than the engine's resolution.

RVE inside the packing (docs/architecture.md): `rve_fit` checks that the circle lies below the free surface
and inside the walls; `measure_packing` reports ``rve_inside`` and by how much it misses.

Nothing here knows about the simulator: a packing is a list of grain shapes (`Grain`, one per
grain *type*), the type of each grain, and each grain's pose. The engine's output plugs straight in
(``model.grain_types``, ``model.type_of_grain``, ``state.numpy()``, ``solver.contact_pairs``).

Boundary treatment (the decisions the paper leaves open):

* **Free surface and the outside of the packing.** A ring of *frame* points is put well outside
  every grain (margin: twice the largest grain diameter). Without it, cells on the outside of the
  packing are unbounded; with it they are bounded but huge, stretching into the empty space. A
  grain whose cell shares an edge with a frame point's cell is *open*: it faces empty space (the
  free surface, a large gap, or the outside of a wall that is not given) and its cell measures
  that emptiness, not the packing. Open grains are left out of phi (both sums) and counted in
  ``n_open``. Z does not need cells and uses every RVE grain.
* **Walls.** When the walls are given (``walls``: lines with an inward normal), every surface
  point within a margin of a wall is mirrored across it. For any place inside the box a real point
  is nearer than its mirror image, so the real cells end exactly on the wall line: a grain resting
  on the floor gets the cell between it and the floor, which is part of the packing's area. Without
  ``walls`` those grains face the frame and are open.
* **Which grains are in the RVE.** A grain belongs to the RVE when its centroid lies inside the
  circle; its whole grain area and whole cell count (no partial grains). The cross-check
  `phi_clipped` instead cuts the grain polygons with the circle itself.

The two phi estimates differ by design in small ways: the Voronoi one sees whole grains and their
cells (a jagged region whose outline follows the grains), the clipped one an exact circle; grain
overlaps (DEM contacts overlap a little) count twice in the Voronoi sum of grain areas and once in
the clipped union; and a circle that crosses a wall or the free surface counts the empty space in
the clipped estimate while the Voronoi one drops open cells. Deep inside a packing they agree to
about 0.01 (the tests check a lattice and the pipeline checks real piles).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import Voronoi, cKDTree

from warpgrain.errors import UserError
from warpgrain.shape.grain import Grain, resample_closed

Wall = tuple[tuple[float, float], tuple[float, float]]
"""A wall line: (a point on it (x, y) m, its inward unit normal (nx, ny)); the packing is on the
side the normal points to."""


def box_walls(width: float, x0: float = 0.0, y0: float = 0.0) -> list[Wall]:
    """The paper's open box as wall lines: floor y = y0, sides x = x0 and x = x0 + width (m)."""
    return [((x0, y0), (0.0, 1.0)), ((x0, y0), (1.0, 0.0)), ((x0 + width, y0), (-1.0, 0.0))]


# =============================================================================== inputs
def _as_packing(
    grains: Sequence[Grain] | Grain,
    positions: np.ndarray,
    angles: np.ndarray,
    type_of_grain: np.ndarray | None,
) -> tuple[list[Grain], np.ndarray, np.ndarray, np.ndarray]:
    """Check and normalise a packing description; returns (types, positions (n,2), angles (n,), type (n,))."""
    types = [grains] if isinstance(grains, Grain) else list(grains)
    if not types:
        raise UserError("a packing needs at least one grain shape")
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    ang = np.asarray(angles, dtype=np.float64).reshape(-1)
    n = len(pos)
    if len(ang) != n:
        raise UserError(f"positions give {n} grains but angles give {len(ang)}; they must match")
    if type_of_grain is None:
        if len(types) != 1:
            raise UserError(
                f"{len(types)} grain shapes given: say which shape each grain has (type_of_grain)"
            )
        tog = np.zeros(n, dtype=np.int64)
    else:
        tog = np.asarray(type_of_grain, dtype=np.int64).reshape(-1)
        if len(tog) != n:
            raise UserError(f"type_of_grain has {len(tog)} entries for {n} grains")
        if n and (tog.min() < 0 or tog.max() >= len(types)):
            raise UserError(f"type_of_grain must lie in [0, {len(types) - 1}]")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(ang))):
        raise UserError("grain positions or angles contain NaN/inf; measure only a finished, stable run")
    return types, pos, ang, tog


def grain_areas(types: Sequence[Grain], type_of_grain: np.ndarray) -> np.ndarray:
    """Area of each grain (n,) float64, m^2, from its type's polygon."""
    return np.array([g.area for g in types], dtype=np.float64)[type_of_grain]


def placed_outlines(
    types: Sequence[Grain], positions: np.ndarray, angles: np.ndarray, type_of_grain: np.ndarray
) -> list[np.ndarray]:
    """Each grain's polygon in the world frame: a list of n arrays (V_k, 2) float64, m."""
    return [types[k].placed(p, a) for k, p, a in zip(type_of_grain, positions, angles, strict=True)]


def surface_points(
    grains: Sequence[Grain] | Grain,
    positions: np.ndarray,
    angles: np.ndarray,
    type_of_grain: np.ndarray | None = None,
    spacing: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points on every grain's surface, placed at its pose.

    ``spacing`` None uses each shape's DEM boundary nodes (``Grain.nodes``, as the paper does);
    a number (m) resamples each outline at that arc-length spacing instead (denser = closer to the
    exact set-Voronoi cell). Returns points (P, 2) float64 m and owner (P,) int64 grain index.
    """
    types, pos, ang, tog = _as_packing(grains, positions, angles, type_of_grain)
    if spacing is not None and not (np.isfinite(spacing) and spacing > 0):
        raise UserError(f"surface point spacing must be a positive length in m, got {spacing}")
    local = []
    for g in types:
        if spacing is None:
            local.append(np.asarray(g.nodes, dtype=np.float64))
        else:
            local.append(resample_closed(g.vertices, max(8, int(np.ceil(g.perimeter / spacing))))[0])
    pts, owner = [], []
    for k, nodes in enumerate(local):
        idx = np.flatnonzero(tog == k)
        if len(idx) == 0:
            continue
        c, s = np.cos(ang[idx]), np.sin(ang[idx])
        # world = R(angle) @ local + position, for all grains of this type at once: (m, N, 2)
        x = c[:, None] * nodes[None, :, 0] - s[:, None] * nodes[None, :, 1] + pos[idx, 0, None]
        y = s[:, None] * nodes[None, :, 0] + c[:, None] * nodes[None, :, 1] + pos[idx, 1, None]
        pts.append(np.stack([x, y], axis=-1).reshape(-1, 2))
        owner.append(np.repeat(idx, len(nodes)))
    if not pts:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(owner)


# =============================================================================== Voronoi cells
@dataclass(frozen=True)
class VoronoiCells:
    """Per-grain Voronoi cells of a packing's surface points."""

    area: np.ndarray
    """(n,) float64, m^2: area of each grain's cell (union of its surface points' regions)."""
    open: np.ndarray
    """(n,) bool: the cell touches the outer frame (faces empty space); its area is meaningless."""


def _frame_points(lo: np.ndarray, hi: np.ndarray, margin: float) -> np.ndarray:
    """Points (F, 2) m on a rectangle ``margin`` outside the box [lo, hi], spaced ~margin / 2."""
    a, b = lo - margin, hi + margin
    nx = max(4, int(np.ceil((b[0] - a[0]) / (0.5 * margin))))
    ny = max(4, int(np.ceil((b[1] - a[1]) / (0.5 * margin))))
    xs = np.linspace(a[0], b[0], nx + 1)
    ys = np.linspace(a[1], b[1], ny + 1)[1:-1]
    return np.concatenate(
        [
            np.c_[xs, np.full_like(xs, a[1])],
            np.c_[xs, np.full_like(xs, b[1])],
            np.c_[np.full_like(ys, a[0]), ys],
            np.c_[np.full_like(ys, b[0]), ys],
        ]
    )


def voronoi_cells(
    points: np.ndarray,
    owner: np.ndarray,
    n_grains: int,
    walls: Sequence[Wall] | None = None,
    margin: float = 1.0,
) -> VoronoiCells:
    """Cell area of each grain from the Voronoi tessellation of its surface points.

    ``points`` (P, 2) m with ``owner`` (P,) grain indices in [0, n_grains); ``walls`` optional wall
    lines (points within ``margin`` m of a wall are mirrored across it, so cells stop at the wall);
    ``margin`` (m) also sets how far outside the points the frame lies: use about two grain
    diameters. Areas come from fanning each point's convex region into triangles from the point
    itself (one triangle per Voronoi edge), so they are exact for the tessellation.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    own = np.asarray(owner, dtype=np.int64).reshape(-1)
    if len(pts) == 0:
        return VoronoiCells(np.zeros(n_grains), np.ones(n_grains, dtype=bool))
    # Exact duplicates (two grains touching node-on-node) would be merged by qhull; keep one copy
    # and split its cell between the owners.
    uniq, inverse, counts = np.unique(pts, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    ghosts = []
    for (px, py), (nx, ny) in walls or ():
        nrm = np.array([nx, ny], dtype=np.float64)
        nrm /= np.linalg.norm(nrm)
        d = (uniq - np.array([px, py])) @ nrm  # signed distance to the wall, > 0 inside
        near = uniq[(d < margin) & (d > 0.0)]
        dn = (near - np.array([px, py])) @ nrm
        ghosts.append(near - 2.0 * dn[:, None] * nrm[None, :])
    mirrored = np.concatenate(ghosts) if ghosts else np.zeros((0, 2))
    allpts = np.concatenate([uniq, mirrored])
    frame = _frame_points(allpts.min(axis=0), allpts.max(axis=0), 2.0 * margin)
    n_real, n_mirror = len(uniq), len(mirrored)
    allpts = np.concatenate([allpts, frame])
    vor = Voronoi(allpts)
    rp = vor.ridge_points  # (R, 2) generator pairs sharing an edge
    rv = np.asarray(vor.ridge_vertices, dtype=np.int64)  # (R, 2), -1 = at infinity
    finite = np.all(rv >= 0, axis=1)
    is_frame = rp >= n_real + n_mirror
    area = np.zeros(len(allpts))
    unbounded = np.zeros(len(allpts), dtype=bool)
    verts = vor.vertices
    for side in (0, 1):
        p = rp[:, side]
        other_frame = is_frame[:, 1 - side]
        real = p < n_real
        np.logical_or.at(unbounded, p[real & (~finite | other_frame)], True)
        ok = real & finite
        a = verts[rv[ok, 0]] - allpts[p[ok]]
        b = verts[rv[ok, 1]] - allpts[p[ok]]
        np.add.at(area, p[ok], 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    point_area = area[:n_real][inverse] / counts[inverse]
    point_open = unbounded[:n_real][inverse]
    cell = np.bincount(own, weights=point_area, minlength=n_grains)
    is_open = np.bincount(own, weights=point_open.astype(np.float64), minlength=n_grains) > 0
    has_points = np.bincount(own, minlength=n_grains) > 0
    return VoronoiCells(area=cell, open=is_open | ~has_points)


# =============================================================================== RVE selection
def rve_center(positions: np.ndarray) -> np.ndarray:
    """Centre of the RVE: the mean grain centroid (2,) m (docs/architecture.md)."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    if len(pos) == 0:
        raise UserError("no grains to measure")
    return pos.mean(axis=0)


def in_circle(positions: np.ndarray, center: np.ndarray, diameter: float) -> np.ndarray:
    """(n,) bool: grain centroid strictly inside the circle of ``diameter`` m about ``center`` (2,)."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    d2 = np.sum((pos - np.asarray(center, dtype=np.float64)) ** 2, axis=1)
    return d2 < (0.5 * diameter) ** 2


# =============================================================================== phi
def phi_voronoi(
    grains: Sequence[Grain] | Grain,
    positions: np.ndarray,
    angles: np.ndarray,
    type_of_grain: np.ndarray | None = None,
    *,
    rve_diameter: float = 50.0,
    center: np.ndarray | None = None,
    walls: Sequence[Wall] | None = None,
    surface_spacing: float | None = None,
) -> tuple[float, int, int]:
    """The paper's phi over the grains whose centroid is in the RVE circle.

    Returns (phi, n_used, n_open): grains whose cells entered the sums and RVE grains left out
    because their cell is open (see the module docstring). phi is NaN when no closed cell is left.
    """
    types, pos, ang, tog = _as_packing(grains, positions, angles, type_of_grain)
    ctr = rve_center(pos) if center is None else np.asarray(center, dtype=np.float64)
    inside = in_circle(pos, ctr, rve_diameter)
    pts, owner = surface_points(types, pos, ang, tog, surface_spacing)
    margin = 2.0 * max(2.0 * g.bounding_radius for g in types)
    cells = voronoi_cells(pts, owner, len(pos), walls=walls, margin=margin)
    use = inside & ~cells.open
    n_open = int(np.count_nonzero(inside & cells.open))
    if not np.any(use):
        return float("nan"), 0, n_open
    areas = grain_areas(types, tog)
    return float(areas[use].sum() / cells.area[use].sum()), int(np.count_nonzero(use)), n_open


def phi_clipped(
    grains: Sequence[Grain] | Grain,
    positions: np.ndarray,
    angles: np.ndarray,
    type_of_grain: np.ndarray | None = None,
    *,
    rve_diameter: float = 50.0,
    center: np.ndarray | None = None,
    circle_segments: int = 1024,
) -> float:
    """Cross-check: area of (union of grain polygons) inside the RVE circle / the circle's area.

    Exact polygon clipping with shapely; the circle is a regular ``circle_segments``-gon (its own
    area is the denominator, so the polygonisation cancels to first order).
    """
    import shapely

    types, pos, ang, tog = _as_packing(grains, positions, angles, type_of_grain)
    ctr = rve_center(pos) if center is None else np.asarray(center, dtype=np.float64)
    r = 0.5 * float(rve_diameter)
    th = np.linspace(0.0, 2.0 * np.pi, circle_segments, endpoint=False)
    circle = shapely.Polygon(np.c_[ctr[0] + r * np.cos(th), ctr[1] + r * np.sin(th)])
    reach = np.array([g.bounding_radius for g in types])[tog]
    near = np.flatnonzero(np.hypot(*(pos - ctr).T) < r + reach)
    if len(near) == 0:
        return 0.0
    polys = np.array([shapely.Polygon(types[tog[i]].placed(pos[i], ang[i])) for i in near], dtype=object)
    polys = shapely.make_valid(polys)  # defensive: a bad outline must not crash a sweep
    solid = shapely.intersection(shapely.union_all(polys), circle)
    return float(solid.area / circle.area)


# =============================================================================== contacts and Z
def unique_pairs(pairs: np.ndarray, n_grains: int) -> np.ndarray:
    """Distinct unordered grain-grain pairs (m', 2) int64, i < j, from contact pairs (m, 2).

    Rows naming a wall (an index < 0 or >= n_grains) or a grain with itself are dropped; several
    contacts between the same two grains (non-convex shapes) count once.
    """
    p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    keep = (p >= 0).all(axis=1) & (p < n_grains).all(axis=1) & (p[:, 0] != p[:, 1])
    p = np.sort(p[keep], axis=1)
    return np.unique(p, axis=0) if len(p) else p


def contact_degree(pairs: np.ndarray, n_grains: int) -> np.ndarray:
    """(n,) int64: number of distinct other grains each grain touches."""
    p = unique_pairs(pairs, n_grains)
    return np.bincount(p.reshape(-1), minlength=n_grains).astype(np.int64)


def coordination(pairs: np.ndarray, n_grains: int, members: np.ndarray | None = None) -> float:
    """Z: mean number of distinct grains touched, over ``members`` ((n,) bool; None = all grains).

    Neighbours outside the members still count. NaN when there are no members.
    """
    deg = contact_degree(pairs, n_grains)
    sel = deg if members is None else deg[np.asarray(members, dtype=bool)]
    return float(sel.mean()) if len(sel) else float("nan")


def contacts_by_gap(
    grains: Sequence[Grain] | Grain,
    positions: np.ndarray,
    angles: np.ndarray,
    tol: float,
    type_of_grain: np.ndarray | None = None,
) -> np.ndarray:
    """Grain pairs (m, 2) int64 (i < j) whose polygons are closer than ``tol`` m (or overlap).

    For constructed packings, where there is no simulator to report contacts. Exact for polygons
    (shapely's polygon-polygon distance, 0 when they overlap), after a bounding-circle cull.
    """
    import shapely

    types, pos, ang, tog = _as_packing(grains, positions, angles, type_of_grain)
    if not (np.isfinite(tol) and tol >= 0):
        raise UserError(f"contact gap tolerance must be >= 0 m, got {tol}")
    reach = np.array([g.bounding_radius for g in types])[tog]
    cand = cKDTree(pos).query_pairs(2.0 * float(reach.max()) + tol, output_type="ndarray").reshape(-1, 2)
    cand = cand[
        np.hypot(*(pos[cand[:, 0]] - pos[cand[:, 1]]).T) <= reach[cand[:, 0]] + reach[cand[:, 1]] + tol
    ]
    if len(cand) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    polys = np.array([shapely.Polygon(v) for v in placed_outlines(types, pos, ang, tog)], dtype=object)
    gap = shapely.distance(polys[cand[:, 0]], polys[cand[:, 1]])
    out = np.sort(cand[gap <= tol], axis=1)
    return out[np.lexsort((out[:, 1], out[:, 0]))]


RATTLER_CONTACTS = 2
"""A grain with fewer contacts than this (with other grains; walls do not count) is a rattler
(docs/architecture.md): it carries no load through the packing, at most leans on one neighbour."""
GAP_TOL_FRACTION = 1e-3
"""`default_gap_tol` = this x the smallest equivalent diameter of the grain types: the fallback
gap tolerance of the geometric contact count when the engine does not state its own bound
(``Solver.contact_tolerance``). At the paper's 2.76 m grains it is 2.8 mm, the order of the
level set's interpolation error on a curved surface at h = d / 40 (h^2 / 8R ~ 0.4 mm) times a
safety factor, and far above the static overlaps at the paper's stiffness (1e-6 .. 1e-4 m)."""


def rattler_mask(degree: np.ndarray) -> np.ndarray:
    """(n,) bool: grains with fewer than `RATTLER_CONTACTS` contacts; ``degree`` (n,) int contacts each."""
    return np.asarray(degree).reshape(-1) < RATTLER_CONTACTS


@dataclass(frozen=True)
class CoordinationStats:
    """Z and its rattlers over a set of member grains (see the module docstring)."""

    Z: float
    """Mean number of distinct grains touched, over all members (NaN: no members)."""
    Z_no_rattlers: float
    """The same mean over the members that are not rattlers (NaN: every member is a rattler)."""
    rattlers: int
    """Members with fewer than `RATTLER_CONTACTS` contacts."""
    rattler_fraction: float
    """rattlers / members (NaN: no members)."""


def coordination_stats(degree: np.ndarray, members: np.ndarray | None = None) -> CoordinationStats:
    """Z, Z without rattlers, rattler count and fraction from per-grain contact counts.

    ``degree`` (n,) int: distinct other grains each grain touches (`contact_degree`); ``members``
    (n,) bool: the grains averaged over (the RVE's; None = all). Contacts with non-members count.
    """
    deg = np.asarray(degree, dtype=np.int64).reshape(-1)
    sel = deg if members is None else deg[np.asarray(members, dtype=bool).reshape(-1)]
    if len(sel) == 0:
        return CoordinationStats(float("nan"), float("nan"), 0, float("nan"))
    rattle = rattler_mask(sel)
    keep = sel[~rattle]
    return CoordinationStats(
        Z=float(sel.mean()),
        Z_no_rattlers=float(keep.mean()) if len(keep) else float("nan"),
        rattlers=int(np.count_nonzero(rattle)),
        rattler_fraction=float(np.count_nonzero(rattle) / len(sel)),
    )


def default_gap_tol(grains: Sequence[Grain] | Grain) -> float:
    """Fallback gap tolerance, m: `GAP_TOL_FRACTION` x the smallest equivalent diameter of ``grains``."""
    types = [grains] if isinstance(grains, Grain) else list(grains)
    return GAP_TOL_FRACTION * min(g.equivalent_diameter for g in types)


def pair_disagreement(
    pairs_a: np.ndarray, pairs_b: np.ndarray, n_grains: int, members: np.ndarray | None = None
) -> tuple[int, int]:
    """(pairs only in a, pairs only in b): distinct grain pairs, of (m, 2) int contact lists, that one
    count has and the other lacks, among pairs with at least one grain in ``members`` ((n,) bool;
    None = all). Wall rows and duplicates are dropped first (`unique_pairs`)."""

    def keys(pairs: np.ndarray) -> np.ndarray:
        p = unique_pairs(pairs, n_grains)
        if members is not None:
            mem = np.asarray(members, dtype=bool).reshape(-1)
            p = p[mem[p[:, 0]] | mem[p[:, 1]]]
        return p[:, 0] * np.int64(n_grains) + p[:, 1]

    a, b = keys(pairs_a), keys(pairs_b)
    return len(np.setdiff1d(a, b)), len(np.setdiff1d(b, a))


# =============================================================================== RVE inside the packing
def free_surface(
    positions: np.ndarray, x: np.ndarray, half_width: float, max_gap: float
) -> np.ndarray:
    """Height of the packing's free surface above each ``x`` (k,) m, as a grain-centroid height (m).

    For each x, the centroids ``positions`` (n, 2) m within ``half_width`` m of it are sorted by
    height and climbed from the bottom; the surface is the last centroid before the first vertical
    gap wider than ``max_gap`` m (or the highest one). Why not the plain maximum: a grain still
    bouncing or perched above the pile would lift it; why not a percentile: it sits below the
    top by a fixed share of the pile's depth. Inside a packing, centroids in a window two grains
    wide are never more than about a grain apart in height, so a gap of two grain sizes means
    empty space. Returns (k,) float64 m; NaN where no centroid is within reach.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    xq = np.asarray(x, dtype=np.float64).reshape(-1)
    out = np.full(len(xq), np.nan)
    for k, xk in enumerate(xq):  # k ~ tens of columns; each a vectorised pass over the grains
        ys = np.sort(pos[np.abs(pos[:, 0] - xk) <= half_width, 1])
        if len(ys) == 0:
            continue
        jumps = np.flatnonzero(np.diff(ys) > max_gap)
        out[k] = ys[jumps[0]] if len(jumps) else ys[-1]
    return out


@dataclass(frozen=True)
class RveFit:
    """Where an RVE circle stands against the packing's boundary (`rve_fit`)."""

    inside: bool
    """The circle lies below the free surface and inside the walls (or, without walls, within the
    centroids' extent on the sides and below)."""
    margin: float
    """m: smallest clearance between the circle and that boundary; negative = it crosses it."""
    miss: float
    """m: max(0, -margin), how far the circle reaches beyond the packing at its worst point."""
    limit: str
    """The boundary that sets ``margin``: "free surface", "floor", "wall" or "edge"."""
    surface_height: float
    """m: the free-surface height (a centroid height, see `free_surface`) above the centre."""


def rve_fit(
    positions: np.ndarray,
    reach: np.ndarray | float,
    center: np.ndarray,
    diameter: float,
    walls: Sequence[Wall] | None = None,
) -> RveFit:
    """Does the RVE circle (``center`` (2,) m, ``diameter`` m) lie inside the packing?

    ``positions`` (n, 2) m grain centroids; ``reach`` (n,) or scalar m, grains' bounding radii
    (they set the surface's column width and gap rule). Free surface: at columns half a bounding
    radius apart across the circle, its upper arc must stay below `free_surface` (the top
    centroids, so the circle's top is at least a grain radius inside the solid). Walls (given):
    the circle's distance to each wall line >= its radius (the floor is a wall). Without walls, the
    sides and bottom are the centroids' extent. The clearance is measured in the vertical (surface)
    or normal (walls) direction, m.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    size = float(np.max(reach))  # a grain's bounding radius, m
    ctr = np.asarray(center, dtype=np.float64).reshape(2)
    r = 0.5 * float(diameter)
    # Columns on a fixed grid about the centre (half a grain apart), not spread over the span: a
    # smaller circle is then tested at a subset of the same columns, so being inside is monotone
    # in the diameter (`largest_inside_diameter` bisects on it).
    step = 0.5 * size
    half = int(np.floor(r / step))
    dx = step * np.arange(-half, half + 1)  # odd count: the middle column is the centre's x
    arc = ctr[1] + np.sqrt(np.maximum(r * r - dx * dx, 0.0))
    surf = free_surface(pos, ctr[0] + dx, half_width=2.0 * size, max_gap=4.0 * size)
    surf = np.where(np.isnan(surf), pos[:, 1].min(), surf)  # no grain there: nothing to stand under
    limits: list[tuple[float, str]] = [(float(np.min(surf - arc)), "free surface")]
    if walls:
        for (px, py), (nx, ny) in walls:
            nrm = np.array([nx, ny], dtype=np.float64)
            nrm /= np.linalg.norm(nrm)
            d = float((ctr - np.array([px, py])) @ nrm)
            limits.append((d - r, "floor" if nrm[1] > 0.7 else "wall"))
    else:
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        limits += [(ctr[0] - r - lo[0], "edge"), (hi[0] - ctr[0] - r, "edge"), (ctr[1] - r - lo[1], "edge")]
    margin, limit = min(limits, key=lambda t: t[0])
    return RveFit(
        inside=bool(margin >= 0.0),
        margin=float(margin),
        miss=float(max(0.0, -margin)),
        limit=limit,
        surface_height=float(surf[half]),
    )


def largest_inside_diameter(
    positions: np.ndarray,
    reach: np.ndarray | float,
    center: np.ndarray,
    d_max: float,
    walls: Sequence[Wall] | None = None,
) -> float:
    """The largest RVE diameter (m, <= ``d_max``) about ``center`` that `rve_fit` finds inside; 0.0
    when none is. Bisection to 1e-3 of ``d_max``: a smaller circle about the same centre is inside
    a larger one, so being inside is monotone in the diameter."""
    if rve_fit(positions, reach, center, d_max, walls).inside:
        return float(d_max)
    lo, hi = 0.0, float(d_max)
    while hi - lo > 1e-3 * d_max:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rve_fit(positions, reach, center, mid, walls).inside else (lo, mid)
    return lo


# =============================================================================== all at once
@dataclass(frozen=True)
class PackingMeasurement:
    """What `measure_packing` finds; ``as_dict()`` is JSON-ready."""

    phi: float
    """Packing fraction, Voronoi method (the paper's), over closed cells of RVE grains."""
    phi_clipped: float
    """Cross-check: solid area inside the RVE circle / circle area."""
    Z: float
    """Mean number of distinct grains touched by each RVE grain (the paper's; contacts = ``pairs``)."""
    Z_no_rattlers: float
    """Z over the RVE grains that are not rattlers (NaN if all are)."""
    Z_geometric: float
    """Cross-check: Z counting pairs whose exact polygons are within ``gap_tol``."""
    Z_geometric_no_rattlers: float
    """Z_geometric over the RVE grains that are not rattlers by the geometric count."""
    n_grains: int
    """Grains in the packing."""
    n_in_rve: int
    """Grains whose centroid is inside the RVE circle (Z is their mean)."""
    n_phi: int
    """RVE grains whose closed cells entered phi."""
    n_open: int
    """RVE grains left out of phi because their cell faces empty space."""
    rattlers: int
    """RVE grains with fewer than 2 contacts (walls do not count)."""
    rattler_fraction: float
    """rattlers / n_in_rve."""
    rattlers_geometric: int
    """RVE grains with fewer than 2 geometric contacts."""
    gap_tol: float
    """m: gap below which two polygons count as touching in the geometric count."""
    pairs_disagree: int
    """Grain pairs (at least one in the RVE) in one contact count but not the other."""
    pairs_engine_only: int
    """Of those, pairs in ``pairs`` whose polygons are farther apart than ``gap_tol``."""
    pairs_geometric_only: int
    """Of those, pairs within ``gap_tol`` that ``pairs`` lacks."""
    rve_center: tuple[float, float]
    """Centre of the RVE circle, m."""
    rve_diameter: float
    """Diameter of the RVE circle, m."""
    rve_inside: bool
    """The RVE circle lies inside the packing (`rve_fit`); if not, phi and Z are not bulk values."""
    rve_miss_m: float
    """m: how far the circle reaches beyond the packing (0 when inside)."""
    rve_margin_m: float
    """m: signed clearance to the packing's boundary (negative = crosses it)."""
    rve_limit: str
    """The boundary closest to (or crossed by) the circle: free surface, floor, wall or edge."""
    surface_height_m: float
    """m: free-surface height (top centroids) above the RVE centre."""

    def as_dict(self) -> dict:
        """Plain-Python dict (floats, ints, lists) for JSON."""
        d = asdict(self)
        d["rve_center"] = [float(c) for c in self.rve_center]
        return d


def measure_packing(
    grains: Sequence[Grain] | Grain,
    positions: np.ndarray,
    angles: np.ndarray,
    pairs: np.ndarray,
    type_of_grain: np.ndarray | None = None,
    *,
    rve_diameter: float = 50.0,
    center: np.ndarray | None = None,
    walls: Sequence[Wall] | None = None,
    surface_spacing: float | None = None,
    gap_tol: float | None = None,
) -> PackingMeasurement:
    """phi (both ways) and Z (force contacts and geometric) of a packing in the RVE circle.

    ``grains``: the grain types (one `Grain`, or a list indexed by ``type_of_grain`` (n,) int);
    ``positions`` (n, 2) m and ``angles`` (n,) rad: each grain's centroid and rotation from its
    local frame; ``pairs`` (m, 2) int: grain pairs in contact, i.e. exchanging a force (wall rows,
    with an index outside [0, n), are ignored); ``rve_diameter`` m (docs/architecture.md: 50); ``center``
    (2,) m, default the mean centroid; ``walls`` the box's wall lines (see `box_walls`), so cells
    of grains on a wall stop at the wall and the RVE is checked against them; ``surface_spacing``
    m, None = the grains' DEM nodes; ``gap_tol`` m, the geometric count's tolerance (None =
    `default_gap_tol`).
    """
    types, pos, ang, tog = _as_packing(grains, positions, angles, type_of_grain)
    if not (np.isfinite(rve_diameter) and rve_diameter > 0):
        raise UserError(f"RVE diameter must be a positive length in m, got {rve_diameter}")
    tol = default_gap_tol(types) if gap_tol is None else float(gap_tol)
    if not (np.isfinite(tol) and tol >= 0):
        raise UserError(f"contact gap tolerance must be >= 0 m, got {gap_tol}")
    ctr = rve_center(pos) if center is None else np.asarray(center, dtype=np.float64).reshape(2)
    inside = in_circle(pos, ctr, rve_diameter)
    phi, n_phi, n_open = phi_voronoi(
        types,
        pos,
        ang,
        tog,
        rve_diameter=rve_diameter,
        center=ctr,
        walls=walls,
        surface_spacing=surface_spacing,
    )
    n = len(pos)
    deg = contact_degree(pairs, n)
    force = coordination_stats(deg, inside)
    # Geometric count only where it can matter: the RVE grains and every grain that could touch one.
    reach = np.array([g.bounding_radius for g in types])[tog]
    near = np.flatnonzero(np.hypot(*(pos - ctr).T) < 0.5 * rve_diameter + 2.0 * reach.max() + tol)
    geo_pairs = np.zeros((0, 2), dtype=np.int64)
    if len(near) > 1:
        geo_pairs = near[contacts_by_gap(types, pos[near], ang[near], tol, tog[near])]
    geo = coordination_stats(contact_degree(geo_pairs, n), inside)
    engine_only, geometric_only = pair_disagreement(pairs, geo_pairs, n, inside)
    fit = rve_fit(pos, reach, ctr, rve_diameter, walls)
    return PackingMeasurement(
        phi=phi,
        phi_clipped=phi_clipped(types, pos, ang, tog, rve_diameter=rve_diameter, center=ctr),
        Z=force.Z,
        Z_no_rattlers=force.Z_no_rattlers,
        Z_geometric=geo.Z,
        Z_geometric_no_rattlers=geo.Z_no_rattlers,
        n_grains=n,
        n_in_rve=int(np.count_nonzero(inside)),
        n_phi=n_phi,
        n_open=n_open,
        rattlers=force.rattlers,
        rattler_fraction=force.rattler_fraction,
        rattlers_geometric=geo.rattlers,
        gap_tol=tol,
        pairs_disagree=engine_only + geometric_only,
        pairs_engine_only=engine_only,
        pairs_geometric_only=geometric_only,
        rve_center=(float(ctr[0]), float(ctr[1])),
        rve_diameter=float(rve_diameter),
        rve_inside=fit.inside,
        rve_miss_m=fit.miss,
        rve_margin_m=fit.margin,
        rve_limit=fit.limit,
        surface_height_m=fit.surface_height,
    )
