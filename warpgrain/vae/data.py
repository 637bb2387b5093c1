"""Training images for the shape VAE: grains -> 64x64 images prepared as the paper does.

Every image is `warpgrain.shape.raster.grain_to_image` of a grain: grain white on black, principal
axis horizontal, centroid in the middle, larger half-extent 31 px (62 px square plus 1 px padding
per side), binary (pixel-centre inside test).

Where the grains come from is a list of *source* strings, so the same code trains on the GA library
or on synthetic shapes:

- ``"synthetic:N"`` (or ``"synthetic:N:SEED"``): N random smooth grains from :func:`synthetic_grains`;
- a SQLite library file (``warpgrain.clone.library``, e.g. ``data/vae_train/train.sqlite``): its
  converged grains, rebuilt with ``record_to_grain``;
- a directory: the converged grains of every ``*.sqlite`` library under it, then every ``*.csv``
  polygon file (recursively, each kind sorted by path);
- a ``*.csv`` file: that one polygon;
- a ``*.npz`` file with an ``images`` array (N, 64, 64): ready images, used as they are.

:func:`load_images` concatenates the sources in order and caches the result in an ``.npz`` file so a
resumed training run sees exactly the same images.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from warpgrain.errors import UserError
from warpgrain.paths import atomic_path
from warpgrain.shape.grain import Grain, ShapeError, periodic_spline, read_polygon_csv
from warpgrain.shape.raster import IMAGE_SIZE, grain_to_image

# =============================================================================== synthetic grains
SYNTHETIC_KINDS = ("spline", "fourier", "rounded_polygon", "ellipse")
"""Families of :func:`synthetic_grains`, drawn with probabilities `SYNTHETIC_WEIGHTS`."""
SYNTHETIC_WEIGHTS = (0.45, 0.3, 0.15, 0.1)


def _spline_grain(rng: np.random.Generator) -> np.ndarray:
    """GA-like: 8 or 16 points on an ellipse of random aspect, jittered in radius and angle, joined
    by the periodic cubic spline the GA uses (what a mutated GA individual looks like)."""
    k = int(rng.choice([8, 16]))
    aspect = rng.uniform(0.2, 1.0)
    sigma = rng.uniform(0.0, 0.3)
    theta = 2 * np.pi * np.arange(k) / k + rng.normal(0.0, 0.15 * 2 * np.pi / k, k)
    theta = np.sort(theta)
    radius = np.exp(rng.normal(0.0, sigma, k))
    pts = np.column_stack([radius * np.cos(theta), aspect * radius * np.sin(theta)])
    return periodic_spline(pts, 400)


def _fourier_grain(rng: np.random.Generator) -> np.ndarray:
    """Star-shaped r(t) = 1 + sum_k c_k cos(k t + p_k), k = 2..6, |c_k| ~ s / k, stretched to an aspect."""
    t = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    s = rng.uniform(0.0, 0.35)
    r = np.ones_like(t)
    for kk in range(2, 7):
        r += rng.normal(0.0, s / kk) * np.cos(kk * t + rng.uniform(0, 2 * np.pi))
    r = np.maximum(r, 0.15)
    aspect = rng.uniform(0.25, 1.0)
    return np.column_stack([r * np.cos(t), aspect * r * np.sin(t)])


def _rounded_polygon_grain(rng: np.random.Generator) -> np.ndarray:
    """A jittered 3-6-gon with rounded corners (morphological opening), stretched to an aspect:
    the low-roundness, faceted end of the GA library."""
    from shapely.geometry import Polygon

    n = int(rng.integers(3, 7))
    theta = 2 * np.pi * np.arange(n) / n + rng.normal(0.0, 0.1, n)
    radius = np.exp(rng.normal(0.0, 0.1, n))
    aspect = rng.uniform(0.3, 1.0)
    poly = Polygon(np.column_stack([radius * np.cos(theta), aspect * radius * np.sin(theta)]))
    inradius = 0.5 * aspect * np.cos(np.pi / n)
    rc = rng.uniform(0.05, 0.6) * inradius
    rounded = poly.buffer(-rc, quad_segs=16).buffer(rc, quad_segs=16)
    if rounded.is_empty or rounded.geom_type != "Polygon":
        return np.asarray(poly.exterior.coords)[:-1]
    return np.asarray(rounded.exterior.coords)[:-1]


def _ellipse_grain(rng: np.random.Generator) -> np.ndarray:
    t = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    return np.column_stack([np.cos(t), rng.uniform(0.2, 1.0) * np.sin(t)])


_MAKERS = {"spline": _spline_grain, "fourier": _fourier_grain, "rounded_polygon": _rounded_polygon_grain,
           "ellipse": _ellipse_grain}


def _acceptable(vertices: np.ndarray, min_neck: float = 0.2) -> bool:
    """A simple polygon without a bottleneck: points more than a quarter perimeter apart along the
    boundary are at least ``min_neck`` equivalent diameters apart (the GA's bottleneck rule, scaled)."""
    from shapely.geometry import Polygon

    if not Polygon(vertices).is_valid:
        return False
    g = Grain.from_polygon(vertices, n_nodes=64)
    nodes = g.nodes
    d = np.hypot(*(nodes[:, None, :] - nodes[None, :, :]).transpose(2, 0, 1))
    idx = np.arange(len(nodes))
    sep = np.abs(idx[:, None] - idx[None, :])
    sep = np.minimum(sep, len(nodes) - sep)
    far = sep > len(nodes) // 4
    return bool(d[far].min() >= min_neck * g.equivalent_diameter)


def synthetic_grains(n: int, seed: int = 0) -> list[Grain]:
    """``n`` random smooth grains (area-free: shape only), reproducible from ``seed``.

    A mix of the families in `SYNTHETIC_KINDS`: GA-like splines through 8 or 16 jittered points on
    an ellipse, Fourier star shapes, rounded polygons and plain ellipses, aspect ratios 0.2-1.
    Shapes that self-intersect or have a bottleneck are redrawn. Each grain's ``meta`` has its
    ``kind`` and ``index``.
    """
    if n < 0:
        raise UserError(f"number of synthetic grains must be >= 0, got {n}")
    rng = np.random.default_rng([int(seed), 0x5EED])
    out: list[Grain] = []
    while len(out) < n:
        kind = str(rng.choice(SYNTHETIC_KINDS, p=SYNTHETIC_WEIGHTS))
        verts = _MAKERS[kind](rng)
        try:
            if not _acceptable(verts):
                continue
            out.append(Grain.from_polygon(verts, meta={"kind": kind, "index": len(out), "seed": seed}))
        except ShapeError:
            continue
    return out


# =============================================================================== sources
def _library_grains(path: Path) -> list[Grain]:
    try:
        from warpgrain.clone.library import load_library, record_to_grain
    except ImportError as err:  # pragma: no cover - the clone package ships with warpgrain
        raise UserError(f"cannot read library {path}: warpgrain.clone.library unavailable ({err})") from err
    return [record_to_grain(r) for r in load_library(path)]


def _is_sqlite(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(16) == b"SQLite format 3\x00"


def source_images(source: str) -> tuple[np.ndarray, str]:
    """Images (N, 64, 64) uint8 in {0, 1} of one source string (see the module docstring), and a
    one-line description of it."""
    if source.startswith("synthetic"):
        parts = source.split(":")
        try:
            n = int(parts[1]) if len(parts) > 1 else 10_000
            seed = int(parts[2]) if len(parts) > 2 else 0
        except ValueError:
            raise UserError(f"bad data source {source!r}: use synthetic:N or synthetic:N:SEED") from None
        grains = synthetic_grains(n, seed)
        return grains_to_uint8(grains), f"synthetic:{n}:{seed}"
    path = Path(source)
    if not path.exists():
        raise UserError(f"data source not found: {source} (give synthetic:N, a library .sqlite file, "
                        "a directory of polygon CSVs, a polygon .csv or an images .npz)")
    if path.is_dir():
        libs = sorted(p for p in path.rglob("*.sqlite") if _is_sqlite(p))
        files = sorted(path.rglob("*.csv"))
        if not files and not libs:
            raise UserError(f"no *.csv polygon files or *.sqlite libraries under {path}")
        grains = [g for lib in libs for g in _library_grains(lib)]
        grains += [Grain.from_polygon(read_polygon_csv(str(f))) for f in files]
        return grains_to_uint8(grains), f"{len(grains)} grains under {path} ({len(libs)} libraries, " \
            f"{len(files)} polygon files)"
    if path.suffix == ".csv":
        return grains_to_uint8([Grain.from_polygon(read_polygon_csv(str(path)))]), str(path)
    if path.suffix == ".npz":
        with np.load(path) as z:
            if "images" not in z:
                raise UserError(f"{path} has no 'images' array")
            imgs = np.asarray(z["images"])
        if imgs.ndim != 3 or imgs.shape[1:] != (IMAGE_SIZE, IMAGE_SIZE):
            raise UserError(f"{path}: images must be (N, 64, 64), got {imgs.shape}")
        return (imgs >= 0.5).astype(np.uint8) if imgs.dtype != np.uint8 else imgs, str(path)
    if _is_sqlite(path):
        grains = _library_grains(path)
        if not grains:
            raise UserError(f"library {path} has no converged grains yet")
        return grains_to_uint8(grains), f"library {path} ({len(grains)} converged grains)"
    raise UserError(f"unknown data source {source}: not synthetic:N, a directory, .csv, .npz or a "
                    "SQLite library")


def grains_to_uint8(grains: Sequence[Grain]) -> np.ndarray:
    """Paper-style images of ``grains``: (N, 64, 64) uint8 in {0, 1}."""
    out = np.zeros((len(grains), IMAGE_SIZE, IMAGE_SIZE), dtype=np.uint8)
    for i, g in enumerate(grains):
        out[i] = grain_to_image(g) >= 0.5
    return out


def sources_key(sources: Sequence[str]) -> str:
    """Hash identifying a list of sources (file sources by path, size and mtime)."""
    parts = []
    for s in sources:
        p = Path(s)
        if s.startswith("synthetic") or not p.exists():
            parts.append(s)
            continue
        files = sorted(p.rglob("*")) if p.is_dir() else [p]
        for f in files:
            if f.is_file():
                st = f.stat()
                parts.append(f"{f.resolve()}|{st.st_size}|{st.st_mtime_ns}")
    return hashlib.sha256(json.dumps(parts).encode()).hexdigest()[:16]


def load_images(
    sources: Sequence[str], cache: str | os.PathLike | None = None, keep_cache: bool = False
) -> tuple[np.ndarray, list[str]]:
    """All images of ``sources`` in order: (N, 64, 64) uint8 in {0, 1}, and one description per
    source. With ``cache`` (an .npz path) the images are read from it when it was written for the
    same sources (same strings, and files unchanged since), and written to it (atomically)
    otherwise. ``keep_cache``: accept a cache written for the same source strings even if a file
    changed since (a resumed training run must see the images it started with, even while the
    library it reads is still growing)."""
    if not sources:
        raise UserError("no training data: give at least one --data source (e.g. synthetic:10000)")
    key = sources_key(sources)
    if cache is not None and Path(cache).exists():
        with np.load(cache, allow_pickle=False) as z:
            same_names = "sources" in z and [str(s) for s in z["sources"]] == [str(s) for s in sources]
            if str(z["key"]) == key or (keep_cache and same_names):
                bits = z["bits"]
                n = int(z["n"])
                flat = np.unpackbits(bits, count=n * IMAGE_SIZE * IMAGE_SIZE)
                imgs = flat.reshape(n, IMAGE_SIZE, IMAGE_SIZE)
                return imgs, [str(d) for d in z["descriptions"]]
    chunks, descriptions = [], []
    for s in sources:
        imgs, desc = source_images(s)
        chunks.append(imgs)
        descriptions.append(f"{desc}: {len(imgs)} images")
    images = np.concatenate(chunks, axis=0)
    if cache is not None:
        # to a file object: np.savez would append ".npz" to a path that lacks it
        with atomic_path(cache) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, key=key, n=len(images), bits=np.packbits(images.ravel()),
                                descriptions=np.array(descriptions),
                                sources=np.array([str(s) for s in sources]))
    return images, descriptions


def split_indices(n: int, held_out: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random (train, held-out) index split of ``n`` images; ``held_out`` is the held-out fraction
    (at least one image each when n >= 2). Returns two sorted int64 arrays."""
    if not 0.0 <= held_out < 1.0:
        raise UserError(f"held-out fraction must be in [0, 1), got {held_out}")
    perm = np.random.default_rng([int(seed), 0x5B1]).permutation(n)
    n_test = int(round(held_out * n))
    if held_out > 0 and n >= 2:
        n_test = min(max(n_test, 1), n - 1)
    return np.sort(perm[n_test:]), np.sort(perm[:n_test])
