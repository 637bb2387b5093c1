"""Packing measurement on constructed packings with known answers (no simulation).

Tolerances: the disks are 128-gons, whose area is 0.04% below the circle's, so the Voronoi phi of
a lattice is held to 1e-3 of the analytic value; the clipped estimate cuts an exact circle through
the lattice, whose boundary error is a few 1e-3 for these sizes, so the two methods must agree
within 5e-3; Z is an exact count.
"""

from __future__ import annotations

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.measure import (
    box_walls,
    contact_degree,
    contacts_by_gap,
    coordination,
    measure_packing,
    phi_clipped,
    phi_voronoi,
    rve_diameters,
    surface_points,
    unique_pairs,
    z_against_diameter,
    z_fluctuation,
)
from warpgrain.shape import Grain

R = float(np.sqrt(6.0 / np.pi))  # disk of area 6 m^2, as the paper's grains
HEX = np.pi / (2.0 * np.sqrt(3.0))


def disk(vertices: int = 128, n_nodes: int = 100) -> Grain:
    th = np.linspace(0.0, 2.0 * np.pi, vertices, endpoint=False)
    return Grain.from_polygon(np.c_[R * np.cos(th), R * np.sin(th)], n_nodes=n_nodes)


def hex_lattice(nx: int, ny: int) -> np.ndarray:
    return np.array([(2 * R * i + (j % 2) * R, j * np.sqrt(3.0) * R) for j in range(ny) for i in range(nx)])


def square_lattice(nx: int, ny: int, x0: float = 0.0, y0: float = 0.0) -> np.ndarray:
    return np.array([(x0 + 2 * R * i, y0 + 2 * R * j) for j in range(ny) for i in range(nx)])


@pytest.fixture(scope="module")
def g() -> Grain:
    return disk()


