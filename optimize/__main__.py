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

DEFAULT_N = 150
"""Grains per pluviation of the default run (the paper: 1800). Measured on a 2-core CPU box: one
default pour costs 16-33 CPU s (most run into the 30 s cap of `DEFAULT_T_MAX`), so 30 evaluations
on 2 workers take about 8-9 minutes plus start-up."""
DEFAULT_PRESET = "fast"
"""Simulation preset of the default run: a search compares dozens of pours with each other (the
commands that measure one packing default to ``paper``, the paper's parameters)."""
DEFAULT_BUDGET = 30
"""Evaluations of the default search (the benchmark's search needs 8-15 to come within 1% of the
grid's best on smooth surfaces; the rest absorbs measurement noise)."""
DEFAULT_T_MAX = 30.0
"""Simulated seconds at most per pour of the default run: the default scenes settle in 15-25 s,
and the cap bounds the cost of a pour whose rest detection never fires (it is measured anyway,
with ``at_rest`` false)."""
DEFAULT_WORKERS = 2
"""Parallel evaluations of the default run (one per core of a 2-core laptop)."""


RUN_TIME = (
    "Run time on this 2-core CPU box: the defaults (30 pours of 150 grains, 2 workers) about 11 min; "
    "--mode grid (121 such pours) about 45 min; --stand-in --budget 15 under a minute; --preset paper "
    "is cluster work (a 900-grain paper pour alone costs 7-26 CPU-min)."
)
"""What a run costs, printed under --help. Sources: benchmarks/results/main_job/result.json (the
defaults at a6c1f66: 635 s wall, 17.5 CPU-min for 30 pours), the grid scaled from it by 121 / 30;
a paper pour of 900 grains costs 7-26 CPU-min (benchmarks/results/speed_vs_error/summary.md); the
stand-in: `python -m optimize --stand-in --budget 15` timed 2026-12-18 at 96414bf."""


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
        evaluator: Any = FunctionEvaluator()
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
    print(
        f"{result['mode']}: {result['evaluations']} evaluations ({result['n_simulated']} run now, "
        f"{result['n_cached']} from the store, {result['n_invalid']} invalid) in {result['wall_s']:.0f} s"
    )
    by_source = result.get("n_by_source")
    if by_source and result["mode"] != "grid":
        print(f"points: {by_source['sobol']} initial Sobol, {by_source['gp']} from the GP, "
              f"{by_source['random']} space-filling fallbacks (the GP's proposal failed or repeated a "
              "point already tried)")
    if best is None:
        print("no valid evaluation: every point decoded to a broken grain or failed")
    else:
        z = best["z"]
        print(
            f"best {result['objective']} = {_fmt(best['value'])} at (z3, z4) = ({z[0]:.3f}, {z[1]:.3f})"
            f"  [phi {_fmt(best.get('phi'))}, Z {_fmt(best.get('Z'))}]"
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
