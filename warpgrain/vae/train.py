"""Train the shape VAE: seeded, resumable, with a held-out split, a loss curve and a bundle at the end.

A run lives in one directory (``--out``):

- ``dataset.npz``   the images of the ``--data`` sources (cache, so a resumed run sees the same ones);
- ``checkpoint.pt`` written atomically after every epoch: weights, optimiser, history, settings.
  Rerunning the same command after a kill resumes from the last finished epoch; a resumed run gives
  the same weights as an uninterrupted one (the batch order, flips and reparameterisation noise of
  epoch e depend only on (seed, e)). Rerunning with a larger ``epochs`` continues training.
- ``history.json``, ``loss.png``  per-epoch train / held-out losses and held-out IoU;
- ``vae.pt``        when all epochs are done: the bundle (weights + PCA of the training-set means +
  meta with the settings, timings, held-out IoU and the S-grid validity count), what
  `warpgrain.vae.latent.load_pretrained` reads. ``export`` copies it elsewhere (``data/vae/vae.pt``, with
  ``vae.json``, the summary, and ``vae_loss.png`` beside it).

Optimiser: Adam, cosine learning-rate decay to 5% over the epochs. Defaults (lr 2e-3, batch 32)
were chosen on this project's 2-core CPU box: with lr 1e-3 and batch 64 a few thousand steps leave
the VAE using only 2 latent directions (posterior collapse: blurry ellipses, and a plane S along
which nothing changes); twice the steps at twice the rate give 6 active directions and the paper's
variety of shapes in S within the same CPU time (see the issue report for the runs).
Augmentation (default on): each training image is flipped left-right and/or up-down with p = 0.5;
a flipped image is still a valid paper-style image (principal axis horizontal, centroid centred),
and the GA frame's choice between those four orientations is arbitrary anyway.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from warpgrain.errors import UserError
from warpgrain.paths import atomic_path, save_figure, write_text_atomic
from warpgrain.vae.data import load_images, split_indices
from warpgrain.vae.model import ShapeVAEModel, VAEConfig, n_parameters, vae_loss

CHECKPOINT = "checkpoint.pt"
BUNDLE = "vae.pt"
_RESUME_FREE = ("epochs", "threads", "progress")
"""Settings that may change between a run and its resumption."""


@dataclass
class TrainConfig:
    """Everything that defines a training run (stored in the checkpoint and the bundle)."""

    sources: list[str] = field(default_factory=lambda: ["synthetic:10000"])
    """Data sources (see `warpgrain.vae.data`), concatenated in order."""
    width: float = 0.25
    """Width multiplier of the network (1.0 = the paper's 19.6 M parameters; 0.25 = 1.2 M, what
    trains in ~20 min on 2 shared CPU cores)."""
    latent_dim: int = 20
    """d."""
    epochs: int = 30
    """Passes over the training split."""
    batch_size: int = 32
    """Images per optimiser step."""
    lr: float = 2e-3
    """Adam learning rate at the start (cosine decay to 5% of it at the end)."""
    beta: float = 1.0
    """Weight of the KL term (1 = the paper's eq. 5)."""
    kl_warmup: int = 0
    """Epochs over which the KL weight ramps linearly from 0 to ``beta`` (0 = none, the paper's loss
    from the start); a ramp keeps the encoder from settling early on a few latent directions."""
    held_out: float = 0.1
    """Fraction of the images kept out of training for evaluation."""
    seed: int = 0
    """Seeds the initial weights, the split, the batch order, the flips and the sampling noise."""
    flip_augment: bool = True
    """Random left-right / up-down flips of training images."""
    threads: int | None = None
    """torch threads; None = all cores (os.cpu_count())."""
    progress: bool = True
    """Show a tqdm progress bar."""

    def __post_init__(self) -> None:
        VAEConfig(latent_dim=self.latent_dim, width=self.width)  # validates both
        checks = [
            (self.epochs >= 1, f"epochs must be >= 1, got {self.epochs}"),
            (self.batch_size >= 1, f"batch size must be >= 1, got {self.batch_size}"),
            (math.isfinite(self.lr) and self.lr > 0, f"learning rate must be > 0, got {self.lr}"),
            (math.isfinite(self.beta) and self.beta >= 0, f"beta must be >= 0, got {self.beta}"),
            (self.kl_warmup >= 0, f"kl_warmup must be >= 0 epochs, got {self.kl_warmup}"),
            (0.0 < self.held_out < 1.0, f"held-out fraction must be in (0, 1), got {self.held_out}"),
            (self.threads is None or self.threads >= 1, f"threads must be >= 1, got {self.threads}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise UserError(msg)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict` (unknown keys ignored)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _atomic_torch_save(obj: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def _lr_at(config: TrainConfig, epoch: int) -> float:
    lo = 0.05 * config.lr
    return lo + 0.5 * (config.lr - lo) * (1.0 + math.cos(math.pi * epoch / config.epochs))


def _beta_at(config: TrainConfig, epoch: int, step: int, steps: int) -> float:
    """KL weight at ``step`` of ``epoch``: linear ramp over the first ``kl_warmup`` epochs."""
    if config.kl_warmup <= 0:
        return config.beta
    return config.beta * min(1.0, (epoch + (step + 1) / steps) / config.kl_warmup)


def _epoch_batches(config: TrainConfig, epoch: int, n_train: int) -> tuple[np.ndarray, np.ndarray]:
    """Batch order (n_train,) and flip codes (n_train,) in {0..3} of ``epoch``: functions of
    (seed, epoch) only, which is what makes a resumed run identical to an uninterrupted one."""
    rng = np.random.default_rng([int(config.seed), int(epoch), 0xE90C])
    order = rng.permutation(n_train)
    flips = rng.integers(0, 4, n_train) if config.flip_augment else np.zeros(n_train, dtype=np.int64)
    return order, flips


def _apply_flips(x: torch.Tensor, flips: np.ndarray) -> torch.Tensor:
    out = x.clone()
    lr = torch.as_tensor((flips & 1).astype(bool))
    ud = torch.as_tensor((flips & 2).astype(bool))
    out[lr] = out[lr].flip(-1)
    out[ud] = out[ud].flip(-2)
    return out


@torch.no_grad()
def evaluate(model: ShapeVAEModel, images: torch.Tensor, beta: float, batch: int = 256) -> dict[str, float]:
    """Mean per-image loss terms (z = mu) and reconstruction IoU of ``images`` (N, 1, 64, 64) float."""
    model.eval()
    tot = rec = kl = iou = 0.0
    for i in range(0, len(images), batch):
        x = images[i : i + batch]
        logits, mu, log_sigma = model(x)
        t, r, k = vae_loss(logits, x, mu, log_sigma, beta)
        b = len(x)
        tot, rec, kl = tot + float(t) * b, rec + float(r) * b, kl + float(k) * b
        a, p = x >= 0.5, logits >= 0.0  # sigmoid(logit) >= 0.5
        inter = (a & p).sum(dim=(1, 2, 3)).double()
        union = (a | p).sum(dim=(1, 2, 3)).double().clamp(min=1)
        iou += float((inter / union).sum())
    n = max(len(images), 1)
    return {"loss": tot / n, "recon": rec / n, "kl": kl / n, "iou": iou / n}


def plot_history(history: list[dict[str, float]], path: Path) -> Path:
    """Loss curve PNG: per-image train and held-out loss (log scale) and held-out IoU per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax.plot(ep, [h["train_loss"] for h in history], "o-", label="train loss (sampled z)")
    ax.plot(ep, [h["test_loss"] for h in history], "s-", label="held-out loss (z = mu)")
    ax.plot(ep, [h["test_recon"] for h in history], "--", label="held-out BCE")
    ax.plot(ep, [h["test_kl"] for h in history], ":", label="held-out KL")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss per image (nats)")
    ax.legend()
    ax2.plot(ep, [h["test_iou"] for h in history], "o-")
    ax2.axhline(0.9, color="grey", lw=0.8, ls="--")
    ax2.set_xlabel("epoch")
    ax2.set_ylabel("held-out reconstruction IoU")
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


def _check_resume(saved: dict[str, Any], config: TrainConfig, out: Path) -> None:
    diff = [k for k in saved if k not in _RESUME_FREE and saved.get(k) != config.to_dict().get(k)]
    if diff:
        listing = ", ".join(f"{k}: {saved[k]!r} -> {config.to_dict()[k]!r}" for k in diff)
        raise UserError(f"{out} holds a run with other settings ({listing}); rerun with the same "
                        "settings to resume, or give another --out")


def train(config: TrainConfig, out_dir: str | os.PathLike, export: str | os.PathLike | None = None,
          max_epochs_this_call: int | None = None) -> dict[str, Any]:
    """Train (or resume) a run in ``out_dir``; return its summary (also in the bundle's meta).

    ``export``: also copy the finished bundle there (e.g. ``data/vae/vae.pt``).
    ``max_epochs_this_call``: stop after that many new epochs (a test hook for kill-and-resume);
    the summary then has ``"finished": False``.
    """
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    threads = config.threads or os.cpu_count() or 1
    torch.set_num_threads(threads)

    t_data = time.perf_counter()
    ckpt_path = out / CHECKPOINT
    images_u8, descriptions = load_images(config.sources, cache=out / "dataset.npz",
                                          keep_cache=ckpt_path.exists())
    data_s = time.perf_counter() - t_data
    if len(images_u8) < 2:
        raise UserError(f"need at least 2 training images, the sources give {len(images_u8)}")
    train_idx, test_idx = split_indices(len(images_u8), config.held_out, config.seed)
    x_all = torch.from_numpy(images_u8).unsqueeze(1)  # uint8, converted per batch
    x_test = x_all[torch.from_numpy(test_idx)].float()

    torch.manual_seed(config.seed)
    model = ShapeVAEModel(VAEConfig(latent_dim=config.latent_dim, width=config.width))
    # Start the output at the data's mean grey level (log-odds) instead of 0.5: Adam moves a bias by
    # ~lr per step, so from 0 the first few hundred steps would be spent just darkening the image.
    mean_px = float(np.clip(images_u8[train_idx].mean(), 1e-3, 1 - 1e-3))
    with torch.no_grad():
        model.decoder.deconv[-1].bias.fill_(math.log(mean_px / (1.0 - mean_px)))
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    history: list[dict[str, float]] = []
    start_epoch = 0
    train_s = 0.0
    if ckpt_path.exists():
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        saved = json.loads(ckpt["config"])
        _check_resume(saved, config, out)
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        history = json.loads(ckpt["history"])
        start_epoch = int(ckpt["epoch"])
        train_s = float(ckpt["train_s"])

    bundle_path = out / BUNDLE
    if start_epoch >= config.epochs and bundle_path.exists():
        summary = json.loads((out / "summary.json").read_text())
        if export is not None:
            _copy_bundle(bundle_path, Path(export))
        return summary

    n_train = len(train_idx)
    steps = math.ceil(n_train / config.batch_size)
    end_epoch = config.epochs
    if max_epochs_this_call is not None:
        end_epoch = min(end_epoch, start_epoch + max_epochs_this_call)
    bar = tqdm(total=(end_epoch - start_epoch) * steps, disable=not config.progress, unit="batch",
               desc="vae train", mininterval=2.0, dynamic_ncols=True)
    for epoch in range(start_epoch, end_epoch):
        t0 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = _lr_at(config, epoch)
        order, flips = _epoch_batches(config, epoch, n_train)
        gen = torch.Generator().manual_seed(int(config.seed) * 1_000_003 + epoch)
        model.train()
        run_loss = 0.0
        for s in range(steps):
            sel = order[s * config.batch_size : (s + 1) * config.batch_size]
            x = x_all[torch.from_numpy(train_idx[sel])].float()
            x = _apply_flips(x, flips[sel])
            logits, mu, log_sigma = model(x, generator=gen)
            loss, _, _ = vae_loss(logits, x, mu, log_sigma, _beta_at(config, epoch, s, steps))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            run_loss += loss.item() * len(sel)
            bar.update(1)
            seen = min((s + 1) * config.batch_size, n_train)
            bar.set_postfix(epoch=epoch + 1, loss=f"{run_loss / seen:.1f}", refresh=False)
        ev = evaluate(model, x_test, config.beta)
        epoch_s = time.perf_counter() - t0
        train_s += epoch_s
        history.append({"epoch": epoch + 1, "train_loss": run_loss / n_train, "test_loss": ev["loss"],
                        "beta": _beta_at(config, epoch, steps - 1, steps),
                        "test_recon": ev["recon"], "test_kl": ev["kl"], "test_iou": ev["iou"],
                        "lr": _lr_at(config, epoch), "epoch_s": epoch_s})
        _atomic_torch_save({"model": model.state_dict(), "optimizer": opt.state_dict(), "epoch": epoch + 1,
                            "history": json.dumps(history), "config": json.dumps(config.to_dict()),
                            "train_s": train_s}, ckpt_path)
        write_text_atomic(out / "history.json", json.dumps(history, indent=1))
        plot_history(history, out / "loss.png")
        bar.write(f"epoch {epoch + 1}/{config.epochs}: train {history[-1]['train_loss']:.1f}, held-out "
                  f"{ev['loss']:.1f} (BCE {ev['recon']:.1f}, KL {ev['kl']:.1f}), IoU {ev['iou']:.4f}, "
                  f"{epoch_s:.0f} s", file=sys.stderr)  # stdout carries the JSON summary only
    bar.close()

    finished = end_epoch >= config.epochs
    summary: dict[str, Any] = {
        "finished": finished, "epochs_done": end_epoch, "n_images": len(images_u8), "n_train": n_train,
        "n_held_out": len(test_idx), "sources": descriptions, "n_parameters": n_parameters(model),
        "threads": threads, "train_s": train_s, "data_s": data_s,
        "held_out_iou_mean": history[-1]["test_iou"] if history else None,
        "config": config.to_dict(),
    }
    if not finished:
        return summary
    summary.update(finish(model, images_u8[train_idx], images_u8[test_idx], config, summary, bundle_path))
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=1))
    if export is not None:
        _copy_bundle(bundle_path, Path(export))
    return summary


USABLE_IOU = 0.9
"""Held-out mean IoU below which a trained model is reported as not usable (issue 15 asks >= 0.95
of the shipped model; below 0.9 decoded grains lose their corners and necks)."""
USABLE_S_GRID = 0.5
"""Fraction of the 121 S-grid decodes that must be valid grains for the search plane to be usable."""


def verdict(iou_mean: float, s_grid_valid: int, s_grid_total: int) -> tuple[bool, str]:
    """Is a trained model fit for the search over the plane S? (usable, one line saying why)."""
    numbers = f"held-out IoU {iou_mean:.3f}, {s_grid_valid}/{s_grid_total} S-grid decodes valid"
    problems = []
    if not iou_mean >= USABLE_IOU:
        problems.append(f"held-out IoU {iou_mean:.3f} < {USABLE_IOU}")
    if s_grid_valid < USABLE_S_GRID * s_grid_total:
        problems.append(f"only {s_grid_valid}/{s_grid_total} S-grid decodes are valid grains "
                        f"(< {USABLE_S_GRID:.0%})")
    if not problems:
        return True, f"usable: {numbers}"
    return False, ("not usable for the search: " + "; ".join(problems)
                   + ". Train longer (--epochs), on more grains (--data) or wider (--width)")


def finish(model: ShapeVAEModel, train_images: np.ndarray, test_images: np.ndarray, config: TrainConfig,
           summary: dict[str, Any], bundle_path: Path) -> dict[str, Any]:
    """Fit the latent PCA on the training-set means, measure held-out IoU (z = mu), held-out and
    S-grid decode validity, and write the bundle. Returns the numbers added to the summary."""
    from warpgrain.vae.latent import ShapeVAE, encode_mu, fit_pca, reconstruction_iou, s_grid, s_grid_points

    model.eval()
    pca = fit_pca(encode_mu(model, train_images.astype(np.float32)), seed=config.seed)
    iou = reconstruction_iou(model, test_images.astype(np.float32))
    vae = ShapeVAE(model, pca, {})
    grid = vae.decode_many(s_grid_points(latent_dim=config.latent_dim))
    held = vae.decode_many(vae.encode_images(test_images[:500].astype(np.float32)))
    extra = {
        "held_out_iou_mean": float(iou.mean()),
        "held_out_iou_min": float(iou.min()),
        "held_out_iou_p05": float(np.quantile(iou, 0.05)),
        "held_out_decode_valid": f"{sum(d.valid for d in held)}/{len(held)}",
        "s_grid_valid": int(sum(d.valid for d in grid)),
        "s_grid_total": len(grid),
        "s_grid_broken": {f"{a:+.1f},{b:+.1f}": d.reason for (a, b), d in zip(s_grid(), grid, strict=True)
                          if not d.valid},
    }
    extra["usable"], extra["verdict"] = verdict(extra["held_out_iou_mean"], extra["s_grid_valid"],
                                                extra["s_grid_total"])
    vae.meta = {**summary, **extra}
    vae.save(bundle_path)
    return extra


def _copy_bundle(src: Path, dst: Path) -> None:
    """Copy the bundle ``src`` to ``dst`` and, beside it, the run's summary (``<stem>.json``) and
    loss curve (``<stem>_loss.png``), each atomically."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    pairs = [(src, dst), (src.parent / "summary.json", dst.with_suffix(".json")),
             (src.parent / "loss.png", dst.with_name(f"{dst.stem}_loss.png"))]
    for a, b in pairs:
        if a.exists():
            with atomic_path(b) as tmp:
                shutil.copyfile(a, tmp)
