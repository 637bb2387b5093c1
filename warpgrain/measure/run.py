"""One pluviation, measured: the reusable core of `warpgrain pluviate`, the sweeps and the optimizer.

    from warpgrain.measure.run import run_pluviation, run_repeats
    result = run_pluviation([grain], n=900, preset="paper", seed=0)        # -> dict (JSON-ready)
    result = run_repeats([grain], n=900, preset="paper", seed=0, repeats=5) # the paper's average

A run builds the paper's gas state (`warpgrain.sim.scenes.pluviation`), lets it fall until the
solver says it is at rest (or ``t_max`` runs out), and measures phi and Z in the RVE circle
(`warpgrain.measure.packing.measure_packing`, walls taken from the model). With ``record_path`` it
writes a rerun recording of the pour (`warpgrain.record.Recorder`).

Result keys (``run_pluviation``): ``phi`` (Voronoi, the paper's), ``phi_clipped`` (cross-check),
``Z``, ``n_grains``, ``n_in_rve``, ``n_phi``, ``n_open``, ``rattlers``, ``rve_center``,
``rve_diameter``, ``max_speed`` / ``p99_speed`` (m/s, fastest boundary point of a grain: the
largest and the 99th percentile over grains), ``kinetic_energy`` (J/m, final), ``steps``,
``sim_time_s``, ``wall_s``, ``dt``, ``steps_per_s``, ``at_rest``, ``stop_reason``, ``preset``,
``seed``, ``device``, ``n_types``, ``box``, and ``record`` (path or None). A blow-up raises
`warpgrain.sim.SimulationUnstable`; it never returns numbers.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from warpgrain.errors import UserError
from warpgrain.measure.packing import Wall, measure_packing
from warpgrain.shape.grain import Grain

DEFAULT_T_MAX = 60.0
"""Simulated seconds after which a pour that is not yet at rest is stopped (``at_rest`` False).
The paper's 900-grain pour settles in about 20 s."""
DEFAULT_RECORD_INTERVAL = 0.2
"""Simulated seconds between recorded frames (100 frames for a 20 s pour: about 2 MB at 900 grains)."""


def _walls_of(model: Any) -> list[Wall] | None:
    """The model's walls as measurement wall lines (point, inward normal), or None."""
    walls = getattr(model, "walls", None)
    if not walls:
        return None
    out: list[Wall] = []
    for w in walls:
        point = np.asarray(getattr(w, "point", getattr(w, "origin", (0.0, 0.0))), dtype=np.float64)
        normal = np.asarray(w.normal, dtype=np.float64)
        out.append(((float(point[0]), float(point[1])), (float(normal[0]), float(normal[1]))))
    return out


def _box_tuple(box: Any) -> tuple[float, float] | None:
    if box is None:
        return None
    return float(box.width), float(box.height)


def _box_origin(box: Any) -> tuple[float, float]:
    o = getattr(box, "origin", None)
    if o is not None:
        return float(o[0]), float(o[1])
    return float(getattr(box, "x0", 0.0)), float(getattr(box, "y0", 0.0))


def kinetic_energy(
    types: Sequence[Grain],
    type_of_grain: np.ndarray,
    density: float,
    velocities: np.ndarray,
    omegas: np.ndarray,
) -> float:
    """Total kinetic energy per unit depth, J/m: sum of m v^2 / 2 + I w^2 / 2 over grains.

    ``velocities`` (n, 2) m/s, ``omegas`` (n,) rad/s, ``density`` kg/m^3 (mass = density x area).
    """
    area = np.array([g.area for g in types])[type_of_grain]
    polar = np.array([g.polar_moment for g in types])[type_of_grain]
    v2 = np.sum(np.asarray(velocities, dtype=np.float64) ** 2, axis=1)
    w2 = np.asarray(omegas, dtype=np.float64) ** 2
    return float(0.5 * density * np.sum(area * v2 + polar * w2))


def resolve_params(preset: str | Any) -> tuple[str, Any]:
    """(preset name, material parameters) from a preset name or a material object."""
    from warpgrain.sim import get_preset

    if isinstance(preset, str):
        return preset, get_preset(preset)
    name = getattr(preset, "name", None) or "custom"
    return str(name), preset


