"""The `warpgrain` command line (Typer).

Heavy modules (warp, torch) are imported inside the commands so `warpgrain --help` stays fast.
User errors (`warpgrain.errors.UserError` and its subclasses) end as one line on stderr and exit
code 2, never a traceback.
"""

from __future__ import annotations

import inspect
import json
import sys
from pathlib import Path

import typer
import typer.core

from warpgrain import __version__
from warpgrain.errors import UserError
from warpgrain.paths import check_output_dir, check_output_file, write_json_atomic


class _PlainHelp:
    """Help pages that read like the rest of the shell: a flag shows no value type (Typer 0.2x
    prints ``--help <bool>``, as if it took a value) and a positional argument is written POLY /
    [POLY] in the usage line (Typer 0.2x writes ``{poly}``). Mixed into every command and group."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        if self.help:
            # Typer keeps the docstring's line breaks after its first paragraph, so a wrapped
            # docstring printed as ragged half-lines; each paragraph becomes one line to rewrap.
            paragraphs = inspect.cleandoc(self.help).split("\n\n")
            self.help = "\n\n".join(" ".join(p.split()) for p in paragraphs)
        for param in self.params:
            _hide_flag_type(param)

    def get_help_option(self, ctx):  # noqa: ANN001, ANN201 (click's signature)
        option = super().get_help_option(ctx)
        if option is not None:
            _hide_flag_type(option)
        return option

    def collect_usage_pieces(self, ctx) -> list[str]:  # noqa: ANN001
        if not isinstance(self, typer.core.TyperCommand):
            return super().collect_usage_pieces(ctx)  # a group: "[OPTIONS] COMMAND [ARGS]..."
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name == "argument":
                name = (param.metavar or param.name).upper()
                pieces.append((name if param.required else f"[{name}]") + ("..." if param.nargs != 1 else ""))
        return pieces


def _hide_flag_type(param: object) -> None:
    # An empty metavar is Typer's way to print no type column; only flags (no value) get it.
    if getattr(param, "is_flag", False) and getattr(param, "metavar", None) is None:
        param.metavar = ""


class _StopSignalError(Exception):
    """A command stopped by Ctrl-C or SIGTERM (``interrupt``), carried past Typer: with
    ``standalone_mode=False`` Typer turns a `KeyboardInterrupt` into a returned 130, silently."""

    def __init__(self, interrupt: KeyboardInterrupt) -> None:
        super().__init__("interrupted")
        self.interrupt = interrupt


class _Command(_PlainHelp, typer.core.TyperCommand):
    def invoke(self, ctx):  # noqa: ANN001, ANN201 (click's signature)
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as stop:  # the command's own cleanup has run by now
            raise _StopSignalError(stop) from stop


class _Group(_PlainHelp, typer.core.TyperGroup):
    pass


class _App(typer.Typer):
    """`typer.Typer` whose commands and groups use the plain help of `_PlainHelp`."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(cls=_Group, no_args_is_help=True, **kwargs)

    def command(self, *args: object, **kwargs: object):  # noqa: ANN201 (Typer's decorator)
        kwargs.setdefault("cls", _Command)
        return super().command(*args, **kwargs)


