"""Shape VAE (warpgrain.vae): architecture, loss, data, seeded resumable training, PCA, decoding, S grid.

Everything here trains tiny networks on a few synthetic grains; the shipped weights are tested in
test_vae_shipped.py.
"""

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from warpgrain.errors import UserError
from warpgrain.shape.grain import Grain, write_polygon_csv
from warpgrain.shape.raster import BrokenImageError, grain_to_image
from warpgrain.vae.data import load_images, source_images, split_indices, synthetic_grains
from warpgrain.vae.latent import (
    LatentPCA,
    ShapeVAE,
    fit_pca,
    load_pretrained,
    reconstruction_iou,
    s_grid,
    s_grid_points,
    subspace_point,
)
from warpgrain.vae.model import ShapeVAEModel, VAEConfig, layer_output_shapes, n_parameters, vae_loss
from warpgrain.vae.train import TrainConfig, train


# =============================================================================== architecture
def test_layer_shapes_match_tables_1_and_2():
    model = ShapeVAEModel(VAEConfig())  # the paper's full width
    shapes = layer_output_shapes(model)
    assert shapes["encoder"] == [
        (64, 33, 33), (128, 17, 17), (256, 9, 9), (512, 5, 5), (1024, 3, 3),  # Conv k4 s2 p2 + ReLU
        (1024, 1, 1),  # average pool
        (2048,),  # linear
        (20,), (20,),  # mu, log sigma
    ]
    assert shapes["decoder"] == [
        (1024,),  # linear d -> 1024, viewed as (1024, 1, 1)
        (512, 3, 3), (256, 7, 7), (128, 15, 15), (64, 31, 31),  # ConvTranspose k3 s2 + ReLU
        (1, 64, 64),  # ConvTranspose k4 s2, sigmoid
    ]
    assert n_parameters(model) == 19_615_657  # REFERENCE.md: 19.6 M
    convs = [m for m in model.encoder.features if isinstance(m, torch.nn.Conv2d)]
    assert all(c.kernel_size == (4, 4) and c.stride == (2, 2) and c.padding == (2, 2) for c in convs)
    deconvs = [m for m in model.decoder.deconv if isinstance(m, torch.nn.ConvTranspose2d)]
    assert [d.kernel_size for d in deconvs] == [(3, 3)] * 4 + [(4, 4)]
    assert all(d.stride == (2, 2) and d.padding == (0, 0) for d in deconvs)


def test_width_multiplier_scales_channels_not_spatial_sizes():
    shapes = layer_output_shapes(ShapeVAEModel(VAEConfig(width=0.25, latent_dim=8)))
    assert [s[0] for s in shapes["encoder"]] == [16, 32, 64, 128, 256, 256, 512, 8, 8]
    assert [s[1:] for s in shapes["encoder"][:5]] == [(33, 33), (17, 17), (9, 9), (5, 5), (3, 3)]
    assert shapes["decoder"][-1] == (1, 64, 64)
    with pytest.raises(UserError, match="width"):
        VAEConfig(width=0.0)


def test_loss_is_bce_plus_beta_kl():
    torch.manual_seed(0)
    model = ShapeVAEModel(VAEConfig(width=0.125))
    x = torch.from_numpy(np.stack([grain_to_image(g) for g in synthetic_grains(4, seed=1)])).unsqueeze(1)
    logits, mu, log_sigma = model(x)
    assert logits.shape == (4, 1, 64, 64) and mu.shape == log_sigma.shape == (4, 20)
    total, recon, kl = vae_loss(logits, x, mu, log_sigma, beta=0.5)
    assert torch.isfinite(total) and recon > 0 and kl >= 0
    p = torch.sigmoid(logits)
    manual = -(x * torch.log(p) + (1 - x) * torch.log(1 - p)).sum() / 4
    assert recon.item() == pytest.approx(manual.item(), rel=1e-4)
    kl_manual = 0.5 * (mu**2 + torch.exp(log_sigma) ** 2 - 1 - torch.log(torch.exp(log_sigma) ** 2)).sum() / 4
    assert kl.item() == pytest.approx(kl_manual.item(), rel=1e-4, abs=1e-6)
    assert total.item() == pytest.approx(recon.item() + 0.5 * kl.item(), rel=1e-6)
    zero = torch.zeros(3, 20)
    assert vae_loss(logits[:3], x[:3], zero, zero)[2].item() == 0.0  # KL(N(0,1) || N(0,1)) = 0
    model.eval()  # eval: z = mu, deterministic
    assert torch.equal(model(x)[0], model(x)[0])


