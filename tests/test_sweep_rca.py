"""The (R, C, A) sweep: task planning from a library, resume, per-point averages, CLI, Fig. 5 plot.

The pluviation is replaced by a cheap deterministic stand-in (`fake_rca_task`, same payload and
record layout) so these tests run in seconds; `test_real_pluviation_task` runs the real engine
on a tiny pour when it is available.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warpgrain.clone.library import FORMAT, VERSION, LibraryStore, load_library
from warpgrain.errors import UserError
from warpgrain.sweep.rca import (
    RCASweep,
    aggregate,
    library_holes,
    plan_tasks,
    run_rca_sweep,
    shape_id,
    sweep_holes,
    sweeps_in,
    task_metadata,
)
from warpgrain.sweep.store import ResultStore

# (point index, (R, C, A), converged realisations, failed realisations)
POINTS = [
    (0, (0.2, 1.0, 0.2), 2, 0),
    (1, (0.7, 1.0, 0.7), 3, 0),
    (2, (0.7, 0.9, 0.4), 1, 1),
    (3, (0.5, 0.8, 0.5), 0, 2),  # a hole: the GA found nothing
    (4, (1.0, 0.7, 1.0), 2, 0),
]


def _ellipse_points(aspect: float, k: int = 8, area: float = 300.0, phase: float = 0.0) -> np.ndarray:
    a = math.sqrt(area / (math.pi * aspect))
    t = 2 * math.pi * np.arange(k) / k + phase
    return np.stack([a * np.cos(t), a * aspect * np.sin(t)], axis=1)


def write_library(path: Path) -> Path:
    """A small grid library written through the library's own store API."""
    from warpgrain.clone.ga import CloneParams

    with LibraryStore(path, create=True) as lib:
        lib.init_meta({"format": FORMAT, "version": VERSION, "kind": "grid",
                       "params": CloneParams().to_dict(), "seed": 0, "realisations": 3})
        for point, (R, C, A), n_ok, n_bad in POINTS:
            for real in range(n_ok + n_bad):
                ok = real < n_ok
                cp = _ellipse_points(max(A, 0.3), phase=0.1 * real)
                lib.insert({
                    "point": point, "realisation": real, "R_target": R, "C_target": C, "A_target": A,
                    "status": "converged" if ok else "failed", "seed": 100 * point + real, "attempts": 1,
                    "R": R + 0.001 * real, "C": C, "A": A, "cost": 1e-4 if ok else 0.5, "generations": 5,
                    "wall_s": 0.1, "control_points": cp.astype("<f8").tobytes(), "boundary": None,
                })
    return path


@pytest.fixture()
def library(tmp_path: Path) -> Path:
    return write_library(tmp_path / "lib.sqlite")


def fake_rca_task(payload: dict) -> dict:
    """Stand-in pluviation: phi falls with C, Z rises as A falls, a little seed noise."""
    R, C, A = payload["target"]
    rng = np.random.default_rng([payload["seed"], payload["point"]])
    rec = {"phi": 0.5 + 0.3 * C + 0.01 * rng.random(), "Z": 3.0 + (1.0 - A) + 0.1 * rng.random(),
           "n_in_rve": 100 + payload["seed"], "at_rest": True, "steps": 1000, "wall_s": 0.0,
           "preset": payload["preset"], "seed": payload["seed"], "n_grains": payload["n"]}
    rec.update(task_metadata(payload))
    return rec


