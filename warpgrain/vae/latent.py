"""The VAE's latent space as the paper uses it: PCA-whitened codes z_L, decode to grains, subspace S.

The encoder's posterior means mu of the training images are rotated and scaled by a PCA (paper
Sect. 2.2): ``z_L = ((mu - mean) @ components.T) / scale`` with ``scale = sqrt(explained
variance)``, so over the training set every component of z_L has zero mean and unit variance, and
the components come in order of decreasing variance of mu. Decoding goes back through the inverse
map, the decoder, and `warpgrain.shape.raster.image_to_grain` at 0.045 m per pixel (paper,
Table 3), which rejects broken decodes (several pieces, holes, too small) with the reason.

Only a few directions of a trained VAE carry information (``pca.scale`` falls by orders of
magnitude after the first handful); whitening divides by that scale, so the trailing components of
an *encoded* z_L are dominated by magnified float round-off, while *decoding* any z_L is well
conditioned (large trailing components move z only a little).

The paper's subspace S = {(0, -4, z3, z4, 0, ..., 0)} and its 11 x 11 grid are defined in
`warpgrain.vae.subspace` (numpy only); ``subspace_point``, ``s_grid`` and ``s_grid_points`` are
re-exported here so a caller that decodes S needs one import.

A trained model, its PCA and its training record travel together in one file (a "bundle",
``data/vae/vae.pt`` for the shipped one); :func:`load_pretrained` reads it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from warpgrain.errors import UserError
from warpgrain.paths import atomic_path
from warpgrain.shape.grain import Grain, ShapeError
from warpgrain.shape.raster import IMAGE_SIZE, VAE_M_PER_PX, grains_to_images, image_to_grain
from warpgrain.vae.model import ShapeVAEModel, VAEConfig
from warpgrain.vae.subspace import S_BOUND, S_STEP
from warpgrain.vae.subspace import s_grid as s_grid  # re-exported, as the two below
from warpgrain.vae.subspace import s_grid_points as s_grid_points
from warpgrain.vae.subspace import subspace_point as subspace_point

DEFAULT_WEIGHTS = Path(__file__).resolve().parents[2] / "data" / "vae" / "vae.pt"
"""The shipped bundle (trained weights + PCA), in the repository's ``data/vae/``."""
BUNDLE_FORMAT = "warpgrain-vae"
BUNDLE_VERSION = 1


# =============================================================================== PCA
_PCA_FIELDS = ("mean", "components", "scale")


@dataclass(frozen=True)
class LatentPCA:
    """PCA rotation + whitening of the latent means: z (.., d) <-> z_L (.., d)."""

    mean: np.ndarray
    """(d,) float64: mean of the training mu."""
    components: np.ndarray
    """(d, d) float64: principal directions as rows, by decreasing variance (orthonormal)."""
    scale: np.ndarray
    """(d,) float64: standard deviation of the training mu along each direction."""

    def to_latent(self, z: np.ndarray) -> np.ndarray:
        """Encoder means z (N, d) or (d,) -> whitened codes z_L of the same shape."""
        z = np.asarray(z, dtype=np.float64)
        return ((z - self.mean) @ self.components.T) / self.scale

    def from_latent(self, z_latent: np.ndarray) -> np.ndarray:
        """Whitened codes z_L (N, d) or (d,) -> decoder inputs z of the same shape."""
        zl = np.asarray(z_latent, dtype=np.float64)
        return (zl * self.scale) @ self.components + self.mean

    def to_tensors(self) -> dict[str, torch.Tensor]:
        """The three arrays as float64 tensors (for the bundle)."""
        return {k: torch.from_numpy(np.ascontiguousarray(getattr(self, k))) for k in _PCA_FIELDS}

    @classmethod
    def from_tensors(cls, d: dict[str, torch.Tensor]) -> LatentPCA:
        """Inverse of :meth:`to_tensors`."""
        return cls(**{k: d[k].detach().cpu().numpy().astype(np.float64) for k in _PCA_FIELDS})