# =============================================================================== data
def test_synthetic_grains_reproducible_and_paper_images():
    a, b = synthetic_grains(12, seed=3), synthetic_grains(12, seed=3)
    assert all(np.array_equal(g.vertices, h.vertices) for g, h in zip(a, b, strict=True))
    assert not np.array_equal(a[0].vertices, synthetic_grains(1, seed=4)[0].vertices)
    imgs, desc = source_images("synthetic:12:3")
    assert imgs.shape == (12, 64, 64) and imgs.dtype == np.uint8 and set(np.unique(imgs)) == {0, 1}
    assert desc == "synthetic:12:3"
    assert imgs[:, 0].sum() == imgs[:, -1].sum() == imgs[:, :, 0].sum() == imgs[:, :, -1].sum() == 0
    assert np.array_equal(imgs[5], grain_to_image(a[5]))


def test_sources_and_cache(tmp_path):
    t = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    d = tmp_path / "polys"
    d.mkdir()
    for k, asp in enumerate([0.4, 0.7, 1.0]):
        write_polygon_csv(str(d / f"g{k}.csv"), np.column_stack([np.cos(t), asp * np.sin(t)]))
    cache = tmp_path / "cache.npz"
    imgs, desc = load_images([str(d), "synthetic:5:1"], cache=cache)
    assert imgs.shape == (8, 64, 64) and len(desc) == 2 and cache.exists()
    again, _ = load_images([str(d), "synthetic:5:1"], cache=cache)
    assert np.array_equal(imgs, again)
    # A source file changes (a library still growing): rebuilt, unless a resumed run keeps its images.
    write_polygon_csv(str(d / "g3.csv"), np.column_stack([np.cos(t), 0.2 * np.sin(t)]))
    assert len(load_images([str(d), "synthetic:5:1"], cache=cache, keep_cache=True)[0]) == 8
    assert len(load_images([str(d), "synthetic:5:1"], cache=cache)[0]) == 9
    other, _ = load_images(["synthetic:5:1"], cache=cache, keep_cache=True)  # other sources: rebuilt
    assert np.array_equal(other, imgs[3:])
    np.savez(tmp_path / "imgs.npz", images=imgs[:2].astype(np.float32))
    assert np.array_equal(source_images(str(tmp_path / "imgs.npz"))[0], imgs[:2])
    with pytest.raises(UserError, match="not found"):
        load_images([str(tmp_path / "missing.sqlite")])
    with pytest.raises(UserError, match="synthetic:N"):
        load_images(["synthetic:many"])


def test_split_is_disjoint_and_seeded():
    tr, te = split_indices(100, 0.1, seed=7)
    assert len(te) == 10 and len(tr) == 90 and not set(tr) & set(te)
    assert sorted(np.concatenate([tr, te])) == list(range(100))
    assert np.array_equal(te, split_indices(100, 0.1, seed=7)[1])
    assert not np.array_equal(te, split_indices(100, 0.1, seed=8)[1])


