"""`Model`: the static scene (grain types, per-grain constants, walls, material) as Warp arrays.

Each grain *type* (a `Grain` shape) is stored once: its boundary nodes, node chunks and level set
are packed with those of the other types into flat arrays with per-type offsets, dimensions,
origin and spacing. A grain only carries its type index and its mass properties.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpgrain.errors import UserError
from warpgrain.shape.grain import Grain
from warpgrain.shape.surface import bilinear_error_bound, cell_edge_ranges, vertex_pseudonormals
from warpgrain.sim import kernels as kn
from warpgrain.sim.presets import Material, Preset, get_preset

wp.config.quiet = True  # older Warp
if hasattr(wp, "LOG_WARNING"):
    wp.config.log_level = wp.LOG_WARNING  # Warp >= 1.12: no "module loaded" chatter
_wp_ready = False

CANDIDATE_BAND = 1.0 / 16.0
"""A node nearer than this fraction of its node spacing to another grain's surface is a contact
candidate: the penetration along a boundary near a smooth contact peaks within half a node spacing
h of the nearest node, at most (h/2)^2 / (2 R) above that node's value for surfaces of relative
radius of curvature R; h/16 covers every R >= 2 h, about the sharpest contact the five-node
refinement takes for smooth (see `kernels.pt_refine`; sharper ones are corners, left to the nodes)."""
LS_ERR_SAFETY = 1.5
"""Factor on the sampled bound of the bilinear level-set error used to screen nodes (the bound is
a maximum over a sub-grid, so the true maximum can be a little larger)."""

SPECIALISATIONS = ("frictionless", "single_type", "no_sleep", "stencil_cache", "node_lists")
"""Kernel specialisations a scene gets where it allows them: "frictionless" (mu = 0: no tangential
history), "single_type" (one shape: one level set, no per-grain type lookups), "no_sleep"
(`SolverSettings.sleep_speed` = 0: no sleep code compiled in), "stencil_cache" (every scene: a contact
patch's refinement stencil reuses the exact distances its node scan computed, instead of
evaluating all five nodes again), "node_lists" (every scene: each listed pair keeps, from the
neighbour-list build, the ranges of nodes of either grain that can come near the other's surface
before the next build, `kernels.pair_nodes`, and the narrowphase scans only those instead of
every node chunk that meets the other grain's bounding circle). Both change no bit of a result
(tests/test_sim_skip.py)."""


def init_warp() -> None:
    """Initialise Warp quietly (idempotent)."""
    global _wp_ready
    if not _wp_ready:
        wp.config.quiet = True
        wp.init()
        _wp_ready = True


@dataclass(frozen=True)
class HalfPlane:
    """A rigid wall: the half-plane ``dot(x - point, normal) < 0`` is solid.

    ``normal`` (unit after construction) points into the free space where grains live.
    """

    point: tuple[float, float]
    """(x, y) m, a point on the wall line."""
    normal: tuple[float, float]
    """(nx, ny), unit inward normal (into the domain)."""

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64)
        p = np.asarray(self.point, dtype=np.float64)
        if n.shape != (2,) or p.shape != (2,) or not (np.all(np.isfinite(n)) and np.all(np.isfinite(p))):
            raise UserError(f"a wall needs finite 2D point and normal, got {self.point}, {self.normal}")
        ln = float(np.hypot(*n))
        if ln == 0.0:
            raise UserError("a wall normal must not be zero")
        object.__setattr__(self, "normal", (float(n[0] / ln), float(n[1] / ln)))
        object.__setattr__(self, "point", (float(p[0]), float(p[1])))

    @classmethod
    def incline(cls, angle: float, point: tuple[float, float] = (0.0, 0.0)) -> HalfPlane:
        """A floor tilted by ``angle`` rad (counter-clockwise): it rises towards +x."""
        return cls(point, (-math.sin(angle), math.cos(angle)))

    def distance(self, x: np.ndarray) -> np.ndarray:
        """Signed distance of points (N, 2) m from the wall, positive in free space -> (N,) m."""
        return (np.asarray(x, dtype=np.float64) - np.asarray(self.point)) @ np.asarray(self.normal)


@dataclass(frozen=True)
class Box:
    """The paper's container: floor y = 0, side walls x = 0 and x = width, open top.

    ``height`` (m) is the nominal box height (402 m in the paper); nothing stops grains above it.
    """

    width: float = 108.0
    """m (the paper's (R, C, A) sims: 108; VAE sims: 64)."""
    height: float = 402.0
    """m, nominal (open top)."""

    def __post_init__(self) -> None:
        for key in ("width", "height"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UserError(f"box {key} must be a positive number of metres, got {v!r}")

    def walls(self) -> list[HalfPlane]:
        """Floor, left wall, right wall."""
        return [
            HalfPlane((0.0, 0.0), (0.0, 1.0)),
            HalfPlane((0.0, 0.0), (1.0, 0.0)),
            HalfPlane((float(self.width), 0.0), (-1.0, 0.0)),
        ]


def facet_sagitta(vertices: np.ndarray, smooth_turn: float = 0.3) -> float:
    """m: the largest distance between a polygon's facets and a smooth curve through its vertices,
    estimated per edge as L (|a_0| + |a_1|) / 16 from its length L and the turning angles a at its
    ends (a circular arc of turning a over a chord L bulges by L a / 8). Edges next to a vertex
    that turns by more than ``smooth_turn`` rad are real corners, not facets of a curve, and left out."""
    v = np.asarray(vertices, dtype=np.float64)
    e = np.roll(v, -1, axis=0) - v
    length = np.hypot(*e.T)
    heading = np.arctan2(e[:, 1], e[:, 0])
    turn = np.abs((heading - np.roll(heading, 1) + np.pi) % (2.0 * np.pi) - np.pi)  # at vertex i
    t0, t1 = turn, np.roll(turn, -1)  # at the start and the end of edge i
    smooth = (t0 < smooth_turn) & (t1 < smooth_turn)
    return float(np.max(length * (t0 + t1) / 16.0, where=smooth, initial=0.0))


def _levelset_slope_and_floor(values: np.ndarray, spacing: float) -> tuple[float, float]:
    """(slope bound, floor) of a level-set grid ``values`` (ny, nx) m at ``spacing`` m, for the
    candidate-node lists (`kernels.pair_nodes`). Slope: the largest |gradient| the bilinear
    interpolant can have in a cell where it is positive somewhere (per cell, sqrt(max |x step|^2 +
    max |y step|^2) / spacing: ~1 for a distance field, up to sqrt 2 on a medial axis, which
    outside a grain only concave parts have), times 1 + 1e-4 for rounding. Floor: the smallest value
    on the grid's border, below which nothing outside the grid can be."""
    dx = np.abs(np.diff(values, axis=1)) / spacing
    dy = np.abs(np.diff(values, axis=0)) / spacing
    gx = np.maximum(dx[:-1, :], dx[1:, :])
    gy = np.maximum(dy[:, :-1], dy[:, 1:])
    top = np.maximum.reduce([values[:-1, :-1], values[1:, :-1], values[:-1, 1:], values[1:, 1:]])
    slope = np.sqrt(gx**2 + gy**2)[top > 0.0]
    lip = (float(slope.max()) if slope.size else 1.0) * (1.0 + 1e-4)
    floor = float(min(values[0].min(), values[-1].min(), values[:, 0].min(), values[:, -1].min()))
    return max(lip, 1.0), floor


def _chunks(n_nodes: int) -> list[tuple[int, int]]:
    """Split nodes 0..n-1 into ~sqrt(n) runs of consecutive nodes, each ~sqrt(n) long."""
    size = int(min(16, max(4, round(math.sqrt(n_nodes)))))
    n_chunks = max(1, int(math.ceil(n_nodes / size)))
    edges = np.linspace(0, n_nodes, n_chunks + 1).round().astype(int)
    return [(int(edges[k]), int(edges[k + 1])) for k in range(n_chunks) if edges[k + 1] > edges[k]]


class Model:
    """Static scene: grain types, which grain has which type, material, walls, device and dtype.

    ``params``: a `Preset` or its name (default "paper"). The model keeps its physics,
    ``material`` (`Material`: masses from its density, the contact law, gravity, damping), and
    the whole ``preset`` only as the default settings of ``Solver(model)`` and to decide whether
    its kernels carry sleep code (``sleeping``); the solver alone reads the settings.

    Build a `State` with :meth:`state`. Warp arrays (on ``device``, float type ``dtype``):

    - ``geometry`` (a kernels.Geometry struct): per type T: ``t_node_start``, ``t_node_count``,
      ``t_chunk_start``, ``t_chunk_count`` (T,) int32; ``t_radius`` (T,) m (bounding radius plus
      a quarter level-set cell); ``t_h_node`` (T,) m (mean node spacing); ``t_ls_start``, ``t_ls_nx``,
      ``t_ls_ny`` (T,) int32; ``t_ls_origin`` (T,) vec2 m; ``t_ls_inv_h`` (T,) 1/m. Flat:
      ``node_pos`` (N,) vec2 m and ``node_w`` (N,) m (boundary share) in the local frame;
      ``chunk_center`` (C,) vec2 m, ``chunk_radius`` (C,) m, ``chunk_begin``/``chunk_end`` (C,)
      int32 node ranges; ``ls`` (L,) m, every type's level set row-major. Near-surface exact
      distance (`warpgrain.shape.surface`): ``t_band`` (T,) m (candidate band of the type's nodes),
      ``t_ls_err`` (T,) m (bound on the bilinear error near the surface), ``t_poly_start``,
      ``t_poly_count`` (T,) int32, ``poly_v`` (P,) vec2 m (polygon, counter-clockwise, local frame),
      ``poly_vn`` (P,) vec2 (vertex pseudonormals), ``t_e_start``, ``t_e_nx`` (T,) int32 and
      ``ls_e_start``, ``ls_e_count`` (E,) int32 (candidate-edge ranges per cell of a grid
      `kernels.EDGE_SUB` x finer than the level set). Candidate-node lists (`kernels.pair_nodes`):
      ``t_ls_lip`` (T,) (bound on the bilinear level set's slope where it is positive) and
      ``t_ls_floor`` (T,) m (its smallest value on the grid's border).
    - ``grains`` (kernels.Grains): ``type`` (n,) int32, ``mass`` (n,) kg, ``inv_mass`` (n,) 1/kg,
      ``inertia`` (n,) kg m^2, ``inv_inertia`` (n,) 1/(kg m^2), ``radius`` (n,) m, ``d_eq`` (n,) m.
      Masses are per unit depth: density * area, density * polar moment of area.
    - ``wall_point``: (W,) vec2d, m; ``wall_normal``: (W,) vec2, unit.
    """

    def __init__(
        self,
        grain_types: Sequence[Grain],
        type_of_grain: Sequence[int] | np.ndarray,
        params: Preset | str | None = None,
        walls: Sequence[HalfPlane] = (),
        box: Box | None = None,
        device: str = "cpu",
        dtype: str = "float32",
        *,
        specialise: bool | Collection[str] = True,
    ) -> None:
        """``specialise`` is a benchmark-only hook (benchmarks/bench_skip.py): the kernel
        specialisations (`SPECIALISATIONS`) to use where the scene allows them; True: all, False:
        none (the general kernels), or a collection of their names. Results do not depend on it
        (bit for bit on "cpu"); only the time does."""
        init_warp()
        if specialise is True or specialise is False:
            spec = set(SPECIALISATIONS) if specialise else set()
        else:
            spec = {str(s) for s in specialise}
            if not spec <= set(SPECIALISATIONS):
                raise UserError(f"unknown specialisations {sorted(spec - set(SPECIALISATIONS))}; "
                                f"choose from {', '.join(SPECIALISATIONS)}")
        if dtype not in ("float32", "float64"):
            raise UserError(f"dtype must be 'float32' or 'float64', got {dtype!r}")
        self.preset: Preset = get_preset("paper" if params is None else params)
        """The preset the model was built from: ``preset.material`` is ``material``; ``preset.solver``
        is the default `SolverSettings` of ``Solver(model)``."""
        self.material: Material = self.preset.material
        """The physics the model simulates (density, contact law, gravity, damping)."""
        self.grain_types: list[Grain] = list(grain_types)
        if not self.grain_types:
            raise UserError("a model needs at least one grain type")
        self.type_of_grain: np.ndarray = np.asarray(type_of_grain, dtype=np.int32).reshape(-1)
        if self.type_of_grain.size == 0:
            raise UserError("a model needs at least one grain")
        if self.type_of_grain.min() < 0 or self.type_of_grain.max() >= len(self.grain_types):
            raise UserError(f"grain type indices must lie in [0, {len(self.grain_types) - 1}]")
        self.box: Box | None = box
        wall_list = list(walls)
        if box is not None:
            wall_list = box.walls() + wall_list
        self.walls: list[HalfPlane] = wall_list
        self.device = str(wp.get_device(device))
        self.dtype = dtype
        self.n_grains: int = int(self.type_of_grain.size)
        # specialisations: a one-shape scene never reads the per-grain type, a frictionless one
        # carries no tangential history (see warpgrain.sim.kernels)
        self.single_type: bool = len(self.grain_types) == 1 and "single_type" in spec
        self.frictional: bool = self.material.mu > 0.0 or "frictionless" not in spec
        # grains at rest sleep only where the preset's solver settings ask for it (sleep_speed > 0)
        self.sleeping: bool = self.preset.solver.sleep_speed > 0.0 or "no_sleep" not in spec
        self.stencil_cache: bool = "stencil_cache" in spec
        self.node_lists: bool = "node_lists" in spec
        self.k = kn.get_kernels(dtype, self.frictional, self.single_type, self.sleeping, self.stencil_cache,
                                self.node_lists)
        self.np_float = np.float32 if dtype == "float32" else np.float64
        self._build_types()
        self._build_grains()
        self._build_walls()

    # ------------------------------------------------------------------ construction
    def _build_types(self) -> None:
        rho = self.material.density
        f = self.np_float
        node_start, node_count, chunk_start, chunk_count = [], [], [], []
        radius, h_node, ls_start, ls_nx, ls_ny, ls_origin, ls_inv_h = [], [], [], [], [], [], []
        nodes, weights, c_center, c_radius, c_begin, c_end, ls_values = [], [], [], [], [], [], []
        poly_start, poly_count, poly_v, poly_vn, e_start, e_count, ls_err = [], [], [], [], [], [], []
        ls_lip, ls_floor = [], []
        sagitta: list[float] = []
        e_off: list[int] = []
        e_nx: list[int] = []
        e_tot = 0
        bands = np.array([CANDIDATE_BAND * g.perimeter / len(g.nodes) for g in self.grain_types])
        band_max = float(bands.max())
        self.type_mass = np.zeros(len(self.grain_types))
        self.type_inertia = np.zeros(len(self.grain_types))
        self.type_radius = np.zeros(len(self.grain_types))
        self.type_d_eq = np.zeros(len(self.grain_types))
        self.type_ls_spacing = np.zeros(len(self.grain_types))
        n_off = c_off = l_off = p_off = 0
        for t, g in enumerate(self.grain_types):
            if not isinstance(g, Grain):
                raise UserError(f"grain type {t} is not a Grain (got {type(g).__name__})")
            pts = np.asarray(g.nodes, dtype=np.float64)
            w = np.asarray(g.node_weights, dtype=np.float64)
            ls = g.levelset
            n = len(pts)
            chunks = _chunks(n)
            node_start.append(n_off)
            node_count.append(n)
            chunk_start.append(c_off)
            chunk_count.append(len(chunks))
            for a, b in chunks:
                seg = pts[a:b]
                centre = 0.5 * (seg.min(axis=0) + seg.max(axis=0))
                c_center.append(centre)
                c_radius.append(float(np.max(np.hypot(*(seg - centre).T))) * (1 + 1e-6) + 1e-9)
                c_begin.append(n_off + a)
                c_end.append(n_off + b)
            nodes.append(pts)
            weights.append(w)
            ny, nx = ls.values.shape
            # Margin: a quarter cell, because the bilinear interpolant of the distance can dip below
            # zero just outside the polygon where the distance is concave (outside reflex corners,
            # well inside the bounding circle; at the bounding circle the boundary is convex); and at
            # least the widest candidate band, so candidates just outside the surface are not culled.
            r = max(g.bounding_radius, float(np.max(np.hypot(*pts.T)))) + max(0.25 * ls.spacing, band_max)
            verts = np.asarray(g.vertices, dtype=np.float64)
            err = LS_ERR_SAFETY * bilinear_error_bound(verts, ls, 2.0 * band_max) + 1e-7 * ls.spacing
            e0, ec = cell_edge_ranges(verts, ls, band_max + 2.0 * err + ls.spacing, subdivide=kn.EDGE_SUB)
            e_off.append(e_tot)
            e_nx.append(e0.shape[1])
            e_tot += e0.size
            poly_start.append(p_off)
            poly_count.append(len(verts))
            poly_v.append(verts)
            poly_vn.append(vertex_pseudonormals(verts))
            e_start.append(e0.ravel())
            e_count.append(ec.ravel())
            ls_err.append(err)
            sagitta.append(facet_sagitta(verts))
            p_off += len(verts)
            radius.append(r)
            h_node.append(g.perimeter / n)
            ls_start.append(l_off)
            ls_nx.append(nx)
            ls_ny.append(ny)
            ls_origin.append(np.asarray(ls.origin, dtype=np.float64))
            ls_inv_h.append(1.0 / ls.spacing)
            ls_values.append(np.asarray(ls.values, dtype=np.float64).ravel())
            lip, floor = _levelset_slope_and_floor(np.asarray(ls.values, dtype=np.float64), ls.spacing)
            ls_lip.append(lip)
            ls_floor.append(floor)
            n_off += n
            c_off += len(chunks)
            l_off += nx * ny
            self.type_mass[t] = rho * g.area
            self.type_inertia[t] = rho * g.polar_moment
            self.type_radius[t] = r
            self.type_d_eq[t] = g.equivalent_diameter
            self.type_ls_spacing[t] = ls.spacing
        dev = self.device
        V2 = self.k.V2
        F = self.k.F

        def i32(a: list) -> wp.array:
            return wp.array(np.asarray(a, dtype=np.int32), dtype=wp.int32, device=dev)

        def fl(a: object) -> wp.array:
            return wp.array(np.asarray(a, dtype=f), dtype=F, device=dev)

        def v2(a: object) -> wp.array:
            return wp.array(np.asarray(a, dtype=f).reshape(-1, 2), dtype=V2, device=dev)

        geo = self.k.Geometry()
        geo.t_node_start = i32(node_start)
        geo.t_node_count = i32(node_count)
        geo.t_chunk_start = i32(chunk_start)
        geo.t_chunk_count = i32(chunk_count)
        geo.t_radius = fl(radius)
        geo.t_h_node = fl(h_node)
        geo.t_ls_start = i32(ls_start)
        geo.t_ls_nx = i32(ls_nx)
        geo.t_ls_ny = i32(ls_ny)
        geo.t_ls_origin = v2(np.array(ls_origin))
        geo.t_ls_inv_h = fl(ls_inv_h)
        geo.node_pos = v2(np.concatenate(nodes))
        geo.node_w = fl(np.concatenate(weights))
        geo.chunk_center = v2(np.array(c_center))
        geo.chunk_radius = fl(c_radius)
        geo.chunk_begin = i32(c_begin)
        geo.chunk_end = i32(c_end)
        geo.ls = fl(np.concatenate(ls_values))
        geo.t_band = fl(bands)
        geo.t_ls_err = fl(ls_err)
        geo.t_poly_start = i32(poly_start)
        geo.t_poly_count = i32(poly_count)
        geo.poly_v = v2(np.concatenate(poly_v))
        geo.poly_vn = v2(np.concatenate(poly_vn))
        geo.t_e_start = i32(e_off)
        geo.t_e_nx = i32(e_nx)
        geo.ls_e_start = i32(np.concatenate(e_start))
        geo.ls_e_count = i32(np.concatenate(e_count))
        geo.t_ls_lip = fl(ls_lip)
        geo.t_ls_floor = fl(ls_floor)
        self.type_ls_error: np.ndarray = np.asarray(ls_err)
        """(T,) float64, m: bound on the bilinear level-set error near each type's surface (the
        engine uses the exact polygon distance there; this only screens far nodes)."""
        self.type_facet_sagitta: np.ndarray = np.asarray(sagitta)
        """(T,) float64, m: how far a smooth curve through each type's polygon vertices strays from
        its facets (`facet_sagitta`)."""
        self.type_band: np.ndarray = bands
        """(T,) float64, m: candidate band of each type's nodes (`CANDIDATE_BAND` of the node spacing)."""
        self.geometry = geo
        self.type_node_count = np.asarray(node_count)

    def _build_grains(self) -> None:
        t = self.type_of_grain
        f = self.np_float
        dev = self.device
        F = self.k.F
        self.masses: np.ndarray = self.type_mass[t]
        """(n,) float64, kg per unit depth."""
        self.inertias: np.ndarray = self.type_inertia[t]
        """(n,) float64, kg m^2 per unit depth, about the centroid."""
        self.radii: np.ndarray = self.type_radius[t]
        """(n,) float64, m: bounding radius used by the broadphase."""
        gr = self.k.Grains()
        gr.type = wp.array(t, dtype=wp.int32, device=dev)
        gr.mass = wp.array(self.masses.astype(f), dtype=F, device=dev)
        gr.inv_mass = wp.array((1.0 / self.masses).astype(f), dtype=F, device=dev)
        gr.inertia = wp.array(self.inertias.astype(f), dtype=F, device=dev)
        gr.inv_inertia = wp.array((1.0 / self.inertias).astype(f), dtype=F, device=dev)
        gr.radius = wp.array(self.radii.astype(f), dtype=F, device=dev)
        gr.d_eq = wp.array(self.type_d_eq[t].astype(f), dtype=F, device=dev)
        self.grains = gr
        law = self.k.Law()
        p = self.material
        law.k_n = F(p.k_n)
        law.k_s = F(p.k_s)
        law.zeta_n = F(p.zeta_n)
        law.zeta_s = F(p.zeta_s)
        law.mu = F(p.mu)
        self.law = law
        self.gravity = self.k.V2(0.0, -p.gravity)

    def _build_walls(self) -> None:
        f = self.np_float
        pts = np.array([w.point for w in self.walls], dtype=np.float64).reshape(-1, 2)
        nrm = np.array([w.normal for w in self.walls], dtype=f).reshape(-1, 2)
        self.wall_point = wp.array(pts, dtype=wp.vec2d, device=self.device)
        self.wall_normal = wp.array(nrm, dtype=self.k.V2, device=self.device)

    # ------------------------------------------------------------------ derived
    @property
    def contact_tolerance(self) -> float:
        """m: bound on how far the engine's contact geometry strays from the exact polygons'.

        The penetration between nodes comes from a quartic through five nodes' exact polygon
        distances (`kernels.pt_refine`), i.e. from a smooth curve through the polygon, which strays
        from the facets by up to their sagitta on each grain (2 x the largest `facet_sagitta`),
        plus the quartic's own error on a circle of the grain's equivalent radius r_eq at node
        spacing h (~h^6 / r_eq^5), plus float rounding of local coordinates. A geometric count of
        contacts with this gap tolerance includes every contact the engine makes."""
        h = self.type_band / CANDIDATE_BAND
        r_eq = 0.5 * self.type_d_eq
        model_err = float(np.max(h**6 / r_eq**5))
        eps = 4.0 * float(np.finfo(self.np_float).eps) * float(self.type_radius.max())
        return 2.0 * float(self.type_facet_sagitta.max()) + model_err + eps

    def phi(self, type_index: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The signed distance (N,) m and its gradient (N, 2) of grain type ``type_index`` at
        ``points`` (N, 2) m of its local frame, as the engine's narrowphase evaluates them: the exact
        polygon distance near the surface, the bilinear level set elsewhere, 10 cells outside the
        grid. For tests and diagnostics (one kernel launch)."""
        pts = np.asarray(points, dtype=self.np_float).reshape(-1, 2)
        dev, F, V2 = self.device, self.k.F, self.k.V2
        q = wp.array(pts, dtype=V2, device=dev)
        phi = wp.zeros(len(pts), dtype=F, device=dev)
        grad = wp.zeros(len(pts), dtype=V2, device=dev)
        wp.launch(self.k.probe_phi, dim=len(pts), inputs=[self.geometry, int(type_index), q, phi, grad],
                  device=dev)
        return phi.numpy().astype(np.float64), grad.numpy().astype(np.float64).reshape(-1, 2)

    @property
    def n_walls(self) -> int:
        """Number of half-plane walls (3 for the paper's box)."""
        return len(self.walls)

    @property
    def critical_mass(self) -> float:
        """Smallest effective mass a contact can have, kg: over types,
        1 / (2 (1/m + r_bound^2 / I)) (two such grains touching at their bounding radius)."""
        inv = 1.0 / self.type_mass + self.type_radius**2 / self.type_inertia
        used = np.unique(self.type_of_grain)
        return float(1.0 / (2.0 * inv[used].max()))

    def state(
        self,
        positions: np.ndarray,
        angles: np.ndarray | None = None,
        velocities: np.ndarray | None = None,
        omegas: np.ndarray | None = None,
    ):
        """A `State` for this model: positions (n, 2) m, angles (n,) rad, velocities (n, 2) m/s,
        omegas (n,) rad/s (missing ones are zero)."""
        from warpgrain.sim.state import State

        return State.from_numpy(self, positions, angles, velocities, omegas)
