"""Readers never write (issue 17): every reader of a shape library or results store, handed a
foreign, corrupt or non-SQLite file, refuses it with one `UserError` line (exit 2 from the CLI)
and leaves its bytes and its folder exactly as they were (no -journal, -wal or -shm files).

The CLI cases run the real entry point `warpgrain.cli:main` in-process (as test_cli_describe does),
so each case costs milliseconds; every one fails before any pour or GA run.
"""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Callable
from pathlib import Path

import pytest
from cli_helpers import run_cli

from warpgrain.clone.ga import CloneParams
from warpgrain.clone.library import (
    FORMAT,
    VERSION,
    LibraryStore,
    feasible_grid_points,
    library_summary,
    load_library,
    stored_feasible_points,
    verify_library,
)
from warpgrain.errors import UserError
from warpgrain.experiment.inputs import shapes_from_library


def _foreign_sqlite(path: Path, journal_mode: str = "delete") -> None:
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA journal_mode = {journal_mode}")
    db.execute("CREATE TABLE songs (title TEXT, year INTEGER)")
    db.execute("INSERT INTO songs VALUES ('x', 1999)")
    db.commit()
    db.close()


def _corrupt_library(path: Path) -> None:
    # A real library whose first page (its schema) is overwritten: the header still says SQLite.
    with LibraryStore(path, create=True) as lib:
        lib.init_meta({"format": FORMAT, "version": VERSION, "kind": "grid",
                       "params": CloneParams().to_dict(), "seed": 0, "realisations": 1})
    data = bytearray(path.read_bytes())
    data[100:1024] = b"\xa5" * 924
    path.write_bytes(bytes(data))


def _other_format_library(path: Path) -> None:
    with LibraryStore(path, create=True) as lib:
        lib.init_meta({"format": "someone-else", "version": 1})


MAKERS: dict[str, Callable[[Path], None]] = {
    "foreign-sqlite": _foreign_sqlite,
    "foreign-sqlite-wal": lambda p: _foreign_sqlite(p, "wal"),
    "not-sqlite": lambda p: p.write_bytes(b"R,C,A\n0.5,1.0,0.5\n" * 50),
    "empty": lambda p: p.write_bytes(b""),
    "corrupt-library": _corrupt_library,
    "other-format": _other_format_library,
}


@pytest.fixture(params=sorted(MAKERS))
def victim(request, tmp_path: Path) -> tuple[Path, Path]:
    """(the file, an empty output folder), each in a folder of its own so listings can be compared."""
    home = tmp_path / "in"
    home.mkdir()
    path = home / "victim.sqlite"
    MAKERS[request.param](path)
    out = tmp_path / "out"
    out.mkdir()
    return path, out


def _snapshot(*folders: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for f in folders for p in sorted(f.rglob("*")) if p.is_file()} | {
        f"{f}/": b"".join(sorted(x.name.encode() for x in f.iterdir())) for f in folders
    }


def _run_cli(monkeypatch, capsys, *args: str) -> tuple[int, str]:
    code, _, err = run_cli(monkeypatch, capsys, *args)
    return code, err


LIBRARY_API: dict[str, Callable[[Path], object]] = {
    "load_library": load_library,
    "load_library(include_failed)": lambda p: load_library(p, include_failed=True),
    "library_summary": library_summary,
    "verify_library": verify_library,
    "feasible_grid_points": feasible_grid_points,
    "stored_feasible_points": stored_feasible_points,
    "shapes_from_library": lambda p: shapes_from_library(p, (0.5, 1.0, 0.5)),
    "LibraryStore": LibraryStore,
}


@pytest.mark.parametrize("reader", sorted(LIBRARY_API))
def test_library_readers_refuse_and_leave_the_file_alone(victim, reader) -> None:
    path, out = victim
    before = _snapshot(path.parent, out)
    with pytest.raises(UserError) as err:
        LIBRARY_API[reader](path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)
    assert _snapshot(path.parent, out) == before


def _library_cli(path: Path, out: Path) -> dict[str, list[str]]:
    return {
        "library info": ["library", "info", str(path)],
        "library verify": ["library", "verify", str(path)],
        "plot gallery": ["plot", "gallery", str(path), "--out", str(out / "g.png")],
        "pluviate --library": ["pluviate", "--library", str(path), "--rca", "0.5,1.0,0.5", "--n", "10",
                               "--out", str(out / "run")],
        "sweep rca --library": ["sweep", "rca", "--library", str(path), "--store", str(out / "s.sqlite"),
                                "--dry-run", "--no-progress"],
        "library build --feasible-from": ["library", "build", "--training", "2", "--feasible-from",
                                          str(path), "--out", str(out / "t.sqlite"), "--quiet"],
        # The writers refuse a foreign file before writing anything too.
        "library build --out": ["library", "build", "--out", str(path), "--points", "0", "--quiet"],
        "library verify --fix": ["library", "verify", str(path), "--fix"],
    }


def _store_cli(path: Path, out: Path) -> dict[str, list[str]]:
    return {
        "sweep status": ["sweep", "status", str(path)],
        "sweep export": ["sweep", "export", str(path), "--out", str(out / "x.csv")],
        "plot rca": ["plot", "rca", str(path), "--out", str(out / "rca.png")],
    }


@pytest.mark.parametrize("command", sorted(_library_cli(Path("x"), Path("y")))
                         + sorted(_store_cli(Path("x"), Path("y"))))
def test_cli_readers_exit_2_with_one_line_and_write_nothing(victim, command, monkeypatch, capsys) -> None:
    path, out = victim
    if command == "library build --out" and path.stat().st_size == 0:
        pytest.skip("an empty file is where a new library may be built")
    args = {**_library_cli(path, out), **_store_cli(path, out)}[command]
    before = _snapshot(path.parent, out)
    code, err = _run_cli(monkeypatch, capsys, *args)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert _snapshot(path.parent, out) == before, command


def test_a_library_is_read_through_a_read_only_connection(tmp_path: Path) -> None:
    path = tmp_path / "lib.sqlite"
    with LibraryStore(path, create=True) as lib:
        lib.init_meta({"format": FORMAT, "version": VERSION, "kind": "grid",
                       "params": CloneParams().to_dict(), "seed": 0, "realisations": 1})
    with LibraryStore(path) as store, pytest.raises(sqlite3.OperationalError, match="readonly"):
        store.db.execute("INSERT INTO meta VALUES ('x', '1')")
    mtime = os.stat(path).st_mtime_ns
    assert load_library(path) == [] and library_summary(path)["rows"] == 0
    assert os.stat(path).st_mtime_ns == mtime and sorted(os.listdir(tmp_path)) == ["lib.sqlite"]
