"""Which VAE width to train: held-out IoU and time per epoch at widths 1/4, 1/2 and 1, same budget.

    python benchmarks/vae_width.py [--data data/vae_train/train.sqlite] [--images 1200]
                                   [--epochs 10] [--widths 0.25,0.5,1.0] [--work scratch/vae_width]
                                   [--out benchmarks/results/vae_width]

Every width trains on the same images (the first ``--images`` converged grains of ``--data``,
frozen into one .npz so a growing library cannot change them between widths), with the same split,
seed, batch size, learning-rate schedule and epoch budget (`warpgrain.vae.train.TrainConfig`
defaults otherwise, one torch thread). Reported per width: held-out IoU (mean, 5th percentile,
min) after the budget, parameters, and the CPU seconds (time.process_time) and wall seconds of an
epoch. The run is resumable: each width trains one epoch per call of `train` in its own run
directory under ``--work``, so a kill loses at most the epoch in flight; rerun the same command.

Writes OUT.json (every number, the machine, the code version, the load) and OUT.md (the table).
The budget is far below a full training (the point is the comparison at equal cost in epochs);
the shipped model's IoU comes from its own training summary (data/vae/vae.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed_vs_error import code_version, machine  # noqa: E402

from warpgrain.paths import write_json_atomic, write_text_atomic  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def frozen_images(data: str, n: int, path: Path) -> Path:
    """The first ``n`` images of ``data`` in one .npz (written once, then reused as is)."""
    if path.exists():
        return path
    from warpgrain.paths import atomic_path
    from warpgrain.vae.data import source_images

    images, desc = source_images(data)
    if len(images) < n:
        raise SystemExit(f"{data} has {len(images)} images, fewer than --images {n}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, images=images[:n], source=np.array(desc))
    return path


def train_width(width: float, images: Path, epochs: int, work: Path) -> dict:
    """Train (or resume) one width to ``epochs``, one epoch per call; CPU time per epoch measured."""
    from warpgrain.vae.train import TrainConfig, train

    run = work / f"w{width:g}"
    run.mkdir(parents=True, exist_ok=True)
    cpu_log = run / "epoch_cpu_s.json"
    cpu = json.loads(cpu_log.read_text()) if cpu_log.exists() else []
    config = TrainConfig(sources=[str(images)], width=width, epochs=epochs, threads=1, progress=False)
    summary: dict = {}
    while True:
        t0 = time.process_time()
        summary = train(config, run, max_epochs_this_call=1)
        spent = time.process_time() - t0
        done = int(summary["epochs_done"])
        if len(cpu) < done:
            cpu.append(spent)
            write_json_atomic(cpu_log, cpu)
        print(f"width {width:g}: epoch {done}/{epochs}, IoU {summary['held_out_iou_mean']:.4f}, "
              f"{spent:.0f} CPU-s", file=sys.stderr, flush=True)
        if summary.get("finished"):
            break
    history = json.loads((run / "history.json").read_text())
    return {
        "width": width,
        "n_parameters": summary["n_parameters"],
        "n_train": summary["n_train"],
        "n_held_out": summary["n_held_out"],
        "epochs": epochs,
        "held_out_iou_mean": summary["held_out_iou_mean"],
        "held_out_iou_p05": summary.get("held_out_iou_p05"),
        "held_out_iou_min": summary.get("held_out_iou_min"),
        "iou_by_epoch": [h["test_iou"] for h in history],
        "epoch_cpu_s": float(np.median(cpu)) if cpu else None,
        "epoch_wall_s": float(np.median([h["epoch_s"] for h in history])),
        "cpu_s_per_image_epoch": float(np.median(cpu)) / summary["n_train"] if cpu else None,
    }


def table(rows: list[dict], full_images: int, full_epochs: int) -> str:
    lines = [
        "| width | parameters | held-out IoU mean | p05 | min | CPU s / epoch | wall s / epoch | "
        f"CPU-h for {full_images:,} images x {full_epochs} epochs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        full_h = r["cpu_s_per_image_epoch"] * full_images * 0.9 * full_epochs / 3600
        lines.append(
            f"| {r['width']:g} | {r['n_parameters']:,} | {r['held_out_iou_mean']:.4f} | "
            f"{r['held_out_iou_p05']:.4f} | {r['held_out_iou_min']:.4f} | {r['epoch_cpu_s']:.0f} | "
            f"{r['epoch_wall_s']:.0f} | {full_h:.1f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT / "data" / "vae_train" / "train.sqlite"))
    ap.add_argument("--images", type=int, default=1200)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--widths", default="0.25,0.5,1.0")
    ap.add_argument("--work", default=str(ROOT / "scratch" / "vae_width"))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "vae_width"))
    args = ap.parse_args(argv)
    widths = [float(w) for w in args.widths.split(",")]
    work = Path(args.work)
    images = frozen_images(args.data, args.images, work / f"images_{args.images}.npz")
    rows = [train_width(w, images, args.epochs, work) for w in widths]
    result = {
        "benchmark": "vae_width",
        "data": args.data,
        "images": args.images,
        "epochs": args.epochs,
        "threads": 1,
        "machine": machine(),
        "device": "cpu",
        "code": code_version(),
        "load_average": list(os.getloadavg()),
        "command": "python benchmarks/vae_width.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "widths": rows,
    }
    out = Path(args.out)
    write_json_atomic(out.with_suffix(".json"), result)
    md = (
        f"# VAE width at equal budget\n\n`{result['command']}` at {result['code']} on {result['machine']} "
        f"({args.images} images of {Path(args.data).name}, 90/10 split, {args.epochs} epochs, one torch "
        f"thread, load {result['load_average'][0]:.1f}). Last column: the same CPU cost scaled to the "
        "paper's 10,000 images and 30 epochs (the `vae train` default).\n\n"
        + table(rows, 10_000, 30) + "\n"
    )
    write_text_atomic(out.with_suffix(".md"), md)
    print(md)
    return result


if __name__ == "__main__":
    main()
