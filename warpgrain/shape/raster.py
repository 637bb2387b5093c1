"""Grain <-> 64x64 image, as the paper prepares VAE inputs (Sect. 2.2) and reads VAE outputs.

Image convention (every function here and the VAE use it):

- ``image[j, i]``, shape (64, 64), float32 in [0, 1]: grain white (1) on black (0). Row ``j = 0`` is
  the top of the picture (largest y), column ``i = 0`` the left (smallest x), so
  ``plt.imshow(image)`` shows the grain upright.
- The grain is in its local frame (`Grain`: centroid at the origin, major principal axis on x), so
  the principal axis is horizontal and the centroid is at the image centre, the corner shared by
  pixels (31, 31) and (32, 32). In pixel-edge coordinates (u right, v down, both in [0, 64]):
  ``u = 32 + x / m_per_px`` and ``v = 32 - y / m_per_px``; pixel (j, i) covers
  ``u in [i, i + 1], v in [j, j + 1]``.
- Scale: the grain's larger half-extent from its centroid, ``max(max|x|, max|y|)`` over its
  vertices, spans 31 px. The grain therefore lies inside the central 62 x 62 px square (pixels 1..62
  on both axes) and touches it on at least one side; the outer ring of pixels (rows/columns 0 and
  63: the paper's "two empty pixels" of padding, one per side) is always black. Measuring from the
  centroid rather than from the bounding box keeps the centroid exactly in the middle without ever
  pushing a lopsided grain out of the 62 px square.
- A pixel is white when its centre is inside the grain (the paper's black-and-white image);
  ``antialias=k`` instead gives each pixel the covered fraction estimated on a k x k sub-grid.

The way back, :func:`image_to_grain`, thresholds at 0.5, keeps the largest 4-connected white piece,
rejects broken images (other pieces larger than a debris threshold, holes, too little area) with a
`BrokenImageError` naming the reason, traces the piece's boundary at sub-pixel accuracy from the
grey levels (marching squares at 0.5), smooths it lightly and scales it by ``m_per_px``; the paper's
VAE simulations use 0.045 m per pixel of the 64 x 64 image.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from skimage import measure

from warpgrain.shape.grain import Grain, ShapeError, polygon_area

IMAGE_SIZE = 64
"""Side of the square image, px."""
GRAIN_PX = 62
"""Side of the central square the grain is scaled into, px (the rest is 1 px padding per side)."""
VAE_M_PER_PX = 0.045
"""Metres per pixel of the 64 x 64 image for grains decoded by the VAE (paper, Table 3)."""


class BrokenImageError(ShapeError):
    """An image that is not one clean grain: several pieces, a hole, too small, or empty.

    ``reason`` is a short machine-readable code: ``"empty"``, ``"pieces"``, ``"hole"``,
    ``"too_small"`` or ``"contour"``; the message says the same in words with the numbers.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# =============================================================================== grain -> image
def image_scale(grain: Grain, size: int = IMAGE_SIZE, grain_px: int = GRAIN_PX) -> float:
    """Metres per pixel at which ``grain`` is drawn by :func:`grain_to_image` (float, m/px).

    ``size`` is only checked here: the grain must fit, i.e. ``grain_px <= size``.
    """
    if not 0 < grain_px <= size:
        raise ShapeError(f"grain_px must be in (0, size={size}], got {grain_px}")
    half_extent = float(np.max(np.abs(grain.vertices)))
    return half_extent / (grain_px / 2.0)


def grain_to_image(
    grain: Grain, size: int = IMAGE_SIZE, grain_px: int = GRAIN_PX, antialias: int = 1
) -> np.ndarray:
    """The paper's VAE input image of ``grain``: (size, size) float32 in [0, 1], grain white.

    ``grain`` is drawn in its local frame (principal axis horizontal, centroid at the image
    centre), scaled so its larger half-extent from the centroid spans ``grain_px / 2`` px (see the
    module docstring). ``antialias=1`` (default, as the paper) gives a binary image from pixel-centre
    inside tests; ``antialias=k > 1`` gives coverage fractions on a k x k sub-grid per pixel.
    """
    k = int(antialias)
    if k < 1:
        raise ShapeError(f"antialias must be an integer >= 1, got {antialias}")
    m_per_px = image_scale(grain, size, grain_px)
    c = size / 2.0
    u = c + grain.vertices[:, 0] / m_per_px  # pixel-edge coordinates, px
    v = c - grain.vertices[:, 1] / m_per_px
    fine = _fill_polygon(u * k, v * k, size * k)
    if k == 1:
        return fine
    return fine.reshape(size, k, size, k).mean(axis=(1, 3))


