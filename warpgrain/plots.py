"""The paper's figures, drawn from stored results (matplotlib, Agg backend, PNG files).

Each figure function takes plain data (arrays, records) and an output path, and returns the path.
Every figure is written by `warpgrain.paths.save_figure` (atomically, parent folders created).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

from warpgrain.paths import save_figure

matplotlib.use("Agg")

# =============================================================================== gallery (Fig. 3)
# (gallery plots go here)
def plot_gallery(
    records: Iterable[Any],
    out: str | Path,
    R_values: Sequence[float] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
    C_values: Sequence[float] = (0.7, 0.8, 0.9, 1.0),
    A_values: Sequence[float] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
) -> Path:
    """The paper's Fig. 3: one grain per (R, C, A) grid point.

    ``records``: objects with ``.target`` (R, C, A), ``.status`` ("converged" draws the grain;
    anything else leaves the box empty) and ``.boundary`` ((n, 2) array, area 1 m^2, local frame),
    e.g. `warpgrain.clone.library.load_library(path, include_failed=True)`. One panel per convexity,
    A as rows (1.0 on top) and R as columns; at each point the lowest-numbered converged realisation
    is drawn; all grains at one scale. Empty solid box: the GA failed there (a hole); dotted box:
    nothing was built for that point. Returns the PNG path.
    """
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import PatchCollection, PolyCollection
    from matplotlib.patches import Rectangle

    def index(v: float, axis: Sequence[float]) -> int | None:
        i = int(np.argmin([abs(v - a) for a in axis]))
        return i if abs(axis[i] - v) < 1e-6 else None

    tried: set[tuple[int, int, int]] = set()
    shown: dict[tuple[int, int, int], tuple[int, np.ndarray]] = {}
    for rec in records:
        key = (index(rec.target[0], R_values), index(rec.target[1], C_values), index(rec.target[2], A_values))
        if None in key:
            continue  # not a grid point (e.g. a training-set record)
        tried.add(key)  # type: ignore[arg-type]
        if rec.status == "converged" and rec.boundary is not None:
            real = int(getattr(rec, "realisation", 0))
            if key not in shown or real < shown[key][0]:  # type: ignore[index]
                shown[key] = (real, np.asarray(rec.boundary, dtype=float))  # type: ignore[index]
    extent = max((float(np.max(np.abs(b))) for _, b in shown.values()), default=1.0)
    s = 0.45 / extent  # the widest grain spans 90 % of a unit cell

    ncol = 2
    nrow = (len(C_values) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 5.4 * nrow), squeeze=False)
    for k, c in enumerate(C_values):
        ax = axes[k // ncol][k % ncol]
        boxes: dict[bool, list] = {True: [], False: []}
        grains = []
        for i in range(len(R_values)):
            for j in range(len(A_values)):
                key = (i, k, j)
                boxes[key in tried].append(Rectangle((i, j), 1, 1))
                if key in shown:
                    grains.append(shown[key][1] * s + np.array([i + 0.5, j + 0.5]))
        for was_tried, rects in boxes.items():
            ax.add_collection(PatchCollection(rects, facecolor="none", lw=0.6,
                                              edgecolor="0.35" if was_tried else "0.75",
                                              linestyle="-" if was_tried else ":"))
        ax.add_collection(PolyCollection(grains, facecolors="0.15", edgecolors="none"))
        ax.set_xlim(0, len(R_values))
        ax.set_ylim(0, len(A_values))
        ax.set_aspect("equal")
        ax.set_xticks(np.arange(len(R_values)) + 0.5, [f"{r:.1f}" for r in R_values], fontsize=8)
        ax.set_yticks(np.arange(len(A_values)) + 0.5, [f"{a:.1f}" for a in A_values], fontsize=8)
        ax.tick_params(length=0)
        for side in ax.spines.values():
            side.set_visible(False)
        ax.set_xlabel("roundness R")
        ax.set_ylabel("aspect ratio A")
        ax.set_title(f"convexity C = {c:.1f}")
    for k in range(len(C_values), nrow * ncol):
        axes[k // ncol][k % ncol].set_visible(False)
    n_holes = len(tried - set(shown))
    fig.suptitle(f"GA grains on the (R, C, A) grid: {len(shown)} filled, {n_holes} holes (empty boxes)")
    fig.tight_layout()
    return save_figure(fig, out, dpi=120)


# =============================================================================== latent grid (Fig. 1c)
# (latent-grid plots go here)
def plot_latent_grid(
    grid: Any,
    outlines: Sequence[Any],
    reasons: Sequence[str | None],
    out: str | Path,
    images: Any = None,
    title: str | None = None,
    colour_by: Sequence[float | None] | None = None,
    colour_label: str = "",
    labels: Sequence[str | None] | None = None,
) -> Path:
    """The paper's Fig. 1c: the grain decoded at each grid point of the latent plane S.

    ``grid`` (N, 2): the (z3, z4) of each point; ``outlines``: per point the decoded grain's
    boundary (V, 2) m in its local frame, or None for a broken decode; ``reasons``: per point None
    or the reason code of the broken decode ("pieces", "hole", ...). ``images`` (N, 64, 64),
    optional: the decoder's images; a broken point then shows the outline of what it decoded to
    (threshold 0.5) in red. All grains are drawn at one scale (the largest spans 90% of a grid
    step), so sizes compare. Broken points get a red x and their reason. ``colour_by`` (per point,
    None for broken ones) fills each valid grain by that value on one colour bar named
    ``colour_label`` (e.g. its convexity C); ``labels`` puts a short text under each grain (e.g.
    its aspect ratio). Returns the PNG path.
    """
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.patches import Polygon

    grid = np.asarray(grid, dtype=np.float64)
    n = len(grid)
    if not (len(outlines) == len(reasons) == n):
        raise ValueError(f"grid, outlines and reasons differ in length: {n}, {len(outlines)}, {len(reasons)}")
    z3s, z4s = np.unique(grid[:, 0]), np.unique(grid[:, 1])
    steps = [float(np.diff(a).min()) for a in (z3s, z4s) if len(a) > 1]
    step = min(steps, default=1.0)
    valid = [np.asarray(o, dtype=np.float64) for o in outlines if o is not None]
    extent = max((float(np.max(np.abs(v))) for v in valid), default=1.0)
    s = 0.45 * step / extent
    fig, ax = plt.subplots(figsize=(10 if colour_by is not None else 9, 9))
    cmap = norm = None
    if colour_by is not None:
        known = [float(c) for c in colour_by if c is not None]
        cmap = plt.get_cmap("viridis")
        norm = Normalize(min(known, default=0.0), max(known, default=1.0))
    n_bad = 0
    for k in range(n):
        x0, y0 = grid[k]
        if outlines[k] is not None:
            v = np.asarray(outlines[k], dtype=np.float64)
            fc: Any = "0.2"
            if cmap is not None and colour_by is not None and colour_by[k] is not None:
                fc = cmap(norm(float(colour_by[k])))
            ax.add_patch(Polygon(v * s + (x0, y0), closed=True, fc=fc, ec="0.1", lw=0.3))
            if labels is not None and labels[k]:
                ax.text(x0, y0 - 0.47 * step, labels[k], fontsize=5, ha="center", va="bottom", color="0.15")
            continue
        n_bad += 1
        if images is not None:
            img = np.asarray(images[k], dtype=np.float64)
            h, w = img.shape
            # Pixel centres at the 0.045 m scale are not needed here: draw the image's 0.5 contour
            # at the grid's drawing scale, a 62 px grain spanning about the same as a valid one.
            px = s * extent / 31.0
            xs = x0 + (np.arange(w) + 0.5 - w / 2) * px
            ys = y0 + (h / 2 - (np.arange(h) + 0.5)) * px
            if img.max() >= 0.5 > img.min():
                ax.contour(xs, ys, img, levels=[0.5], colors="tab:red", linewidths=0.6)
        ax.plot(x0, y0, "x", color="red", ms=9, mew=1.8)
        ax.text(x0, y0 - 0.42 * step, str(reasons[k] or "broken"), color="red", fontsize=6,
                ha="center", va="bottom")
    pad = 0.6 * step
    ax.set_xlim(grid[:, 0].min() - pad, grid[:, 0].max() + pad)
    ax.set_ylim(grid[:, 1].min() - pad, grid[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.set_xticks(z3s, [f"{v:g}" for v in z3s], fontsize=7)
    ax.set_yticks(z4s, [f"{v:g}" for v in z4s], fontsize=7)
    ax.set_xlabel(r"$z_{L,3}$")
    ax.set_ylabel(r"$z_{L,4}$")
    ax.set_title(title or f"decoded grains on S = (0, -4, z3, z4, 0, ..., 0): {n - n_bad}/{n} valid")
    if cmap is not None:
        fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.8, label=colour_label)
    fig.tight_layout()
    return save_figure(fig, out, dpi=130)


# =============================================================================== studies (Figs. 8, 9)
# (study plots go here)
def plot_rve_fluctuation(
    diameters: Sequence[float],
    curves: dict[int, Sequence[float]],
    out: str | Path,
    d_rve: float = 50.0,
    box_width: float | None = None,
    title: str = "",
    marks: dict[str, float] | None = None,
) -> Path:
    """The paper's Fig. 9b: |Zbar_i - Z_i| against RVE diameter D (m), one line per pour.

    ``diameters`` (k,) m; ``curves``: pour index -> fluctuation (k,) (NaN where undefined);
    ``d_rve``: the chosen RVE diameter, marked; ``box_width``: m, marked where the circle spans
    the box; ``marks``: more labelled diameters (m), e.g. where the circle reaches the floor.
    Marks beyond the last diameter are left out. Returns the PNG path.
    """
    import matplotlib.pyplot as plt
    import numpy as np

    d = np.asarray(diameters, dtype=float)
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=150)
    cmap = plt.get_cmap("tab10")
    for i, (k, fl) in enumerate(sorted(curves.items())):
        ax.plot(d, np.asarray(fl, dtype=float), lw=1.0, color=cmap(i % 10), label=f"pour {k}")
    ax.axvline(d_rve, color="tab:blue", ls="--", lw=1.0)
    ax.text(d_rve, 0.98, f" D = {d_rve:g} m (RVE)", transform=ax.get_xaxis_transform(), va="top", fontsize=8)
    extra = dict(marks or {})
    if box_width is not None:
        extra["box width"] = float(box_width)
    for j, (label, value) in enumerate(sorted(extra.items(), key=lambda kv: kv[1])):
        if value > d.max():
            continue
        ax.axvline(value, color="0.4", ls=":", lw=1.0)
        ax.text(value, 0.90 - 0.07 * j, f" {label}", transform=ax.get_xaxis_transform(), va="top", fontsize=7,
                color="0.3")
    ax.set_xlabel("RVE diameter D (m)")
    ax.set_ylabel(r"$|\overline{Z_i} - Z_i|$")
    ax.set_xlim(0, d.max())
    ax.set_ylim(bottom=0)
    if title:
        ax.set_title(title, fontsize=9)
    if len(curves) <= 10:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return save_figure(fig, out)


def plot_ellipses(
    aspects: Sequence[float],
    phi_mean: Sequence[float],
    phi_std: Sequence[float],
    out: str | Path,
    runs: Sequence[tuple[float, float]] = (),
    title: str = "",
    unsettled: Sequence[tuple[float, float]] = (),
) -> Path:
    """The paper's Fig. 8: packing fraction of frictionless ellipses against aspect ratio A.

    ``aspects``, ``phi_mean``, ``phi_std`` (k,): our means and standard deviations; ``runs``:
    (A, phi) of each pour, drawn as dots; ``unsettled``: (A, phi) of the pours among them that did
    not come to rest, circled in red and named in the legend and title (their phi is provisional).
    Beside them, the paper's reading as stated in its text
    (Appendix 6.1), not digitised data: phi oscillates about 0.88 for 0.5 <= A <= 1, falls below
    A = 0.5, and identical frictionless circles crystallise just under the hexagonal 0.9069.
    Returns the PNG path.
    """
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6.0, 4.2), dpi=150)
    hexphi = np.pi / (2 * np.sqrt(3))
    ax.axhline(hexphi, color="0.5", ls=":", lw=1.0)
    ax.text(0.31, hexphi + 0.002, "hexagonal disks 0.9069", fontsize=7, color="0.3")
    ax.plot([0.5, 1.0], [0.88, 0.88], color="tab:orange", lw=6, alpha=0.35, solid_capstyle="butt",
            label="paper: plateau about 0.88 (A >= 0.5)")
    ax.axvspan(0.25, 0.5, color="tab:orange", alpha=0.08, label="paper: phi declines below A = 0.5")
    ax.plot([1.0], [0.9], marker="v", color="tab:orange", ms=8, ls="none",
            label="paper: circles crystallise, phi slightly below 0.9")
    if runs:
        ra, rp = np.asarray(runs, dtype=float).T
        ax.plot(ra, rp, "o", ms=3, color="tab:blue", alpha=0.35, label="this work: each pour")
    if unsettled:
        ua, up = np.asarray(unsettled, dtype=float).T
        ax.plot(ua, up, "o", ms=8, mfc="none", mec="tab:red", mew=1.2,
                label=f"NOT at rest at t_max ({len(unsettled)} pours): provisional")
        warning = f"{len(unsettled)} pour(s) NOT at rest: their phi is provisional"
        title = f"{title}\n{warning}" if title else warning
    ax.errorbar(aspects, phi_mean, yerr=phi_std, fmt="s-", color="tab:blue", ms=5, capsize=3,
                label="this work: mean +/- std")
    ax.set_xlabel("aspect ratio A")
    ax.set_ylabel(r"packing fraction $\phi$")
    ax.set_xlim(0.25, 1.05)
    spread = np.asarray(phi_mean, dtype=float) - np.asarray(phi_std, dtype=float)
    lo = min(0.8, float(np.nanmin(spread)) - 0.01)
    ax.set_ylim(lo, 0.93)
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return save_figure(fig, out)


# =============================================================================== RCA maps (Fig. 5)
# (rca plots go here)
def plot_rca_maps(
    points: Iterable[dict],
    out: str | Path,
    C_values: Sequence[float] = (1.0, 0.9, 0.8, 0.7),
    R_values: Sequence[float] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
    A_values: Sequence[float] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
    title: str | None = None,
    annotate: bool = True,
    holes: Iterable[Sequence[float]] = (),
) -> Path:
    """The paper's Fig. 5a: mean phi (top row) and Z (bottom row) over (R, A), one column per C.

    ``points``: one dict per grid point with keys ``R``, ``C``, ``A`` (targets) and ``phi``,
    ``Z`` (repeat means), e.g. `warpgrain.sweep.rca.aggregate`; optional ``repeats``. Each cell is
    one grid point (R across, A up), blank (white) where there is no result. ``holes``: (R, C, A)
    targets where the GA found no grain, drawn as grey crosses so they differ from points the
    sweep did not cover. Colour scales are shared along a row so columns compare; ``annotate``
    writes each cell's value. Returns the PNG path (written atomically).
    """
    import matplotlib.pyplot as plt
    import numpy as np

    def index(v: float, axis: Sequence[float]) -> int | None:
        i = int(np.argmin([abs(v - a) for a in axis]))
        return i if abs(axis[i] - v) < 1e-6 else None

    maps = {q: np.full((len(C_values), len(A_values), len(R_values)), np.nan) for q in ("phi", "Z")}
    n_points = 0
    repeats: set[int] = set()
    for p in points:
        k, j, i = index(p["C"], C_values), index(p["A"], A_values), index(p["R"], R_values)
        if None in (k, j, i):
            continue  # off the drawn grid
        n_points += 1
        if "repeats" in p:
            repeats.add(int(p["repeats"]))
        for q in maps:
            maps[q][k, j, i] = float(p[q])
    hole_cells = []
    for h in holes:
        k, j, i = index(h[1], C_values), index(h[2], A_values), index(h[0], R_values)
        if None not in (k, j, i):
            hole_cells.append((k, float(h[0]), float(h[2])))
    labels = {"phi": r"packing fraction $\phi$", "Z": "coordination number Z"}
    dr = (R_values[-1] - R_values[0]) / max(len(R_values) - 1, 1)
    da = (A_values[-1] - A_values[0]) / max(len(A_values) - 1, 1)
    extent = (R_values[0] - dr / 2, R_values[-1] + dr / 2, A_values[0] - da / 2, A_values[-1] + da / 2)
    ncol = len(C_values)
    fig, axes = plt.subplots(2, ncol, figsize=(3.6 * ncol + 1.2, 7.4), squeeze=False, constrained_layout=True)
    for row, q in enumerate(("phi", "Z")):
        values = maps[q]
        finite = values[np.isfinite(values)]
        vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        if vmax - vmin < 1e-9:
            vmin, vmax = vmin - 0.5e-3, vmax + 0.5e-3
        cmap = plt.get_cmap("viridis").with_extremes(bad="white")
        im = None
        for k, c in enumerate(C_values):
            ax = axes[row][k]
            grid = np.ma.masked_invalid(values[k])
            im = ax.imshow(grid, origin="lower", extent=extent, cmap=cmap, vmin=vmin, vmax=vmax,
                           interpolation="nearest", aspect="equal")
            if annotate:
                for j, a in enumerate(A_values):
                    for i, r in enumerate(R_values):
                        v = values[k, j, i]
                        if np.isfinite(v):
                            light = (v - vmin) / (vmax - vmin) < 0.55
                            ax.text(r, a, f"{v:.3f}" if q == "phi" else f"{v:.2f}", ha="center",
                                    va="center", fontsize=5.5, color="white" if light else "black")
            for hk, hr, ha in hole_cells:
                if hk == k:
                    ax.plot(hr, ha, marker="x", color="0.55", ms=7, mew=1.2, ls="none")
            ax.set_xticks(R_values, [f"{r:.1f}" for r in R_values], fontsize=7)
            ax.set_yticks(A_values, [f"{a:.1f}" for a in A_values], fontsize=7)
            ax.set_xlabel("roundness R", fontsize=8)
            if k == 0:
                ax.set_ylabel("aspect ratio A", fontsize=8)
            ax.set_title(f"{'phi' if q == 'phi' else 'Z'}, C = {c:.1f}", fontsize=9)
        fig.colorbar(im, ax=list(axes[row]), shrink=0.9, label=labels[q])
    reps = ", ".join(str(r) for r in sorted(repeats)) if repeats else "?"
    blank = "grey x = GA found no grain, blank = not simulated" if hole_cells else "blank = no result"
    fig.suptitle(title or f"mean phi and Z over (R, A) per convexity C: {n_points} grid points, "
                 f"{reps} repeat(s) each; {blank}")
    return save_figure(fig, out, dpi=150)

# =============================================================================== latent maps (Fig. 7)
# (optimizer plots go here)
def plot_latent_maps(
    z3: Sequence[float],
    z4: Sequence[float],
    maps: dict[str, Any],
    out: str | Path,
    grains: dict[tuple[int, int], Any] | None = None,
    points: Any = None,
    title: str | None = None,
) -> Path:
    """The paper's Fig. 7: measured maps over the plane S, interpolated between grid points.

    ``z3`` (n3,) and ``z4`` (n4,): the grid axes; ``maps``: name -> (n4, n3) float array,
    ``values[j, i]`` at (z3[i], z4[j]), NaN where the decode failed, e.g. ``{"phi": ..., "Z": ...}``
    (one panel each, in order). ``grains``: (j, i) -> grain outline (V, 2) m; each panel gets
    insets of the grains at its maximum and minimum. ``points`` (m, 2): extra points to overlay
    (e.g. a search's evaluations, as white crosses). Black dots: grid points; red x: broken decodes.
    The colour map is a bicubic spline through the grid values. Returns the PNG path.
    """
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Polygon
    from scipy.interpolate import RectBivariateSpline

    from warpgrain.vae.subspace import fill_nan_nearest

    z3 = np.asarray(z3, dtype=np.float64)
    z4 = np.asarray(z4, dtype=np.float64)
    grains = grains or {}
    names = list(maps)
    fig, axes = plt.subplots(1, len(names), figsize=(6.2 * len(names), 5.4), squeeze=False)
    fine3 = np.linspace(z3[0], z3[-1], 200)
    fine4 = np.linspace(z4[0], z4[-1], 200)
    labels = {"phi": r"packing fraction $\phi$", "Z": "coordination number Z"}
    step = float(min(np.diff(z3).min(), np.diff(z4).min())) if len(z3) > 1 and len(z4) > 1 else 1.0
    for k, (ax, name) in enumerate(zip(axes[0], names, strict=True)):
        values = np.asarray(maps[name], dtype=np.float64)
        # Every decode broken: nothing to interpolate, a flat map under the red crosses.
        filled = fill_nan_nearest(values) if np.isfinite(values).any() else np.zeros_like(values)
        kx, ky = min(3, len(z3) - 1), min(3, len(z4) - 1)
        if kx >= 1 and ky >= 1:
            smooth = RectBivariateSpline(z4, z3, filled, kx=ky, ky=kx)(fine4, fine3)
        else:
            smooth = filled
        finite = values[np.isfinite(values)]
        vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        im = ax.imshow(
            smooth, origin="lower", extent=(z3[0], z3[-1], z4[0], z4[-1]), cmap="viridis",
            vmin=vmin, vmax=vmax, aspect="equal", interpolation="bilinear",
        )
        fig.colorbar(im, ax=ax, shrink=0.85, label=labels.get(name, name))
        g3, g4 = np.meshgrid(z3, z4)
        ok = np.isfinite(values)
        ax.plot(g3[ok], g4[ok], "k.", ms=3)
        if (~ok).any():
            ax.plot(g3[~ok], g4[~ok], "rx", ms=6, label="broken decode")
        if points is not None and len(points):
            p = np.asarray(points, dtype=np.float64)
            ax.plot(p[:, 0], p[:, 1], "w+", ms=7, mew=1.5, label="search")
        if finite.size:
            # A flat map has one extreme, not two: draw the max inset only.
            extremes = (("max", "white"), ("min", "0.6")) if vmax > vmin else (("max", "white"),)
            for which, color in extremes:
                flat = np.where(ok, values, -np.inf if which == "max" else np.inf)
                flat_index = int(np.argmax(flat) if which == "max" else np.argmin(flat))
                j, i = np.unravel_index(flat_index, values.shape)
                ax.plot(z3[i], z4[j], "o", mfc="none", mec=color, ms=12, mew=2)
                outline = grains.get((int(j), int(i)))
                if outline is None:
                    continue
                v = np.asarray(outline, dtype=np.float64)
                v = v - v.mean(axis=0)
                size = 2.2 * step
                # Put the inset inside the panel, on the side of the point away from the nearest edge.
                right = z3[i] < 0.5 * (z3[0] + z3[-1])
                up = z4[j] < 0.5 * (z4[0] + z4[-1])
                x0 = z3[i] + (0.5 * step if right else -0.5 * step - size)
                y0 = z4[j] + (0.5 * step if up else -0.5 * step - size)
                x0 = float(np.clip(x0, z3[0], z3[-1] - size))
                y0 = float(np.clip(y0, z4[0], z4[-1] - size))
                corner = (x0 if right else x0 + size, y0 if up else y0 + size)
                ax.plot([z3[i], corner[0]], [z4[j], corner[1]], "-", color=color, lw=1.0)
                inset = ax.inset_axes((x0, y0, size, size), transform=ax.transData)
                inset.set_facecolor((1.0, 1.0, 1.0, 0.75))
                inset.add_patch(Polygon(v, closed=True, fc="0.55", ec="k", lw=1.0))
                r = float(np.abs(v).max()) * 1.1
                inset.set_xlim(-r, r)
                inset.set_ylim(-r, r)
                inset.set_aspect("equal")
                inset.set_xticks([])
                inset.set_yticks([])
                for spine in inset.spines.values():
                    spine.set_edgecolor(color)
                    spine.set_linewidth(1.5)
                inset.set_title(f"{which} {values[j, i]:.4g}", fontsize=8, color="k", pad=2,
                                backgroundcolor=(1, 1, 1, 0.7))
        ax.set_xlabel(r"$z_{L,3}$")
        ax.set_ylabel(r"$z_{L,4}$")
        ax.set_title(f"({'abcdefgh'[k]}) {labels.get(name, name)}")
        if (~ok).any() or (points is not None and len(points)):
            ax.legend(loc="lower left", fontsize=7, framealpha=0.6)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out, dpi=130)
