"""Scene sizing by the number of grains, and the check that an RVE circle lies inside the packing
(constructed packings with known answers; no simulation).

The piles are square lattices of touching disks standing on the floor of a box: row j has its
centroids at y = R + 2 R j, so with ny rows the mean centroid is at y = R ny and the top centroids
(the free surface as `free_surface` reads it) at y = R (2 ny - 1). A circle of diameter D about the
mean centroid is below that surface iff D / 2 <= R (ny - 1): the margin is R (ny - 1) - D / 2
exactly (the circle's top is at the centre's x, where a lattice column stands).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from optimize.objective import scene_for
from warpgrain.errors import UserError
from warpgrain.experiment.run import MIN_SHRUNK_RVE_DIAMETERS, rve_warning, shrunk_rve_diameter
from warpgrain.experiment.scene import MIN_BOX_WIDTH, RCA_SCENE, VAE_SCENE, plan_scene, size_scene
from warpgrain.measure import box_walls, measure_packing
from warpgrain.measure.packing import free_surface, largest_inside_diameter, rve_center, rve_fit
from warpgrain.shape import Grain

R = float(np.sqrt(6.0 / np.pi))  # disk of area 6 m^2, as the paper's grains


def disk(vertices: int = 64) -> Grain:
    th = np.linspace(0.0, 2.0 * np.pi, vertices, endpoint=False)
    return Grain.from_polygon(np.c_[R * np.cos(th), R * np.sin(th)], n_nodes=64)


def pile(nx: int, ny: int) -> tuple[np.ndarray, list]:
    """Centroids (nx ny, 2) m of a square lattice on the floor of a box 2 R nx wide, and its walls."""
    pos = np.array([(R + 2 * R * i, R + 2 * R * j) for j in range(ny) for i in range(nx)])
    return pos, box_walls(width=2 * R * nx)


# =============================================================================== the free surface
def test_free_surface_of_a_flat_pile_ignores_a_grain_in_flight() -> None:
    pos, _ = pile(20, 10)
    top = R * (2 * 10 - 1)
    x = np.array([5.0, 20.0, 40.0])
    assert np.allclose(free_surface(pos, x, half_width=2 * R, max_gap=4 * R), top)
    flying = np.vstack([pos, [[20.0, top + 10 * R]]])  # a bouncing grain 5 diameters above
    assert np.allclose(free_surface(flying, x, half_width=2 * R, max_gap=4 * R), top)
    assert np.isnan(free_surface(pos, np.array([500.0]), half_width=2 * R, max_gap=4 * R)[0])


# =============================================================================== RVE inside the packing
@pytest.mark.parametrize("ny", [6, 10])
def test_rve_inside_a_deep_pile_and_poking_out_of_a_shallow_one(ny: int) -> None:
    pos, walls = pile(20, ny)
    ctr = rve_center(pos)
    assert ctr[1] == pytest.approx(R * ny)
    limit = R * (ny - 1)  # the largest radius below the surface
    inside = rve_fit(pos, R, ctr, 2 * (limit - 0.5 * R), walls)
    assert inside.inside and inside.miss == 0.0 and inside.limit == "free surface"
    assert inside.margin == pytest.approx(0.5 * R, abs=1e-9)
    assert inside.surface_height == pytest.approx(R * (2 * ny - 1))
    out = rve_fit(pos, R, ctr, 2 * (limit + 0.5 * R), walls)
    assert not out.inside and out.limit == "free surface"
    assert out.miss == pytest.approx(0.5 * R, abs=1e-9) and out.margin == pytest.approx(-0.5 * R, abs=1e-9)
    assert largest_inside_diameter(pos, R, ctr, 60.0, walls) == pytest.approx(2 * limit, abs=60e-3)


def test_issue_18_case_a_50m_rve_over_a_shallow_pile_is_flagged() -> None:
    """The paper's 50 m circle over a 4-row pile (8 R = 11 m deep) in a 55 m wide box: its top
    reaches 25 - 3 R = 20.9 m above the top grains' centroids; measure_packing says so."""
    g = disk()
    pos, walls = pile(20, 4)
    m = measure_packing(g, pos, np.zeros(len(pos)), np.zeros((0, 2)), rve_diameter=50.0, walls=walls)
    assert not m.rve_inside and m.rve_limit == "free surface"
    assert m.rve_miss_m == pytest.approx(25.0 - 3 * R, abs=1e-9)
    deep, walls = pile(20, 20)
    m = measure_packing(g, deep, np.zeros(len(deep)), np.zeros((0, 2)), rve_diameter=30.0, walls=walls)
    assert m.rve_inside and m.rve_miss_m == 0.0 and m.rve_margin_m == pytest.approx(19 * R - 15.0, abs=1e-9)
    line = rve_warning({**measure_packing(g, pos, np.zeros(80), np.zeros((0, 2)), walls=walls).as_dict()})
    assert line.startswith("warning: the RVE circle (D = 50 m") and "above the free surface" in line
    assert "\n" not in line