def test_plan_tasks_points_holes_order_and_keys(library: Path) -> None:
    records = load_library(library, include_failed=True)
    spec = RCASweep(library=str(library), realisations=2, repeats=3, n=90, preset="fast", seed=10)
    tasks, holes = plan_tasks(records, spec)
    with_grains = [p for p in POINTS if p[2] > 0]
    assert holes == [(0.5, 0.8, 0.5)]
    assert len(tasks) == 3 * len(with_grains)
    # Repeat-major: every point's first repeat before any second repeat.
    assert [t.key.seed for t in tasks] == [10] * 4 + [11] * 4 + [12] * 4
    assert [t.key.shape_id for t in tasks[:4]] == [shape_id(*p[1]) for p in with_grains]
    assert shape_id(0.7, 0.9, 0.4) == "R0.70-C0.90-A0.40"
    by_id = {t.key.shape_id: t for t in tasks if t.key.seed == 10}
    # At most `realisations` shapes, the lowest-numbered converged ones; failed ones never.
    assert [r.realisation for r in by_id["R0.70-C1.00-A0.70"].payload["records"]] == [0, 1]
    assert [r.realisation for r in by_id["R0.70-C0.90-A0.40"].payload["records"]] == [0]
    # One config hash per point, the same for all its repeats; the sweep hash shared by all.
    per_point = {(t.key.shape_id, t.key.config_hash) for t in tasks}
    assert len(per_point) == 4 and len({t.key.config_hash for t in tasks}) == 4
    assert {t.payload["sweep"] for t in tasks} == {spec.sweep_hash()}
    # Same spec, same keys (a resumed sweep finds its rows), also from a re-indexed library;
    # any setting change, new keys.
    assert [t.key for t in plan_tasks(records, spec)[0]] == [t.key for t in tasks]
    reindexed = [dataclasses.replace(r, point=r.point + 100) for r in records]
    assert [t.key for t in plan_tasks(reindexed, spec)[0]] == [t.key for t in tasks]
    moved = [dataclasses.replace(r, control_points=r.control_points * 1.01) for r in records]
    assert not {t.key for t in plan_tasks(moved, spec)[0]} & {t.key for t in tasks}
    for change in ({"n": 91}, {"preset": "paper"}, {"box": (54.0, 402.0)}, {"dtype": "float64"},
                   {"device": "cuda"}, {"realisations": 1}):
        other = RCASweep(**{**spec.__dict__, **change})
        assert not {t.key for t in plan_tasks(records, other)[0]} & {t.key for t in tasks}, change
    assert RCASweep(**{**spec.__dict__, "device": "cuda:1"}).sweep_hash() == RCASweep(
        **{**spec.__dict__, "device": "cuda"}).sweep_hash()
    # Filters and the minimum number of realisations.
    only_c1, _ = plan_tasks(records, RCASweep(library="x", repeats=1, C=(1.0,)))
    assert {t.key.shape_id for t in only_c1} == {"R0.20-C1.00-A0.20", "R0.70-C1.00-A0.70"}
    min2, holes2 = plan_tasks(records, RCASweep(library="x", repeats=1, min_realisations=2))
    assert "R0.70-C0.90-A0.40" not in {t.key.shape_id for t in min2} and (0.7, 0.9, 0.4) in holes2
    assert library_holes(records) == [(0.5, 0.8, 0.5)]
    assert library_holes(records, min_realisations=2) == [(0.5, 0.8, 0.5), (0.7, 0.9, 0.4)]


def test_spec_rejects_bad_values() -> None:
    for bad in ({"repeats": 0}, {"n": -1}, {"realisations": 0}, {"dtype": "float16"},
                {"box": (108.0,)}, {"t_max": float("nan")}, {"C": (1.5,)},
                {"realisations": 2, "min_realisations": 3}):
        with pytest.raises(UserError):
            RCASweep(library="x", **bad)
    with pytest.raises(UserError, match="preset"):
        RCASweep(library="x", preset="slow").sweep_config()


