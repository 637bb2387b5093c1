"""RVE size study (the paper's Appendix 6.2, Fig. 9): fluctuation of Z against RVE diameter.

Circles of diameter D_i = i * step (i = 1, 2, ...; step 1 m in the paper) are centred at the mean
grain centroid. Z_i is the mean number of distinct grains touched by the grains whose centroid is
inside circle i. The moving average over three neighbours,

    Zbar_i = (Z_{i-1} + Z_i + Z_{i+1}) / 3,

smooths it, and the fluctuation is |Zbar_i - Z_i| (the figure's caption; the text writes Z, which
would be a constant and make the curve a plain deviation). It is large for small circles, settles
once the circle holds a representative sample (about D = 50 m in the paper), and changes again
once the circle reaches the walls.
"""

from __future__ import annotations

import numpy as np

from warpgrain.errors import UserError
from warpgrain.measure.packing import contact_degree, rve_center


def z_against_diameter(
    positions: np.ndarray,
    pairs: np.ndarray,
    diameters: np.ndarray,
    center: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Z_i and grain count for RVE circles of the given diameters.

    ``positions`` (n, 2) m grain centroids; ``pairs`` (m, 2) int contact pairs (wall rows, with an
    index outside [0, n), are ignored); ``diameters`` (k,) m; ``center`` (2,) m, default the mean
    centroid. Returns Z (k,) float64 (NaN for a circle holding no grain) and counts (k,) int64.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(diameters, dtype=np.float64).reshape(-1)
    ctr = rve_center(pos) if center is None else np.asarray(center, dtype=np.float64).reshape(2)
    deg = contact_degree(pairs, len(pos)).astype(np.float64)
    r = np.hypot(*(pos - ctr).T)
    order = np.argsort(r)
    r_sorted, cum = r[order], np.concatenate([[0.0], np.cumsum(deg[order])])
    # Grains strictly inside radius D/2: all with r < D/2, a prefix of the sorted radii.
    counts = np.searchsorted(r_sorted, 0.5 * d, side="left")
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(counts > 0, cum[counts] / np.maximum(counts, 1), np.nan)
    return z, counts.astype(np.int64)


def z_fluctuation(z: np.ndarray) -> np.ndarray:
    """|Zbar_i - Z_i| (k,) with Zbar the centred three-point moving average; NaN at both ends
    and wherever a neighbour is NaN."""
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    out = np.full_like(z, np.nan)
    if len(z) >= 3:
        zbar = (z[:-2] + z[1:-1] + z[2:]) / 3.0
        out[1:-1] = np.abs(zbar - z[1:-1])
    return out


def rve_diameters(d_max: float, step: float = 1.0) -> np.ndarray:
    """Diameters step, 2 step, ..., up to d_max (m), as the paper's 1 m steps."""
    if not (step > 0 and d_max >= step):
        raise UserError(f"need 0 < step <= d_max for the RVE diameters, got step={step}, d_max={d_max}")
    return np.arange(1, int(np.floor(d_max / step + 1e-9)) + 1) * float(step)
