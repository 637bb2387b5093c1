"""Fidelity of the contact geometry (issue 13): what the level-set narrowphase sees is the polygon.

- the engine's phi near a surface is the exact polygon distance (the bilinear grid errs by
  ~h^2 / 8r on curved surfaces, more than the static overlaps of a stiff packing);
- contact normals are central: a frictionless head-on collision of two disks neither deflects nor
  spins them, whatever their orientations;
- `Solver.run` continues any state: a run in 20 calls is the run in one, with no false blow-up
  alarm when a call starts mid-collision;
- the rest rule ends while a rattler still moves, and is not fooled by energetic grains;
- at the paper's stiffness the engine's contacts are the exact polygons' contacts.
"""

import math

import numpy as np
import pytest
import shapely

from warpgrain.measure.packing import contact_degree, contacts_by_gap, placed_outlines
from warpgrain.shape.grain import Grain
from warpgrain.shape.levelset import polygon_signed_distance
from warpgrain.shape.surface import (
    _cyclic_covers,
    cell_edge_ranges,
    cyclic_cover,
    exact_phi,
    vertex_pseudonormals,
)
from warpgrain.sim import Box, HalfPlane, Solver, get_preset
from warpgrain.sim.scenes import c_grain, disk_grain, pluviation, scene
from warpgrain.sim.solver import quiet

R6 = math.sqrt(6.0 / math.pi)  # radius of the paper's 6 m^2 disk


def ellipse(b_over_a: float, area: float = 6.0, n: int = 400) -> Grain:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return Grain.from_polygon(np.stack([np.cos(t), b_over_a * np.sin(t)], axis=1)).scaled_to_area(area)