def test_being_inside_is_monotone_in_the_diameter_on_a_rough_surface() -> None:
    """Columns of 6 to 12 grains (a rough free surface): scanning D finds one switch from inside
    to outside, where `largest_inside_diameter` puts it (a non-monotone test would fool the
    bisection that shrinks an RVE)."""
    # A surface (found by search) on which columns spread evenly over the circle's span, moving
    # as the circle shrinks, did give a non-monotone answer.
    heights = [6, 6, 11, 9, 10, 10, 10, 6, 9, 7, 8, 12, 9, 6]
    pos = np.array([(R + 2 * R * i, R + 2 * R * j) for i, h in enumerate(heights) for j in range(h)])
    walls = box_walls(width=28 * R)
    ctr = rve_center(pos)
    diam = np.arange(1.0, 27.0, 0.05)
    inside = np.array([rve_fit(pos, R, ctr, d, walls).inside for d in diam])
    assert inside[0] and not inside[-1]
    switch = int(np.argmin(inside))
    assert inside[:switch].all() and not inside[switch:].any()
    d_max = largest_inside_diameter(pos, R, ctr, 27.0, walls)
    assert diam[switch - 1] - 0.04 <= d_max <= diam[switch] + 0.04


def test_rve_through_a_wall_or_past_the_edge_is_flagged() -> None:
    pos, walls = pile(10, 30)  # 27.6 m wide, 83 m deep
    ctr = rve_center(pos)
    fit = rve_fit(pos, R, ctr, 2 * (10 * R + 1.0), walls)  # 1 m through each side wall
    assert not fit.inside and fit.limit == "wall" and fit.miss == pytest.approx(1.0, abs=1e-9)
    floor = rve_fit(pos, R, np.array([ctr[0], 5.0]), 8.0, walls)  # a circle centred 5 m up, radius 4
    assert floor.inside and floor.margin == pytest.approx(1.0, abs=1e-9) and floor.limit == "floor"
    # Without walls the sides and the bottom are the centroids' extent.
    edge = rve_fit(pos, R, ctr, 2 * (9 * R + 0.5), None)
    assert not edge.inside and edge.limit == "edge" and edge.miss == pytest.approx(0.5, abs=1e-9)


def test_shrinking_a_sized_rve_to_the_largest_circle_inside() -> None:
    g = disk()
    pos, walls = pile(20, 10)
    tog = np.zeros(len(pos), dtype=int)
    ctr = rve_center(pos)
    d = shrunk_rve_diameter([g], tog, pos, ctr, 50.0, walls)
    assert d == pytest.approx(2 * 9 * R, abs=0.05) and rve_fit(pos, R, ctr, d, walls).inside
    shallow, walls = pile(20, 2)  # the circle inside is 2 R across: too few grains to shrink to
    min_d = MIN_SHRUNK_RVE_DIAMETERS * g.equivalent_diameter
    assert min_d > 2 * R
    assert shrunk_rve_diameter([g], tog[:40], shallow, rve_center(shallow), 50.0, walls) is None


