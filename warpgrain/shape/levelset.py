"""Signed-distance level sets of polygons on a regular grid, with bilinear sampling (numpy side).

Convention (as LS-DEM): phi < 0 inside the grain, phi > 0 outside, |phi| = distance to the boundary.
The grid is node-centred: ``values[j, i]`` is phi at ``origin + (i * spacing, j * spacing)``, so
rows run along y and columns along x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def polygon_signed_distance(vertices: np.ndarray, points: np.ndarray, chunk: int | None = None) -> np.ndarray:
    """Exact signed distance from ``points`` (N, 2) to the closed polygon ``vertices`` (V, 2).

    Distance is the minimum over edges of the point-segment distance; the sign comes from the
    even-odd crossing rule, so it is exact for any simple polygon. Returns (N,) float64.
    Points are processed in chunks of about 2^21 / V (bounded memory: a few (chunk, V) arrays).
    """
    verts = np.asarray(vertices, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    V = len(verts)
    if chunk is None:
        chunk = max(1, (1 << 21) // max(V, 1))
    ax, ay = verts[:, 0], verts[:, 1]
    bx, by = np.roll(ax, -1), np.roll(ay, -1)
    ex, ey = bx - ax, by - ay
    inv_len2 = 1.0 / np.where(ex * ex + ey * ey > 0.0, ex * ex + ey * ey, 1.0)
    # x of the crossing of each edge with a horizontal line, as x = ax + (py - ay) * slope.
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(ey != 0.0, ex / ey, 0.0)
    out = np.empty(len(pts))
    for start in range(0, len(pts), chunk):
        px = pts[start : start + chunk, 0:1]  # (n, 1)
        py = pts[start : start + chunk, 1:2]
        dx, dy = px - ax, py - ay  # (n, V)
        t = np.clip((dx * ex + dy * ey) * inv_len2, 0.0, 1.0)
        dx -= t * ex
        dy -= t * ey
        dist = np.sqrt(np.min(dx * dx + dy * dy, axis=1))
        # Even-odd rule: count edges crossing the horizontal ray to +x.
        straddles = (ay > py) != (by > py)
        x_cross = ax + (py - ay) * slope
        inside = np.count_nonzero(straddles & (px < x_cross), axis=1) % 2 == 1
        out[start : start + chunk] = np.where(inside, -dist, dist)
    return out


@dataclass(frozen=True, eq=False)
class LevelSet:
    """A signed-distance field sampled on a regular grid in a grain's local frame."""

    values: np.ndarray
    """(ny, nx) float64, m: signed distance at each grid node, negative inside."""
    origin: np.ndarray
    """(2,) float64, m: (x, y) of node ``values[0, 0]``."""
    spacing: float
    """Grid spacing h, m (the same along x and y)."""

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx): number of grid nodes along y and x."""
        return self.values.shape  # type: ignore[return-value]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the grid nodes, m."""
        ny, nx = self.values.shape
        x0, y0 = self.origin
        return (x0, x0 + (nx - 1) * self.spacing, y0, y0 + (ny - 1) * self.spacing)

    def _cell(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ny, nx = self.values.shape
        gx = (pts[:, 0] - self.origin[0]) / self.spacing
        gy = (pts[:, 1] - self.origin[1]) / self.spacing
        gx_c = np.clip(gx, 0.0, nx - 1.0)
        gy_c = np.clip(gy, 0.0, ny - 1.0)
        i = np.minimum(np.floor(gx_c).astype(np.int64), nx - 2)
        j = np.minimum(np.floor(gy_c).astype(np.int64), ny - 2)
        fx = gx_c - i
        fy = gy_c - j
        # Distance from the point to the grid, added to the clamped sample so that points outside
        # the grid read as outside the grain (phi grows away from the grid).
        outside = np.hypot(gx - gx_c, gy - gy_c) * self.spacing
        return i, j, fx, fy, outside

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of phi at ``points`` (N, 2) m -> (N,) m.

        Points off the grid get the value at the nearest grid point plus their distance to the
        grid, which keeps them positive (outside) since the grid is padded around the grain.
        """
        i, j, fx, fy, outside = self._cell(points)
        v = self.values
        phi = (
            v[j, i] * (1 - fx) * (1 - fy)
            + v[j, i + 1] * fx * (1 - fy)
            + v[j + 1, i] * (1 - fx) * fy
            + v[j + 1, i + 1] * fx * fy
        )
        return phi + outside

    def gradient(self, points: np.ndarray) -> np.ndarray:
        """Gradient of the bilinear interpolant at ``points`` (N, 2) -> (N, 2), 1/1 (dimensionless).

        This is the exact derivative of what :meth:`sample` returns inside a cell, which is what
        the contact normal in the DEM uses; for a true distance field its length is close to 1.
        """
        i, j, fx, fy, _ = self._cell(points)
        v = self.values
        h = self.spacing
        dx = ((v[j, i + 1] - v[j, i]) * (1 - fy) + (v[j + 1, i + 1] - v[j + 1, i]) * fy) / h
        dy = ((v[j + 1, i] - v[j, i]) * (1 - fx) + (v[j + 1, i + 1] - v[j, i + 1]) * fx) / h
        return np.stack([dx, dy], axis=1)


def build_levelset(vertices: np.ndarray, spacing: float, padding: float) -> LevelSet:
    """Level set of a polygon (V, 2) m on a grid of ``spacing`` m covering its bounding box
    enlarged by ``padding`` m on every side (rounded up to whole cells)."""
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"level-set spacing must be a positive number, got {spacing}")
    if not (np.isfinite(padding) and padding >= 0):
        raise ValueError(f"level-set padding must be >= 0, got {padding}")
    verts = np.asarray(vertices, dtype=np.float64)
    lo = verts.min(axis=0) - padding
    hi = verts.max(axis=0) + padding
    n = np.ceil((hi - lo) / spacing).astype(np.int64) + 1
    n = np.maximum(n, 2)
    # Centre the grid on the box so padding is symmetric after rounding.
    origin = 0.5 * (lo + hi) - 0.5 * (n - 1) * spacing
    xs = origin[0] + spacing * np.arange(n[0])
    ys = origin[1] + spacing * np.arange(n[1])
    gx, gy = np.meshgrid(xs, ys)  # (ny, nx)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    values = polygon_signed_distance(verts, pts).reshape(gy.shape)
    values.setflags(write=False)
    origin.setflags(write=False)
    return LevelSet(values=values, origin=origin, spacing=float(spacing))
