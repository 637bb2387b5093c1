"""Run time against error: which numerical settings reproduce the `paper` preset's packing, fastest.

    python benchmarks/speed_vs_error.py run    [--scenes disk,convex,nonconvex] [--settings a,b]
                                               [--seeds 0,1,2] [--workers 1] [--n 900]
    python benchmarks/speed_vs_error.py report [--results DIR]

Three 900-grain reference scenes, each poured as the paper pours (`warpgrain.sim.scenes.pluviation`:
box 108 x 402 m, gas state of the seed, until the solver says it is at rest or 60 s of simulated
time) and measured as every packing here is (`warpgrain.measure.packing.measure_packing`, RVE of
50 m):

- ``disk``: a 100-node disk;
- ``convex``: the library grain at grid point (R, C, A) = (0.5, 1.0, 0.4), realisation 0
  (elongated, C = 0.985: convex to the grid's resolution);
- ``nonconvex``: the library grain at (0.5, 0.8, 0.8), realisation 0.

Each setting (`SETTINGS`) changes the normal/tangential stiffness k_n = k_s, the time-step factor,
the node count or the level-set spacing of the `paper` preset (Table 3 of the paper: k = 1e11,
dt_factor 0.2, 100 nodes, 40 level-set cells per equivalent diameter). The reference for every
error is the `paper` setting itself (the stiffest and finest step we run); node count and
level-set spacing are varied around the paper's resolution in both directions. Errors are paired
by seed (the same seed is the same gas state, so a setting's error on one seed is its phi minus the
paper's phi on that seed): reported as the mean over seeds and the standard deviation of the
paired differences.

``run`` writes one JSON file per (scene, setting, seed) to ``RESULTS/runs/`` atomically and skips
files that exist, so it is resumable and two invocations with disjoint ``--settings`` can share the
directory (one process per core). ``report`` aggregates whatever runs exist into
``RESULTS/summary.csv``, ``RESULTS/summary.md``, ``RESULTS/summary.json`` and
``RESULTS/pareto.png`` (error against CPU time) and names the fastest setting whose mean phi and Z
stay within 0.01 and 0.1 of the paper's on every scene: the `fast` preset (README, presets.py).

Timings: wall time and CPU time (``time.process_time``) of the pour alone (Solver.run), kernels
compiled and graphs recorded before the clock starts: `run_pluviation`'s ``pour_wall_s`` and
``cpu_s``, with its ``warmup_steps``. The benchmark box is a shared 2-core machine;
CPU time is what the Pareto plot uses because wall time includes waiting for a core.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from warpgrain.paths import atomic_path, save_figure, write_json_atomic, write_text_atomic

HERE = Path(__file__).resolve().parent
DEFAULT_RESULTS = HERE / "results" / "speed_vs_error"
SCENES = ("disk", "convex", "nonconvex")
LIBRARY_GRAINS = {"convex": (0.5, 1.0, 0.4), "nonconvex": (0.5, 0.8, 0.8)}
PHI_TOL = 0.01
Z_TOL = 0.1
T_MAX = 60.0
GRAIN_AREA = 6.0
BOX = (108.0, 402.0)
"""The paper's box, m, whatever ``--n``: a small-n run is the same scene with fewer grains."""
RVE_DIAMETER = 50.0
"""The paper's RVE, m (given, so a run's RVE is never resized)."""
WARMUP_STEPS = 256
"""Steps run on a copy before the clocks start (compilation and graph recording are not timed)."""


@dataclass(frozen=True)
class Setting:
    """One numerical setting: the paper preset with these changes."""

    name: str
    k: float = 1e11
    """k_n = k_s, kg/s^2."""
    dt_factor: float = 0.2
    n_nodes: int = 100
    ls_cells: float = 40.0
    """Level-set cells per equivalent diameter."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Other fields of the preset to change (`Material` or `SolverSettings` fields, by name)."""

    def material(self) -> Any:
        from warpgrain.sim import get_preset

        return get_preset("paper").replace(
            k_n=self.k, k_s=self.k, dt_factor=self.dt_factor, name=self.name, **self.extra
        )

    def describe(self) -> dict[str, Any]:
        return {
            "k": self.k,
            "dt_factor": self.dt_factor,
            "n_nodes": self.n_nodes,
            "ls_cells": self.ls_cells,
            **self.extra,
        }


