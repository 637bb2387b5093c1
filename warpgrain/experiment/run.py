"""One pluviation, measured: the reusable core of `warpgrain pluviate`, the sweeps and the optimizer.

    from warpgrain.experiment.run import run_pluviation, run_repeats
    result = run_pluviation([grain], n=900, preset="paper", seed=0)        # -> dict (JSON-ready)
    result = run_repeats([grain], n=900, preset="paper", seed=0, repeats=5) # the paper's average

A run builds the paper's gas state (`warpgrain.sim.scenes.pluviation`), lets it fall until the
solver says it is at rest (or ``t_max`` runs out), and measures phi and Z in the RVE circle
(`warpgrain.measure.packing.measure_packing`, walls taken from the model by `model_walls`). With
``record_path`` it writes a rerun recording of the pour (`warpgrain.record.Recorder`).

Result keys (``run_pluviation``): every field of `warpgrain.measure.packing.PackingMeasurement`
(``phi`` (Voronoi, the paper's), ``phi_clipped`` (cross-check), ``Z`` (force contacts, all RVE
grains), ``Z_no_rattlers``, ``Z_geometric`` and ``Z_geometric_no_rattlers`` (cross-check from exact
polygon gaps), ``n_grains``, ``n_in_rve``, ``n_phi``, ``n_open``, ``rattlers``,
``rattler_fraction``, ``rattlers_geometric``, ``gap_tol``, ``pairs_disagree`` /
``pairs_engine_only`` / ``pairs_geometric_only``, ``rve_center``, ``rve_diameter``, ``rve_inside``,
``rve_miss_m``, ``rve_margin_m``, ``rve_limit``, ``surface_height_m``), then ``gap_tol_source``
("engine": the solver's ``contact_tolerance``; "fallback": `default_gap_tol`), ``rve_sizing`` (see
`warpgrain.experiment.scene.SIZINGS`), ``rve_diameter_planned``, ``scene`` (the reference scene of the
sizing law), ``max_speed`` / ``p99_speed`` (m/s, fastest boundary point of a grain: the largest and
the 99th percentile over grains), ``kinetic_energy`` (J/m, final), ``steps``, ``sim_time_s``,
``wall_s`` (the whole call), ``pour_wall_s`` and ``cpu_s`` (wall and CPU seconds, ``time.process_time``
of this process, of `Solver.run` alone), the solver's work counters (`WORK_COUNTERS`:
``node_checks``, ``ls_samples``, ``contact_patches``, ``pair_rebuilds``, ``substeps``, ...),
``dt``, ``dtype``, ``steps_per_s``, ``at_rest``, ``stop_reason``, ``preset``, ``seed``,
``device``, ``n_types``, ``box``, and ``record`` (path or None). A blow-up raises
`warpgrain.sim.SimulationUnstable`; it never returns numbers.

`pour` is the part after the scene is made (pour a given `Model` and `State`, measure): the
benchmarks that build a scene of their own (`benchmarks/speed_vs_error.py`, ...) call it, so every
packing they report is measured the way `warpgrain pluviate` measures it.

The scene (box and RVE) is sized by the number of grains (`warpgrain.experiment.scene`) unless the
caller gives it. A measurement whose RVE circle leaves the settled packing (above the free surface,
through a wall) is never silent: when the RVE was sized by the law, it is shrunk about the same
centre to the largest circle inside the packing (``rve_sizing`` "shrunk"); when the caller gave the
diameter, or the circle would hold fewer than `MIN_SHRUNK_RVE_DIAMETERS` grain diameters, it is
kept, ``rve_inside`` is false and one ``warning:`` line on stderr says by how much it misses.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from warpgrain.errors import UserError
from warpgrain.experiment.scene import RCA_SCENE, SceneRef, plan_scene
from warpgrain.measure.packing import Wall, largest_inside_diameter, measure_packing
from warpgrain.pool import default_n_workers, make_pool, results_in_order
from warpgrain.shape.grain import Grain

if TYPE_CHECKING:  # the engine is imported only when a pour is run
    from warpgrain.sim.presets import Preset

DEFAULT_T_MAX = 60.0
"""Simulated seconds after which a pour that is not yet at rest is stopped (``at_rest`` False).
The paper's 900-grain pour settles in about 20 s."""
DEFAULT_RECORD_INTERVAL = 0.2
"""Simulated seconds between recorded frames (100 frames for a 20 s pour: about 2 MB at 900 grains)."""
MIN_SHRUNK_RVE_DIAMETERS = 4.0
"""A sized RVE that left the packing is shrunk only if the largest circle inside is at least this
many (mean equivalent) grain diameters across: about 13 grains at phi 0.8; a smaller circle is
no sample of the packing, so the planned one is kept and flagged instead."""


