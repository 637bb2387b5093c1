"""Peer comparison: the paper's 900-grain pluviation in a peer engine (pymunk or Box2D) and in warpgrain.

    python benchmarks/peer_pymunk.py [--shape convex|disk|nonconvex] [--peer pymunk|box2d] [--n 900]
        [--preset fast] [--vertices 40] [--decomposition-tol 0.005] [--pymunk-dt 0.0016667]
        [--pymunk-damping 0.1] [--sleep] [--slop 0.01] [--box2d-dt 0.0016667] [--box2d-vertices 16]
        [--box2d-velocity-iterations 8] [--box2d-position-iterations 3] [--t-max 60] [--seed 0]
        [--device cpu] [--engines both|pymunk|peer|warpgrain] [--note TEXT]
        [--out benchmarks/results/peer_pymunk.json] [--md benchmarks/results/peer_pymunk.md]

Both engines start from the *same* gas state: `warpgrain.sim.scenes.pluviation` (the paper's
108 x 402 m open box, 900 grains on a 6 m grid, uniform random orientations and velocities up to
20 m/s, seed ``--seed``) is built once, and the peer's bodies take their positions, angles,
velocities and spins from that warpgrain state. The peer (``--peer``) is pymunk (Chipmunk2D; the
default) or Box2D 2.3.10 (pybox2d, ``import Box2D``). Scenes (``--shape``):

- ``convex`` (default): the library grain at (R, C, A) = (0.5, 1.0, 0.4), realisation 0, as
  pinned in ``benchmarks/scenes/convex.csv`` (area 6 m^2; see speed_vs_error.scene_grain),
  replaced by its convex hull decimated to
  ``--vertices`` hull vertices (a subset of hull vertices, so still convex; pymunk's Poly must be
  convex), rebuilt as a warpgrain `Grain` and scaled back to 6 m^2;
- ``disk``: a pymunk Circle (Box2D: b2CircleShape) of area 6 m^2 against
  ``disk_grain(1.0).scaled_to_area(6.0)``;
- ``nonconvex``: the library grain at (R, C, A) = (0.5, 0.8, 0.8), realisation 0, pinned in
  ``benchmarks/scenes/nonconvex.csv`` (500 vertices, 164 of them reflex, scaled to 6 m^2; R 0.508,
  C 0.816, A 0.802). warpgrain gets that polygon as is. The peer gets ONE body per grain whose
  shapes are a convex decomposition of the same polygon (`convex_pieces`): Chipmunk's own
  ``cpPolylineConvexDecomposition`` (``pymunk.autogeometry.convex_decomposition``) of the closed
  outline at concavity tolerance ``--decomposition-tol`` 0.005 m. It cuts the outline at its
  deepest concavity until every sub-chain is within the tolerance of its convex hull, and the
  pieces are those hulls: 16 pieces, 372 vertices in all (3 to 119 each; 8 of them 4-gons), that
  do not overlap (pairwise intersections 0 up to round-off) and cover the polygon; they bridge
  concavities shallower than 0.005 m, so their union exceeds the polygon by 0.10 % of its area
  (0.006 m^2), nowhere by more than 0.0044 m. An exact tiling (tolerance 0) needs 165 pieces, one
  per edge of the outline's concave chains. pymunk: one ``Poly`` per piece on the body, density
  2650 on each, so the body's mass is 0.10 % and its moment 0.08 % above the polygon's (both
  recorded as ``mass_check``; the centre of gravity is 0.35 mm off the polygon's centroid).
  Box2D: pieces of more than ``b2_maxPolygonVertices`` (16) vertices are fanned into convex pieces
  of <= 16 vertices from their first vertex (`split_convex`; exact, no area change): 37 fixtures
  per body (65 with 8-vertex polygons), density 2650 on each. The piece counts and areas are
  recomputed and stored with every run (``decomposition``).

Material: density 2650 kg/m^3 (pymunk: ``shape.density``; Box2D: fixture density, so mass =
density * area and the moment come from the shapes), mu 0.5, e_n 0.4, g 9.81 m/s^2. Chipmunk combines
a pair's friction and elasticity as the *product* of the two shapes' values (cpArbiterUpdate:
``e = a->e * b->e``), so every pymunk shape (grains and walls) gets friction sqrt(0.5) and elasticity
sqrt(0.4): each pair then has mu 0.5 and restitution 0.4. Box2D 2.3 mixes friction as
sqrt(f1 f2) (``b2MixFriction``) and restitution as max(e1, e2) (``b2MixRestitution``, b2Contact.h;
checked against the installed library), so every Box2D fixture gets friction 0.5 and restitution
0.4. pymunk walls are static segments of radius 1 m, Box2D walls static 2 m thick boxes; in both
the inner faces are the box's floor and sides.

pymunk settings (what a user would pick), each a flag:

- iterations: Chipmunk's default (10). Sleeping off by default (``--sleep`` turns it on; it did
  not make this pour cheaper).
- damping ``--pymunk-damping`` gamma = 0.1/s (space.damping = exp(-0.1) = 0.905). warpgrain's
  presets damp at 1/s, but only grains that touch something; Chipmunk's damping acts on every
  body, free flight included. gamma = 1/s on every body caps the fall at g / gamma = 9.8 m/s
  (grains poured from up to 360 m land at ~10 m/s instead of ~80 m/s, pack looser, phi 0.81 in
  our run) and is therefore *not* comparable; 0.1/s changes a 360 m fall by ~15 % and still
  damps the pile's ring-down. Chipmunk's impulse solver also settles without any damping.
- time step ``--pymunk-dt`` 1/600 s: Chipmunk has no continuous collision detection, and grains
  hit the pile at up to ~85 m/s; at 1/600 s they move 0.14 m per step, 8 % of the grain's width
  (1.75 m), and the pile comes to rest with overlaps <= the slop. 1/300 s (0.28 m per step) also
  came to rest; the sensitivity rows of the results show both.
- ``--slop`` 0.01 m: Chipmunk's default collision_slop (0.1) assumes pixel units and would allow
  3.6 % of a grain diameter of overlap; 0.01 m (0.4 %) is about warpgrain ``fast``'s static
  overlap at the bottom of the pile.

Box2D settings (its defaults unless a flag says otherwise):

- time step ``--box2d-dt`` 1/600 s with Box2D's default 8 velocity and 3 position iterations
  (``--box2d-velocity-iterations``, ``--box2d-position-iterations``); warm starting and continuous
  physics (time of impact against the static walls) on, sub-stepping off, as Box2D ships them.
- damping: ``linearDamping`` = ``angularDamping`` = the same gamma as pymunk's (``--pymunk-damping``,
  alias ``--peer-damping``; 1/s, on every body). Box2D 2.3 applies v *= 1 - gamma dt per step
  (checked), pymunk v *= exp(-gamma dt): the same to O((gamma dt)^2).
- sleeping off (``b2World(doSleep=False)``); ``--sleep`` turns it on (Box2D's fixed 0.5 s
  time-to-sleep; its 0.01 m/s linear tolerance is the rest rule's speed).
- ``convex``: Box2D polygons hold at most ``b2_maxPolygonVertices`` vertices, which pybox2d
  2.3.10 builds as 16 (upstream Box2D 2.3 has 8). The grain is therefore warpgrain's
  ``--vertices`` hull decimated further by the same `decimated_hull` to ``--box2d-vertices``
  (default 16; the greedy decimation makes this the library hull decimated straight to 16),
  re-centred on its own centroid (same orientation) and scaled back to 6 m^2. Box2D then simulates
  a slightly different polygon than warpgrain's: at 16 vertices its area before rescaling is
  5.901 m^2 (98.4 % of the 40-gon's), R 0.34, C 1.0, A 0.422 (the 40-gon: R 0.48, C 1.0,
  A 0.421; R drops as the decimation sharpens the corners), and its moment of inertia is 0.3 %
  below the 40-gon's; ``box2d_settings.polygon`` records it for every run. ``--box2d-vertices 8``
  gives the 8-gon (area before rescaling 5.517 m^2, 91.9 %; R 0.19, A 0.448).
- Box2D rounds every polygon (grains and walls) by a 0.01 m skin (``b2_polygonRadius``); resting
  polygons stop about 0.015 - 0.02 m apart (twice the skin, less up to ``b2_linearSlop`` 0.005 m
  of overlap between the rounded shapes; circles have no skin and overlap by up to that), so the
  shared ``Z_gap`` rule (0.01 m) undercounts its polygon contacts; ``Z_gap_skin`` (gap + twice
  the skin) is reported next to it. Impacts slower than ``b2_velocityThreshold`` (1 m/s) are
  treated as inelastic. Box2D computes in float32 (position resolution ~3e-5 m at 400 m).

What is timed: the stepping loop only (warpgrain: `Solver.run` to rest, kernels compiled
beforehand on a throwaway copy, as benchmarks/bench_step.py does; the peer: ``Space.step`` or
``b2World.Step`` plus the rest check every ``--check-every`` steps, about 1 % of its time). Both stop
with the same rule: the fastest boundary point of any grain (|v| + |omega| r_bound; a sleeping
body counts as 0) below 0.01 m/s for 0.25 s, or ``--t-max`` seconds of simulated time. Both final
packings are measured by the same `warpgrain.measure.packing.measure_packing` call (50 m RVE, the
box's walls), as `run_pluviation` calls it. Z: each engine's own contacts (warpgrain:
`Solver.contact_pairs`; pymunk: grain pairs with an arbiter that has contact points; Box2D: grain
pairs with a touching contact); ``Z_gap``: the same rule for all, exact (warpgrain) polygons closer
than ``--gap`` (0.01 m). Warpgrain's detection applied to the peer's packing
(``Z_warpgrain_detection``) misses most of the peer's contacts: they overlap by less than its
boundary nodes resolve, so it is reported, not used.

Output: one JSON object on stdout. ``--engines both`` stores the run in ``--out`` under
``runs["<shape>/<peer>"]`` (e.g. ``runs["convex/box2d"]``; other entries are kept, and entries of
the older layout keyed by shape alone are read as ``<shape>/pymunk``); ``--engines pymunk`` (kept
from when pymunk was the only peer: it means "the peer only", whichever ``--peer`` is; ``peer`` is
an alias) stores under ``pymunk_variants`` (keyed by its settings); ``--engines warpgrain`` stores
nothing. ``--md`` is rewritten from everything stored (a summary table with one row per scene and
peer, then one section each); both files are written atomically. ``code`` records which warpgrain
was imported and the repository's commit (run with ``PYTHONPATH=DIR`` to time a snapshot). CPU time
(``time.process_time``) is reported next to wall time because the box is shared; Warp's CPU backend,
Chipmunk and Box2D (unthreaded) each use one core. Goal (issue 14): warpgrain ``fast`` takes at most
1.0x the peer's CPU time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from warpgrain.paths import write_text_atomic

ROOT = Path(__file__).resolve().parents[1]
LIBRARY_POINTS = {"convex": (0.5, 1.0, 0.4), "nonconvex": (0.5, 0.8, 0.8)}
"""(R, C, A) grid points of the pinned library grains (``benchmarks/scenes/<scene>.csv``)."""
CONVEX_POINT = LIBRARY_POINTS["convex"]
"""(R, C, A) grid point of the convex elongated grain."""
NONCONVEX_POINT = LIBRARY_POINTS["nonconvex"]
"""(R, C, A) grid point of the non-convex grain."""
SHAPES = ("convex", "disk", "nonconvex")
PEERS = ("pymunk", "box2d")
GRAIN_AREA = 6.0
"""m^2, the paper's grain area."""
GOAL_RATIO = 1.0
"""Issue 14: warpgrain `fast` takes at most this factor of the peer's CPU time."""
WALL_RADIUS = 1.0
"""m: thickness (radius) of pymunk's wall segments and half the thickness of Box2D's wall boxes;
their inner faces lie on the box walls."""
DECOMPOSITION_TOL = 0.005
"""m: concavity tolerance of the non-convex grain's convex decomposition (`convex_pieces`)."""