SETTINGS: dict[str, Setting] = {
    s.name: s
    for s in [
        Setting("paper"),
        Setting("k1e10", k=1e10),
        Setting("k1e9", k=1e9),
        Setting("k1e9_dt0.3", k=1e9, dt_factor=0.3),
        Setting("k1e9_dt0.5", k=1e9, dt_factor=0.5),
        Setting("k1e8", k=1e8),
        Setting("k1e8_dt0.5", k=1e8, dt_factor=0.5),
        Setting("k1e9_dt0.3_nodes50", k=1e9, dt_factor=0.3, n_nodes=50),
        Setting("k1e9_dt0.3_nodes200", k=1e9, dt_factor=0.3, n_nodes=200),
        Setting("k1e9_dt0.3_ls20", k=1e9, dt_factor=0.3, ls_cells=20.0),
        Setting("k1e9_dt0.3_ls80", k=1e9, dt_factor=0.3, ls_cells=80.0),
    ]
}
"""Every setting the benchmark knows, cheapest-first within a family; `paper` is the reference."""


# ============================================================================ scenes
def scene_grain(scene: str, n_nodes: int = 100, ls_cells: float = 40.0) -> Any:
    """The reference grain of ``scene`` (area 6 m^2) at the given resolution.

    The two library grains are pinned as polygons in ``benchmarks/scenes/`` (the 500-point outlines
    of realisation 0 at their grid points, taken from data/library/rca.sqlite at eb11aba), so that a
    rebuild of the library (issue 15 re-measured R and dropped grains whose new R misses their
    target) never changes the benchmark's scenes under its committed results."""
    from warpgrain.shape.grain import Grain, read_polygon_csv
    from warpgrain.sim.scenes import disk_grain

    if scene == "disk":
        grain = disk_grain(1.0).scaled_to_area(GRAIN_AREA)
    elif scene in LIBRARY_GRAINS:
        grain = Grain.from_polygon(read_polygon_csv(str(HERE / "scenes" / f"{scene}.csv")),
                                   meta={"target": list(LIBRARY_GRAINS[scene]), "realisation": 0})
    else:
        raise SystemExit(f"unknown scene {scene!r}; choose from {', '.join(SCENES)}")
    grain = Grain.from_polygon(grain.vertices, meta=dict(grain.meta))
    return grain.with_resolution(n_nodes=int(n_nodes), ls_spacing=grain.equivalent_diameter / ls_cells)


def code_version() -> str:
    """Short git hash of the warpgrain checkout, ``+dirty`` if warpgrain/ has uncommitted changes."""
    import warpgrain

    root = Path(warpgrain.__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", "warpgrain"],
            capture_output=True,
            text=True,
        ).stdout.strip()
        return out + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"



