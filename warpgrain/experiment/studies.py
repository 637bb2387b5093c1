"""The paper's validation studies (Appendix 6.1-6.2), resumable, at a scale you choose.

* `study_rve` (Fig. 9): several pours of one shape; for RVE circles of diameter 1, 2, ... m the
  fluctuation |Zbar_i - Z_i| of the coordination number (`warpgrain.measure.rve`).
* `study_ellipses` (Fig. 8): frictionless ellipses of aspect ratio A = 1.0 ... 0.3 (area 6 m^2),
  phi against A, beside the paper's reading.

Each finished pour is written to ``OUT/runs/`` at once (atomically), with the settings it was run
with; rerunning the same command skips finished pours, so an interrupted study resumes. A folder
holding pours made with other settings is refused rather than mixed. The CSV and PNG are rebuilt
from everything in ``OUT/runs/`` at the end (and whenever the command is rerun).
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from warpgrain.errors import UserError
from warpgrain.experiment.run import check_t_max, run_pluviation
from warpgrain.experiment.scene import plan_scene
from warpgrain.measure.rve import rve_diameters, z_against_diameter, z_fluctuation
from warpgrain.paths import atomic_path, write_json_atomic
from warpgrain.shape.grain import Grain

PAPER_ELLIPSE_A = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3)
"""Aspect ratios of the paper's Fig. 8."""


def ellipse(aspect: float, area: float = 6.0, vertices: int = 200) -> Grain:
    """An ellipse of aspect ratio ``aspect`` = b / a and ``area`` m^2, as a ``vertices``-gon."""
    if not (0 < aspect <= 1):
        raise UserError(f"ellipse aspect ratio must be in (0, 1], got {aspect}")
    a = float(np.sqrt(area / (np.pi * aspect)))
    th = np.linspace(0.0, 2.0 * np.pi, vertices, endpoint=False)
    g = Grain.from_polygon(np.c_[a * np.cos(th), aspect * a * np.sin(th)], meta={"ellipse_A": aspect})
    return g.scaled_to_area(area)  # the polygon is a hair smaller than the ellipse


def _box(box: tuple[float, float] | None) -> Any:
    if box is None:
        return None
    from warpgrain.sim import Box

    return Box(float(box[0]), float(box[1]))


def _check_settings(out: Path, settings: dict[str, Any]) -> None:
    """Refuse to mix pours made with different settings in one study folder."""
    path = out / "study.json"
    if path.exists():
        old = json.loads(path.read_text()).get("settings", {})
        diff = {k: (old.get(k), v) for k, v in settings.items() if old.get(k) != v}
        if diff:
            detail = "; ".join(f"{k}: {a!r} there, {b!r} now" for k, (a, b) in diff.items())
            raise UserError(
                f"{out} holds a study with other settings ({detail}); use another --out or "
                "the same settings to resume"
            )
    write_json_atomic(path, {"settings": settings})


def _savez_atomic(path: Path, **arrays: np.ndarray) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)


def _write_csv_atomic(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r])


Log = Callable[[str], None]


# =============================================================================== Fig. 9
def study_rve(
    shapes: Sequence[Grain],
    out: str | os.PathLike,
    *,
    runs: int = 10,
    n: int = 900,
    preset: str = "paper",
    seed: int = 0,
    d_max: float = 80.0,
    step: float = 1.0,
    box: tuple[float, float] | None = None,
    t_max: float = 60.0,
    device: str = "cpu",
    progress: bool = False,
    shape_label: str = "",
    log: Log | None = None,
) -> dict[str, Any]:
    """Fig. 9: |Zbar_i - Z_i| against RVE diameter D_i = step, 2 step, ... d_max for ``runs`` pours.

    Writes OUT/runs/run_NN.npz (final positions, angles, contact pairs, types) and .json (the
    run's result), OUT/rve.csv (run, D_m, n_in_circle, Z, fluctuation) and OUT/rve.png. Pour k
    uses seed + k. Returns a summary dict (settings, files, the mean fluctuation for D >= 50 m).
    ``box`` None: sized for ``n`` (`warpgrain.experiment.scene`; the paper's 108 x 402 m at 900).
    """
    out = Path(out)
    if int(runs) < 1:
        raise UserError(f"--runs must be at least 1, got {runs}")
    # Every argument is checked before a folder is made or a grain poured.
    plan_scene(int(n), box)
    check_t_max(t_max)
    rve_diameters(d_max, step)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    settings = {
        "study": "rve",
        "n": int(n),
        "preset": preset,
        "seed": int(seed),
        "box": list(box) if box else None,
        "t_max": float(t_max),
        "shapes": shape_label or f"{len(shapes)} shape(s)",
        "shape_areas": [round(g.area, 6) for g in shapes],
    }
    _check_settings(out, settings)
    for k in range(int(runs)):
        stem = out / "runs" / f"run_{k:02d}"
        if stem.with_suffix(".npz").exists() and stem.with_suffix(".json").exists():
            continue
        if log:
            log(f"rve run {k + 1}/{runs} (seed {seed + k}) ...")
        res = run_pluviation(
            shapes, n, preset, seed + k, device, _box(box), progress=progress, t_max=t_max, keep_packing=True
        )
        pk = res.pop("packing")
        _savez_atomic(stem.with_suffix(".npz"), **pk)
        write_json_atomic(stem.with_suffix(".json"), {**res, "settings": settings})
        if log:
            log(
                f"  phi={res['phi']:.4f} Z={res['Z']:.3f} at_rest={res['at_rest']} "
                f"rve_inside={res['rve_inside']} wall={res['wall_s']:.0f}s"
            )
    return rve_outputs(out, d_max=d_max, step=step, runs=int(runs))


