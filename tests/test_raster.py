"""Grain <-> 64x64 image (warpgrain.shape.raster): the paper's VAE image convention and the way back."""

import numpy as np
import pytest
from shapely.geometry import Polygon

from warpgrain.errors import UserError
from warpgrain.shape.grain import Grain, ShapeError, read_polygon_csv
from warpgrain.shape.raster import (
    GRAIN_PX,
    IMAGE_SIZE,
    VAE_M_PER_PX,
    BrokenImageError,
    grain_to_image,
    grains_to_images,
    image_iou,
    image_scale,
    image_to_grain,
    image_to_polygon,
)

T = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)


def ellipse(aspect: float) -> Grain:
    return Grain.from_polygon(np.column_stack([np.cos(T), aspect * np.sin(T)]))


def star() -> Grain:
    r = 1.0 + 0.25 * np.cos(3 * T) + 0.1 * np.sin(5 * T)
    return Grain.from_polygon(np.column_stack([r * np.cos(T), 0.7 * r * np.sin(T)]))


def rounded_rectangle(w: float, h: float, rc: float) -> Grain:
    pts = []
    for cx, cy, a0 in [(w - rc, h - rc, 0.0), (-w + rc, h - rc, 0.5), (-w + rc, -h + rc, 1.0),
                       (w - rc, -h + rc, 1.5)]:
        a = np.linspace(a0 * np.pi, (a0 + 0.5) * np.pi, 25)
        pts.append(np.column_stack([cx + rc * np.cos(a), cy + rc * np.sin(a)]))
    return Grain.from_polygon(np.vstack(pts))


