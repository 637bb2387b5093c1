"""Chung & Ooi (2011) style verification of the contact law, in 2D.

Where the physics does not depend on stiffness (restitution, friction impulses, ratios to the
linear spring-dashpot formulas), the tests use a low stiffness to keep step counts small, and a
time step that resolves the contact (the linear dashpot in symplectic Euler has an error of the
order of omega * dt in the restitution, so the tests use omega * dt ~ 0.01).
"""

import math

import numpy as np
import pytest

from warpgrain.sim import HalfPlane, Solver, get_preset
from warpgrain.sim.scenes import disk_grain, drop, scene

G0 = 9.81


def material(**kw):
    # the settling damping is switched off: these tests check the contact law alone
    base = dict(k_n=1e8, k_s=1e8, mu=0.5, e_n=0.4, e_s=0.5, gravity=0.0, global_damping=0.0)
    base.update(kw)
    return get_preset("paper").replace(**base)


def linear_contact_time(k: float, m_eff: float, e: float) -> float:
    le = math.log(e) if e < 1 else 0.0
    z = -le / math.sqrt(math.pi**2 + le * le)
    return math.pi / (math.sqrt(k / m_eff) * math.sqrt(1.0 - z * z))


def record(solver, state, n_steps):
    """Per-step float64 snapshots: t, positions, velocities, omegas."""
    rows = []

    def cb(st, step, t):
        s = st.numpy()
        rows.append((t, s["positions"].copy(), s["velocities"].copy(), s["omegas"].copy()))

    solver.run(state, max_steps=n_steps, until_rest=False, callback=cb, callback_every=1)
    return rows


def drop_disk(e: float, n_nodes: int = 100, vn: float = 1.0, vt: float = 0.0, mu: float = 0.5):
    """Disk of radius 1 m hitting the floor with normal speed vn (and tangential speed vt);
    returns (rows, model, contact time of the linear formula)."""
    mat = material(e_n=e, mu=mu)
    g = disk_grain(1.0, n_nodes=n_nodes)
    gap = 0.01
    model, state = drop(g, 1.0 + gap, velocity=(vt, -vn), params=mat)
    m = float(model.masses[0])
    tc = linear_contact_time(mat.material.k_n, m, e)
    solver = Solver(model, dt=tc / 300)
    n = int((gap / vn + 1.5 * tc) / solver.dt)
    return record(solver, state, n), model, tc


def contact_interval(t: np.ndarray, gap: np.ndarray) -> float:
    """Time during which gap < 0, with linearly interpolated crossings."""
    inside = np.nonzero(gap < 0)[0]
    i0, i1 = inside[0], inside[-1]

    def cross(a: int, b: int) -> float:
        return t[a] + (0.0 - gap[a]) * (t[b] - t[a]) / (gap[b] - gap[a])

    return cross(i1, i1 + 1) - cross(i0 - 1, i0)


@pytest.mark.parametrize("e", [0.2, 0.4, 0.8, 1.0])
def test_disk_drop_restitution_and_contact_time(e):
    rows, model, tc = drop_disk(e)
    vy = np.array([r[2][0, 1] for r in rows])
    assert vy[-1] > 0  # it rebounded
    assert vy[-1] / 1.0 == pytest.approx(e, rel=0.03)
    # contact time: lowest point of the outline below the floor (the contact's depth is found
    # between nodes, on the outline itself: a node reaches the floor only ~(h/2)^2 / 2R later)
    outline = model.grain_types[0].vertices
    t = np.array([r[0] for r in rows])
    lowest = []
    for _, pos, _, _ in rows:
        lowest.append(pos[0, 1] + outline[:, 1].min())  # no rotation in a normal drop
    # A normal drop does not spin the disk: the 720-gon, turned into its principal frame by an
    # arbitrary angle, is mirror-symmetric about the vertical only to its facets' sagitta
    # (1e-5 m), and the contact's depth is found on those facets between nodes, so the spin is
    # ~1e-5 of the impact speed, not zero (and it turns the lowest node by < 1e-6 rad here).
    assert abs(rows[-1][3][0]) * 1.0 < 1e-4 * 1.0
    assert contact_interval(t, np.array(lowest)) == pytest.approx(tc, rel=0.05)


def test_head_on_disks_momentum_and_restitution():
    e = 0.4
    mat = material(e_n=e)
    g = disk_grain(1.0, n_nodes=100)
    v = 1.5
    # unequal masses through two types of different size
    g2 = disk_grain(0.7, n_nodes=100)
    model, state = scene([g, g2], [0, 1], np.array([[0.0, 0.0], [1.72, 0.0]]),
                         velocities=np.array([[v, 0.0], [-v, 0.0]]), params=mat)
    m1, m2 = model.masses
    m_eff = m1 * m2 / (m1 + m2)
    tc = linear_contact_time(mat.material.k_n, m_eff, e)
    solver = Solver(model, dt=tc / 300)
    p0 = m1 * v - m2 * v
    rows = record(solver, state, int((0.02 / (2 * v) + 1.5 * tc) / solver.dt))
    scale = (m1 + m2) * v
    for _, _, vel, _ in rows:
        p = m1 * vel[0] + m2 * vel[1]
        assert abs(p[0] - p0) < 1e-5 * scale  # float32 round-off
        assert abs(p[1]) < 1e-5 * scale
    vel = rows[-1][2]
    assert vel[1, 0] - vel[0, 0] == pytest.approx(e * 2 * v, rel=0.03)
    # head on: no spin. Not exactly zero: the 720-gons, each turned into its principal frame by an
    # arbitrary angle, are not mirror-symmetric about the line of centres at their facets' scale
    # (sagitta 1e-5 m), which puts the contact point ~1e-5 m off it.
    radii = np.array([1.0, 0.7])
    assert np.max(np.abs(rows[-1][3]) * radii) < 1e-3 * 2 * v