# ================================================================== shapes
def library_grain(scene: str = "convex"):
    """The library grain of ``scene`` (``"convex"``: grid point `CONVEX_POINT`; ``"nonconvex"``:
    `NONCONVEX_POINT`), realisation 0, area 6 m^2, as pinned for the benchmarks in
    ``benchmarks/scenes/<scene>.csv`` (see `speed_vs_error.scene_grain`: a library rebuild must not
    change a benchmark's scene)."""
    from warpgrain.shape.grain import Grain, read_polygon_csv

    grain = Grain.from_polygon(read_polygon_csv(str(ROOT / "benchmarks" / "scenes" / f"{scene}.csv")))
    return grain.scaled_to_area(GRAIN_AREA)


def decimated_hull(vertices: np.ndarray, n_vertices: int) -> np.ndarray:
    """(k, 2) m: the convex hull of ``vertices`` (V, 2), counter-clockwise, decimated to
    k = min(``n_vertices``, hull size) of its own vertices by Visvalingam-Whyatt: repeatedly drop
    the vertex whose triangle with its two neighbours has the smallest area (the vertex whose removal
    changes the outline least). A subset of a convex polygon's vertices is convex."""
    from scipy.spatial import ConvexHull

    v = np.asarray(vertices, dtype=np.float64)
    hull = v[ConvexHull(v).vertices]  # counter-clockwise in 2D
    keep = list(range(len(hull)))
    while len(keep) > max(3, int(n_vertices)):
        p = hull[keep]
        a, b = np.roll(p, 1, axis=0) - p, np.roll(p, -1, axis=0) - p
        keep.pop(int(np.argmin(np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))))
    return hull[keep]


def peer_grain(shape: str, n_vertices: int = 40):
    """The warpgrain `Grain` both engines use: ``"convex"`` (decimated hull of the library grain),
    ``"disk"`` (a 720-gon of area 6 m^2, a Circle in pymunk) or ``"nonconvex"`` (the pinned
    non-convex library grain as is; the peer gets its `convex_pieces`)."""
    from warpgrain.shape.grain import Grain
    from warpgrain.sim.scenes import disk_grain

    if shape == "disk":
        return disk_grain(1.0).scaled_to_area(GRAIN_AREA)
    if shape == "nonconvex":
        grain = library_grain("nonconvex")
        source = (f"library grain {NONCONVEX_POINT} r0 (benchmarks/scenes/nonconvex.csv), "
                  f"{len(grain.vertices)} vertices")
        return grain.with_resolution(meta={"source": source})
    if shape != "convex":
        raise ValueError(f"unknown shape {shape!r}; choose from {', '.join(SHAPES)}")
    base = library_grain("convex")
    poly = decimated_hull(base.vertices, n_vertices)
    meta = {"source": f"convex hull of library grain {CONVEX_POINT} r0, {len(poly)} vertices"}
    return Grain.from_polygon(poly, meta=meta).scaled_to_area(GRAIN_AREA)


def convex_pieces(vertices: np.ndarray, tol: float = DECOMPOSITION_TOL) -> list[np.ndarray]:
    """Convex pieces (each (k, 2) m, counter-clockwise, strictly convex) of the simple polygon
    ``vertices`` (V, 2), counter-clockwise: Chipmunk's ``cpPolylineConvexDecomposition``
    (``pymunk.autogeometry.convex_decomposition``) of the closed outline at concavity tolerance
    ``tol`` m. The pieces are convex hulls of sub-chains of the outline (their vertices are polygon
    vertices); they do not overlap, cover the polygon and bridge concavities shallower than ``tol``
    (`decomposition_report` measures all of that)."""
    from pymunk.autogeometry import convex_decomposition
    from scipy.spatial import ConvexHull

    v = np.asarray(vertices, dtype=np.float64)
    line = [(float(x), float(y)) for x, y in v]
    pieces = []
    for piece in convex_decomposition([*line, line[0]], float(tol)):
        q = np.array([(p[0], p[1]) for p in piece], dtype=np.float64)
        pieces.append(np.ascontiguousarray(q[ConvexHull(q).vertices]))  # drops the closing repeat
    return pieces


def split_convex(polygon: np.ndarray, max_vertices: int) -> list[np.ndarray]:
    """A convex polygon (k, 2), counter-clockwise, split exactly into convex polygons of at most
    ``max_vertices`` (>= 3) vertices: a fan from its first vertex, each part taking the next
    ``max_vertices - 2`` edges of the outline. Returns ``[polygon]`` when it is small enough."""
    p = np.asarray(polygon, dtype=np.float64)
    n, m = len(p), int(max_vertices)
    if m < 3:
        raise ValueError(f"max_vertices must be >= 3, got {m}")
    if n <= m:
        return [p]
    parts, i = [], 1
    while i < n - 1:
        j = min(i + m - 2, n - 1)
        parts.append(np.vstack([p[:1], p[i : j + 1]]))
        i = j
    return parts


def decomposition_report(pieces: list[np.ndarray], vertices: np.ndarray) -> dict[str, Any]:
    """How well ``pieces`` tile the polygon ``vertices`` (shapely, exact polygons): their number and
    vertex counts, total area against the polygon's (``rel_area_error``), the area they overlap each
    other by (``overlap_area``: sum of the pieces' areas minus their union's), the polygon's area
    they leave uncovered, the area they add outside it and how far outside (``max_excess_m``), and
    whether every piece is convex."""
    import shapely

    poly = shapely.Polygon(np.asarray(vertices, dtype=np.float64))
    parts = [shapely.Polygon(p) for p in pieces]
    union = shapely.union_all(parts)
    total = float(sum(q.area for q in parts))
    excess = union.difference(poly)
    far = 0.0
    if not excess.is_empty:
        pts = shapely.get_coordinates(shapely.segmentize(excess.boundary, 1e-3))
        far = float(shapely.distance(poly, shapely.points(pts)).max())
    convex = all(q.is_valid and q.convex_hull.area - q.area <= 1e-12 * q.area for q in parts)
    return {
        "n_pieces": len(parts),
        "piece_vertices": [len(p) for p in pieces],
        "area_polygon": float(poly.area),
        "area_pieces": total,
        "rel_area_error": total / float(poly.area) - 1.0,
        "overlap_area": total - float(union.area),
        "uncovered_area": float(poly.difference(union).area),
        "excess_area": float(excess.area),
        "max_excess_m": far,
        "all_convex": bool(convex),
    }