def model_walls(model: Any) -> list[Wall] | None:
    """The walls of a `warpgrain.sim.Model` as measurement wall lines ((point), (inward normal)) for
    `warpgrain.measure.packing.measure_packing`, or None without walls: the one way from a model to
    the walls its packing is measured against (`run_pluviation` and the benchmarks use it)."""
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


def _preset(preset: str | Preset) -> tuple[str, Preset]:
    """(name for the result, preset) of a preset name or a `Preset`: the preset from the one
    resolver, `warpgrain.sim.presets.get_preset` (`UserError` for an unknown name); the name as the
    caller wrote it, or the preset's own."""
    from warpgrain.sim.presets import get_preset

    params = get_preset(preset)
    return (preset if isinstance(preset, str) else params.name), params


def run_pluviation(
    shapes: Sequence[Grain] | Grain,
    n: int,
    preset: str | Preset = "paper",
    seed: int = 0,
    device: str = "cpu",
    box: Any = None,
    record_path: str | os.PathLike | None = None,
    progress: bool = False,
    *,
    t_max: float = DEFAULT_T_MAX,
    rve_diameter: float | None = None,
    record_interval: float = DEFAULT_RECORD_INTERVAL,
    record_layers: bool = True,
    counts: Sequence[int] | None = None,
    dtype: str = "float32",
    dt: float | None = None,
    keep_packing: bool = False,
    scene_ref: SceneRef = RCA_SCENE,
    fit_rve: bool = True,
    warn: bool = True,
    warmup_steps: int = 0,
) -> dict[str, Any]:
    """Pour ``n`` grains into the box, let them settle, and measure the packing.

    ``shapes``: one `Grain` or several (the grains' shapes, used as given: scale them first, e.g.
    ``grain.scaled_to_area(6.0)``); ``counts``: grains of each shape (default: as equal as the
    engine makes them); ``preset``: "paper" (Table 3), "fast", or a `Preset` (material and solver
    settings, e.g. ``get_preset("paper").replace(mu=0.0)``); ``seed``: the gas state's seed;
    ``device``: a Warp device ("cpu", "cuda"); ``box``: a `warpgrain.sim.Box` or (width, height)
    m (default: sized for ``n`` by `warpgrain.experiment.scene.plan_scene` from ``scene_ref``, the
    paper's 108 x 402 m at 900 grains); ``record_path``: write a .rrd there (a frame every
    ``record_interval`` s of simulated time, the final state always); ``record_layers``: draw the
    contact network, coordination and rattlers in it (False: poses and metrics only, a smaller
    file); ``progress``: tqdm bar over
    simulated time on stderr; ``t_max``: s of simulated time at most; ``rve_diameter``: m (default
    sized with the box); ``keep_packing``: also return the final ``positions`` (n, 2), ``angles``
    (n,), ``pairs`` (m, 2) and ``type_of_grain`` (n,) as numpy arrays under ``"packing"`` (not
    JSON-ready); ``fit_rve``: shrink a sized RVE that left the packing (see the module docstring;
    False keeps it and flags it, as the optimiser does so its stored results stay comparable);
    ``warn``: print the one-line warning when the RVE is not inside; ``warmup_steps``: see `pour`
    (the scene is made here, then poured and measured by `pour`). Every argument is checked
    before the pour. Returns the dict described in the module docstring.
    """
    from warpgrain.sim import Box
    from warpgrain.sim.scenes import pluviation

    types = [shapes] if isinstance(shapes, Grain) else list(shapes)
    if not types:
        raise UserError("give at least one grain shape")
    if int(n) < 1:
        raise UserError(f"--n must be at least 1 grain, got {n}")
    check_t_max(t_max)
    box_wh = None if box is None else (_box_tuple(box) if hasattr(box, "width") else tuple(box))
    size = plan_scene(int(n), box_wh, rve_diameter, scene_ref)  # refuses a bad RVE before the pour
    name, params = _preset(preset)
    kwargs: dict[str, Any] = {"seed": int(seed), "params": params, "device": device, "dtype": dtype}
    # A Box the caller made is passed on as is (it may carry more than width and height).
    kwargs["box"] = box if hasattr(box, "width") else Box(*size.box)
    if counts is not None:
        kwargs["counts"] = list(counts)
    wall0 = time.perf_counter()
    model, state = pluviation(types, int(n), **kwargs)
    return pour(
        model,
        state,
        size.rve_diameter,
        sizing=size.sizing,
        t_max=t_max,
        dt=dt,
        warmup_steps=warmup_steps,
        record_path=record_path,
        record_interval=record_interval,
        record_layers=record_layers,
        progress=f"pluviate n={n} seed={seed}" if progress else None,
        keep_packing=keep_packing,
        fit_rve=fit_rve,
        warn=warn,
        labels={"scene": scene_ref.name, "preset": name, "seed": int(seed), "device": str(device)},
        started=wall0,
    )


