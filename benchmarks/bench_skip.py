"""What the engine skips when a scene does not need it: time saved, results unchanged.

    python benchmarks/bench_skip.py [--n 300] [--steps 1000] [--blocks 5] [--rows ROW,ROW]
                                    [--force] [--out benchmarks/results/bench_skip]

Rows (``--rows``, default all; finished rows are kept in the JSON and skipped unless ``--force``,
so an interrupted run resumes):

- ``friction``: a frictionless settled packing stepped with the mu = 0 kernels (no tangential
  history) and with the general frictional kernels at mu = 0 (``Model(..., specialise=
  {"single_type"})``, a benchmark-only hook). Same numbers expected, bit for bit.
- ``types``: a settled packing whose one shape is registered once, and as 10 identical types
  (grains assigned round-robin): one level set and no per-grain type lookups against ten.
- ``record``: one pour to rest from the paper's gas state, three ways: `Solver.run` alone (then
  contacts and `measure_packing`, timed apart), `run_pluviation(record_path=None)` and
  `run_pluviation` writing a rerun recording.
- ``graph``: a settled packing advanced by `Solver.run` (chunks of launches replayed as Warp
  graphs), by `Solver.run` with graph capture turned off (the same launches issued from Python),
  and by calling `Solver.step` once per step.
- ``walls``: a settled packing falling freely without walls (the wall kernel is never launched)
  against the same packing with three walls far away (launched, never touched).
- ``sleep_code``: a settled packing with sleep off, with the sleep code compiled out (what every
  scene without sleep gets) and compiled in (``specialise`` without "no_sleep").
- ``sleep_settled``: a settled packing stepped with every grain asleep and without sleep.
- ``sleep_drop``: one disk dropped from 20 m onto the settled packing, sleeping or not, until the
  packing is at rest again: time, and how far the two final packings are apart.
- ``sleep``: pours of ``--sleep-n`` disks (900) with the ``fast`` preset from ``--sleep-seeds``
  seeds, without sleep and with each of `SLEEP_SETTINGS`: time to rest (wall, CPU, steps), phi
  and Z (mean and spread over seeds); the difference of the means with its error bar.

Per-step rows time ``--blocks`` blocks of ``--steps`` steps per variant, variants interleaved
(A B A B ...) so that the load of this shared machine hits them alike, after a warm-up that
compiles the kernels and records the graphs; they report the median and spread (min, max) of
ms/step over blocks, wall (time.perf_counter) and CPU (time.process_time). Results: final
positions, angles, velocities compared bit for bit, phi (Voronoi, `measure_packing`) and Z.

Scenes: disks of area 6 m^2 (100 nodes, 48 x 48 level set) in the paper's 108 m box, the
``fast`` preset (mu 0.5, or 0 for the frictionless row), ``--n`` grains (300) poured from the
paper's gas state to rest ("settled packing"). Writes ``OUT.json`` and ``OUT.md`` atomically
after each row (machine, device, load average, command).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from warpgrain.paths import write_text_atomic

ROWS = ("friction", "types", "record", "graph", "walls", "sleep_code", "sleep_settled", "sleep_drop", "sleep")


# ---------------------------------------------------------------------- helpers
def disk():
    from warpgrain.sim.scenes import disk_grain

    return disk_grain(1.0).scaled_to_area(6.0)


def material(mu: float = 0.5, **changes: Any):
    from warpgrain.sim import get_preset

    return get_preset("fast").replace(mu=mu, **changes)


def settle(n: int, mat, seed: int = 0, t_max: float = 60.0) -> dict[str, Any]:
    """Pour n disks to rest; the final snapshot (numpy) and the pour's numbers."""
    from warpgrain.sim import Solver
    from warpgrain.sim.scenes import pluviation

    model, state = pluviation([disk()], n, seed=seed, params=mat)
    solver = Solver(model)
    t0, c0 = time.perf_counter(), time.process_time()
    rep = solver.run(state, t_max=t_max, until_rest=True)
    snap = state.numpy()
    return {
        "snap": snap,
        "at_rest": rep.at_rest,
        "steps": rep.steps,
        "sim_time_s": rep.sim_time_s,
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
    }


def packing_numbers(model, solver, state) -> dict[str, float]:
    """phi (Voronoi, in the RVE) and Z of a state."""
    from warpgrain.experiment.run import model_walls
    from warpgrain.measure.packing import measure_packing

    snap = state.numpy()
    pairs = np.asarray(solver.contact_pairs(state), dtype=np.int64).reshape(-1, 2)
    m = measure_packing(list(model.grain_types), snap["positions"], snap["angles"], pairs,
                        np.asarray(model.type_of_grain, dtype=np.int64), rve_diameter=50.0,
                        walls=model_walls(model))
    return {"phi": float(m.phi), "Z": float(m.Z), "Z_all": 2.0 * len(pairs) / model.n_grains}


