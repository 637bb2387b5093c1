"""Output paths the commands cannot write (issue 18, item 3): each ends with one `error:` line on
stderr and exit code 2, before any pour or GA run, and leaves nothing behind (no temporary file,
no empty output folder).

Each case runs the real command in a subprocess (the console-script code path, as a user meets
it) in a fresh working folder, and compares that folder's listing before and after.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.paths import atomic_path, check_output_dir, check_output_file
from warpgrain.shape import write_polygon_csv

ROOT = Path(__file__).resolve().parents[1]
BEAN = ROOT / "data" / "examples" / "bean.csv"
NO_PROC = pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs Linux /proc (unwritable folder)")


def _run(cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # `python -m optimize` from any folder
    return subprocess.run([sys.executable, *argv], cwd=cwd, capture_output=True, text=True, timeout=120,
                          env=env)


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def work(tmp_path: Path) -> Path:
    """A working folder holding an existing file and an existing folder."""
    (tmp_path / "existing.txt").write_text("keep me\n")
    (tmp_path / "adir").mkdir()
    return tmp_path


def _library(folder: Path) -> Path:
    # A valid (empty) grid library, so `plot gallery` gets as far as its --out.
    from warpgrain.clone.ga import CloneParams
    from warpgrain.clone.library import FORMAT, VERSION, LibraryStore

    path = folder / "lib.sqlite"
    with LibraryStore(path, create=True) as lib:
        lib.init_meta({"format": FORMAT, "version": VERSION, "kind": "grid",
                       "params": CloneParams().to_dict(), "seed": 0, "realisations": 1})
    return path


PLUVIATE = ["-m", "warpgrain.cli", "pluviate", "--shape", str(BEAN), "--n", "10", "--preset", "fast"]
CLONE = ["-m", "warpgrain.cli", "clone", "--R", "0.5", "--C", "1.0", "--A", "0.5",
         "--max-generations", "2"]

CASES = {
    "pluviate --out existing.txt": ([*PLUVIATE, "--out", "existing.txt"], "is a file, not a folder"),
    "pluviate --out /proc/x": ([*PLUVIATE, "--out", "/proc/x"], "cannot write in /proc"),
    "pluviate --out missing/deep/x": ([*PLUVIATE, "--out", "existing.txt/deep/x"], "is not a folder"),
    "clone --out adir": ([*CLONE, "--out", "adir"], "is a folder; give a file path"),
    "clone --out /proc/x.csv": ([*CLONE, "--out", "/proc/x.csv"], "cannot write in /proc"),
    "clone --out nofolder/x.csv": ([*CLONE, "--out", "nofolder/x.csv"], "output folder does not exist"),
    "plot gallery --out /proc/x.png": (["-m", "warpgrain.cli", "plot", "gallery", "LIB", "--out",
                                        "/proc/x.png"], "cannot write in /proc"),
    "plot gallery --out adir": (["-m", "warpgrain.cli", "plot", "gallery", "LIB", "--out", "adir"],
                                "is a folder"),
    "optimize --out existing.txt": (["-m", "optimize", "--out", "existing.txt"], "is a file, not a folder"),
    "optimize --out /proc/x": (["-m", "optimize", "--out", "/proc/x"], "cannot write in /proc"),
    "optimize --store /proc/s.sqlite": (["-m", "optimize", "--stand-in", "--out", "run",
                                         "--store", "/proc/s.sqlite"], "cannot write in /proc"),
}


LIBRARY = str(ROOT / "data" / "library" / "rca.sqlite")
SWEEP = ["-m", "warpgrain.cli", "sweep", "rca", "--library", LIBRARY, "--n", "10"]

BAD_INPUT = {
    # Every argument is checked before the first pour, GA run or epoch (issue 18 item 3).
    "pluviate --t-max nan": ([*PLUVIATE, "--t-max", "nan", "--out", "o"], "--t-max must be a positive"),
    "pluviate --box 5,5": ([*PLUVIATE, "--box", "5,5", "--out", "o"], "--box width 5 m is narrower"),
    "pluviate --rve-diameter -3": ([*PLUVIATE, "--rve-diameter", "-3", "--out", "o"],
                                   "--rve-diameter must be a positive"),
    "pluviate --workers -1": ([*PLUVIATE, "--workers", "-1", "--out", "o"], "--workers must be at least 0"),
    "pluviate --device foo": ([*PLUVIATE, "--device", "foo", "--out", "o"], "--device must be cpu, cuda"),
    "pluviate --device cuda:x": ([*PLUVIATE, "--device", "cuda:x", "--out", "o"], "--device must be cpu"),
    "library build --out /proc/l.sqlite": (["-m", "warpgrain.cli", "library", "build", "--out",
                                            "/proc/l.sqlite", "--points", "0"], "cannot write in /proc"),
    "library build --training -5": (["-m", "warpgrain.cli", "library", "build", "--out", "l.sqlite",
                                     "--training", "-5"], "--training must be at least 0"),
    "sweep rca --store /proc/s.sqlite": ([*SWEEP, "--store", "/proc/s.sqlite"], "--store: cannot write"),
    "sweep rca --store adir": ([*SWEEP, "--store", "adir"], "--store adir is a folder"),
    "sweep rca --csv /proc/x.csv": ([*SWEEP, "--store", "s.sqlite", "--csv", "/proc/x.csv"],
                                    "--csv: cannot write in /proc"),
    "sweep rca --device foo": ([*SWEEP, "--store", "s.sqlite", "--device", "foo"], "--device must be"),
    "vae train --data missing.csv": (["-m", "warpgrain.cli", "vae", "train", "--out", "o", "--data",
                                      "missing.csv"], "data source not found: missing.csv"),
    "plot latent-grid --step 0": (["-m", "warpgrain.cli", "plot", "latent-grid", "--step", "0", "--out",
                                   "x.png"], "--step and --bound must be positive"),
    "optimize --device foo": (["-m", "optimize", "--device", "foo", "--out", "o"], "--device must be"),
}


@NO_PROC
@pytest.mark.parametrize("case", sorted(CASES))
def test_unwritable_output_exits_2_with_one_line_and_leaves_nothing(work: Path, case: str) -> None:
    _check_refused(work, *CASES[case])


@NO_PROC
@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_argument_exits_2_with_one_line_before_any_work_and_leaves_nothing(work: Path, case: str) -> None:
    _check_refused(work, *BAD_INPUT[case])


def _check_refused(work: Path, argv: list[str], message: str) -> None:
    if "LIB" in argv:
        lib = _library(work.parent)  # outside the compared folder
        argv = [str(lib) if a == "LIB" else a for a in argv]
    before = _listing(work)
    p = _run(work, *argv)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], p.stderr
    assert _listing(work) == before, argv
    assert (work / "existing.txt").read_text() == "keep me\n"


def test_check_output_file_and_dir(tmp_path: Path) -> None:
    f = tmp_path / "f.txt"
    f.write_text("x")
    assert check_output_file(f) == f and check_output_file(tmp_path / "new.csv") == tmp_path / "new.csv"
    assert check_output_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert check_output_file(tmp_path / "a" / "b.png", parents=True) == tmp_path / "a" / "b.png"
    assert not (tmp_path / "a").exists()  # checking creates nothing
    with pytest.raises(UserError, match="output folder does not exist"):
        check_output_file(tmp_path / "a" / "b.png")
    with pytest.raises(UserError, match="is not a folder"):
        check_output_file(f / "b.png", parents=True)
    with pytest.raises(UserError, match="--shape-out .* is a folder"):
        check_output_file(tmp_path, "--shape-out")
    with pytest.raises(UserError, match="is a file, not a folder"):
        check_output_dir(f)
    with pytest.raises(UserError, match="is not a folder"):
        check_output_dir(f / "sub")
    assert sorted(os.listdir(tmp_path)) == ["f.txt"]  # the write probes are gone


def test_atomic_path_leaves_nothing_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "out.csv"
    target.write_text("old\n")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert target.read_text() == "old\n" and sorted(os.listdir(tmp_path)) == ["out.csv"]
    with atomic_path(target) as tmp:
        tmp.write_text("new\n")
    assert target.read_text() == "new\n" and sorted(os.listdir(tmp_path)) == ["out.csv"]


def test_write_polygon_csv_onto_a_folder_leaves_no_temporary_file(tmp_path: Path) -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    (tmp_path / "adir").mkdir()
    with pytest.raises(UserError, match="is a folder"):
        write_polygon_csv(str(tmp_path / "adir"), square)
    assert sorted(os.listdir(tmp_path)) == ["adir"]


def test_bare_command_prints_help_without_an_empty_error_line(monkeypatch, capsys) -> None:
    from cli_helpers import run_cli

    code, out, err = run_cli(monkeypatch, capsys)
    assert "pluviate" in out and "study" in out  # the help
    assert "error:" not in err and code != 0


def test_study_ellipses_takes_the_aspect_flag_of_clone_and_sweep(monkeypatch, capsys) -> None:
    """One vocabulary (issue 18 item 5): the aspect ratio is --A everywhere (--a is kept)."""
    from cli_helpers import run_cli

    for flag in ("--A", "--a"):
        code, _, err = run_cli(monkeypatch, capsys, "study", "ellipses", flag, "0.5,x", "--n", "10")
        assert code == 2 and err.strip() == "error: --A must be 2 comma-separated numbers, got '0.5,x'"