def run_pluviation(
    shapes: Sequence[Grain] | Grain,
    n: int,
    preset: str | Any = "paper",
    seed: int = 0,
    device: str = "cpu",
    box: Any = None,
    record_path: str | os.PathLike | None = None,
    progress: bool = False,
    *,
    t_max: float = DEFAULT_T_MAX,
    rve_diameter: float = 50.0,
    record_interval: float = DEFAULT_RECORD_INTERVAL,
    counts: Sequence[int] | None = None,
    dtype: str = "float32",
    dt: float | None = None,
    keep_packing: bool = False,
) -> dict[str, Any]:
    """Pour ``n`` grains into the box, let them settle, and measure the packing.

    ``shapes``: one `Grain` or several (the grains' shapes, used as given: scale them first, e.g.
    ``grain.scaled_to_area(6.0)``); ``counts``: grains of each shape (default: as equal as the
    engine makes them); ``preset``: "paper" (Table 3), "fast", or a material object (e.g.
    ``dataclasses.replace(get_preset("paper"), mu=0.0)``); ``seed``: the gas state's seed;
    ``device``: a Warp device ("cpu", "cuda"); ``box``: a `warpgrain.sim.Box` (default the
    engine's, the paper's 108 x 402 m); ``record_path``: write a .rrd there (a frame every
    ``record_interval`` s of simulated time, the final state always); ``progress``: tqdm bar over
    simulated time on stderr; ``t_max``: s of simulated time at most; ``rve_diameter``: m;
    ``keep_packing``: also return the final ``positions`` (n, 2), ``angles`` (n,), ``pairs`` (m, 2)
    and ``type_of_grain`` (n,) as numpy arrays under ``"packing"`` (not JSON-ready).
    Returns the dict described in the module docstring.
    """
    from warpgrain.sim import Solver
    from warpgrain.sim.scenes import pluviation

    types = [shapes] if isinstance(shapes, Grain) else list(shapes)
    if not types:
        raise UserError("give at least one grain shape")
    if int(n) < 1:
        raise UserError(f"--n must be at least 1 grain, got {n}")
    if not (math.isfinite(t_max) and t_max > 0):
        raise UserError(f"t_max must be a positive number of seconds, got {t_max}")
    name, params = resolve_params(preset)
    kwargs: dict[str, Any] = {"seed": int(seed), "params": params, "device": device, "dtype": dtype}
    if box is not None:
        kwargs["box"] = box
    if counts is not None:
        kwargs["counts"] = list(counts)
    wall0 = time.perf_counter()
    model, state = pluviation(types, int(n), **kwargs)
    solver = Solver(model, dt=dt)
    tog = np.asarray(model.type_of_grain, dtype=np.int64)
    mtypes = list(model.grain_types)
    density = float(params.density)
    every = max(1, int(round(record_interval / float(solver.dt))))

    recorder = None
    if record_path is not None:
        from warpgrain.record import Recorder

        recorder = Recorder(record_path)
        recorder.log_scene(mtypes, tog, box=_box_tuple(model.box), box_origin=_box_origin(model.box))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=float(t_max),
            unit="s",
            desc=f"pluviate n={n} seed={seed}",
            leave=False,
            bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s sim [{elapsed}<{remaining}]",
        )

    def frame(st: Any, step: int, t: float, force: bool = False) -> None:
        if recorder is not None:
            snap = st.numpy()
            ke = kinetic_energy(mtypes, tog, density, snap["velocities"], snap["omegas"])
            contacts = len(solver.contact_pairs(st))
            recorder.log_frame(
                t,
                snap["positions"],
                snap["angles"],
                {"kinetic_energy": ke, "contacts": contacts},
                step=step,
                force=force,
            )
        if bar is not None:
            bar.update(min(float(t), bar.total) - bar.n)

    try:
        if recorder is not None:
            frame(state, 0, 0.0)
        report = solver.run(
            state,
            t_max=float(t_max),
            until_rest=True,
            callback=frame if (recorder is not None or bar is not None) else None,
            callback_every=every,
        )
        snap = state.numpy()
        pairs = np.asarray(solver.contact_pairs(state), dtype=np.int64).reshape(-1, 2)
        m = measure_packing(
            mtypes,
            snap["positions"],
            snap["angles"],
            pairs,
            tog,
            rve_diameter=rve_diameter,
            walls=_walls_of(model),
        )
        if recorder is not None:
            frame(state, int(report.steps), float(report.sim_time_s), force=True)
            recorder.log_rve(m.rve_center, m.rve_diameter)
    finally:
        if bar is not None:
            bar.close()
    # How still the final packing is, whatever the solver's rest rule said: a rattler rocking in
    # its cage keeps `at_rest` False long after the packing itself has stopped changing.
    reach = np.array([g.bounding_radius for g in mtypes])[tog]
    speed = np.hypot(*np.asarray(snap["velocities"]).T) + np.abs(np.asarray(snap["omegas"])) * reach
    result: dict[str, Any] = {
        **m.as_dict(),
        "max_speed": float(speed.max()),
        "p99_speed": float(np.percentile(speed, 99)),
        "kinetic_energy": kinetic_energy(mtypes, tog, density, snap["velocities"], snap["omegas"]),
        "steps": int(report.steps),
        "sim_time_s": float(report.sim_time_s),
        "wall_s": time.perf_counter() - wall0,
        "dt": float(solver.dt),
        "steps_per_s": float(getattr(report, "steps_per_s", float("nan"))),
        "at_rest": bool(report.at_rest),
        "stop_reason": str(getattr(report, "stop_reason", "")),
        "preset": name,
        "seed": int(seed),
        "device": str(device),
        "n_types": len(mtypes),
        "box": list(_box_tuple(model.box)) if model.box is not None else None,
        "record": str(record_path) if record_path is not None else None,
    }
    if recorder is not None:
        recorder.log_summary(result)
        recorder.close()
    if keep_packing:
        result["packing"] = {
            "positions": snap["positions"],
            "angles": snap["angles"],
            "pairs": pairs,
            "type_of_grain": tog,
        }
    return result