def box2d_polygons(shape: str, grain: Any, n_vertices: int | None = None,
                   tol: float = DECOMPOSITION_TOL) -> tuple[list[np.ndarray] | None, dict[str, Any]]:
    """Box2D's fixtures for ``grain`` (warpgrain's, local frame): ``(polygons, info)``.

    ``disk``: ``(None, ...)``, a b2CircleShape of the grain's area. ``convex``: one polygon, the
    grain's vertices decimated by `decimated_hull` to ``n_vertices`` (default
    ``b2_maxPolygonVertices``), re-centred on its own centroid (orientation kept) and scaled to the
    grain's area; ``info["polygon"]`` has its area before rescaling and its R, C, A. ``nonconvex``:
    `convex_pieces` (tolerance ``tol`` m), each fanned by `split_convex` into polygons of at most
    ``n_vertices`` vertices; ``info["decomposition"]`` is their `decomposition_report`."""
    import Box2D

    from warpgrain.shape.descriptors import describe
    from warpgrain.shape.grain import Grain, polygon_moments

    k = int(Box2D.b2_maxPolygonVertices if n_vertices is None else n_vertices)
    if not 3 <= k <= Box2D.b2_maxPolygonVertices:
        raise ValueError(f"Box2D polygons take 3 to {Box2D.b2_maxPolygonVertices} vertices, got {k}")
    if shape == "disk":
        r = math.sqrt(grain.area / math.pi)
        return None, {"box2d_shape": f"b2CircleShape, radius {r:.6f} m (area {grain.area:.4f} m^2)"}
    if shape == "nonconvex":
        pieces = convex_pieces(grain.vertices, tol)
        parts = [q for piece in pieces for q in split_convex(piece, k)]
        rep = decomposition_report(parts, grain.vertices)
        info = {
            "box2d_shape": (f"{len(parts)} b2PolygonShape fixtures (<= {k} vertices): the {len(pieces)} "
                            f"convex_pieces (tol {tol:g} m), pieces over {k} vertices fanned"),
            "decomposition": {"method": "pymunk.autogeometry.convex_decomposition, then split_convex",
                              "tolerance_m": float(tol), "max_vertices": k,
                              "n_convex_pieces": len(pieces), **rep},
        }
        return parts, info
    poly = decimated_hull(grain.vertices, k)
    area0, centroid, _ = polygon_moments(poly)
    poly = (poly - centroid) * math.sqrt(grain.area / area0)
    d = describe(Grain.from_polygon(poly))
    info = {
        "box2d_shape": (f"b2PolygonShape, {len(poly)} vertices (decimated_hull of the "
                        f"{len(grain.vertices)}-gon)"),
        "polygon": {"vertices": len(poly), "area_before_scaling": float(area0),
                    "area_ratio_before_scaling": float(area0 / grain.area),
                    "centroid_shift_m": float(np.hypot(*centroid)), "area": float(polygon_moments(poly)[0]),
                    "R": d["R"], "C": d["C"], "A": d["A"],
                    "source": (f"decimated_hull(warpgrain grain, {k}), re-centred, scaled to "
                               f"{grain.area:g} m^2")},
    }
    return [np.ascontiguousarray(poly)], info


# ================================================================== the shared scene
@dataclass
class PeerScene:
    """The shared start: warpgrain's model and gas state, and the peer's world built from it."""

    shape: str
    grain: Any  # warpgrain Grain
    model: Any  # warpgrain Model
    state: Any  # warpgrain State (gas state, untouched)
    space: Any  # the peer's world: pymunk.Space, or Box2D.b2World when peer == "box2d"
    bodies: list  # pymunk.Body or Box2D.b2Body, in warpgrain grain order
    settings: dict
    peer: str = "pymunk"


def _mass_check(bodies: list, grain: Any, density: float, mass: str, moment: str) -> dict[str, float]:
    """The first body's mass and moment (attribute names ``mass``, ``moment``) against the
    polygon's (density * area, density * polar moment about the centroid)."""
    b = bodies[0]
    m, i = float(getattr(b, mass)), float(getattr(b, moment))
    return {"body_mass": m, "polygon_mass": density * grain.area, "body_moment": i,
            "polygon_moment": density * grain.polar_moment,
            "rel_mass_error": m / (density * grain.area) - 1.0,
            "rel_moment_error": i / (density * grain.polar_moment) - 1.0}


def build_space(
    shape: str,
    grain: Any,
    snap: dict[str, np.ndarray],
    box_width: float,
    params: Any,
    damping: float,
    sleep: bool,
    slop: float,
    wall_height: float,
    pieces: list[np.ndarray] | None = None,
) -> tuple[Any, list, dict]:
    """pymunk space with one body per grain at the warpgrain ``snap`` (`State.numpy()`), static wall
    segments, and Chipmunk's defaults otherwise. ``params``: the warpgrain `Preset` (its material's
    gravity, mu, e_n and density; its solver's rest_time as Chipmunk's idle time). ``damping``:
    gamma, 1/s (space.damping = exp(-gamma), the fraction of velocity kept per second); ``sleep``:
    enable Chipmunk's sleeping (idle 0.25 s; idle speed = Chipmunk's own estimate from gravity and
    dt); ``slop``: m of overlap Chipmunk leaves uncorrected (its default 0.1 assumes pixel units).
    ``pieces``: convex polygons (grain frame) to put on every body as one Poly each, instead of the
    grain's own polygon (the non-convex scene's `convex_pieces`). Returns (space, bodies,
    settings)."""
    import pymunk

    space = pymunk.Space()
    space.gravity = (0.0, -float(params.material.gravity))
    space.damping = math.exp(-float(damping))
    space.collision_slop = float(slop)
    if sleep:
        space.sleep_time_threshold = float(params.solver.rest_time)
    # Chipmunk multiplies the two shapes' values: sqrt on every shape gives mu and e_n per pair.
    friction = math.sqrt(float(params.material.mu))
    elasticity = math.sqrt(float(params.material.e_n))
    r = WALL_RADIUS
    w = float(box_width)
    walls = [
        pymunk.Segment(space.static_body, (-r - w, -r), (2 * w + r, -r), r),  # floor y = 0
        pymunk.Segment(space.static_body, (-r, -r), (-r, wall_height), r),  # x = 0
        pymunk.Segment(space.static_body, (w + r, -r), (w + r, wall_height), r),  # x = width
    ]
    for s in walls:
        s.friction, s.elasticity = friction, elasticity
    space.add(*walls)
    bodies = []
    polys = [grain.vertices] if pieces is None else pieces
    verts = [[tuple(map(float, p)) for p in poly] for poly in polys]
    radius = math.sqrt(grain.area / math.pi)
    start = zip(snap["positions"], snap["angles"], snap["velocities"], snap["omegas"], strict=True)
    for p, a, v, om in start:
        body = pymunk.Body()
        shapes = [pymunk.Circle(body, radius)] if shape == "disk" else [pymunk.Poly(body, q) for q in verts]
        for s in shapes:
            s.density = float(params.material.density)  # mass = density * area, moment from the shape
            s.friction, s.elasticity = friction, elasticity
        body.position = (float(p[0]), float(p[1]))
        body.angle = float(a)
        body.velocity = (float(v[0]), float(v[1]))
        body.angular_velocity = float(om)
        space.add(body, *shapes)
        bodies.append(body)
    if shape == "disk":
        pymunk_shape = "Circle"
    elif pieces is None:
        pymunk_shape = f"Poly ({len(verts[0])} vertices)"
    else:
        pymunk_shape = (f"{len(verts)} Poly pieces on one body ({sum(map(len, verts))} vertices; "
                        "convex_pieces of the polygon)")
    settings = {
        "iterations": space.iterations,
        "damping_gamma_per_s": float(damping),
        "space_damping": space.damping,
        "sleep_time_threshold": space.sleep_time_threshold,
        "idle_speed_threshold": space.idle_speed_threshold,
        "collision_slop_m": space.collision_slop,
        "collision_bias": space.collision_bias,
        "collision_persistence": space.collision_persistence,
        "shape_friction": friction,
        "shape_elasticity": elasticity,
        "pair_mu": friction * friction,
        "pair_restitution": elasticity * elasticity,
        "pymunk_shape": pymunk_shape,
        "walls": f"3 static segments, radius {r} m, inner faces on the box walls, {wall_height:.0f} m tall",
    }
    if bodies:
        rho = float(params.material.density)
        settings["mass_check"] = {**_mass_check(bodies, grain, rho, "mass", "moment"),
                                  "cog_offset_m": float(np.hypot(*bodies[0].center_of_gravity))}
    return space, bodies, settings