@pytest.fixture(scope="module")
def hexpack(g: Grain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pos = hex_lattice(20, 22)
    ang = np.zeros(len(pos))
    return pos, ang, contacts_by_gap(g, pos, ang, tol=1e-3 * R)


def test_hexagonal_lattice_phi_and_z(g: Grain, hexpack) -> None:
    pos, ang, pairs = hexpack
    m = measure_packing(g, pos, ang, pairs, rve_diameter=30.0)
    assert m.n_in_rve > 80 and m.n_open == 0 and m.n_phi == m.n_in_rve
    assert m.phi == pytest.approx(HEX, abs=1e-3)
    assert m.Z == 6.0
    assert m.rattlers == 0
    assert abs(m.phi - m.phi_clipped) < 5e-3


def test_square_lattice_phi_and_z(g: Grain) -> None:
    pos = square_lattice(20, 20)
    ang = np.random.default_rng(1).uniform(-np.pi, np.pi, len(pos))  # disks: rotation must not matter
    pairs = contacts_by_gap(g, pos, ang, tol=1e-3 * R)
    m = measure_packing(g, pos, ang, pairs, rve_diameter=30.0)
    assert m.phi == pytest.approx(np.pi / 4.0, abs=1e-3)
    assert m.Z == 4.0
    assert abs(m.phi - m.phi_clipped) < 5e-3


def test_gap_tolerance_decides_contacts(g: Grain) -> None:
    pos = square_lattice(3, 1) * 1.01  # gaps of 0.02 R between neighbours
    ang = np.zeros(3)
    assert len(contacts_by_gap(g, pos, ang, tol=1e-3 * R)) == 0
    assert contacts_by_gap(g, pos, ang, tol=0.05 * R).tolist() == [[0, 1], [1, 2]]


def test_vacancy_lowers_phi_by_one_cell(g: Grain, hexpack) -> None:
    """A missing grain's space is shared out among its neighbours' cells: phi drops by N/(N+1)."""
    pos, ang, _ = hexpack
    ctr = pos.mean(axis=0)
    hole = int(np.argmin(np.hypot(*(pos - ctr).T)))
    keep = np.arange(len(pos)) != hole
    full, n_full, _ = phi_voronoi(g, pos, ang, center=ctr, rve_diameter=30.0)
    holed, n, _ = phi_voronoi(g, pos[keep], ang[keep], center=ctr, rve_diameter=30.0)
    assert n == n_full - 1
    assert holed == pytest.approx(full * n / (n + 1), rel=2e-4)
    # The clipped estimate sees the hole directly: one grain area out of the circle.
    clip_full = phi_clipped(g, pos, ang, center=ctr, rve_diameter=30.0)
    clip_holed = phi_clipped(g, pos[keep], ang[keep], center=ctr, rve_diameter=30.0)
    assert clip_full - clip_holed == pytest.approx(g.area / (np.pi * 15.0**2), rel=1e-4)


def test_walls_bound_cells_and_free_surface_is_excluded(g: Grain) -> None:
    """Square lattice standing on the floor between two walls: with the walls given, the cells
    tile the box up to the top row, which faces empty space and is left out, so phi over the whole
    box is a disk over its 2R x 2R square (exactly, in the limit of dense surface points: the
    nodes split the pores unevenly, which the open top row's cells absorb). Without walls the
    grains along the walls are open too."""
    nx, ny = 8, 6
    pos = square_lattice(nx, ny, x0=R, y0=R)
    ang = np.zeros(len(pos))
    walls = box_walls(width=2 * R * nx)
    big = 200.0
    exact = g.area / (2 * R) ** 2
    phi, used, n_open = phi_voronoi(g, pos, ang, rve_diameter=big, walls=walls)
    assert n_open == nx and used == nx * (ny - 1)
    assert phi == pytest.approx(exact, abs=5e-3)
    dense, _, _ = phi_voronoi(g, pos, ang, rve_diameter=big, walls=walls, surface_spacing=0.02)
    assert dense == pytest.approx(exact, rel=2e-4)
    _, used_nowall, open_nowall = phi_voronoi(g, pos, ang, rve_diameter=big)
    assert open_nowall == 2 * ny + 2 * nx - 4 and used_nowall == (nx - 2) * (ny - 2)


def test_two_grain_types_and_point_density(hexpack) -> None:
    pos, ang, pairs = hexpack
    types = [disk(128), disk(24)]
    tog = np.arange(len(pos)) % 2
    m = measure_packing(types, pos, ang, pairs, tog, rve_diameter=30.0)
    inside = np.hypot(*(pos - pos.mean(axis=0)).T) < 15.0
    area = np.array([t.area for t in types])[tog][inside].sum()
    cell = inside.sum() * 2.0 * np.sqrt(3.0) * R**2  # hexagonal cell area of each disk
    assert m.phi == pytest.approx(area / cell, abs=1e-3)
    # Denser surface points: same answer (the cells are already the hexagons).
    dense, _, _ = phi_voronoi(types, pos, ang, tog, rve_diameter=30.0, surface_spacing=0.05)
    assert dense == pytest.approx(m.phi, abs=5e-4)


def test_surface_points_follow_pose(g: Grain) -> None:
    pos = np.array([[10.0, 5.0]])
    pts, owner = surface_points(g, pos, np.array([0.7]))
    assert pts.shape == (len(g.nodes), 2) and np.all(owner == 0)
    assert np.allclose(np.hypot(*(pts - pos[0]).T), np.hypot(*g.nodes.T))


def test_pairs_walls_and_duplicates() -> None:
    pairs = np.array([[0, 1], [1, 0], [0, 1], [2, -1], [2, 5], [3, 3], [1, 2]])
    assert unique_pairs(pairs, 5).tolist() == [[0, 1], [1, 2]]
    assert contact_degree(pairs, 5).tolist() == [1, 2, 1, 0, 0]
    assert coordination(pairs, 5) == pytest.approx(4 / 5)
    assert coordination(pairs, 5, members=np.array([0, 1, 1, 0, 0], bool)) == pytest.approx(1.5)


def test_z_against_diameter_and_fluctuation() -> None:
    # Grains on a line at radii 0.25, 1.25, 2.25, ... from the centre; grain k touches k+1.
    pos = np.c_[np.arange(6) + 0.25, np.zeros(6)]
    pairs = np.array([[k, k + 1] for k in range(5)])
    z, counts = z_against_diameter(pos, pairs, rve_diameters(6.0), center=np.zeros(2))
    assert counts.tolist() == [1, 1, 2, 2, 3, 3]
    assert np.allclose(z, [1, 1, 1.5, 1.5, 5 / 3, 5 / 3])
    f = z_fluctuation(z)
    assert np.isnan(f[0]) and np.isnan(f[-1])
    assert f[1] == pytest.approx(abs((1 + 1 + 1.5) / 3 - 1))
    assert np.allclose(z_fluctuation(np.full(10, 4.2))[1:-1], 0.0)
    z_empty, c_empty = z_against_diameter(pos, pairs, np.array([0.5]), center=np.array([100.0, 0.0]))
    assert c_empty[0] == 0 and np.isnan(z_empty[0])


def test_bad_inputs_are_user_errors(g: Grain) -> None:
    pos = np.zeros((3, 2))
    with pytest.raises(UserError, match="angles"):
        measure_packing(g, pos, np.zeros(2), np.zeros((0, 2)))
    with pytest.raises(UserError, match="NaN"):
        measure_packing(g, np.full((3, 2), np.nan), np.zeros(3), np.zeros((0, 2)))
    with pytest.raises(UserError, match="type_of_grain"):
        measure_packing([g, g], pos, np.zeros(3), np.zeros((0, 2)))
    with pytest.raises(UserError, match="RVE diameter"):
        measure_packing(g, pos, np.zeros(3), np.zeros((0, 2)), rve_diameter=-1.0)
