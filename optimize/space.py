"""The search space: the plane S = {(0, -4, z3, z4, 0, ..., 0)} of the VAE's PCA-rotated latent space.

S itself (its fixed components, its box, the paper's grid, the grid order) is defined once, in
`warpgrain.vae.subspace`; this module adds what a search needs: bounds inside S's box and their
checks, and grids over any such bounds.

A point of the search is ``z = (z3, z4)``, a (2,) float64 array (dimensionless latent units).
Bounds are a (2, 2) float64 array ``[[z3_lo, z3_hi], [z4_lo, z4_hi]]``, which must lie inside the
paper's box [-4, 4]^2: outside it decoded grains tend to break into pieces (paper, Sect. 2.2).
"""

from __future__ import annotations

import math

import numpy as np

from warpgrain.errors import UserError
from warpgrain.vae.subspace import S_BOUND, S_STEP, plane_grid, s_grid_size
from warpgrain.vae.subspace import subspace_point as subspace_point  # re-exported: z -> z_L (20,)

S_BOUNDS = np.array([[-S_BOUND, S_BOUND], [-S_BOUND, S_BOUND]], dtype=np.float64)
"""(2, 2) float64: the default bounds, the whole of [-4, 4]^2."""
GRID_SIZE = s_grid_size(S_STEP, S_BOUND)
"""Points per axis of the paper's grid (11: 121 points of step 0.8 on [-4, 4]^2)."""


def grid_points(
    bounds: np.ndarray = S_BOUNDS, size: int = GRID_SIZE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``size`` x ``size`` grid over ``bounds``.

    Returns ``(z3 (size,), z4 (size,), points (size*size, 2))``, float64, with the points in
    `warpgrain.vae.subspace.plane_grid` order: ``points[j * size + i] = (z3[i], z4[j])``. On the
    default bounds these are the points of ``warpgrain.vae.subspace.s_grid()`` (to 1e-12).
    """
    b = np.asarray(bounds, dtype=np.float64)
    z3 = np.linspace(b[0, 0], b[0, 1], size)
    z4 = np.linspace(b[1, 0], b[1, 1], size)
    # Round so grid points hash to the same store key however they were computed (0.8 * k).
    z3, z4 = np.round(z3, 12), np.round(z4, 12)
    return z3, z4, plane_grid(z3, z4)


def check_bounds(bounds: np.ndarray) -> np.ndarray:
    """Validate bounds (2, 2) and return them as float64; raise `UserError` with the fix otherwise."""
    try:
        b = np.asarray(bounds, dtype=np.float64)
    except (TypeError, ValueError):
        raise UserError(f"bounds must be numbers, got {bounds!r}") from None
    if b.shape != (2, 2):
        raise UserError(f"bounds must be [[z3_lo, z3_hi], [z4_lo, z4_hi]], got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise UserError("bounds must be finite numbers (got NaN or inf); e.g. --bounds=-4,4,-4,4")
    if np.any(b[:, 0] >= b[:, 1]):
        raise UserError(f"each lower bound must be below its upper bound, got {b.tolist()}")
    if np.any(np.abs(b) > S_BOUND + 1e-12):
        raise UserError(
            f"bounds {b.tolist()} leave S's box [-4, 4]^2, where decoded grains break into pieces; "
            "keep every bound within [-4, 4]"
        )
    return b


def parse_bounds(text: str) -> np.ndarray:
    """Parse ``"z3_lo,z3_hi,z4_lo,z4_hi"`` (or one ``"lo,hi"`` for both axes) into checked bounds (2, 2)."""
    parts = [p.strip() for p in str(text).replace(";", ",").split(",") if p.strip()]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UserError(f"--bounds must be 2 or 4 comma-separated numbers, got {text!r}") from None
    if len(values) == 2:
        values = values * 2
    if len(values) != 4:
        raise UserError(
            f"--bounds must be 2 or 4 comma-separated numbers (z3_lo,z3_hi,z4_lo,z4_hi), got {text!r}"
        )
    return check_bounds(np.array(values).reshape(2, 2))


def check_point(z: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Return ``z`` (2,) float64 clipped into ``bounds`` (acquisition optimisers can overshoot by
    round-off); raise `UserError` for a non-finite point."""
    p = np.asarray(z, dtype=np.float64).reshape(2)
    if not all(math.isfinite(v) for v in p):
        raise UserError(f"latent point must be finite, got {p.tolist()}")
    return np.clip(p, bounds[:, 0], bounds[:, 1])