def fit_pca(z: np.ndarray, seed: int = 0) -> LatentPCA:
    """Fit the rotation and whitening (scikit-learn PCA, all d components) to encoder means z (N, d).

    Directions with (numerically) zero variance get scale 1e-12 instead of 0 so the map stays finite.
    """
    from sklearn.decomposition import PCA

    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or z.shape[0] < z.shape[1] + 1:
        raise UserError(f"PCA needs more encoded grains than latent dimensions, got z of shape {z.shape}")
    pca = PCA(n_components=z.shape[1], whiten=True, svd_solver="full", random_state=seed).fit(z)
    # Fix each direction's sign (largest |entry| positive) so refits give the same basis.
    comps = pca.components_.copy()
    signs = np.sign(comps[np.arange(len(comps)), np.argmax(np.abs(comps), axis=1)])
    comps *= signs[:, None]
    scale = np.sqrt(np.maximum(pca.explained_variance_, 1e-24))
    return LatentPCA(mean=pca.mean_.copy(), components=comps, scale=scale)


# =============================================================================== batched network calls
def _as_tensor_images(images: np.ndarray) -> torch.Tensor:
    imgs = np.asarray(images, dtype=np.float32)
    if imgs.ndim == 2:
        imgs = imgs[None]
    if imgs.ndim != 3 or imgs.shape[1:] != (IMAGE_SIZE, IMAGE_SIZE):
        raise UserError(f"images must be (N, 64, 64), got {imgs.shape}")
    return torch.from_numpy(imgs).unsqueeze(1)


@torch.no_grad()
def encode_mu(model: ShapeVAEModel, images: np.ndarray, batch: int = 256) -> np.ndarray:
    """Posterior means of ``images`` (N, 64, 64) grey levels in [0, 1]: (N, d) float64."""
    model.eval()
    x = _as_tensor_images(images)
    out = [model.encoder(x[i : i + batch])[0] for i in range(0, len(x), batch)]
    return torch.cat(out).double().numpy() if out else np.zeros((0, model.config.latent_dim))


@torch.no_grad()
def decode_probs(model: ShapeVAEModel, z: np.ndarray, batch: int = 256) -> np.ndarray:
    """Decoded images of decoder inputs z (N, d): (N, 64, 64) float32 grey levels in (0, 1)."""
    model.eval()
    zt = torch.as_tensor(np.atleast_2d(np.asarray(z, dtype=np.float32)))
    out = [model.decoder.probs(zt[i : i + batch])[:, 0] for i in range(0, len(zt), batch)]
    return torch.cat(out).numpy() if out else np.zeros((0, IMAGE_SIZE, IMAGE_SIZE), np.float32)


def reconstruction_iou(model: ShapeVAEModel, images: np.ndarray, batch: int = 256) -> np.ndarray:
    """Per-image intersection over union of each image (N, 64, 64) and its reconstruction from mu,
    both thresholded at 0.5: (N,) float64."""
    imgs = np.asarray(images, dtype=np.float32)
    rec = decode_probs(model, encode_mu(model, imgs, batch), batch)
    a = imgs >= 0.5
    b = rec >= 0.5
    inter = np.count_nonzero(a & b, axis=(1, 2))
    union = np.count_nonzero(a | b, axis=(1, 2))
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


# =============================================================================== decoding to grains
@dataclass(frozen=True)
class Decoded:
    """Result of decoding one latent vector."""

    z_latent: np.ndarray
    """(d,) float64: the z_L decoded."""
    image: np.ndarray
    """(64, 64) float32: the decoder's image, grey levels in (0, 1)."""
    grain: Grain | None
    """The grain (local frame, 0.045 m/px scale by default), or None if the decode is broken."""
    reason: str | None
    """None when valid; else a `BrokenImageError` reason code ("pieces", "hole", ...)."""
    message: str | None
    """None when valid; else the error message in words."""

    @property
    def valid(self) -> bool:
        """True when the decode is one clean grain."""
        return self.grain is not None