def _fill_polygon(u: np.ndarray, v: np.ndarray, n: int) -> np.ndarray:
    """(n, n) float32 mask of the pixels whose centres lie inside the polygon (u, v) (V,) each, in
    pixel-edge coordinates of an n x n grid (pixel (j, i) has its centre at (i + 0.5, j + 0.5)).

    Even-odd scanline rule with half-open ties (an edge counts for a row when exactly one endpoint is
    below the row's centre line; a pixel counts when its centre is at or right of an entering
    crossing and left of the leaving one), so a grain edge lying exactly on pixel centres adds
    neither a whole row nor nothing but, on average, its true area.
    """
    ua, va = u, v
    ub, vb = np.roll(u, -1), np.roll(v, -1)
    yc = np.arange(n) + 0.5  # row centre lines
    crosses = (va[None, :] > yc[:, None]) != (vb[None, :] > yc[:, None])  # (n, V)
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = ua[None, :] + (yc[:, None] - va[None, :]) * ((ub - ua) / (vb - va))[None, :]
    xs = np.where(crosses, xs, np.inf)
    xs.sort(axis=1)
    out = np.zeros((n, n), dtype=np.float32)
    xc = np.arange(n) + 0.5
    for j in np.nonzero(crosses.any(axis=1))[0]:
        row = xs[j][np.isfinite(xs[j])]
        # Pixel i is inside when an odd number of crossings lie at or left of its centre.
        count = np.searchsorted(row, xc, side="right")
        out[j] = count % 2
    return out


def grains_to_images(
    grains: list[Grain], size: int = IMAGE_SIZE, grain_px: int = GRAIN_PX, antialias: int = 1
) -> np.ndarray:
    """:func:`grain_to_image` of each grain, stacked: (N, size, size) float32 in [0, 1]."""
    out = np.zeros((len(grains), size, size), dtype=np.float32)
    for n, g in enumerate(grains):
        out[n] = grain_to_image(g, size, grain_px, antialias)
    return out