def compare(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, Any]:
    """Bitwise identity and largest differences of two snapshots (state.numpy())."""
    same = all(np.array_equal(a[k], b[k]) for k in ("positions", "angles", "velocities", "omegas"))
    return {
        "identical_bits": bool(same),
        "max_abs_dpos_m": float(np.abs(a["positions"] - b["positions"]).max()),
        "max_abs_dangle_rad": float(np.abs(a["angles"] - b["angles"]).max()),
    }


def stats(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def interleaved(variants: dict[str, Callable[[int], None]], steps: int, blocks: int) -> dict[str, Any]:
    """Time ``blocks`` blocks of ``steps`` steps of each variant, interleaved; ms/step stats."""
    wall: dict[str, list[float]] = {k: [] for k in variants}
    cpu: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(blocks):
        for name, advance in variants.items():
            t0, c0 = time.perf_counter(), time.process_time()
            advance(steps)
            wall[name].append(1e3 * (time.perf_counter() - t0) / steps)
            cpu[name].append(1e3 * (time.process_time() - c0) / steps)
    return {k: {"ms_per_step_wall": stats(wall[k]), "ms_per_step_cpu": stats(cpu[k])} for k in variants}


def run_advance(solver, state) -> Callable[[int], None]:
    def advance(n: int) -> None:
        solver.run(state, max_steps=n, until_rest=False)

    return advance


def saving(times: dict[str, Any], fast: str, slow: str) -> dict[str, float]:
    """Relative saving of ``fast`` over ``slow`` (median ms/step), wall and CPU."""
    out = {}
    for kind in ("wall", "cpu"):
        f = times[fast][f"ms_per_step_{kind}"]["median"]
        s = times[slow][f"ms_per_step_{kind}"]["median"]
        out[f"saving_{kind}_pct"] = 100.0 * (s - f) / s
    return out


def model_from(snap, shapes, types, mat, walls=(), box=None, **kw):
    from warpgrain.sim import Model

    model = Model(shapes, types, mat, walls=walls, box=box, **kw)
    state = model.state(snap["positions"], snap["angles"], snap["velocities"], snap["omegas"])
    return model, state


# ---------------------------------------------------------------------- rows
def timed_pair(runs, out, args, fast: str, slow: str, scene: str, numbers=packing_numbers) -> dict[str, Any]:
    """A row's two warmed variants ``runs`` {name: (model, solver, state)}: time them interleaved,
    add ``numbers(model, solver, state)`` to ``out[name]``, and compare their final states."""
    times = interleaved({k: run_advance(s, st) for k, (_, s, st) in runs.items()}, args.steps, args.blocks)
    snaps = {k: st.numpy() for k, (_, _, st) in runs.items()}
    for k, (model, solver, state) in runs.items():
        out[k].update(times[k])
        out[k].update(numbers(model, solver, state))
    return {"scene": scene, "variants": out, **saving(times, fast, slow),
            "result": compare(snaps[fast], snaps[slow])}


def row_friction(args, cache) -> dict[str, Any]:
    from warpgrain.sim import Box, Solver

    mat = material(mu=0.0)
    base = cache.setdefault("settled_mu0", settle(args.n, mat, seed=args.seed))
    snap = base["snap"]
    out = {}
    runs = {}
    for name, spec in (("mu0_kernels", True), ("general_frictional_kernels", {"single_type"})):
        model, state = model_from(snap, [disk()], np.zeros(args.n, np.int32), mat, box=Box(108.0, 402.0),
                                  specialise=spec)
        solver = Solver(model)
        solver.run(state, max_steps=args.warm, until_rest=False)
        runs[name] = (model, solver, state)
        out[name] = {"frictional_kernels": model.frictional}
    scene = f"{args.n} disks, fast preset with mu = 0, settled ({base['steps']} steps to rest), box"
    return timed_pair(runs, out, args, "mu0_kernels", "general_frictional_kernels", scene)


def row_types(args, cache) -> dict[str, Any]:
    from warpgrain.sim import Box, Solver

    mat = material()
    base = cache.setdefault("settled", settle(args.n, mat, seed=args.seed))
    snap = base["snap"]
    g = disk()
    runs = {}
    out = {}
    for name, shapes, types in (
        ("one_type", [g], np.zeros(args.n, np.int32)),
        ("ten_identical_types", [g] * 10, np.arange(args.n, dtype=np.int32) % 10),
    ):
        model, state = model_from(snap, shapes, types, mat, box=Box(108.0, 402.0))
        solver = Solver(model)
        solver.run(state, max_steps=args.warm, until_rest=False)
        runs[name] = (model, solver, state)
        out[name] = {"single_type_kernels": model.single_type,
                     "level_set_values": int(model.geometry.ls.shape[0])}
    scene = f"{args.n} disks, fast preset, settled ({base['steps']} steps to rest), box"
    return timed_pair(runs, out, args, "one_type", "ten_identical_types", scene)


def row_record(args, cache) -> dict[str, Any]:
    from warpgrain.experiment.run import model_walls, run_pluviation
    from warpgrain.measure.packing import measure_packing
    from warpgrain.sim import Solver
    from warpgrain.sim.scenes import pluviation

    mat = material()
    g = disk()
    n = args.n
    # warm: compile everything and import the recorder once
    model, state = pluviation([g], n, seed=args.seed + 1, params=mat)
    Solver(model).run(state, max_steps=256, until_rest=False)
    import warpgrain.record  # noqa: F401

    def plain() -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        t0, c0 = time.perf_counter(), time.process_time()
        model, state = pluviation([g], n, seed=args.seed, params=mat)
        solver = Solver(model)
        rep = solver.run(state, t_max=60.0, until_rest=True)
        t1, c1 = time.perf_counter(), time.process_time()
        snap = state.numpy()
        pairs = np.asarray(solver.contact_pairs(state), dtype=np.int64).reshape(-1, 2)
        m = measure_packing([g], snap["positions"], snap["angles"], pairs,
                            model.type_of_grain.astype(np.int64), rve_diameter=50.0, walls=model_walls(model))
        t2, c2 = time.perf_counter(), time.process_time()
        return {"wall_s": t2 - t0, "cpu_s": c2 - c0, "run_wall_s": t1 - t0, "run_cpu_s": c1 - c0,
                "steps": rep.steps, "at_rest": rep.at_rest, "phi": float(m.phi), "Z": float(m.Z)}, snap

    def pluviate(path: str | None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        t0, c0 = time.perf_counter(), time.process_time()
        r = run_pluviation([g], n, preset=mat, seed=args.seed, record_path=path, keep_packing=True)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        pk = r["packing"]
        return {"wall_s": wall, "cpu_s": cpu, "steps": r["steps"], "at_rest": r["at_rest"], "phi": r["phi"],
                "Z": r["Z"], "record_bytes": os.path.getsize(path) if path else 0}, pk

    runs: dict[str, list[dict[str, Any]]] = {"solver_run": [], "run_pluviation_no_record": [],
                                             "run_pluviation_recording": []}
    results: dict[str, Any] = {}
    ref = None
    with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
        for rep_i in range(args.record_repeats):  # interleaved, so the machine's load hits all alike
            r, ref_snap = plain()
            runs["solver_run"].append(r)
            ref = ref_snap if ref is None else ref
            for name, path in (("run_pluviation_no_record", None),
                               ("run_pluviation_recording", os.path.join(tmp, f"pour{rep_i}.rrd"))):
                r, pk = pluviate(path)
                runs[name].append(r)
                last_pk = pk
                res = compare(ref, {"positions": pk["positions"], "angles": pk["angles"],
                                    "velocities": ref["velocities"], "omegas": ref["omegas"]})
                res["same_steps"] = r["steps"] == runs["solver_run"][0]["steps"]
                results[name] = res
    # The rest rule is checked at the end of each chunk of steps, and a callback ends chunks at
    # its multiples: a recorded pour may stop a few steps earlier or later. The same number of
    # steps without a recording must give the recording's final state bit for bit.
    rec_steps = runs["run_pluviation_recording"][-1]["steps"]
    model, state = pluviation([g], n, seed=args.seed, params=mat)
    Solver(model).run(state, max_steps=rec_steps, until_rest=False)
    same = compare({"positions": last_pk["positions"], "angles": last_pk["angles"],
                    "velocities": np.zeros((n, 2)), "omegas": np.zeros(n)},
                   {"positions": state.numpy()["positions"], "angles": state.numpy()["angles"],
                    "velocities": np.zeros((n, 2)), "omegas": np.zeros(n)})
    results["run_pluviation_recording"]["same_steps_without_recording"] = same
    out: dict[str, Any] = {}
    for name, rs in runs.items():
        v = {key: rs[0][key] for key in rs[0] if key not in ("wall_s", "cpu_s", "run_wall_s", "run_cpu_s")}
        for key in ("wall_s", "cpu_s", "run_wall_s", "run_cpu_s"):
            if key in rs[0]:
                v[key] = min(x[key] for x in rs)  # the least disturbed repeat
                v[key + "_all"] = [x[key] for x in rs]
        v["ms_per_step_wall"] = 1e3 * v["wall_s"] / v["steps"]
        v["ms_per_step_cpu"] = 1e3 * v["cpu_s"] / v["steps"]
        out[name] = v
    base = out["solver_run"]
    return {
        "scene": f"{n} disks, fast preset, pour from the paper's gas state to rest (seed {args.seed}), "
                 f"{args.record_repeats} repeats interleaved (times: the smallest)",
        "variants": out,
        # whole pours: scene, solver, run to rest, contacts and measure_packing in each
        "overhead_pct_wall": {k: 100.0 * (out[k]["wall_s"] / base["wall_s"] - 1)
                              for k in out if k != "solver_run"},
        "overhead_pct_cpu": {k: 100.0 * (out[k]["cpu_s"] / base["cpu_s"] - 1)
                             for k in out if k != "solver_run"},
        "overhead_ms_per_step_pct_cpu": {k: 100.0 * (out[k]["ms_per_step_cpu"] / base["ms_per_step_cpu"] - 1)
                                         for k in out if k != "solver_run"},
        "result": results,
        "note": "solver_run: pluviation + Solver.run to rest + contact_pairs + measure_packing (what "
                "run_pluviation does, by hand). result: final positions and angles against it (velocities "
                "are not compared: run_pluviation does not return them)",
    }


def row_graph(args, cache) -> dict[str, Any]:
    from warpgrain.sim import Box, Solver

    mat = material()
    base = cache.setdefault("settled", settle(args.n, mat, seed=args.seed))
    snap = base["snap"]
    runs = {}
    advance = {}
    for name in ("run_graphs", "run_no_graphs", "step_per_step"):
        model, state = model_from(snap, [disk()], np.zeros(args.n, np.int32), mat, box=Box(108.0, 402.0))
        solver = Solver(model, record_graphs=name != "run_no_graphs")
        if name == "step_per_step":
            other = state.twin()
            pair = [state, other]

            def adv(n: int, solver=solver, pair=pair) -> None:
                for _ in range(n):
                    solver.step(pair[0], pair[1])
                    pair.reverse()

            adv(args.warm)
        else:
            adv = run_advance(solver, state)
            adv(args.warm)
        runs[name] = (model, solver, state)
        advance[name] = adv
    times = interleaved(advance, args.steps, args.blocks)  # steps even: step_per_step ends in `state`
    snaps = {k: st.numpy() for k, (_, _, st) in runs.items()}
    out = {}
    for k, (model, solver, state) in runs.items():
        out[k] = dict(times[k])
        out[k]["pair_rebuilds"] = state.contacts.builds
        out[k].update(packing_numbers(model, solver, state))
    return {
        "scene": f"{args.n} disks, fast preset, settled ({base['steps']} steps to rest), box",
        "variants": out,
        **saving(times, "run_graphs", "step_per_step"),
        "graphs_vs_no_graphs": saving(times, "run_graphs", "run_no_graphs"),
        "result": {"run_no_graphs": compare(snaps["run_graphs"], snaps["run_no_graphs"]),
                   "step_per_step": compare(snaps["run_graphs"], snaps["step_per_step"])},
    }


def row_walls(args, cache) -> dict[str, Any]:
    from warpgrain.sim import HalfPlane, Solver

    mat = material()
    base = cache.setdefault("settled", settle(args.n, mat, seed=args.seed))
    snap = base["snap"]
    # without walls the packing falls freely (and relaxes); three walls far away never touch it
    far = [HalfPlane((0.0, -1000.0), (0.0, 1.0)), HalfPlane((-1000.0, 0.0), (1.0, 0.0)),
           HalfPlane((1108.0, 0.0), (-1.0, 0.0))]
    runs = {}
    out = {}
    for name, walls in (("no_walls", ()), ("three_far_walls", far)):
        model, state = model_from(snap, [disk()], np.zeros(args.n, np.int32), mat, walls=walls)
        solver = Solver(model)
        solver.run(state, max_steps=args.warm, until_rest=False)
        runs[name] = (model, solver, state)
        out[name] = {"walls": model.n_walls}
    scene = f"{args.n} disks, fast preset, a settled packing falling freely (no floor)"
    return timed_pair(runs, out, args, "no_walls", "three_far_walls", scene,
                      numbers=lambda model, solver, state: {
                          "Z_all": 2.0 * len(solver.contact_pairs(state)) / model.n_grains})


def row_sleep_code(args, cache) -> dict[str, Any]:
    from warpgrain.sim import Box, Solver

    mat = material()
    base = cache.setdefault("settled", settle(args.n, mat, seed=args.seed))
    snap = base["snap"]
    runs = {}
    out = {}
    for name, spec in (("no_sleep_code", True), ("sleep_code_compiled_in", {"frictionless", "single_type"})):
        model, state = model_from(snap, [disk()], np.zeros(args.n, np.int32), mat, box=Box(108.0, 402.0),
                                  specialise=spec)
        solver = Solver(model)
        solver.run(state, max_steps=args.warm, until_rest=False)
        runs[name] = (model, solver, state)
        out[name] = {"sleep_kernels": model.sleeping}
    scene = (f"{args.n} disks, fast preset (sleep off: sleep_speed 0), settled ({base['steps']} steps "
             "to rest), box")
    return timed_pair(runs, out, args, "no_sleep_code", "sleep_code_compiled_in", scene)


def row_sleep_settled(args, cache) -> dict[str, Any]:
    from warpgrain.sim import Box, Solver

    mat = material()
    base = cache.setdefault("settled", settle(args.n, mat, seed=args.seed))
    snap = base["snap"]
    runs = {}
    out = {}
    for name, m in (("sleep", mat.replace(**SLEEP_SETTINGS["0.01_0.25"])), ("no_sleep", mat)):
        model, state = model_from(snap, [disk()], np.zeros(args.n, np.int32), m, box=Box(108.0, 402.0))
        solver = Solver(model)
        # long enough for every grain that is still to fall asleep (sleep_time, twice)
        warm = args.warm + 2 * int(np.ceil(m.sleep_time / solver.dt))
        solver.run(state, max_steps=warm + warm % 2, until_rest=False)
        runs[name] = (model, solver, state)
        out[name] = {"warm_steps": warm}

    def numbers(model, solver, state) -> dict[str, Any]:
        rep = solver.run(state, max_steps=2, until_rest=False)
        return {"sleeping": int(np.count_nonzero(state.sleeping())),
                "node_checks_per_step": rep.node_checks / rep.steps,
                "skipped_per_step": rep.skipped / rep.steps,
                **packing_numbers(model, solver, state)}

    scene = (f"{args.n} disks, fast preset, settled ({base['steps']} steps to rest), box; sleep "
             f"{SLEEP_SETTINGS['0.01_0.25']}")
    return timed_pair(runs, out, args, "sleep", "no_sleep", scene, numbers=numbers)


def row_sleep_drop(args, cache) -> dict[str, Any]:
    from warpgrain.sim import Box, Solver

    mat = material()
    base = cache.setdefault("settled", settle(args.n, mat, seed=args.seed))
    snap = base["snap"]
    top = float(snap["positions"][:, 1].max())
    extra = {"positions": np.array([[54.0, top + 20.0]]), "angles": np.zeros(1),
             "velocities": np.zeros((1, 2)), "omegas": np.zeros(1)}
    both = {k: np.concatenate([snap[k], extra[k]]) for k in snap}
    out = {}
    finals = {}
    for name, m in (("sleep", mat.replace(**SLEEP_SETTINGS["0.01_0.25"])), ("no_sleep", mat)):
        model, state = model_from(both, [disk()], np.zeros(args.n + 1, np.int32), m, box=Box(108.0, 402.0))
        solver = Solver(model)
        Solver(model, dt=solver.dt).run(state.copy(), max_steps=64, until_rest=False)  # compile, record
        t0, c0 = time.perf_counter(), time.process_time()
        pre = solver.run(state, t_max=1.8, until_rest=False)  # the disk falls (2 s to the pile)
        rep = solver.run(state, t_max=30.0, until_rest=True)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        finals[name] = state.numpy()
        out[name] = {"wall_s": wall, "cpu_s": cpu, "steps": pre.steps + rep.steps, "at_rest": rep.at_rest,
                     "sleeping_before_impact": pre.sleeping, "node_checks": pre.node_checks + rep.node_checks,
                     "ms_per_step_wall": 1e3 * wall / (pre.steps + rep.steps),
                     "ms_per_step_cpu": 1e3 * cpu / (pre.steps + rep.steps),
                     "dropped_disk_final_y": float(finals[name]["positions"][-1, 1])}
        out[name].update(packing_numbers(model, solver, state))
    a, b = out["sleep"], out["no_sleep"]
    res = compare(finals["sleep"], finals["no_sleep"])
    res["max_abs_dpos_pile_m"] = float(np.abs(finals["sleep"]["positions"][:-1]
                                              - finals["no_sleep"]["positions"][:-1]).max())
    return {
        "scene": f"the settled packing of {args.n} disks (fast preset) and one more disk dropped from 20 m "
                 f"above it, run until at rest again; sleep {SLEEP_SETTINGS['0.01_0.25']}",
        "variants": out,
        "saving_wall_pct": 100.0 * (1.0 - a["wall_s"] / b["wall_s"]),
        "saving_cpu_pct": 100.0 * (1.0 - a["cpu_s"] / b["cpu_s"]),
        "result": res,
    }


def row_sleep(args, cache) -> dict[str, Any]:
    from warpgrain.sim import Solver
    from warpgrain.sim.scenes import pluviation

    n = args.sleep_n
    g = disk()
    out: dict[str, Any] = {}
    base = material()
    variants = [("no_sleep", base)] + [(f"sleep_{k}", base.replace(**v)) for k, v in SLEEP_SETTINGS.items()]
    for name, mat in variants:
        # warm (compile) on a throw-away copy
        model, state = pluviation([g], n, seed=args.seed + 1, params=mat)
        Solver(model).run(state, max_steps=256, until_rest=False)
        phis, zs, walls, cpus, steps, rests = [], [], [], [], [], []
        for seed in range(args.seed, args.seed + args.sleep_seeds):
            model, state = pluviation([g], n, seed=seed, params=mat)
            solver = Solver(model)
            t0, c0 = time.perf_counter(), time.process_time()
            rep = solver.run(state, t_max=60.0, until_rest=True)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            steps.append(rep.steps)
            rests.append(rep.at_rest)
            pk = packing_numbers(model, solver, state)
            phis.append(pk["phi"])
            zs.append(pk["Z"])
            print(f"  sleep row: {name} seed {seed}: {walls[-1]:.1f} s wall, {cpus[-1]:.1f} s CPU, "
                  f"{rep.steps} steps, phi {pk['phi']:.4f}, Z {pk['Z']:.3f}", file=sys.stderr, flush=True)
        out[name] = {
            "material": {k: getattr(mat.solver, k) for k in ("sleep_speed", "sleep_time", "sleep_force")},
            "wall_s": walls, "cpu_s": cpus, "steps": steps, "at_rest": rests, "phi": phis, "Z": zs,
            "wall_s_mean": float(np.mean(walls)), "cpu_s_mean": float(np.mean(cpus)),
            "phi_mean": float(np.mean(phis)),
            "phi_std": float(np.std(phis, ddof=1)) if len(phis) > 1 else 0.0,
            "Z_mean": float(np.mean(zs)),
            "Z_std": float(np.std(zs, ddof=1)) if len(zs) > 1 else 0.0,
        }
    return {
        "scene": f"{n} disks, fast preset, pour to rest, seeds "
                 f"{args.seed}..{args.seed + args.sleep_seeds - 1}",
        "variants": out,
        "against_no_sleep": sleep_comparison(out),
    }


def sleep_comparison(out: dict[str, Any]) -> dict[str, Any]:
    """Each sleep variant against no sleep: savings, and phi / Z differences with error bars, both
    unpaired (difference of the means) and paired (same seeds: mean of the per-seed differences)."""
    b = out["no_sleep"]
    n_seeds = len(b["phi"])
    compared = {}
    for name in out:
        if name == "no_sleep":
            continue
        a = out[name]
        dphi = np.asarray(a["phi"]) - np.asarray(b["phi"])
        dz = np.asarray(a["Z"]) - np.asarray(b["Z"])
        compared[name] = {
            "saving_wall_pct": 100.0 * (1.0 - a["wall_s_mean"] / b["wall_s_mean"]),
            "saving_cpu_pct": 100.0 * (1.0 - a["cpu_s_mean"] / b["cpu_s_mean"]),
            "saving_steps_pct": 100.0 * (1.0 - np.mean(a["steps"]) / np.mean(b["steps"])),
            "dphi": a["phi_mean"] - b["phi_mean"],
            "dZ": a["Z_mean"] - b["Z_mean"],
            # error bar of a difference of two means over the seeds
            "dphi_err": float(np.hypot(a["phi_std"], b["phi_std"]) / np.sqrt(n_seeds)),
            "dZ_err": float(np.hypot(a["Z_std"], b["Z_std"]) / np.sqrt(n_seeds)),
            "dphi_per_seed": dphi.tolist(),
            "dZ_per_seed": dz.tolist(),
            "dphi_paired_err": float(np.std(dphi, ddof=1) / np.sqrt(n_seeds)) if n_seeds > 1 else math.nan,
            "dZ_paired_err": float(np.std(dz, ddof=1) / np.sqrt(n_seeds)) if n_seeds > 1 else math.nan,
        }
    return compared


SLEEP_SETTINGS: dict[str, dict[str, float]] = {
    "0.01_0.25": {"sleep_speed": 0.01, "sleep_time": 0.25},  # the rest criterion's speed and time
    "0.05_0.1": {"sleep_speed": 0.05, "sleep_time": 0.1},  # eager
}
"""Solver-setting changes of the ``sleep`` row's variants (sleep_force: the default 0.1)."""

ROW_FUNCS = {"friction": row_friction, "types": row_types, "record": row_record, "graph": row_graph,
             "walls": row_walls, "sleep_code": row_sleep_code, "sleep_settled": row_sleep_settled,
             "sleep_drop": row_sleep_drop, "sleep": row_sleep}


# ---------------------------------------------------------------------- output
def fmt_ms(v: dict[str, Any], kind: str) -> str:
    s = v.get(f"ms_per_step_{kind}")
    if isinstance(s, dict):
        return f"{s['median']:.3f} ({s['min']:.3f}-{s['max']:.3f})"
    if isinstance(s, (int, float)):
        return f"{s:.3f}"
    return ""


def markdown(result: dict[str, Any]) -> str:
    lines = [
        "# bench_skip: what the engine skips when a scene does not need it",
        "",
        "Commands: " + "; ".join(f"`{c}`" for c in result.get("commands", [result["command"]])) + "  ",
        f"Machine: {result['machine']}; device {result['device']}; load average at start "
        f"{', '.join(f'{x:.2f}' for x in result['load_average_start'])}, at end "
        f"{', '.join(f'{x:.2f}' for x in result.get('load_average_end', [float('nan')] * 3))}; "
        f"Python {result['python']}, Warp {result['warp']}.",
        "",
        "ms/step: median (min-max) over interleaved blocks, wall (perf_counter) and CPU (process_time).",
        "",
        "## Summary",
        "",
        "| row | skipped work (fast) vs general (slow) | saving wall | saving CPU | results |",
        "|---|---|---|---|---|",
    ]
    for name in ROWS:
        row = result["rows"].get(name)
        if row is None:
            continue
        lines += summary_lines(name, row)
    lines += [""]
    for name in ROWS:
        row = result["rows"].get(name)
        if row is None:
            continue
        lines += [f"## {name}", "", f"Scene: {row['scene']}.  ", f"Command: `{row.get('command', '')}`", ""]
        if name in ("record", "sleep", "sleep_drop"):
            lines += ["| variant | wall s | CPU s | steps | ms/step wall | ms/step CPU | phi | Z |",
                      "|---|---|---|---|---|---|---|---|"]
            for k, v in row["variants"].items():
                if name == "sleep":
                    lines.append(
                        f"| {k} | {v['wall_s_mean']:.1f} | {v['cpu_s_mean']:.1f} | "
                        f"{int(np.mean(v['steps']))} | {1e3 * v['wall_s_mean'] / np.mean(v['steps']):.3f} | "
                        f"{1e3 * v['cpu_s_mean'] / np.mean(v['steps']):.3f} | "
                        f"{v['phi_mean']:.4f} +- {v['phi_std']:.4f} | "
                        f"{v['Z_mean']:.3f} +- {v['Z_std']:.3f} |")
                else:
                    lines.append(f"| {k} | {v['wall_s']:.2f} | {v['cpu_s']:.2f} | {v['steps']} | "
                                 f"{v['ms_per_step_wall']:.3f} | {v['ms_per_step_cpu']:.3f} | "
                                 f"{v['phi']:.4f} | {v['Z']:.3f} |")
        else:
            lines += ["| variant | ms/step wall | ms/step CPU | phi | Z |", "|---|---|---|---|---|"]
            for k, v in row["variants"].items():
                phi = f"{v['phi']:.4f}" if "phi" in v else ""
                z = f"{v['Z']:.3f}" if "Z" in v else f"{v.get('Z_all', float('nan')):.3f} (all)"
                lines.append(f"| {k} | {fmt_ms(v, 'wall')} | {fmt_ms(v, 'cpu')} | {phi} | {z} |")
        lines.append("")
        extra = {k: v for k, v in row.items() if k not in ("scene", "variants", "command", "settings")}
        lines += ["```", json.dumps(extra, indent=1), "```", ""]
    return "\n".join(lines) + "\n"


SUMMARY_WHAT = {
    "friction": "mu = 0 kernels vs general frictional kernels at mu = 0",
    "types": "one type vs the same grain as 10 types",
    "graph": "Solver.run (graph replay) vs Solver.step per step",
    "walls": "no walls (no wall kernel) vs 3 walls never touched",
    "sleep_code": "sleep compiled out vs compiled in (sleep off)",
    "sleep_settled": "settled packing asleep vs awake (ms/step)",
    "sleep_drop": "a disk dropped on the sleeping vs awake packing, to rest again (whole run)",
}


def _bits(res: dict[str, Any]) -> str:
    if res.get("identical_bits"):
        return "identical bits"
    return f"differ: max |dx| {res.get('max_abs_dpos_m', float('nan')):.3g} m"


def summary_lines(name: str, row: dict[str, Any]) -> list[str]:
    """Summary table rows of one benchmark row."""
    if name in SUMMARY_WHAT:
        res = row["result"] if "identical_bits" in row["result"] else row["result"]["step_per_step"]
        lines = [f"| {name} | {SUMMARY_WHAT[name]} | {row['saving_wall_pct']:.1f} % | "
                 f"{row['saving_cpu_pct']:.1f} % | {_bits(res)} |"]
        if name == "graph":
            g = row["graphs_vs_no_graphs"]
            lines.append(f"| graph | graph replay vs the same launches from Python | "
                         f"{g['saving_wall_pct']:.1f} % | {g['saving_cpu_pct']:.1f} % | "
                         f"{_bits(row['result']['run_no_graphs'])} |")
        return lines
    if name == "record":
        v = row["variants"]
        lines = []
        for k in ("run_pluviation_no_record", "run_pluviation_recording"):
            res = row["result"][k]
            txt = _bits(res)
            if not res["identical_bits"]:
                txt = (f"stopped at step {v[k]['steps']} (not {v['solver_run']['steps']}): "
                       f"phi {v[k]['phi']:.4f} vs {v['solver_run']['phi']:.4f}, "
                       f"Z {v[k]['Z']:.3f} vs {v['solver_run']['Z']:.3f}")
                same = res.get("same_steps_without_recording")
                if same is not None:
                    txt += f"; the same steps without a recording: {_bits(same)}"
            lines.append(f"| record | by hand (Solver.run + measure) vs {k}, whole pour (ms/step) | "
                         f"{-row['overhead_pct_wall'][k]:.1f} % | {-row['overhead_pct_cpu'][k]:.1f} % "
                         f"({-row['overhead_ms_per_step_pct_cpu'][k]:.1f} %) | {txt} |")
        return lines
    if name == "sleep":
        lines = []
        for k, c in row["against_no_sleep"].items():
            lines.append(f"| sleep | {k} vs no sleep (time to rest) | {c['saving_wall_pct']:.1f} % | "
                         f"{c['saving_cpu_pct']:.1f} % | dphi {c['dphi']:+.5f} +- {c['dphi_err']:.4f} "
                         f"(paired +- {c.get('dphi_paired_err', float('nan')):.5f}), dZ {c['dZ']:+.3f} +- "
                         f"{c['dZ_err']:.3f} (paired +- {c.get('dZ_paired_err', float('nan')):.3f}); "
                         f"seed-to-seed spread phi {row['variants']['no_sleep']['phi_std']:.4f} |")
        return lines
    return []


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300, help="grains of the settled packing and of the pour")
    ap.add_argument("--steps", type=int, default=1000, help="steps per timed block (even)")
    ap.add_argument("--blocks", type=int, default=5, help="timed blocks per variant")
    ap.add_argument("--warm", type=int, default=256, help="untimed steps before timing (even)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--record-repeats", type=int, default=2, help="pours per variant of the record row")
    ap.add_argument("--sleep-n", type=int, default=900, help="grains of the sleep row's pour")
    ap.add_argument("--sleep-seeds", type=int, default=3, help="seeds of the sleep row")
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--force", action="store_true", help="redo rows already in the JSON")
    ap.add_argument("--out", default="benchmarks/results/bench_skip")
    ap.add_argument("--tmp", default=None, help="folder for the temporary recording")
    ap.add_argument("--md-only", action="store_true", help="only rewrite OUT.md from OUT.json")
    args = ap.parse_args(argv)
    if args.md_only:
        out = Path(args.out)
        result = json.loads(out.with_suffix(".json").read_text())
        write_text_atomic(out.with_suffix(".md"), markdown(result))
        return result
    args.steps += args.steps % 2
    args.warm += args.warm % 2
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    bad = [r for r in rows if r not in ROWS]
    if bad:
        ap.error(f"unknown rows {bad}; choose from {', '.join(ROWS)}")

    import warp as wp

    from warpgrain.sim.model import init_warp

    init_warp()
    out = Path(args.out)
    jpath = out.with_suffix(".json")
    result: dict[str, Any] = {}
    if jpath.exists():
        result = json.loads(jpath.read_text())
    result.update({
        "benchmark": "bench_skip",
        "command": " ".join(shlex.quote(a) for a in [sys.executable.split("/")[-1], *sys.argv]),
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, "
                   f"{platform.node()}".replace("  ", " "),
        "device": "cpu",
        "load_average_start": list(os.getloadavg()),
        "python": sys.version.split()[0],
        "warp": wp.config.version,
        "settings": {k: getattr(args, k) for k in ("n", "steps", "blocks", "warm", "seed", "record_repeats",
                                                   "sleep_n", "sleep_seeds")},
    })
    result.setdefault("rows", {})
    result.setdefault("commands", [])
    if result["command"] not in result["commands"]:
        result["commands"].append(result["command"])
    cache: dict[str, Any] = {}
    for name in rows:
        if name in result["rows"] and not args.force:
            print(f"{name}: done already (--force to redo)", file=sys.stderr)
            continue
        t0, c0 = time.perf_counter(), time.process_time()
        load0 = list(os.getloadavg())
        row = ROW_FUNCS[name](args, cache)
        row["command"] = result["command"]
        row["settings"] = result["settings"]
        row["load_average_start"] = load0
        row["row_wall_s"] = time.perf_counter() - t0
        row["row_cpu_s"] = time.process_time() - c0
        row["load_average_end"] = list(os.getloadavg())
        result["rows"][name] = row
        result["load_average_end"] = list(os.getloadavg())
        write_text_atomic(jpath, json.dumps(result, indent=1) + "\n")
        write_text_atomic(out.with_suffix(".md"), markdown(result))
        print(f"{name}: {row['row_wall_s']:.1f} s wall, {row['row_cpu_s']:.1f} s CPU", file=sys.stderr,
              flush=True)
    return result


if __name__ == "__main__":
    main()