def polygon_iou(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = Polygon(a), Polygon(b)
    assert pa.is_valid and pb.is_valid
    return pa.intersection(pb).area / pa.union(pb).area


def disk_image(radius_px: float, cx: float = 32.0, cy: float = 32.0, size: int = 64,
               k: int = 8) -> np.ndarray:
    """Anti-aliased disk, centre (cx, cy) in pixel-edge coordinates (u right, v down)."""
    s = (np.arange(size * k) + 0.5) / k
    u, v = np.meshgrid(s, s)
    fine = ((u - cx) ** 2 + (v - cy) ** 2 <= radius_px**2).astype(np.float64)
    return fine.reshape(size, k, size, k).mean(axis=(1, 3))


# =============================================================================== grain -> image
def test_image_convention_ellipse():
    g = ellipse(0.5)
    img = grain_to_image(g)
    assert img.shape == (IMAGE_SIZE, IMAGE_SIZE) and img.dtype == np.float32
    assert set(np.unique(img)) <= {0.0, 1.0}  # black and white, as the paper
    # One empty pixel of padding on every side; the grain touches the 62 px square left and right.
    assert img[0].sum() == img[-1].sum() == img[:, 0].sum() == img[:, -1].sum() == 0
    assert img[:, 1].sum() > 0 and img[:, GRAIN_PX].sum() > 0
    # Major axis horizontal: 62 px wide, 31 px tall (the vertical extent is half).
    cols = np.nonzero(img.any(axis=0))[0]
    rows = np.nonzero(img.any(axis=1))[0]
    assert cols[-1] - cols[0] + 1 == 62
    assert abs((rows[-1] - rows[0] + 1) - 31) <= 1
    # Centroid of the white pixels at the image centre (pixel-edge coordinate 32).
    jj, ii = np.nonzero(img)
    assert abs(ii.mean() + 0.5 - 32.0) < 0.05 and abs(jj.mean() + 0.5 - 32.0) < 0.05
    # Area: pixel count times pixel area matches the grain's area.
    assert abs(img.sum() * image_scale(g) ** 2 / g.area - 1.0) < 0.01


def test_image_is_upright_and_not_mirrored():
    # Lopsided grain: a bump at +y, +x in its local frame must appear top-right in the image.
    r = 1.0 + 0.3 * np.exp(-((T - np.pi / 4) ** 2) / 0.05)
    verts = np.column_stack([2.0 * r * np.cos(T), r * np.sin(T)])
    g = Grain(vertices=verts)  # used as given: the constructor takes local-frame vertices
    img = grain_to_image(g)
    top_right = img[:32, 32:].sum()
    assert top_right > max(img[:32, :32].sum(), img[32:, 32:].sum(), img[32:, :32].sum()) + 20


def test_scale_uses_larger_half_extent_from_centroid():
    # Teardrop: centroid is off the bounding-box centre, the grain still fits the 62 px square.
    r = 1.0 + 0.6 * np.cos(T)
    g = Grain.from_polygon(np.column_stack([r * np.cos(T), 0.8 * r * np.sin(T)]))
    half = np.max(np.abs(g.vertices))
    assert image_scale(g) == pytest.approx(half / 31.0)
    img = grain_to_image(g)
    assert img[0].sum() == img[-1].sum() == img[:, 0].sum() == img[:, -1].sum() == 0
    # The far side reaches pixel column 1 or 62, the near side does not reach the other one.
    assert (img[:, 1].sum() > 0) != (img[:, 62].sum() > 0)


def test_antialias_gives_coverage():
    g = ellipse(0.4)
    img = grain_to_image(g, antialias=4)
    assert img.min() == 0.0 and img.max() == 1.0
    grey = (img > 0) & (img < 1)
    assert grey.sum() > 50  # boundary pixels are partly covered
    assert abs(img.sum() * image_scale(g) ** 2 / g.area - 1.0) < 0.003
    stack = grains_to_images([g, ellipse(0.8)])
    assert stack.shape == (2, 64, 64) and np.array_equal(stack[0], grain_to_image(g))


# =============================================================================== round trip
ROUND_TRIP = {
    "disk": lambda: ellipse(1.0),
    "ellipse_0.3": lambda: ellipse(0.3),
    "ellipse_0.5": lambda: ellipse(0.5),
    "ellipse_0.8": lambda: ellipse(0.8),
    "bean": lambda: Grain.from_polygon(read_polygon_csv("data/examples/bean.csv")),
    "star": star,
    "rounded_rectangle": lambda: rounded_rectangle(1.0, 0.5, 0.15),
}


@pytest.mark.parametrize("name", sorted(ROUND_TRIP))
def test_round_trip_iou(name):
    """grain -> binary 64x64 image -> grain: polygon intersection-over-union >= 0.97."""
    g = ROUND_TRIP[name]()
    img = grain_to_image(g)
    m_per_px = image_scale(g)
    poly = image_to_polygon(img, m_per_px=m_per_px)
    iou = polygon_iou(g.vertices, poly)
    assert iou >= 0.97, f"{name}: IoU {iou:.4f}"
    back = image_to_grain(img, m_per_px=m_per_px)
    assert back.area == pytest.approx(g.area, rel=0.02)
    # ... and the recovered grain rasterises to (nearly) the same image.
    assert image_iou(grain_to_image(back), img) >= 0.97


def test_thin_grain_round_trip_needs_antialias():
    # A = 0.2 is 12 px thick: the binary staircase alone costs about 3% IoU; grey input recovers it.
    g = ellipse(0.2)
    m = image_scale(g)
    assert polygon_iou(g.vertices, image_to_polygon(grain_to_image(g), m_per_px=m)) >= 0.96
    assert polygon_iou(g.vertices, image_to_polygon(grain_to_image(g, antialias=4), m_per_px=m)) >= 0.985


def test_sub_pixel_contour_from_grey_levels():
    # Disk of radius 20.3 px off the pixel grid: recovered radius within 0.05 px, centre within 0.05.
    img = disk_image(20.3, cx=31.7, cy=32.4)
    poly = image_to_polygon(img, m_per_px=1.0, smooth_px=0.5)
    centre = poly.mean(axis=0)
    assert np.allclose(centre, [31.7 - 32.0, 32.0 - 32.4], atol=0.05)
    r = np.hypot(*(poly - centre).T)
    assert abs(r.mean() - 20.3) < 0.05 and r.std() < 0.05


def test_scale_parameter_and_default():
    img = disk_image(31.0)
    g = image_to_grain(img)  # default 0.045 m per pixel (paper, VAE sims)
    assert VAE_M_PER_PX == 0.045
    assert g.area == pytest.approx(np.pi * (31 * 0.045) ** 2, rel=0.005)
    g2 = image_to_grain(img, m_per_px=0.09)
    assert g2.area == pytest.approx(4.0 * g.area, rel=1e-9)
    assert np.allclose(g.centroid, 0.0, atol=1e-9)


def test_uint8_and_bool_images():
    img = grain_to_image(star())
    a = image_to_polygon(img)
    b = image_to_polygon((img * 255).astype(np.uint8))
    c = image_to_polygon(img.astype(bool))
    assert np.allclose(a, b) and np.allclose(a, c)


# =============================================================================== broken images
def test_two_pieces_rejected():
    img = np.maximum(disk_image(10, cx=18), disk_image(8, cx=46))
    with pytest.raises(BrokenImageError, match="2 pieces") as e:
        image_to_grain(img)
    assert e.value.reason == "pieces" and isinstance(e.value, ShapeError)
    assert isinstance(e.value, UserError)


def test_diagonal_touch_counts_as_two_pieces():
    img = np.zeros((64, 64))
    img[10:30, 10:30] = 1.0
    img[30:50, 30:50] = 1.0  # meets the first square only at a corner
    with pytest.raises(BrokenImageError) as e:
        image_to_grain(img)
    assert e.value.reason == "pieces"


def test_debris_dropped_small_hole_filled():
    base = disk_image(20)
    clean = image_to_polygon(base)
    speck = base.copy()
    speck[3:5, 3:5] = 1.0  # 4 px of debris, at the threshold: ignored
    assert np.allclose(image_to_polygon(speck), clean)
    speck[3:5, 3:6] = 1.0  # 6 px: a second piece
    with pytest.raises(BrokenImageError, match="pieces"):
        image_to_polygon(speck)
    pin = base.copy()
    pin[32, 32] = 0.0  # 1 px hole: filled
    assert np.allclose(image_to_polygon(pin), clean)


def test_hole_rejected():
    ring = disk_image(20) - disk_image(8)
    with pytest.raises(BrokenImageError, match="hole") as e:
        image_to_grain(ring)
    assert e.value.reason == "hole"


def test_too_small_and_empty_rejected():
    with pytest.raises(BrokenImageError, match="min_area_px") as e:
        image_to_grain(disk_image(3))
    assert e.value.reason == "too_small"
    with pytest.raises(BrokenImageError, match="empty") as e:
        image_to_grain(np.full((64, 64), 0.3))
    assert e.value.reason == "empty"


def test_bad_input():
    with pytest.raises(ShapeError, match="2D"):
        image_to_grain(np.zeros(64))
    bad = disk_image(10)
    bad[0, 0] = np.nan
    with pytest.raises(ShapeError, match="NaN"):
        image_to_grain(bad)
    with pytest.raises(ShapeError, match="m_per_px"):
        image_to_grain(disk_image(10), m_per_px=0.0)
