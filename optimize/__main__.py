"""``python -m optimize``: find the grain shape in the VAE's plane S that packs best.

Examples::

    python -m optimize                                   # defaults: about 10 minutes on 2 CPU cores
    python -m optimize --objective Z --budget 20 --out runs/z
    python -m optimize --mode grid --n 1800 --preset paper --t-max 60 --workers 16 --out runs/grid_paper
    python -m optimize --stand-in --budget 15            # analytic stand-in objective, seconds

Bad input ends with one line ``error: ...`` on stderr and exit code 2 (no traceback).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from typing import Any, NoReturn

from warpgrain.errors import UserError

# The defaults are sized from benchmarks/results/optimize_noise/summary.json (issue 16): the
# scatter of one shape's phi over seeds and the CPU cost of a pour at n = 150, 300, 450 (`fast`,
# 8, 5 and 4 seeds). A pour's phi scatters by std 0.0135 at 150 grains, 0.0040 at 300 and 0.0037
# at 450, for 31, 47 and 84 CPU s a pour: std^2 x CPU s, what a given error bar costs, is 5.7e-3,
# 7.4e-4 and 1.2e-3. 300 grains buy an error bar 7.6 times cheaper than 150, and a search whose
# pours are 3 times less noisy than the differences between shapes it looks for (0.01-0.05).
#
# Wall time on 2 workers, an idle 2-core box: the default run, measured once
# (benchmarks/results/optimize_noise/default_run.json: 14 search pours then, 53 CPU s a pour on
# average, 40-79), projects from its own pours' CPU seconds to 583 s: 14 s of start-up and GP fits,
# 392 s for 7 synchronous batches of 2 (each as long as its slower pour), 177 s for the 6
# re-measurement pours 2 at a time. 3 % under the 10 minutes is too little for a shape that pours
# slower, so the budget is 12: the same run's first 12 pours project to 534 s. A pour that never
# comes to rest costs at most DEFAULT_T_MAX / 15 s ~ 1.7 times a typical one.
#
# The error bar: 6 fresh-seed pours of std sigma give a 95 % half-width of t(0.975, 5) x sigma /
# sqrt(6) = 1.05 sigma: 0.004 at the benchmark's shape (sigma 0.0040), 0.0071 in the default run
# (sigma 0.0068 at its best point; 0.0089 pooled over its repeated points). Re-measuring the
# runner-up as well (--remeasure-points 2) adds ~180 s, which the 10 minutes do not leave.
DEFAULT_N = 300
"""Grains per pluviation of the default run (the paper: 1800): the n with the smallest
std^2 x CPU s of the measured ones (see the arithmetic above)."""
DEFAULT_PRESET = "fast"
"""Simulation preset of the default run: a search compares dozens of pours with each other (the
commands that measure one packing default to ``paper``, the paper's parameters)."""
DEFAULT_BUDGET = 12
"""Evaluations of the default search: 6 Sobol points (5, rounded up to whole batches of 2), then 6
from the GP, its incumbent repeats among them; what the 10 minutes leave beside the
re-measurement (the arithmetic above)."""
DEFAULT_T_MAX = 25.0
"""Simulated seconds at most per pour of the default run: 300-grain pours come to rest after
14-18 s (benchmarks/results/optimize_noise/summary.json); the cap bounds the cost of a pour whose
rest rule never fires (a rattler rocking in its cage), which is measured anyway, with
``at_rest`` false."""
DEFAULT_WORKERS = 2
"""Parallel evaluations of the default run (one per core of a 2-core laptop)."""
DEFAULT_INCUMBENT_POURS = 2
"""Pours of each new incumbent during the search: one repeat with a fresh seed, so a lucky pour
that took the lead is checked at once and the GP sees the noise."""
DEFAULT_REMEASURE = 6
"""Fresh-seed pours of the best point after the search: a 95 % half-width of 1.05 times a pour's
std, 0.004-0.007 in phi at 300 grains (the arithmetic above)."""
DEFAULT_REMEASURE_POINTS = 1
"""Points re-measured after the search: the best by posterior mean (2 adds the runner-up, ~180 s)."""


RUN_TIME = (
    "Run time on this 2-core CPU box: the defaults (12 pours of 300 grains, then 6 re-measurement "
    "pours of the best, 2 workers) about 9 min when the box is idle (a 14-pour run took 32 min "
    "beside other jobs at load 9); --mode grid (121 such pours) about 55 min; --stand-in --budget 15 under a "
    "minute; --preset paper is cluster work (a 900-grain paper pour alone costs 7-26 CPU-min)."
)
"""What a run costs, printed under --help. Sources: benchmarks/results/optimize_noise/default_run.json
(the default run: 1920 s wall at load average 8.7, projected to 534 s at budget 12 on an idle box;
53 CPU s a 300-grain pour), the grid as 121 such pours on 2 cores; a paper pour of 900 grains costs
7-26 CPU-min (benchmarks/results/speed_vs_error/summary.md); the stand-in: `python -m optimize
--stand-in --budget 15` timed 2026-12-18 at 96414bf."""


def _presets() -> tuple[str, ...]:
    """The preset names `warpgrain.sim.presets.get_preset` knows (no list of its own here)."""
    from warpgrain.sim.presets import PRESETS

    return tuple(PRESETS)


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad options as a `UserError` (one line), not usage + exit."""

    def error(self, message: str) -> NoReturn:
        raise UserError(f"{message} (see python -m optimize --help)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m optimize",
        description="Surrogate-guided search (GP + log expected improvement) over the plane "
        "S = {(0, -4, z3, z4, 0, ..., 0)} of the VAE latent space for the grain whose pluviated "
        "packing has the largest phi or Z; or (--mode grid) the paper's 11 x 11 grid and Fig. 7.",
        epilog=RUN_TIME,
    )
    p.add_argument("--objective", default="phi", help="phi, Z or mix (w phi/0.9069 + (1-w) Z/4); default phi")
    p.add_argument("--weight", type=float, default=0.5, help="w of --objective mix, in [0, 1] (default 0.5)")
    p.add_argument(
        "--budget", type=int, default=DEFAULT_BUDGET, help=f"evaluations (default {DEFAULT_BUDGET})"
    )
    p.add_argument("--mode", default="search", help="search (default) or grid (the 121-point grid, Fig. 7)")
    p.add_argument(
        "--out",
        default=None,
        help="output folder (default runs/optimize/search_<objective> or runs/optimize/grid)",
    )
    p.add_argument(
        "--n", type=int, default=DEFAULT_N, help=f"grains per pluviation (default {DEFAULT_N}; paper 1800)"
    )
    p.add_argument(
        "--preset",
        default=DEFAULT_PRESET,
        help=f"simulation preset: paper or fast (default {DEFAULT_PRESET}: a search compares dozens of "
        "pours with each other; the commands that measure one packing default to paper)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the search and of every pluviation (default 0)"
    )
    p.add_argument(
        "--batch", type=int, default=None, help="proposals per GP step, run in parallel (default --workers)"
    )
    p.add_argument(
        "--remeasure",
        type=int,
        default=DEFAULT_REMEASURE,
        help=f"after the search, pour the best point (and the runner-up) this many more times with fresh "
        f"seeds; the answer is their mean with a 95 %% interval (default {DEFAULT_REMEASURE}; 0: none)",
    )
    p.add_argument(
        "--remeasure-points",
        type=int,
        default=DEFAULT_REMEASURE_POINTS,
        help=f"how many of the top points by the GP's posterior mean are re-measured "
        f"(default {DEFAULT_REMEASURE_POINTS}: the best and the runner-up)",
    )
    p.add_argument(
        "--incumbent-pours",
        type=int,
        default=DEFAULT_INCUMBENT_POURS,
        help=f"pours of each new incumbent (largest posterior mean) during the search, the first one "
        f"included (default {DEFAULT_INCUMBENT_POURS}; 1: no repeats)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=DEFAULT_WORKERS,
        help=f"parallel evaluations (default {DEFAULT_WORKERS})",
    )
    p.add_argument(
        "--bounds", default="-4,4,-4,4", help="z3_lo,z3_hi,z4_lo,z4_hi inside [-4, 4] (default -4,4,-4,4)"
    )
    p.add_argument(
        "--t-max",
        type=float,
        default=DEFAULT_T_MAX,
        help=f"simulated seconds at most per pour; it stops earlier at rest (default {DEFAULT_T_MAX:g})",
    )
    p.add_argument(
        "--scheduler", default=None, help="Dask scheduler address tcp://host:port (default: local processes)"
    )
    p.add_argument(
        "--device", default="cpu", help="Warp device of the simulations: cpu or cuda (default cpu)"
    )
    p.add_argument(
        "--weights", dest="vae", default=None, help="VAE bundle (default: the shipped data/vae/vae.pt)"
    )
    # --weights as in `warpgrain vae ...`; the older spelling still runs, out of the help.
    p.add_argument("--vae", dest="vae", help=argparse.SUPPRESS)
    p.add_argument(
        "--store", default=None, help="results store shared between runs (default OUT/store.sqlite)"
    )
    p.add_argument(
        "--stand-in",
        action="store_true",
        help="analytic stand-in objective instead of simulations (demo, tests)",
    )
    p.add_argument(
        "--stand-in-noise",
        type=float,
        default=0.0,
        help="Gaussian noise std added to the stand-in's phi, seeded like a pour (default 0)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--record",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="write the search's own .rrd (default; --no-record skips it, packings are still recorded)",
    )
    # The spelling before `warpgrain pluviate`'s --record/--no-record became the shared one; kept
    # out of the help so old command lines still run.
    p.add_argument("--no-recording", dest="record", action="store_false", help=argparse.SUPPRESS)
    return p


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--bounds -4,4,-4,4`` -> ``--bounds=-4,4,-4,4``: argparse would read the value as an option."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] == "--bounds" and i + 1 < len(argv) and re.match(r"^-[\d.]", argv[i + 1]):
            out.append(f"--bounds={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def _positive(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise UserError(f"{name} must be an integer >= 1, got {value!r}")
    return value


def run(argv: list[str] | None = None) -> dict[str, Any]:
    """Parse ``argv``, run the search or grid, print where everything is; returns result.json's dict."""
    args = build_parser().parse_args(_join_negative_values(sys.argv[1:] if argv is None else list(argv)))
    from optimize.objective import FunctionEvaluator, PackingEvaluator, check_objective
    from optimize.space import parse_bounds

    objective, weight = check_objective(args.objective, args.weight)
    if args.mode not in ("search", "grid"):
        raise UserError(f"unknown --mode {args.mode!r}; choose search or grid")
    _positive("--budget", args.budget)
    _positive("--n", args.n)
    _positive("--workers", args.workers)
    batch = _positive("--batch", args.batch) if args.batch is not None else args.workers
    _positive("--remeasure-points", args.remeasure_points)
    _positive("--incumbent-pours", args.incumbent_pours)
    if isinstance(args.remeasure, bool) or args.remeasure < 0:
        raise UserError(f"--remeasure must be an integer >= 0, got {args.remeasure!r}")
    if not (math.isfinite(args.stand_in_noise) and args.stand_in_noise >= 0):
        raise UserError(f"--stand-in-noise must be a number >= 0, got {args.stand_in_noise}")
    if args.preset not in _presets():
        raise UserError(f"unknown --preset {args.preset!r}; choose one of {', '.join(_presets())}")
    if args.t_max is not None and not (math.isfinite(args.t_max) and args.t_max > 0):
        raise UserError(f"--t-max must be a positive number of seconds, got {args.t_max}")
    bounds = parse_bounds(args.bounds)
    if not args.stand_in:
        from warpgrain.warp_runtime import check_device

        args.device = check_device(args.device)  # each pour would fail in its worker instead
    if args.vae is not None and not os.path.isfile(args.vae):
        raise UserError(f"VAE bundle not found: {args.vae}")
    # runs/ (ignored by git), not data/: a run writes ~2 MB of recording per packing.
    out = args.out or os.path.join(
        "runs", "optimize", f"search_{objective}" if args.mode == "search" else "grid"
    )
    from warpgrain.paths import check_output_dir, check_output_file

    check_output_dir(out)  # before the VAE and the pools start: a folder it cannot write wastes the run
    if args.store:
        check_output_file(args.store, "--store")
    if args.stand_in:
        evaluator: Any = FunctionEvaluator(noise_std=args.stand_in_noise, seed=args.seed)
    else:
        evaluator = PackingEvaluator(
            n=args.n,
            preset=args.preset,
            seed=args.seed,
            device=args.device,
            vae_path=args.vae,
            t_max=args.t_max,
        )
        _check_vae(args.vae)
        from warpgrain.warp_runtime import init_warp

        # Started here so the workers started after it drop the CUDA-driver notice too.
        init_warp(args.device)
    store = None
    if args.store:
        from optimize.store import open_store

        store = open_store(args.store)
    progress = not args.no_progress
    try:
        if args.mode == "grid":
            from optimize.grid import run_grid

            result = run_grid(
                evaluator,
                out,
                objective=objective,
                weight=weight,
                bounds=bounds,
                store=store,
                workers=args.workers,
                scheduler=args.scheduler,
                progress=progress,
                record=args.record,
            )
        else:
            from optimize.search import SearchConfig, run_search

            cfg = SearchConfig(
                objective=objective,
                weight=weight,
                budget=args.budget,
                batch=batch,
                seed=args.seed,
                bounds=bounds,
                incumbent_pours=args.incumbent_pours,
                remeasure=args.remeasure,
                remeasure_points=args.remeasure_points,
            )
            result = run_search(
                evaluator,
                cfg,
                out,
                store=store,
                workers=args.workers,
                scheduler=args.scheduler,
                progress=progress,
                record=args.record,
            )
    finally:
        if store is not None:
            store.close()
    _report(result, out)
    return result


def _check_vae(path: str | None) -> None:
    """Fail before any work when the VAE weights cannot be loaded (the message says how to fix it)."""
    from warpgrain.vae.latent import load_vae

    load_vae(path)


def _fmt(v: Any) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4g}"