def build_world(
    shape: str,
    grain: Any,
    polygons: list[np.ndarray] | None,
    snap: dict[str, np.ndarray],
    box_width: float,
    params: Any,
    damping: float,
    sleep: bool,
    wall_height: float,
    velocity_iterations: int = 8,
    position_iterations: int = 3,
) -> tuple[Any, list, dict]:
    """Box2D world with one dynamic body per grain at the warpgrain ``snap`` (`State.numpy()`):
    a b2CircleShape of the grain's area (``shape == "disk"``) or one b2PolygonShape fixture per
    polygon of ``polygons`` (`box2d_polygons`, grain frame); static 2 m thick wall boxes whose inner
    faces are the box's floor and sides; Box2D's defaults otherwise. ``damping``: gamma, 1/s, set as
    every body's linearDamping and angularDamping; ``sleep``: allow sleeping. Returns (world,
    bodies, settings)."""
    import Box2D

    g = float(params.material.gravity)
    world = Box2D.b2World(gravity=(0.0, -g), doSleep=bool(sleep))
    # Box2D mixes friction as sqrt(f1 f2) and restitution as max(e1, e2): the pair's value on every
    # fixture gives each pair mu and e_n.
    friction, restitution = float(params.material.mu), float(params.material.e_n)
    density = float(params.material.density)
    r, w, h = WALL_RADIUS, float(box_width), float(wall_height)
    walls = world.CreateStaticBody(position=(0.0, 0.0))
    for half, centre in (
        ((w / 2 + 2 * r, r), (w / 2, -r)),  # floor: top face y = 0
        ((r, (h + r) / 2), (-r, (h - r) / 2)),  # left: inner face x = 0
        ((r, (h + r) / 2), (w + r, (h - r) / 2)),  # right: inner face x = width
    ):
        walls.CreatePolygonFixture(box=(half[0], half[1], centre, 0.0), friction=friction,
                                   restitution=restitution)
    radius = math.sqrt(grain.area / math.pi)
    verts = None if polygons is None else [[(float(x), float(y)) for x, y in q] for q in polygons]
    bodies = []
    start = zip(snap["positions"], snap["angles"], snap["velocities"], snap["omegas"], strict=True)
    for i, (p, a, v, om) in enumerate(start):
        body = world.CreateDynamicBody(position=(float(p[0]), float(p[1])), angle=float(a),
                                       linearDamping=float(damping), angularDamping=float(damping),
                                       allowSleep=bool(sleep))
        if verts is None:
            body.CreateCircleFixture(radius=radius, density=density, friction=friction,
                                     restitution=restitution)
        else:
            for q in verts:
                body.CreatePolygonFixture(vertices=q, density=density, friction=friction,
                                          restitution=restitution)
        # velocities after the fixtures: the mass update would otherwise shift them to the new centre
        body.linearVelocity = (float(v[0]), float(v[1]))
        body.angularVelocity = float(om)
        body.userData = i
        bodies.append(body)
    skin = 0.0 if shape == "disk" else float(Box2D.b2_polygonRadius)
    settings = {
        "velocity_iterations": int(velocity_iterations),
        "position_iterations": int(position_iterations),
        "damping_gamma_per_s": float(damping),
        "linear_damping": float(damping),
        "angular_damping": float(damping),
        "sleeping": bool(sleep),
        "warm_starting": bool(world.warmStarting),
        "continuous_physics": bool(world.continuousPhysics),
        "sub_stepping": bool(world.subStepping),
        "fixture_friction": friction,
        "fixture_restitution": restitution,
        "pair_mu": float(Box2D.b2MixFriction(friction, friction)),
        "pair_restitution": float(Box2D.b2MixRestitution(restitution, restitution)),
        "fixtures_per_body": 1 if verts is None else len(verts),
        "polygon_radius_m": float(Box2D.b2_polygonRadius),
        "grain_skin_m": skin,
        "linear_slop_m": float(Box2D.b2_linearSlop),
        "velocity_threshold_m_s": float(Box2D.b2_velocityThreshold),
        "max_polygon_vertices": int(Box2D.b2_maxPolygonVertices),
        "walls": f"static body, 3 boxes {2 * r:g} m thick, inner faces on the box walls, {h:.0f} m tall",
    }
    if bodies:
        settings["mass_check"] = {**_mass_check(bodies, grain, density, "mass", "inertia"),
                                  "cog_offset_m": float(np.hypot(*bodies[0].localCenter))}
    return world, bodies, settings


def build_scene(
    shape: str = "convex",
    n: int = 900,
    seed: int = 0,
    preset: str = "fast",
    n_vertices: int = 40,
    box: Any = None,
    device: str = "cpu",
    damping: float = 0.1,
    sleep: bool = False,
    slop: float = 0.01,
    grain: Any = None,
    peer: str = "pymunk",
    box2d_vertices: int | None = None,
    velocity_iterations: int = 8,
    position_iterations: int = 3,
    decomposition_tol: float = DECOMPOSITION_TOL,
) -> PeerScene:
    """The shared scene: warpgrain's `pluviation` gas state and a peer world (``peer``: a pymunk
    space or a Box2D world) that copies it. ``slop`` is pymunk's; ``box2d_vertices`` (default
    ``b2_maxPolygonVertices``) and the iterations are Box2D's; ``decomposition_tol`` is the
    non-convex scene's (`convex_pieces`)."""
    from warpgrain.sim import Box, get_preset
    from warpgrain.sim.scenes import pluviation

    if peer not in PEERS:
        raise ValueError(f"unknown peer {peer!r}; choose from {', '.join(PEERS)}")
    grain = peer_grain(shape, n_vertices) if grain is None else grain
    box = Box(108.0, 402.0) if box is None else box
    params = get_preset(preset)
    model, state = pluviation([grain], n, box=box, seed=seed, params=params, device=device)
    snap = state.numpy()
    top = float(snap["positions"][:, 1].max()) + 200.0  # tall enough for any upward throw
    height = max(float(box.height), top)
    if peer == "box2d":
        polygons, info = box2d_polygons(shape, grain, box2d_vertices, decomposition_tol)
        world, bodies, settings = build_world(shape, grain, polygons, snap, box.width, params, damping,
                                              sleep, height, velocity_iterations, position_iterations)
        return PeerScene(shape, grain, model, state, world, bodies, {**settings, **info}, peer)
    pieces, info = None, {}
    if shape == "nonconvex":
        pieces = convex_pieces(grain.vertices, decomposition_tol)
        info = {"decomposition": {"method": "pymunk.autogeometry.convex_decomposition",
                                  "tolerance_m": float(decomposition_tol),
                                  **decomposition_report(pieces, grain.vertices)}}
    space, bodies, settings = build_space(shape, grain, snap, box.width, params, damping, sleep, slop,
                                          height, pieces)
    return PeerScene(shape, grain, model, state, space, bodies, {**settings, **info}, peer)


def pymunk_snapshot(bodies: list) -> dict[str, np.ndarray]:
    """Positions (n, 2) m, angles (n,) rad, velocities (n, 2) m/s, omegas (n,) rad/s of pymunk
    ``bodies`` (float64); sleeping bodies report zero velocity (they do not move)."""
    pos = np.array([tuple(b.position) for b in bodies], dtype=np.float64)
    ang = np.array([b.angle for b in bodies], dtype=np.float64)
    vel = np.array([tuple(b.velocity) for b in bodies], dtype=np.float64)
    om = np.array([b.angular_velocity for b in bodies], dtype=np.float64)
    asleep = np.array([b.is_sleeping for b in bodies], dtype=bool)
    vel[asleep] = 0.0
    om[asleep] = 0.0
    return {"positions": pos, "angles": ang, "velocities": vel, "omegas": om}


def max_boundary_speed(bodies: list, r_bound: float) -> float:
    """m/s: the fastest boundary point over awake pymunk ``bodies`` (the rest check; a plain loop,
    cheaper than a full `pymunk_snapshot`). NaN when a body's velocity is not finite."""
    hypot, fabs = math.hypot, math.fabs
    top = 0.0
    for b in bodies:
        if not b.is_sleeping:
            vx, vy = b.velocity
            s = hypot(vx, vy) + fabs(b.angular_velocity) * r_bound
            if not s <= top:  # also catches NaN
                if s != s:
                    return math.nan
                top = s
    return top


def box2d_snapshot(bodies: list) -> dict[str, np.ndarray]:
    """`pymunk_snapshot` of Box2D ``bodies`` (body origin = the grain's centroid, float32 state read
    as float64); sleeping bodies report zero velocity."""
    pos = np.array([tuple(b.position) for b in bodies], dtype=np.float64).reshape(-1, 2)
    ang = np.array([b.angle for b in bodies], dtype=np.float64)
    vel = np.array([tuple(b.linearVelocity) for b in bodies], dtype=np.float64).reshape(-1, 2)
    om = np.array([b.angularVelocity for b in bodies], dtype=np.float64)
    asleep = np.array([not b.awake for b in bodies], dtype=bool)
    vel[asleep] = 0.0
    om[asleep] = 0.0
    return {"positions": pos, "angles": ang, "velocities": vel, "omegas": om}