def _one_repeat(args: tuple) -> dict[str, Any]:
    shapes, n, preset, seed, device, box, record_path, kwargs = args
    return run_pluviation(shapes, n, preset, seed, device, box, record_path, False, **kwargs)


SUMMARY_KEYS = ("phi", "phi_clipped", "Z", "n_in_rve")


def summarize_repeats(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Mean and (sample) standard deviation over repeats: ``{"phi_mean", "phi_std", ...}``."""
    out: dict[str, Any] = {}
    for key in SUMMARY_KEYS:
        vals = np.array([r[key] for r in runs], dtype=np.float64)
        out[f"{key}_mean"] = float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else float("nan")
        out[f"{key}_std"] = float(np.nanstd(vals, ddof=1)) if np.count_nonzero(np.isfinite(vals)) > 1 else 0.0
    return out


def run_repeats(
    shapes: Sequence[Grain] | Grain,
    n: int,
    preset: str | Any = "paper",
    seed: int = 0,
    repeats: int = 5,
    device: str = "cpu",
    box: Any = None,
    record_path: str | os.PathLike | None = None,
    progress: bool = False,
    workers: int | None = None,
    **kwargs: Any,
) -> dict[str, Any]:
    """``repeats`` pours (repeat i uses seed + i), one process per core, and their average.

    Only repeat 0 is recorded (to ``record_path``). Returns the mean values under the single-run
    keys (``phi``, ``phi_clipped``, ``Z``, ``n_in_rve``), ``*_mean`` / ``*_std``, the per-repeat
    results under ``"repeats"``, ``steps`` and ``sim_time_s`` summed over repeats, ``wall_s`` the
    wall-clock time of the whole call, and ``at_rest`` true only if every repeat came to rest.
    ``workers``: processes (default: min(repeats, CPU cores)); 1 runs them in this process.
    """
    repeats = int(repeats)
    if repeats < 1:
        raise UserError(f"--repeats must be at least 1, got {repeats}")
    if int(n) < 1:
        raise UserError(f"--n must be at least 1 grain, got {n}")
    name, _ = resolve_params(preset)  # fail early on an unknown preset
    t0 = time.perf_counter()
    jobs = [
        (shapes, n, preset, seed + i, device, box, record_path if i == 0 else None, kwargs)
        for i in range(repeats)
    ]
    workers = min(repeats, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    if repeats == 1:
        return run_pluviation(shapes, n, preset, seed, device, box, record_path, progress, **kwargs)
    runs: list[dict[str, Any]]
    if workers == 1:
        runs = [_one_repeat(j) for j in _progress(jobs, progress)]
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: Warp's runtime does not survive a fork of an initialised process.
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            runs = list(_progress(pool.map(_one_repeat, jobs), progress, total=repeats))
    out: dict[str, Any] = {key: float(np.nanmean([r[key] for r in runs])) for key in SUMMARY_KEYS}
    out.update(summarize_repeats(runs))
    first = runs[0]
    out.update(
        {
            "n_grains": first["n_grains"],
            "rve_diameter": first["rve_diameter"],
            "steps": int(sum(r["steps"] for r in runs)),
            "sim_time_s": float(sum(r["sim_time_s"] for r in runs)),
            "wall_s": time.perf_counter() - t0,
            "at_rest": all(r["at_rest"] for r in runs),
            "preset": name,
            "seed": int(seed),
            "device": str(device),
            "n_types": first["n_types"],
            "box": first["box"],
            "record": first["record"],
            "repeats": runs,
        }
    )
    return out


def _progress(it: Any, enabled: bool, total: int | None = None) -> Any:
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, total=total, unit="run", desc="repeats")


def material_with(preset: str, **changes: Any) -> Any:
    """A preset's material with some fields changed, e.g. ``material_with("paper", mu=0.0)``."""
    from warpgrain.sim import get_preset

    params = get_preset(preset)
    return dataclasses.replace(params, **changes)


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` via a temporary file and os.replace (never half-written)."""
    import json

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=2, default=_json_default) + "\n")
    os.replace(tmp, p)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
