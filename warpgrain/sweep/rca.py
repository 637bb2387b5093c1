"""The paper's (R, C, A) sweep (Sect. 4.1, Fig. 5) on the resumable executor + store.

For every grid point of the GA shape library that has grains, one pluviation per repeat: ``n``
grains made of the point's first ``realisations`` converged realisations in equal numbers (the
paper: 10 unique shapes, 900 grains, 5 repeats with different initial conditions), measured for
phi and Z in the RVE. Each pluviation is one task and one store row, keyed by

    ResultKey(shape_id="R0.70-C0.90-A0.40", seed=seed0 + repeat, config_hash=...)

where the config hash covers everything else that decides the result (material and solver settings of the
preset, n, box, RVE diameter, dtype, device kind, t_max, grain area, the grains' control points,
`RECORD_SCHEMA`). The box and RVE are the pour's scene as `warpgrain.experiment.scene.plan_scene`
sizes it for ``n`` (the paper's 108 x 402 m and 50 m at 900 grains, narrowed by sqrt(n / 900)
below, as every pour of `warpgrain pluviate` and the optimiser), unless the sweep gives them; the
hash holds the values used, so a 900-grain sweep keys its rows as before the sizing law.
Rerunning the same sweep therefore runs only what is missing; changing any of those (say ``n``)
starts a new set of rows in the same store without touching the old ones.
Rows of one sweep share ``record["sweep"]``, the hash of the configuration without the grains;
`aggregate` averages the repeats of one sweep per grid point for the maps.

    from warpgrain.sweep.rca import RCASweep, run_rca_sweep, aggregate
    summary = run_rca_sweep(RCASweep(library="data/library/rca.sqlite", repeats=2, n=300),
                            store_path="data/sweep/rca.sqlite", backend="local")
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from warpgrain.errors import UserError
from warpgrain.experiment.scene import SceneSize, plan_scene
from warpgrain.sweep.executor import Task, make_executor, run_tasks
from warpgrain.sweep.store import ResultKey, ResultStore, canonical_json, config_hash

__all__ = [
    "RECORD_SCHEMA",
    "RCASweep",
    "aggregate",
    "sweep_holes",
    "library_holes",
    "plan_tasks",
    "rca_task",
    "run_rca_sweep",
    "shape_id",
    "sweeps_in",
    "task_metadata",
]

#: Version of the record `rca_task` returns; part of every config hash (bump on a change).
RECORD_SCHEMA = 1
#: Result fields dropped from stored records (paths and bulky arrays, not measurements).
_DROP = ("record", "packing")


def shape_id(R: float, C: float, A: float) -> str:
    """Shape id of a grid point's grain set: "R0.70-C0.90-A0.40" (targets, two decimals)."""
    return f"R{R:.2f}-C{C:.2f}-A{A:.2f}"