WORK_COUNTERS = (
    "node_checks",
    "ls_samples",
    "contact_patches",
    "pair_rebuilds",
    "substeps",
    "max_substep_level",
    "skipped",
    "sleeping",
)
"""The solver's work counters (`warpgrain.sim.solver.RunReport` fields) a pour's result carries:
what the engine did, independent of how fast the machine did it (the benchmarks divide by them)."""


def pour(
    model: Any,
    state: Any,
    rve_diameter: float,
    *,
    sizing: str = "given",
    t_max: float = DEFAULT_T_MAX,
    until_rest: bool = True,
    dt: float | None = None,
    warmup_steps: int = 0,
    record_path: str | os.PathLike | None = None,
    record_interval: float = DEFAULT_RECORD_INTERVAL,
    record_layers: bool = True,
    progress: str | None = None,
    keep_packing: bool = False,
    fit_rve: bool = True,
    warn: bool = True,
    labels: dict[str, Any] | None = None,
    started: float | None = None,
    solver: Any = None,
) -> dict[str, Any]:
    """Pour a built scene (a `warpgrain.sim.Model` and its `State`, e.g. from
    `warpgrain.sim.scenes.pluviation`) until it is at rest and measure it: `run_pluviation` after
    its scene is made, and the benchmarks that pour a scene of their own.

    ``state`` is advanced in place (a caller may go on from it: `benchmarks/rest_rule.py` does).
    ``rve_diameter``: m, the planned RVE circle; ``sizing``: how it was chosen (one of
    `warpgrain.experiment.scene.SIZINGS`; not "given": ``fit_rve`` may shrink it when it leaves the
    packing); ``t_max``: s of simulated time at most; ``until_rest``: False pours for ``t_max``
    whatever the rest rule says; ``dt``: s (default the solver's stable step); ``warmup_steps``:
    steps run first on a copy of the state by a second solver, so that kernels are compiled and
    graphs recorded before the clocks start (the benchmarks time the pour alone; the packing is
    the same either way); ``progress``: a tqdm bar over simulated time with this label;
    ``labels``: fields the caller adds to the result (preset, seed, ...), there before the recording
    is summarised; ``started``: ``time.perf_counter()`` at which ``wall_s`` starts (default: now);
    ``solver``: a `warpgrain.sim.Solver` of ``model`` to pour with (default a new one with ``dt``):
    a caller that pours the same state again passes the same solver, so the second pour goes on
    exactly as one longer run would.
    The other arguments are `run_pluviation`'s. Returns the dict of the module docstring (without
    the caller's ``labels``, ``scene``, ``preset``, ``seed`` and ``device`` unless given).
    """
    from warpgrain.sim import Solver

    check_t_max(t_max)
    if int(warmup_steps) < 0:
        raise UserError(f"warmup_steps must be >= 0, got {warmup_steps}")
    wall0 = time.perf_counter() if started is None else float(started)
    rve_planned = float(rve_diameter)
    if solver is None:
        solver = Solver(model, dt=dt)
    elif dt is not None:
        raise ValueError("give dt or a solver, not both (the solver has its own dt)")
    if warmup_steps:
        # A second solver on a copy: compiles and records everything the pour will replay, and
        # leaves ``state`` and ``solver`` as they were.
        Solver(model, dt=solver.dt).run(state.copy(), max_steps=int(warmup_steps), until_rest=False)
    tog = np.asarray(model.type_of_grain, dtype=np.int64)
    mtypes = list(model.grain_types)
    every = max(1, int(round(record_interval / float(solver.dt))))

    recorder = None
    if record_path is not None:
        from warpgrain.record import Recorder

        recorder = Recorder(record_path, physics_layers=record_layers)
        recorder.log_scene(mtypes, tog, box=_box_tuple(model.box), box_origin=_box_origin(model.box))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=float(t_max),
            unit="s",
            desc=progress,
            leave=False,
            bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s sim [{elapsed}<{remaining}]",
        )

    def frame(st: Any, step: int, t: float, force: bool = False) -> None:
        if recorder is not None:
            snap = st.numpy()
            # the engine's kinetic energy (its masses and inertias), the one definition of it
            ke = solver.energy(st)["kinetic"]
            pairs = solver.contact_pairs(st)
            recorder.log_frame(
                t,
                snap["positions"],
                snap["angles"],
                {"kinetic_energy": ke, "contacts": len(pairs)},
                step=step,
                force=force,
                pairs=pairs,
            )
        if bar is not None:
            bar.update(min(float(t), bar.total) - bar.n)

    try:
        if recorder is not None:
            frame(state, 0, 0.0)
        # The pour alone: what the benchmarks time (CPU time too: a shared machine's wall clock
        # includes waiting for a core).
        run_wall0, run_cpu0 = time.perf_counter(), time.process_time()
        report = solver.run(
            state,
            t_max=float(t_max),
            until_rest=bool(until_rest),
            callback=frame if (recorder is not None or bar is not None) else None,
            callback_every=every,
        )
        run_wall, run_cpu = time.perf_counter() - run_wall0, time.process_time() - run_cpu0
        snap = state.numpy()
        final_kinetic = solver.energy(state)["kinetic"]
        pairs = np.asarray(solver.contact_pairs(state), dtype=np.int64).reshape(-1, 2)
        gap_tol = engine_contact_tolerance(solver)
        walls = model_walls(model)

        def measure(diameter: float) -> Any:
            return measure_packing(
                mtypes,
                snap["positions"],
                snap["angles"],
                pairs,
                tog,
                rve_diameter=diameter,
                walls=walls,
                gap_tol=gap_tol,
            )

        m = measure(rve_planned)
        if not m.rve_inside and sizing != "given" and fit_rve:
            d_fit = shrunk_rve_diameter(mtypes, tog, snap["positions"], m.rve_center, rve_planned, walls)
            if d_fit is not None:
                m, sizing = measure(d_fit), "shrunk"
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
        "gap_tol_source": "engine" if gap_tol is not None else "fallback",
        "rve_sizing": sizing,
        "rve_diameter_planned": rve_planned,
        "max_speed": float(speed.max()),
        "p99_speed": float(np.percentile(speed, 99)),
        "kinetic_energy": final_kinetic,
        "steps": int(report.steps),
        "sim_time_s": float(report.sim_time_s),
        "wall_s": time.perf_counter() - wall0,
        "pour_wall_s": run_wall,
        "cpu_s": run_cpu,
        **{k: getattr(report, k) for k in WORK_COUNTERS if hasattr(report, k)},
        "dt": float(solver.dt),
        "dtype": str(model.dtype),
        "steps_per_s": float(getattr(report, "steps_per_s", float("nan"))),
        "at_rest": bool(report.at_rest),
        "stop_reason": str(getattr(report, "stop_reason", "")),
        "n_types": len(mtypes),
        "box": list(_box_tuple(model.box)) if model.box is not None else None,
        "record": str(record_path) if record_path is not None else None,
    }
    result.update(labels or {})
    if warn and not result["rve_inside"]:
        warn_rve_outside(result)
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


