"""benchmarks/peer_pymunk.py's shared scene: the peer (pymunk or Box2D) and warpgrain start from
the same state.

The benchmark's comparison is only fair if both engines get the same grains (shape, mass,
moment of inertia) at the same poses and velocities; this checks that on a 30-grain version of
the scene, that both integrate free flight identically, and that a short run ends with both
packings inside the box and measurable. For the non-convex scene it checks that the peer's convex
decomposition tiles the polygon and gives its mass and moment; for Box2D (a test dependency, as
pymunk is: imported plainly, so a missing one fails rather than skips) that a small scene copies
warpgrain's gas state and a short run comes back finite and measurable.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import Box2D
import numpy as np
import pytest
import shapely

pytest.importorskip("pymunk")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def peer():
    spec = importlib.util.spec_from_file_location("peer_pymunk", ROOT / "benchmarks" / "peer_pymunk.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclass resolves annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def nonconvex(peer):
    """The non-convex scene's grain, shared so that its level set is built once."""
    return peer.peer_grain("nonconvex")


def _scene(peer, shape: str, n: int = 30, engine: str = "pymunk", grain=None, damping: float = 0.0):
    from warpgrain.sim import Box

    # no peer damping: free flight must then be the same ballistic motion in both engines
    return peer.build_scene(shape, n=n, seed=3, preset="fast", box=Box(36.0, 402.0), damping=damping,
                            grain=grain, peer=engine)


def _strictly_convex_ccw(p: np.ndarray) -> bool:
    e = np.roll(p, -1, axis=0) - p
    return bool(np.all(e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1) > 0))


def test_decimated_hull_is_convex_with_requested_vertices(peer):
    g = peer.peer_grain("convex", 40)
    v = g.vertices
    assert len(v) == 40
    assert g.area == pytest.approx(6.0, rel=1e-12)
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    assert np.all(cross > 0)  # counter-clockwise and strictly convex at every vertex


@pytest.mark.parametrize("shape", ["convex", "disk"])
def test_both_engines_start_from_the_same_state(peer, shape):
    sc = _scene(peer, shape)
    snap = sc.state.numpy()
    pm = peer.pymunk_snapshot(sc.bodies)
    for key in ("positions", "angles", "velocities", "omegas"):
        np.testing.assert_array_equal(pm[key], snap[key])
    masses = np.array([b.mass for b in sc.bodies])
    moments = np.array([b.moment for b in sc.bodies])
    # the disk is a 720-gon in warpgrain and a true circle in pymunk: equal area, moment within 1e-4
    np.testing.assert_allclose(masses, sc.model.masses, rtol=1e-12)
    np.testing.assert_allclose(moments, sc.model.inertias, rtol=1e-12 if shape == "convex" else 1e-4)
    if shape == "convex":
        for i in (0, 7, 29):
            body = sc.bodies[i]
            (poly,) = body.shapes
            world = np.array([tuple(body.local_to_world(p)) for p in poly.get_vertices()])
            ours = sc.grain.placed(snap["positions"][i], snap["angles"][i])
            # same vertex set (pymunk may start the loop elsewhere)
            d = np.hypot(*(world[:, None, :] - ours[None, :, :]).transpose(2, 0, 1))
            assert len(world) == len(ours) and d.min(axis=1).max() < 1e-9


def test_free_flight_agrees_then_short_run_stays_in_box(peer):
    from warpgrain.sim import Solver

    sc = _scene(peer, "convex")
    solver = Solver(sc.model)
    dt = solver.dt
    state = sc.state.copy()
    # 8 steps: no grain can reach a neighbour or the floor yet (>= 0.7 m gaps, <= 40 m/s closing)
    assert 8 * dt < 0.015
    solver.run(state, max_steps=8, until_rest=False)
    for _ in range(8):
        sc.space.step(dt)
    ours, theirs = state.numpy(), peer.pymunk_snapshot(sc.bodies)
    np.testing.assert_allclose(theirs["velocities"], ours["velocities"], atol=1e-4)
    np.testing.assert_allclose(theirs["positions"][:, 0], ours["positions"][:, 0], atol=1e-7)
    np.testing.assert_allclose(theirs["angles"], ours["angles"], atol=1e-7)
    # Both are symplectic Euler, but Chipmunk moves positions with the velocity *before* the
    # step's kick and warpgrain with the one after it, so after N ballistic steps warpgrain has
    # fallen further by exactly N g dt^2.
    g = sc.model.material.gravity
    drop = theirs["positions"][:, 1] - ours["positions"][:, 1]
    np.testing.assert_allclose(drop, 8 * g * dt * dt, atol=1e-7)

    solver.run(state, max_steps=400, until_rest=False)
    for _ in range(400):
        sc.space.step(dt)
    width = sc.model.box.width
    for snap in (state.numpy(), peer.pymunk_snapshot(sc.bodies)):
        x, y = snap["positions"].T
        assert np.all(np.isfinite(snap["positions"]))
        assert np.all((x > 0) & (x < width) & (y > 0))
        m = peer.measure(sc, snap["positions"], snap["angles"], rve_diameter=15.0)
        # independently: grains whose centroid is within 7.5 m of the mean centroid, and the solid
        # area (shapely) inside that circle over its area
        centre = snap["positions"].mean(axis=0)
        inside = np.hypot(*(snap["positions"] - centre).T) <= 7.5
        assert m["n_in_rve"] == int(np.count_nonzero(inside)) > 0
        grains = sc.model.grain_types
        poses = zip(sc.model.type_of_grain, snap["positions"], snap["angles"], strict=True)
        solid = shapely.union_all([shapely.Polygon(grains[t].placed(p, a)) for t, p, a in poses])
        circle = shapely.Point(*centre).buffer(7.5, quad_segs=256)
        assert m["phi_clipped"] == pytest.approx(solid.intersection(circle).area / circle.area, abs=2e-3)


