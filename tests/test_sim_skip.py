"""What the engine skips when a scene does not need it changes no result (benchmarks/bench_skip.py
measures the time it saves)."""

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.sim import Box, Model, Solver, get_preset
from warpgrain.sim.scenes import disk_grain, pluviation, rectangle_grain, scene


def small_pour(mat, shapes=None, n=40, speed=5.0, **model_kw):
    """A short pour, slow enough that no step is sub-stepped (so chunking cannot matter)."""
    shapes = shapes or [disk_grain(1.0, n_nodes=48)]
    model, state = pluviation(shapes, n, box=Box(20.0, 60.0), seed=2, params=mat, per_row=7,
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
    for spec in (set(SPECIALISATIONS) - {"stencil_cache"}, True):
        model, state = small_pour(get_preset("fast"), shapes=shapes, n=36, specialise=spec)
        assert model.stencil_cache is (spec is True)
        report = Solver(model).run(state, max_steps=5000, until_rest=False)
        assert report.contacts > 10
        out.append(state.numpy())
        samples.append(report.ls_samples)
    assert same(out[0], out[1])
    assert samples[1] < 0.97 * samples[0]