def shrunk_rve_diameter(
    types: Sequence[Grain],
    type_of_grain: np.ndarray,
    positions: np.ndarray,
    center: Sequence[float],
    planned: float,
    walls: Sequence[Wall] | None = None,
) -> float | None:
    """The diameter (m) a sized RVE that left the packing is shrunk to, or None to keep it flagged.

    The largest circle about the same ``center`` (2,) m, at most ``planned`` m, that lies inside
    the packing (`warpgrain.measure.packing.largest_inside_diameter`; ``positions`` (n, 2) m,
    ``type_of_grain`` (n,) int into ``types``), if it is at least `MIN_SHRUNK_RVE_DIAMETERS` mean
    equivalent grain diameters across; None otherwise (too few grains to be a sample).
    """
    tog = np.asarray(type_of_grain, dtype=np.int64).reshape(-1)
    reach = np.array([g.bounding_radius for g in types])[tog]
    d_fit = largest_inside_diameter(positions, reach, np.asarray(center, dtype=np.float64), planned, walls)
    d_grain = float(np.mean([g.equivalent_diameter for g in types]))
    return d_fit if d_fit >= MIN_SHRUNK_RVE_DIAMETERS * d_grain else None


def check_t_max(t_max: float) -> float:
    """``t_max`` as a float, or a `UserError` unless it is a positive, finite number of seconds."""
    try:
        t = float(t_max)
    except (TypeError, ValueError):
        raise UserError(f"--t-max must be a positive number of seconds, got {t_max!r}") from None
    if not (math.isfinite(t) and t > 0):
        raise UserError(f"--t-max must be a positive number of seconds, got {t_max}")
    return t


