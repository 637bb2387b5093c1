"""Shape library (warpgrain.clone.library): resumable build, holes, records, training set, CLI, gallery."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from warpgrain.clone import CloneParams, clone, grid_points, load_library, record_to_grain
from warpgrain.clone.library import (
    LibraryStore,
    build_grid_library,
    build_training_library,
    feasible_grid_points,
    library_summary,
    nearest_grid_point,
    stored_feasible_points,
    task_seed,
    verify_library,
)
from warpgrain.errors import UserError
from warpgrain.shape.descriptors import describe
from warpgrain.shape.levelset import polygon_signed_distance

GRID = grid_points()
FAST = CloneParams(max_generations=25)


def _index(R: float, C: float, A: float) -> int:
    return GRID.index((R, C, A))


# Two points that converge within a few generations and one that cannot (R = 1 needs a disk, A = 0.2
# needs a long grain): a hole.
EASY_PTS = [_index(0.5, 1.0, 0.5), _index(0.8, 1.0, 0.8)]
HOLE_PT = _index(1.0, 0.7, 0.2)


def _rows(path) -> list[tuple]:
    with sqlite3.connect(path) as db:
        return db.execute(
            "SELECT point, realisation, status, seed, R, C, A, cost, generations, control_points, boundary "
            "FROM grains ORDER BY point, realisation").fetchall()


@pytest.fixture(scope="module")
def full_build(tmp_path_factory):
    path = tmp_path_factory.mktemp("lib") / "full.sqlite"
    summary = build_grid_library(path, realisations=2, workers=1, probe=1, params=FAST,
                                 points=EASY_PTS + [HOLE_PT])
    return path, summary


def test_build_has_one_row_per_task_and_records_holes(full_build):
    path, summary = full_build
    rows = _rows(path)
    assert [(r[0], r[1]) for r in rows] == sorted((p, k) for p in EASY_PTS + [HOLE_PT] for k in range(2))
    by = {(r[0], r[1]): r[2] for r in rows}
    for p in EASY_PTS:
        assert by[(p, 0)] == by[(p, 1)] == "converged"
    assert by[(HOLE_PT, 0)] == "failed"
    assert by[(HOLE_PT, 1)] == "skipped"  # its probe failed: a hole, not retried
    assert summary["holes"] == [list(GRID[HOLE_PT])]
    assert summary["converged"] == 4 and summary["failed"] == 1 and summary["skipped"] == 1
    assert summary["convergence_rate"] == pytest.approx(4 / 5)
    assert summary["grid_points_filled"] == 2


def test_interrupted_build_resumes_without_duplicates_or_losses(full_build, tmp_path):
    path_full, _ = full_build
    path = tmp_path / "resumed.sqlite"
    pts = EASY_PTS + [HOLE_PT]
    # "Kill" after two grains, then after one more, then finish: the same rows as one clean build.
    build_grid_library(path, realisations=2, workers=1, probe=1, params=FAST, points=pts, max_tasks=2)
    assert len(_rows(path)) == 2
    build_grid_library(path, realisations=2, workers=1, probe=1, params=FAST, points=pts, max_tasks=1)
    assert len(_rows(path)) == 3
    build_grid_library(path, realisations=2, workers=1, probe=1, params=FAST, points=pts)
    assert _rows(path) == _rows(path_full)  # seeds are per task: identical grains, nothing twice
    # Running again does nothing.
    build_grid_library(path, realisations=2, workers=1, probe=1, params=FAST, points=pts)
    assert _rows(path) == _rows(path_full)


def test_sigkill_mid_build_then_rerun_completes(tmp_path, full_build):
    path_full, _ = full_build
    path = tmp_path / "killed.sqlite"
    cmd = [sys.executable, "-m", "warpgrain.cli", "library", "build", "--out", str(path),
           "--realisations", "2", "--workers", "1", "--probe", "1", "--max-generations", "25", "--quiet",
           "--points", ",".join(str(p) for p in EASY_PTS + [HOLE_PT])]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.time() + 120
    n = 0
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
        if path.exists():
            try:
                n = len(_rows(path))
            except sqlite3.OperationalError:
                continue
            if n >= 1:
                break
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert n >= 1
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert _rows(path) == _rows(path_full)


def test_raising_probe_retries_holes_as_a_fresh_build_would(full_build, tmp_path):
    import shutil

    path_full, _ = full_build
    pts = EASY_PTS + [HOLE_PT]
    path = tmp_path / "raised.sqlite"
    shutil.copy(path_full, path)  # built with probe=1: the hole's realisation 1 is "skipped"
    summary = build_grid_library(path, realisations=2, workers=1, probe=2, params=FAST, points=pts)
    fresh = tmp_path / "fresh.sqlite"
    build_grid_library(fresh, realisations=2, workers=1, probe=2, params=FAST, points=pts)
    assert _rows(path) == _rows(fresh)
    assert {(r[0], r[1]): r[2] for r in _rows(path)}[(HOLE_PT, 1)] == "failed"  # run, not skipped
    assert summary["skipped"] == 0
    with sqlite3.connect(path) as db:
        assert json.loads(db.execute("SELECT value FROM meta WHERE key = 'probe'").fetchone()[0]) == 2


def test_lowering_probe_is_refused_and_changes_nothing(full_build, tmp_path):
    import shutil

    path_full, _ = full_build
    path = tmp_path / "lowered.sqlite"
    shutil.copy(path_full, path)
    with sqlite3.connect(path) as db:
        db.execute("UPDATE meta SET value = '2' WHERE key = 'probe'")
    before = path.read_bytes()
    with pytest.raises(UserError, match="probe=2"):
        build_grid_library(path, realisations=2, workers=1, probe=1, params=FAST,
                           points=EASY_PTS + [HOLE_PT])
    assert path.read_bytes() == before


def test_parallel_build_equals_serial(full_build, tmp_path):
    path_full, _ = full_build
    path = tmp_path / "par.sqlite"
    build_grid_library(path, realisations=2, workers=2, probe=1, params=FAST, points=EASY_PTS + [HOLE_PT])
    assert _rows(path) == _rows(path_full)


def test_resume_with_other_settings_is_refused(full_build, tmp_path):
    path = tmp_path / "x.sqlite"
    build_grid_library(path, realisations=1, workers=1, params=FAST, points=EASY_PTS[:1])
    with pytest.raises(UserError, match="was built with params"):
        build_grid_library(path, realisations=1, workers=1, params=CloneParams(max_generations=26),
                           points=EASY_PTS[:1])
    # More realisations is an extension, not a conflict.
    build_grid_library(path, realisations=2, workers=1, params=FAST, points=EASY_PTS[:1])
    assert len(_rows(path)) == 2


def test_records_rebuild_the_stored_grains(full_build):
    path, _ = full_build
    recs = load_library(path)
    assert len(recs) == 4 and all(r.converged for r in recs)
    assert len(load_library(path, include_failed=True)) == 6
    for rec in recs:
        assert rec.control_points.shape == (8, 2) and rec.control_points.dtype == np.float64
        assert rec.boundary.shape == (128, 2) and rec.boundary.dtype == np.float32
        g = record_to_grain(rec, area=6.0)
        d = describe(g)
        assert (d["R"], d["C"], d["A"]) == (rec.R, rec.C, rec.A)  # exactly the stored grain
        assert g.area == pytest.approx(6.0)
        # the stored boundary is that grain at unit area
        unit = np.asarray(rec.boundary, float) * np.sqrt(6.0)
        dist = np.abs(polygon_signed_distance(g.vertices, unit))
        assert dist.max() < 1e-5 * g.equivalent_diameter  # on the boundary up to float32 rounding
        # and the seed reproduces it with clone()
        g2, rep = clone(rec.target, seed=rec.seed, params=FAST)
        np.testing.assert_array_equal(g2.vertices, g.vertices)
        assert rep.seed == task_seed(0, rec.point, rec.realisation, 0)


def test_training_set_builds_until_n_converged_and_resumes(tmp_path):
    path = tmp_path / "train.sqlite"
    p = CloneParams(max_generations=10)
    build_training_library(path, n=2, workers=1, params=p, max_tasks=1)
    with LibraryStore(path) as s:
        assert s.count() == 1
    summary = build_training_library(path, n=2, workers=1, params=p)
    assert summary["converged"] == 2 and summary["kind"] == "training"
    recs = load_library(path, include_failed=True)
    # sample indices are consecutive; failures were replaced by the next sample, none twice
    assert [r.point for r in recs] == list(range(len(recs)))
    assert recs[-1].converged
    for r in recs:
        assert 0.2 <= r.target[0] <= 1.0 and 0.7 <= r.target[1] <= 1.0 and 0.2 <= r.target[2] <= 1.0
    n_rows = len(recs)
    build_training_library(path, n=2, workers=1, params=p)  # already complete: nothing new
    assert len(load_library(path, include_failed=True)) == n_rows


def test_parallel_training_set_equals_serial(tmp_path):
    """Two workers hold their submissions while the grains in flight could still reach n, so they
    run exactly the samples a serial build runs (the first n converged and the failures before)."""
    p = CloneParams(max_generations=10)
    serial, parallel = tmp_path / "serial.sqlite", tmp_path / "parallel.sqlite"
    build_training_library(serial, n=3, workers=1, params=p)
    build_training_library(parallel, n=3, workers=2, params=p)
    assert _rows(parallel) == _rows(serial)


def test_training_set_skips_targets_outside_the_feasible_grid_points(tmp_path, full_build):
    path_grid, _ = full_build
    feasible = feasible_grid_points(path_grid)
    assert feasible == sorted(EASY_PTS)
    path = tmp_path / "train_feasible.sqlite"
    summary = build_training_library(path, n=1, workers=1, params=CloneParams(max_generations=40),
                                     feasible=feasible)
    recs = load_library(path, include_failed=True)
    ran = [r for r in recs if r.status != "skipped"]
    assert ran and summary["converged"] == 1
    for r in recs:
        assert (nearest_grid_point(r.target) in feasible) == (r.status != "skipped")
    with pytest.raises(UserError, match="feasible_points"):
        build_training_library(path, n=1, workers=1, params=CloneParams(max_generations=40), feasible=None)
    assert stored_feasible_points(path) == feasible  # what a resumed CLI build reuses


def test_nearest_grid_point():
    assert nearest_grid_point((0.2, 0.7, 0.2)) == 0
    assert nearest_grid_point((0.96, 0.99, 0.96)) == len(GRID) - 1
    assert GRID[nearest_grid_point((0.54, 0.86, 0.26))] == (0.5, 0.9, 0.3)


def test_verify_finds_and_fixes_rows_from_other_shape_code(full_build, tmp_path):
    import shutil

    path = tmp_path / "stale.sqlite"
    shutil.copy(full_build[0], path)
    assert verify_library(path)["max_descriptor_change"] < 1e-12  # fresh build: nothing to fix
    a, b = EASY_PTS
    with sqlite3.connect(path) as db:
        # Stale descriptors on one row; another row's grain replaced by a grain of another target.
        db.execute("UPDATE grains SET R = R + 0.1 WHERE point = ? AND realisation = 0", (a,))
        sql = "SELECT control_points FROM grains WHERE point = ? AND realisation = 0"
        cp = db.execute(sql, (b,)).fetchone()[0]
        db.execute("UPDATE grains SET control_points = ? WHERE point = ? AND realisation = 1", (cp, a))
    rep = verify_library(path)
    assert rep["max_descriptor_change"] > 0.09 and rep["no_longer_converged"] == 1 and not rep["fixed"]
    assert len(_rows(path)) == 6  # a dry run changes nothing
    rep = verify_library(path, fix=True)
    assert rep["fixed"] and rep["no_longer_converged"] == 1
    rows = {(r[0], r[1]): r for r in _rows(path)}
    assert (a, 1) not in rows  # deleted: the next build re-runs it
    good = {(r[0], r[1]): r for r in _rows(full_build[0])}
    assert rows[(a, 0)][4] == good[(a, 0)][4]  # R restored to describe() of the stored grain
    assert verify_library(path)["max_descriptor_change"] < 1e-12
    build_grid_library(path, realisations=2, workers=1, probe=1, params=FAST, points=EASY_PTS + [HOLE_PT])
    assert _rows(path) == _rows(full_build[0])


def test_build_records_the_code_fingerprint(full_build, tmp_path, monkeypatch):
    import shutil

    import warpgrain.clone.library as lib

    path = tmp_path / "fp.sqlite"
    shutil.copy(full_build[0], path)
    assert LibraryStore(path).meta["code"] == lib.code_fingerprint()
    monkeypatch.setattr(lib, "code_fingerprint", lambda: "other-code")
    summary = build_grid_library(path, realisations=2, workers=1, probe=1, params=FAST,
                                 points=EASY_PTS + [HOLE_PT])
    assert summary["code_changed"] is True
    assert LibraryStore(path).meta["code"] == "other-code"


def test_missing_or_foreign_file_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="library not found"):
        load_library(tmp_path / "none.sqlite")
    bad = tmp_path / "bad.sqlite"
    bad.write_text("not a database at all" * 100)
    with pytest.raises(UserError, match="not a warpgrain library"):
        library_summary(bad)


def test_cli_info_and_gallery(full_build, tmp_path):
    from typer.testing import CliRunner

    from warpgrain.cli import app

    path, _ = full_build
    res = CliRunner().invoke(app, ["library", "info", str(path)])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["converged"] == 4 and info["holes"] == [list(GRID[HOLE_PT])]
    assert info["descriptor_abs_error"]["R"]["max"] < np.sqrt(FAST.tolerance)

    out = tmp_path / "gallery.png"
    res = CliRunner().invoke(app, ["plot", "gallery", str(path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    import matplotlib.image as mpimg

    img = mpimg.imread(out)
    assert img.shape[0] > 500 and img.shape[1] > 500
    dark = (img[..., :3].mean(axis=2) < 0.3).sum()
    assert dark > 200  # the grains are drawn (filled, dark)


def test_gallery_draws_a_grain_per_converged_point_and_empty_boxes(full_build, tmp_path):
    from warpgrain.plots import plot_gallery

    path, _ = full_build
    recs = load_library(path, include_failed=True)
    a = plot_gallery(recs, tmp_path / "a.png")
    b = plot_gallery([r for r in recs if r.point != EASY_PTS[0]], tmp_path / "b.png")
    import matplotlib.image as mpimg

    da = (mpimg.imread(a)[..., :3].mean(axis=2) < 0.3).sum()
    db = (mpimg.imread(b)[..., :3].mean(axis=2) < 0.3).sum()
    assert da > db  # one grain fewer, fewer dark pixels


def test_build_says_its_total_work_first_and_an_eta_on_every_line(monkeypatch, capsys, tmp_path):
    """Issue 18 item 2: a long job states its total work when it starts and its progress against
    it; a resumed build counts what the file already holds."""
    from cli_helpers import run_cli

    out = tmp_path / "lib.sqlite"
    argv = ["library", "build", "--out", str(out), "--points", "3,7", "--max-generations", "3",
            "--workers", "1"]
    code, _, err = run_cli(monkeypatch, capsys, *argv, "--realisations", "1")
    assert code == 0, err
    lines = err.strip().splitlines()
    assert lines[0].startswith("library build: 0 of 2 grid rows (2 points x 1 realisations")
    assert "2 to go" in lines[0]
    progress = [ln for ln in lines[1:] if "] #" in ln]
    assert len(progress) == 2
    assert progress[0].split()[-3] == "1/2" and progress[1].split()[-3] == "2/2"
    assert all(" ETA " in ln for ln in progress) and progress[-1].endswith("ETA 0:00:00")
    code, _, err = run_cli(monkeypatch, capsys, *argv, "--realisations", "2")
    assert code == 0, err
    first = err.splitlines()[0]
    assert first.startswith("library build: 2 of 4 grid rows") and "2 to go" in first
