"""Turning command-line inputs into grain shapes for a pluviation (shape files or a library point).

Size: every shape is scaled to ``area`` m^2 unless ``area`` is None. The default, 6 m^2, is the
paper's (R, C, A) grain (Table 3) and fits its gas state (6 m grid); the GA writes its grains in
its own units (area about 300), so unscaled they would not fit the grid. VAE grains are sized by
their image (0.045 m per pixel) and must keep their size: pass ``area=None`` (``--area 0`` on the
command line) for them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

from warpgrain.errors import UserError
from warpgrain.shape.grain import Grain
from warpgrain.shape.validity import read_outline

DEFAULT_AREA = 6.0
"""Grain area m^2 that shapes are scaled to by default (the paper's (R, C, A) simulations)."""


def parse_floats(text: str, n: int, what: str) -> tuple[float, ...]:
    """``"a,b,c"`` -> n finite floats, or a `UserError` naming ``what``."""
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise UserError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise UserError(f"{what} must be {n} comma-separated finite numbers, got {text!r}")
    return vals


def _check_area(area: float | None) -> float | None:
    if area is None or area == 0:
        return None
    if not (math.isfinite(area) and area > 0):
        raise UserError(f"--area must be a positive area in m^2 (or 0 to keep the file's size), got {area}")
    return float(area)


def shapes_from_files(paths: Sequence[str | os.PathLike], area: float | None = DEFAULT_AREA) -> list[Grain]:
    """One `Grain` per polygon file (CSV ``x,y`` per line), scaled to ``area`` m^2 (None: as is)."""
    area = _check_area(area)
    grains = []
    for p in paths:
        if not Path(p).is_file():
            raise UserError(f"shape file not found: {p} (give a polygon CSV with one x,y vertex per line)")
        g = Grain.from_polygon(read_outline(p), meta={"source": str(p)})
        grains.append(g.scaled_to_area(area) if area is not None else g)
    return grains


def shapes_from_library(
    path: str | os.PathLike, rca: tuple[float, float, float], area: float | None = DEFAULT_AREA
) -> list[Grain]:
    """Every converged realisation at grid point ``rca`` = (R, C, A) of a shape library, each
    scaled to ``area`` m^2 (the paper: 10 unique shapes per point, 90 grains of each)."""
    if not Path(path).is_file():
        raise UserError(f"library not found: {path} (build one with `warpgrain library build`)")
    try:
        from warpgrain.clone.library import load_library, record_to_grain
    except ImportError as err:  # pragma: no cover - the clone package ships with warpgrain
        raise UserError(f"the shape library reader is not available: {err}") from None
    area = _check_area(area)
    records = load_library(path)
    hits = [r for r in records if all(abs(a - b) < 1e-6 for a, b in zip(r.target, rca, strict=True))]
    if not hits:
        points = sorted({tuple(round(v, 3) for v in r.target) for r in records})
        sample = ", ".join(",".join(f"{v:g}" for v in p) for p in points[:5])
        raise UserError(
            f"no converged grain at R,C,A = {','.join(f'{v:g}' for v in rca)} in {path} "
            f"({len(points)} points hold grains{', e.g. ' + sample if sample else ''})"
        )
    return [record_to_grain(r, area=area if area is not None else 6.0) for r in hits]


def load_shapes(
    shape_files: Sequence[str | os.PathLike] | None = None,
    library: str | os.PathLike | None = None,
    rca: str | tuple[float, float, float] | None = None,
    area: float | None = DEFAULT_AREA,
) -> list[Grain]:
    """Shapes for a pour from ``shape_files`` or from ``library`` + ``rca`` (not both)."""
    files = list(shape_files or [])
    if files and library is not None:
        raise UserError("give either --shape files or --library with --rca, not both")
    if library is not None:
        if rca is None:
            raise UserError("--library needs --rca R,C,A to pick a grid point")
        point = parse_floats(rca, 3, "--rca") if isinstance(rca, str) else tuple(float(v) for v in rca)
        return shapes_from_library(library, point, area)  # type: ignore[arg-type]
    if rca is not None:
        raise UserError("--rca needs --library PATH")
    if not files:
        raise UserError("give at least one --shape G.csv (or --library PATH --rca R,C,A)")
    return shapes_from_files(files, area)
