"""Energy conservation, coming to rest and staying there, determinism, blow-up detection."""

import math

import numpy as np
import pytest

from warpgrain.sim import Box, HalfPlane, SimulationUnstable, Solver, get_preset
from warpgrain.sim.scenes import c_grain, disk_grain, drop, pluviation, rectangle_grain, scene


def total_energy(solver, state):
    return solver.energy(state)["total"]


def test_elastic_frictionless_gas_conserves_energy():
    """Disks and squares, e = 1, mu = 0, no gravity, in a closed box: the total energy (kinetic +
    elastic) drifts by < 1 % in 1e4 steps."""
    # dt_factor 0.05: each collision's energy error is ~ (omega dt)^2 (symplectic Euler across the
    # kink where a contact starts), so elastic collisions need a finer step than dissipative ones
    mat = get_preset("paper").replace(
        k_n=1e7, k_s=1e7, mu=0.0, e_n=1.0, e_s=1.0, gravity=0.0, dt_factor=0.05, global_damping=0.0
    )
    shapes = [disk_grain(1.0, n_nodes=80), rectangle_grain(1.6, 1.2, n_nodes=80)]
    rng = np.random.default_rng(3)
    n = 24
    xy = np.stack(np.meshgrid(np.arange(6) * 3.0 + 2.0, np.arange(4) * 3.0 + 2.0), -1).reshape(-1, 2)
    v = rng.normal(0.0, 3.0, (n, 2))
    lid = HalfPlane((0.0, 13.0), (0.0, -1.0))
    model, state = scene(shapes, np.arange(n) % 2, xy, rng.uniform(0, 2 * np.pi, n), v,
                         rng.normal(0.0, 1.0, n), walls=[lid], box=Box(19.0, 13.0), params=mat)
    assert model.n_walls == 4
    solver = Solver(model)
    e0 = total_energy(solver, state)
    report = solver.run(state, max_steps=10_000, until_rest=False)
    assert report.steps == 10_000
    assert report.contact_patches > 1000  # it really was a colliding gas
    e1 = total_energy(solver, state)
    assert abs(e1 - e0) < 0.01 * e0


@pytest.fixture(scope="module")
def settled_pile():
    """A small frictional pile of disks, squares and C grains settled in a narrow box."""
    mat = get_preset("paper").replace(k_n=1e8, k_s=1e8, rest_speed=1e-3, rest_time=0.2)
    shapes = [disk_grain(0.5, n_nodes=60), rectangle_grain(0.9, 0.8, n_nodes=60),
              c_grain(0.6, 0.35, 1.4, n_nodes=90)]
    model, state = pluviation(shapes, 12, box=Box(6.0, 20.0), seed=5, params=mat, spacing=1.5, per_row=4,
                              speed=2.0)
    solver = Solver(model)
    report = solver.run(state, t_max=30.0)
    assert report.at_rest, report
    # the last 1e-5 m of settling after the rest criterion first holds
    solver.run(state, max_steps=50_000, until_rest=False)
    return solver, state


def test_pile_stays_at_rest_for_1e5_steps(settled_pile):
    solver, state = settled_pile
    s0 = state.numpy()
    e0 = solver.energy(state)
    # 10 x 1e4 steps: the energy must not grow at any point, not just between the ends
    steps = 0
    for _ in range(10):
        report = solver.run(state, max_steps=10_000, until_rest=False)
        steps += report.steps
        assert report.substeps == 0
        e = solver.energy(state)
        assert math.isfinite(e["total"])
        assert e["total"] <= e0["total"] + 1e-6 * abs(e0["potential"])
    s1 = state.numpy()
    assert steps == 100_000
    assert all(np.all(np.isfinite(v)) for v in s1.values())
    # no creep: nothing moved more than 2 micrometres (grains are 1 m), nothing turned
    assert np.abs(s1["positions"] - s0["positions"]).max() < 2e-6
    assert np.abs(s1["angles"] - s0["angles"]).max() < 1e-5
    # no energy gain
    e1 = solver.energy(state)
    assert e1["total"] <= e0["total"] + 1e-6 * abs(e0["potential"])
    assert e1["kinetic"] < 1e-3


def test_c_grain_comes_to_rest_and_stays():
    mat = get_preset("paper").replace(k_n=1e8, k_s=1e8)
    g = c_grain(1.5, 0.9, 1.6)
    model, state = drop(g, 2.5, velocity=(0.5, -1.0), angle=0.3, omega=0.5, params=mat)
    solver = Solver(model)
    report = solver.run(state, t_max=20.0)
    assert report.at_rest
    s0 = state.numpy()
    solver.run(state, max_steps=100_000, until_rest=False)
    s1 = state.numpy()
    assert np.abs(s1["positions"] - s0["positions"]).max() < 1e-5
    assert np.abs(s1["angles"] - s0["angles"]).max() < 1e-5


def test_same_seed_same_result_on_cpu():
    shapes = [disk_grain(1.0), rectangle_grain(2.0, 1.5)]
    mat = get_preset("fast")
    out = []
    for _ in range(2):
        model, state = pluviation(shapes, 30, box=Box(20.0, 60.0), seed=11, params=mat, per_row=3)
        Solver(model).run(state, max_steps=3000, until_rest=False)
        out.append(state.numpy())
    for key in out[0]:
        assert np.array_equal(out[0][key], out[1][key])


