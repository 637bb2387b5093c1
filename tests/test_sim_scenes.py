"""Presets, the pluviation gas state, model packing of types, broadphase and contact queries."""

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.sim import Box, Material, Solver, get_preset
from warpgrain.sim.presets import damping_ratio
from warpgrain.sim.scenes import c_grain, disk_grain, pluviation, rectangle_grain, scene


def test_paper_preset_is_table_3():
    p = get_preset("paper")
    assert (p.density, p.k_n, p.k_s, p.mu, p.e_n, p.e_s) == (2650.0, 1e11, 1e11, 0.5, 0.4, 0.5)
    assert get_preset("FAST").name == "fast"
    with pytest.raises(UserError, match="unknown preset"):
        get_preset("slow")


def test_material_validation_and_damping_ratio():
    with pytest.raises(UserError):
        Material(k_n=float("nan"))
    with pytest.raises(UserError):
        Material(e_n=0.0)
    with pytest.raises(UserError):
        Material(check_every=3)
    assert damping_ratio(1.0) == 0.0
    # zeta from e and back through the linear spring-dashpot formula
    z = damping_ratio(0.4)
    assert np.exp(-np.pi * z / np.sqrt(1 - z * z)) == pytest.approx(0.4)


def test_pluviation_gas_state_is_the_papers():
    shapes = [disk_grain(1.0).scaled_to_area(6.0), rectangle_grain(2.4, 2.5).scaled_to_area(6.0)]
    model, state = pluviation(shapes, 900, seed=3)
    s = state.numpy()
    pos = s["positions"]
    # 15 per row, 6 m apart, centred in the 108 m box, first row 3 m above the floor
    xs = np.unique(np.round(pos[:, 0], 6))
    ys = np.unique(np.round(pos[:, 1], 6))
    assert len(xs) == 15 and np.allclose(np.diff(xs), 6.0) and xs[0] == pytest.approx(12.0)
    assert len(ys) == 60 and np.allclose(np.diff(ys), 6.0) and ys[0] == pytest.approx(3.0)
    speed = np.hypot(*s["velocities"].T)
    assert speed.max() <= 20.0 and speed.max() > 19.0
    assert np.all(s["omegas"] == 0.0)
    assert np.ptp(s["angles"]) > 6.0
    assert np.bincount(model.type_of_grain).tolist() == [450, 450]
    assert model.box == Box(108.0, 402.0) and model.n_walls == 3
    # same seed, same gas
    _, state2 = pluviation(shapes, 900, seed=3)
    for key, value in state2.numpy().items():
        assert np.array_equal(value, s[key])


def test_pluviation_counts_and_narrow_box():
    shapes = [disk_grain(1.0), disk_grain(0.8), rectangle_grain(1.5, 1.0)]
    model, state = pluviation(shapes, 40, box=Box(64.0, 402.0), counts=[10, 10, 20], seed=1)
    assert np.bincount(model.type_of_grain).tolist() == [10, 10, 20]
    xs = np.unique(np.round(state.numpy()["positions"][:, 0], 6))
    assert len(xs) == 10  # only 10 columns of 6 m fit in 64 m
    with pytest.raises(UserError):
        pluviation(shapes, 40, counts=[1, 2, 3])


def test_long_grains_get_non_overlapping_orientations():
    from shapely.geometry import Polygon

    long = rectangle_grain(6.2, 0.9)
    model, state = pluviation([long], 30, seed=2)
    s = state.numpy()
    polys = [Polygon(long.placed(p, a)) for p, a in zip(s["positions"], s["angles"], strict=True)]
    assert min(p.bounds[1] for p in polys) > 0.0  # the first row clears the floor
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            assert not polys[i].intersects(polys[j])


def test_level_sets_are_stored_once_per_type():
    shapes = [disk_grain(1.0), c_grain()]
    model, _ = pluviation(shapes, 50, box=Box(40.0, 100.0), seed=0)
    geo = model.geometry
    total = sum(g.levelset.values.size for g in shapes)
    assert geo.ls.shape[0] == total
    assert geo.node_pos.shape[0] == sum(len(g.nodes) for g in shapes)


def test_broadphase_matches_brute_force_and_contact_pairs():
    rng = np.random.default_rng(0)
    shapes = [disk_grain(1.0, n_nodes=60), rectangle_grain(2.0, 1.0, n_nodes=60)]
    n = 80
    pos = rng.uniform(0, 25, (n, 2))
    model, state = scene(shapes, np.arange(n) % 2, pos, rng.uniform(0, 6.3, n),
                         params=get_preset("paper").replace(gravity=0.0))
    solver = Solver(model)
    skin = 0.5
    count = solver.build_pairs(state, skin=skin)
    cs = state.contacts
    b = cs.active
    got = set(map(tuple, np.stack([cs.pair_i[b].numpy()[:count], cs.pair_j[b].numpy()[:count]], 1)))
    r = model.radii
    d = np.hypot(*(pos[:, None] - pos[None]).transpose(2, 0, 1))
    want = {(i, j) for i in range(n) for j in range(i + 1, n) if d[i, j] < r[i] + r[j] + skin}
    assert got == want
    # contact pairs: exact polygon overlap (shapely) for pairs clearly overlapping or apart
    from shapely.geometry import Polygon

    s = state.numpy()
    polys = [Polygon(shapes[t].placed(p, a))
             for t, p, a in zip(model.type_of_grain, s["positions"], s["angles"], strict=True)]
    pairs = set(map(tuple, solver.contact_pairs(state)))
    for i in range(n):
        for j in range(i + 1, n):
            inter = polys[i].intersection(polys[j]).area
            if inter > 1e-3:
                assert (i, j) in pairs
            elif polys[i].distance(polys[j]) > 0.05:
                assert (i, j) not in pairs