def engine_contact_tolerance(solver: Any) -> float | None:
    """The engine's bound on its penetration-depth error near a surface, m (``Solver.contact_tolerance``),
    used as the geometric contact count's gap tolerance; None when the engine does not state one
    (then `warpgrain.measure.packing.default_gap_tol` applies) or states no usable number."""
    tol = getattr(solver, "contact_tolerance", None)
    try:
        tol = None if tol is None else float(tol)
    except (TypeError, ValueError):
        return None
    return tol if tol is not None and math.isfinite(tol) and tol >= 0 else None


def rve_warning(result: dict[str, Any]) -> str:
    """The one-line stderr warning for a result whose RVE circle leaves the packing."""
    cx, cy = result["rve_center"]
    where = result["rve_limit"]
    beyond = f"reaches {result['rve_miss_m']:.3g} m " + (
        f"above the free surface (top grains at y = {result['surface_height_m']:.3g} m)"
        if where == "free surface"
        else f"through the {where}"
    )
    sizing = result.get("rve_sizing")
    fix = (
        "give a smaller --rve-diameter, or leave it out to size it with the box"
        if sizing == "given"
        else "pour more grains (this one is too small for a representative circle)"
    )
    return (
        f"warning: the RVE circle (D = {result['rve_diameter']:g} m about ({cx:.3g}, {cy:.3g}) m) leaves "
        f"the packing: it {beyond}; phi and Z are not bulk values (rve_inside false, rve_sizing "
        f"{sizing}); {fix}"
    )


def warn_rve_outside(result: dict[str, Any]) -> None:
    """Print `rve_warning` on stderr."""
    print(rve_warning(result), file=sys.stderr, flush=True)


def _one_repeat(args: tuple) -> dict[str, Any]:
    shapes, n, preset, seed, device, box, record_path, kwargs = args
    return run_pluviation(shapes, n, preset, seed, device, box, record_path, False, **kwargs)


SUMMARY_KEYS = (
    "phi",
    "phi_clipped",
    "Z",
    "n_in_rve",
    "Z_no_rattlers",
    "Z_geometric",
    "Z_geometric_no_rattlers",
    "rattler_fraction",
    "pairs_disagree",
)