def box2d_max_boundary_speed(bodies: list, r_bound: float) -> float:
    """`max_boundary_speed` of Box2D ``bodies`` (sleeping bodies count as 0)."""
    hypot, fabs = math.hypot, math.fabs
    top = 0.0
    for b in bodies:
        if b.awake:
            vx, vy = b.linearVelocity
            s = hypot(vx, vy) + fabs(b.angularVelocity) * r_bound
            if not s <= top:  # also catches NaN
                if s != s:
                    return math.nan
                top = s
    return top


def peer_snapshot(scene: PeerScene) -> dict[str, np.ndarray]:
    """The peer's state (`pymunk_snapshot` or `box2d_snapshot`)."""
    return box2d_snapshot(scene.bodies) if scene.peer == "box2d" else pymunk_snapshot(scene.bodies)


def boundary_speed(snap: dict[str, np.ndarray], r_bound: float) -> np.ndarray:
    """(n,) m/s: the fastest boundary point of each grain, |v| + |omega| r_bound (the rest rule's)."""
    return np.hypot(*snap["velocities"].T) + np.abs(snap["omegas"]) * r_bound


# ================================================================== runs
def _run_to_rest(scene: PeerScene, steps_of: Any, top_speed: Any, dt: float, t_max: float,
                 check_every: int) -> dict[str, Any]:
    """The peer's stepping loop: ``steps_of(k)`` advances k steps of ``dt``; every ``check_every``
    steps ``top_speed()`` (m/s, the fastest boundary point) is checked against warpgrain's rest rule
    (below ``rest_speed`` for ``rest_time``); stops at rest or ``t_max`` s. Timings exclude set-up."""
    p = scene.model.preset
    max_steps = int(math.ceil(t_max / dt))
    rest_steps = int(math.ceil(p.solver.rest_time / dt))
    quiet_since: int | None = None
    steps, at_rest = 0, False
    t0, c0 = time.perf_counter(), time.process_time()
    while steps < max_steps:
        k = min(check_every, max_steps - steps)
        steps_of(k)
        steps += k
        top = top_speed()
        if not math.isfinite(top):
            raise RuntimeError(f"{scene.peer} blew up (non-finite velocity) at step {steps}")
        if top < p.solver.rest_speed:
            quiet_since = steps - k if quiet_since is None else quiet_since
            if steps - quiet_since >= rest_steps:
                at_rest = True
                break
        else:
            quiet_since = None
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": steps,
        "sim_time_s": steps * dt,
        "dt": dt,
        "steps_per_s": steps / wall,
        "at_rest": at_rest,
        "stop_reason": "rest" if at_rest else "t_max",
    }


def run_pymunk(scene: PeerScene, dt: float, t_max: float, check_every: int = 64) -> dict[str, Any]:
    """Step the pymunk space to rest (warpgrain's rule) or ``t_max`` s; timings exclude set-up."""
    r_bound = float(scene.grain.bounding_radius)
    step, bodies = scene.space.step, scene.bodies

    def steps_of(k: int) -> None:
        for _ in range(k):
            step(dt)

    return _run_to_rest(scene, steps_of, lambda: max_boundary_speed(bodies, r_bound), dt, t_max, check_every)


def run_box2d(
    scene: PeerScene,
    dt: float,
    t_max: float,
    check_every: int = 64,
    velocity_iterations: int | None = None,
    position_iterations: int | None = None,
) -> dict[str, Any]:
    """Step the Box2D world to rest (warpgrain's rule) or ``t_max`` s; iterations default to the
    scene's (``settings``); timings exclude set-up."""
    vi = int(scene.settings["velocity_iterations"] if velocity_iterations is None else velocity_iterations)
    pi = int(scene.settings["position_iterations"] if position_iterations is None else position_iterations)
    r_bound = float(scene.grain.bounding_radius)
    step, bodies = scene.space.Step, scene.bodies

    def steps_of(k: int) -> None:
        for _ in range(k):
            step(dt, vi, pi)

    out = _run_to_rest(scene, steps_of, lambda: box2d_max_boundary_speed(bodies, r_bound), dt, t_max,
                       check_every)
    return {**out, "velocity_iterations": vi, "position_iterations": pi}


def pymunk_contacts(scene: PeerScene) -> tuple[np.ndarray, float]:
    """Grain pairs (m, 2) int64 (i < j) that have a pymunk arbiter with contact points now, and the
    deepest penetration, m (Chipmunk's contact distance, negative when overlapping)."""
    index = {id(b): i for i, b in enumerate(scene.bodies)}
    pairs: set[tuple[int, int]] = set()
    deepest = [0.0]

    def visit(arb: Any) -> None:
        pts = arb.contact_point_set.points
        if not pts:
            return
        deepest[0] = max(deepest[0], max(-c.distance for c in pts))
        a, b = (index.get(id(x)) for x in arb.bodies)
        if a is not None and b is not None and a != b:
            pairs.add((min(a, b), max(a, b)))

    for body in scene.bodies:
        body.each_arbiter(visit)
    arr = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    return arr, deepest[0]


def _box2d_separations(contact: Any) -> list[float]:
    """m: the separations of a Box2D contact's manifold points between the two shapes' rounded
    outlines (negative when overlapping), as ``b2WorldManifold::Initialize`` computes them."""
    import Box2D

    m = contact.manifold
    if m.pointCount == 0:
        return []
    fa, fb = contact.fixtureA, contact.fixtureB
    ra, rb = float(fa.shape.radius), float(fb.shape.radius)

    def world(body: Any, local: Any) -> np.ndarray:
        c, s = math.cos(body.angle), math.sin(body.angle)
        x, y = float(local[0]), float(local[1])
        return np.array([c * x - s * y + body.position[0], s * x + c * y + body.position[1]])

    def turn(body: Any, local: Any) -> np.ndarray:
        c, s = math.cos(body.angle), math.sin(body.angle)
        return np.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])

    ba, bb = fa.body, fb.body
    if m.type_ == Box2D.b2Manifold.e_circles:
        return [float(np.hypot(*(world(bb, m.points[0].localPoint) - world(ba, m.localPoint)))) - ra - rb]
    if m.type_ == Box2D.b2Manifold.e_faceA:
        ref, inc = ba, bb
    else:
        ref, inc = bb, ba
    normal, plane = turn(ref, m.localNormal), world(ref, m.localPoint)
    return [float(np.dot(world(inc, q.localPoint) - plane, normal)) - ra - rb
            for q in m.points[: m.pointCount]]


def box2d_contacts(scene: PeerScene) -> tuple[np.ndarray, float]:
    """Grain pairs (m, 2) int64 (i < j) with a touching Box2D contact now (any of their fixtures),
    and the deepest penetration, m, of any touching contact (walls included) between the rounded
    shapes (`_box2d_separations`; Box2D's skin makes polygons touch 0.02 m apart)."""
    pairs: set[tuple[int, int]] = set()
    deepest = 0.0
    for c in scene.space.contacts:
        if not c.touching:
            continue
        sep = _box2d_separations(c)
        if sep:
            deepest = max(deepest, max(-x for x in sep))
        a, b = c.fixtureA.body.userData, c.fixtureB.body.userData
        if a is not None and b is not None and a != b:
            pairs.add((min(a, b), max(a, b)))
    arr = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    return arr, deepest


def run_warpgrain(scene: PeerScene, t_max: float) -> tuple[dict[str, Any], Any]:
    """warpgrain's pour of (a copy of) the shared gas state, by the experiment layer's
    `warpgrain.experiment.run.pour` (`Solver.run` to rest; kernels compiled and graphs recorded on
    a throw-away copy before the clocks start, as bench_step.py does). Returns (result, final state):
    the timings of `Solver.run` alone; the packing is measured by `measure`, as the peer's is."""
    from warpgrain.experiment.run import pour

    state = scene.state.copy()
    r = pour(scene.model, state, 50.0, t_max=float(t_max), warmup_steps=256, warn=False)
    wall = float(r["pour_wall_s"])
    return {
        "wall_s": wall,
        "cpu_s": float(r["cpu_s"]),
        "steps": int(r["steps"]),
        "sim_time_s": float(r["sim_time_s"]),
        "dt": float(r["dt"]),
        "steps_per_s": r["steps"] / wall,
        "at_rest": bool(r["at_rest"]),
        "stop_reason": str(r["stop_reason"]),
        "pair_rebuilds": int(r["pair_rebuilds"]),
        "node_checks_per_s": float(r["node_checks"]) / wall,
    }, state


