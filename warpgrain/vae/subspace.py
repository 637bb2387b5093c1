"""The latent space's coordinates and the paper's plane S in it (numpy only, no torch).

S = {(0, -4, z3, z4, 0, ..., 0)} (paper eq. 6; components 2, 3 and 4 in its 1-based numbering are
indices 1, 2, 3 here), sampled on an 11 x 11 grid of step 0.8 on [-4, 4]^2. This is the one
definition of S: `warpgrain.vae.latent` decodes its points, `optimize.space` searches it. It lives
apart from the network so that the optimiser's argument checks do not import torch.

Grids over S are (n, 2) float64 arrays of (z3, z4) pairs in row-major order with z4 the slow axis
(`plane_grid`), and maps of a quantity over such a grid are (n4, n3) arrays, ``values[j, i]`` at
(z3[i], z4[j]).
"""

from __future__ import annotations

import numpy as np

LATENT_DIM = 20
"""The paper's d: the dimension of the latent space (Table 1)."""
S_BOUND = 4.0
"""Half-width of the paper's box in S: z3, z4 in [-4, 4] (outside it decoded grains tend to break)."""
S_STEP = 0.8
"""Grid spacing in S."""
S_FIXED_Z2 = -4.0
"""The fixed second component of every point in S."""


def subspace_point(z3: float, z4: float, latent_dim: int = LATENT_DIM) -> np.ndarray:
    """The point (0, -4, z3, z4, 0, ..., 0) of S: (latent_dim,) float64 z_L."""
    z = np.zeros(latent_dim, dtype=np.float64)
    z[1], z[2], z[3] = S_FIXED_Z2, float(z3), float(z4)
    return z


def s_grid_size(step: float = S_STEP, bound: float = S_BOUND) -> int:
    """Points per axis of the grid of spacing ``step`` on [-bound, bound] (11 for the defaults)."""
    return int(round(2 * bound / step)) + 1


def plane_grid(z3: np.ndarray, z4: np.ndarray) -> np.ndarray:
    """The grid of the axes ``z3`` (n3,) and ``z4`` (n4,) as (n3 * n4, 2) float64 (z3, z4) pairs,
    row-major with z4 the slow axis: row ``j * n3 + i`` is (z3[i], z4[j])."""
    zz3, zz4 = np.meshgrid(np.asarray(z3, dtype=np.float64), np.asarray(z4, dtype=np.float64))
    return np.column_stack([zz3.ravel(), zz4.ravel()])


def s_grid(step: float = S_STEP, bound: float = S_BOUND) -> np.ndarray:
    """The paper's grid in S as (z3, z4) pairs: (n * n, 2) float64, n = `s_grid_size` (11 x 11 =
    121 for the defaults), in `plane_grid` order."""
    values = np.linspace(-bound, bound, s_grid_size(step, bound))
    return plane_grid(values, values)


def s_grid_points(step: float = S_STEP, bound: float = S_BOUND, latent_dim: int = LATENT_DIM) -> np.ndarray:
    """The grid of `s_grid` as full z_L vectors: (n * n, latent_dim) float64."""
    return np.array([subspace_point(a, b, latent_dim) for a, b in s_grid(step, bound)])


def fill_nan_nearest(values: np.ndarray) -> np.ndarray:
    """Copy of a map over a grid (n4, n3) with each non-finite cell replaced by the value of the
    nearest finite cell, so a spline can be fitted through it.

    Raises ValueError when no cell is finite: there is nothing to fill from, and what to do then
    (refuse, draw a blank map) is the caller's choice.
    """
    from scipy.ndimage import distance_transform_edt

    v = np.array(values, dtype=np.float64)
    bad = ~np.isfinite(v)
    if bad.all():
        raise ValueError("the map has no finite value to fill from")
    if bad.any():
        idx = distance_transform_edt(bad, return_distances=False, return_indices=True)
        v = v[tuple(idx)]
    return v
