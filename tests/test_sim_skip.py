"""What the engine skips when a scene does not need it changes no result (benchmarks/bench_skip.py
measures the time it saves)."""

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.sim import Box, Model, Solver, get_preset
from warpgrain.sim.scenes import disk_grain, pluviation, rectangle_grain, scene


def small_pour(mat, shapes=None, n=40, speed=5.0, seed=2, **model_kw):
    """A short pour, slow enough that no step is sub-stepped (so chunking cannot matter)."""
    shapes = shapes or [disk_grain(1.0, n_nodes=48)]
    model, state = pluviation(shapes, n, box=Box(20.0, 60.0), seed=seed, params=mat, per_row=7,
                              spacing=2.5, speed=speed)
    if model_kw:
        model = Model(model.grain_types, model.type_of_grain, mat, box=model.box, **model_kw)
        snap = state.numpy()
        state = model.state(snap["positions"], snap["angles"], snap["velocities"], snap["omegas"])
    return model, state


def same(a: dict, b: dict) -> bool:
    return all(np.array_equal(a[k], b[k]) for k in a)


def test_frictionless_scene_carries_no_tangential_history_and_matches_the_general_kernels():
    mat = get_preset("fast").replace(mu=0.0)
    out = []
    for spec in (True, {"single_type"}):
        model, state = small_pour(mat, specialise=spec)
        assert model.frictional is (spec is not True)
        cs = state.contacts
        width = cs.h_xi[0].shape[1]
        assert width == (0 if spec is True else 8) and cs.w_pt.shape[1] == width
        report = Solver(model).run(state, max_steps=6000, until_rest=False)
        assert report.contacts > 10
        out.append(state.numpy())
    assert same(out[0], out[1])


def test_one_shape_registered_once_or_ten_times_gives_the_same_bits():
    mat = get_preset("fast")
    g = disk_grain(1.0, n_nodes=48)
    out = []
    for shapes in ([g], [g] * 10):
        model, state = small_pour(mat, shapes=shapes)
        assert model.single_type is (len(shapes) == 1)
        Solver(model).run(state, max_steps=6000, until_rest=False)
        out.append(state.numpy())
    assert same(out[0], out[1])


def test_callbacks_and_step_by_step_do_not_change_results():
    """Recording (a callback that reads contacts every few steps), Solver.run in graph chunks,
    Solver.run without graphs (``record_graphs=False``) and Solver.step one step at a time take the
    same steps, bit for bit."""
    mat = get_preset("fast")
    shapes = [disk_grain(1.0, n_nodes=48), rectangle_grain(2.0, 1.2, n_nodes=48)]
    out = []
    for mode in ("plain", "callback", "step", "no_graphs"):
        model, state = small_pour(mat, shapes=shapes)
        solver = Solver(model, record_graphs=mode != "no_graphs")
        if mode == "step":
            a, b = state, state.twin()
            for _ in range(4000):
                solver.step(a, b)
                a, b = b, a
        else:
            cb = (lambda st, step, t, s=solver: s.contact_pairs(st)) if mode == "callback" else None
            report = solver.run(state, max_steps=4000, until_rest=False, callback=cb, callback_every=37)
            assert report.substeps == 0 and report.contacts > 10 and report.pair_rebuilds > 20
        out.append(state.numpy())
    assert same(out[0], out[1]) and same(out[0], out[2]) and same(out[0], out[3])


def test_neighbour_list_lists_each_grains_partners_in_ascending_order():
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 25, (80, 2))
    model, state = scene([disk_grain(1.0, n_nodes=40)], np.zeros(80, int), pos,
                         params=get_preset("paper").replace(gravity=0.0))
    count = Solver(model).build_pairs(state, skin=2.0)
    cs = state.contacts
    key = cs.pair_i[cs.active].numpy()[:count].astype(np.int64) * 1000 + cs.pair_j[cs.active].numpy()[:count]
    assert count > 100 and np.all(np.diff(key) > 0)


def test_unknown_specialisation_is_a_user_error():
    with pytest.raises(UserError):
        Model([disk_grain(1.0)], [0], "fast", specialise={"no_such_thing"})


def test_stencil_cache_changes_no_bit_and_saves_level_set_samples():
    """The refinement stencils reuse the exact distances of the node scan ("stencil_cache"): a
    frictional pour of non-convex and elongated grains (two-hump, curved and flat contacts) takes
    the same steps bit for bit as the narrowphase that evaluates every stencil node again, with
    fewer level-set samples."""
    from shape_cases import c_shape, ellipse

    from warpgrain.shape.grain import Grain
    from warpgrain.sim.model import SPECIALISATIONS

    shapes = [Grain.from_polygon(c_shape(0.8, 0.5), n_nodes=60),
              Grain.from_polygon(ellipse(1.15, 0.5, n=400), n_nodes=48), disk_grain(0.9, n_nodes=40)]
    out, samples = [], []
    for spec in (set(SPECIALISATIONS) - {"stencil_cache", "node_lists"}, {*SPECIALISATIONS} - {"node_lists"}):
        model, state = small_pour(get_preset("fast"), shapes=shapes, n=36, specialise=spec)
        assert model.stencil_cache is ("stencil_cache" in spec)
        report = Solver(model).run(state, max_steps=5000, until_rest=False)
        assert report.contacts > 10
        out.append(state.numpy())
        samples.append(report.ls_samples)
    assert same(out[0], out[1])
    assert samples[1] < 0.97 * samples[0]


