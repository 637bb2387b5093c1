"""Presets, the pluviation gas state, model packing of types, broadphase and contact queries."""

import dataclasses

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.sim import Box, Material, Preset, Solver, SolverSettings, get_preset
from warpgrain.sim.presets import MATERIAL_FIELDS, SOLVER_FIELDS, damping_ratio
from warpgrain.sim.scenes import c_grain, disk_grain, pluviation, rectangle_grain, scene


def test_paper_preset_is_table_3():
    m = get_preset("paper").material
    assert (m.density, m.k_n, m.k_s, m.mu, m.e_n, m.e_s) == (2650.0, 1e11, 1e11, 0.5, 0.4, 0.5)
    assert get_preset("FAST").name == "fast"
    with pytest.raises(UserError, match="unknown preset"):
        get_preset("slow")


def test_preset_names_material_and_solver_settings():
    fast = get_preset("fast")
    assert isinstance(fast, Preset) and isinstance(fast.material, Material)
    assert isinstance(fast.solver, SolverSettings)
    # physics on the material, numerics on the solver settings, no field in both
    assert set(MATERIAL_FIELDS) == {"density", "k_n", "k_s", "mu", "e_n", "e_s", "gravity", "global_damping",
                                    "damping_speed"}
    assert not set(MATERIAL_FIELDS) & set(SOLVER_FIELDS)
    # one call changes fields of either part by name, each part validated again
    v = fast.replace(k_n=1e10, rest_speed=0.02)
    assert (v.name, v.material.k_n, v.solver.rest_speed) == ("fast", 1e10, 0.02)
    assert v.material.k_s == fast.material.k_s and v.solver.dt_factor == fast.solver.dt_factor
    assert fast.material.k_n == 1e9  # presets are frozen: replace copies
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.material.k_n = 1.0  # type: ignore[misc]
    assert get_preset(v) is v
    assert fast.replace(name="mine").name == "mine"
    with pytest.raises(UserError, match="no parameter 'k'.*material: density"):
        fast.replace(k=1e9)
    with pytest.raises(UserError, match="a Material alone is not a preset"):
        get_preset(Material())  # type: ignore[arg-type]
    # the flat dict of result files and sweep hashes: material fields, solver fields, name
    flat = fast.as_dict()
    assert list(flat) == [*MATERIAL_FIELDS, *SOLVER_FIELDS, "name"]
    assert flat["k_n"] == 1e9 and flat["dt_factor"] == 0.5 and flat["name"] == "fast"


@pytest.mark.parametrize(
    "change, words",
    [
        ({"k_n": float("nan")}, "material parameter k_n must be a positive finite number"),
        ({"e_n": 0.0}, r"restitution e_n must be a number in \(0, 1\]"),
        ({"mu": -0.1}, "material parameter mu must be a finite number >= 0"),
        ({"check_every": 3}, "solver setting check_every must be a power of two >= 2"),
        ({"rest_fraction": 1.0}, r"solver setting rest_fraction must be a number in \[0, 1\)"),
        ({"dt_factor": 0.0}, "solver setting dt_factor must be a positive finite number"),
        ({"skin": True}, "solver setting skin must be a finite number >= 0"),
    ],
)
def test_a_bad_field_is_one_line_naming_it_and_its_range(change, words):
    with pytest.raises(UserError, match=words) as err:
        get_preset("paper").replace(**change)
    assert "\n" not in str(err.value)


def test_material_validation_and_damping_ratio():
    with pytest.raises(UserError):
        Material(k_n=float("nan"))
    with pytest.raises(UserError):
        Material(e_n=0.0)
    with pytest.raises(UserError):
        SolverSettings(check_every=3)
    assert damping_ratio(1.0) == 0.0
    # zeta from e and back through the linear spring-dashpot formula
    z = damping_ratio(0.4)
    assert np.exp(-np.pi * z / np.sqrt(1 - z * z)) == pytest.approx(0.4)


def test_model_holds_the_material_and_the_solver_the_settings():
    fast = get_preset("fast")
    model, _ = pluviation([disk_grain(1.0)], 4, box=Box(30.0, 40.0), seed=0, params=fast)
    assert model.material is fast.material and model.preset is fast
    solver = Solver(model)  # the preset's settings by default
    assert solver.settings is fast.solver
    # Solver(model, settings=...) overrides the numerics alone: dt scales with dt_factor
    finer = Solver(model, settings=fast.solver.replace(dt_factor=0.1))
    assert finer.dt == pytest.approx(solver.dt * 0.1 / 0.5, rel=1e-12)
    assert finer.skin == solver.skin and model.material.k_n == 1e9
    # sleep code is compiled into a model's kernels when it is built: a solver cannot add it
    assert not model.sleeping
    with pytest.raises(UserError, match="sleep_speed > 0 needs a model built with sleep code"):
        Solver(model, settings=fast.solver.replace(sleep_speed=0.01))
    sleepy, _ = pluviation([disk_grain(1.0)], 4, box=Box(30.0, 40.0), seed=0,
                           params=fast.replace(sleep_speed=0.01))
    assert sleepy.sleeping and Solver(sleepy).settings.sleep_speed == 0.01
    with pytest.raises(UserError, match="settings must be SolverSettings"):
        Solver(model, settings=fast)  # type: ignore[arg-type]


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