def rve_outputs(
    out: str | os.PathLike, d_max: float = 80.0, step: float = 1.0, runs: int | None = None
) -> dict:
    """Rebuild rve.csv and rve.png from the finished pours in OUT/runs (all, or the first ``runs``)."""
    from warpgrain.plots import plot_rve_fluctuation

    out = Path(out)
    diam = rve_diameters(d_max, step)
    files = sorted((out / "runs").glob("run_*.npz"))
    if runs is not None:
        files = files[:runs]
    rows, curves, meta, reach = [], {}, [], []
    for f in files:
        k = int(f.stem.split("_")[1])
        with np.load(f) as d:
            z, counts = z_against_diameter(d["positions"], d["pairs"], diam)
            pos = d["positions"]
        # Where the circle about the mean centroid first leaves the pile (floor or free surface).
        cy = float(pos[:, 1].mean())
        reach.append(2.0 * min(cy, float(pos[:, 1].max()) - cy))
        fl = z_fluctuation(z)
        curves[k] = fl
        rows += [
            [k, float(D), int(c), float(zz), float(ff)]
            for D, c, zz, ff in zip(diam, counts, z, fl, strict=True)
        ]
        meta.append(json.loads(f.with_suffix(".json").read_text()))
    if not files:
        raise UserError(f"no finished pours in {out / 'runs'}")
    _write_csv_atomic(out / "rve.csv", ["run", "D_m", "n_in_circle", "Z", "fluctuation"], rows)
    settings = meta[0].get("settings", {})
    box = meta[0].get("box")
    title = (
        f"{len(files)} pour(s) of {settings.get('n')} grains ({settings.get('shapes')}), "
        f"preset {settings.get('preset')}"
    )
    plot_rve_fluctuation(
        diam,
        curves,
        out / "rve.png",
        box_width=box[0] if box else None,
        title=title,
        marks={"circle reaches floor / free surface": float(np.mean(reach))},
    )
    stacked = np.vstack(list(curves.values()))
    settled = diam >= 50.0
    summary = {
        "runs": len(files),
        "settings": settings,
        "csv": str(out / "rve.csv"),
        "png": str(out / "rve.png"),
        "fluctuation_mean_D_ge_50": float(np.nanmean(stacked[:, settled])) if settled.any() else None,
        "fluctuation_mean_D_lt_20": float(np.nanmean(stacked[:, diam < 20.0])),
        "d_circle_leaves_pile_m": float(np.mean(reach)),
        "phi": [m["phi"] for m in meta],
        "Z": [m["Z"] for m in meta],
        "at_rest": [m["at_rest"] for m in meta],
        "wall_s": [m["wall_s"] for m in meta],
    }
    write_json_atomic(out / "summary.json", summary)
    return summary


