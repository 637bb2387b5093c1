"""The `warpgrain` command line (Typer).

Heavy modules (warp, torch) are imported inside the commands so `warpgrain --help` stays fast.
User errors (`warpgrain.errors.UserError` and its subclasses) end as one line on stderr and exit
code 2, never a traceback.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from warpgrain import __version__
from warpgrain.errors import UserError

app = typer.Typer(
    name="warpgrain",
    help="Which grain shape gives which packing? Granular cloning, LS-DEM in Warp, shape VAE.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
library_app = typer.Typer(help="Build and inspect the (R, C, A) shape library.", no_args_is_help=True)
plot_app = typer.Typer(help="Draw the paper's figures from stored results.", no_args_is_help=True)
study_app = typer.Typer(help="Validation studies of the paper's appendix.", no_args_is_help=True)
vae_app = typer.Typer(help="Train and use the shape VAE.", no_args_is_help=True)
sweep_app = typer.Typer(help="Parameter sweeps over shape space.", no_args_is_help=True)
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
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """warpgrain: 2D granular packings from grain shape."""


def print_json(obj: object) -> None:
    """Print ``obj`` as JSON on stdout (the CLI's machine-readable output)."""
    typer.echo(json.dumps(obj, indent=2, sort_keys=False))


def require_file(path: Path, what: str) -> Path:
    """Raise a `UserError` unless ``path`` is an existing file."""
    if not path.is_file():
        raise UserError(f"{what} not found: {path}")
    return path


# =============================================================================== shape: describe
@app.command()
def describe(poly: Path = typer.Argument(..., help="Polygon CSV: one x,y vertex per line, counter-clockwise.")) -> None:
    """Print R, C, A, area, r_max and n_corners of a polygon as JSON."""
    from warpgrain.shape import Grain, read_polygon_csv
    from warpgrain.shape.descriptors import describe as describe_grain
    from warpgrain.shape.validity import check_polygon

    vertices = read_polygon_csv(str(poly))
    check_polygon(vertices)
    print_json(describe_grain(Grain.from_polygon(vertices)))


# =============================================================================== clone / library
# (granular cloning commands go here)

# =============================================================================== sim: pluviate
# (pluviation commands go here)

# =============================================================================== studies
# (validation studies go here)

# =============================================================================== vae
# (vae commands go here)

# =============================================================================== sweeps
# (sweep commands go here)

# =============================================================================== plots
# (plot commands go here)


def main() -> None:
    """Entry point: run the app, turning user errors into one clear line on stderr."""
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
    except KeyboardInterrupt:
        typer.echo("interrupted; finished results are kept, rerun the same command to resume", err=True)
        sys.exit(130)
    except Exception as err:
        # Usage errors (unknown option, bad type) are click exceptions; typer vendors click, so
        # recognise them by their interface rather than by an import.
        if hasattr(err, "format_message") and hasattr(err, "exit_code"):
            typer.echo(f"error: {err.format_message()}", err=True)
            sys.exit(err.exit_code)
        raise


if __name__ == "__main__":
    main()