def mixed_shapes():
    """Non-convex (C), elongated (ellipse) and round grains: two-hump, curved and flat contacts."""
    from shape_cases import c_shape, ellipse

    from warpgrain.shape.grain import Grain

    return [Grain.from_polygon(c_shape(0.8, 0.5), n_nodes=60),
            Grain.from_polygon(ellipse(1.15, 0.5, n=400), n_nodes=48), disk_grain(0.9, n_nodes=40)]


def without(name):
    from warpgrain.sim.model import SPECIALISATIONS

    return set(SPECIALISATIONS) - {name}


@pytest.mark.parametrize("seed", [2, 7])
def test_node_lists_change_no_bit_along_a_frictional_pour(seed):
    """Candidate-node lists ("node_lists": each listed pair scans only the node ranges that can
    reach the other grain's screen before the next neighbour-list build, `kernels.pair_nodes`) see
    the same candidates in the same order as the scan of every node chunk near the other grain, so
    a frictional pour of rotating non-convex and elongated grains takes the same steps bit for bit
    (not merely within float32 rounding: the same arithmetic on the same nodes), with fewer node
    checks."""
    out, checks = [], []
    for spec in (without("node_lists"), True):
        model, state = small_pour(get_preset("fast"), shapes=mixed_shapes(), n=36, seed=seed, specialise=spec)
        assert model.node_lists is (spec is True)
        report = Solver(model).run(state, max_steps=5000, until_rest=False)
        assert report.contacts > 10 and report.pair_rebuilds > 20
        out.append(state.numpy())
        checks.append(report.node_checks)
    assert same(out[0], out[1])
    assert checks[1] < 0.8 * checks[0]


def test_node_lists_change_no_bit_on_a_settled_packing():
    """On a settled pile the lists give the full narrowphase's contact forces bit for bit, from a
    fresh list and along 2000 steps of one built with the skin."""
    mat = get_preset("fast").replace(global_damping=5.0, rest_time=0.2)
    model, state = small_pour(mat, shapes=mixed_shapes(), n=36, seed=3)
    assert Solver(model).run(state, t_max=30.0, until_rest=True).at_rest
    snap = state.numpy()
    forces, out, checks = [], [], []
    for spec in (without("node_lists"), True):
        model = Model(model.grain_types, model.type_of_grain, mat, box=model.box, specialise=spec)
        st = model.state(snap["positions"], snap["angles"], snap["velocities"], snap["omegas"])
        solver = Solver(model)
        f0 = solver.contact_forces(st)
        report = solver.run(st, max_steps=2000, until_rest=False)
        assert report.contacts > 30
        forces.append((*f0, *solver.contact_forces(st)))
        out.append(st.numpy())
        checks.append(report.node_checks)
    assert all(np.array_equal(a, b) for a, b in zip(*forces, strict=True))
    assert np.count_nonzero(forces[0][0]) > 40
    assert same(out[0], out[1])
    assert checks[1] < 0.8 * checks[0]


def test_node_lists_hold_a_fast_spinning_elongated_grain():
    """The lists are guaranteed under rotation too: a pair uses them only while its grains have moved
    and turned by at most the skin (|dx| + |dtheta| r each, since the build), which the neighbour
    list's translational skin rule does not see. An ellipse spinning at 20 rad/s in place beside a
    disk starts with its flat side 0.7 m from it (no node of either within the lists' reach) and
    sweeps its tip into it within 0.08 s without the list being rebuilt (the centres do not move):
    with lists that ignored the turn the tip would pass through the disk unseen; here it strikes
    it exactly as the full narrowphase has it."""
    from shape_cases import ellipse

    from warpgrain.shape.grain import Grain

    shapes = [Grain.from_polygon(ellipse(1.15, 0.4, n=400), n_nodes=48), disk_grain(0.9, n_nodes=40)]
    mat = get_preset("fast").replace(gravity=0.0)
    out = []
    for spec in (without("node_lists"), True):
        model = Model(shapes, [0, 1], mat, specialise=spec)
        state = model.state(np.array([[0.0, 0.0], [0.0, 2.0]]), np.zeros(2), np.zeros((2, 2)),
                            np.array([20.0, 0.0]))
        report = Solver(model).run(state, t_max=0.15, until_rest=False)
        assert report.contact_patches > 0
        out.append(state.numpy())
    assert np.hypot(*out[1]["velocities"][1]) > 1.0  # the disk was struck
    assert same(out[0], out[1])