def warpgrain_pairs(scene: PeerScene, positions: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(m, 2) int64: grain pairs whose shapes overlap by warpgrain's detection (`Solver.contact_pairs`,
    boundary nodes in the other grain's level set) at these poses (n, 2) m, (n,) rad."""
    from warpgrain.sim import Solver

    state = scene.model.state(positions, angles)
    return np.asarray(Solver(scene.model).contact_pairs(state), dtype=np.int64).reshape(-1, 2)


def gap_pairs(grain: Any, positions: np.ndarray, angles: np.ndarray, gap: float) -> np.ndarray:
    """(m, 2) int64: grain pairs whose polygons (exact, shapely) are closer than ``gap`` m or overlap.

    An engine-neutral contact rule: pymunk leaves resting contacts overlapping by up to its slop and
    warpgrain by a spring's static overlap, and each engine's own contact test sees its own kind."""
    import shapely
    from shapely.geometry import Polygon

    polys = [Polygon(grain.placed(p, a)) for p, a in zip(positions, angles, strict=True)]
    tree = shapely.STRtree(polys)
    i, j = tree.query(polys, predicate="dwithin", distance=float(gap))
    keep = i < j
    return np.stack([i[keep], j[keep]], axis=1).astype(np.int64)


def measure(
    scene: PeerScene,
    positions: np.ndarray,
    angles: np.ndarray,
    pairs: np.ndarray | None = None,
    rve_diameter: float = 50.0,
    gap: float = 0.01,
) -> dict:
    """phi, Z, ... of a packing of the scene's grains (any engine's) by `measure_packing` with the
    box's walls, as `run_pluviation` calls it. ``pairs`` (m, 2): the contacts for Z (default:
    warpgrain's detection at these poses). Adds ``Z_gap``: Z with `gap_pairs` (``gap`` m), the same
    rule for every engine; ``n_contact_pairs`` and ``n_gap_pairs`` count pairs over all grains."""
    from warpgrain.experiment.run import model_walls
    from warpgrain.measure.packing import coordination, in_circle, measure_packing

    model = scene.model
    if pairs is None:
        pairs = warpgrain_pairs(scene, positions, angles)
    m = measure_packing(
        list(model.grain_types),
        positions,
        angles,
        pairs,
        np.asarray(model.type_of_grain, dtype=np.int64),
        rve_diameter=rve_diameter,
        walls=model_walls(model),
    )
    near = gap_pairs(scene.grain, positions, angles, gap)
    inside = in_circle(positions, np.asarray(m.rve_center), m.rve_diameter)
    return {**m.as_dict(), "n_contact_pairs": int(len(pairs)), "gap_m": gap, "n_gap_pairs": int(len(near)),
            "Z_gap": coordination(near, len(positions), inside)}


def machine() -> dict[str, Any]:
    """The box this ran on."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "arch": platform.machine(), "cores": os.cpu_count(), "os": platform.platform(),
            "python": sys.version.split()[0]}


def code_version() -> dict[str, Any]:
    """Which warpgrain was imported: its path, the repository's HEAD commit and, when the package
    is this checkout's, whether its files differ from HEAD."""
    import subprocess

    import warpgrain

    src = Path(warpgrain.__file__).resolve().parent
    out: dict[str, Any] = {"warpgrain_path": str(src)}
    try:
        git = ["git", "-C", str(ROOT)]
        out["repo_head"] = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True,
                                          check=True).stdout.strip()
        if src == ROOT / "warpgrain":
            dirty = subprocess.run([*git, "status", "--porcelain", "warpgrain"], capture_output=True,
                                   text=True, check=True).stdout.split("\n")
            out["warpgrain_modified"] = [d[3:] for d in dirty if d.strip()]
    except (OSError, subprocess.CalledProcessError):
        pass
    return out


def run_peer(args: argparse.Namespace) -> dict[str, Any]:
    """Build the shared scene, run the selected engines (the peer ``args.peer`` and/or warpgrain),
    measure both packings."""
    import pymunk
    import warp as wp

    from warpgrain.shape.descriptors import describe

    peer = args.peer
    scene = build_scene(args.shape, args.n, args.seed, args.preset, args.vertices, device=args.device,
                        damping=args.pymunk_damping, sleep=args.sleep, slop=args.slop, peer=peer,
                        box2d_vertices=args.box2d_vertices,
                        velocity_iterations=args.box2d_velocity_iterations,
                        position_iterations=args.box2d_position_iterations,
                        decomposition_tol=args.decomposition_tol)
    g = scene.grain
    d = describe(g)
    source = "disk_grain(1.0).scaled_to_area(6)" if args.shape == "disk" else g.meta["source"]
    wanted = ("k_n", "k_s", "mu", "e_n", "e_s", "density", "global_damping", "dt_factor", "rest_speed",
              "rest_time")
    versions = {"pymunk": pymunk.version, "chipmunk": pymunk.chipmunk_version.split("-")[0],
                "warp": wp.config.version}
    dt = args.pymunk_dt
    if peer == "box2d":
        import Box2D

        versions["box2d"] = Box2D.__version__
        dt = args.box2d_dt
    result: dict[str, Any] = {
        "benchmark": "peer_pymunk",
        "shape": args.shape,
        "peer": peer,
        "command": "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *sys.argv[1:]]),
        "machine": machine(),
        "device": args.device,
        "code": {**code_version(), "note": args.note},
        "versions": versions,
        "n": args.n,
        "seed": args.seed,
        "box": [float(scene.model.box.width), float(scene.model.box.height)],
        "grain": {"vertices": len(g.vertices), "area": g.area, "bounding_radius": g.bounding_radius,
                  "R": d["R"], "C": d["C"], "A": d["A"], "nodes": len(g.nodes),
                  "source": source},
        "warpgrain_settings": {"preset": args.preset,
                               **{k: v for k, v in scene.model.preset.as_dict().items() if k in wanted}},
        f"{peer}_settings": {**scene.settings, "dt": dt, "check_every": args.check_every},
        "t_max": args.t_max,
    }
    if args.engines in ("both", "pymunk", "peer"):
        result[f"load_average_{peer}"] = list(os.getloadavg())
        if peer == "box2d":
            pm = run_box2d(scene, dt, args.t_max, args.check_every)
            pairs, deepest = box2d_contacts(scene)
        else:
            pm = run_pymunk(scene, dt, args.t_max, args.check_every)
            pairs, deepest = pymunk_contacts(scene)
        snap = peer_snapshot(scene)
        pm.update(measure(scene, snap["positions"], snap["angles"], pairs=pairs, gap=args.gap))
        pm["Z_warpgrain_detection"] = measure(scene, snap["positions"], snap["angles"], gap=args.gap)["Z"]
        pm["max_overlap_m"] = deepest
        pm["max_speed"] = float(boundary_speed(snap, g.bounding_radius).max())
        if peer == "box2d":
            pm["sleeping"] = int(sum(not b.awake for b in scene.bodies))
            skin_gap = args.gap + 2.0 * scene.settings["grain_skin_m"]
            pm["gap_skin_m"] = skin_gap
            pm["Z_gap_skin"] = measure(scene, snap["positions"], snap["angles"], pairs=pairs,
                                       gap=skin_gap)["Z_gap"]
        else:
            pm["sleeping"] = int(sum(b.is_sleeping for b in scene.bodies))
        result[peer] = pm
        print(f"{peer}: {json.dumps(pm)}", file=sys.stderr, flush=True)
    if args.engines in ("both", "warpgrain"):
        result["load_average_warpgrain"] = list(os.getloadavg())
        wg, state = run_warpgrain(scene, args.t_max)
        snap = state.numpy()
        wg.update(measure(scene, snap["positions"], snap["angles"], gap=args.gap))
        wg["max_speed"] = float(boundary_speed(snap, g.bounding_radius).max())
        result["warpgrain"] = wg
        print(f"warpgrain: {json.dumps(wg)}", file=sys.stderr, flush=True)
    result["load_average_end"] = list(os.getloadavg())
    if peer in result and "warpgrain" in result:
        pm, wg = result[peer], result["warpgrain"]
        result["ratio_wall"] = wg["wall_s"] / pm["wall_s"]
        result["ratio_cpu"] = wg["cpu_s"] / pm["cpu_s"]
        per_sim = (wg["cpu_s"] / wg["sim_time_s"]) / (pm["cpu_s"] / pm["sim_time_s"])
        result["ratio_per_sim_second_cpu"] = per_sim
        result["d_phi"] = wg["phi"] - pm["phi"]
        result["d_Z"] = wg["Z"] - pm["Z"]
        result["goal_ratio_cpu"] = GOAL_RATIO
        result["verdict"] = verdict(result)
    return result


# ================================================================== output
PEER_NAMES = {"pymunk": "pymunk", "box2d": "Box2D"}
"""How the markdown names each peer."""


def _peer(r: dict) -> str:
    """The run's peer; entries stored before Box2D joined are pymunk's."""
    return r.get("peer", "pymunk")


def run_key(r: dict) -> str:
    """``"<shape>/<peer>"``: where ``--engines both`` stores a run in ``runs``."""
    return f"{r['shape']}/{_peer(r)}"