def test_dt_far_above_stable_raises():
    """40x the automatic dt with Table 3's k_n (omega dt = 3.3 on the floor contact: symplectic
    Euler is unstable beyond 2) raises `SimulationUnstable`, saying where, why and what to do.
    Over a range of dt and stiffness a run either raises or returns the right answer, never NaN or
    silently wrong numbers. (Sub-steps are no rescue: they limit how far a grain moves toward what
    it can touch, and a slow grain on the floor moves less than `SolverSettings.max_node_step` level-set
    cells per step even at 40x the dt, where the contact itself is unstable.)"""
    mat = get_preset("paper")
    model, state = drop(disk_grain(1.0), 1.05, velocity=(0.0, -0.5), params=mat)
    solver = Solver(model, dt=40 * Solver.stable_dt(model))
    with pytest.raises(SimulationUnstable) as info:
        solver.run(state, t_max=5.0)
    err = info.value
    assert err.grain == 0
    assert err.step > 0
    assert 0.0 < err.time < 5.0
    assert err.cause
    text = str(err)
    assert text.startswith(f"simulation unstable at step {err.step} (t = ")
    assert err.cause in text and "use a smaller dt" in text

    outcomes = {}
    for k in (1e8, 1e11):
        for factor in (5, 10, 20, 40, 100, 1000):
            mat = get_preset("paper").replace(k_n=k, k_s=k)
            model, state = drop(disk_grain(1.0), 1.05, velocity=(0.0, -0.5), params=mat)
            solver = Solver(model, dt=factor * Solver.stable_dt(model))
            e0 = solver.energy(state)["total"]
            try:
                report = solver.run(state, t_max=5.0)
            except SimulationUnstable as exc:
                assert "use a smaller dt" in str(exc)
                outcomes[k, factor] = "raised"
                continue
            outcomes[k, factor] = "sub-stepped" if report.substeps else "ok"
            snap = state.numpy()
            assert all(np.all(np.isfinite(v)) for v in snap.values())
            # at rest on the floor, where a 100-gon of radius 1 m rests: the right answer
            assert report.at_rest
            assert abs(snap["positions"][0, 1] - 1.0) < 2e-3
            assert abs(snap["positions"][0, 0]) < 1e-4
            assert solver.energy(state)["total"] < e0
    assert outcomes[1e11, 40] == outcomes[1e11, 1000] == outcomes[1e8, 40] == "raised"
    assert outcomes[1e11, 5] == outcomes[1e8, 5] == "ok"


def test_deep_initial_overlap_raises():
    mat = get_preset("paper").replace(k_n=1e8, k_s=1e8, gravity=0.0)
    g = disk_grain(1.0)
    model, state = scene([g], [0, 0], np.array([[0.0, 0.0], [1.0, 0.0]]), params=mat)
    with pytest.raises(SimulationUnstable, match="overlap"):
        Solver(model).run(state, max_steps=200, until_rest=False)


def test_float64_runs_and_agrees_with_float32():
    out = []
    for dtype in ("float32", "float64"):
        mat = get_preset("paper").replace(k_n=1e8, k_s=1e8)
        model, state = drop(disk_grain(1.0), 1.3, velocity=(0.3, -1.0), params=mat, dtype=dtype)
        Solver(model).run(state, t_max=1.0, until_rest=False)
        out.append(state.numpy())
    assert out[1]["positions"].dtype == np.float64
    assert np.allclose(out[0]["positions"], out[1]["positions"], atol=1e-3)


def test_stable_dt_formula():
    mat = get_preset("paper")
    model, _ = drop(disk_grain(1.0).scaled_to_area(6.0), 3.0, params=mat)
    # analytic, for a disk of area 6 m^2: m = density * 6 and I = m R^2 / 2 (the 720-gon's are the
    # circle's to ~1e-5), so two disks touching at lever arm r have m_crit = m / (2 (1 + 2 r^2 / R^2)):
    # m / 6 at r = R. The engine's r is its bounding radius, which adds a quarter level-set cell
    # (a culling margin: 1.2 % here), so dt is ~1 % more conservative than at r = R.
    m = mat.material.density * 6.0
    big_r = math.sqrt(6.0 / math.pi)
    assert model.masses[0] == pytest.approx(m, rel=1e-4)
    assert model.inertias[0] == pytest.approx(m * big_r**2 / 2.0, rel=1e-4)
    r = float(model.radii[0])
    assert 1.0 < r / big_r < 1.02
    m_crit = m / (2.0 * (1.0 + 2.0 * r**2 / big_r**2))
    assert model.critical_mass == pytest.approx(m_crit, rel=1e-3)
    # Against the analytic m / 6 (lever arm R): never larger (the margin only makes dt smaller),
    # and smaller by at most the margin's share: (3 / (1 + 2 * 1.02^2))^(1/2) = 0.9868 at r / R = 1.02.
    dt_analytic = mat.solver.dt_factor * math.sqrt(m / 6.0 / max(mat.material.k_n, mat.material.k_s))
    assert 0.9868 * dt_analytic < Solver.stable_dt(model) <= dt_analytic
    dt_code = mat.solver.dt_factor * math.sqrt(m_crit / mat.material.k_n)
    assert Solver.stable_dt(model) == pytest.approx(dt_code, rel=1e-3)
    assert Solver(model, dt=1e-5).dt == 1e-5


def test_settling_damping_stops_a_disk_rocking_on_its_facets():
    """At Table 3's stiffness a 100-node disk is a 100-gon: set rolling slowly on the floor it
    rocks on a facet with hardly any loss. The global damping of touching grains brings it to
    rest; without it, it is still rocking."""
    g = disk_grain(1.0).scaled_to_area(6.0)
    r = g.bounding_radius
    out = {}
    for gamma in (0.0, 1.0):
        mat = get_preset("paper").replace(global_damping=gamma)
        model, state = drop(g, r - 1e-6, velocity=(0.05, 0.0), omega=-0.05 / r, params=mat)
        out[gamma] = Solver(model).run(state, t_max=8.0)
    assert out[1.0].at_rest
    assert not out[0.0].at_rest and out[0.0].max_speed > 0.01
