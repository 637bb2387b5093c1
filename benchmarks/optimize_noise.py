"""Pour-to-pour scatter of the optimiser's objective against the number of grains (issue 16).

The main job (`python -m optimize`) compares pours of different decoded shapes; a pour of n grains
of one shape, repeated with another seed, gives another phi. This benchmark measures that scatter
(the std of phi and Z over seeds, one shape, the optimiser's own evaluator: decode, the VAE scene
narrowed by sqrt(n / 1800), no RVE shrinking) and the CPU cost of a pour, for a few n, so that
the main job's defaults (grains, budget, re-measurements) can be chosen from numbers
(`optimize/__main__.py`).

    python benchmarks/optimize_noise.py run --n 150,300,450 --seeds 8,6,5 --workers 2
    python benchmarks/optimize_noise.py summary
    python benchmarks/optimize_noise.py default-run --out /tmp/main_job
    python benchmarks/optimize_noise.py project --out /tmp/main_job
    python benchmarks/optimize_noise.py compare --name real RUN_DIR_1 RUN_DIR_2 ...

``run`` appends one JSON line per pour to ``RESULTS/pours.jsonl`` and skips pours already there
(a killed run resumes); ``summary`` writes ``RESULTS/summary.json`` and ``summary.md`` (machine,
command, commit, the table); ``default-run`` times the default ``python -m optimize`` into
``--out`` (not data/), sampling the load average every 10 s, and writes
``RESULTS/default_run.json`` (wall, CPU, load, the answer it gave); ``compare`` checks that
search runs of one command (one worker against two, again) made the same proposals, values and
best, and adds the verdict under ``--name`` to ``RESULTS/determinism.json``; ``project`` adds to
``default_run.json`` the wall time the run would take on an idle 2-core box, from its own pours'
CPU seconds (`cmd_project`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from typing import Any

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

DEFAULT_RESULTS = os.path.join(ROOT, "benchmarks", "results", "optimize_noise")
DEFAULT_Z = (-0.73, -2.04)
"""The shape poured: the best point of the committed main job at a6c1f66
(benchmarks/results/main_job/result.json), a typical high-phi grain of S."""


def _git(*args: str) -> str:
    try:
        proc = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=30)
        return proc.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _pour(task: tuple[float, float, int, int, str, float]) -> dict[str, Any]:
    z3, z4, n, seed, preset, t_max = task
    from optimize.objective import PackingEvaluator

    ev = PackingEvaluator(n=n, preset=preset, seed=seed, t_max=t_max)
    c0, w0 = time.process_time(), time.perf_counter()
    m = ev(np.array([z3, z4]))
    keep = ("phi", "Z", "Z_no_rattlers", "n_in_rve", "rve_inside", "at_rest", "sim_time_s", "steps")
    out = {k: m.get(k) for k in keep}
    out.update(z=[z3, z4], n=n, seed=seed, preset=preset, t_max=t_max, config=ev.config(),
               cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - w0)
    return out


def _key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (round(r["z"][0], 6), round(r["z"][1], 6), r["n"], r["seed"], r["preset"], float(r["t_max"]))


def cmd_run(args: argparse.Namespace) -> None:
    from warpgrain.pool import make_pool

    os.makedirs(args.results, exist_ok=True)
    path = os.path.join(args.results, "pours.jsonl")
    done = set()
    if os.path.exists(path):
        with open(path) as f:
            done = {_key(json.loads(line)) for line in f if line.strip()}
    ns = [int(v) for v in args.n.split(",")]
    seeds = [int(v) for v in args.seeds.split(",")]
    if len(seeds) == 1:
        seeds = seeds * len(ns)
    tasks = []
    for n, k in zip(ns, seeds, strict=True):
        for s in range(k):
            t = (float(args.z3), float(args.z4), n, s, args.preset, float(args.t_max))
            probe = {"z": [t[0], t[1]], "n": n, "seed": s, "preset": args.preset, "t_max": t[5]}
            if _key(probe) not in done:
                tasks.append(t)
    # Largest pours first: the last task to finish is then a short one.
    tasks.sort(key=lambda t: -t[2])
    print(f"{len(tasks)} pours to run ({len(done)} already in {path})", flush=True)
    with make_pool(args.workers, warp_device="cpu") as pool:
        for task, out in pool.map_unordered(_pour, tasks):
            if isinstance(out, BaseException):
                print(f"pour {task} failed: {type(out).__name__}: {out}", file=sys.stderr, flush=True)
                continue
            out["commit"] = _git("rev-parse", "--short", "HEAD")
            with open(path, "a") as f:
                f.write(json.dumps(out) + "\n")
            print(f"n={task[2]} seed={task[3]}: phi {out['phi']:.4f} Z {out['Z']:.3f} "
                  f"rest {out['at_rest']} t {out['sim_time_s']:.1f} s cpu {out['cpu_s']:.0f} s", flush=True)


def t95(dof: int) -> float:
    """Two-sided 95 % quantile of Student's t with ``dof`` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(0.975, dof))