def normalised(stored: dict) -> dict:
    """``stored`` with every ``runs`` entry under its `run_key`: entries of the older layout, keyed
    by shape alone, are pymunk runs and move to ``"<shape>/pymunk"`` (a newer entry already there
    wins)."""
    runs = stored.get("runs", {})
    new = {run_key(r): r for k, r in runs.items() if "/" not in k}
    new.update({k: r for k, r in runs.items() if "/" in k})
    return {**stored, "runs": new}


def verdict(r: dict) -> str:
    """The run against the goal (`GOAL_RATIO`, issue 14: warpgrain's CPU time over the peer's)."""
    c, w = r["ratio_cpu"], r["ratio_wall"]
    met = c <= GOAL_RATIO
    return (f"{'met' if met else 'missed'}: warpgrain {r['warpgrain_settings']['preset']} takes {c:.2f}x "
            f"{PEER_NAMES[_peer(r)]}'s CPU time ({w:.2f}x its wall time); goal (issue 14) <= {GOAL_RATIO:g}x "
            "the peer's CPU time" + ("" if met else f" (missed by a factor {c / GOAL_RATIO:.2f})"))


def _load(r: dict, key: str) -> str:
    return ", ".join(f"{x:.2f}" for x in r.get(key, [])) or "-"


def _commit(code: dict) -> str:
    head = code.get("repo_head", "?")[:10]
    return head + (" (warpgrain modified)" if code.get("warpgrain_modified") else "")


def _code_line(code: dict) -> str:
    modified = code.get("warpgrain_modified")
    return (f"- warpgrain code: `{code.get('warpgrain_path', '?')}` (repository HEAD "
            f"{code.get('repo_head', '?')[:10]}" + (f"; modified: {', '.join(modified)}" if modified else "")
            + ")" + (f"; {code['note']}" if code.get("note") else ""))


def _variant_key(r: dict) -> str:
    peer = _peer(r)
    ps = r[f"{peer}_settings"]
    tol = f" tol={ps['decomposition']['tolerance_m']:g}" if "decomposition" in ps else ""
    if peer == "box2d":
        most = (ps["polygon"]["vertices"] if "polygon" in ps
                else ps.get("decomposition", {}).get("max_vertices"))
        poly = f" box2d_vertices={most}" if most else ""
        return (f"{r['shape']} box2d dt={ps['dt']:.6g} damping={ps['damping_gamma_per_s']:g} "
                f"sleep={'on' if ps['sleeping'] else 'off'} iterations={ps['velocity_iterations']}/"
                f"{ps['position_iterations']}{poly}{tol}")
    sleep = "on" if math.isfinite(ps["sleep_time_threshold"]) else "off"
    return (f"{r['shape']} dt={ps['dt']:.6g} damping={ps['damping_gamma_per_s']:g} sleep={sleep} "
            f"slop={ps['collision_slop_m']:g} vertices={r['grain']['vertices']}{tol}")


def _order(key: str) -> tuple:
    shape, _, peer = key.partition("/")
    return (SHAPES.index(shape) if shape in SHAPES else len(SHAPES), shape,
            PEERS.index(peer) if peer in PEERS else len(PEERS), peer)


def _tiny(x: float) -> str:
    """An area that should be zero: "< 1e-12" when it is, up to round-off."""
    return "< 1e-12" if abs(x) < 1e-12 else f"{x:.1e}"


def _peer_lines(r: dict) -> list[str]:
    """The markdown lines describing the peer's set-up of run ``r``."""
    peer = _peer(r)
    ps = r[f"{peer}_settings"]
    out = []
    if peer == "box2d":
        v = r["versions"]
        out.append(
            f"- Box2D {v.get('box2d', '?')}: {ps['box2d_shape']}; dt {ps['dt']:.6g} s, "
            f"{ps['velocity_iterations']} velocity / {ps['position_iterations']} position iterations, "
            f"damping {ps['damping_gamma_per_s']:g}/s on every body (linear and angular), sleeping "
            f"{'on' if ps['sleeping'] else 'off'}; pair mu {ps['pair_mu']:.2f}, pair restitution "
            f"{ps['pair_restitution']:.2f} (inelastic below {ps['velocity_threshold_m_s']:g} m/s); polygon "
            f"skin {ps['polygon_radius_m']:.3g} m; float32"
        )
        if "polygon" in ps:
            q = ps["polygon"]
            out.append(
                f"- Box2D's polygon differs from warpgrain's: {q['source']}; {q['vertices']} vertices, area "
                f"before rescaling {q['area_before_scaling']:.4f} m^2 "
                f"({100 * q['area_ratio_before_scaling']:.1f} % of warpgrain's), R {q['R']:.2f}, "
                f"C {q['C']:.3f}, A {q['A']:.3f}"
            )
    else:
        sleep = "on" if math.isfinite(ps["sleep_time_threshold"]) else "off"
        out.append(
            f"- pymunk: {ps['pymunk_shape']}, dt {ps['dt']:.6g} s, {ps['iterations']} iterations, damping "
            f"{ps['damping_gamma_per_s']:g}/s on every body (space.damping {ps['space_damping']:.4f}), slop "
            f"{ps['collision_slop_m']:g} m, sleeping {sleep}; pair mu {ps['pair_mu']:.2f}, pair restitution "
            f"{ps['pair_restitution']:.2f}"
        )
    if "decomposition" in ps:
        dc = ps["decomposition"]
        nv = dc["piece_vertices"]
        split = (f" ({dc['n_convex_pieces']} convex pieces, those over {dc['max_vertices']} vertices fanned)"
                 if "n_convex_pieces" in dc else "")
        out.append(
            f"- decomposition: {dc['method']}, tolerance {dc['tolerance_m']:g} m: {dc['n_pieces']} pieces"
            f"{split}, {min(nv)} - {max(nv)} vertices; total area {100 * dc['rel_area_error']:+.3f} % of the "
            f"polygon's, overlap {_tiny(dc['overlap_area'])} m^2, uncovered {_tiny(dc['uncovered_area'])} "
            f"m^2, outside at most {dc['max_excess_m']:.4f} m"
        )
    if "mass_check" in ps and r["shape"] != "disk":
        mc = ps["mass_check"]
        out.append(
            f"- {PEER_NAMES[peer]} body: mass {100 * mc['rel_mass_error']:+.3f} %, moment "
            f"{100 * mc['rel_moment_error']:+.3f} % of warpgrain's polygon; centre of mass "
            f"{1000 * mc['cog_offset_m']:.2f} mm off its centroid"
        )
    return out


