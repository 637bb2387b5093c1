"""The immutable `Grain`: a closed 2D shape in its local frame, with what LS-DEM needs of it.

A grain is stored with its centroid at the origin and its principal axes on x/y (major axis,
the direction of largest spread, along x). From the polygon it derives, lazily and exactly:
area, polar moment of area, boundary nodes at uniform arc length with each node's share of the
perimeter, and a signed-distance level set on a regular grid.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.interpolate import CubicSpline

from warpgrain.errors import UserError
from warpgrain.shape.levelset import LevelSet, build_levelset

DEFAULT_N_NODES = 100
"""Boundary nodes per grain; about 100 is the paper-scale resolution (docs/architecture.md)."""
DEFAULT_LS_CELLS_PER_DIAMETER = 40.0
"""Default level-set spacing = equivalent diameter / this."""
DEFAULT_LS_PADDING_CELLS = 3.0
"""Default level-set padding around the bounding box, in cells."""


class ShapeError(UserError):
    """A polygon that cannot be a grain (too few points, NaN, self-intersecting, ...)."""


def polygon_area(vertices: np.ndarray) -> float:
    """Signed shoelace area of a closed polygon (V, 2) m -> m^2, positive when counter-clockwise."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polygon_moments(vertices: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Exact area (m^2), centroid (2,) m and central second-moment tensor (2, 2) m^4 of a polygon.

    The tensor is ``[[int x^2 dA, int xy dA], [int xy dA, int y^2 dA]]`` about the centroid, so its
    trace is the polar moment of area. Works for either orientation (area keeps its sign).
    """
    v = np.asarray(vertices, dtype=np.float64)
    # Shift first: the formulas lose precision far from the origin.
    shift = v.mean(axis=0)
    x, y = (v - shift).T
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    if area == 0.0:
        raise ShapeError("polygon has zero area; give at least 3 vertices that are not collinear")
    cx = ((x + xn) * cross).sum() / (6.0 * area)
    cy = ((y + yn) * cross).sum() / (6.0 * area)
    ixx = ((x * x + x * xn + xn * xn) * cross).sum() / 12.0  # int x^2 dA about origin
    iyy = ((y * y + y * yn + yn * yn) * cross).sum() / 12.0
    ixy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum() / 24.0
    # Parallel-axis theorem to the centroid.
    ixx -= area * cx * cx
    iyy -= area * cy * cy
    ixy -= area * cx * cy
    tensor = np.array([[ixx, ixy], [ixy, iyy]])
    return float(area), np.array([cx, cy]) + shift, tensor


def principal_frame(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Centroid (2,) m and angle (rad) of the major principal axis of a polygon.

    The angle is that of the eigenvector of the largest eigenvalue of the second-moment tensor,
    folded into (-pi/2, pi/2] so the frame is deterministic.
    """
    area, centroid, tensor = polygon_moments(vertices)
    sign = 1.0 if area > 0 else -1.0
    evals, evecs = np.linalg.eigh(sign * tensor)
    major = evecs[:, int(np.argmax(evals))]
    angle = float(np.arctan2(major[1], major[0]))
    if angle <= -np.pi / 2:
        angle += np.pi
    elif angle > np.pi / 2:
        angle -= np.pi
    return centroid, angle


