"""Scenes: the paper's pluviation (gas state in a box) and small verification set-ups.

Every function returns ``(model, state)``. Random choices take an explicit ``seed``. ``params`` is
a `Preset` or its name (default "paper"): the model gets its material, and ``Solver(model)`` its
solver settings.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from warpgrain.errors import UserError
from warpgrain.shape.grain import Grain
from warpgrain.sim.model import Box, HalfPlane, Model
from warpgrain.sim.presets import Preset, get_preset
from warpgrain.sim.state import State

PAPER_SPACING = 6.0
"""Gas-state grid spacing, m (paper, Sect. 3)."""
PAPER_PER_ROW = 15
"""Grains per grid row (paper)."""
PAPER_SPEED = 20.0
"""Initial speeds are uniform in [-PAPER_SPEED, PAPER_SPEED] m/s in a random direction (paper)."""


def _params(params: Preset | str | None) -> Preset:
    return get_preset("paper" if params is None else params)


def scene(
    shapes: Sequence[Grain],
    types: Sequence[int] | np.ndarray,
    positions: np.ndarray,
    angles: np.ndarray | None = None,
    velocities: np.ndarray | None = None,
    omegas: np.ndarray | None = None,
    walls: Sequence[HalfPlane] = (),
    box: Box | None = None,
    params: Preset | str | None = None,
    device: str = "cpu",
    dtype: str = "float32",
) -> tuple[Model, State]:
    """Any scene: grain ``types`` (n,) into ``shapes``, positions (n, 2) m, angles (n,) rad,
    velocities (n, 2) m/s, omegas (n,) rad/s, optional half-plane ``walls`` and/or ``box``."""
    model = Model(shapes, types, _params(params), walls=walls, box=box, device=device, dtype=dtype)
    return model, model.state(positions, angles, velocities, omegas)


def pluviation(
    shapes: Sequence[Grain],
    n: int,
    box: Box = Box(108.0, 402.0),  # noqa: B008 - frozen dataclass
    seed: int = 0,
    params: Preset | str | None = None,
    device: str = "cpu",
    dtype: str = "float32",
    counts: Sequence[int] | None = None,
    spacing: float = PAPER_SPACING,
    per_row: int = PAPER_PER_ROW,
    speed: float = PAPER_SPEED,
) -> tuple[Model, State]:
    """The paper's gas state: ``n`` grains drawn from ``shapes`` on a grid in ``box``.

    Grid: ``spacing`` m apart, ``per_row`` per row (fewer if the box is narrower), rows centred in
    x, the first row one half-spacing above the floor (or one bounding radius, if larger; grains
    may start above the nominal box height: the top is open). Types: ``counts[t]`` grains of
    shape t if given, else round-robin; the assignment to grid places is shuffled. Each grain gets
    a uniform random orientation, a speed uniform in [-speed, speed] m/s along a uniform random
    direction, and no spin. Grains are used at their own size (scale them first, e.g.
    ``Grain.scaled_to_area(6.0)``). If a grain is longer than the spacing, an orientation that
    would overlap an already placed neighbour is drawn again (up to 200 times).
    """
    shapes = list(shapes)
    if not shapes:
        raise UserError("pluviation needs at least one grain shape")
    n = int(n)
    if n < 1:
        raise UserError(f"number of grains must be >= 1, got {n}")
    if not (math.isfinite(spacing) and spacing > 0):
        raise UserError(f"grid spacing must be positive, got {spacing}")
    rng = np.random.default_rng(seed)
    if counts is not None:
        counts = [int(c) for c in counts]
        if len(counts) != len(shapes) or min(counts) < 0 or sum(counts) != n:
            raise UserError(
                f"counts must give one non-negative count per shape summing to n = {n}, got {counts}"
            )
        types = np.repeat(np.arange(len(shapes)), counts)
    else:
        types = np.arange(n) % len(shapes)
    types = rng.permutation(types).astype(np.int32)

    cols = int(min(per_row, math.floor(box.width / spacing)))
    if cols < 1:
        raise UserError(f"box width {box.width} m is narrower than the grid spacing {spacing} m")
    x0 = 0.5 * (box.width - cols * spacing) + 0.5 * spacing
    r_bound = np.array([g.bounding_radius for g in shapes])
    # the first row clears the floor whatever the orientation (grains longer than the spacing)
    y0 = max(0.5 * spacing, 1.01 * float(r_bound.max()))
    if x0 < 1.01 * float(r_bound.max()):
        raise UserError(f"grains of bounding radius {r_bound.max():.3g} m do not fit {cols} per row in a "
                        f"{box.width} m box; use a wider box or fewer per row")
    idx = np.arange(n)
    positions = np.stack([x0 + spacing * (idx % cols), y0 + spacing * (idx // cols)], axis=1)

    angles = rng.uniform(0.0, 2.0 * np.pi, n)
    s = rng.uniform(-speed, speed, n)
    direction = rng.uniform(0.0, 2.0 * np.pi, n)
    velocities = np.stack([s * np.cos(direction), s * np.sin(direction)], axis=1)

    if 2.0 * r_bound.max() >= spacing:
        angles = _separate(shapes, types, positions, angles, spacing, rng)
    return scene(
        shapes, types, positions, angles, velocities, None, box=box, params=params, device=device, dtype=dtype
    )


def _separate(shapes, types, positions, angles, spacing, rng) -> np.ndarray:
    """Redraw orientations of grains that would overlap an earlier grid neighbour."""
    from shapely.geometry import Polygon

    placed: dict[int, Polygon] = {}
    angles = angles.copy()
    key = np.round(positions / spacing).astype(np.int64)
    where = {(int(a), int(b)): i for i, (a, b) in enumerate(key)}
    for i in range(len(types)):
        for _ in range(200):
            poly = Polygon(shapes[types[i]].placed(positions[i], angles[i]))
            kx, ky = key[i]
            clash = False
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    j = where.get((int(kx + dx), int(ky + dy)))
                    if j is not None and j in placed and placed[j].intersects(poly):
                        clash = True
            if not clash:
                placed[i] = poly
                break
            angles[i] = rng.uniform(0.0, 2.0 * np.pi)
        else:
            raise UserError(
                f"grain {i} overlaps its neighbours in every orientation tried; use a larger spacing"
            )
    return angles


# ---------------------------------------------------------------------- shapes for verification
def disk_grain(radius: float = 1.0, n_nodes: int = 100, n_vertices: int = 720, **resolution: object) -> Grain:
    """A disk of ``radius`` m as a fine regular polygon, with ``n_nodes`` boundary nodes."""
    t = np.linspace(0.0, 2.0 * np.pi, n_vertices, endpoint=False)
    return Grain.from_polygon(
        radius * np.stack([np.cos(t), np.sin(t)], axis=1), n_nodes=n_nodes, **resolution
    )


def rectangle_grain(
    width: float = 2.0, height: float = 2.0, n_nodes: int = 100, **resolution: object
) -> Grain:
    """A ``width`` x ``height`` m rectangle (a square by default), long side on x."""
    w, h = 0.5 * width, 0.5 * height
    return Grain.from_polygon(np.array([[-w, -h], [w, -h], [w, h], [-w, h]]), n_nodes=n_nodes, **resolution)


def c_grain(
    outer: float = 1.5,
    inner: float = 0.9,
    opening: float = 1.6,
    n_arc: int = 120,
    n_nodes: int = 160,
    **resolution: object,
) -> Grain:
    """A non-convex C: an annulus between radii ``inner`` and ``outer`` m with a gap of
    ``opening`` rad, ends closed by straight cuts."""
    a0 = 0.5 * opening
    t = np.linspace(a0, 2.0 * np.pi - a0, n_arc)
    outer_pts = outer * np.stack([np.cos(t), np.sin(t)], axis=1)
    inner_pts = inner * np.stack([np.cos(t[::-1]), np.sin(t[::-1])], axis=1)
    return Grain.from_polygon(np.vstack([outer_pts, inner_pts]), n_nodes=n_nodes, **resolution)


def drop(
    grain: Grain,
    height: float,
    velocity: tuple[float, float] = (0.0, 0.0),
    angle: float = 0.0,
    omega: float = 0.0,
    params: Preset | str | None = None,
    device: str = "cpu",
    dtype: str = "float32",
) -> tuple[Model, State]:
    """One grain with its centroid at ``height`` m above a floor (y = 0), given velocity."""
    return scene(
        [grain],
        [0],
        np.array([[0.0, height]]),
        np.array([angle]),
        np.array([velocity]),
        np.array([omega]),
        walls=[HalfPlane((0.0, 0.0), (0.0, 1.0))],
        params=params,
        device=device,
        dtype=dtype,
    )


def incline(
    grain: Grain,
    theta: float,
    params: Preset | str | None = None,
    device: str = "cpu",
    dtype: str = "float32",
    gap: float = 0.0,
) -> tuple[Model, State]:
    """One grain resting (``gap`` m above) on a floor tilted by ``theta`` rad, at rest.

    The grain is rotated with the slope, so a square lies flat on it. Downhill is -x' along the
    slope direction (cos theta, sin theta) pointing uphill."""
    wall = HalfPlane.incline(theta)
    n = np.array(wall.normal)
    # lowest point of the rotated grain along -n
    v = grain.placed(np.zeros(2), theta)
    depth = float(-(v @ n).min())
    pos = n * (depth + gap)
    return scene(
        [grain],
        [0],
        pos[None],
        np.array([theta]),
        None,
        None,
        walls=[wall],
        params=params,
        device=device,
        dtype=dtype,
    )