def markdown(stored: dict) -> str:
    """The summary of every stored run (``stored["runs"]``, by `run_key`) and peer-only variant."""
    stored = normalised(stored)
    runs, variants = stored.get("runs", {}), stored.get("pymunk_variants", {})
    out = [
        "# Peer comparison: warpgrain against pymunk (Chipmunk2D) and Box2D",
        "",
        "Written by `benchmarks/peer_pymunk.py` (its docstring describes the set-up). Both engines start "
        "from the same 900-grain gas state (the paper's pluviation, seed 0) and stop with the same rest "
        "rule (fastest boundary point < 0.01 m/s for 0.25 s, or t_max). phi and Z of both final packings "
        "come from the same `measure_packing` call (50 m RVE, box walls); Z uses each engine's own contacts "
        "(warpgrain: `Solver.contact_pairs`; pymunk: pairs with an arbiter; Box2D: pairs with a touching "
        "contact), Z_gap the same rule for both (exact polygons closer than the gap). Times exclude set-up "
        "and Warp's kernel compilation. Ratio = warpgrain / peer; goal (issue 14): warpgrain `fast` takes "
        f"at most {GOAL_RATIO:g}x the peer's CPU time.",
        "",
    ]
    keys = sorted(runs, key=_order)
    if keys:
        out += [
            "| scene | peer | commit | peer CPU s | warpgrain CPU s | ratio (CPU) | goal | peer phi | "
            "warpgrain phi | peer Z | warpgrain Z |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for key in keys:
            r = runs[key]
            pm, wg = r.get(_peer(r), {}), r.get("warpgrain", {})

            def cell(x: dict, k: str, f: str) -> str:
                return format(x[k], f) if k in x else "-"

            goal = ("met" if r["ratio_cpu"] <= GOAL_RATIO else "missed") if "ratio_cpu" in r else "-"
            ratio = f"{r['ratio_cpu']:.2f}x" if "ratio_cpu" in r else "-"
            out.append(
                f"| {r['shape']} | {PEER_NAMES[_peer(r)]} | {_commit(r.get('code', {}))} | "
                f"{cell(pm, 'cpu_s', '.1f')} | {cell(wg, 'cpu_s', '.1f')} | {ratio} | {goal} | "
                f"{cell(pm, 'phi', '.4f')} | {cell(wg, 'phi', '.4f')} | {cell(pm, 'Z', '.3f')} | "
                f"{cell(wg, 'Z', '.3f')} |"
            )
        out.append("")
    for key in keys:
        r = runs[key]
        peer = _peer(r)
        name = PEER_NAMES[peer]
        pm, wg = r.get(peer, {}), r.get("warpgrain", {})
        ws, gr, mc = r["warpgrain_settings"], r["grain"], r["machine"]
        v = r["versions"]
        peer_version = (f"Box2D {v.get('box2d', '?')}" if peer == "box2d"
                        else f"pymunk {v['pymunk']} (Chipmunk {v['chipmunk']})")
        out += [
            f"## {r['shape']} / {name}",
            "",
            f"- command: `{r['command']}`",
            f"- machine: {mc['cpu']}, {mc['cores']} cores ({mc['arch']}), shared; Warp device "
            f"`{r['device']}`; {peer_version}, Warp {v['warp']}",
            _code_line(r.get("code", {})),
            f"- load average (1, 5, 15 min): before {name} {_load(r, f'load_average_{peer}')}; before "
            f"warpgrain {_load(r, 'load_average_warpgrain')}; at the end {_load(r, 'load_average_end')}",
            f"- grain: {gr['source']}; {gr['vertices']} vertices, area {gr['area']:.3f} m^2, "
            f"R {gr['R']:.2f}, C {gr['C']:.3f}, A {gr['A']:.3f}; warpgrain boundary nodes {gr['nodes']}",
            *_peer_lines(r),
            f"- warpgrain: preset `{ws['preset']}` (k_n {ws['k_n']:.0e} kg/s^2, dt_factor "
            f"{ws['dt_factor']:g}, damping {ws['global_damping']:g}/s on touching grains only)",
            "",
            "| engine | wall s | CPU s | sim s | steps | dt s | at rest | phi | phi_clipped | Z | Z_gap "
            "| in RVE |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for label, x in ((name, pm), ("warpgrain", wg)):
            if x:
                out.append(
                    f"| {label} | {x['wall_s']:.1f} | {x['cpu_s']:.1f} | {x['sim_time_s']:.2f} | "
                    f"{x['steps']} | {x['dt']:.3g} | {x['at_rest']} | {x['phi']:.4f} | "
                    f"{x['phi_clipped']:.4f} | {x['Z']:.3f} | {x['Z_gap']:.3f} | {x['n_in_rve']} |"
                )
        out.append("")
        if pm:
            skin = (f" Z_gap counting Box2D's skin (gap {pm['gap_skin_m']:.3g} m): {pm['Z_gap_skin']:.3f}."
                    if "Z_gap_skin" in pm else "")
            out.append(
                f"{name} packing: Z by warpgrain's detection {pm['Z_warpgrain_detection']:.3f}; deepest "
                f"overlap {pm['max_overlap_m']:.4f} m; {pm['sleeping']} bodies asleep at the end.{skin}"
            )
        if "ratio_wall" in r:
            out += [
                "",
                f"Ratio warpgrain / {name}: CPU {r['ratio_cpu']:.2f}x, wall {r['ratio_wall']:.2f}x, CPU per "
                f"simulated second {r['ratio_per_sim_second_cpu']:.2f}x; phi differs by {r['d_phi']:+.4f}, "
                f"Z by {r['d_Z']:+.3f}.",
                "",
                f"**Verdict:** {verdict(r)}.",
            ]
        out.append("")
    if variants:
        out += [
            "## The peer alone: sensitivity to its settings",
            "",
            "Same scene and rest rule, the peer only (`--engines pymunk`); each row its own run.",
            "",
            "| variant | wall s | CPU s | sim s | at rest | phi | Z | Z_gap | deepest overlap m | load avg |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for key, r in sorted(variants.items()):
            x = r[_peer(r)]
            out.append(
                f"| {key} | {x['wall_s']:.1f} | {x['cpu_s']:.1f} | {x['sim_time_s']:.2f} | {x['at_rest']} | "
                f"{x['phi']:.4f} | {x['Z']:.3f} | {x['Z_gap']:.3f} | {x['max_overlap_m']:.4f} | "
                f"{_load(r, f'load_average_{_peer(r)}')} |"
            )
        out.append("")
        for shape, peer in sorted({(r["shape"], _peer(r)) for r in variants.values()}):
            phis = [r[peer]["phi"] for r in [*variants.values(), *runs.values()]
                    if r.get("shape") == shape and _peer(r) == peer and peer in r]
            out += [f"{PEER_NAMES[peer]}'s {shape} phi over these settings and the main run: "
                    f"{min(phis):.4f} - {max(phis):.4f}.", ""]
    out += [
        "## Caveats",
        "",
        "- One seed per scene; phi and Z differences between the engines are single pours, not means.",
        "- The box is shared (see the load averages): wall times include waiting for a core, so the CPU-time "
        "ratio is the steadier number (and the goal's). All engines run on one core.",
        "- The engines stop at different simulated times (same rest rule): the ratio per simulated second "
        "compares step cost, the plain ratio compares what a user waits for.",
        "- Box2D's convex grain is a decimated version of warpgrain's polygon (its polygons hold at most "
        "`b2_maxPolygonVertices` vertices), and every Box2D polygon carries a 0.01 m skin, so its resting "
        "polygons stand about 0.015 - 0.02 m apart: Z_gap (0.01 m) undercounts its contacts, Z_gap_skin "
        "(gap + twice the skin) does not.",
        "- Non-convex scene: the peers get a convex decomposition that bridges concavities shallower than "
        "its tolerance (area +0.1 %); warpgrain gets the 500-vertex polygon.",
        "",
    ]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="convex", choices=list(SHAPES))
    ap.add_argument("--peer", default="pymunk", choices=list(PEERS), help="the peer engine")
    ap.add_argument("--n", type=int, default=900)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="fast", help="warpgrain preset")
    ap.add_argument("--vertices", type=int, default=40, help="vertices of the decimated convex hull")
    ap.add_argument("--decomposition-tol", type=float, default=DECOMPOSITION_TOL,
                    help="m: concavity tolerance of the non-convex grain's convex decomposition")
    ap.add_argument("--pymunk-dt", type=float, default=1.0 / 600.0, help="pymunk time step, s")
    ap.add_argument("--pymunk-damping", "--peer-damping", dest="pymunk_damping", type=float, default=0.1,
                    help="the peer's damping gamma on every body, 1/s (pymunk: space.damping = exp(-gamma); "
                         "Box2D: linearDamping = angularDamping = gamma)")
    ap.add_argument("--sleep", action="store_true",
                    help="enable the peer's sleeping (Chipmunk: idle 0.25 s; Box2D: its fixed 0.5 s)")
    ap.add_argument("--slop", type=float, default=0.01, help="pymunk collision_slop, m")
    ap.add_argument("--box2d-dt", type=float, default=1.0 / 600.0, help="Box2D time step, s")
    ap.add_argument("--box2d-vertices", type=int, default=None,
                    help="vertices of Box2D's convex polygon / most per non-convex piece "
                         "(default b2_maxPolygonVertices, 16 in pybox2d 2.3.10)")
    ap.add_argument("--box2d-velocity-iterations", type=int, default=8)
    ap.add_argument("--box2d-position-iterations", type=int, default=3)
    ap.add_argument("--gap", type=float, default=0.01,
                    help="m: grains closer than this touch, for Z_gap (the same rule for both engines)")
    ap.add_argument("--check-every", type=int, default=64, help="peer steps between rest checks")
    ap.add_argument("--t-max", type=float, default=60.0, help="simulated-time limit, s")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--engines", default="both", choices=["both", "pymunk", "peer", "warpgrain"],
                    help="both: the peer and warpgrain; pymunk (or peer): the peer only, whichever --peer "
                         "is; warpgrain: warpgrain only")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "peer_pymunk.json"))
    ap.add_argument("--md", default=str(ROOT / "benchmarks" / "results" / "peer_pymunk.md"))
    ap.add_argument("--note", default="", help="free text stored with the run (e.g. which code)")
    ap.add_argument("--md-only", action="store_true", help="only rewrite --md from the stored --out")
    ap.add_argument("--no-write", action="store_true", help="print only; leave the result files alone")
    args = ap.parse_args(argv)

    if args.md_only:
        stored = json.loads(Path(args.out).read_text())
        write_text_atomic(Path(args.md), markdown(stored))
        return stored
    import warp as wp

    wp.config.quiet = True
    with contextlib.redirect_stdout(sys.stderr):  # Warp 1.20 prints its banner even when quiet
        wp.init()
    result = run_peer(args)
    print(json.dumps(result, indent=2))
    if not args.no_write and args.engines != "warpgrain":
        out = Path(args.out)
        stored: dict[str, Any] = {"benchmark": "peer_pymunk", "runs": {}, "pymunk_variants": {}}
        if out.exists():
            with contextlib.suppress(json.JSONDecodeError):
                stored = json.loads(out.read_text())
        stored = normalised(stored)
        if args.engines == "both":
            stored.setdefault("runs", {})[run_key(result)] = result
        else:
            stored.setdefault("pymunk_variants", {})[_variant_key(result)] = result
        write_text_atomic(out, json.dumps(stored, indent=2) + "\n")
        write_text_atomic(Path(args.md), markdown(stored))
    return result


if __name__ == "__main__":
    main()
