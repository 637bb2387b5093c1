"""Sizing a pluviation's scene (box and RVE circle) by the number of grains: one law for every pour.

The paper measures in two scenes (Table 3): 900 grains of area 6 m^2 in a 108 m wide box for the
(R, C, A) sweep, and 1800 VAE grains in a 64 m wide box; both 402 m tall with an open top and a
50 m RVE circle about the mean centroid. With fewer grains in the same box the pile is shallow
(300 grains make a 20 m layer under a 50 m circle: issue 18), so the RVE measures the air above it.

The law (`size_scene`): for n < n_ref grains the box width and the RVE diameter are both scaled by

    f = sqrt(n / n_ref),    width = max(MIN_BOX_WIDTH, f * width_ref),
                            rve   = rve_ref * width / width_ref,

and the height is kept (the top is open). The pile's depth scales as n / width = sqrt(n) like its
width, so the pile keeps the paper's depth-to-width ratio and the circle keeps its place in it. At
n >= n_ref the paper's scene is used unchanged (more grains only deepen the pile under the same
circle). The law assumes the reference scene's grain size: the RVE check of every measurement
(`warpgrain.measure.packing.rve_fit`) catches what it misses (much larger grains, very small n,
where the surface's roughness of a grain or so is no longer small against the pile).

`plan_scene` applies the law and a user's overrides and validates them before any work: an RVE at
least as wide as the box is refused (it cannot help crossing a wall).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from warpgrain.errors import UserError


@dataclass(frozen=True)
class SceneRef:
    """A reference scene of the paper: ``n`` grains, a ``box`` (width, height) m, an RVE diameter m."""

    name: str
    n: int
    box: tuple[float, float]
    rve_diameter: float


RCA_SCENE = SceneRef("rca", 900, (108.0, 402.0), 50.0)
"""The paper's (R, C, A) simulations (Table 3): `warpgrain pluviate`, the studies and the sweep."""
VAE_SCENE = SceneRef("vae", 1800, (64.0, 402.0), 50.0)
"""The paper's VAE simulations (Table 3): the optimiser."""
GAS_GRID_SPACING = 6.0
"""m: the paper's gas-state grid (``warpgrain.sim.scenes.PAPER_SPACING``, kept here so a plan is
checked without importing the engine); a box narrower than one place cannot be poured."""
MIN_BOX_WIDTH = 2 * GAS_GRID_SPACING
"""Narrowest box `size_scene` gives, m: two places of the 6 m gas-state grid per row."""

SIZINGS = ("paper", "narrowed", "from-box", "given", "shrunk")
"""Values of a result's ``rve_sizing``: the reference scene as the paper has it (``paper``); box and
RVE narrowed by the law for fewer grains (``narrowed``); the RVE scaled to a box the caller gave
(``from-box``); an RVE diameter the caller gave, used as is (``given``); a sized RVE that still left
the settled packing, shrunk about the same centre to the largest circle inside it (``shrunk``, by
the run layer after the pour; the planned diameter is kept as ``rve_diameter_planned``)."""


@dataclass(frozen=True)
class SceneSize:
    """A pour's box and RVE circle, and how they were chosen."""

    box: tuple[float, float]
    """(width, height) m."""
    rve_diameter: float
    """m."""
    sizing: str
    """One of `SIZINGS` (never ``shrunk`` here: that is decided after the pour)."""

    @property
    def rve_sized(self) -> bool:
        """The RVE diameter came from the law (the run layer may shrink it), not from the caller."""
        return self.sizing != "given"


def size_scene(n: int, ref: SceneRef = RCA_SCENE, min_width: float = MIN_BOX_WIDTH) -> SceneSize:
    """Box and RVE for ``n`` grains by the law of the module docstring (paper values at ``ref.n``)."""
    n = int(n)
    if n < 1:
        raise UserError(f"--n must be at least 1 grain, got {n}")
    f = math.sqrt(min(n, ref.n) / ref.n)
    width = max(float(min_width), ref.box[0] * f)
    # Rounded so that configs (store keys, study settings) read the same in every process.
    rve = round(ref.rve_diameter * width / ref.box[0], 6)
    return SceneSize((round(width, 6), ref.box[1]), rve, "paper" if n >= ref.n else "narrowed")


def plan_scene(
    n: int,
    box: tuple[float, float] | None = None,
    rve_diameter: float | None = None,
    ref: SceneRef = RCA_SCENE,
) -> SceneSize:
    """The scene of a pour: the law's box and RVE where the caller gave none, the caller's otherwise.

    ``box`` (width, height) m given without an RVE: the RVE is the reference's scaled with the
    width (``ref.rve_diameter * min(1, width / ref width)``, "from-box"). Raises `UserError` for a
    non-positive or non-finite box or diameter, a box narrower than the gas-state grid, and an RVE
    at least as wide as the box.
    """
    size = size_scene(n, ref)
    if box is not None:
        w, h = (float(v) for v in box)
        if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
            raise UserError(f"--box W,H must be positive lengths in m, got {box!r}")
        if w < GAS_GRID_SPACING:
            raise UserError(
                f"--box width {w:g} m is narrower than the gas state's {GAS_GRID_SPACING:g} m grid; "
                f"give at least {GAS_GRID_SPACING:g} m (or leave --box out to size it for --n)"
            )
        if rve_diameter is None:
            rve = round(ref.rve_diameter * min(1.0, w / ref.box[0]), 6)
            size = SceneSize((w, h), rve, "from-box")
        else:
            size = SceneSize((w, h), size.rve_diameter, size.sizing)
    if rve_diameter is not None:
        d = float(rve_diameter)
        if not (math.isfinite(d) and d > 0):
            raise UserError(f"--rve-diameter must be a positive length in m, got {rve_diameter}")
        size = SceneSize(size.box, d, "given")
    if size.rve_diameter >= size.box[0]:
        raise UserError(
            f"an RVE circle of diameter {size.rve_diameter:g} m cannot fit in a {size.box[0]:g} m wide box "
            "(it would cross the walls); give a smaller --rve-diameter or a wider --box"
        )
    return size
