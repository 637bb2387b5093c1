"""Sleeping grains (`SolverSettings.sleep_speed` > 0): no contact or integration work until touched."""

import numpy as np
import pytest
import warp as wp

from warpgrain.sim import Box, Model, Solver, get_preset
from warpgrain.sim.scenes import disk_grain, pluviation, scene

R = 0.5
ROWS = (8, 7, 6, 5)
N_PILE = sum(ROWS)
DROP_HEIGHT = 20.0  # m above the top row: falls for ~2 s, lands at ~20 m/s


def material(sleep_speed: float = 0.01, **kw):
    return get_preset("paper").replace(k_n=1e8, k_s=1e8, sleep_speed=sleep_speed, sleep_time=0.1, **kw)


def drop_scene(mat, **model_kw):
    """A hexagonal pile of 26 disks filling a narrow box, and one more disk 20 m above it."""
    s = 2 * R
    pos = [(R + 0.5 * s * k + s * i + 0.001 * k, R + k * s * 0.8661)
           for k, cnt in enumerate(ROWS) for i in range(cnt)]
    top = max(p[1] for p in pos)
    pos.append((4.0, top + DROP_HEIGHT))
    g = disk_grain(R, n_nodes=40)
    if model_kw:
        model = Model([g], np.zeros(len(pos), np.int32), mat, box=Box(8.02, 20.0), **model_kw)
        return model, model.state(np.array(pos))
    return scene([g], np.zeros(len(pos), int), np.array(pos), box=Box(8.02, 20.0), params=mat)


def drop(sleep_speed: float) -> dict:
    model, state = drop_scene(material(sleep_speed))
    solver = Solver(model)
    out = {"model": model}
    out["pre"] = solver.run(state, t_max=1.6, until_rest=False)  # the pile settles (and sleeps)
    out["before"] = state.numpy()
    out["quiet"] = solver.run(state, t_max=0.2, until_rest=False)  # the disk is still in the air
    awake_pile = []
    pile_ke = []  # J/m, kinetic energy of the pile (translation), every 16 steps
    m = model.masses[:N_PILE]

    def watch(st, step, t):
        if step % 64 == 0:
            awake_pile.append(int(np.count_nonzero(~st.sleeping()[:N_PILE])))
        v = st.velocities.numpy()[:N_PILE]
        pile_ke.append(0.5 * float(np.sum(m * np.sum(v.astype(np.float64) ** 2, axis=1))))

    out["post"] = solver.run(state, t_max=2.0, until_rest=False, callback=watch, callback_every=16)
    out["awake_pile"] = awake_pile
    out["pile_ke"] = np.array(pile_ke)
    out["after"] = state.numpy()
    return out


@pytest.fixture(scope="module")
def drops():
    return {"sleep": drop(0.01), "no_sleep": drop(0.0)}


def test_sleeping_pile_does_no_narrowphase_work(drops):
    d = drops["sleep"]
    assert d["model"].k.sleeping
    assert d["pre"].sleeping == N_PILE  # the whole pile sleeps; the falling disk does not
    q = d["quiet"]
    # nothing but sleeping pairs near each other: no node tests, no level-set samples ...
    assert q.node_checks == 0 and q.ls_samples == 0
    # ... and every pair of sleepers whose bounding circles overlap, and every sleeper's wall
    # check, was skipped, each step
    x = d["before"]["positions"][:N_PILE]
    r = d["model"].radii[:N_PILE]
    dist = np.hypot(*(x[:, None] - x[None]).transpose(2, 0, 1))
    near = int(np.count_nonzero(np.triu(dist < r[:, None] + r[None], 1)))
    assert q.skipped == q.steps * (near + N_PILE)
    assert q.contacts > 30  # the pile's contacts are still there (cached)
    # without sleep the same quiet stretch tests nodes every step
    assert drops["no_sleep"]["quiet"].node_checks > 1000 * q.steps
    assert drops["no_sleep"]["quiet"].skipped == 0 and drops["no_sleep"]["pre"].sleeping == 0


