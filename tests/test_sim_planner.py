"""`Solver.run`'s chunk planner (`warpgrain.sim.solver.plan_chunk`) as a plain function, and the
engine law it implements: a grain in free flight is never sub-stepped, a pair closing fast is, and
the neighbour skin widens while grains move fast."""

from __future__ import annotations

import math

import numpy as np
import pytest

from warpgrain.sim import HalfPlane, Solver, get_preset
from warpgrain.sim.kernels import N_CLOSE
from warpgrain.sim.scenes import disk_grain, scene
from warpgrain.sim.solver import MAX_SUBSTEP_LEVEL, SKIN_STEPS, plan_chunk, reach

DT = 8e-4
MOVE = 0.07
BASE_SKIN = 0.28
MAX_SKIN = 1.4
G = 9.81


def plan(v_close: float | list[float] = 0.0, **kw):
    args = {
        "phase_level": 0,
        "dt": DT,
        "check_every": 64,
        "v_max": 0.0,
        "v_close": [v_close] * N_CLOSE if np.isscalar(v_close) else v_close,
        "disp": 0.0,
        "gravity": G,
        "max_node_move": MOVE,
        "skin": BASE_SKIN,
        "base_skin": BASE_SKIN,
        "max_skin": MAX_SKIN,
        "may_rebuild": True,
    }
    args.update(kw)
    return plan_chunk(**args)


def coarsest_level(v: float, n: int = 1) -> int:
    """The level the speed limit asks for a pair approaching at v m/s within a chunk of n steps."""
    for level in range(MAX_SUBSTEP_LEVEL + 1):
        step = DT / (1 << level)
        if (v + G * n * step) * step <= MOVE:
            return level
    raise AssertionError("no level")


# ============================================================================ the plain function
@pytest.mark.parametrize("speed", [5.0, 80.0, 300.0])
def test_free_flight_is_never_sub_stepped(speed):
    """Nothing within reach (v_close 0): level 0 whatever the speed; the skin widens (one rebuild)
    instead of the step shrinking."""
    p = plan(0.0, v_max=speed, disp=0.1)
    if p.rebuild_skin:
        assert BASE_SKIN <= p.rebuild_skin <= MAX_SKIN
        p = plan(0.0, v_max=speed, disp=0.0, skin=p.rebuild_skin, may_rebuild=False)
    assert not p.problem and p.level == 0 and p.n_steps >= 1


@pytest.mark.parametrize("speed", [50.0, 100.0, 250.0, 2000.0])
def test_a_closing_pair_is_sub_stepped_to_the_speed_limit(speed):
    """A pair that can meet within one step and closes at v: the coarsest level m at which it
    moves at most max_node_move per step of dt / 2^m."""
    p = plan(speed, v_max=0.5 * speed, disp=0.0, skin=MAX_SKIN, may_rebuild=False)
    assert not p.problem and not p.rebuild_skin
    step = DT / (1 << p.level)
    assert (speed + G * p.n_steps * step) * step <= MOVE
    assert p.level == coarsest_level(speed, p.n_steps)
    if p.level > 0:  # the level above would break the limit, even for one step
        coarse = DT / (1 << (p.level - 1))
        assert (speed + G * coarse) * coarse > MOVE


def test_a_pair_that_cannot_meet_within_the_chunk_shortens_it_instead_of_sub_stepping():
    """200 m/s apart but only able to meet from 2^3 steps on: chunks of at most 4 steps of dt,
    no sub-steps (the pair is planned again when it is nearer)."""
    v_close = [0.0, 0.0, 0.0, 200.0, 200.0, 200.0, 200.0, 200.0, 200.0, 200.0, 200.0]
    p = plan(v_close[:N_CLOSE])
    assert p.level == 0 and p.n_steps == 4


def test_the_chunk_honours_its_limits():
    rng = np.random.default_rng(5)
    tps = 1 << MAX_SUBSTEP_LEVEL
    for _ in range(300):
        phase_level = int(rng.integers(0, 4))
        tick0 = tps >> phase_level
        steps_left = int(rng.integers(1, 100))
        ticks_left = tick0 * int(rng.integers(1, 200))
        to_cb = tick0 * int(rng.integers(1, 50))
        v = float(rng.uniform(0, 300))
        p = plan(v, phase_level=phase_level, steps_left=steps_left, ticks_left=ticks_left,
                 ticks_to_callback=to_cb, skin=MAX_SKIN, may_rebuild=False)
        assert not p.problem
        tick = tps >> p.level
        assert p.level >= phase_level
        assert p.n_steps & (p.n_steps - 1) == 0  # a power of two
        assert p.n_steps <= steps_left and p.n_steps * tick <= ticks_left and p.n_steps * tick <= to_cb