@dataclass(frozen=True)
class RCASweep:
    """What to sweep. Defaults are the paper's (Sect. 3, Table 3).

    Attributes:
        library: GA shape library file (`warpgrain.clone.library`, kind "grid").
        realisations: unique shapes per pluviation: a point's first converged realisations.
        min_realisations: points with fewer converged realisations are holes (not simulated).
        repeats: pluviations per point, seeds ``seed, seed + 1, ...``.
        n: grains per pluviation, split evenly over the shapes.
        preset: material preset ("paper" = Table 3, "fast").
        seed: seed of the first repeat.
        device: Warp device ("cpu", "cuda", "cuda:1"); results differ slightly between kinds.
        dtype: "float32" or "float64".
        box: (width, height), m; None (the default): sized for ``n`` by `plan_scene` (the
            paper's 108 x 402 at 900 grains, narrowed by sqrt(n / 900) below).
        rve_diameter: m; None (the default): sized with the box (the paper's 50 at 900 grains).
            A circle that leaves the settled pile is kept as planned and flagged (``rve_inside``
            false), never shrunk, so every point of a map is measured with the same circle.
        area: grain area, m^2 (the paper's 6).
        t_max: s of simulated time after which a pour not yet at rest is stopped.
        R, C, A: keep only grid points with these target values (empty: all).
    """

    library: str
    realisations: int = 10
    min_realisations: int = 1
    repeats: int = 5
    n: int = 900
    preset: str = "paper"
    seed: int = 0
    device: str = "cpu"
    dtype: str = "float32"
    box: tuple[float, float] | None = None
    rve_diameter: float | None = None
    area: float = 6.0
    t_max: float = 60.0
    R: tuple[float, ...] = field(default_factory=tuple)
    C: tuple[float, ...] = field(default_factory=tuple)
    A: tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name in ("realisations", "min_realisations", "repeats", "n"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise UserError(f"--{name.replace('_', '-')} must be a whole number >= 1, got {v!r}")
        if self.min_realisations > self.realisations:
            raise UserError("--min-realisations cannot exceed --realisations")
        if self.dtype not in ("float32", "float64"):
            raise UserError(f"--dtype must be float32 or float64, got {self.dtype!r}")
        for name in ("rve_diameter", "area", "t_max"):
            v = getattr(self, name)
            if name == "rve_diameter" and v is None:
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UserError(f"--{name.replace('_', '-')} must be a positive number, got {v!r}")
        if self.box is not None and (
            len(self.box) != 2 or not all(math.isfinite(b) and b > 0 for b in self.box)
        ):
            raise UserError(f"--box must be two positive numbers (width height, m), got {self.box!r}")
        self.scene()  # an RVE as wide as the box, a box narrower than the gas grid: refused here
        for axis in "RCA":
            for v in getattr(self, axis):
                if not (math.isfinite(v) and 0 < v <= 1):
                    raise UserError(f"--{axis} values must lie in (0, 1], got {v!r}")

    def material(self) -> dict:
        """The preset's parameters as one flat dict, material and solver settings and name
        (`Preset.as_dict`; raises `UserError` for an unknown preset). Stored under the config's
        ``"material"`` key, as before the two were split (issue 17), so the hashes of existing
        sweep stores still match."""
        from warpgrain.sim.presets import get_preset

        return get_preset(self.preset).as_dict()

    def scene(self) -> SceneSize:
        """The box and RVE of every pour of this sweep: `plan_scene` of ``n`` with the given ``box``
        and ``rve_diameter`` (the sizing law where they are None)."""
        return plan_scene(self.n, self.box, self.rve_diameter)

    def sweep_config(self) -> dict:
        """Everything but the grains that determines a row's result (hashed into `sweep_hash`)."""
        scene = self.scene()
        return {
            "sweep": "rca",
            "record_schema": RECORD_SCHEMA,
            "n": self.n,
            # Also in the grain digest, but a sweep with fewer shapes per pour is another sweep
            # even where a point had only one grain (else `aggregate` would mix the two).
            "realisations": self.realisations,
            "preset": self.preset,
            "material": self.material(),
            "box": [float(b) for b in scene.box],
            "rve_diameter": float(scene.rve_diameter),
            "dtype": self.dtype,
            "device": _device_kind(self.device),
            "area": float(self.area),
            "t_max": float(self.t_max),
        }

    def sweep_hash(self) -> str:
        """Hash of `sweep_config`: shared by every row of this sweep, whatever the grid point."""
        return config_hash(self.sweep_config())


def _device_kind(device: str) -> str:
    # cuda:0 and cuda:1 give the same numbers; CPU and GPU may not (reduction order).
    return str(device).split(":")[0]


def _grains_digest(records: Sequence[Any]) -> str:
    # The grains' geometry only (control points, spline samples, in order): a library that is
    # re-indexed or copied gives the same keys, a regenerated grain new ones.
    h = hashlib.sha256()
    for r in records:
        cp = np.ascontiguousarray(r.control_points, dtype="<f8")
        h.update(f"{r.spline_samples}/{cp.shape[0]}/".encode())
        h.update(cp.tobytes())
    return h.hexdigest()[:16]


def _selected(spec: RCASweep, target: tuple[float, float, float]) -> bool:
    for axis, value in zip("RCA", target, strict=True):
        allowed = getattr(spec, axis)
        if allowed and not any(math.isclose(value, a, abs_tol=1e-6) for a in allowed):
            return False
    return True


def plan_tasks(records: Iterable[Any], spec: RCASweep) -> tuple[list[Task], list[tuple[float, float, float]]]:
    """The sweep's tasks from library records, and the grid points left out as holes.

    Args:
        records: `warpgrain.clone.library.LibraryRecord` objects (converged ones are used).
        spec: the sweep.

    Returns:
        (tasks, holes): tasks repeat-major (every point's repeat 0 first, so a partial sweep
        already covers the whole map), and the (R, C, A) targets of selected points with fewer
        than ``spec.min_realisations`` converged grains.
    """
    by_point: dict[int, list[Any]] = defaultdict(list)
    targets: dict[int, tuple[float, float, float]] = {}
    for r in records:
        targets.setdefault(r.point, tuple(float(t) for t in r.target))
        if r.status == "converged" and r.control_points is not None:
            by_point[r.point].append(r)
    sweep_cfg = spec.sweep_config()
    sweep = config_hash(sweep_cfg)
    points, holes = [], []
    for point in sorted(targets):
        target = targets[point]
        if not _selected(spec, target):
            continue
        grains = sorted(by_point.get(point, []), key=lambda r: r.realisation)[: spec.realisations]
        if len(grains) < spec.min_realisations:
            holes.append(target)
            continue
        points.append((point, target, grains))
    tasks = []
    for rep in range(spec.repeats):
        for point, target, grains in points:
            cfg = {**sweep_cfg, "grains": _grains_digest(grains)}
            sid = shape_id(*target)
            payload = {
                "shape_id": sid,
                "point": point,
                "target": list(target),
                "records": grains,
                "seed": spec.seed + rep,
                "repeat": rep,
                "n": spec.n,
                "preset": spec.preset,
                "device": spec.device,
                "dtype": spec.dtype,
                # None: sized by the run layer for n, by the same law as `sweep_config`.
                "box": list(spec.box) if spec.box is not None else None,
                "rve_diameter": spec.rve_diameter,
                "area": spec.area,
                "t_max": spec.t_max,
                "sweep": sweep,
            }
            tasks.append(Task(ResultKey(sid, spec.seed + rep, config_hash(cfg)), payload, cfg))
    return tasks, holes


def rca_task(payload: dict) -> dict:
    """One pluviation of a grid point's grains (runs in a worker): the record to store.

    The record is `warpgrain.experiment.run.run_pluviation`'s result (phi, Z, n_in_rve, steps,
    wall_s, at_rest, ...; no file paths) plus ``R_target``/``C_target``/``A_target``, ``point``,
    ``repeat``, ``realisations`` (indices used), ``n_shapes``, the shapes' mean achieved ``R``,
    ``C``, ``A``, and ``sweep`` (the sweep hash).
    """
    from warpgrain.clone.library import record_to_grain
    from warpgrain.experiment.run import run_pluviation
    from warpgrain.sim import Box

    records = payload["records"]
    shapes = [record_to_grain(r, area=payload["area"]) for r in records]
    result = run_pluviation(
        shapes,
        n=payload["n"],
        preset=payload["preset"],
        seed=payload["seed"],
        device=payload["device"],
        box=Box(*payload["box"]) if payload["box"] is not None else None,
        progress=False,
        t_max=payload["t_max"],
        rve_diameter=payload["rve_diameter"],
        dtype=payload["dtype"],
        fit_rve=False,  # every point measured in the planned circle (flagged if it leaves the pile)
    )
    record = {k: v for k, v in result.items() if k not in _DROP}
    record.update(task_metadata(payload))
    return record


def task_metadata(payload: dict) -> dict:
    """The fields every rca record carries besides the measurement (see `rca_task`)."""
    records = payload["records"]
    R, C, A = payload["target"]
    return {
        "R_target": R,
        "C_target": C,
        "A_target": A,
        "point": payload["point"],
        "repeat": payload["repeat"],
        "realisations": [int(r.realisation) for r in records],
        "n_shapes": len(records),
        "R_mean": float(np.mean([r.R for r in records])),
        "C_mean": float(np.mean([r.C for r in records])),
        "A_mean": float(np.mean([r.A for r in records])),
        "sweep": payload["sweep"],
    }


def run_rca_sweep(
    spec: RCASweep,
    store_path: str | Path,
    *,
    backend: str = "local",
    n_workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    task_fn: Callable[[dict], dict] = rca_task,
    records: Sequence[Any] | None = None,
    dry_run: bool = False,
) -> dict:
    """Run (or resume) the sweep; store one row per pluviation. Returns a JSON-ready summary.

    Args:
        spec: the sweep.
        store_path: results store (kind "rca"); created if absent, resumed if present.
        backend, n_workers, scheduler: see `warpgrain.sweep.executor.make_executor`.
        progress: tqdm bar on stderr.
        task_fn: the task function (tests pass a cheap stand-in with the same payload).
        records: library records (default: ``load_library(spec.library)``).
        dry_run: only plan: count tasks, points and holes (and what the store already has, if
            it exists); run nothing, create nothing.

    Raises:
        UserError: missing or bad library, no grid point selected, bad store, bad backend.
    """
    if records is None:
        from warpgrain.clone.library import load_library

        if not Path(spec.library).is_file():
            raise UserError(
                f"shape library not found: {spec.library} (build one with `warpgrain library build`)"
            )
        records = load_library(spec.library, include_failed=True)  # failed rows tell holes
    tasks, holes = plan_tasks(records, spec)
    if not tasks:
        raise UserError(
            f"no grid point of {spec.library} has {spec.min_realisations}+ converged grains "
            f"within the selected R/C/A values; nothing to sweep"
        )
    sweep = spec.sweep_hash()
    if dry_run:
        done = 0
        if Path(store_path).exists():
            with ResultStore(store_path, kind="rca", readonly=True) as store:
                keys = store.keys()
            done = sum(t.key in keys for t in tasks)
        return {
            "store": str(store_path),
            "sweep": sweep,
            "grid_points": len({t.key.shape_id for t in tasks}),
            "holes": len(holes),
            "tasks": len(tasks),
            "already_done": done,
            "dry_run": True,
        }
    with ResultStore(store_path, kind="rca") as store:
        store.set_meta(f"sweep:{sweep}", canonical_json(asdict(spec)))
        # Holes seen by any run of this sweep (runs may select different points): for the maps.
        known = {tuple(h) for h in json.loads(store.meta.get(f"holes:{sweep}", "[]"))}
        store.set_meta(f"holes:{sweep}", canonical_json(sorted(known | set(holes))))
        with make_executor(backend, n_workers=n_workers, scheduler=scheduler) as ex:
            summary = run_tasks(task_fn, tasks, store, ex, progress=progress, desc="rca sweep")
            workers = ex.n_workers
        points = aggregate(store.rows(), sweep=sweep)
    return {
        "store": str(store_path),
        "sweep": sweep,
        "grid_points": len({t.key.shape_id for t in tasks}),
        "holes": len(holes),
        "tasks": summary.total,
        "skipped": summary.skipped,
        "done": summary.done,
        "failed": summary.failed,
        "failures": [{"shape_id": k.shape_id, "seed": k.seed, "error": e} for k, e in summary.failures],
        "points_with_results": len(points),
        "backend": backend if not scheduler else "dask",
        "workers": workers,
        "wall_s": summary.wall_s,
    }


def sweeps_in(rows: Iterable[tuple[ResultKey, dict]]) -> dict[str, int]:
    """Rows per sweep hash (``record["sweep"]``) in a store's rows."""
    out: dict[str, int] = defaultdict(int)
    for _, rec in rows:
        out[str(rec.get("sweep"))] += 1
    return dict(out)


def aggregate(rows: Iterable[tuple[ResultKey, dict]], sweep: str | None = None) -> list[dict]:
    """Average the repeats of one sweep per grid point.

    Args:
        rows: ``(key, record)`` pairs (``ResultStore.rows()``).
        sweep: the sweep hash to use; None: the only sweep in ``rows`` (a store holding several
            sweeps needs a choice: `UserError` listing them).

    Returns:
        One dict per grid point, sorted by (C descending, A, R): ``shape_id``, ``R``, ``C``,
        ``A`` (targets),
        ``phi``, ``Z`` (means over repeats), ``phi_std``, ``Z_std`` (sample std, 0 for one
        repeat), ``repeats``, ``at_rest`` (fraction of repeats that came to rest), ``n_shapes``,
        ``n_in_rve`` (mean), ``sweep`` (the hash).
    """
    rows = list(rows)
    counts = sweeps_in(rows)
    if sweep is None:
        if len(counts) > 1:
            listing = ", ".join(f"{h} ({c} rows)" for h, c in counts.items())
            raise UserError(f"the store holds several sweeps: {listing}; pick one with --sweep HASH")
        sweep = next(iter(counts), None)
    elif sweep not in counts:
        # Allow an unambiguous prefix, as with git hashes.
        matches = [h for h in counts if h.startswith(sweep)]
        if len(matches) != 1:
            raise UserError(f"no sweep {sweep!r} in the store (it holds {', '.join(counts) or 'none'})")
        sweep = matches[0]
    groups: dict[str, list[dict]] = defaultdict(list)
    for key, rec in rows:
        if rec.get("sweep") == sweep:
            groups[key.shape_id].append(rec)
    out = []
    for sid, recs in groups.items():
        phi = np.array([r["phi"] for r in recs], dtype=np.float64)
        Z = np.array([r["Z"] for r in recs], dtype=np.float64)
        out.append(
            {
                "shape_id": sid,
                "R": float(recs[0]["R_target"]),
                "C": float(recs[0]["C_target"]),
                "A": float(recs[0]["A_target"]),
                "phi": _mean(phi),
                "Z": _mean(Z),
                "phi_std": _std(phi),
                "Z_std": _std(Z),
                "repeats": len(recs),
                "at_rest": float(np.mean([bool(r.get("at_rest", True)) for r in recs])),
                "n_shapes": int(recs[0].get("n_shapes", 0)),
                "n_in_rve": _mean(np.array([r.get("n_in_rve", np.nan) for r in recs], dtype=np.float64)),
                "sweep": sweep,
            }
        )
    out.sort(key=lambda p: (-p["C"], p["A"], p["R"]))
    return out


def sweep_holes(store: ResultStore, sweep: str) -> list[tuple[float, float, float]]:
    """(R, C, A) targets the runs of ``sweep`` found without enough GA grains (store metadata)."""
    return [tuple(h) for h in json.loads(store.meta.get(f"holes:{sweep}", "[]"))]


def library_holes(records: Iterable[Any], min_realisations: int = 1) -> list[tuple[float, float, float]]:
    """(R, C, A) targets of library points with fewer than ``min_realisations`` converged grains.

    ``records``: ``load_library(path, include_failed=True)`` (failed rows are what show holes).
    """
    n_ok: dict[tuple[float, float, float], int] = defaultdict(int)
    for r in records:
        target = tuple(float(t) for t in r.target)
        n_ok[target] += int(r.status == "converged" and r.control_points is not None)
    return sorted(t for t, k in n_ok.items() if k < min_realisations)


def _mean(x: np.ndarray) -> float:
    return float(np.nanmean(x)) if np.any(np.isfinite(x)) else float("nan")


def _std(x: np.ndarray) -> float:
    return float(np.nanstd(x, ddof=1)) if np.count_nonzero(np.isfinite(x)) > 1 else 0.0
