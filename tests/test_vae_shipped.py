"""The shipped VAE (data/vae/vae.pt): it loads, decodes S to grains, and reconstructs unseen grains."""

import numpy as np
import pytest

from warpgrain.shape.grain import Grain
from warpgrain.shape.raster import GRAIN_PX, VAE_M_PER_PX, grain_to_image, image_iou
from warpgrain.vae.data import synthetic_grains
from warpgrain.vae.latent import DEFAULT_WEIGHTS, load_pretrained, s_grid_points, subspace_point


@pytest.fixture(scope="module")
def vae():
    assert DEFAULT_WEIGHTS.is_file(), f"shipped weights missing: {DEFAULT_WEIGHTS}"
    assert DEFAULT_WEIGHTS.stat().st_size < 50e6
    return load_pretrained()


def test_shipped_bundle_metadata(vae):
    m = vae.meta
    assert vae.latent_dim == 20
    assert m["finished"] and m["held_out_iou_mean"] >= 0.9
    assert m["s_grid_total"] == 121 and m["s_grid_valid"] >= 109  # >= 90 % of the grid
    assert m["config"]["width"] in (0.25, 0.5, 1.0)


def test_shipped_weights_decode_to_grains(vae):
    g = vae.decode(subspace_point(0.0, 0.0))
    assert isinstance(g, Grain)
    # Decoded at 0.045 m per pixel: the grain fits in 62 px, so its half-extent is at most ~31 px.
    assert 0.05 * (GRAIN_PX * VAE_M_PER_PX) ** 2 < g.area < (GRAIN_PX * VAE_M_PER_PX) ** 2
    assert g.bounding_radius < 0.5 * np.sqrt(2) * GRAIN_PX * VAE_M_PER_PX
    assert np.allclose(g.centroid, 0.0, atol=1e-9)
    res = vae.decode_many(s_grid_points())
    n_valid = sum(r.valid for r in res)
    assert n_valid >= 109, f"only {n_valid}/121 S-grid points decode to a valid grain"
    # Neighbouring grid points decode to similar, but not identical, grains: the plane is continuous.
    a, b = res[60].image, res[61].image  # (0, 0) and (0.8, 0)
    assert 0.6 < image_iou(a, b) < 0.999


def test_shipped_weights_reconstruct_unseen_grains(vae):
    grains = synthetic_grains(40, seed=2024)  # a seed not used in training
    images = np.stack([grain_to_image(g) for g in grains])
    back = vae.decode_images(vae.encode(grains))
    iou = np.array([image_iou(a, b) for a, b in zip(images, back, strict=True)])
    assert iou.mean() >= 0.85, f"mean IoU {iou.mean():.3f}"
    # Decoding the code of a decoded grain gives (nearly) the same grain back.
    g = vae.decode(subspace_point(1.6, -0.8))
    again = vae.decode(vae.encode(g)[0])
    assert image_iou(grain_to_image(g), grain_to_image(again)) > 0.85