def test_sweep_resumes_and_averages(library: Path, tmp_path: Path) -> None:
    store = tmp_path / "rca.sqlite"
    spec = RCASweep(library=str(library), realisations=2, repeats=2, n=90, preset="fast")
    first = run_rca_sweep(spec, store, backend="serial", progress=False, task_fn=fake_rca_task)
    assert (first["tasks"], first["done"], first["skipped"], first["failed"]) == (8, 8, 0, 0)
    assert (first["grid_points"], first["holes"], first["points_with_results"]) == (4, 1, 4)
    again = run_rca_sweep(spec, store, backend="serial", progress=False, task_fn=fake_rca_task)
    assert (again["done"], again["skipped"]) == (0, 8)
    more = RCASweep(**{**spec.__dict__, "repeats": 3})  # one more repeat: only the new seed runs
    third = run_rca_sweep(more, store, backend="serial", progress=False, task_fn=fake_rca_task)
    assert (third["done"], third["skipped"]) == (4, 8)
    with ResultStore(store, kind="rca", readonly=True) as st:
        rows = list(st.rows())
        assert json.loads(st.meta[f"sweep:{spec.sweep_hash()}"])["repeats"] == 3
        assert sweep_holes(st, spec.sweep_hash()) == [(0.5, 0.8, 0.5)]
    assert len(rows) == 12 and sweeps_in(rows) == {spec.sweep_hash(): 12}
    points = aggregate(rows)
    assert [(p["C"], p["A"], p["R"]) for p in points] == [(1.0, 0.2, 0.2), (1.0, 0.7, 0.7), (0.9, 0.4, 0.7),
                                                          (0.7, 1.0, 1.0)]
    for p in points:
        recs = [r for k, r in rows if k.shape_id == p["shape_id"]]
        phi = np.array([r["phi"] for r in recs])
        assert p["repeats"] == 3 and p["phi"] == pytest.approx(phi.mean())
        assert p["phi_std"] == pytest.approx(phi.std(ddof=1))
        assert p["at_rest"] == 1.0 and p["n_in_rve"] == pytest.approx(101.0)
        assert p["n_shapes"] == min(2, next(q[2] for q in POINTS if shape_id(*q[1]) == p["shape_id"]))


def test_aggregate_needs_a_choice_between_sweeps(library: Path, tmp_path: Path) -> None:
    store = tmp_path / "rca.sqlite"
    a = RCASweep(library=str(library), repeats=1, n=90, preset="fast")
    b = RCASweep(library=str(library), repeats=1, n=120, preset="fast")
    for spec in (a, b):
        run_rca_sweep(spec, store, backend="serial", progress=False, task_fn=fake_rca_task)
    with ResultStore(store, kind="rca", readonly=True) as st:
        rows = list(st.rows())
    with pytest.raises(UserError, match="several sweeps"):
        aggregate(rows)
    picked = aggregate(rows, sweep=b.sweep_hash()[:6])  # a unique prefix is enough
    assert len(picked) == 4
    with pytest.raises(UserError, match="no sweep"):
        aggregate(rows, sweep="zzzz")


def test_missing_library_and_empty_selection(tmp_path: Path, library: Path) -> None:
    with pytest.raises(UserError, match="library not found"):
        run_rca_sweep(RCASweep(library=str(tmp_path / "none.sqlite")), tmp_path / "s.sqlite", progress=False)
    with pytest.raises(UserError, match="nothing to sweep"):
        run_rca_sweep(RCASweep(library=str(library), C=(0.8,)), tmp_path / "s.sqlite",
                      backend="serial", progress=False, task_fn=fake_rca_task)


@pytest.fixture()
def cli(capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch):
    """Run ``warpgrain ARGS`` in this process (as `warpgrain.cli.main`, so user errors exit 2)."""
    from warpgrain.cli import main

    def run(*args: str) -> subprocess.CompletedProcess:
        capsys.readouterr()
        monkeypatch.setattr(sys, "argv", ["warpgrain", *args])
        try:
            main()
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(args, code, out, err)

    return run