def near_surface_points(grain: Grain, n: int, spread: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = grain.vertices
    k = rng.integers(0, len(v), n)
    normal = vertex_pseudonormals(v)[k]
    return v[k] + rng.uniform(-spread, spread, n)[:, None] * normal + rng.normal(0.0, spread / 2, (n, 2))


# ------------------------------------------------------------------------------ phi near a surface
@pytest.mark.parametrize("grain", [disk_grain(R6), ellipse(0.4), ellipse(0.8)], ids=["disk", "A0.4", "A0.8"])
def test_engine_phi_is_the_polygon_distance_where_the_grid_is_not(grain):
    model, _ = scene([grain], [0], np.zeros((1, 2)), params="paper")
    pts = near_surface_points(grain, 3000, 0.01, seed=3)
    exact, grad = exact_phi(grain.vertices, pts)
    engine, engine_grad = model.phi(0, pts)
    # float32 local coordinates of ~1 m resolve 1e-7 m: the engine is the polygon to that
    assert np.max(np.abs(engine - exact)) < 1e-6
    assert np.max(np.abs(engine_grad - grad)) < 1e-4  # radians, for unit vectors
    # what the bilinear grid alone would give: h^2 / (8 r) at the most curved place (r = b^2 / a
    # at an ellipse's ends), which is what made contacts of 1e-6..1e-4 m invisible
    h = grain.levelset.spacing
    bilinear = grain.levelset.sample(pts)
    a, b = np.ptp(grain.vertices, axis=0) / 2
    r_min = min(a, b) ** 2 / max(a, b)
    err = np.max(np.abs(bilinear - exact))
    assert 0.5 * h * h / (8 * r_min) < err < 1.5 * h * h / (8 * r_min)
    assert model.type_ls_error[0] >= err  # the screen's bound holds


@pytest.mark.parametrize("seed,sub", [(0, 1), (1, 1), (2, 4)])
def test_exact_phi_and_candidate_edges_match_brute_force(seed, sub):
    grain = c_grain()  # non-convex, with corners and reflex corners
    pts = near_surface_points(grain, 2000, 0.1, seed)
    phi, grad = exact_phi(grain.vertices, pts)
    np.testing.assert_allclose(phi, polygon_signed_distance(grain.vertices, pts), atol=1e-12)
    np.testing.assert_allclose(np.hypot(*grad.T), 1.0, atol=1e-9)
    # the candidate edges of a point's cell (of the grid `sub` x finer) contain its nearest edge
    ls = grain.levelset
    start, count = cell_edge_ranges(grain.vertices, ls, band=0.3, subdivide=sub)
    h = ls.spacing / sub
    ix = np.floor((pts[:, 0] - ls.origin[0]) / h).astype(int)
    iy = np.floor((pts[:, 1] - ls.origin[1]) / h).astype(int)
    v = grain.vertices
    V = len(v)
    ny, nx = count.shape
    for p, i, j, f in zip(pts, ix, iy, phi, strict=True):
        if abs(f) > 0.2 or not (0 <= i < nx - 1 and 0 <= j < ny - 1):
            continue
        assert count[j, i] > 0
        edges = (start[j, i] + np.arange(count[j, i])) % V
        a, b = v[edges], v[(edges + 1) % V]
        ab = b - a
        t = np.clip(np.sum((p - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0.0, 1.0)
        d = np.min(np.hypot(*(p - a - t[:, None] * ab).T))
        assert d == pytest.approx(abs(f), abs=1e-12)


def test_the_vectorised_cyclic_cover_is_cyclic_cover():
    """`cell_edge_ranges` covers every cell's candidates at once: row by row it must be
    `cyclic_cover` (including which of two equal largest gaps it leaves out)."""
    rng = np.random.default_rng(3)
    for V in (1, 2, 7, 40):
        mask = rng.random((300, V)) < rng.uniform(0.05, 0.9, (300, 1))
        mask[np.arange(300), rng.integers(0, V, 300)] = True  # at least one candidate per row
        start, count = _cyclic_covers(mask)
        for row, s, c in zip(mask, start, count, strict=True):
            assert (s, c) == cyclic_cover(np.nonzero(row)[0], V)


def test_a_light_contact_between_nodes_is_seen_with_its_polygon_depth():
    """Two disks overlapping by far less than their nodes could see (1e-5 m: a lens ~7 mm wide
    between nodes 87 mm apart) push apart with k_n times the polygons' overlap."""
    g = disk_grain(R6, n_vertices=4096)  # facets' sagitta 4e-7 m
    mat = get_preset("paper").replace(mu=0.0, gravity=0.0)
    rng = np.random.default_rng(7)
    for delta in (1e-5, 1e-4):
        for _ in range(5):
            angles = rng.uniform(0.0, 2.0 * np.pi, 2)
            centres = np.array([[0.0, 0.0], [2 * R6 - delta, 0.0]])
            model, state = scene([g], [0, 0], centres, angles, params=mat)
            solver = Solver(model)
            force, _ = solver.contact_forces(state)
            # exact penetration of the two polygons: the deepest vertex of one inside the other
            a_in_b = g.placed(np.zeros(2), angles[0]) - np.array([2 * R6 - delta, 0.0])
            c, s_ = np.cos(angles[1]), np.sin(angles[1])
            depth = -np.min(exact_phi(g.vertices, a_in_b @ np.array([[c, -s_], [s_, c]]))[0])
            assert depth > 0.8 * delta
            # the spring's depth is the polygons' to the engine's documented contact tolerance
            assert abs(-force[0, 0] / mat.material.k_n - depth) <= solver.contact_tolerance


# ------------------------------------------------------------------------------ central normals
def test_frictionless_head_on_pair_is_central_at_random_orientations():
    mat = get_preset("fast").replace(mu=0.0, gravity=0.0, global_damping=0.0)
    g = disk_grain(R6)  # the default 100 nodes
    v = 1.0
    rng = np.random.default_rng(2026)
    for _ in range(10):
        angles = rng.uniform(0.0, 2.0 * np.pi, 2)
        model, state = scene([g], [0, 0], np.array([[0.0, 0.0], [2 * R6 + 0.01, 0.0]]), angles,
                             velocities=np.array([[v, 0.0], [-v, 0.0]]), params=mat)
        solver = Solver(model)
        solver.run(state, t_max=0.01 / (2 * v) + 0.05, until_rest=False)
        snap = state.numpy()
        assert snap["velocities"][1, 0] - snap["velocities"][0, 0] > 0  # they rebounded
        assert np.max(np.abs(snap["velocities"][:, 1])) < 0.01 * 2 * v  # lateral deflection
        assert np.max(np.abs(snap["omegas"])) * R6 < 0.01 * 2 * v  # spin


# ------------------------------------------------------------------------------ continuing runs
def run_in_calls(make, calls: int, steps: int):
    model, state = make()
    solver = Solver(model)
    for _ in range(calls):
        solver.run(state, max_steps=steps // calls, until_rest=False)
    return state.numpy()


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_twenty_calls_mid_collision_are_one_run(mu):
    mat = get_preset("paper").replace(k_n=1e8, k_s=1e8, mu=mu, gravity=0.0)
    g = disk_grain(1.0)

    def make():
        # obliquely colliding disks: every call after the first starts mid-collision
        return scene([g, g], [0, 1], np.array([[0.0, 0.0], [1.97, 0.3]]), np.array([0.3, 1.1]),
                     velocities=np.array([[0.8, 0.0], [-0.8, 0.1]]), params=mat)

    model, state = make()
    solver = Solver(model)
    solver.run(state, max_steps=10, until_rest=False)
    assert solver.energy(state)["elastic"] > 0  # in contact from the start
    one = run_in_calls(make, 1, 2000)
    twenty = run_in_calls(make, 20, 2000)
    for key in one:
        np.testing.assert_array_equal(one[key], twenty[key])


def test_a_pour_in_chunks_of_1000_steps_is_the_pour():
    mat = get_preset("fast")
    shapes = [disk_grain(R6), ellipse(0.5)]

    def make():
        return pluviation(shapes, 24, box=Box(18.0, 60.0), seed=5, params=mat, per_row=3)

    one = run_in_calls(make, 1, 8000)
    chunks = run_in_calls(make, 8, 8000)
    for key in one:
        np.testing.assert_array_equal(one[key], chunks[key])


# ------------------------------------------------------------------------------ rest rule
def test_quiet_lets_a_rattler_rock_but_not_a_crowd_or_an_energetic_grain():
    m = 1.0
    # one of 30 grains fast but slow in rms: quiet
    assert quiet(1, 0.5 * m * 0.03**2, 30, 30 * m, 0.01, 0.01)
    # two fast grains of 30: not quiet (only max(1, floor(0.3)) = 1 is exempt)
    assert not quiet(2, 2 * 0.5 * m * 0.02**2, 30, 30 * m, 0.01, 0.01)
    # nine of 900 may rock
    assert quiet(9, 9 * 0.5 * m * 0.05**2, 900, 900 * m, 0.01, 0.01)
    # one grain in flight at 1 m/s: the rms speed holds it
    assert not quiet(1, 0.5 * m * 1.0**2, 900, 900 * m, 0.01, 0.01)
    # a lone grain: the old rule, as an energy
    assert quiet(0, 0.5 * m * 0.009**2, 1, m, 0.01, 0.01)
    assert not quiet(1, 0.5 * m * 0.011**2, 1, m, 0.01, 0.01)


@pytest.fixture(scope="module")
def settled_pile():
    """40 disks poured with "fast" and settled; poses, angles and the shape. 4096-gons: the engine
    follows a smooth curve through the nodes, which strays from a polygon's facets by their sagitta
    (1.3e-5 m for the default 720-gon, comparable with the static overlaps at k = 1e11, 4e-7 m
    here), so a 720-gon pile holds pairs that one view calls touching and the other not."""
    g = disk_grain(R6, n_vertices=4096)
    model, state = pluviation([g], 40, box=Box(12.0, 80.0), seed=2, params="fast", per_row=2)
    report = Solver(model).run(state, t_max=40.0)
    assert report.at_rest
    snap = state.numpy()
    return g, snap["positions"], snap["angles"]


def caged_rattler(v: float):
    """Two disks of radius 1 m wedged between the side walls of a 4 m box, and a disk of radius
    0.2 m caged under their contact (free to slide +-0.1 m), sliding along the floor at ``v`` m/s
    (frictionless, elastic: it bounces between the two big disks for ever; global damping only
    below 0.02 m/s, so it settles the big disks' recoil and not the rattler)."""
    mat = get_preset("fast").replace(mu=0.0, e_n=1.0, e_s=1.0, damping_speed=0.02)
    big, small = disk_grain(1.0), disk_grain(0.2)
    pos = np.array([[1.0, 1.0], [3.0, 1.0], [2.0, 0.2]])
    vel = np.array([[0.0, 0.0], [0.0, 0.0], [v, 0.0]])
    model, _ = scene([big, small], [0, 0, 1], pos, box=Box(4.0, 10.0), params=mat)
    # start at the static overlap on the floor
    pos[:, 1] -= model.masses * mat.material.gravity / mat.material.k_n
    model, state = scene([big, small], [0, 0, 1], pos, velocities=vel, box=Box(4.0, 10.0), params=mat)
    return model, state, mat


def test_the_rest_rule_ends_while_a_caged_rattler_still_rocks():
    model, state, mat = caged_rattler(0.04)
    report = Solver(model).run(state, t_max=5.0)
    assert report.at_rest
    snap = state.numpy()
    speed = np.hypot(*snap["velocities"].T) + np.abs(snap["omegas"]) * model.radii
    # the old rule (every grain slower than rest_speed) would still be running: the rattler rocks
    assert speed[2] > mat.solver.rest_speed
    # strict about the rest: the cage is still
    assert np.max(speed[:2]) < mat.solver.rest_speed


def test_the_rest_rule_does_not_end_while_the_rattler_carries_energy():
    model, state, mat = caged_rattler(0.5)  # rms speed of the three ~0.1 m/s
    report = Solver(model).run(state, t_max=2.0)
    assert not report.at_rest


# ------------------------------------------------------------------------------ Z at k = 1e11
def test_engine_contacts_are_the_polygons_contacts_at_the_papers_stiffness(settled_pile):
    g, pos, ang = settled_pile
    model, state = scene([g], np.zeros(len(pos), int), pos, ang, box=Box(12.0, 80.0), params="paper")
    solver = Solver(model)
    # re-settle at k = 1e11 (static overlaps 100x smaller: the pile springs up a little first, and
    # the global damping of 1/s takes ~8 s to bring that energy below the rest rule's)
    assert solver.run(state, t_max=20.0).at_rest
    snap = state.numpy()
    engine = contact_degree(solver.contact_pairs(state), len(pos))
    tol = solver.contact_tolerance
    gap_pairs = contacts_by_gap(g, snap["positions"], snap["angles"], tol)
    geometric = contact_degree(gap_pairs, len(pos))
    assert engine.mean() > 2.0  # a real packing, not a gas
    assert abs(engine.mean() - geometric.mean()) <= 0.05 + 1e-12
    # and pair by pair: the engine touches only where the polygons are within the tolerance, and
    # wherever they overlap by more than it (both shrunk by tol / 2 still meet)
    engine_set = {tuple(q) for q in solver.contact_pairs(state).tolist()}
    assert engine_set <= {tuple(q) for q in gap_pairs.tolist()}
    outlines = placed_outlines([g], snap["positions"], snap["angles"], np.zeros(len(pos), int))
    shrunk = [shapely.Polygon(v).buffer(-0.5 * tol) for v in outlines]
    deep = {(i, j) for i, j in gap_pairs.tolist() if shrunk[i].intersects(shrunk[j])}
    assert len(deep) > 0.8 * len(gap_pairs)
    assert deep <= engine_set


def test_wall_contact_is_seen_between_nodes():
    """A disk resting on the floor by 1e-5 m, lowest point between two nodes: force k_n * depth."""
    g = disk_grain(R6, n_vertices=4096)
    mat = get_preset("paper").replace(gravity=0.0)
    lowest = -np.min(g.vertices[:, 1])
    for angle in (0.0, 0.7, 2.0):
        low = -np.min(g.placed(np.zeros(2), angle)[:, 1])
        model, state = scene([g], [0], np.array([[0.0, low - 1e-5]]), np.array([angle]),
                             walls=[HalfPlane((0.0, 0.0), (0.0, 1.0))], params=mat)
        force, _ = Solver(model).contact_forces(state)
        assert force[0, 1] == pytest.approx(mat.material.k_n * 1e-5, rel=0.05)
    assert lowest > 0