def summarize_repeats(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Mean and (sample) standard deviation over repeats: ``{"phi_mean", "phi_std", ...}``, for the
    `SUMMARY_KEYS` every run has."""
    out: dict[str, Any] = {}
    for key in (k for k in SUMMARY_KEYS if all(k in r for r in runs)):
        vals = np.array([r[key] for r in runs], dtype=np.float64)
        out[f"{key}_mean"] = float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else float("nan")
        out[f"{key}_std"] = float(np.nanstd(vals, ddof=1)) if np.count_nonzero(np.isfinite(vals)) > 1 else 0.0
    return out


def run_repeats(
    shapes: Sequence[Grain] | Grain,
    n: int,
    preset: str | Preset = "paper",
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
    results under ``"repeats"``, ``steps``, ``sim_time_s`` and ``cpu_s`` summed over repeats, ``wall_s`` the
    wall-clock time of the whole call, and ``at_rest`` true only if every repeat came to rest.
    ``workers``: processes (default: min(repeats, usable cores)); 1 runs them in this process. The
    numbers do not depend on ``workers``: repeat i is the same pour (seed + i) wherever it runs.
    """
    repeats = int(repeats)
    if repeats < 1:
        raise UserError(f"--repeats must be at least 1, got {repeats}")
    if int(n) < 1:
        raise UserError(f"--n must be at least 1 grain, got {n}")
    name, _ = _preset(preset)  # fail early on an unknown preset
    check_t_max(kwargs.get("t_max", DEFAULT_T_MAX))
    box_wh = None if box is None else (_box_tuple(box) if hasattr(box, "width") else tuple(box))
    plan_scene(int(n), box_wh, kwargs.get("rve_diameter"), kwargs.get("scene_ref", RCA_SCENE))
    t0 = time.perf_counter()
    # One warning for the whole call, not one per repeat (repeats may run in other processes).
    kwargs = {**kwargs, "warn": False}
    jobs = [
        (shapes, n, preset, seed + i, device, box, record_path if i == 0 else None, kwargs)
        for i in range(repeats)
    ]
    workers = min(repeats, default_n_workers()) if workers is None else max(1, int(workers))
    if repeats == 1:
        one = {**kwargs, "warn": True}
        return run_pluviation(shapes, n, preset, seed, device, box, record_path, progress, **one)
    bar = _progress(progress, repeats)
    try:
        # The project's pool (`warpgrain.pool`): spawned workers that each start Warp for ``device``
        # first (no CUDA-driver notice on a CPU run), one worker in this process. Results come
        # back in repeat order whatever order they finished in; a failing repeat raises the first
        # failure in that order.
        with make_pool(workers, warp_device=device) as pool:
            runs = results_in_order(pool, _one_repeat, jobs,
                                    on_result=None if bar is None else lambda i, r: bar.update(1))
    finally:
        if bar is not None:
            bar.close()
    out: dict[str, Any] = {key: _nanmean([r[key] for r in runs]) for key in SUMMARY_KEYS}
    out.update(summarize_repeats(runs))
    first = runs[0]
    outside = [r for r in runs if not r["rve_inside"]]
    sizings = sorted({r["rve_sizing"] for r in runs})
    out.update(
        {
            "n_grains": first["n_grains"],
            "rve_diameter": first["rve_diameter"],
            "rve_diameter_planned": first["rve_diameter_planned"],
            "rve_inside": not outside,
            "rve_miss_m": float(max(r["rve_miss_m"] for r in runs)),
            "rve_sizing": sizings[0] if len(sizings) == 1 else ",".join(sizings),
            "gap_tol": first["gap_tol"],
            "gap_tol_source": first["gap_tol_source"],
            "scene": first["scene"],
            "steps": int(sum(r["steps"] for r in runs)),
            "sim_time_s": float(sum(r["sim_time_s"] for r in runs)),
            "cpu_s": float(sum(r["cpu_s"] for r in runs)),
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
    if outside:
        worst = max(outside, key=lambda r: r["rve_miss_m"])
        print(f"{rve_warning(worst)} [{len(outside)} of {repeats} repeats; worst: seed {worst['seed']}]",
              file=sys.stderr, flush=True)
    return out


def _nanmean(values: Sequence[float]) -> float:
    vals = np.asarray(values, dtype=np.float64)
    return float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else float("nan")


def _progress(enabled: bool, total: int) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="repeats")
