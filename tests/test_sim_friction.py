"""Friction on inclines: rolling without slip, static hold, and sliding (2D Chung & Ooi tests)."""

import math

import numpy as np
import pytest

from warpgrain.sim import Solver, get_preset
from warpgrain.sim.scenes import disk_grain, incline, rectangle_grain

G0 = 9.81
MU = 0.5


def run_on_incline(grain, theta_deg, t_end=1.0, k=1e8):
    theta = math.radians(theta_deg)
    mat = get_preset("paper").replace(k_n=k, k_s=k, mu=MU, global_damping=0.0)
    model, state = incline(grain, theta, params=mat)
    solver = Solver(model)
    down = -np.array([math.cos(theta), math.sin(theta)])
    rows = []

    def cb(st, step, t):
        s = st.numpy()
        rows.append((t, s["positions"][0] @ down, s["velocities"][0] @ down, s["omegas"][0]))

    solver.run(state, t_max=t_end, until_rest=False, callback=cb, callback_every=16)
    return np.array(rows), theta


def fitted_acceleration(rows, t_from=0.2):
    sel = rows[:, 0] > t_from
    return np.polyfit(rows[sel, 0], rows[sel, 2], 1)[0]


@pytest.mark.parametrize("deg", [10.0, 30.0])
def test_disk_rolls_without_slip(deg):
    assert math.tan(math.radians(deg)) < 3 * MU
    rows, theta = run_on_incline(disk_grain(1.0, n_nodes=100), deg)
    a = fitted_acceleration(rows)
    assert a == pytest.approx(2.0 / 3.0 * G0 * math.sin(theta), rel=0.02)
    # no slip: v = -omega R (rolling down towards -x turns counter-clockwise... sign by geometry)
    v, om = rows[-1, 2], rows[-1, 3]
    assert abs(abs(om) * 1.0 - v) < 0.01 * v


def test_disk_slides_beyond_three_mu():
    deg = 60.0
    assert math.tan(math.radians(deg)) > 3 * MU
    rows, theta = run_on_incline(disk_grain(1.0, n_nodes=100), deg)
    a = fitted_acceleration(rows)
    assert a == pytest.approx(G0 * (math.sin(theta) - MU * math.cos(theta)), rel=0.03)


@pytest.mark.parametrize("deg", [10.0, 25.0])
def test_square_stays_put_below_mu(deg):
    assert math.tan(math.radians(deg)) < MU
    rows, _ = run_on_incline(rectangle_grain(2.0, 2.0, n_nodes=100), deg, t_end=2.0)
    # it settles by the static overlap, then does not move: no creep
    late = rows[rows[:, 0] > 0.5]
    assert np.ptp(late[:, 1]) < 1e-4
    assert np.abs(late[:, 2]).max() < 2e-3
    assert np.abs(late[:, 3]).max() < 2e-3


@pytest.mark.parametrize("deg", [35.0, 50.0])
def test_square_slides_beyond_mu(deg):
    assert math.tan(math.radians(deg)) > MU
    rows, theta = run_on_incline(rectangle_grain(2.0, 2.0, n_nodes=100), deg)
    a = fitted_acceleration(rows)
    assert a == pytest.approx(G0 * (math.sin(theta) - MU * math.cos(theta)), rel=0.03)
    assert np.abs(rows[-1, 3]) < 0.02  # slides flat, does not tumble


def test_stacked_squares_hold_through_neighbour_list_rebuilds():
    """Grain-grain static friction: a square resting on a square on a 20 degree slope stays put,
    and its tangential history survives rebuilds of the neighbour list (remapped by pair)."""
    from warpgrain.sim import HalfPlane
    from warpgrain.sim.scenes import scene

    theta = math.radians(20.0)
    g = rectangle_grain(2.0, 2.0, n_nodes=100)
    n = np.array([-math.sin(theta), math.cos(theta)])
    mat = get_preset("paper").replace(k_n=1e8, k_s=1e8, mu=MU)
    final = []
    for rebuild in (False, True):
        model, state = scene([g], [0, 0], np.array([n * 1.0, n * 3.0]), np.array([theta, theta]), params=mat,
                             walls=[HalfPlane.incline(theta)])
        solver = Solver(model)
        solver.run(state, t_max=2.0, until_rest=False)  # settle into contact
        s0 = state.numpy()
        for _ in range(5):
            if rebuild:
                solver.build_pairs(state)  # a rebuild must keep the pair's tangential spring
            solver.run(state, t_max=0.2, until_rest=False)
        s1 = state.numpy()
        assert np.abs(s1["positions"] - s0["positions"]).max() < 2e-5  # held by friction
        assert len(solver.contact_pairs(state)) == 1
        final.append(s1["positions"])
    assert np.allclose(final[0], final[1], rtol=0, atol=1e-9)