class ShapeVAE:
    """A trained VAE with its latent PCA: grains <-> whitened latent codes z_L (d = 20)."""

    def __init__(self, model: ShapeVAEModel, pca: LatentPCA, meta: dict[str, Any] | None = None) -> None:
        self.model = model.eval()
        self.pca = pca
        self.meta = dict(meta or {})

    @property
    def latent_dim(self) -> int:
        """d."""
        return self.model.config.latent_dim

    # ------------------------------------------------------------------ encode
    def encode_images(self, images: np.ndarray) -> np.ndarray:
        """Paper-style images (N, 64, 64) (or one (64, 64)) in [0, 1] -> z_L (N, d) float64."""
        return self.pca.to_latent(encode_mu(self.model, images))

    def encode(self, grains: Grain | Sequence[Grain]) -> np.ndarray:
        """Grains -> z_L (N, d) float64 (one grain -> (1, d)); each grain is rasterised as the
        training images were (`grain_to_image`), so its size does not matter."""
        gs = [grains] if isinstance(grains, Grain) else list(grains)
        return self.encode_images(grains_to_images(gs))

    # ------------------------------------------------------------------ decode
    def _check_z(self, z_latent: np.ndarray) -> np.ndarray:
        zl = np.atleast_2d(np.asarray(z_latent, dtype=np.float64))
        if zl.ndim != 2 or zl.shape[1] != self.latent_dim:
            raise UserError(f"z_L must have {self.latent_dim} components, got shape {np.shape(z_latent)}")
        if not np.all(np.isfinite(zl)):
            raise UserError("z_L has NaN or infinite components")
        return zl

    def decode_images(self, z_latent: np.ndarray) -> np.ndarray:
        """z_L (N, d) or (d,) -> decoded images (N, 64, 64) float32 grey levels in (0, 1)."""
        return decode_probs(self.model, self.pca.from_latent(self._check_z(z_latent)))

    def decode_many(
        self, z_latent: np.ndarray, m_per_px: float = VAE_M_PER_PX, **raster: Any
    ) -> list[Decoded]:
        """Decode every row of z_L (N, d); broken decodes are reported, not raised. ``raster`` goes
        to `image_to_grain` (threshold, debris_px, hole_px, min_area_px, smooth_px, n_nodes, ...)."""
        zl = self._check_z(z_latent)
        images = self.decode_images(zl)
        out = []
        for z, img in zip(zl, images, strict=True):
            meta = {"source": "warpgrain.vae", "z_L": [float(v) for v in z]}
            try:
                g = image_to_grain(img, m_per_px=m_per_px, meta=meta, **raster)
                out.append(Decoded(z, img, g, None, None))
            except ShapeError as err:
                out.append(Decoded(z, img, None, getattr(err, "reason", "invalid"), str(err)))
        return out

    def decode(self, z_latent: np.ndarray, m_per_px: float = VAE_M_PER_PX, **raster: Any) -> Grain:
        """One z_L (d,) -> Grain at ``m_per_px`` metres per pixel (paper: 0.045).

        Raises `warpgrain.shape.raster.BrokenImageError` (a `ShapeError`) naming the reason when the
        decoded image is not one clean grain.
        """
        zl = self._check_z(z_latent)
        if len(zl) != 1:
            raise UserError(f"decode takes one z_L of {self.latent_dim} components, got {len(zl)}; "
                            "use decode_many for several")
        res = self.decode_many(zl, m_per_px, **raster)[0]
        if res.grain is None:
            from warpgrain.shape.raster import BrokenImageError

            raise BrokenImageError(str(res.reason), f"z_L decodes to a broken grain: {res.message}")
        return res.grain

    def save(self, path: str | os.PathLike) -> Path:
        """Write the bundle (weights, architecture, PCA, meta) to ``path`` atomically."""
        return save_bundle(path, self.model, self.pca, self.meta)