app = _App(
    name="warpgrain",
    help="Which grain shape gives which packing? Granular cloning, LS-DEM in Warp, shape VAE.",
    pretty_exceptions_enable=False,
    add_completion=False,
)
library_app = _App(help="Build and inspect the (R, C, A) shape library.")
plot_app = _App(help="Draw the paper's figures from stored results.")
study_app = _App(help="Validation studies of the paper's appendix.")
vae_app = _App(help="Train and use the shape VAE.")
sweep_app = _App(help="Parameter sweeps over shape space.")
app.add_typer(library_app, name="library")
app.add_typer(plot_app, name="plot")
app.add_typer(study_app, name="study")
app.add_typer(vae_app, name="vae")
app.add_typer(sweep_app, name="sweep")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"warpgrain {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """warpgrain: 2D granular packings from grain shape."""


def _box_option() -> object:
    """``--box W,H`` of every command that pours (one help text: the scene-sizing law)."""
    return typer.Option(
        None,
        "--box",
        help="Box W,H in m (default: sized for --n, the paper's 108,402 at 900 grains and narrowed by "
        "sqrt(n/900) below).",
    )


def print_json(obj: object) -> None:
    """Print ``obj`` as JSON on stdout (the CLI's machine-readable output)."""
    typer.echo(json.dumps(obj, indent=2, sort_keys=False))


def require_file(path: Path, what: str) -> Path:
    """Raise a `UserError` unless ``path`` is an existing file."""
    if not path.is_file():
        raise UserError(f"{what} not found: {path}")
    return path


def require_at_least(value: int, least: int, option: str, meaning: str = "") -> int:
    """``value`` if it is >= ``least``; a `UserError` naming ``option`` otherwise (``meaning``:
    what the smallest value does, e.g. "0 = one per core")."""
    if value < least:
        raise UserError(f"{option} must be at least {least}{f' ({meaning})' if meaning else ''}, got {value}")
    return value


def require_device(device: str) -> str:
    """``--device`` checked before any work, then Warp started for it (`warpgrain.warp_runtime`:
    on a CPU run without the CUDA-driver notice; worker pools started after this do the same)."""
    from warpgrain.warp_runtime import check_device, init_warp

    name = check_device(device)
    init_warp(name)
    return name


# =============================================================================== shape: describe
@app.command()
def describe(
    poly: Path = typer.Argument(..., help="Polygon CSV: one x,y vertex per line, counter-clockwise."),
) -> None:
    """Print R, C, A, area, r_max and n_corners of a polygon as JSON.

    Then min_corner_ratio (sharpest corner's r/r_max), n_sharp (corners below 0.08) and perimeter.
    The polygon must be simple (no crossing), with at least 3 distinct finite vertices; sharp
    corners and bottlenecks are reported, not refused (a square is a fine thing to describe).
    """
    from warpgrain.shape import Grain
    from warpgrain.shape.descriptors import describe as describe_grain
    from warpgrain.shape.validity import read_outline

    print_json(describe_grain(Grain.from_polygon(read_outline(poly))))


# =============================================================================== clone / library
# (granular cloning commands go here)
@app.command("clone")
def clone_cmd(
    R: float = typer.Option(..., "--R", help="Target roundness in [0, 1]."),
    C: float = typer.Option(..., "--C", help="Target convexity in [0, 1]."),
    A: float = typer.Option(..., "--A", help="Target aspect ratio in (0, 1]."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same grain."),
    out: Path = typer.Option(..., "--out", help="Output polygon CSV (x,y per line, counter-clockwise)."),
    area: float = typer.Option(6.0, "--area", help="Area of the written grain, m^2."),
    max_generations: int = typer.Option(500, "--max-generations", help="Generation cap of the GA."),
) -> None:
    """Grow a grain with roundness R, convexity C and aspect ratio A (the paper's GA); write it and
    print the achieved descriptors, cost, generations and "converged" as JSON. A target the GA
    cannot reach still writes the best grain found, with "converged": false."""
    from warpgrain.clone import CloneParams, clone
    from warpgrain.shape import write_polygon_csv

    check_output_file(out)  # before the GA: a path it cannot write would waste the run
    params = CloneParams(grain_area=area, max_generations=max_generations)
    grain, report = clone((R, C, A), seed=seed, params=params)
    write_polygon_csv(str(out), grain.vertices)
    print_json({**report.to_dict(), "area": grain.area, "out": str(out)})


@library_app.command("build")
def library_build(
    out: Path = typer.Option(..., "--out", help="Library file (SQLite), created or resumed."),
    realisations: int = typer.Option(10, "--realisations", help="Grains per grid point (grid library)."),
    training: int = typer.Option(0, "--training", help="Build a VAE training set of N converged grains "
                                 "with uniformly sampled (R, C, A) targets instead of the grid."),
    workers: int = typer.Option(0, "--workers", help="Worker processes; 0 = one per core."),
    seed: int = typer.Option(-1, "--seed", help="Base seed (default 0 for the grid, 1 for training)."),
    attempts: int = typer.Option(1, "--attempts", help="GA runs (different seeds) per task before it fails."),
    probe: int = typer.Option(3, "--probe", help="Grid: a point whose first PROBE realisations all fail "
                              "is a hole; its other realisations are skipped (0 = never skip)."),
    max_generations: int = typer.Option(500, "--max-generations", help="Generation cap of the GA."),
    points: str = typer.Option("", "--points", help="Grid: only these point indices, e.g. '0-35,40'."),
    feasible_from: Path = typer.Option(None, "--feasible-from", help="Training: a grid library; targets "
                                       "whose nearest grid point has no converged grain there are skipped."),
    quiet: bool = typer.Option(False, "--quiet", help="No per-grain progress lines on stderr."),
) -> None:
    """Build the (R, C, A)-grid shape library (or, with --training N, a VAE training set).

    Resumable: rerun the same command after an interruption (Ctrl-C, or `kill -TERM PID` for a
    background build) and it continues where it stopped; each finished grain is committed on its
    own. Prints the library summary as JSON at the end.

    Run time on this 2-core CPU box: the grid defaults (324 points x 10 realisations, fewer where
    a point is a hole) 1-2 CPU-h; --training N about 0.7 CPU-s per grain (--training 10000: 2 CPU-h);
    --points 0 --realisations 1 a few seconds.
    """
    # Run times: grid: data/library/rca.sqlite, 2095 GA tasks in 11386 s of GA time, before the
    # 3.3x GA speed-up of benchmarks/results/bench_clone.md (5.4 s -> ~1.6 s per task); training:
    # bench_clone.md, 200 tasks (192 converged) in 134 CPU s at 99629a3.
    import time as _time

    from warpgrain.clone import CloneParams
    from warpgrain.clone.library import build_grid_library, build_training_library

    # Every argument before the first GA run; a file it cannot create would fail in SQLite's
    # own words (a traceback) after the workers started.
    if out.is_dir():
        raise UserError(f"--out {out} is a folder; give a library file path")
    check_output_file(out)
    require_at_least(training, 0, "--training", "0 = the grid library")
    require_at_least(workers, 0, "--workers", "0 = one per core")
    require_at_least(probe, 0, "--probe", "0 = never skip")
    require_at_least(max_generations, 0, "--max-generations")
    params = CloneParams(max_generations=max_generations)
    # The work, said before it starts: grains to converge (training) or grid rows to fill.
    from warpgrain.clone.library import LibraryStore, grid_points

    exists = out.is_file() and out.stat().st_size > 0
    if training > 0:
        goal = training
        have = 0
        if exists:
            with LibraryStore(out) as store:
                have = store.count("converged")
        unit = "converged grains"
    else:
        selected = set(_parse_points(points) or range(len(grid_points())))
        goal = len(selected) * realisations
        have = 0
        if exists:
            with LibraryStore(out) as store:
                # a raised --probe deletes the "skipped" rows before the build runs them
                reprobe = store.meta.get("probe", probe) != probe
                have = sum(p in selected and r < realisations and not (reprobe and s == "skipped")
                           for (p, r), s in store.statuses().items())
        unit = f"grid rows ({len(selected)} points x {realisations} realisations, holes included)"
    if not quiet:
        typer.echo(f"library build: {have} of {goal} {unit} already in {out}; {max(goal - have, 0)} to go "
                   "(about 0.7 CPU-s per converged grain on this box, more where targets fail; "
                   "ETA on each line below)", err=True)
    t0 = _time.perf_counter()
    count = [0]
    progressed = [0]

    def progress(row: dict) -> None:
        count[0] += 1
        progressed[0] += (row["status"] == "converged") if training > 0 else 1
        if not quiet:
            tgt = f"({row['R_target']:.3f},{row['C_target']:.3f},{row['A_target']:.3f})"
            elapsed = _time.perf_counter() - t0
            left = max(goal - have - progressed[0], 0)
            eta = f"ETA {_hms(elapsed / progressed[0] * left)}" if progressed[0] else "ETA ?"
            typer.echo(
                f"[{elapsed:8.1f}s] #{count[0]} point {row['point']} r{row['realisation']} "
                f"{tgt} {row['status']} cost={row.get('cost') or 0:.2e} gen={row.get('generations')} "
                f"{row.get('wall_s') or 0:.1f}s  {have + progressed[0]}/{goal} {eta}",
                err=True,
            )

    n_workers = None if workers <= 0 else workers
    if training > 0:
        from warpgrain.clone.library import feasible_grid_points, stored_feasible_points

        feasible = None
        if feasible_from is not None:
            stored = stored_feasible_points(out)
            # Resuming: keep the set the build started with (the grid library may have grown since).
            feasible = stored if stored is not None else feasible_grid_points(
                require_file(feasible_from, "grid library"))
        summary = build_training_library(out, n=training, workers=n_workers, seed=1 if seed < 0 else seed,
                                         attempts=attempts, params=params, feasible=feasible,
                                         progress=progress)
    else:
        summary = build_grid_library(out, realisations=realisations, workers=n_workers,
                                     seed=0 if seed < 0 else seed, attempts=attempts, probe=probe,
                                     params=params, points=_parse_points(points), progress=progress)
    summary["wall_s_this_run"] = _time.perf_counter() - t0
    if summary.get("code_changed"):
        typer.echo(f"warning: {out} was started under other GA/shape code; its older rows may differ from "
                   f"describe() now: run `warpgrain library verify {out} --fix`, then this build again",
                   err=True)
    print_json(summary)


def _hms(seconds: float) -> str:
    """A duration as h:mm:ss."""
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _parse_points(spec: str) -> list[int] | None:
    """'0-35,40' -> [0, ..., 35, 40]; '' -> None (all)."""
    if not spec.strip():
        return None
    out: list[int] = []
    try:
        for part in spec.split(","):
            lo, _, hi = part.strip().partition("-")
            out.extend(range(int(lo), int(hi) + 1) if hi else [int(lo)])
    except ValueError:
        raise UserError(f"--points takes indices and ranges like '0-35,40', got {spec!r}") from None
    return out


@library_app.command("info")
def library_info(path: Path = typer.Argument(..., help="Library file.")) -> None:
    """Summarise a library: counts, holes, convergence rate, descriptor errors (JSON)."""
    from warpgrain.clone.library import library_summary

    require_file(path, "library")
    print_json(library_summary(path))


@library_app.command("verify")
def library_verify(
    path: Path = typer.Argument(..., help="Library file."),
    fix: bool = typer.Option(False, "--fix", help="Update the rows to the current shape code; delete "
                             "rows that no longer converge so that `library build` re-runs them."),
) -> None:
    """Recompute every stored grain's R, C, A and cost with the current shape code (JSON report).
    Stop a running build of the file before --fix."""
    from warpgrain.clone.library import verify_library

    require_file(path, "library")
    print_json(verify_library(path, fix=fix))


@plot_app.command("gallery")
def plot_gallery_cmd(
    library: Path = typer.Argument(..., help="Grid library file (warpgrain library build)."),
    out: Path = typer.Option(..., "--out", help="Output PNG."),
    realisation: int = typer.Option(-1, "--realisation", help="Which realisation to draw (-1: the "
                                    "lowest-numbered converged one at each point)."),
) -> None:
    """The paper's Fig. 3: one grain per (R, C, A) grid point, a panel per convexity, A as rows and R
    as columns; empty boxes where the GA failed."""
    from warpgrain.clone.library import load_library
    from warpgrain.plots import plot_gallery

    require_file(library, "library")
    check_output_file(out, parents=True)  # plot_gallery creates missing folders
    records = load_library(library, include_failed=True)  # failed rows mark the holes
    if realisation >= 0:
        records = [r for r in records if r.realisation == realisation]
    typer.echo(str(plot_gallery(records, out)))


# =============================================================================== sim: pluviate
# (pluviation commands go here)
def _parse_box(box: str | None) -> tuple[float, float] | None:
    if box is None:
        return None
    from warpgrain.experiment.inputs import parse_floats

    w, h = parse_floats(box, 2, "--box")
    if not (w > 0 and h > 0):
        raise UserError(f"--box W,H must be positive lengths in m, got {box!r}")
    return w, h


@app.command()
def pluviate(
    shape: list[Path] = typer.Option(
        [], "--shape", help="Polygon CSV of a grain shape; repeat for several shapes."
    ),
    library: Path | None = typer.Option(None, "--library", help="Shape library (instead of --shape)."),
    rca: str | None = typer.Option(None, "--rca", help="Library grid point R,C,A, e.g. 0.7,1.0,0.7."),
    area: float = typer.Option(
        6.0,
        "--area",
        help="Scale each shape to this area, m^2 (the paper's RCA grains: 6). "
        "0 keeps the file's own size (VAE grains are sized by their image).",
    ),
    n: int = typer.Option(900, "--n", help="Number of grains."),
    preset: str = typer.Option(
        "paper", "--preset", help="Material and solver preset: paper (Table 3) or fast."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the gas state; repeat i uses seed + i."),
    repeats: int = typer.Option(1, "--repeats", help="Independent pours to average (the paper: 5)."),
    workers: int = typer.Option(0, "--workers", help="Processes for repeats; 0 = one per core."),
    device: str = typer.Option("cpu", "--device", help="Warp device: cpu or cuda."),
    record: bool = typer.Option(True, "--record/--no-record", help="Write DIR/packing.rrd (rerun)."),
    layers: bool = typer.Option(
        True, "--layers/--no-layers",
        help="Physics layers in the recording (contact network, coordination, rattlers; ~4 KB a frame).",
    ),
    record_every: float = typer.Option(
        0.2, "--record-every", help="Simulated seconds between recorded frames."
    ),
    box: str | None = typer.Option(
        None,
        "--box",
        help="Box W,H in m (default: sized for --n, the paper's 108,402 at 900 grains and narrowed by "
        "sqrt(n/900) below; the paper's VAE runs: 64,402).",
    ),
    t_max: float = typer.Option(
        60.0, "--t-max", help="Stop after this much simulated time, s, if not at rest."
    ),
    rve_diameter: float | None = typer.Option(
        None,
        "--rve-diameter",
        help="RVE circle diameter, m (default: sized with the box, 50 at 900 grains; a sized RVE that "
        "leaves the settled pile is shrunk to fit, a given one is kept and flagged).",
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bar on stderr."),
    out: Path = typer.Option(..., "--out", help="Output folder (result.json, packing.rrd)."),
) -> None:
    """Pour grains into the box, let them settle, and measure phi and Z (DIR/result.json).

    The result says whether the RVE circle lies inside the settled packing (rve_inside) and how
    it was sized (rve_sizing); a circle that leaves it is reported with one warning line on stderr.

    Run time on this 2-core CPU box, per pour: --n 300 --preset fast about 1 min; 900 grains
    --preset fast 1.5-2.5 CPU-min; 900 grains --preset paper (the default) 7-26 CPU-min.
    """
    # Run times: --n 300 fast, data/examples/bean.csv: 30 CPU s, 52 s wall (measured 2026-12-18 at
    # 96414bf on the loaded box); 900 fast: benchmarks/results/pour_plan.jsonl (93-149 CPU s at
    # 10b9904/e70bbb2); 900 paper: benchmarks/results/speed_vs_error/summary.md (426-1556 CPU s).
    import math

    from warpgrain.experiment.inputs import load_shapes
    from warpgrain.experiment.run import check_t_max, run_repeats
    from warpgrain.experiment.scene import plan_scene

    check_output_dir(out)  # first: a folder it cannot write would waste the whole pour
    if n < 1:
        raise UserError(f"--n must be at least 1 grain, got {n}")
    if repeats < 1:
        raise UserError(f"--repeats must be at least 1, got {repeats}")
    require_at_least(workers, 0, "--workers", "0 = one per core")
    box_wh = _parse_box(box)
    plan_scene(n, box_wh, rve_diameter)  # a bad or impossible RVE fails here, before any work
    check_t_max(t_max)
    if not (math.isfinite(record_every) and record_every > 0):
        raise UserError(f"--record-every must be a positive number of seconds, got {record_every}")
    from warpgrain.sim import Box, get_preset

    get_preset(preset)  # unknown preset: a clear error before any work
    shapes = load_shapes(shape, library, rca, area)
    require_device(device)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    record_path = out / "packing.rrd" if record else None
    try:
        result = run_repeats(
            shapes, n, preset, seed, repeats, device, Box(*box_wh) if box_wh else None, record_path,
            progress, workers=workers or None, t_max=t_max, rve_diameter=rve_diameter,
            record_interval=record_every, record_layers=layers,
        )
    except BaseException:
        # A run refused or stopped before writing anything must not leave an empty folder behind.
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise
    result["shapes"] = [str(p) for p in shape] if shape else {"library": str(library), "rca": rca}
    result["area"] = area if area else None
    write_json_atomic(out / "result.json", result)
    print_json(result)


# =============================================================================== studies
# (validation studies go here)
def _default_study_shape() -> list[Path]:
    p = Path(__file__).resolve().parents[1] / "data" / "examples" / "bean.csv"
    if not p.is_file():
        raise UserError("give --shape G.csv (the default example data/examples/bean.csv is not here)")
    return [p]


@study_app.command("rve")
def study_rve_cmd(
    shape: list[Path] = typer.Option(
        [], "--shape", help="Grain shape CSV(s); default data/examples/bean.csv."
    ),
    area: float = typer.Option(
        6.0, "--area", help="Scale shapes to this area, m^2 (0: keep the file's size)."
    ),
    runs: int = typer.Option(10, "--runs", help="Independent pours (the paper's Fig. 9: 10)."),
    n: int = typer.Option(900, "--n", help="Grains per pour."),
    preset: str = typer.Option("paper", "--preset", help="paper or fast."),
    seed: int = typer.Option(0, "--seed", help="Seed of pour 0; pour k uses seed + k."),
    d_max: float = typer.Option(80.0, "--d-max", help="Largest RVE diameter, m (1 m steps)."),
    box: str | None = _box_option(),
    t_max: float = typer.Option(60.0, "--t-max", help="Simulated seconds at most per pour."),
    device: str = typer.Option("cpu", "--device", help="Warp device."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bar on stderr."),
    out: Path = typer.Option(Path("data/studies/rve"), "--out", help="Output folder (resumable)."),
) -> None:
    """Fig. 9: fluctuation of Z against RVE diameter over several pours (rve.csv, rve.png).

    Run time on this 2-core CPU box (pours run one after another): the defaults, 10 pours of 900
    grains at --preset paper, 1.2-4.3 h; --runs 5 --preset fast --t-max 30 about 25 min.
    """
    # Run times: 10 x the 7-26 CPU-min of a 900-grain paper pour
    # (benchmarks/results/speed_vs_error/summary.md); fast: data/studies/rve/runs/run_0*.json,
    # wall_s 249-314 s per pour.
    from warpgrain.experiment.inputs import load_shapes
    from warpgrain.experiment.studies import study_rve
    from warpgrain.sim import get_preset

    check_output_dir(out)
    get_preset(preset)
    require_device(device)
    files = list(shape) or _default_study_shape()
    shapes = load_shapes(files, area=area)
    summary = study_rve(
        shapes, out, runs=runs, n=n, preset=preset, seed=seed, d_max=d_max, box=_parse_box(box), t_max=t_max,
        device=device, progress=progress, shape_label=", ".join(p.name for p in files),
        log=lambda s: typer.echo(s, err=True),
    )
    print_json(summary)


@study_app.command("ellipses")
def study_ellipses_cmd(
    aspects: str = typer.Option(
        "1.0,0.9,0.8,0.7,0.6,0.5,0.4,0.3", "--A",
        help="Aspect ratios, comma-separated (as in clone and sweep).",
    ),
    aspects_old_spelling: str | None = typer.Option(
        None, "--a", hidden=True, help="Old spelling of --A, kept so earlier commands still run."
    ),
    repeats: int = typer.Option(5, "--repeats", help="Pours per aspect ratio."),
    n: int = typer.Option(900, "--n", help="Grains per pour."),
    preset: str = typer.Option("paper", "--preset", help="paper or fast (friction is set to 0)."),
    seed: int = typer.Option(0, "--seed", help="Seed of repeat 0; repeat i uses seed + i."),
    box: str | None = _box_option(),
    rve_diameter: float | None = typer.Option(
        None,
        "--rve-diameter",
        help="RVE circle diameter, m (default: sized with the box, 50 at 900 grains; a sized RVE that "
        "leaves the settled pile is shrunk to fit, a given one is kept and flagged).",
    ),
    t_max: float = typer.Option(60.0, "--t-max", help="Simulated seconds at most per pour."),
    device: str = typer.Option("cpu", "--device", help="Warp device."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bar on stderr."),
    out: Path = typer.Option(Path("data/studies/ellipses"), "--out", help="Output folder (resumable)."),
) -> None:
    """Fig. 8: phi of frictionless ellipses against aspect ratio (ellipses.csv, ellipses.png).

    Run time on this 2-core CPU box (pours run one after another): the defaults, 40 pours of 900
    grains at --preset paper, 5-17 h; --preset fast --t-max 120 --repeats 3 (24 pours) about 4.5 h,
    2-60 min per pour; --A 1.0 --repeats 1 --n 300 --preset fast about 1 min.
    """
    # Run times: 40 x 7-26 CPU-min (benchmarks/results/speed_vs_error/summary.md); fast: the 23
    # pours of data/studies/ellipses/ellipses_runs.csv, wall_s 116-3583 s, 4.3 h in all; the small
    # case: 33 CPU s, 47 s wall (measured 2026-12-18 at 96414bf on the loaded box).
    from warpgrain.experiment.inputs import parse_floats
    from warpgrain.experiment.studies import study_ellipses
    from warpgrain.sim import get_preset

    check_output_dir(out)
    get_preset(preset)
    require_device(device)
    if aspects_old_spelling is not None:
        aspects = aspects_old_spelling
    parts = [p for p in aspects.split(",") if p.strip()]
    values = parse_floats(aspects, len(parts), "--A")
    summary = study_ellipses(
        out, aspects=values, repeats=repeats, n=n, preset=preset, seed=seed, box=_parse_box(box),
        rve_diameter=rve_diameter, t_max=t_max, device=device, progress=progress,
        log=lambda s: typer.echo(s, err=True),
    )
    print_json(summary)


# =============================================================================== vae
# (vae commands go here)
def _vae_weights_option() -> object:
    return typer.Option(None, "--weights", help="VAE bundle (default: the shipped data/vae/vae.pt).")


def _load_vae(weights: Path | None):  # -> warpgrain.vae.latent.ShapeVAE (torch-free import here)
    from warpgrain.vae.latent import load_vae

    return load_vae(weights)


@vae_app.command("train")
def vae_train(
    out: Path = typer.Option(Path("scratch/vae_run"), "--out",
                             help="Run directory (checkpoints, loss.png, vae.pt)."),
    data: list[str] = typer.Option(
        ["synthetic:10000"], "--data",
        help="Training source, repeatable: synthetic:N[:SEED], a library .sqlite, a dir of polygon CSVs, "
             "a polygon .csv or an images .npz.",
    ),
    width: float = typer.Option(0.25, help="Width multiplier (1.0 = the paper's 19.6M-parameter network)."),
    epochs: int = typer.Option(30, help="Epochs (rerun with more to continue a finished run)."),
    batch_size: int = typer.Option(32, "--batch-size", help="Images per step."),
    lr: float = typer.Option(2e-3, help="Adam learning rate (cosine decay to 5%)."),
    beta: float = typer.Option(1.0, help="Weight of the KL term (1 = the paper's loss)."),
    kl_warmup: int = typer.Option(0, "--kl-warmup",
                                  help="Epochs of linear KL ramp from 0 to beta (0 = none)."),
    held_out: float = typer.Option(0.1, "--held-out", help="Fraction of images held out for evaluation."),
    seed: int = typer.Option(0, help="Seed of weights, split, batch order and noise."),
    flip: bool = typer.Option(True, "--flip/--no-flip", help="Random left-right / up-down flips."),
    threads: int = typer.Option(0, help="torch threads (0 = all cores; on a machine shared with other jobs "
                                        "--threads 1 can be several times faster)."),
    export: Path = typer.Option(None, "--export",
                                help="Also copy the finished bundle here (e.g. data/vae/vae.pt)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Train the shape VAE (resumable: rerun the same command after a kill); print a JSON summary
    on stdout (epoch lines go to stderr) and a verdict line on stderr: usable, or a warning saying
    why not (held-out IoU < 0.9 or fewer than half the 121 S-grid decodes valid).

    Run time on this 2-core CPU box at --width 0.25: 5-13 ms per image and epoch, so the defaults
    (9,000 training images, 30 epochs) take 20-60 min; --data synthetic:500 --epochs 2 about 20 s.
    """
    # Run times: 4.7 ms per image-epoch for --data synthetic:500 --epochs 2 --threads 1 (19 s wall,
    # measured 2026-12-18 at 96414bf); 12.8 ms in data/vae/vae.json (928 images x 80 epochs in
    # 950 s, one thread, loaded box).
    from warpgrain.vae.train import TrainConfig, train

    check_output_dir(out)
    if export is not None:
        check_output_file(export, "--export", parents=True)  # the copy creates missing folders
    config = TrainConfig(sources=list(data), width=width, epochs=epochs, batch_size=batch_size, lr=lr,
                         beta=beta, kl_warmup=kl_warmup, held_out=held_out, seed=seed, flip_augment=flip,
                         threads=threads or None, progress=progress)
    created = not out.exists()
    try:
        summary = train(config, out, export=export)
    except BaseException:
        # A source refused before the first epoch (missing file, empty library) must not leave an
        # empty run folder behind.
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise
    print_json(summary)
    if "verdict" in summary:
        typer.echo(("verdict: " if summary["usable"] else "warning: model ") + summary["verdict"], err=True)


@vae_app.command("eval")
def vae_eval(
    weights: Path = _vae_weights_option(),
    data: list[str] = typer.Option(["synthetic:1000:12345"], "--data",
                                   help="Images to reconstruct (sources as train)."),
) -> None:
    """Reconstruction IoU on a data set, valid decodes of its codes and of the 121-point S grid (JSON)."""
    import numpy as np

    from warpgrain.vae.data import load_images
    from warpgrain.vae.latent import reconstruction_iou, s_grid_points

    vae = _load_vae(weights)
    images, desc = load_images(list(data))
    iou = reconstruction_iou(vae.model, images.astype(np.float32))
    recon = vae.decode_many(vae.encode_images(images.astype(np.float32)))
    grid = vae.decode_many(s_grid_points(latent_dim=vae.latent_dim))
    print_json({"data": desc, "iou_mean": float(iou.mean()), "iou_p05": float(np.quantile(iou, 0.05)),
                "reconstructions_valid": f"{sum(d.valid for d in recon)}/{len(recon)}",
                "s_grid_valid": sum(d.valid for d in grid), "s_grid_total": len(grid),
                "s_grid_reasons": sorted({d.reason for d in grid if not d.valid})})


@vae_app.command("grid")
def vae_grid(
    out: Path = typer.Option(..., "--out", help="Folder for grid.json and latent_grid.png (created)."),
    weights: Path = _vae_weights_option(),
) -> None:
    """Decode the 121 points of the paper's plane S and describe each grain: DIR/grid.json (z, valid,
    reason, R, C, A, area per point, and the plane's R, C, A ranges) and DIR/latent_grid.png (grains
    coloured by C, each labelled with its A). Run time on this box: about 10 CPU-s (45 s wall
    beside two background pours, 2026-12-18)."""
    import json

    from warpgrain.paths import write_text_atomic
    from warpgrain.plots import plot_latent_grid
    from warpgrain.vae.latent import describe_s_grid, s_grid_ranges

    check_output_dir(out)
    vae = _load_vae(weights)
    points, decoded = describe_s_grid(vae)
    ranges = s_grid_ranges(points)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"weights": str(weights) if weights else "data/vae/vae.pt (shipped)",
           "plane": "S = (0, -4, z3, z4, 0, ..., 0), z3, z4 in [-4, 4], step 0.8",
           "ranges": ranges, "points": points}
    write_text_atomic(out / "grid.json", json.dumps(doc, indent=1) + "\n")
    figure = plot_latent_grid(
        [(p["z3"], p["z4"]) for p in points], [d.grain.vertices if d.valid else None for d in decoded],
        [d.reason for d in decoded], out / "latent_grid.png", images=[d.image for d in decoded],
        colour_by=[p["C"] for p in points], colour_label="convexity C of the decoded grain",
        labels=[f"A {p['A']:.2f}" if p["valid"] else None for p in points],
        title=f"S = (0, -4, z3, z4, 0, ..., 0): {ranges['n_valid']}/{ranges['n_points']} valid; "
              f"fill: C, label: A")
    print_json({"grid": str(out / "grid.json"), "figure": str(figure), **ranges})


@vae_app.command("decode")
def vae_decode(
    z3: float = typer.Option(None, "--z3", help="Point (0, -4, z3, z4, 0, ...) of the paper's plane S."),
    z4: float = typer.Option(None, "--z4", help="The z4 coordinate of that point of S (with --z3)."),
    z: str = typer.Option(None, "--z",
                          help="Or a whole z_L: comma-separated values (missing ones are 0)."),
    m_per_px: float = typer.Option(0.045, "--m-per-px",
                                   help="Metres per pixel of the 64x64 image (paper: 0.045)."),
    out: Path = typer.Option(None, "--out", help="Write the grain as a polygon CSV."),
    weights: Path = _vae_weights_option(),
) -> None:
    """Decode a latent vector z_L to a grain; a broken decode exits 2 with the reason."""
    import numpy as np

    from warpgrain.shape.grain import write_polygon_csv
    from warpgrain.vae.latent import subspace_point
    from warpgrain.vae.subspace import S_BOUND

    if out is not None:
        check_output_file(out)
    vae = _load_vae(weights)
    if z is not None:
        try:
            vals = [float(t) for t in z.split(",") if t.strip()]
        except ValueError:
            raise UserError(f"--z must be comma-separated numbers, got {z!r}") from None
        if len(vals) > vae.latent_dim:
            raise UserError(f"--z has {len(vals)} values, the latent space has {vae.latent_dim}")
        zl = np.zeros(vae.latent_dim)
        zl[: len(vals)] = vals
    elif z3 is not None and z4 is not None:
        zl = subspace_point(z3, z4, vae.latent_dim)
    else:
        raise UserError("give --z3 and --z4 (a point of S) or --z v1,v2,...")
    # the same box as the optimiser's --bounds: whitened codes beyond 4 standard deviations of the
    # training set decode to grains the model never learned (they break into pieces)
    if not np.all(np.isfinite(zl)) or np.any(np.abs(zl) > S_BOUND + 1e-12):
        raise UserError(f"z_L must be finite with every component within [-{S_BOUND:g}, {S_BOUND:g}] "
                        f"(the box of S the optimiser searches), got {[round(float(v), 3) for v in zl]}")
    grain = vae.decode(zl, m_per_px=m_per_px)
    if out is not None:
        write_polygon_csv(str(out), grain.vertices)
    print_json({"z_L": [float(v) for v in zl], "area": grain.area, "n_vertices": len(grain.vertices),
                "bounding_radius": grain.bounding_radius, "out": str(out) if out else None})


@vae_app.command("encode")
def vae_encode(
    poly: Path = typer.Argument(..., help="Polygon CSV of the grain."),
    weights: Path = _vae_weights_option(),
) -> None:
    """Print the whitened latent code z_L of a polygon as JSON."""
    from warpgrain.shape import Grain
    from warpgrain.shape.validity import read_outline

    vertices = read_outline(poly)  # before loading the model: a bad file is refused at once
    vae = _load_vae(weights)
    zl = vae.encode(Grain.from_polygon(vertices))[0]
    print_json({"z_L": [float(v) for v in zl]})


@plot_app.command("latent-grid")
def plot_latent_grid_cmd(
    out: Path = typer.Option(Path("latent_grid.png"), "--out", help="PNG to write."),
    weights: Path = _vae_weights_option(),
    step: float = typer.Option(0.8, help="Grid step in S."),
    bound: float = typer.Option(4.0, help="Grid half-width: z3, z4 in [-bound, bound]."),
) -> None:
    """The paper's Fig. 1c: grains decoded on the grid in S, broken decodes marked."""
    import math

    from warpgrain.plots import plot_latent_grid
    from warpgrain.vae.latent import s_grid, s_grid_points

    if not (math.isfinite(step) and step > 0 and math.isfinite(bound) and bound > 0):
        raise UserError(f"--step and --bound must be positive numbers, got --step {step} --bound {bound}")
    check_output_file(out, parents=True)  # the figure writer creates missing folders
    vae = _load_vae(weights)
    grid = s_grid(step, bound)
    res = vae.decode_many(s_grid_points(step, bound, vae.latent_dim))
    path = plot_latent_grid(grid, [d.grain.vertices if d.valid else None for d in res],
                            [d.reason for d in res], out, images=[d.image for d in res])
    typer.echo(str(path))
    typer.echo(f"{sum(d.valid for d in res)}/{len(res)} grid points decode to a valid grain", err=True)

# =============================================================================== sweeps
# (sweep commands go here)
def _sweep_floats(text: str | None, what: str, count: int | None = None) -> tuple[float, ...]:
    """Comma-separated numbers ("1.0,0.9") -> floats; `UserError` naming the option otherwise."""
    import math

    if text is None or not text.strip():
        return ()
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UserError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values) or (count is not None and len(values) != count):
        raise UserError(f"{what} must be {count or 'some'} finite comma-separated numbers, got {text!r}")
    return values


@sweep_app.command("rca")
def sweep_rca(
    library: Path = typer.Option(..., "--library", help="GA shape library (warpgrain library build)."),
    store: Path = typer.Option(..., "--store", help="Results store (SQLite); resumed if it exists."),
    realisations: int = typer.Option(10, "--realisations", help="Unique shapes per pour (the paper: 10)."),
    min_realisations: int = typer.Option(
        1, "--min-realisations", help="Skip grid points with fewer converged grains than this."
    ),
    repeats: int = typer.Option(5, "--repeats", help="Pours per grid point, seeds seed..seed+repeats-1."),
    n: int = typer.Option(900, "--n", help="Grains per pour (the paper: 900)."),
    preset: str = typer.Option(
        "paper", "--preset", help="Material and solver preset: paper (Table 3) or fast."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the first repeat."),
    device: str = typer.Option("cpu", "--device", help="Warp device of each pour: cpu or cuda."),
    dtype: str = typer.Option("float32", "--dtype", help="float32 or float64."),
    box: str | None = _box_option(),
    rve_diameter: float | None = typer.Option(
        None,
        "--rve-diameter",
        help="RVE circle diameter, m (default: sized with the box, 50 at 900 grains; one that leaves "
        "the settled pile is kept and flagged, so every grid point is measured alike).",
    ),
    t_max: float = typer.Option(60.0, "--t-max", help="Stop a pour after this much simulated time, s."),
    R: str | None = typer.Option(None, "--R", help="Only these roundness targets, e.g. 0.3,0.7."),
    C: str | None = typer.Option(None, "--C", help="Only these convexity targets, e.g. 1.0,0.9."),
    A: str | None = typer.Option(None, "--A", help="Only these aspect-ratio targets."),
    backend: str = typer.Option("local", "--backend", help="local (processes), dask, or serial."),
    workers: int = typer.Option(0, "--workers", help="Parallel pours (local/Dask LocalCluster); 0: cores."),
    scheduler: str | None = typer.Option(
        None, "--scheduler", help="Dask scheduler address (tcp://host:8786) of an existing cluster."
    ),
    csv_out: Path | None = typer.Option(None, "--csv", help="Also export all rows as CSV."),
    parquet_out: Path | None = typer.Option(None, "--parquet", help="Also export all rows as Parquet."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bar on stderr."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Only count tasks, grid points and holes."),
) -> None:
    """The paper's (R, C, A) sweep (Fig. 5): one pour per grid point and repeat, resumable.

    Each finished pour is one row in the store; rerunning the same command runs only what is
    missing (after a crash, Ctrl-C, or a killed job). Prints a JSON summary.

    Run time on this 2-core CPU box: --dry-run counts the pours first. The defaults on the shipped
    library are 960 pours of 900 grains at --preset paper: 110-420 CPU-h (2 workers: 2-9 days);
    --preset fast 24-40 CPU-h; --R 0.7 --C 1.0 --A 0.7 --repeats 1 --n 300 --preset fast about 1 min.
    """
    # Run times: `--dry-run` on data/library/rca.sqlite: 192 grid points x 5 repeats = 960 tasks
    # (2026-12-18); per pour 7-26 CPU-min paper (benchmarks/results/speed_vs_error/summary.md) and
    # 1.5-2.5 CPU-min fast (benchmarks/results/pour_plan.jsonl); the small case on the shipped
    # library: 32 CPU s, 40 s wall (measured 2026-12-18 at 96414bf on the loaded box).
    from warpgrain.sweep.rca import RCASweep, run_rca_sweep

    # The scene is sized for --n as every pour is (`RCASweep.scene`, the same defaults as the
    # Python API, so both key a store alike); a bad box or RVE is refused here, before any work.
    spec = RCASweep(
        library=str(library), realisations=realisations, min_realisations=min_realisations,
        repeats=repeats, n=n, preset=preset, seed=seed, device=device, dtype=dtype,
        box=_sweep_floats(box, "--box", 2) or None, rve_diameter=rve_diameter, t_max=t_max,
        R=_sweep_floats(R, "--R"), C=_sweep_floats(C, "--C"), A=_sweep_floats(A, "--A"),
    )
    spec.material()  # an unknown preset fails here, before any work
    require_at_least(workers, 0, "--workers", "0 = one per core")
    if not dry_run:  # a dry run writes nothing
        if store.is_dir():
            raise UserError(f"--store {store} is a folder; give a results store file path")
        check_output_file(store, "--store")
        for path, option in ((csv_out, "--csv"), (parquet_out, "--parquet")):
            if path is not None:
                check_output_file(path, option)
        require_device(device)
    summary = run_rca_sweep(
        spec, store, backend=backend, n_workers=workers or None, scheduler=scheduler, progress=progress,
        dry_run=dry_run,
    )
    if dry_run:
        print_json(summary)
        return
    if csv_out or parquet_out:
        from warpgrain.sweep.store import ResultStore

        with ResultStore(store, kind="rca", readonly=True) as st:
            if csv_out:
                summary["csv"] = str(st.to_csv(csv_out))
            if parquet_out:
                summary["parquet"] = str(st.to_parquet(parquet_out))
    print_json(summary)
    if summary["failed"]:
        typer.echo(f"error: {summary['failed']} pour(s) failed (see failures); rerun the same command "
                   "to retry them", err=True)
        raise typer.Exit(1)


@sweep_app.command("status")
def sweep_status(
    store: Path = typer.Argument(..., help="Results store (SQLite)."),
    kind: str = typer.Option("rca", "--kind", help="Store kind: rca or optimize."),
) -> None:
    """Print a store's row count, its sweeps (hash: rows) and logged failures as JSON."""
    from warpgrain.sweep.rca import sweeps_in
    from warpgrain.sweep.store import ResultStore

    require_file(store, "results store")
    with ResultStore(store, kind=kind, readonly=True) as st:
        rows = list(st.rows())
        failures = st.failures()
        meta = st.meta
    print_json({
        "store": str(store), "kind": kind, "rows": len(rows), "sweeps": sweeps_in(rows),
        "failures": len(failures),
        "last_failures": [{"shape_id": k.shape_id, "seed": k.seed, "error": e} for k, e, _ in failures[-5:]],
        "created_by": meta.get("created_by"),
    })


@sweep_app.command("export")
def sweep_export(
    store: Path = typer.Argument(..., help="Results store (SQLite)."),
    out: Path = typer.Option(..., "--out", help="Output file: .csv or .parquet."),
    kind: str = typer.Option("rca", "--kind", help="Store kind: rca or optimize."),
    averaged: bool = typer.Option(
        False, "--averaged", help="One row per grid point (repeat means; kind rca) instead of per pour."
    ),
    sweep: str | None = typer.Option(None, "--sweep", help="Sweep hash (with --averaged, if several)."),
) -> None:
    """Export a results store as CSV or Parquet (atomic write)."""
    from warpgrain.sweep.store import ResultStore

    require_file(store, "results store")
    suffix = out.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise UserError(f"--out must end in .csv or .parquet, got {out.name!r}")
    check_output_file(out)
    with ResultStore(store, kind=kind, readonly=True) as st:
        if not averaged:
            path = st.to_csv(out) if suffix == ".csv" else st.to_parquet(out)
            n_rows = len(st)
        else:
            if kind != "rca":
                raise UserError("--averaged is for rca stores")
            from warpgrain.sweep.rca import aggregate

            points = aggregate(st.rows(), sweep=sweep)
            path = _export_points(points, out)
            n_rows = len(points)
    print_json({"out": str(path), "rows": n_rows})


def _export_points(points: list[dict], out: Path) -> Path:
    """Write per-grid-point averages as CSV or Parquet, atomically."""
    import csv
    import os

    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    columns = list(points[0]) if points else ["shape_id", "R", "C", "A", "phi", "Z"]
    if out.suffix.lower() == ".csv":
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=columns)
            w.writeheader()
            w.writerows(points)
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table({c: [p.get(c) for p in points] for c in columns}), tmp)
    os.replace(tmp, out)
    return out


@plot_app.command("rca")
def plot_rca(
    store: Path = typer.Argument(..., help="Results store of `warpgrain sweep rca`."),
    out: Path = typer.Option(..., "--out", help="Output PNG."),
    sweep: str | None = typer.Option(None, "--sweep", help="Sweep hash (if the store holds several)."),
    annotate: bool = typer.Option(True, "--annotate/--no-annotate", help="Write each cell's value."),
    library: Path | None = typer.Option(
        None, "--library", help="Mark the holes of this library (default: those the sweep recorded)."
    ),
) -> None:
    """The paper's Fig. 5: phi (top) and Z (bottom) over (R, A), columns C = 1.0 .. 0.7."""
    from warpgrain.plots import plot_rca_maps
    from warpgrain.sweep.rca import aggregate, library_holes, sweep_holes
    from warpgrain.sweep.store import ResultStore

    require_file(store, "results store")
    check_output_file(out, parents=True)  # the figure writer creates missing folders
    with ResultStore(store, kind="rca", readonly=True) as st:
        points = aggregate(st.rows(), sweep=sweep)
        if not points:
            raise UserError(f"{store} holds no rca results yet; run `warpgrain sweep rca` first")
        holes = sweep_holes(st, points[0]["sweep"])
    if library is not None:
        from warpgrain.clone.library import load_library

        require_file(library, "shape library")
        holes = library_holes(load_library(library, include_failed=True))
    path = plot_rca_maps(points, out, annotate=annotate, holes=holes)
    print_json({"out": str(path), "grid_points": len(points), "holes": len(holes)})


# =============================================================================== plots
# (plot commands go here)


def main() -> None:
    """Entry point: run the app, turning user errors into one clear line on stderr; Ctrl-C and
    SIGTERM stop worker pools and remove temporary files before exiting (130, 143)."""
    from warpgrain.signals import exit_code, stop_on_sigterm

    stop_on_sigterm()
    try:
        app(standalone_mode=False)
    except UserError as err:
        typer.echo(f"error: {err}", err=True)
        sys.exit(2)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except (KeyboardInterrupt, _StopSignalError) as stop:
        typer.echo("interrupted; finished results are kept, rerun the same command to resume", err=True)
        sys.exit(exit_code(stop.interrupt if isinstance(stop, _StopSignalError) else stop))
    except Exception as err:
        # Usage errors (unknown option, bad type) are click exceptions; typer vendors click, so
        # recognise them by their interface rather than by an import.
        if hasattr(err, "format_message") and hasattr(err, "exit_code"):
            message = err.format_message()
            if message:  # a bare command group prints its help and has nothing more to say
                typer.echo(f"error: {message}", err=True)
            sys.exit(err.exit_code)
        raise


if __name__ == "__main__":
    main()