def test_nonconvex_decomposition_tiles_the_polygon(peer, nonconvex):
    g = nonconvex
    assert len(g.vertices) == 500 and g.area == pytest.approx(6.0, rel=1e-12)
    polygon = shapely.Polygon(g.vertices)
    assert not _strictly_convex_ccw(g.vertices)  # the scene really is non-convex
    pieces = peer.convex_pieces(g.vertices)
    fixtures, info = peer.box2d_polygons("nonconvex", g)
    most = Box2D.b2_maxPolygonVertices
    for parts in (pieces, fixtures):  # pymunk's pieces, and Box2D's (pieces fanned to <= 16 vertices)
        assert len(parts) > 1 and all(_strictly_convex_ccw(p) for p in parts)
        shapes = [shapely.Polygon(p) for p in parts]
        total = sum(q.area for q in shapes)
        assert total == pytest.approx(polygon.area, rel=5e-3)
        union = shapely.union_all(shapes)
        assert union.area == pytest.approx(total, rel=1e-9)  # the pieces do not overlap
        assert polygon.difference(union).area < 1e-9 * polygon.area  # and cover the polygon
        # what they add lies within the decomposition's tolerance of the outline
        assert union.difference(polygon.buffer(peer.DECOMPOSITION_TOL)).area < 1e-9 * polygon.area
    assert max(len(p) for p in fixtures) <= most < max(len(p) for p in pieces)
    assert sum(shapely.Polygon(p).area for p in fixtures) == pytest.approx(
        sum(shapely.Polygon(p).area for p in pieces), rel=1e-12)  # the fan split is exact
    rep = info["decomposition"]
    assert rep["all_convex"] and rep["n_pieces"] == len(fixtures) and rep["n_convex_pieces"] == len(pieces)
    assert abs(rep["rel_area_error"]) < 5e-3 and rep["max_excess_m"] <= peer.DECOMPOSITION_TOL


@pytest.mark.parametrize("engine", ["pymunk", "box2d"])
def test_nonconvex_body_has_the_polygons_mass_and_moment(peer, nonconvex, engine):
    sc = _scene(peer, "nonconvex", n=6, engine=engine, grain=nonconvex)
    rho = sc.model.material.density
    n_pieces = len(peer.convex_pieces(nonconvex.vertices))
    if engine == "pymunk":
        masses = np.array([b.mass for b in sc.bodies])
        moments = np.array([b.moment for b in sc.bodies])
        assert all(len(b.shapes) == n_pieces for b in sc.bodies)  # one body, one Poly per piece
    else:
        masses = np.array([b.mass for b in sc.bodies])
        moments = np.array([b.inertia for b in sc.bodies])
        assert all(len(b.fixtures) == sc.settings["fixtures_per_body"] > n_pieces for b in sc.bodies)
    np.testing.assert_allclose(masses, rho * nonconvex.area, rtol=1e-2)
    np.testing.assert_allclose(moments, rho * nonconvex.polar_moment, rtol=1e-2)
    np.testing.assert_allclose(masses, sc.model.masses, rtol=1e-2)
    np.testing.assert_allclose(moments, sc.model.inertias, rtol=1e-2)
    snap, theirs = sc.state.numpy(), peer.peer_snapshot(sc)
    np.testing.assert_allclose(theirs["positions"], snap["positions"], atol=1e-5)
    np.testing.assert_allclose(theirs["velocities"], snap["velocities"], atol=1e-4)