def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()}"


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """Pour and measure one (scene, setting, seed); returns the JSON-ready record.

    The pour and its measurement are `warpgrain.experiment.run.run_pluviation`'s (the paper's box
    and a 50 m RVE given, so neither is sized by n; kernels compiled and graphs recorded by its
    warm-up before the clocks start); this adds the benchmark's bookkeeping."""
    import warp as wp

    from warpgrain.experiment.run import run_pluviation
    from warpgrain.sim import Box

    wp.config.quiet = True
    setting = SETTINGS[task["setting"]]
    grain = scene_grain(task["scene"], setting.n_nodes, setting.ls_cells)
    load0 = os.getloadavg()
    r = run_pluviation(
        [grain],
        int(task["n"]),
        preset=setting.material(),
        seed=int(task["seed"]),
        device=task.get("device", "cpu"),
        box=Box(*BOX),
        t_max=T_MAX,
        rve_diameter=RVE_DIAMETER,
        warmup_steps=WARMUP_STEPS,
        warn=False,
    )
    cpu = float(r["cpu_s"])
    return {
        "scene": task["scene"],
        "setting": setting.name,
        "seed": int(task["seed"]),
        "n": int(task["n"]),
        "params": setting.describe(),
        "dt": float(r["dt"]),
        "phi": float(r["phi"]),
        "phi_clipped": float(r["phi_clipped"]),
        "Z": float(r["Z"]),
        "n_in_rve": int(r["n_in_rve"]),
        "at_rest": bool(r["at_rest"]),
        "stop_reason": r["stop_reason"],
        "steps": int(r["steps"]),
        "sim_time_s": float(r["sim_time_s"]),
        "wall_s": float(r["pour_wall_s"]),
        "cpu_s": cpu,
        "ms_per_step_cpu": 1e3 * cpu / max(r["steps"], 1),
        "node_checks": float(r["node_checks"]),
        "node_checks_per_cpu_s": float(r["node_checks"]) / cpu,
        "ls_samples": float(r["ls_samples"]),
        "p99_speed": float(r["p99_speed"]),
        "max_speed": float(r["max_speed"]),
        "device": str(r["device"]),
        "dtype": r["dtype"],
        "machine": machine(),
        "load_average_start": load0,
        "load_average_end": os.getloadavg(),
        "code": code_version(),
        "python": sys.version.split()[0],
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def _run_path(results: Path, scene: str, setting: str, seed: int) -> Path:
    return results / "runs" / f"{scene}__{setting}__s{seed}.json"


def cmd_run(args: argparse.Namespace) -> None:
    results = Path(args.results)
    scenes = _split(args.scenes, SCENES, "scene")
    settings = _split(args.settings, tuple(SETTINGS), "setting")
    seeds = [int(s) for s in args.seeds.split(",")]
    todo = [
        {"scene": sc, "setting": st, "seed": sd, "n": args.n, "device": args.device}
        for sd in seeds
        for sc in scenes
        for st in settings
        if not _run_path(results, sc, st, sd).exists()
    ]
    print(
        f"{len(todo)} runs to do ({len(scenes) * len(settings) * len(seeds) - len(todo)} already in "
        f"{results / 'runs'})",
        flush=True,
    )
    if not todo:
        return

    def done(task: dict, rec: dict | BaseException) -> None:
        name = f"{task['scene']} {task['setting']} seed {task['seed']}"
        if isinstance(rec, BaseException):
            if type(rec).__name__ != "SimulationUnstable":
                print(
                    f"{name}: ERROR {type(rec).__name__}: {rec} (not recorded; a rerun retries it)",
                    flush=True,
                )
                return
            # a blown-up setting is a result too: record it, so the report can say so
            rec = {
                "scene": task["scene"],
                "setting": task["setting"],
                "seed": task["seed"],
                "n": task["n"],
                "params": SETTINGS[task["setting"]].describe(),
                "failed": f"{type(rec).__name__}: {rec}",
                "code": code_version(),
                "machine": machine(),
                "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            }
            print(f"{name}: FAILED {rec['failed']}", flush=True)
        else:
            print(
                f"{name}: phi {rec['phi']:.4f} Z {rec['Z']:.3f} at_rest {rec['at_rest']} "
                f"{rec['steps']} steps {rec['cpu_s']:.1f} s CPU ({rec['wall_s']:.1f} s wall)",
                flush=True,
            )
        write_json_atomic(_run_path(results, task["scene"], task["setting"], task["seed"]), rec)

    if args.workers <= 1:
        for task in todo:
            try:
                rec = run_one(task)
            except Exception as exc:  # noqa: BLE001 - SimulationUnstable and friends are recorded
                rec = exc
            done(task, rec)
    else:
        from warpgrain.sweep import make_executor

        with make_executor("local", n_workers=args.workers) as ex:
            for task, outcome in ex.map_unordered(run_one, todo):
                done(task, outcome)


def _split(text: str | None, known: tuple[str, ...], what: str) -> list[str]:
    if not text:
        return list(known)
    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in known]
    if bad:
        raise SystemExit(f"unknown {what} {', '.join(bad)}; choose from {', '.join(known)}")
    return items


# ============================================================================ report
def load_runs(results: Path) -> list[dict[str, Any]]:
    runs = []
    for path in sorted((results / "runs").glob("*.json")):
        with open(path) as f:
            runs.append(json.load(f))
    return runs


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per (scene, setting): CPU time, steps and the paired errors in phi and Z against `paper`."""
    ok = [r for r in runs if "failed" not in r]
    ref = {(r["scene"], r["seed"]): r for r in ok if r["setting"] == "paper"}
    rows = []
    for scene in SCENES:
        for name, setting in SETTINGS.items():
            mine = [r for r in ok if r["scene"] == scene and r["setting"] == name]
            failed = [r for r in runs if "failed" in r and r["scene"] == scene and r["setting"] == name]
            if not mine and not failed:
                continue
            paired = [(r, ref[(scene, r["seed"])]) for r in mine if (scene, r["seed"]) in ref]
            dphi = np.array([a["phi"] - b["phi"] for a, b in paired])
            dz = np.array([a["Z"] - b["Z"] for a, b in paired])

            def stat(x: np.ndarray, f: Any) -> float:
                return float(f(x)) if len(x) else math.nan

            rows.append(
                {
                    "scene": scene,
                    "setting": name,
                    **setting.describe(),
                    "seeds": len(mine),
                    "failed": len(failed),
                    "paired_seeds": len(paired),
                    "at_rest": sum(bool(r["at_rest"]) for r in mine),
                    "phi": stat(np.array([r["phi"] for r in mine]), np.mean),
                    "Z": stat(np.array([r["Z"] for r in mine]), np.mean),
                    "dphi_mean": stat(dphi, np.mean),
                    "dphi_std": stat(dphi, lambda x: np.std(x, ddof=1) if len(x) > 1 else math.nan),
                    "dZ_mean": stat(dz, np.mean),
                    "dZ_std": stat(dz, lambda x: np.std(x, ddof=1) if len(x) > 1 else math.nan),
                    "cpu_s": stat(np.array([r["cpu_s"] for r in mine]), np.mean),
                    "wall_s": stat(np.array([r["wall_s"] for r in mine]), np.mean),
                    "steps": stat(np.array([r["steps"] for r in mine]), np.mean),
                    "ms_per_step_cpu": stat(np.array([r["ms_per_step_cpu"] for r in mine]), np.mean),
                    "node_checks_per_cpu_s": stat(
                        np.array([r["node_checks_per_cpu_s"] for r in mine]), np.mean
                    ),
                    "dt": stat(np.array([r["dt"] for r in mine]), np.mean),
                }
            )
    return {
        "rows": rows,
        "choice": choose_fast(rows),
        "machines": sorted({r.get("machine", "?") for r in runs}),
        "devices": sorted({r.get("device", "?") for r in ok}),
        "codes": sorted({r.get("code", "?") for r in runs}),
    }


def choose_fast(rows: list[dict[str, Any]], min_seeds: int = 3) -> dict[str, Any]:
    """The `fast` preset's setting, from the data.

    Candidates are the settings a `Preset` can express (the paper's 100 nodes and 40 level-set
    cells per diameter; node count and level-set spacing belong to the grain, not to a preset)
    that are measured on all three scenes, never blew up and always came to rest. The rule
    (issue 6): the least total CPU time over the three scenes among those whose mean phi and Z
    stay within PHI_TOL and Z_TOL of `paper` on every scene, each scene with >= ``min_seeds``
    paired seeds. Where no setting meets that, the result says so and falls back, in this order,
    to: the same rule on phi alone; fewer seeds (``provisional``). Every candidate's numbers are
    returned under ``candidates``.
    """
    by_setting: dict[str, list[dict]] = {}
    for r in rows:
        by_setting.setdefault(r["setting"], []).append(r)
    candidates: dict[str, dict[str, Any]] = {}
    rejected: dict[str, str] = {}
    for name, rs in by_setting.items():
        if name == "paper":
            continue
        st = SETTINGS[name]
        if st.n_nodes != 100 or st.ls_cells != 40.0:
            rejected[name] = "grain resolution, not a preset field (on the front for comparison)"
            continue
        blew_up = sorted(r["scene"] for r in rs if r["failed"])
        if blew_up:
            rejected[name] = f"blew up (SimulationUnstable) on {', '.join(blew_up)}"
            continue
        unsettled = sorted(r["scene"] for r in rs if r["at_rest"] < r["seeds"])
        if unsettled:
            rejected[name] = f"did not come to rest within {T_MAX:.0f} s on {', '.join(unsettled)}"
            continue
        good = [r for r in rs if r["paired_seeds"] >= 1]
        if {r["scene"] for r in good} != set(SCENES):
            rejected[name] = "not yet measured on every scene"
            continue
        candidates[name] = {
            "seeds": min(r["paired_seeds"] for r in good),
            "worst_dphi": max(abs(r["dphi_mean"]) for r in good),
            "worst_dZ": max(abs(r["dZ_mean"]) for r in good),
            "total_cpu_s": sum(r["cpu_s"] for r in good),
        }
    out: dict[str, Any] = {"setting": None, "candidates": candidates, "rejected": rejected}
    for rule, z_tol in (("phi and Z", Z_TOL), ("phi only: no setting meets the Z tolerance", math.inf)):
        for need in (min_seeds, 1):
            ok = [
                (c["total_cpu_s"], n)
                for n, c in candidates.items()
                if c["seeds"] >= need and c["worst_dphi"] <= PHI_TOL and c["worst_dZ"] <= z_tol
            ]
            if ok:
                name = min(ok)[1]
                out.update(
                    setting=name,
                    params=SETTINGS[name].describe(),
                    rule=rule,
                    provisional=need < min_seeds,
                    min_seeds=min_seeds,
                    **candidates[name],
                )
                return out
    return out


COLUMNS = [
    "scene",
    "setting",
    "k",
    "dt_factor",
    "n_nodes",
    "ls_cells",
    "seeds",
    "failed",
    "at_rest",
    "phi",
    "Z",
    "dphi_mean",
    "dphi_std",
    "dZ_mean",
    "dZ_std",
    "cpu_s",
    "wall_s",
    "steps",
    "ms_per_step_cpu",
    "node_checks_per_cpu_s",
    "dt",
]


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
            return f"{v:.3g}"
        return f"{v:.4g}"
    return str(v)


def write_report(results: Path, summary: dict[str, Any], command: str) -> None:
    rows = summary["rows"]
    with atomic_path(results / "summary.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    write_json_atomic(results / "summary.json", summary)

    choice = summary["choice"]
    lines = [
        "# Speed against error (generated by `python benchmarks/speed_vs_error.py report`)",
        "",
        f"Machine: {'; '.join(summary['machines'])}. Device: {', '.join(summary['devices'])} (Warp), "
        "one process per run, float32 arithmetic with float64 positions.",
        f"Code: {', '.join(summary['codes'])}. Runs: `{command}`.",
        "",
        "900 grains poured as the paper pours (box 108 x 402 m, to rest or 60 s simulated), phi and Z in "
        "the 50 m RVE. Errors are paired by seed against the `paper` setting (k = 1e11, dt_factor 0.2, "
        "100 nodes, 40 level-set cells per diameter): mean over seeds and standard deviation of the paired "
        "differences. cpu_s: CPU seconds of the pour (compile and graph recording excluded); wall_s is "
        "larger when the shared box was loaded.",
        "",
        "| " + " | ".join(COLUMNS) + " |",
        "|" + "---|" * len(COLUMNS),
    ]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in COLUMNS) + " |" for r in rows]
    lines += ["", "## Choice of the `fast` preset", ""]
    if choice["setting"]:
        lines.append(
            f"Rule: the fastest setting (total CPU over the three scenes) whose mean phi and Z stay within "
            f"{PHI_TOL} and {Z_TOL} of `paper` on every scene. Applied: **{choice['rule']}**"
            + (
                f", **provisional** (fewer than {choice['min_seeds']} seeds on some scene)"
                if choice["provisional"]
                else ""
            )
            + f". Chosen: **{choice['setting']}** ({choice['params']}); "
            f"total CPU {choice['total_cpu_s']:.0f} s, "
            f"worst |dphi| {choice['worst_dphi']:.4f}, worst |dZ| {choice['worst_dZ']:.3f}."
        )
    else:
        lines.append("No setting qualifies yet.")
    lines += [
        "",
        "| candidate | seeds (fewest on a scene) | worst abs dphi | worst abs dZ | total CPU s |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {n} | {c['seeds']} | {c['worst_dphi']:.4f} | {c['worst_dZ']:.3f} | {c['total_cpu_s']:.0f} |"
        for n, c in sorted(choice["candidates"].items(), key=lambda kv: kv[1]["total_cpu_s"])
    ]
    lines += ["", "Not candidates:", ""] + [f"- {k}: {v}" for k, v in sorted(choice["rejected"].items())]
    targets = _targets(rows, choice.get("setting"))
    if targets:
        lines += ["", "## Speed targets (issue 6, this machine, one process)", ""] + targets
    write_text_atomic(results / "summary.md", "\n".join(lines) + "\n")
    plot_pareto(results, summary)


def _targets(rows: list[dict[str, Any]], fast: str | None) -> list[str]:
    """Issue 6's pour-time targets (CPU seconds, one process): `paper` <= 15 min, `fast` <= 60 s."""
    out = []
    for name, limit in (("paper", 900.0), (fast, 60.0)):
        for r in rows:
            if name is None or r["setting"] != name:
                continue
            t = r["cpu_s"]
            out.append(
                f"- `{'paper' if name == 'paper' else 'fast'}` ({name}) pour of 900 {r['scene']} grains "
                f"to rest: {t:.0f} s CPU, mean of {r['seeds']} (target <= {limit:.0f} s: "
                + ("met" if t <= limit else f"missed by {t / limit:.2f}x")
                + f"), {r['ms_per_step_cpu']:.2f} ms per step averaged over the pour"
            )
    return out


def plot_pareto(results: Path, summary: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in summary["rows"] if r["paired_seeds"] >= 1]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    markers = {"disk": "o", "convex": "s", "nonconvex": "^"}
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names = list(SETTINGS)
    chosen = summary["choice"].get("setting")
    for ax, key, tol, label in (
        (axes[0], "dphi", PHI_TOL, "|phi - phi_paper|"),
        (axes[1], "dZ", Z_TOL, "|Z - Z_paper|"),
    ):
        for r in rows:
            c = colors[names.index(r["setting"]) % len(colors)]
            err = abs(r[f"{key}_mean"])
            spread = r[f"{key}_std"] if not math.isnan(r[f"{key}_std"]) else 0.0
            floor = tol * 1e-2
            ax.errorbar(
                r["cpu_s"],
                max(err, floor),
                yerr=spread,
                fmt=markers[r["scene"]],
                color=c,
                ms=7,
                mec="k" if r["setting"] == chosen else c,
                mew=2 if r["setting"] == chosen else 0.5,
                capsize=2,
            )
        ax.axhline(tol, color="0.4", ls="--", lw=1)
        ax.text(
            ax.get_xlim()[0] if False else 1.0,
            tol,
            f" tolerance {tol}",
            va="bottom",
            fontsize=8,
            transform=ax.get_yaxis_transform(),
        )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("CPU time of the 900-grain pour, s (log)")
        ax.set_ylabel(label + " (mean over seeds; bar: std of paired diffs)")
        ax.grid(True, which="both", alpha=0.3)
    handles = [plt.Line2D([], [], ls="", marker=m, color="0.3", label=s) for s, m in markers.items()]
    handles += [
        plt.Line2D(
            [],
            [],
            ls="",
            marker="o",
            color=colors[names.index(n) % len(colors)],
            label=n + (" (reference: drawn at the floor)" if n == "paper" else ""),
        )
        for n in names
        if any(r["setting"] == n for r in rows)
    ]
    fig.legend(handles=handles, loc="center right", fontsize=8, frameon=False)
    fig.suptitle(
        "warpgrain: error against run time, 900-grain pours vs the paper preset"
        + (f" (chosen fast: {chosen}, black edge)" if chosen else ""),
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0, 0.85, 0.95))
    save_figure(fig, results / "pareto.png", dpi=120)


