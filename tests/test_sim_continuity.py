"""The contact potential is continuous: along small paths the pair's elastic energy has no jumps and
the engine's force does work equal to minus its change (issue 13).

A jump in the energy where the configuration moves a hair pumps energy into a grain that rocks
across it: before these checks passed, `fast` piles of the non-convex reference grain never came to
rest (a grain rang at a steady 0.05-0.5 m/s). The three configurations are pairs of that grain
taken from such piles, one per defect found: a patch counted as one or two contacts as the two
views' deepest nodes moved (bilinear near-misses had joined two contacts into one patch); and two
deep spots in one patch, the refined deepest point jumping from one to the other.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from warpgrain.shape.grain import Grain, read_polygon_csv
from warpgrain.sim import Solver, get_preset
from warpgrain.sim.scenes import scene

ROOT = Path(__file__).resolve().parent.parent
PAIRS = {
    "two contacts, one or two patches": (
        [[7.639613200589096, 3.1006662120641506], [9.166979183706163, 5.063382993693935]],
        [7.827658945898248, -1.597033196769492],
    ),
    "two deep spots in one patch": (
        [[12.459045461962527, 1.7221489092486697], [12.257599383685442, 3.9471068499398996]],
        [0.30565814765256116, 7.546208323770369],
    ),
    "two humps of one contact": (
        [[6.940968686224794, 3.463832126834296], [7.801459567382083, 1.3804653040975567]],
        [1.58469932060474, 6.878950151523074],
    ),
}
STEPS = 301
AMPLITUDE = 3e-4  # m (and AMPLITUDE / r_bound rad)


@pytest.fixture(scope="module")
def grain() -> Grain:
    g = Grain.from_polygon(read_polygon_csv(str(ROOT / "benchmarks" / "scenes" / "nonconvex.csv")))
    return g.with_resolution(n_nodes=100, ls_spacing=g.equivalent_diameter / 40.0)


@pytest.mark.parametrize("case", list(PAIRS))
def test_pair_energy_is_continuous_and_the_force_is_its_gradient(grain, case):
    pos0, ang0 = (np.array(a, dtype=float) for a in PAIRS[case])
    model, _ = scene([grain, ], [0, 0], pos0, ang0, params=get_preset("fast"), dtype="float64")
    solver = Solver(model)
    r = grain.bounding_radius
    for name, direction in (("x", (1.0, 0.0, 0.0)), ("y", (0.0, 1.0, 0.0)), ("angle", (0.0, 0.0, 1.0 / r))):
        energy, push = [], []
        us = np.linspace(-AMPLITUDE, AMPLITUDE, STEPS)
        for u in us:
            pos = pos0.copy()
            ang = ang0.copy()
            pos[0] += u * np.array(direction[:2])
            ang[0] += u * direction[2]
            state = model.state(pos, ang)
            energy.append(solver.elastic_energy(state))
            force, torque = solver.contact_forces(state)  # at rest: the springs alone
            push.append(force[0] @ np.array(direction[:2]) + torque[0] * direction[2])
        energy = np.array(energy)
        push = np.array(push)
        assert energy.min() > 0, f"{case}: the pair must touch along the whole path"
        d2 = np.abs(np.diff(energy, 2))
        # smooth: the largest second difference is of the order of the typical one, not a jump
        assert d2.max() <= 20.0 * np.median(d2) + 1e-9 * energy.max(), f"{case}, {name}: energy jumps"
        # the force is the energy's gradient, but for the derivative of the refined point's weight
        # ramps (`kernels.pt_refine`), which the force leaves out: within 0.2 % of the change
        work = np.concatenate([[0.0], np.cumsum(0.5 * (push[1:] + push[:-1]) * np.diff(us))])
        mismatch = np.abs(work + energy - energy[0]).max()
        scale = 2e-3 * (energy.max() - energy.min()) + 1e-6 * energy.max()
        assert mismatch <= scale, f"{case}, {name}: work {mismatch:.3g} J/m off -dE"