def cmd_summary(args: argparse.Namespace) -> None:
    path = os.path.join(args.results, "pours.jsonl")
    with open(path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((tuple(r["z"]), r["n"], r["preset"], r["t_max"]), []).append(r)
    table = []
    for (z, n, preset, t_max), rs in sorted(groups.items(), key=lambda kv: kv[0][1]):
        phi = np.array([r["phi"] for r in rs])
        zc = np.array([r["Z"] for r in rs])
        cpu = np.array([r["cpu_s"] for r in rs])
        k = len(rs)
        sd = float(phi.std(ddof=1)) if k > 1 else math.nan
        table.append({
            "z": list(z), "n": n, "preset": preset, "t_max": t_max, "pours": k,
            "phi_mean": float(phi.mean()), "phi_std": sd,
            # chi-square 95 % interval of the std from k pours
            "phi_std_ci95": _std_ci(sd, k),
            "Z_mean": float(zc.mean()), "Z_std": float(zc.std(ddof=1)) if k > 1 else math.nan,
            "n_in_rve_mean": float(np.mean([r["n_in_rve"] for r in rs])),
            "at_rest": int(sum(bool(r["at_rest"]) for r in rs)),
            "sim_time_s_mean": float(np.mean([r["sim_time_s"] for r in rs])),
            "cpu_s_mean": float(cpu.mean()), "cpu_s_max": float(cpu.max()),
            # what one pour buys: phi variance times CPU seconds (smaller is better)
            "var_x_cpu": sd * sd * float(cpu.mean()),
            "seeds": [r["seed"] for r in rs],
            "commits": sorted({r.get("commit", "") for r in rs}),
        })
    meta = {
        "what": "pour-to-pour scatter of phi and Z over seeds, one decoded shape, the optimiser's "
        "evaluator (optimize.objective.PackingEvaluator: the VAE scene narrowed by sqrt(n/1800), "
        "fit_rve False)",
        "command": "python benchmarks/optimize_noise.py run " + (args.run_args or "") + "; "
        "python benchmarks/optimize_noise.py summary",
        "commit": _git("rev-parse", "--short", "HEAD"),
        "pour_commits": sorted({c for r in table for c in r["commits"] if c}),
        "working_tree_dirty": bool(_git("status", "--porcelain", "--untracked-files=no")),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {_cpu_name()}",
        "python": platform.python_version(),
        "load_note": args.load_note,
        "cpu_s": "time.process_time of the worker per pour (Warp's CPU kernels use one thread)",
    }
    with open(os.path.join(args.results, "summary.json"), "w") as f:
        json.dump({"meta": meta, "table": table}, f, indent=1)
        f.write("\n")
    lines = [
        "# Pour-to-pour scatter of phi against n (optimiser's evaluator)", "",
        f"Pours at commits {', '.join(meta['pour_commits'])}, summary at {meta['commit']}"
        + (" (working tree with other sessions' uncommitted edits)" if meta["working_tree_dirty"] else "") +
        f"; machine: {meta['machine']}; command: `{meta['command']}`.",
        f"{meta['load_note']}" if meta["load_note"] else "", "",
        "| n | preset | t_max s | pours | phi mean | phi std (95 % CI) | Z mean | Z std | grains in RVE "
        "| at rest | sim s | CPU s / pour (max) | std^2 x CPU s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table:
        lo, hi = r["phi_std_ci95"]
        lines.append(
            f"| {r['n']} | {r['preset']} | {r['t_max']:g} | {r['pours']} | {r['phi_mean']:.4f} | "
            f"{r['phi_std']:.4f} ({lo:.4f}-{hi:.4f}) | {r['Z_mean']:.3f} | {r['Z_std']:.3f} | "
            f"{r['n_in_rve_mean']:.0f} | {r['at_rest']}/{r['pours']} | {r['sim_time_s_mean']:.1f} | "
            f"{r['cpu_s_mean']:.0f} ({r['cpu_s_max']:.0f}) | {r['var_x_cpu']:.2e} |"
        )
    lines += ["", f"Shape: z = {table[0]['z'] if table else DEFAULT_Z}. {meta['cpu_s']}.", ""]
    with open(os.path.join(args.results, "summary.md"), "w") as f:
        f.write("\n".join(lines))
    print("\n".join(lines))


def _std_ci(sd: float, k: int) -> list[float]:
    if k < 2 or not math.isfinite(sd):
        return [math.nan, math.nan]
    from scipy.stats import chi2

    dof = k - 1
    return [sd * math.sqrt(dof / chi2.ppf(0.975, dof)), sd * math.sqrt(dof / chi2.ppf(0.025, dof))]


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def cmd_default_run(args: argparse.Namespace) -> None:
    import threading

    loads: list[float] = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            loads.append(os.getloadavg()[0])
            stop.wait(10.0)

    cmd = [sys.executable, "-m", "optimize", "--out", args.out, "--no-progress"]
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    before = os.times()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = os.times()
    stop.set()
    sampler.join()
    res: dict[str, Any] = {}
    if proc.returncode == 0:
        with open(os.path.join(args.out, "result.json")) as f:
            res = json.load(f)
    rm = res.get("remeasured") or []
    out = {
        "command": "python -m optimize --out DIR --no-progress (DIR = " + args.out + ")",
        "commit": _git("rev-parse", "--short", "HEAD"),
        "working_tree_dirty": bool(_git("status", "--porcelain", "--untracked-files=no")),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {_cpu_name()}",
        "returncode": proc.returncode,
        "wall_s": wall,
        "cpu_s_children": (after.children_user + after.children_system)
        - (before.children_user + before.children_system),
        "load_average_1min": {"min": min(loads), "mean": float(np.mean(loads)), "max": max(loads),
                              "samples": len(loads)} if loads else None,
        "load_note": args.load_note,
        "evaluations": res.get("evaluations"),
        "remeasure_pours": sum(r["n"] + r.get("failed", 0) for r in rm),
        "pour_cpu_s": sum(e.get("eval_cpu_s") or 0.0 for e in res.get("history", [])),
        "best_z": res.get("best_z"),
        "best_value": res.get("best_value"),
        "best": res.get("best"),
        "noise": res.get("noise"),
        "n_by_source": res.get("n_by_source"),
        "evaluator": res.get("evaluator"),
        "stdout": proc.stdout,
        "stderr_tail": proc.stderr[-2000:],
    }
    with open(os.path.join(args.results, "default_run.json"), "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")
    print(proc.stdout)
    print(f"wall {wall:.0f} s, load average {out['load_average_1min']}", flush=True)


def cmd_compare(args: argparse.Namespace) -> None:
    runs = []
    for d in args.runs:
        with open(os.path.join(d, "result.json")) as f:
            runs.append(json.load(f))

    def trace(r: dict[str, Any]) -> list[Any]:
        return [(e["z"], e["value"], e.get("seed"), e["source"]) for e in r["history"]]

    def answer(r: dict[str, Any]) -> list[Any]:
        return [r["best_z"], r["best_value"], [x.get("values") for x in r.get("remeasured") or []]]

    ref = runs[0]
    entry = {
        "runs": [
            {"dir": d, "workers_hint": args.workers[k] if k < len(args.workers) else None,
             "evaluations": r["evaluations"], "n_by_source": r.get("n_by_source"), "best_z": r["best_z"],
             "best_value": r["best_value"], "wall_s": r["wall_s"],
             "same_proposals_and_values_as_first": trace(r) == trace(ref),
             "same_best_and_remeasurement_as_first": answer(r) == answer(ref),
             "first_difference": next((i for i, (a, b) in enumerate(zip(trace(r), trace(ref), strict=False))
                                       if a != b), None)}
            for k, (d, r) in enumerate(zip(args.runs, runs, strict=True))
        ],
        "evaluator": ref.get("evaluator"),
        "commit": _git("rev-parse", "--short", "HEAD"),
        "note": args.note,
    }
    path = os.path.join(args.results, "determinism.json")
    data: dict[str, Any] = {}
    if os.path.exists(path):
        with open(path) as f:
            data = json.load(f)
    data[args.name] = entry
    with open(path, "w") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
    for r in entry["runs"]:
        print(r["dir"], r["same_proposals_and_values_as_first"], r["same_best_and_remeasurement_as_first"])


def cmd_project(args: argparse.Namespace) -> None:
    """Add to RESULTS/default_run.json what the run would take on an idle 2-core box, from its own
    per-pour CPU seconds: the driver's CPU (start-up, GP fits; serial with the pours), each
    synchronous search batch as long as its slowest pour, and the re-measurement pours scheduled
    longest-first on the workers. ``--budget``: the same for the run's first BUDGET search pours."""
    from optimize.store import open_store

    path = os.path.join(args.results, "default_run.json")
    with open(path) as f:
        run = json.load(f)
    with open(os.path.join(args.out, "result.json")) as f:
        res = json.load(f)
    cpu: dict[tuple[Any, ...], float] = {}
    with open_store(os.path.join(args.out, "store.sqlite"), readonly=True) as st:
        for key, rec in st.rows():
            cpu[(tuple(rec["z"]), key.seed)] = float(rec.get("eval_cpu_s") or 0.0)
    workers, batch = 2, int(res["batch"])
    hist = res["history"]
    every = [cpu[(tuple(e["z"]), e["seed"])] for e in hist]
    search = every[: args.budget]
    batches = [max(search[i : i + batch]) for i in range(0, len(search), batch)]
    rm = [cpu[(tuple(r["z"]), s)] for r in res.get("remeasured") or [] for s in r["seeds"]]
    rm.sort(reverse=True)
    loads = [0.0] * workers
    for c in rm:
        loads[loads.index(min(loads))] += c
    pours = sum(search) + sum(rm)
    driver = max(0.0, float(run["cpu_s_children"]) - sum(every) - sum(rm))
    name = "projection_idle_2_cores" + (f"_budget_{args.budget}" if args.budget else "")
    run[name] = {
        "what": " ".join((cmd_project.__doc__ or "").split()),
        "pour_cpu_s_search": search,
        "pour_cpu_s_remeasure": rm,
        "pour_cpu_s_mean": pours / max(1, len(search) + len(rm)),
        "driver_cpu_s": driver,
        "search_batches_s": sum(batches),
        "remeasure_makespan_s": max(loads) if rm else 0.0,
        "wall_s": driver + sum(batches) + (max(loads) if rm else 0.0),
    }
    with open(path, "w") as f:
        json.dump(run, f, indent=1)
        f.write("\n")
    print(json.dumps(run[name], indent=1))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--n", default="150,300,450")
    r.add_argument("--seeds", default="8,6,5", help="seeds per n (0..k-1), one value or one per n")
    r.add_argument("--z3", type=float, default=DEFAULT_Z[0])
    r.add_argument("--z4", type=float, default=DEFAULT_Z[1])
    r.add_argument("--preset", default="fast")
    r.add_argument("--t-max", type=float, default=30.0)
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--results", default=DEFAULT_RESULTS)
    s = sub.add_parser("summary")
    s.add_argument("--results", default=DEFAULT_RESULTS)
    s.add_argument("--run-args", default="--n 150,300,450 --seeds 8,6,5 --workers 2")
    s.add_argument("--load-note", default="")
    d = sub.add_parser("default-run")
    d.add_argument("--out", required=True, help="the run's folder (not data/)")
    d.add_argument("--results", default=DEFAULT_RESULTS)
    d.add_argument("--load-note", default="")
    j = sub.add_parser("project")
    j.add_argument("--out", required=True, help="the default run's folder")
    j.add_argument("--results", default=DEFAULT_RESULTS)
    j.add_argument("--budget", type=int, default=None,
                   help="project a shorter search: its first BUDGET pours, the same re-measurement")
    c = sub.add_parser("compare")
    c.add_argument("runs", nargs="+", help="run folders of one command (result.json in each)")
    c.add_argument("--name", required=True)
    c.add_argument("--workers", type=lambda v: [int(x) for x in v.split(",")], default=[],
                   help="workers of each run, e.g. 1,2,2 (recorded)")
    c.add_argument("--note", default="")
    c.add_argument("--results", default=DEFAULT_RESULTS)
    args = p.parse_args()
    commands = {"run": cmd_run, "summary": cmd_summary, "default-run": cmd_default_run,
                "compare": cmd_compare, "project": cmd_project}
    commands[args.cmd](args)


if __name__ == "__main__":
    main()