# =============================================================================== the sizing law
def test_sizing_law_is_the_paper_at_n_ref_and_scales_with_sqrt_n() -> None:
    for ref in (RCA_SCENE, VAE_SCENE):
        paper = size_scene(ref.n, ref)
        assert paper.box == ref.box and paper.rve_diameter == ref.rve_diameter and paper.sizing == "paper"
        assert size_scene(3 * ref.n, ref) == paper  # more grains: a deeper pile under the same circle
        for n in (ref.n // 4, ref.n // 9, 300):
            s = size_scene(n, ref)
            f = math.sqrt(n / ref.n)
            assert s.sizing == "narrowed" and s.box[1] == ref.box[1]
            assert s.box[0] == pytest.approx(ref.box[0] * f, abs=1e-6)
            assert s.rve_diameter == pytest.approx(ref.rve_diameter * f, abs=1e-6)
    quarter = size_scene(225)
    assert quarter.box[0] == pytest.approx(54.0) and quarter.rve_diameter == pytest.approx(25.0)
    tiny = size_scene(5)
    assert tiny.box[0] == MIN_BOX_WIDTH and tiny.rve_diameter == pytest.approx(50.0 * 12.0 / 108.0, abs=1e-6)
    # The optimiser's scene is the same law from the VAE reference.
    for n in (24, 150, 1800):
        s = size_scene(n, VAE_SCENE)
        assert scene_for(n) == (s.box, s.rve_diameter)


def test_plan_scene_overrides_and_refusals() -> None:
    assert plan_scene(900) == size_scene(900)
    s = plan_scene(300, box=(54.0, 402.0))
    assert s.sizing == "from-box" and s.rve_diameter == pytest.approx(25.0) and s.rve_sized
    g = plan_scene(300, rve_diameter=20.0)
    assert g.sizing == "given" and g.rve_diameter == 20.0 and not g.rve_sized
    assert g.box == size_scene(300).box
    with pytest.raises(UserError, match="--rve-diameter must be a positive"):
        plan_scene(300, rve_diameter=-3.0)
    with pytest.raises(UserError, match="--rve-diameter must be a positive"):
        plan_scene(300, rve_diameter=float("nan"))
    with pytest.raises(UserError, match="cannot fit in a 20 m wide box"):
        plan_scene(30, box=(20.0, 60.0), rve_diameter=25.0)
    with pytest.raises(UserError, match="--box"):
        plan_scene(30, box=(-1.0, 60.0))
    with pytest.raises(UserError, match="narrower than the gas state's 6 m grid"):
        plan_scene(30, box=(5.0, 5.0))
    from warpgrain.experiment.scene import GAS_GRID_SPACING
    from warpgrain.sim.scenes import PAPER_SPACING

    assert GAS_GRID_SPACING == PAPER_SPACING
    with pytest.raises(UserError, match="--n"):
        size_scene(0)


# =============================================================================== the commands' scenes
PHI_DENSE = 0.85
"""A dense frictional pile: the paper preset's 900-grain pours pack at 0.76-0.85
(benchmarks/results/speed_vs_error/runs/*__paper__s0.json). Denser is lower, so the expected pile
height below is a lower bound for them. (Frictionless ellipses pack up to 0.907,
data/studies/ellipses/ellipses.csv: there, at n of about 100, a sized circle can reach a fraction of
a grain above the top centroids, and the run layer shrinks it, ``rve_sizing`` "shrunk".)"""


def _pour_commands(tmp_path, n: int) -> dict[str, list[str]]:
    from test_sweep_rca import write_library

    from warpgrain.experiment.studies import ellipse
    from warpgrain.shape import write_polygon_csv

    shape = tmp_path / "grain.csv"
    write_polygon_csv(str(shape), ellipse(0.7).vertices)
    lib = write_library(tmp_path / f"lib{n}.sqlite")
    quick = ["--n", str(n), "--preset", "fast", "--no-progress"]
    return {
        "pluviate": ["pluviate", "--shape", str(shape), *quick, "--no-record",
                     "--out", str(tmp_path / f"p{n}")],
        "study rve": ["study", "rve", "--shape", str(shape), "--runs", "1", *quick,
                      "--out", str(tmp_path / f"r{n}")],
        "study ellipses": ["study", "ellipses", "--A", "1.0", "--repeats", "1", *quick,
                           "--out", str(tmp_path / f"e{n}")],
        "sweep rca": ["sweep", "rca", "--library", str(lib), "--store", str(tmp_path / f"s{n}.sqlite"),
                      "--realisations", "1", "--repeats", "1", "--R", "0.7", "--C", "1.0", "--A", "0.7",
                      "--backend", "serial", *quick],
    }


@pytest.mark.parametrize("n", [100, 300, 900])
def test_every_pouring_command_sizes_its_default_scene_so_the_rve_lies_in_the_pile(
    n: int, tmp_path, monkeypatch, capsys
) -> None:
    """Issue 18 item 1: `pluviate`, `study rve`, `study ellipses` and `sweep rca` without --box and
    --rve-diameter pour into the box of the sizing law, and its RVE circle, centred at the pile's
    expected mid-height, stays half a grain diameter below the expected top of the pile,
    n * grain area / (PHI_DENSE * box width), computed here from the grains each command pours.
    The pour is stopped where the gas state would be built (no simulation)."""
    from cli_helpers import run_cli

    import warpgrain.experiment.run as run_layer
    import warpgrain.sim.scenes as scenes

    seen: dict = {}
    planned = run_layer.plan_scene

    def plan_spy(*args, **kwargs):
        seen["scene"] = planned(*args, **kwargs)  # the run's last plan is the one it pours with
        return seen["scene"]

    def gas_state_stub(types, n_grains, **kwargs):
        seen.update(types=list(types), n=n_grains, box=(kwargs["box"].width, kwargs["box"].height))
        raise UserError("stopped before the pour (test)")

    monkeypatch.setattr(run_layer, "plan_scene", plan_spy)
    monkeypatch.setattr(scenes, "pluviation", gas_state_stub)
    for name, args in _pour_commands(tmp_path, n).items():
        seen.clear()
        code, _, err = run_cli(monkeypatch, capsys, *args)
        # (the sweep logs the stopped pour as a failure and then finds no rows to average)
        assert code != 0 and "types" in seen, (name, code, err)
        scene, types = seen["scene"], seen["types"]
        assert seen["n"] == n and seen["box"] == scene.box, name
        assert scene.sizing == ("paper" if n >= 900 else "narrowed"), name
        assert (scene.box, scene.rve_diameter) == (size_scene(n).box, size_scene(n).rve_diameter), name
        width, diameter = scene.box[0], scene.rve_diameter
        grain_area = float(np.mean([g.area for g in types]))
        assert grain_area == pytest.approx(6.0, rel=1e-6), name  # every command's default --area
        height = n * grain_area / (PHI_DENSE * width)
        d_grain = 2.0 * math.sqrt(grain_area / math.pi)
        assert diameter / 2 <= height / 2 - d_grain / 2, (name, n, diameter, height)
        assert diameter < width, name
    # --box and --rve-diameter still win over the law.
    seen.clear()
    (tmp_path / "given").mkdir()
    args = _pour_commands(tmp_path / "given", n)["sweep rca"]
    run_cli(monkeypatch, capsys, *args, "--box", "108,402", "--rve-diameter", "50")
    assert seen["box"] == (108.0, 402.0) and seen["scene"].rve_diameter == 50.0
    assert seen["scene"].sizing == "given"


def test_sweep_scene_is_the_law_and_keys_a_900_grain_sweep_as_before() -> None:
    """`RCASweep` sizes its scene by n (the sweep's config hash holds the values used), so a
    300-grain sweep is measured in a 62 m box under a 29 m circle instead of the 108 m box and 50 m
    circle that left its pile; at 900 grains the law is the paper's scene, so the rows of sweeps
    made with the old fixed defaults (108,402 and 50 m) are found again."""
    from warpgrain.sweep.rca import RCASweep

    for n in (100, 300, 900):
        spec = RCASweep(library="x", n=n)
        assert spec.scene() == plan_scene(n)
        cfg = spec.sweep_config()
        assert (tuple(cfg["box"]), cfg["rve_diameter"]) == (size_scene(n).box, size_scene(n).rve_diameter)
    old_defaults = RCASweep(library="x", n=900, box=(108.0, 402.0), rve_diameter=50.0)
    assert RCASweep(library="x", n=900).sweep_hash() == old_defaults.sweep_hash()
    assert RCASweep(library="x", n=300).sweep_hash() != RCASweep(
        library="x", n=300, box=(108.0, 402.0), rve_diameter=50.0).sweep_hash()
    with pytest.raises(UserError, match="cannot fit"):
        RCASweep(library="x", n=300, rve_diameter=70.0)  # wider than the sized 62 m box