def test_dropped_grain_wakes_the_pile_and_it_responds(drops):
    d, ref = drops["sleep"], drops["no_sleep"]
    # the impact wakes the whole pile (20 m/s), and it goes back to sleep afterwards
    assert max(d["awake_pile"]) == N_PILE
    assert d["awake_pile"][0] == 0
    moved = np.abs(d["after"]["positions"] - d["before"]["positions"])[:N_PILE].max()
    assert moved > 5e-3  # the pile was pushed (m)
    # and it responded as the pile without sleep did: the kinetic energy the impact put into it,
    # at its peak and over the 2 s after the impact, within 1 % and 2 % (the final positions of
    # the bottom row are not a measure: the box leaves them 2 cm of play, and which way they
    # shift is as sensitive to the last bit as a coin toss)
    ke, ke_ref = d["pile_ke"], ref["pile_ke"]
    assert ke.shape == ke_ref.shape and ke_ref.max() > 1e4
    assert abs(ke.max() / ke_ref.max() - 1) < 0.01
    assert abs(ke.sum() / ke_ref.sum() - 1) < 0.02
    # the dropped disk ended on top of the pile, as without sleep
    top = max(d["before"]["positions"][:N_PILE, 1])
    for r in (d, ref):
        assert top < r["after"]["positions"][-1, 1] < top + 2 * R
    assert abs(d["after"]["positions"][-1, 1] - ref["after"]["positions"][-1, 1]) < 0.02 * 2 * R


def test_load_change_wakes_sleepers_without_a_fast_touch():
    """A disk set down gently on a sleeping pile wakes the grains under it through the load
    rule alone (sleep_speed well above its landing speed), unless sleep_force is huge."""
    woke = {}
    for sleep_force in (0.1, 1e6):
        model, state = drop_scene(material(sleep_speed=0.5, sleep_force=sleep_force))
        solver = Solver(model)
        solver.run(state, t_max=1.0, until_rest=False)
        assert int(np.count_nonzero(state.sleeping()[:N_PILE])) == N_PILE
        snap = state.numpy()
        pos = snap["positions"].copy()
        # set the falling disk down 1 mm above the top grain (lands at 0.14 m/s < 0.5)
        i_top = int(np.argmax(pos[:N_PILE, 1]))
        pos[-1] = pos[i_top] + (0.0, 2 * R + 1e-3)
        wp.copy(state.positions, wp.array(pos, dtype=wp.vec2d, device=model.device))
        state.velocities.zero_()
        solver.build_pairs(state)
        ever = np.zeros(N_PILE, bool)

        def watch(st, step, t, ever=ever):
            ever[:] |= ~st.sleeping()[:N_PILE]

        solver.run(state, t_max=0.3, until_rest=False, callback=watch, callback_every=8)
        woke[sleep_force] = ever.copy()
    assert woke[0.1][i_top]  # the loaded grain woke (and the load change spread below it)
    assert not woke[1e6].any()  # (the test can tell: with the load rule off, nothing wakes)


def test_sleep_off_is_bitwise_the_engine_without_sleep_code():
    out = []
    for spec in (True, {"frictionless", "single_type"}):  # the second compiles the sleep code in
        model, state = drop_scene(material(sleep_speed=0.0), specialise=spec)
        assert model.k.sleeping is (spec is not True)
        report = Solver(model).run(state, t_max=2.0, until_rest=False)
        assert report.sleeping == 0 and report.skipped == 0
        out.append(state.numpy())
    for key in out[0]:
        assert np.array_equal(out[0][key], out[1][key])


def test_same_seed_same_result_with_sleep():
    g = disk_grain(0.5, n_nodes=40)
    out = []
    for _ in range(2):
        model, state = pluviation([g], 16, box=Box(5.0, 30.0), seed=7, params=material(), spacing=1.2,
                                  per_row=4, speed=2.0)
        report = Solver(model).run(state, t_max=4.0)
        out.append((state.numpy(), state.sleeping(), report))
    assert out[0][2].sleeping > 0  # sleep happened
    assert np.array_equal(out[0][1], out[1][1])
    for key in out[0][0]:
        assert np.array_equal(out[0][0][key], out[1][0][key])
    assert out[0][2].steps == out[1][2].steps


def test_sleep_parameters_are_validated():
    from warpgrain.errors import UserError

    for bad in ({"sleep_speed": -1.0}, {"sleep_time": 0.0}, {"sleep_force": float("nan")}):
        with pytest.raises(UserError):
            get_preset("fast").replace(**bad)
    assert get_preset("fast").solver.sleep_speed == 0.0 and get_preset("paper").solver.sleep_speed == 0.0