def cmd_report(args: argparse.Namespace) -> None:
    results = Path(args.results)
    runs = load_runs(results)
    if not runs:
        raise SystemExit(
            f"no runs in {results / 'runs'}: run `python benchmarks/speed_vs_error.py run` first"
        )
    summary = summarise(runs)
    write_report(results, summary, "python benchmarks/speed_vs_error.py run")
    print((results / "summary.md").read_text())


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="pour and measure the missing (scene, setting, seed) runs")
    r.add_argument("--scenes", default=None, help=f"comma list of {', '.join(SCENES)} (default all)")
    r.add_argument("--settings", default=None, help=f"comma list of {', '.join(SETTINGS)} (default all)")
    r.add_argument("--seeds", default="0,1,2")
    r.add_argument("--n", type=int, default=900)
    r.add_argument("--workers", type=int, default=1, help="processes (one per core)")
    r.add_argument("--device", default="cpu")
    r.add_argument("--results", default=str(DEFAULT_RESULTS))
    p = sub.add_parser("report", help="aggregate the runs into CSV, markdown, JSON and the Pareto plot")
    p.add_argument("--results", default=str(DEFAULT_RESULTS))
    args = ap.parse_args(argv)
    {"run": cmd_run, "report": cmd_report}[args.cmd](args)


if __name__ == "__main__":
    main()