# =============================================================================== bundle files
def save_bundle(path: str | os.PathLike, model: ShapeVAEModel, pca: LatentPCA, meta: dict[str, Any]) -> Path:
    """Write model + PCA + meta (JSON-able dict) to ``path`` (a torch file), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    bundle = {
        "format": BUNDLE_FORMAT,
        "version": BUNDLE_VERSION,
        "config": model.config.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "pca": pca.to_tensors(),
        "meta": json.dumps(meta),
    }
    with atomic_path(path) as tmp:
        torch.save(bundle, tmp)
    return path


def load_pretrained(path: str | os.PathLike = DEFAULT_WEIGHTS) -> ShapeVAE:
    """Load a bundle written by `save_bundle` (default: the shipped ``data/vae/vae.pt``).

    Returns a `ShapeVAE` with ``.encode(grains) -> z_L`` and ``.decode(z_L) -> Grain``.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"VAE weights not found: {path} (train with `warpgrain vae train` or give --weights)")
    try:
        bundle = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # a truncated or foreign file: say so in one line
        raise UserError(f"cannot read VAE weights {path}: {err}") from err
    if not isinstance(bundle, dict) or bundle.get("format") != BUNDLE_FORMAT:
        raise UserError(f"{path} is not a warpgrain VAE bundle")
    model = ShapeVAEModel(VAEConfig(**bundle["config"]))
    model.load_state_dict({k: v.float() for k, v in bundle["state_dict"].items()})
    return ShapeVAE(model, LatentPCA.from_tensors(bundle["pca"]), json.loads(bundle["meta"]))


_LOADED: dict[tuple[str, int], ShapeVAE] = {}


def load_vae(path: str | os.PathLike | None = None) -> ShapeVAE:
    """`load_pretrained` (default: the shipped weights), once per process and version of the file
    (its path and modification time): the CLI's commands and the optimiser's workers, which
    decode many points, share this one loader."""
    resolved = Path(path) if path else Path(DEFAULT_WEIGHTS)
    try:
        key = (str(resolved.resolve()), resolved.stat().st_mtime_ns)
    except OSError:
        return load_pretrained(resolved)  # missing or unreadable: load_pretrained says so
    if key not in _LOADED:
        _LOADED[key] = load_pretrained(resolved)
    return _LOADED[key]


# =============================================================================== the plane S described
def describe_s_grid(
    vae: ShapeVAE, step: float = S_STEP, bound: float = S_BOUND
) -> tuple[list[dict[str, Any]], list[Decoded]]:
    """Decode every grid point of S and describe what it decodes to. Returns one JSON-ready dict
    per point in `s_grid` order, with ``z`` (latent_dim floats), ``z3``, ``z4``, ``valid``,
    ``reason`` (None or the broken decode's reason code) and, for a valid grain, ``R``, ``C``, ``A``
    and ``area`` (m^2, at the decoder's 0.045 m per pixel) from
    `warpgrain.shape.descriptors.describe` (None for a broken one): the contract of
    ``warpgrain vae grid`` (grid.json); and the decodes themselves (same order)."""
    from warpgrain.shape.descriptors import describe

    grid = s_grid(step, bound)
    decoded = vae.decode_many(s_grid_points(step, bound, vae.latent_dim))
    points = []
    for (z3, z4), d in zip(grid, decoded, strict=True):
        row: dict[str, Any] = {"z": [float(v) for v in d.z_latent], "z3": float(z3), "z4": float(z4),
                               "valid": bool(d.valid), "reason": d.reason,
                               "R": None, "C": None, "A": None, "area": None}
        if d.grain is not None:
            desc = describe(d.grain)
            row.update({k: float(desc[k]) for k in ("R", "C", "A", "area")})
        points.append(row)
    return points, decoded


def s_grid_ranges(points: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Variety of the plane: number of valid points and, over them, the min, max and range of R, C
    and A (None where no point is valid)."""
    valid = [p for p in points if p["valid"]]
    out: dict[str, Any] = {"n_points": len(points), "n_valid": len(valid)}
    for key in ("R", "C", "A"):
        vals = [p[key] for p in valid]
        out[key] = ({"min": min(vals), "max": max(vals), "range": max(vals) - min(vals)} if vals else None)
    return out