# =============================================================================== image -> grain
def _as_unit_image(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 2 or min(img.shape) < 3:
        raise ShapeError(f"image must be a 2D array of at least 3 x 3 pixels, got shape {img.shape}")
    if img.dtype == bool:
        return img.astype(np.float64)
    img = img.astype(np.float64)
    if not np.all(np.isfinite(img)):
        raise ShapeError("image has NaN or infinite pixels; give grey levels in [0, 1]")
    if np.issubdtype(np.asarray(image).dtype, np.integer) and img.max() > 1:
        img = img / 255.0  # 8-bit image
    return np.clip(img, 0.0, 1.0)


def image_to_polygon(
    image: np.ndarray,
    m_per_px: float = VAE_M_PER_PX,
    threshold: float = 0.5,
    debris_px: int = 4,
    hole_px: int = 2,
    min_area_px: int = 50,
    smooth_px: float = 1.0,
    n_vertices: int = 200,
) -> np.ndarray:
    """Boundary of the grain in ``image`` (H, W) as a counter-clockwise polygon (n_vertices, 2), m.

    Coordinates are relative to the image centre, x right and y up, ``m_per_px`` metres per pixel
    (so for an image made by :func:`grain_to_image` with that scale they are the grain's local
    frame). Steps: pixels ``>= threshold`` are white; the largest 4-connected white piece is the
    grain; any other piece of more than ``debris_px`` pixels, or a hole (8-connected black region
    enclosed by the grain) of more than ``hole_px`` pixels, or a grain of fewer than ``min_area_px``
    pixels raises `BrokenImageError` with the reason; smaller debris is dropped and smaller holes are
    filled. The boundary is the marching-squares contour at ``threshold`` of the grey levels around
    the grain (sub-pixel), smoothed by a periodic Gaussian of ``smooth_px`` px along its arc length
    and resampled to ``n_vertices`` points at uniform arc length.
    """
    img = _as_unit_image(image)
    if not (np.isfinite(m_per_px) and m_per_px > 0):
        raise ShapeError(f"m_per_px must be a positive number of metres per pixel, got {m_per_px}")
    if not 0.0 < threshold < 1.0:
        raise ShapeError(f"threshold must be in (0, 1), got {threshold}")
    if n_vertices < 3:
        raise ShapeError(f"n_vertices must be >= 3, got {n_vertices}")

    white = img >= threshold
    labels, n_pieces = ndimage.label(white)  # default structure: 4-connectivity
    if n_pieces == 0:
        raise BrokenImageError(
            "empty",
            f"image is empty: no pixel reaches the threshold {threshold} (max grey level {img.max():.3f})",
        )
    areas = np.bincount(labels.ravel())[1:]
    main = int(np.argmax(areas))
    order = np.argsort(areas)[::-1]
    others = [int(areas[i]) for i in order[1:] if areas[i] > debris_px]
    if others:
        raise BrokenImageError(
            "pieces",
            f"image breaks into {1 + len(others)} pieces larger than {debris_px} px "
            f"(areas {[int(areas[main])] + others} px); a grain must be one connected piece",
        )
    grain_mask = labels == main + 1
    if areas[main] < min_area_px:
        raise BrokenImageError(
            "too_small", f"grain covers only {int(areas[main])} px, fewer than min_area_px={min_area_px}"
        )

    # Holes: black regions (8-connected, the dual of 4-connected white) not reaching the border.
    padded = np.pad(~grain_mask, 1, constant_values=True)
    bg_labels, _ = ndimage.label(padded, structure=np.ones((3, 3), dtype=bool))
    bg_areas = np.bincount(bg_labels.ravel())
    outside = bg_labels[0, 0]
    hole_ids = [h for h in range(1, len(bg_areas)) if h != outside and bg_areas[h] > 0]
    big = sorted((int(bg_areas[h]) for h in hole_ids if bg_areas[h] > hole_px), reverse=True)
    if big:
        raise BrokenImageError(
            "hole",
            f"grain has {len(big)} hole(s) larger than {hole_px} px (areas {big} px); "
            "a grain must be simply connected",
        )
    holes = np.isin(bg_labels, hole_ids)[1:-1, 1:-1]

    # Grey field for sub-pixel contouring: the grain's own pixels and its 4-neighbours keep their
    # grey levels (no other white piece can be a 4-neighbour), everything else is black, tiny holes
    # are white. A one-pixel black frame makes every contour closed.
    near = ndimage.binary_dilation(grain_mask)
    field = np.where(near, img, 0.0)
    field[holes] = 1.0
    field = np.pad(field, 1)
    contours = measure.find_contours(field, threshold, fully_connected="low")
    if not contours:
        raise BrokenImageError("contour", "no closed boundary found around the grain")
    # Contours are (row, col) in padded index coordinates; keep the one enclosing most area.
    best = max(contours, key=lambda c: abs(polygon_area(c[:, ::-1])))
    # Pixel-centre index -> edge coordinates -> metres (x right, y up, origin at image centre).
    h, w = img.shape
    x = (best[:, 1] - 1 + 0.5 - w / 2.0) * m_per_px
    y = (h / 2.0 - (best[:, 0] - 1 + 0.5)) * m_per_px
    pts = np.column_stack([x, y])
    if np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    if len(pts) < 3:
        raise BrokenImageError("contour", f"grain boundary has only {len(pts)} points")

    pts = _smooth_closed(pts, smooth_px * m_per_px, n_vertices)
    if polygon_area(pts) < 0:
        pts = pts[::-1].copy()
    return pts


def _smooth_closed(pts: np.ndarray, sigma: float, n_out: int) -> np.ndarray:
    """Closed curve (V, 2) -> (n_out, 2): Gaussian smoothing of std ``sigma`` (same unit as pts)
    along arc length, periodic, then uniform arc-length resampling."""
    closed = np.vstack([pts, pts[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    perimeter = s[-1]
    # Fine uniform resampling first so the filter width in samples means a fixed arc length.
    n_fine = max(4 * n_out, int(np.ceil(perimeter / (0.25 * sigma))) if sigma > 0 else 4 * n_out)
    t = np.linspace(0.0, perimeter, n_fine, endpoint=False)
    fine = np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])
    if sigma > 0:
        step = perimeter / n_fine
        fine = ndimage.gaussian_filter1d(fine, sigma / step, axis=0, mode="wrap")
    closed = np.vstack([fine, fine[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n_out, endpoint=False)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


def image_to_grain(
    image: np.ndarray,
    m_per_px: float = VAE_M_PER_PX,
    threshold: float = 0.5,
    debris_px: int = 4,
    hole_px: int = 2,
    min_area_px: int = 50,
    smooth_px: float = 1.0,
    n_vertices: int = 200,
    **resolution: object,
) -> Grain:
    """The grain in ``image`` (H, W) at ``m_per_px`` metres per pixel, as a `Grain` (local frame).

    Parameters as :func:`image_to_polygon`; ``resolution`` goes to `Grain.from_polygon`
    (``n_nodes``, ``ls_spacing``, ``meta``, ...). Raises `BrokenImageError` (a `ShapeError`) with
    the reason for an image that is not one clean grain.
    """
    poly = image_to_polygon(
        image, m_per_px, threshold, debris_px, hole_px, min_area_px, smooth_px, n_vertices
    )
    return Grain.from_polygon(poly, **resolution)


def image_iou(a: np.ndarray, b: np.ndarray, threshold: float = 0.5) -> float:
    """Intersection over union of the white sets (pixels ``>= threshold``) of two images (H, W)."""
    wa = np.asarray(a) >= threshold
    wb = np.asarray(b) >= threshold
    union = np.count_nonzero(wa | wb)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(wa & wb) / union)