def _report(result: dict[str, Any], out: str) -> None:
    paths = result["paths"]
    best = result.get("best")
    ev = result.get("evaluator", {})
    if ev.get("kind") == "vae-pluviation":
        print(
            f"scene: {ev['n']} grains, preset {ev['preset']}, seed {ev['seed']}, box {ev['box'][0]:g} x "
            f"{ev['box'][1]:g} m, RVE diameter {ev['rve_diameter']:g} m"
        )
    n_rm = sum(r["n"] + r.get("failed", 0) for r in result.get("remeasured") or [])
    print(
        f"{result['mode']}: {result['evaluations']} evaluations"
        + (f" + {n_rm} re-measurement pours" if n_rm else "")
        + f" ({result['n_simulated']} run now, {result['n_cached']} from the store, "
        f"{result['n_invalid']} invalid) in {result['wall_s']:.0f} s"
    )
    by_source = result.get("n_by_source")
    if by_source and result["mode"] != "grid":
        print(
            f"points: {by_source['sobol']} initial Sobol, {by_source['gp']} from the GP "
            f"({result.get('n_gp_on_edge', 0)} on the box's edge), {by_source.get('repeat', 0)} repeats "
            f"(another pour, fresh seed, of the incumbent or of a point the GP asked for again), "
            f"{by_source['random']} space-filling fallbacks (the GP's proposal failed or repeated a point)"
        )
    obj = result["objective"]
    if best is None:
        print("no valid evaluation: every point decoded to a broken grain or failed")
    else:
        z = best["z"]
        rm = best.get("remeasured")
        if rm and rm.get("ci95_half") is not None:
            value = (
                f"{_fmt(best['value'])} +- {_fmt(rm['ci95_half'])} (95 %; mean of {rm['n']} fresh-seed "
                f"pours, std {_fmt(rm['std'])})"
            )
        elif best.get("value_source") == "search pours":
            n = best["search_pours"]
            value = f"{_fmt(best['value'])} (mean of its {n} search pour(s), not re-measured)"
        else:
            value = _fmt(best["value"])
        print(
            f"best {obj} = {value} at (z3, z4) = ({z[0]:.4f}, {z[1]:.4f})"
            f"  [phi {_fmt(best.get('phi'))}, Z {_fmt(best.get('Z'))}]"
        )
        if best.get("selected_by") == "posterior mean":
            print(
                f"  chosen by the GP's posterior mean ({_fmt(best['posterior_mean'])} +- "
                f"{_fmt(best['posterior_std'])}) among the evaluated points, not by its luckiest pour"
            )
    remeasured = result.get("remeasured") or []
    if len(remeasured) > 1 and remeasured[1].get("ci95_half") is not None:
        r = remeasured[1]
        line = (
            f"runner-up at ({r['z'][0]:.4f}, {r['z'][1]:.4f}): {_fmt(r['mean'])} +- {_fmt(r['ci95_half'])}"
        )
        d = r.get("difference_to_best")
        if d:
            line += f"; best - runner-up = {_fmt(d['mean'])} +- {_fmt(d['ci95_half'])} (95 %)"
        print(line)
    observed = result.get("best_observed")
    if observed and best is not None and observed["z"] != best["z"]:
        print(
            f"largest single pour: {obj} {_fmt(observed['value'])} at ({observed['z'][0]:.4f}, "
            f"{observed['z'][1]:.4f}) (seed {observed.get('seed')}; one pour, not the answer)"
        )
    noise = result.get("noise")
    if noise and (noise.get("gp_noise_std") is not None or noise.get("replicate_std") is not None):
        print(
            f"pour-to-pour noise (std of one pour's {obj}): GP {_fmt(noise.get('gp_noise_std'))}, "
            f"replicates {_fmt(noise.get('replicate_std'))} ({noise.get('replicate_dof', 0)} dof)"
        )
    if result.get("surrogate_best"):
        s = result["surrogate_best"]
        print(f"surrogate's best guess: ({s['z'][0]:.3f}, {s['z'][1]:.3f}), predicted {_fmt(s['mean'])}")
    if paths.get("best_grain_csv"):
        print(f"best grain (polygon CSV):  {paths['best_grain_csv']}")
    if best is not None and best.get("rrd"):
        print(f"best packing recording:    {best['rrd']}")
    if paths.get("packings"):
        print(f"packing recordings:        {len(paths['packings'])} .rrd files in {paths['packings_dir']}")
    if paths.get("recording"):
        print(
            f"{result['mode']} recording:          {paths['recording']}  (view: rerun {paths['recording']})"
        )
    if paths.get("figure"):
        print(f"phi and Z maps (Fig. 7):   {paths['figure']}")
    print(f"result:                    {os.path.join(out, 'result.json')}")


def main(argv: list[str] | None = None) -> None:
    """Entry point: user errors end as one line on stderr and exit code 2, never a traceback;
    Ctrl-C and SIGTERM stop the workers and remove temporary files before exiting (130, 143)."""
    from warpgrain.signals import exit_code, stop_on_sigterm

    stop_on_sigterm()
    try:
        run(argv)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt as stop:
        print(
            "interrupted; finished evaluations are stored, rerun the same command to resume", file=sys.stderr
        )
        sys.exit(exit_code(stop))


if __name__ == "__main__":
    main()
