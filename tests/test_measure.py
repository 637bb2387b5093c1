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
from warpgrain.measure.packing import (
    coordination_stats,
    default_gap_tol,
    pair_disagreement,
    rattler_mask,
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
    assert m.rattlers == 0 and m.rattler_fraction == 0.0 and m.Z_no_rattlers == 6.0
    # The geometric count at the default tolerance (1e-3 d) sees the same contacts: 128-gons at
    # 60 degrees stand off by at most R (1 - cos(pi / 128)) = 4e-4 m < 2.8e-3 m.
    assert m.gap_tol == pytest.approx(1e-3 * g.equivalent_diameter)  # the 128-gon: 2R less 0.02%
    assert m.Z_geometric == 6.0 and m.Z_geometric_no_rattlers == 6.0 and m.pairs_disagree == 0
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


# =============================================================================== Z, rattlers, geometric Z
def lattice_pairs(nx: int, ny: int) -> list[tuple[int, int]]:
    """Nearest-neighbour pairs of the square lattice `square_lattice(nx, ny)` (row-major indices)."""
    out = []
    for j in range(ny):
        for i in range(nx):
            k = j * nx + i
            if i + 1 < nx:
                out.append((k, k + 1))
            if j + 1 < ny:
                out.append((k, k + nx))
    return out


@pytest.fixture(scope="module")
def lattice_with_rattlers() -> tuple[np.ndarray, np.ndarray]:
    """A touching 7 x 7 square lattice, one grain touching only the corner grain 0 from the left
    (1 contact) and one isolated far away (0 contacts); pairs by construction, not by geometry."""
    pos = square_lattice(7, 7)
    pendant, lonely = len(pos), len(pos) + 1
    pos = np.vstack([pos, [[-2 * R, 0.0]], [[100.0, 100.0]]])
    pairs = np.array(lattice_pairs(7, 7) + [(0, pendant)])
    assert lonely == 50
    return pos, pairs


def test_rattlers_and_z_without_them_on_a_constructed_packing(g: Grain, lattice_with_rattlers) -> None:
    """7 x 7 lattice: 84 contacts; + the pendant: 85 contacts, degree sum 170 over 51 grains.
    Rattlers: the pendant (1 contact) and the isolated grain (0). Without them (Thornton's
    (2C - N1) / (N - N0 - N1)): (170 - 1) / 49; the corner keeps its contact with the pendant."""
    pos, pairs = lattice_with_rattlers
    ang = np.zeros(len(pos))
    m = measure_packing(g, pos, ang, pairs, rve_diameter=1000.0, center=np.array([6 * R, 6 * R]))
    assert m.n_in_rve == 51
    z = m.Z
    assert z == pytest.approx(170 / 51, abs=1e-12)
    assert m.rattlers == 2 and m.rattler_fraction == pytest.approx(2 / 51)
    assert m.Z_no_rattlers == pytest.approx(169 / 49, abs=1e-12)
    # The polygons touch exactly where the pairs say (vertex on vertex), so the geometric count,
    # with a tolerance far below any gap of the construction, finds the same pairs.
    geo = measure_packing(
        g, pos, ang, pairs, rve_diameter=1000.0, center=np.array([6 * R, 6 * R]), gap_tol=1e-9
    )
    assert geo.gap_tol == 1e-9
    assert geo.Z_geometric == pytest.approx(170 / 51, abs=1e-12)
    assert geo.Z_geometric_no_rattlers == pytest.approx(169 / 49, abs=1e-12)
    assert geo.rattlers_geometric == 2 and geo.pairs_disagree == 0


def test_disagreeing_pairs_are_counted(g: Grain, lattice_with_rattlers) -> None:
    """Drop one true contact from the engine's list and add one between grains 10 R apart: one
    pair on each side of the disagreement; Z (force) changes, the geometric Z does not."""
    pos, pairs = lattice_with_rattlers
    ang = np.zeros(len(pos))
    engine = np.vstack([pairs[1:], [[0, 48]]])  # pairs[0] = (0, 1); grain 48 is the far corner
    ctr = np.array([6 * R, 6 * R])
    m = measure_packing(g, pos, ang, engine, rve_diameter=1000.0, center=ctr, gap_tol=1e-9)
    assert (m.pairs_engine_only, m.pairs_geometric_only, m.pairs_disagree) == (1, 1, 2)
    assert m.Z_geometric == pytest.approx(170 / 51, abs=1e-12)
    assert pair_disagreement(engine, pairs, len(pos)) == (1, 1)
    # Restricted to pairs with a member: neither (0, 1) nor (0, 48) involves grain 25 alone.
    only_25 = np.zeros(len(pos), dtype=bool)
    only_25[25] = True
    assert pair_disagreement(engine, pairs, len(pos), only_25) == (0, 0)


def test_a_grain_with_exactly_one_contact_is_a_rattler() -> None:
    assert rattler_mask(np.array([0, 1, 2, 3, 6])).tolist() == [True, True, False, False, False]
    # Three grains in a chain: the two ends have one contact each, the middle two.
    s = coordination_stats(contact_degree(np.array([[0, 1], [1, 2]]), 3))
    z = s.Z
    assert s.rattlers == 2 and z == pytest.approx(4 / 3) and s.Z_no_rattlers == 2.0
    s = coordination_stats(np.array([1, 1]))
    assert s.rattlers == 2 and np.isnan(s.Z_no_rattlers) and s.rattler_fraction == 1.0
    s = coordination_stats(np.array([2, 2, 3]), members=np.zeros(3, dtype=bool))
    assert np.isnan(s.Z) and s.rattlers == 0


def test_geometric_count_respects_gap_tol(g: Grain) -> None:
    """Four disks in a row with gaps 0.5, 0.999, 1.001 and 2 x 1e-3 m between neighbours (the
    128-gons' vertices on the x axis face each other, so the polygon gap is the gap set): a pair
    counts exactly when its gap is within the tolerance."""
    tol = 1e-3
    gaps = np.array([0.5, 0.999, 1.001, 2.0]) * tol
    x = np.concatenate([[0.0], np.cumsum(2 * R + gaps)])
    pos = np.c_[x, np.zeros(len(x))]
    ang = np.zeros(len(x))
    assert contacts_by_gap(g, pos, ang, tol=tol).tolist() == [[0, 1], [1, 2]]
    assert contacts_by_gap(g, pos, ang, tol=1.0005 * 1.001 * tol).tolist() == [[0, 1], [1, 2], [2, 3]]
    no_pairs = np.zeros((0, 2), dtype=np.int64)
    m = measure_packing(g, pos, ang, no_pairs, rve_diameter=1000.0, gap_tol=tol)
    assert m.Z_geometric == pytest.approx(4 / 5) and m.Z == 0.0
    assert m.rattlers == 5 and m.rattlers_geometric == 4  # grain 1 has 2 geometric contacts
    assert (m.pairs_engine_only, m.pairs_geometric_only) == (0, 2)
    assert default_gap_tol(g) == pytest.approx(1e-3 * g.equivalent_diameter)
    with pytest.raises(UserError, match="tolerance"):
        measure_packing(g, pos, ang, no_pairs, gap_tol=float("nan"))