def rotation(angle: float) -> np.ndarray:
    """2x2 rotation matrix for ``angle`` rad (counter-clockwise)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _check_vertices(vertices: np.ndarray) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2:
        raise ShapeError(f"polygon must be an (N, 2) array of x,y vertices, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ShapeError("polygon has NaN or infinite coordinates; every vertex needs finite x,y")
    # Drop a repeated closing vertex and consecutive duplicates. "Repeated" is relative to the
    # polygon's own size (np.allclose's default tolerances would eat real vertices of a small
    # grain far from the origin).
    extent = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    if len(v) > 1 and np.all(np.abs(v[0] - v[-1]) <= 1e-12 * extent):
        v = v[:-1]
    keep = np.ones(len(v), dtype=bool)
    keep[1:] = np.any(np.diff(v, axis=0) != 0.0, axis=1)
    v = v[keep]
    if len(v) < 3:
        raise ShapeError(f"polygon has {len(v)} distinct vertices; a grain needs at least 3")
    return v


def resample_closed(vertices: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points at uniform arc length along a closed polygon, and each point's share of its
    perimeter (half the length to each neighbour, measured along the polygon). Returns (n, 2), (n,)."""
    closed = np.vstack([vertices, vertices[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    perimeter = s[-1]
    targets = np.arange(n) * (perimeter / n)
    k = np.clip(np.searchsorted(s, targets, side="right") - 1, 0, len(seg) - 1)
    t = (targets - s[k]) / np.where(seg[k] > 0, seg[k], 1.0)
    pts = closed[k] + t[:, None] * (closed[k + 1] - closed[k])
    weights = np.full(n, perimeter / n)
    return pts, weights


@dataclass(frozen=True, eq=False)
class Grain:
    """A rigid 2D grain shape in its local frame (centroid at 0, major principal axis on x).

    Build with :meth:`from_polygon` or :meth:`from_curve`; the constructor assumes its input is
    already in the local frame and counter-clockwise. Derived quantities are computed on first use.
    """

    vertices: np.ndarray
    """(V, 2) float64, m: boundary polygon, counter-clockwise, not closed, in the local frame."""
    n_nodes: int = DEFAULT_N_NODES
    """Number of DEM boundary nodes; ignored when ``node_spacing`` is set."""
    node_spacing: float | None = None
    """Arc-length spacing of DEM boundary nodes, m; overrides ``n_nodes`` when set."""
    ls_spacing: float | None = None
    """Level-set grid spacing, m; default: equivalent diameter / 40."""
    ls_padding: float | None = None
    """Level-set padding beyond the bounding box, m; default: 3 cells."""
    meta: dict = field(default_factory=dict, compare=False)
    """Free-form provenance (target descriptors, seed, source); never used in physics."""

    def __post_init__(self) -> None:
        self.vertices.setflags(write=False)

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_polygon(cls, vertices: np.ndarray, **resolution: object) -> Grain:
        """Grain from a polygon (V, 2) m in any position, orientation and winding.

        ``resolution`` takes the dataclass fields ``n_nodes``, ``node_spacing``, ``ls_spacing``,
        ``ls_padding`` and ``meta``. Raises `ShapeError` for NaNs, fewer than 3 vertices or zero area.
        """
        v = _check_vertices(vertices)
        if polygon_area(v) < 0:
            v = v[::-1].copy()
        centroid, angle = principal_frame(v)
        local = (v - centroid) @ rotation(-angle).T
        return cls(vertices=np.ascontiguousarray(local), **resolution)  # type: ignore[arg-type]

    @classmethod
    def from_curve(cls, control_points: np.ndarray, n_samples: int = 500, **resolution: object) -> Grain:
        """Grain bounded by the periodic interpolating cubic spline through ``control_points`` (K, 2).

        This is the smooth closed curve the genetic algorithm evolves (its 8 or 16 points); the
        spline, parametrised by chord length, is sampled at ``n_samples`` points (default 500, the
        points the descriptors use, so ``describe`` of the grain measures exactly this curve).
        """
        cp = _check_vertices(control_points)
        curve = periodic_spline(cp, n_samples)
        return cls.from_polygon(curve, **resolution)

    def with_resolution(self, **resolution: object) -> Grain:
        """Same shape with other node / level-set parameters (fields as in the constructor)."""
        return replace(self, **resolution)  # type: ignore[arg-type]

    def scaled_to_area(self, area: float) -> Grain:
        """Same shape scaled uniformly to ``area`` m^2. Absolute spacings scale with it."""
        if not (np.isfinite(area) and area > 0):
            raise ShapeError(f"target area must be a positive number, got {area}")
        f = float(np.sqrt(area / self.area))
        scale = {
            k: (getattr(self, k) * f if getattr(self, k) is not None else None)
            for k in ("node_spacing", "ls_spacing", "ls_padding")
        }
        return replace(self, vertices=self.vertices * f, **scale)  # type: ignore[arg-type]

    # ----------------------------------------------------------------- mass properties
    @cached_property
    def _moments(self) -> tuple[float, np.ndarray, np.ndarray]:
        return polygon_moments(self.vertices)

    @property
    def area(self) -> float:
        """Area, m^2 (exact for the polygon)."""
        return self._moments[0]

    @property
    def centroid(self) -> np.ndarray:
        """(2,) m: centroid; zero up to round-off in the local frame."""
        return self._moments[1]

    @property
    def second_moment(self) -> np.ndarray:
        """(2, 2) m^4: central second-moment tensor of area, [[int x^2, int xy], [int xy, int y^2]]."""
        return self._moments[2]

    @property
    def polar_moment(self) -> float:
        """Polar moment of area about the centroid, int (x^2 + y^2) dA, m^4.
        Multiply by density (kg/m^3, per unit depth) for the moment of inertia."""
        return float(np.trace(self._moments[2]))

    @cached_property
    def perimeter(self) -> float:
        """Boundary length, m."""
        closed = np.vstack([self.vertices, self.vertices[:1]])
        return float(np.hypot(*np.diff(closed, axis=0).T).sum())

    @property
    def equivalent_diameter(self) -> float:
        """Diameter of the disk of equal area, m."""
        return float(np.sqrt(4.0 * self.area / np.pi))

    @cached_property
    def bounding_radius(self) -> float:
        """Radius of the smallest origin-centred circle holding the grain, m."""
        return float(np.max(np.hypot(self.vertices[:, 0], self.vertices[:, 1])))

    # ----------------------------------------------------------------- DEM representation
    @cached_property
    def _nodes(self) -> tuple[np.ndarray, np.ndarray]:
        if self.node_spacing is not None:
            if not self.node_spacing > 0:
                raise ShapeError(f"node_spacing must be > 0, got {self.node_spacing}")
            n = max(3, int(round(self.perimeter / self.node_spacing)))
        else:
            n = int(self.n_nodes)
            if n < 3:
                raise ShapeError(f"n_nodes must be >= 3, got {n}")
        pts, w = resample_closed(self.vertices, n)
        pts.setflags(write=False)
        w.setflags(write=False)
        return pts, w

    @property
    def nodes(self) -> np.ndarray:
        """(N, 2) float64, m: boundary nodes at uniform arc length, local frame, counter-clockwise."""
        return self._nodes[0]

    @property
    def node_weights(self) -> np.ndarray:
        """(N,) float64, m: each node's share of the boundary length (sums to the perimeter)."""
        return self._nodes[1]

    @property
    def resolved_ls_spacing(self) -> float:
        """The level-set spacing actually used, m."""
        if self.ls_spacing is not None:
            return float(self.ls_spacing)
        return self.equivalent_diameter / DEFAULT_LS_CELLS_PER_DIAMETER

    @cached_property
    def levelset(self) -> LevelSet:
        """Signed-distance level set of the polygon (negative inside), computed exactly."""
        h = self.resolved_ls_spacing
        pad = self.ls_padding if self.ls_padding is not None else DEFAULT_LS_PADDING_CELLS * h
        return build_levelset(self.vertices, h, pad)

    def phi(self, points: np.ndarray) -> np.ndarray:
        """Bilinearly interpolated level set at local-frame ``points`` (N, 2) m -> (N,) m."""
        return self.levelset.sample(points)

    def phi_gradient(self, points: np.ndarray) -> np.ndarray:
        """Gradient of the interpolated level set at ``points`` (N, 2) -> (N, 2)."""
        return self.levelset.gradient(points)

    def placed(self, position: np.ndarray, angle: float) -> np.ndarray:
        """Vertices (V, 2) m moved to world ``position`` (2,) m and rotated by ``angle`` rad."""
        return self.vertices @ rotation(angle).T + np.asarray(position, dtype=np.float64)


def periodic_spline(control_points: np.ndarray, n_samples: int) -> np.ndarray:
    """``n_samples`` points (n, 2) on the periodic cubic spline interpolating ``control_points``
    (K, 2), parametrised by cumulative chord length."""
    closed = np.vstack([control_points, control_points[:1]])
    chord = np.hypot(*np.diff(closed, axis=0).T)
    t = np.concatenate([[0.0], np.cumsum(chord)])
    spline = CubicSpline(t, closed, bc_type="periodic", axis=0)
    ts = np.linspace(0.0, t[-1], n_samples, endpoint=False)
    return spline(ts)


def read_polygon_csv(path: str) -> np.ndarray:
    """Read a polygon file: one ``x,y`` vertex per line (``;`` also separates; ``#`` starts a
    comment; one header line such as ``x,y`` is allowed before the first vertex).

    Returns the (V, 2) float64 vertices as written (NaN/inf are returned too: the caller validates).
    Raises `ShapeError` (a `UserError`) with a one-line reason for a missing, unreadable or
    malformed file.
    """
    import os

    hint = "give a CSV with one x,y vertex per line"
    if not os.path.exists(path):
        raise ShapeError(f"polygon file not found: {path} ({hint})")
    if not os.path.isfile(path):
        raise ShapeError(f"polygon path is not a file: {path} ({hint})")
    rows = []
    header_seen = False
    try:
        with open(path, encoding="utf-8-sig") as f:
            for lineno, line in enumerate(f, 1):
                text = line.split("#", 1)[0].strip()
                if not text:
                    continue
                parts = [p.strip() for p in text.replace(";", ",").split(",")]
                if len(parts) != 2:
                    raise ShapeError(f"{path}:{lineno}: expected 'x,y', got {text!r} ({hint})")
                try:
                    rows.append((float(parts[0]), float(parts[1])))
                except ValueError:
                    if not rows and not header_seen:
                        header_seen = True  # a header such as "x,y"
                        continue
                    raise ShapeError(f"{path}:{lineno}: not a number in {text!r} ({hint})") from None
    except UnicodeDecodeError:
        raise ShapeError(f"{path}: not a text file ({hint})") from None
    except OSError as err:
        raise ShapeError(f"cannot read polygon file {path}: {err.strerror or err}") from None
    if not rows:
        raise ShapeError(f"{path}: no vertices found ({hint})")
    return np.array(rows, dtype=np.float64)


def write_polygon_csv(path: str, vertices: np.ndarray) -> None:
    """Write vertices (V, 2) as a polygon file (counter-clockwise, not closed), atomically."""
    from warpgrain.paths import atomic_path

    v = np.asarray(vertices, dtype=np.float64)
    if polygon_area(v) < 0:
        v = v[::-1]
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write("x,y\n")
        for x, y in v:
            f.write(f"{x:.10g},{y:.10g}\n")