# =============================================================================== Fig. 8
def study_ellipses(
    out: str | os.PathLike,
    *,
    aspects: Sequence[float] = PAPER_ELLIPSE_A,
    repeats: int = 5,
    n: int = 900,
    preset: str = "paper",
    seed: int = 0,
    box: tuple[float, float] | None = None,
    rve_diameter: float | None = None,
    t_max: float = 60.0,
    device: str = "cpu",
    progress: bool = False,
    log: Log | None = None,
) -> dict[str, Any]:
    """Fig. 8: frictionless (mu = 0) ellipses of area 6 m^2 for each aspect ratio, ``repeats``
    pours each (repeat i uses seed + i, the same seeds for every A). ``box`` and ``rve_diameter``
    None: sized for ``n`` (`warpgrain.experiment.scene`; the paper's 108 x 402 m and 50 m at 900).

    Writes OUT/runs/A0.70_r0.json ..., OUT/ellipses_runs.csv (one row per pour),
    OUT/ellipses.csv (A, phi_mean, phi_std, phi_clipped_mean, Z_mean, Z_std, n_runs, all_at_rest)
    and OUT/ellipses.png. Returns a summary dict.
    """
    out = Path(out)
    if int(repeats) < 1:
        raise UserError(f"--repeats must be at least 1, got {repeats}")
    aspects = [float(a) for a in aspects]
    for a in aspects:
        ellipse(a)  # validate before any long run
    scene = plan_scene(int(n), box, rve_diameter)
    check_t_max(t_max)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    settings = {
        "study": "ellipses",
        "n": int(n),
        "preset": preset,
        "mu": 0.0,
        "seed": int(seed),
        "box": list(box) if box else None,
        # The planned diameter (the sized one when none was given): 50.0 at 900 grains, as before.
        "rve_diameter": float(scene.rve_diameter),
        "t_max": float(t_max),
    }
    _check_settings(out, settings)
    from warpgrain.sim.presets import get_preset

    params = get_preset(preset).replace(mu=0.0)
    # Repeat-major order: an interrupted study has every A at least once before any A twice.
    for r in range(int(repeats)):
        for a in aspects:
            path = out / "runs" / f"A{a:.2f}_r{r}.json"
            if path.exists():
                continue
            if log:
                log(f"ellipse A={a:.2f} repeat {r + 1}/{repeats} (seed {seed + r}) ...")
            res = run_pluviation(
                ellipse(a),
                n,
                params,
                seed + r,
                device,
                _box(box),
                progress=progress,
                t_max=t_max,
                rve_diameter=rve_diameter,
            )
            res["preset"] = f"{preset}, mu=0"
            write_json_atomic(path, {**res, "A": a, "repeat": r, "settings": settings})
            if log:
                log(
                    f"  phi={res['phi']:.4f} (clipped {res['phi_clipped']:.4f}) Z={res['Z']:.3f} "
                    f"(geometric {res['Z_geometric']:.3f}) at_rest={res['at_rest']} "
                    f"rve_inside={res['rve_inside']} wall={res['wall_s']:.0f}s"
                )
    return ellipse_outputs(out)


def ellipse_outputs(out: str | os.PathLike) -> dict[str, Any]:
    """Rebuild ellipses_runs.csv, ellipses.csv and ellipses.png from the pours in OUT/runs."""
    from warpgrain.plots import plot_ellipses

    out = Path(out)
    runs = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("A*_r*.json"))]
    if not runs:
        raise UserError(f"no finished pours in {out / 'runs'}")
    keys = [
        "A",
        "repeat",
        "seed",
        "phi",
        "phi_clipped",
        "Z",
        "n_in_rve",
        "n_open",
        "at_rest",
        "p99_speed",
        "max_speed",
        "steps",
        "sim_time_s",
        "wall_s",
        # Added with the rattler / geometric-Z / RVE checks; empty for pours stored before them.
        "Z_no_rattlers",
        "Z_geometric",
        "rattlers",
        "rve_inside",
        "rve_sizing",
    ]
    _write_csv_atomic(out / "ellipses_runs.csv", keys, [[r.get(k, "") for k in keys] for r in runs])
    table = []
    for a in sorted({r["A"] for r in runs}, reverse=True):
        sel = [r for r in runs if r["A"] == a]
        phi = np.array([r["phi"] for r in sel])
        z = np.array([r["Z"] for r in sel])
        table.append(
            {
                "A": a,
                "phi_mean": float(phi.mean()),
                "phi_std": float(phi.std(ddof=1)) if len(sel) > 1 else 0.0,
                "phi_clipped_mean": float(np.mean([r["phi_clipped"] for r in sel])),
                "Z_mean": float(z.mean()),
                "Z_std": float(z.std(ddof=1)) if len(sel) > 1 else 0.0,
                "n_runs": len(sel),
                "all_at_rest": all(r["at_rest"] for r in sel),
                "p99_speed_max": float(max(r.get("p99_speed", float("nan")) for r in sel)),
            }
        )
    cols = list(table[0])
    _write_csv_atomic(out / "ellipses.csv", cols, [[t[c] for c in cols] for t in table])
    s = runs[0]["settings"]
    most = max(t["n_runs"] for t in table)
    box = s.get("box") or [108.0, 402.0]
    title = (
        f"frictionless ellipses: {s['n']} grains, box {box[0]:g} x {box[1]:g} m, "
        f"RVE D = {s.get('rve_diameter', 50):g} m,\n"
        f"preset {s['preset']}, t_max {s.get('t_max', 60):g} s, {most} pour(s) per A"
    )
    plot_ellipses(
        [t["A"] for t in table],
        [t["phi_mean"] for t in table],
        [t["phi_std"] for t in table],
        out / "ellipses.png",
        runs=[(r["A"], r["phi"]) for r in runs],
        title=title,
        unsettled=[(r["A"], r["phi"]) for r in runs if not r.get("at_rest", True)],
    )
    summary = {
        "settings": s,
        "table": table,
        "csv": str(out / "ellipses.csv"),
        "png": str(out / "ellipses.png"),
    }
    write_json_atomic(out / "summary.json", summary)
    return summary