# =============================================================================== training
def tiny(**kw):
    base = dict(sources=["synthetic:96:2"], width=0.125, epochs=4, batch_size=16, lr=5e-3, held_out=1 / 6,
                seed=5, progress=False, threads=1)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny finished run (4 epochs, 80 training images), shared by the tests below."""
    out = tmp_path_factory.mktemp("vae") / "run"
    return out, train(tiny(), out)


def test_tiny_training_lowers_loss_and_writes_run(tiny_run):
    out, summary = tiny_run
    hist = json.loads((out / "history.json").read_text())
    assert len(hist) == 4
    assert all(np.isfinite(h["train_loss"]) and np.isfinite(h["test_loss"]) for h in hist)
    assert hist[-1]["train_loss"] < 0.9 * hist[0]["train_loss"]
    assert hist[-1]["test_loss"] < 0.9 * hist[0]["test_loss"]
    for f in ("checkpoint.pt", "loss.png", "vae.pt", "summary.json", "dataset.npz"):
        assert (out / f).exists(), f
    assert summary["finished"] and summary["n_held_out"] == 16 and summary["n_train"] == 80
    vae = load_pretrained(out / "vae.pt")
    # the S-grid count, decoded again from the saved model: valid decodes + the broken ones listed
    again = vae.decode_many(s_grid_points(latent_dim=vae.latent_dim))
    assert summary["s_grid_total"] == len(again) == 121
    assert summary["s_grid_valid"] == sum(d.valid for d in again)
    assert summary["s_grid_valid"] + len(summary["s_grid_broken"]) == 121
    assert vae.meta["config"]["width"] == 0.125 and vae.latent_dim == 20
    assert vae.meta["held_out_iou_mean"] == pytest.approx(summary["held_out_iou_mean"])
    # A finished run is not retrained: the same call returns the stored summary.
    assert train(tiny(), out)["train_s"] == summary["train_s"]


def test_resume_after_kill_equals_uninterrupted(tmp_path):
    cfg = tiny(sources=["synthetic:40:1"], epochs=2, held_out=0.2)
    train(cfg, tmp_path / "a")
    part = train(cfg, tmp_path / "b", max_epochs_this_call=1)  # "killed" after epoch 1
    assert not part["finished"] and not (tmp_path / "b" / "vae.pt").exists()
    train(cfg, tmp_path / "b")
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(UserError, match="other settings"):
        train(tiny(sources=["synthetic:40:1"], epochs=2, held_out=0.2, lr=1e-3), tmp_path / "b")


# =============================================================================== latent space
def test_pca_round_trip_and_whitening():
    rng = np.random.default_rng(0)
    mix = rng.normal(size=(20, 20)) * np.linspace(3.0, 0.01, 20)[:, None]
    z = rng.normal(size=(2000, 20)) @ mix + rng.normal(size=20)
    pca = fit_pca(z)
    zl = pca.to_latent(z)
    assert np.allclose(zl.mean(axis=0), 0.0, atol=1e-9)
    assert np.allclose(np.cov(zl, rowvar=False), np.eye(20), atol=1e-8)  # unit variance, uncorrelated
    assert np.all(np.diff(pca.scale) <= 0)  # components by decreasing variance
    assert np.allclose(pca.from_latent(zl), z, atol=1e-9)
    q = rng.normal(size=(7, 20)) * 4
    assert np.allclose(pca.to_latent(pca.from_latent(q)), q, atol=1e-9)
    again = LatentPCA.from_tensors(pca.to_tensors())
    assert np.array_equal(again.components, pca.components)
    from sklearn.decomposition import PCA

    ref = PCA(n_components=20, whiten=True, svd_solver="full").fit_transform(z)
    assert np.allclose(np.abs(ref), np.abs(zl), atol=1e-6)  # same map up to each axis' sign


def test_subspace_s_and_grid():
    p = subspace_point(1.6, -2.4)
    assert p.shape == (20,) and np.array_equal(p, [0, -4, 1.6, -2.4] + [0] * 16)
    g = s_grid()
    assert g.shape == (121, 2)
    vals = np.round(np.arange(-4, 4.01, 0.8), 10)
    assert np.allclose(np.unique(g[:, 0]), vals) and np.allclose(np.unique(g[:, 1]), vals)
    assert len({tuple(r) for r in np.round(g, 6)}) == 121
    pts = s_grid_points()
    assert pts.shape == (121, 20) and np.all(pts[:, 0] == 0) and np.all(pts[:, 1] == -4)
    assert np.all(pts[:, 4:] == 0) and np.allclose(pts[:, 2:4], g)


@pytest.fixture(scope="module")
def tiny_vae(tiny_run):
    return tiny_run[0] / "vae.pt"


def _disk(r, cx=32.0):
    s = np.arange(64) + 0.5
    u, v = np.meshgrid(s, s)
    return ((u - cx) ** 2 + (v - 32) ** 2 <= r * r).astype(np.float32)


def test_decode_path_rejects_broken_with_reason(tiny_vae):
    vae = load_pretrained(tiny_vae)
    two = np.maximum(_disk(9, 18), _disk(9, 46))
    ring = _disk(20) - _disk(8)
    fake = {0: two, 1: ring, 2: _disk(2), 3: _disk(20)}
    vae.decode_images = lambda z: np.stack([fake[int(k)] for k in np.atleast_2d(z)[:, 0]])  # rigged decoder
    res = vae.decode_many(np.array([[k] + [0.0] * 19 for k in range(4)]))
    assert [r.reason for r in res] == ["pieces", "hole", "too_small", None]
    assert [r.valid for r in res] == [False, False, False, True]
    assert "2 pieces" in res[0].message and "hole" in res[1].message
    with pytest.raises(BrokenImageError, match="broken grain: image breaks into 2 pieces") as e:
        vae.decode(np.array([0.0] * 20))
    assert e.value.reason == "pieces"
    g = res[3].grain
    assert isinstance(g, Grain) and g.area == pytest.approx(np.pi * (20 * 0.045) ** 2, rel=0.02)
    assert g.meta["source"] == "warpgrain.vae" and len(g.meta["z_L"]) == 20


def test_encode_decode_api(tiny_vae):
    vae = load_pretrained(tiny_vae)
    grains = synthetic_grains(3, seed=9)
    zl = vae.encode(grains)
    assert zl.shape == (3, 20) and np.all(np.isfinite(zl))
    # One grain alone encodes as in a batch (compared before whitening: directions of the latent
    # space the data barely uses have tiny scale, so whitening magnifies float round-off there).
    assert np.allclose(vae.pca.from_latent(vae.encode(grains[0])), vae.pca.from_latent(zl[:1]), atol=1e-4)
    imgs = vae.decode_images(zl)
    assert imgs.shape == (3, 64, 64) and imgs.min() > 0 and imgs.max() < 1
    iou = reconstruction_iou(vae.model, np.stack([grain_to_image(g) for g in grains]))
    assert iou.shape == (3,) and np.all((iou >= 0) & (iou <= 1))
    with pytest.raises(UserError, match="20 components"):
        vae.decode(np.zeros(5))
    with pytest.raises(UserError, match="NaN"):
        vae.decode(np.full(20, np.nan))
    other = ShapeVAE(vae.model, vae.pca, {"x": 1})
    p = other.save(tiny_vae.parent / "copy.pt")
    assert load_pretrained(p).meta == {"x": 1}
    with pytest.raises(UserError, match="not found"):
        load_pretrained(tiny_vae.parent / "nope.pt")


def test_cli_vae_commands(tiny_vae, tmp_path):
    from warpgrain.cli import app

    runner = CliRunner()
    png = tmp_path / "g.png"
    res = runner.invoke(app, ["plot", "latent-grid", "--weights", str(tiny_vae), "--out", str(png)])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "g.png").stat().st_size > 10_000
    poly = tmp_path / "g.csv"
    write_polygon_csv(str(poly), synthetic_grains(1, seed=2)[0].vertices)
    res = runner.invoke(app, ["vae", "encode", str(poly), "--weights", str(tiny_vae)])
    assert res.exit_code == 0, res.output
    assert len(json.loads(res.stdout)["z_L"]) == 20


def test_training_verdict_names_what_makes_a_model_unusable():
    from warpgrain.vae.train import verdict

    assert verdict(0.96, 121, 121)[0]
    ok, line = verdict(0.733, 0, 121)
    assert not ok and "0.733 < 0.9" in line and "0/121" in line and "--epochs" in line
    assert not verdict(0.97, 60, 121)[0] and verdict(0.97, 61, 121)[0]
    assert not verdict(float("nan"), 121, 121)[0]


def test_cli_vae_train_and_errors(tmp_path):
    from warpgrain.cli import app

    runner = CliRunner()
    out = tmp_path / "run"
    args = ["vae", "train", "--out", str(out), "--data", "synthetic:24:4", "--width", "0.125",
            "--epochs", "1", "--threads", "1", "--no-progress", "--export", str(tmp_path / "exported.pt")]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)  # stdout is the JSON summary alone (epoch lines on stderr)
    assert summary["finished"] and summary["n_images"] == 24 and summary["config"]["batch_size"] == 32
    # one epoch on 24 images cannot make a usable model, and the user is told so
    assert summary["usable"] is False and "not usable" in summary["verdict"]
    assert "warning: model not usable" in res.stderr and "epoch 1/1" in res.stderr
    assert (out / "loss.png").exists() and (tmp_path / "exported.pt").exists()
    assert json.loads((tmp_path / "exported.json").read_text())["n_images"] == 24
    assert (tmp_path / "exported_loss.png").exists()
    missing = str(tmp_path / "missing.pt")
    res = runner.invoke(app, ["vae", "decode", "--weights", missing, "--z3", "0", "--z4", "0"])
    assert res.exit_code != 0 and "VAE weights not found" in str(res.exception)
    res = runner.invoke(app, ["vae", "decode", "--weights", str(tmp_path / "exported.pt")])
    assert res.exit_code != 0 and "--z3" in str(res.exception)


def test_pca_sign_rule_gives_one_orientation_whatever_the_row_order():
    """Two fits of the same codes in different orders (and of the codes with every latent axis
    flipped, which flips each principal direction) give the same signed basis: the rule makes
    each direction's largest-magnitude entry positive, so a retrained model cannot flip S."""
    rng = np.random.default_rng(7)
    mix = rng.normal(size=(20, 20)) * np.linspace(3.0, 0.05, 20)[:, None]
    z = rng.normal(size=(1500, 20)) @ mix
    a = fit_pca(z)
    b = fit_pca(z[rng.permutation(len(z))])
    assert np.allclose(a.components, b.components, atol=1e-8)
    largest = a.components[np.arange(20), np.argmax(np.abs(a.components), axis=1)]
    assert np.all(largest > 0)
    # the codes reflected through their mean: sklearn's SVD may return either sign, the rule not
    c = fit_pca(2 * z.mean(axis=0) - z)
    assert np.allclose(c.components, a.components, atol=1e-8)
    assert np.allclose(c.to_latent(2 * z.mean(axis=0) - z[:5]), -a.to_latent(z[:5]), atol=1e-8)