@pytest.mark.parametrize("e", [0.4, 0.8])
def test_oblique_impact_gross_sliding(e):
    mu, vn = 0.3, 1.0
    vt = 4.0 * 3.0 * mu * (1 + e) * vn  # well beyond the 3 mu (1 + e) vn limit of sliding for a disk
    rows, model, _ = drop_disk(e, vn=vn, vt=vt, mu=mu)
    vel, om = rows[-1][2][0], rows[-1][3][0]
    dvt = vt - vel[0]
    assert dvt == pytest.approx(mu * (1 + e) * vn, rel=0.05)
    # the friction impulse m dvt at lever arm R spins the disk: I omega = m dvt R (clockwise
    # is negative for a disk sliding to +x)
    m, inertia = float(model.masses[0]), float(model.inertias[0])
    assert -om == pytest.approx(m * dvt * 1.0 / inertia, rel=0.05)
    # normal restitution survives the sliding (the spinning disk rolls over its nodes: 5 %)
    assert vel[1] == pytest.approx(e * vn, rel=0.05)


@pytest.mark.parametrize("quantity", ["restitution", "friction"])
def test_node_count_independence(quantity):
    """Restitution and the sliding friction impulse at 1x, 2x and 4x the default node count."""
    values = []
    for n_nodes in (100, 200, 400):
        if quantity == "restitution":
            rows, _, _ = drop_disk(0.4, n_nodes=n_nodes)
            values.append(rows[-1][2][0, 1])
        else:
            mu = 0.3
            vt = 4.0 * 3.0 * mu * 1.4
            rows, _, _ = drop_disk(0.4, n_nodes=n_nodes, vt=vt, mu=mu)
            values.append(vt - rows[-1][2][0, 0])
    values = np.array(values)
    assert np.all(np.abs(values / values[0] - 1.0) < 0.05), values


def test_wall_half_plane_normal_and_rest_on_floor():
    """A disk settles on the floor with the static overlap m g / k_n and no drift."""
    mat = material(gravity=G0, k_n=1e7, k_s=1e7)
    g = disk_grain(1.0, n_nodes=100)
    model, state = drop(g, 1.05, params=mat)
    solver = Solver(model)
    report = solver.run(state, t_max=20.0)
    assert report.at_rest
    s = state.numpy()
    m = float(model.masses[0])
    lowest = s["positions"][0, 1] + g.nodes[:, 1].min()
    # the Lehmer depth of a resolved contact is a little below the deepest node's
    assert -lowest == pytest.approx(m * G0 / mat.material.k_n, rel=0.06)
    assert abs(s["positions"][0, 0]) < 1e-4


def test_incline_wall_normal_direction():
    wall = HalfPlane.incline(math.radians(30))
    assert np.allclose(wall.normal, (-0.5, math.sqrt(3) / 2))
    assert wall.distance(np.array([[0.0, 1.0]]))[0] == pytest.approx(math.sqrt(3) / 2)


def test_non_convex_contact_has_one_patch_per_touching_place():
    """A disk wedged in the mouth of a C touches both tips: two contact patches, each pushing the
    disk out of the mouth; the pair's net force points out of the C."""
    from warpgrain.sim.scenes import c_grain

    c = c_grain(1.5, 0.9, 1.6)
    v = c.vertices
    edges = np.roll(v, -1, axis=0) - v
    cut = np.nonzero(np.hypot(*edges.T) > 0.5)[0]  # the two straight ends of the C
    assert len(cut) == 2
    tips = v[cut] + 0.5 * edges[cut]
    mouth = tips.mean(axis=0)
    out = mouth / np.linalg.norm(mouth)  # from the C's centroid out through the mouth
    half_gap = 0.5 * np.linalg.norm(tips[0] - tips[1])
    disk = disk_grain(half_gap + 0.05, n_nodes=100)
    mat = material()
    model, state = scene([c, disk], [0, 1], np.array([[0.0, 0.0], mouth]), params=mat)
    solver = Solver(model)
    cs = solver._detect(state)[0]
    flags = cs.h_flags[cs.active].numpy()[: cs.n_pairs]
    assert len(flags) == 1 and bin(int(flags[0])).count("1") == 2
    # one step from rest: the disk is pushed out of the mouth, the C the other way
    twin = state.twin()
    solver.step(state, twin, dt=1e-5)
    dv = twin.numpy()["velocities"]
    assert dv[1] @ out > 0 and dv[0] @ out < 0
    # symmetric up to where the nodes happen to fall on the two tips
    assert abs(dv[1] @ np.array([-out[1], out[0]])) < 0.1 * (dv[1] @ out)