def test_random_plans_obey_the_speed_limit_and_the_skin():
    """The law on random monitor numbers: each plan keeps every reachable pair under the speed
    limit and every grain inside half the skin, or rebuilds first, and is the coarsest level that
    does."""
    rng = np.random.default_rng(11)
    for _ in range(500):
        v_max = float(rng.uniform(0, 150))
        near = int(rng.integers(0, N_CLOSE + 1))  # from which horizon something is in reach
        v_close = [0.0] * near + [float(rng.uniform(0, 2 * v_max))] * (N_CLOSE - near)
        v_close = list(np.maximum.accumulate(v_close))
        skin = float(rng.uniform(BASE_SKIN, MAX_SKIN))
        disp = float(rng.uniform(0, 0.5 * skin))
        p = plan(v_close, v_max=v_max, disp=disp, skin=skin)
        if p.rebuild_skin:
            assert BASE_SKIN <= p.rebuild_skin <= MAX_SKIN
            skin, disp = p.rebuild_skin, 0.0
            p = plan(v_close, v_max=v_max, disp=disp, skin=skin, may_rebuild=False)
        assert not p.problem
        step = DT / (1 << p.level)
        k = max(0, int(math.log2(p.n_steps)) - p.level)
        assert (v_close[k] + G * p.n_steps * step) * step <= MOVE * (1 + 1e-12)
        assert disp + reach(v_max, G, p.n_steps * step) <= 0.5 * skin * (1 + 1e-12)


def test_the_skin_widens_for_fast_grains_and_narrows_again():
    fast = plan(0.0, v_max=80.0, disp=0.0)
    want = min(max(2.0 * reach(80.0, G, SKIN_STEPS * DT), BASE_SKIN), MAX_SKIN)
    assert fast.rebuild_skin == pytest.approx(want)
    assert fast.rebuild_skin > BASE_SKIN
    slow = plan(0.0, v_max=0.01, disp=0.0, skin=MAX_SKIN)  # after the fall
    assert slow.rebuild_skin == pytest.approx(BASE_SKIN)
    kept = plan(0.0, v_max=0.01, disp=0.0, skin=BASE_SKIN)
    assert not kept.rebuild_skin and kept.n_steps == 64


def test_an_impossible_chunk_is_reported_not_planned():
    p = plan(1e9, skin=MAX_SKIN, may_rebuild=False)
    assert "max_node_move" in p.problem and "2^10" in p.problem
    p = plan(0.0, v_max=1e9, skin=MAX_SKIN, may_rebuild=False)
    assert "skin" in p.problem


# ============================================================================ the engine
def test_engine_free_flight_at_300_m_per_s_takes_whole_steps():
    """A disk crossing empty space at 300 m/s (no gravity, nothing within reach): whole steps of
    dt, time and position exact, the skin widened (it used to be sub-stepped 16-fold)."""
    mat = get_preset("fast").replace(gravity=0.0)
    model, state = scene([disk_grain(1.0).scaled_to_area(6.0)], [0], np.array([[0.0, 0.0]]),
                         velocities=np.array([[300.0, 0.0]]), params=mat)
    solver = Solver(model)
    report = solver.run(state, t_max=200 * solver.dt, until_rest=False)
    assert report.substeps == 0 and report.steps == 200
    assert state.numpy()["positions"][0, 0] == pytest.approx(300.0 * 200 * solver.dt, rel=1e-6)
    assert solver.skin < state.contacts.skin <= solver.max_skin


def test_engine_sub_steps_only_near_the_wall():
    """The same disk flying at 150 m/s into a wall 100 m away: whole steps while it cannot reach the
    wall within a chunk, sub-steps from then on, and it bounces back off the wall."""
    mat = get_preset("fast").replace(gravity=0.0)
    g = disk_grain(1.0).scaled_to_area(6.0)
    wall = HalfPlane((100.0, 0.0), (-1.0, 0.0))
    model, state = scene([g], [0], np.array([[0.0, 0.0]]), velocities=np.array([[150.0, 0.0]]),
                         walls=[wall], params=mat)
    solver = Solver(model)
    levels = []
    report = solver.run(state, t_max=0.8, until_rest=False, callback_every=1,
                        callback=lambda st, k, t: levels.append((st.numpy()["positions"][0, 0], st.steps)))
    x = np.array([p for p, _ in levels])
    taken = np.diff([0] + [n for _, n in levels])
    far = x < 100.0 - g.bounding_radius - reach(150.0, 0.0, 64 * solver.dt)
    assert far.sum() > 400 and np.all(taken[far] == 1)  # whole steps of dt far from the wall
    assert report.substeps > 0 and report.max_substep_level == coarsest_level_for(150.0, solver)
    assert state.numpy()["velocities"][0, 0] < -0.2 * 150.0  # bounced
    assert x.max() < 100.0


def coarsest_level_for(v: float, solver: Solver) -> int:
    for level in range(MAX_SUBSTEP_LEVEL + 1):
        if v * solver.dt / (1 << level) <= solver.max_node_move:
            return level
    raise AssertionError("no level")
