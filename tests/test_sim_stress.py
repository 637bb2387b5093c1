"""Stress tests of the engine's numerical stability (issue 6, "Must show"): 100 m/s impacts do not
tunnel (the step is sub-stepped so no node moves more than ``max_node_step`` of a level-set cell),
float32 and float64 give the same packing, and the extreme shapes of the (R, C, A) grid pour and
settle at both presets' stiffness. (The dt-above-stable and 10^5-step resting-pile items are in
tests/test_sim_stability.py.)"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from warpgrain.clone.library import load_library, record_to_grain
from warpgrain.measure.packing import box_walls, measure_packing
from warpgrain.shape.grain import Grain
from warpgrain.shape.levelset import polygon_signed_distance
from warpgrain.sim import Box, HalfPlane, Model, SimulationUnstable, Solver, get_preset
from warpgrain.sim.presets import damping_ratio
from warpgrain.sim.scenes import disk_grain, pluviation, scene

LIBRARY = Path(__file__).resolve().parent.parent / "data" / "library" / "rca.sqlite"
V_IMPACT = 100.0  # m/s


def rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def ellipse_grain(aspect: float, area: float = 6.0) -> Grain:
    t = np.linspace(0.0, 2.0 * np.pi, 240, endpoint=False)
    return Grain.from_polygon(np.stack([np.cos(t), aspect * np.sin(t)], axis=1)).scaled_to_area(area)


def linear_max_penetration(e: float) -> float:
    """Max penetration of a linear spring-dashpot hit at speed v, in units of v / omega_0."""
    z = damping_ratio(e)
    q = math.sqrt(1.0 - z * z)
    return math.exp(-z / q * math.atan2(q, z))


# ============================================================================ 100 m/s impacts
@pytest.mark.parametrize("target", ["floor", "grain"])
@pytest.mark.parametrize("shape", ["disk", "ellipse"])
@pytest.mark.parametrize("preset", ["fast", "paper"])
def test_100_m_per_s_impact_does_not_tunnel(preset, shape, target):
    """A disk, or an ellipse of aspect 0.25 (tip first), shot at 100 m/s into the floor or into a
    free grain at rest: it bounces back, never ends up on the wrong side, its deepest penetration is
    the linear spring-dashpot's (0.69 v sqrt(m_eff / k_n) when it hits centrally, 7-10 % of a
    diameter with "fast", < 1 % with "paper"), and the steps were sub-stepped exactly where the
    approach speed times dt exceeds max_node_step level-set cells (the grains can meet within a
    step from the start): no boundary point moved more than that per step relative to the surface
    it hits."""
    g = disk_grain(1.0).scaled_to_area(6.0) if shape == "disk" else ellipse_grain(0.25)
    disk = disk_grain(1.0).scaled_to_area(6.0)
    mat = get_preset(preset)
    gap = 0.02
    if target == "floor":
        # the ellipse comes down tilted, tip first, and is set spinning by the floor
        angle = 0.0 if shape == "disk" else 1.2
        low = float((g.vertices @ rot(angle).T)[:, 1].min())
        floor = HalfPlane((0.0, 0.0), (0.0, 1.0))
        model, state = scene([g], [0], np.array([[0.0, gap - low]]), np.array([angle]),
                             np.array([[0.0, -V_IMPACT]]), walls=[floor], params=mat)
        me = 0
    else:
        # head-on into a disk at rest in free space: along the line of centres, end first
        mat = mat.replace(gravity=0.0)
        angle = 0.0 if shape == "disk" else 0.5 * np.pi
        low = float((g.vertices @ rot(angle).T)[:, 1].min())
        y = disk.bounding_radius + gap - low
        model, state = scene([disk, g], [0, 1], np.array([[0.0, 0.0], [0.0, y]]), np.array([0.0, angle]),
                             np.array([[0.0, 0.0], [0.0, -V_IMPACT]]), params=mat)
        me = 1
    solver = Solver(model)
    masses = model.masses
    m_eff = float(masses[0]) if target == "floor" else float(masses[0] * masses[1] / (masses[0] + masses[1]))
    t_contact = math.pi * math.sqrt(m_eff / mat.material.k_n)
    trace = []
    report = solver.run(state, t_max=4.0 * t_contact, until_rest=False, callback_every=1,
                        callback=lambda st, k, t: trace.append((st.numpy(), st.steps)))
    steps0 = state.steps - report.steps

    pos = np.array([s["positions"] for s, _ in trace])
    ang = np.array([s["angles"] for s, _ in trace])
    vel = np.array([s["velocities"] for s, _ in trace])
    taken = np.diff([steps0] + [n for _, n in trace])  # steps taken in each dt
    # the outline, not the nodes: the penetration is the outline's (the engine finds a smooth
    # contact's depth between nodes; nodes alone miss up to (h/2)^2 / 2R of it)
    nodes = np.array([g.vertices @ rot(a).T + p for p, a in zip(pos[:, me], ang[:, me], strict=True)])
    if target == "floor":
        depth = np.maximum(0.0, -nodes[:, :, 1].min(axis=1))
        clear = nodes[-1, :, 1].min()
        v_rel = vel[-1, me, 1]
    else:
        local = [(nd - p) @ rot(a) for nd, p, a in zip(nodes, pos[:, 0], ang[:, 0], strict=True)]
        sd = np.array([polygon_signed_distance(disk.vertices, x).min() for x in local])
        depth = np.maximum(0.0, -sd)
        clear = sd[-1]
        v_rel = vel[-1, 1, 1] - vel[-1, 0, 1]
        # never past the target: the projectile's centre stays above the disk's
        assert np.all(pos[:, 1, 1] > pos[:, 0, 1])

    # bounced back and separated, on the right side
    assert v_rel > 0.15 * V_IMPACT
    assert clear > 0.0
    assert np.all(pos[:, me, 1] > 0.0)
    # the deepest penetration is the spring-dashpot's, never more
    x_lin = V_IMPACT * math.sqrt(m_eff / mat.material.k_n) * linear_max_penetration(mat.material.e_n)
    central = shape == "disk" or target == "grain"
    # An ellipse tip of radius b^2/a = 0.17 m spans ~1.4 node spacings h: too sharp for the engine's
    # five-node refinement (it takes it for a corner), so the outline can dip up to (h/2)^2 / (2 r)
    # between the tip's nodes beyond what they feel.
    h = g.perimeter / len(g.nodes)
    r_tip = float(np.min(np.ptp(g.vertices, axis=0)) / 2) ** 2 / float(np.max(np.ptp(g.vertices, axis=0)) / 2)
    unresolved = 0.0 if shape == "disk" else (h / 2) ** 2 / (2 * r_tip)
    assert depth.max() < 1.05 * x_lin + unresolved
    if central:
        # "fast" resolves a contact in 15.5 steps, where symplectic Euler on the spring's true depth
        # falls ~6 % short of the continuous peak (measured for the disk on the floor: 0.94 x_lin at
        # 15.5 steps per contact, 0.99 at 40, 1.01 at 150); "paper" resolves it in 39
        resolved = preset == "paper"
        assert depth.max() == pytest.approx(x_lin, rel=0.05 if resolved else 0.1)
        assert v_rel == pytest.approx(mat.material.e_n * V_IMPACT, rel=0.08 if resolved else 0.15)
    assert depth.max() < (0.11 if preset == "fast" else 0.011) * g.equivalent_diameter
    assert depth[-1] == 0.0

    # sub-stepped exactly where the speed limit says so, and to the level it says: the grains
    # can meet within a step from the start, so the approach speed sets the level
    ratio = V_IMPACT * solver.dt / solver.max_node_move
    level = max(0, math.ceil(math.log2(ratio)))
    assert report.max_substep_level == level
    assert (report.substeps > 0) == (level > 0)
    assert report.steps == state.steps - steps0 == int(taken.sum())
    assert report.sim_time_s == pytest.approx(len(trace) * solver.dt, rel=1e-12)
    assert state.time == pytest.approx(len(trace) * solver.dt, rel=1e-9)
    # no boundary point moved more than max_node_move in a step relative to what it hits (the
    # floor, or the target disk, whose turning does not move its surface)
    hit = np.zeros_like(pos[:, 0]) if target == "floor" else pos[:, 0]
    rel = nodes - hit[:, None, :]
    move = np.linalg.norm(np.diff(rel, axis=0), axis=2).max(axis=1) / taken[1:]
    assert move.max() <= solver.max_node_move
    if preset == "fast" and shape == "disk":
        assert ratio > 1.0  # the test exercises the sub-stepping


def test_sub_stepping_keeps_time_exact_and_counts_steps():
    """A disk sliding at 100 m/s along a wall 1 mm away (k 1e9, dt_factor 0.3, max_node_step 0.25,
    no gravity): within reach of the wall, each dt runs as 4 sub-steps (level 2); t_max,
    callbacks (every callback_every steps of dt) and the position stay exact, max_steps counts
    sub-steps. In free flight the same disk takes whole steps, and a skin too thin for one step
    is widened instead (it used to sub-step)."""
    mat = get_preset("fast").replace(gravity=0.0, max_node_step=0.25, dt_factor=0.3)
    g = disk_grain(1.0).scaled_to_area(6.0)
    floor = HalfPlane((0.0, 0.0), (0.0, 1.0))
    y0 = g.bounding_radius + 1e-3
    model, state = scene([g], [0], np.array([[0.0, y0]]), velocities=np.array([[V_IMPACT, 0.0]]),
                         walls=[floor], params=mat)
    solver = Solver(model)
    dt = solver.dt
    assert 2 < V_IMPACT * dt / solver.max_node_move <= 4
    calls = []
    report = solver.run(state, t_max=10.3 * dt, until_rest=False, callback_every=3,
                        callback=lambda st, k, t: calls.append((k, t, st.steps)))
    assert report.stop_reason == "t_max" and report.max_substep_level == 2
    assert report.steps == report.substeps == state.steps == 44
    assert report.sim_time_s == 11 * dt
    assert state.time == pytest.approx(11 * dt, rel=1e-12)
    assert [(k, n) for k, _, n in calls] == [(3, 12), (6, 24), (9, 36)]
    assert [t for _, t, _ in calls] == pytest.approx([3 * dt, 6 * dt, 9 * dt], rel=1e-12)
    assert state.numpy()["positions"][0, 0] == pytest.approx(V_IMPACT * 11 * dt, rel=1e-6)
    assert state.numpy()["positions"][0, 1] == pytest.approx(y0, abs=1e-9)

    report = solver.run(state, max_steps=5, until_rest=False)
    assert report.stop_reason == "max_steps" and report.steps == 5
    assert report.sim_time_s == pytest.approx(1.25 * dt, rel=1e-12)
    assert state.time == pytest.approx(12.25 * dt, rel=1e-12)

    # in free flight, with a skin of 0.002 radii: one full step (0.048 m) would use it all up
    thin = mat.replace(skin=0.002)
    model, state = scene([g], [0], np.array([[0.0, 0.0]]), velocities=np.array([[V_IMPACT, 0.0]]),
                         params=thin)
    solver = Solver(model)
    report = solver.run(state, t_max=8 * solver.dt, until_rest=False)
    assert report.substeps == 0 and report.steps == 8
    assert state.contacts.skin > 2.0 * 2.0 * V_IMPACT * solver.dt
    assert state.numpy()["positions"][0, 0] == pytest.approx(V_IMPACT * 8 * solver.dt, rel=1e-6)


def test_sub_stepping_limit_is_validated_and_raises_when_exhausted():
    with pytest.raises(ValueError, match="max_node_step"):
        get_preset("fast").replace(max_node_step=0.0)
    with pytest.raises(ValueError, match="max_node_step"):
        get_preset("fast").replace(max_node_step=float("nan"))
    # 1e9 m/s toward a wall 1 mm away: even dt / 2^10 moves a node a metre per step
    mat = get_preset("fast").replace(gravity=0.0)
    g = disk_grain(1.0)
    floor = HalfPlane((0.0, 0.0), (0.0, 1.0))
    model, state = scene([g], [0], np.array([[0.0, g.bounding_radius + 1e-3]]),
                         velocities=np.array([[0.0, -1e9]]), walls=[floor], params=mat)
    with pytest.raises(SimulationUnstable, match="sub-steps") as info:
        Solver(model).run(state, max_steps=10, until_rest=False)
    assert "max_node_move" in str(info.value) and info.value.grain == 0


# ============================================================================ precision
def test_float32_and_float64_give_the_same_phi():
    """A 60-grain bidisperse pour with "fast": the gas phase runs once (float32) until every grain
    has landed (all slower than 5 m/s), then the landing and settling run to rest in float32 and in
    float64 from that state. phi (the paper's, in a 10 m RVE, as run_pluviation measures it) agrees
    within 0.005 and Z within a contact or two. (Two whole pours cannot be compared at this level:
    a pour is chaotic, and a 1e-9 m shift of the gas state alone moves this scene's phi by up to 0.03.)"""
    shapes = [disk_grain(1.0).scaled_to_area(6.0), disk_grain(1.0).scaled_to_area(3.0)]
    width = 16.0
    fast = get_preset("fast")
    model, state = pluviation(shapes, 60, box=Box(width, 400.0), seed=0,
                              params=fast.replace(rest_speed=5.0, rest_time=0.05))
    assert Solver(model).run(state, t_max=30.0).at_rest
    gas = state.numpy()
    assert gas["positions"][:, 1].max() < 40.0  # landed: the pile is ~25 m high, the gas was 120 m
    out = {}
    for dtype in ("float32", "float64"):
        m = Model(model.grain_types, model.type_of_grain, fast, box=model.box, dtype=dtype)
        assert m.dtype == dtype
        st = m.state(gas["positions"], gas["angles"], gas["velocities"], gas["omegas"])
        solver = Solver(m)
        report = solver.run(st, t_max=30.0)
        assert report.at_rest
        snap = st.numpy()
        assert all(np.all(np.isfinite(v)) for v in snap.values())
        out[dtype] = measure_packing(shapes, snap["positions"], snap["angles"], solver.contact_pairs(st),
                                     m.type_of_grain, rve_diameter=10.0, walls=box_walls(width))
    a, b = out["float32"], out["float64"]
    assert a.n_in_rve >= 10
    assert 0.7 < a.phi < 0.95
    assert abs(a.phi - b.phi) < 0.005
    assert abs(a.Z - b.Z) <= 0.25


# ============================================================================ extreme shapes
@pytest.fixture(scope="module")
def extreme_grains() -> dict[str, Grain]:
    """The grid's extreme converged grains (area 6 m^2): the most elongated (A ~ 0.2), the most
    non-convex (C ~ 0.7), the most angular (R ~ 0.2), and the one nearest all three at once."""
    recs = load_library(LIBRARY)
    assert recs and all(r.converged for r in recs)
    pick = {
        "A": min(recs, key=lambda r: r.A),
        "C": min(recs, key=lambda r: r.C),
        "R": min(recs, key=lambda r: r.R),
        "RCA": min(recs, key=lambda r: math.dist((r.R, r.C, r.A), (0.2, 0.7, 0.2))),
    }
    # each within the GA's tolerance of the grid's extreme target (cost < 5e-4: every descriptor
    # within sqrt(5e-4) = 0.022 of it)
    tol = math.sqrt(5e-4)
    assert 0.2 + tol > pick["A"].A and 0.7 + tol > pick["C"].C and 0.2 + tol > pick["R"].R
    assert math.dist((pick["RCA"].R, pick["RCA"].C, pick["RCA"].A), (0.2, 0.7, 0.2)) < 0.12
    return {k: record_to_grain(r) for k, r in pick.items()}


def deepest_overlap(shapes, model, snap, pairs) -> float:
    """Deepest penetration of a node into another grain (its level set) or a box wall, in units of
    the grain's equivalent diameter."""
    tog = model.type_of_grain
    pos, ang = snap["positions"], snap["angles"]
    worst = 0.0
    world = [shapes[t].nodes @ rot(a).T + p for t, p, a in zip(tog, pos, ang, strict=True)]
    for i, j in pairs:
        for a, b in ((i, j), (j, i)):
            phi = shapes[tog[b]].phi((world[a] - pos[b]) @ rot(ang[b]))
            worst = max(worst, -float(phi.min()) / shapes[tog[a]].equivalent_diameter)
    width = model.box.width
    for k, x in enumerate(world):
        wall = max(-x[:, 1].min(), -x[:, 0].min(), x[:, 0].max() - width)
        worst = max(worst, float(wall) / shapes[tog[k]].equivalent_diameter)
    return worst


def pour_and_check(shapes, n, width, per_row, params, t_max, seed=1):
    d = max(g.equivalent_diameter for g in shapes)
    model, state = pluviation(shapes, n, box=Box(width, 400.0), seed=seed, params=params, spacing=1.8 * d,
                              per_row=per_row, speed=2.0)
    solver = Solver(model)
    overlaps: list[float] = []

    def watch(st, step, t):
        overlaps.append(deepest_overlap(shapes, model, st.numpy(), solver.contact_pairs(st)))

    report = solver.run(state, t_max=t_max, callback=watch, callback_every=int(0.25 / solver.dt))
    snap = state.numpy()
    assert all(np.all(np.isfinite(v)) for v in snap.values())
    reach = np.array([g.bounding_radius for g in shapes])[model.type_of_grain]
    speed = np.hypot(*snap["velocities"].T) + np.abs(snap["omegas"]) * reach
    assert report.at_rest or np.percentile(speed, 99) < model.preset.solver.rest_speed, report
    final = deepest_overlap(shapes, model, snap, solver.contact_pairs(state))
    assert len(overlaps) >= 10
    # while pouring, a 25 m/s impact penetrates ~2.5 % of a diameter with "fast" (0.25 % with
    # "paper"); at rest the overlaps are ~0.1 % (far less with "paper"); a blow-up is overlap_tol (20 %)
    assert max(overlaps) < 0.05
    assert final < 0.005
    assert snap["positions"][:, 1].max() < 0.5 * n * d  # a pile, nothing thrown out
    return report


@pytest.mark.parametrize("kind", ["A", "C", "R", "RCA"])
def test_extreme_shape_pours_and_settles_fast(extreme_grains, kind):
    # t_max 20 s: an elongated grain left on top of the pile rocks for ~15 s (global damping 1/s)
    pour_and_check([extreme_grains[kind]], 24, 20.0, 3, get_preset("fast"), t_max=20.0)


def test_extreme_shapes_pour_and_settle_paper(extreme_grains):
    """The four extreme grains, three of each, poured together at Table 3's k_n = 1e11 (two rows:
    at dt = 2.5e-5 s, every second of settling is 40 000 steps)."""
    report = pour_and_check(list(extreme_grains.values()), 12, 24.0, 6, get_preset("paper"), t_max=10.0)
    assert report.dt < 5e-5