def test_cli_vae_grid_writes_the_contract_and_describes_each_decode(tiny_vae, tmp_path):
    from warpgrain.cli import app
    from warpgrain.shape.descriptors import describe
    from warpgrain.vae.latent import load_vae

    out = tmp_path / "grid"
    res = CliRunner().invoke(app, ["vae", "grid", "--weights", str(tiny_vae), "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "grid.json").read_text())
    points = doc["points"]
    assert len(points) == 121 and (out / "latent_grid.png").stat().st_size > 10_000
    assert np.allclose([p["z"] for p in points], s_grid_points(), atol=0)
    vae = load_vae(tiny_vae)
    for k in (0, 60, 120):  # corners and centre, decoded and described independently
        p = points[k]
        dec = vae.decode_many(np.array([p["z"]]))[0]
        assert p["valid"] is dec.valid and p["reason"] == dec.reason
        if dec.valid:
            d = describe(dec.grain)
            assert all(abs(p[key] - d[key]) < 1e-12 for key in ("R", "C", "A", "area"))
        else:
            assert p["R"] is None and p["C"] is None
    valid = [p for p in points if p["valid"]]
    assert doc["ranges"]["n_valid"] == len(valid)
    if valid:
        cs = [p["C"] for p in valid]
        assert doc["ranges"]["C"]["range"] == pytest.approx(max(cs) - min(cs), abs=1e-15)