def test_cli_plot_export_status_and_errors(library: Path, tmp_path: Path, cli) -> None:
    from PIL import Image

    _cli = cli

    store = tmp_path / "rca.sqlite"
    run_rca_sweep(RCASweep(library=str(library), realisations=2, repeats=2, n=90, preset="fast"), store,
                  backend="serial", progress=False, task_fn=fake_rca_task)
    png = tmp_path / "fig5.png"
    res = _cli("plot", "rca", str(store), "--out", str(png))
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout) == {"out": str(png), "grid_points": 4, "holes": 1}
    res = _cli("plot", "rca", str(store), "--out", str(png), "--library", str(library))
    assert res.returncode == 0 and json.loads(res.stdout)["holes"] == 1
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size[0] > 1.5 * im.size[1]  # 4 columns x 2 rows
    avg = tmp_path / "avg.csv"
    res = _cli("sweep", "export", str(store), "--out", str(avg), "--averaged")
    assert res.returncode == 0, res.stderr
    lines = avg.read_text().splitlines()
    assert len(lines) == 5 and lines[0].startswith("shape_id,R,C,A,phi,Z")
    res = _cli("sweep", "export", str(store), "--out", str(tmp_path / "all.parquet"))
    assert res.returncode == 0 and json.loads(res.stdout)["rows"] == 8
    res = _cli("sweep", "rca", "--library", str(library), "--store", str(store), "--realisations", "2",
               "--repeats", "3", "--n", "90", "--preset", "fast", "--dry-run")
    assert res.returncode == 0, res.stderr
    plan = json.loads(res.stdout)
    assert (plan["tasks"], plan["already_done"], plan["grid_points"], plan["holes"]) == (12, 8, 4, 1)
    res = _cli("sweep", "status", str(store))
    assert res.returncode == 0 and json.loads(res.stdout)["rows"] == 8
    # A foreign file: one clear line, exit 2, file untouched.
    notes = tmp_path / "notes.txt"
    notes.write_text("not a database\n" * 100)
    res = _cli("plot", "rca", str(notes), "--out", str(tmp_path / "x.png"))
    assert res.returncode == 2 and res.stderr.startswith("error: ")
    assert "not a warpgrain results store" in res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert notes.read_text() == "not a database\n" * 100
    new_store = str(tmp_path / "s.sqlite")
    res = _cli("sweep", "rca", "--library", str(tmp_path / "none.sqlite"), "--store", new_store)
    assert res.returncode == 2 and "library not found" in res.stderr
    res = _cli("sweep", "rca", "--library", str(library), "--store", new_store, "--preset", "slow")
    assert res.returncode == 2 and "preset" in res.stderr
    res = _cli("sweep", "rca", "--library", str(library), "--store", str(notes))
    assert res.returncode == 2 and "not a warpgrain results store" in res.stderr


def test_plot_marks_holes_blank(tmp_path: Path) -> None:
    from PIL import Image

    from warpgrain.plots import plot_rca_maps

    pts = [{"R": 0.2, "C": 1.0, "A": 0.2, "phi": 0.9, "Z": 4.5, "repeats": 1},
           {"R": 1.0, "C": 0.7, "A": 1.0, "phi": 0.7, "Z": 3.5, "repeats": 1}]
    axis = (0.2, 0.6, 1.0)
    out = plot_rca_maps(pts, tmp_path / "f.png", C_values=(1.0, 0.7), R_values=axis, A_values=axis,
                        annotate=False)
    with Image.open(out) as im:
        rgb = np.asarray(im.convert("RGB"), dtype=np.int32)
    # Mostly blank: per quantity, one filled cell in each of 2 panels of 9 cells (plus colour bars).
    coloured = np.abs(rgb - rgb.mean(axis=2, keepdims=True)).sum(axis=2) > 60
    assert 0.01 < coloured.mean() < 0.15


def test_real_pluviation_same_rows_on_both_backends(library: Path, tmp_path: Path) -> None:
    # One tiny real pour (8 grains of 2 shapes, 2 s of simulated time) through the whole path:
    # library -> tasks -> worker process -> engine + measurement -> store, on each backend.
    spec = RCASweep(library=str(library), realisations=2, repeats=1, n=8, preset="fast", box=(14.0, 402.0),
                    rve_diameter=8.0, t_max=2.0, C=(1.0,), A=(0.2,))
    rows = {}
    for backend in ("local", "dask"):
        store = tmp_path / f"{backend}.sqlite"
        summary = run_rca_sweep(spec, store, backend=backend, n_workers=1, progress=False)
        assert (summary["done"], summary["failed"]) == (1, 0), summary["failures"]
        with ResultStore(store, kind="rca", readonly=True) as st:
            rows[backend] = list(st.rows())
    (key_l, rec_l), = rows["local"]
    (key_d, rec_d), = rows["dask"]
    assert key_l == key_d and key_l.shape_id == "R0.20-C1.00-A0.20"
    timing = {"wall_s", "pour_wall_s", "cpu_s", "steps_per_s"}  # seconds: the only fields that may differ
    same_l = {k: v for k, v in rec_l.items() if k not in timing}
    assert same_l == {k: v for k, v in rec_d.items() if k not in timing}
    assert rec_l["n_grains"] == 8 and rec_l["steps"] > 1000 and 0.0 < rec_l["phi"] < 1.0
    assert rec_l["realisations"] == [0, 1] and rec_l["preset"] == "fast" and "record" not in rec_l