@pytest.mark.parametrize("shape", ["convex", "disk", "nonconvex"])
def test_box2d_starts_from_the_same_state(peer, nonconvex, shape):
    sc = _scene(peer, shape, n=8, engine="box2d", grain=nonconvex if shape == "nonconvex" else None)
    assert sc.peer == "box2d" and len(sc.bodies) == 8
    snap, b2 = sc.state.numpy(), peer.box2d_snapshot(sc.bodies)
    # Box2D keeps float32 state
    np.testing.assert_allclose(b2["positions"], snap["positions"], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(b2["angles"], snap["angles"], atol=2e-6)
    np.testing.assert_allclose(b2["velocities"], snap["velocities"], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(b2["omegas"], snap["omegas"], rtol=1e-6, atol=1e-5)
    masses = np.array([b.mass for b in sc.bodies])
    inertias = np.array([b.inertia for b in sc.bodies])
    # convex: Box2D's 16-gon, rescaled to the same area, has the same mass and a moment 0.3 % off
    rtol_mass, rtol_moment = {"convex": (1e-5, 1e-2), "disk": (1e-5, 1e-4), "nonconvex": (2e-3, 2e-3)}[shape]
    np.testing.assert_allclose(masses, sc.model.masses, rtol=rtol_mass)
    np.testing.assert_allclose(inertias, sc.model.inertias, rtol=rtol_moment)
    s = sc.settings
    assert s["pair_mu"] == pytest.approx(0.5) and s["pair_restitution"] == pytest.approx(0.4)
    assert (s["velocity_iterations"], s["position_iterations"], s["sleeping"]) == (8, 3, False)
    for body in sc.bodies:
        assert body.linearDamping == body.angularDamping == 0.0 and not body.sleepingAllowed
        for f in body.fixtures:
            assert f.friction == pytest.approx(0.5) and f.restitution == pytest.approx(0.4)
            assert f.density == pytest.approx(sc.model.material.density)
    if shape == "convex":
        (fixture,) = sc.bodies[0].fixtures
        ours = s["polygon"]
        local = np.array([tuple(v) for v in fixture.shape.vertices])
        assert len(local) == ours["vertices"] == Box2D.b2_maxPolygonVertices
        assert ours["area_before_scaling"] < sc.grain.area and ours["area"] == pytest.approx(sc.grain.area)
        assert shapely.Polygon(local).area == pytest.approx(sc.grain.area, rel=1e-5)
    # the walls' inner faces are the box's floor and sides
    width = sc.model.box.width
    (walls,) = [b for b in sc.space.bodies if b.type == Box2D.b2_staticBody]
    boxes = [np.array([tuple(v) for v in f.shape.vertices]) for f in walls.fixtures]
    floor, left, right = sorted(boxes, key=lambda v: (v[:, 1].min() > -1.5, v[:, 0].mean()))
    assert floor[:, 1].max() == pytest.approx(0.0, abs=1e-6)
    assert left[:, 0].max() == pytest.approx(0.0, abs=1e-6)
    assert right[:, 0].min() == pytest.approx(width, abs=1e-5)


@pytest.mark.parametrize("shape", ["convex", "nonconvex"])
def test_box2d_short_run_is_finite_and_measurable(peer, nonconvex, shape):
    sc = _scene(peer, shape, n=10, engine="box2d", grain=nonconvex if shape == "nonconvex" else None,
                damping=0.1)
    dt = 1.0 / 600.0
    res = peer.run_box2d(sc, dt, t_max=300 * dt, check_every=64)
    assert res["steps"] >= 300 and res["cpu_s"] >= 0 and res["stop_reason"] in ("rest", "t_max")
    snap = peer.box2d_snapshot(sc.bodies)
    for key in ("positions", "angles", "velocities", "omegas"):
        assert np.all(np.isfinite(snap[key]))
    x, y = snap["positions"].T
    assert np.all((x > 0) & (x < sc.model.box.width) & (y > 0))
    pairs, deepest = peer.box2d_contacts(sc)  # a gas this early: few or no grain pairs touch
    assert pairs.ndim == 2 and pairs.shape[1] == 2 and np.isfinite(deepest)
    assert np.all(pairs[:, 0] < pairs[:, 1]) and np.all(pairs < 10)
    m = peer.measure(sc, snap["positions"], snap["angles"], pairs=pairs, rve_diameter=15.0)
    assert {"phi", "phi_clipped", "Z", "Z_gap", "n_in_rve", "n_contact_pairs"} <= set(m)
    assert 0.0 < m["phi"] < 1.0 and m["n_in_rve"] > 0 and m["n_contact_pairs"] == len(pairs)
    assert np.isfinite(m["Z"]) and np.isfinite(m["Z_gap"])
    # Box2D's own contacts, as the benchmark reads them: lay grain 1 across grain 0 and step once
    a, b = sc.bodies[0], sc.bodies[1]
    b.transform = ((a.position[0] + 0.3, a.position[1]), a.angle)
    b.linearVelocity, b.angularVelocity = a.linearVelocity, a.angularVelocity
    sc.space.Step(dt, 8, 3)
    pairs, deepest = peer.box2d_contacts(sc)
    assert (0, 1) in {tuple(p) for p in pairs.tolist()} and deepest > 0.1
    snap = peer.box2d_snapshot(sc.bodies)
    m = peer.measure(sc, snap["positions"], snap["angles"], pairs=pairs, rve_diameter=15.0)
    assert m["n_contact_pairs"] == len(pairs) >= 1 and m["n_gap_pairs"] >= 1
