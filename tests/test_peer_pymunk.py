"""benchmarks/peer_pymunk.py's shared scene: pymunk and warpgrain start from the same state.

The benchmark's comparison is only fair if both engines get the same grains (shape, mass,
moment of inertia) at the same poses and velocities; this checks that on a 30-grain version of
the scene, that both integrate free flight identically, and that a short run ends with both
packings inside the box and measurable.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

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


def _scene(peer, shape: str):
    from warpgrain.sim import Box

    # no pymunk damping: free flight must then be the same ballistic motion in both engines
    return peer.build_scene(shape, n=30, seed=3, preset="fast", box=Box(36.0, 402.0), damping=0.0)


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
    g = sc.model.params.gravity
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
