"""The shape library: GA grains over the paper's (R, C, A) grid, or a uniform sample for VAE training.

File format (one SQLite 3 file, e.g. ``data/library/rca.sqlite``)
----------------------------------------------------------------
Table ``meta`` (``key TEXT PRIMARY KEY, value TEXT``), values JSON-encoded:

- ``format`` = "warpgrain-library", ``version`` = 1;
- ``kind``: "grid" (the paper's R x C x A grid) or "training" (uniform random targets);
- ``params``: the `CloneParams` of every run (dict); ``seed``: the base seed (int);
- ``grid``: {"R": [...], "C": [...], "A": [...]} the grid axes (kind "grid");
- ``ranges``: {"R": [lo, hi], "C": [lo, hi], "A": [lo, hi]} the sampling box (kind "training");
- ``attempts``: GA runs (different seeds) tried per task before it counts as failed;
- ``probe``: kind "grid": a grid point whose first ``probe`` realisations all failed is a hole and
  its other realisations are not tried (rows with status "skipped");
- ``n_boundary``: boundary samples per grain (128);
- ``code``: `code_fingerprint` of the GA and shape source of the last build run (a change means
  the rows may come from two versions of the descriptors: ``warpgrain library verify --fix``).

Table ``grains``, one row per task, i.e. per (grid point, realisation) for kind "grid" and per
sample index (realisation 0) for kind "training"; primary key ``(point, realisation)``:

==================  ==========  ==================================================================
column              type        meaning
==================  ==========  ==================================================================
point               INTEGER     grid-point index ``(iR * nC + iC) * nA + iA``, or sample index
realisation         INTEGER     0 .. realisations-1 (kind "grid"), 0 (kind "training")
R_target, C_target,
A_target            REAL        the target
status              TEXT        "converged", "failed" (every attempt failed) or "skipped" (hole)
seed                INTEGER     seed of the stored run (``clone(target, seed, params)`` redoes it)
attempts            INTEGER     GA runs made for this task
R, C, A             REAL        achieved descriptors (``describe()`` of the grain), NULL if skipped
cost                REAL        eq. 4 cost of the stored grain
generations         INTEGER     generations of the stored run
wall_s              REAL        seconds spent on the task (all attempts)
control_points      BLOB        (K, 2) float64 little-endian: Cartesian control points, GA frame
                                and units (start ellipse area 300); ``record_to_grain`` rebuilds
                                the grain from these exactly as `clone` built it
boundary            BLOB        (n_boundary, 2) float32 little-endian: the grain's boundary at
                                uniform arc length, local frame (centroid 0, major axis on x),
                                counter-clockwise, scaled to area 1 m^2 (multiply by sqrt(area))
==================  ==========  ==================================================================

Failed tasks store their best (non-converged) grain too. Each task's row is written in its own
transaction, so a killed build keeps every finished grain and a restart (same command) runs only
the tasks without a row; seeds are derived from (base seed, point, realisation, attempt), so a
resumed build stores exactly what an uninterrupted one would.

When the shape code changes (``warpgrain library verify FILE --fix``)
--------------------------------------------------------------------
A library's R, C, A columns must be what ``describe()`` of the stored grain says now, and whether a
grain counts for its target must follow the GA tolerance (eq. 4 cost < ``CloneParams.tolerance``),
exactly as a fresh build would decide it. ``verify --fix`` therefore recomputes every stored grain
with the current code and, in one transaction: updates R, C, A and cost of every row; marks a
"failed" row that now meets the tolerance "converged"; and DELETES a "converged" row whose grain no
longer meets it. Deleting, rather than relabelling it "failed", because that grain's GA run never
failed under the current definition (it stopped early because the old one said it had converged):
a "failed" row would count as a failed run towards a grid hole and a resumed build would never
retry the task, while a missing row is simply re-run by the same build command (same seed, current
code). Until then such a grid point may show no converged grain (``library info`` lists it among
the holes). "skipped" rows of a grid point that now has a converged grain are deleted too, so that
they run. The file's ``code`` fingerprint is set to the current code.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from warpgrain.clone.ga import CloneParams, clone, grain_from_control_points
from warpgrain.errors import UserError
from warpgrain.pool import Executor, make_pool
from warpgrain.shape.grain import Grain, resample_closed

FORMAT = "warpgrain-library"
VERSION = 1
N_BOUNDARY = 128
GRID_R = tuple(round(0.2 + 0.1 * i, 1) for i in range(9))
"""Roundness axis of the paper's grid: 0.2 .. 1.0 step 0.1."""
GRID_C = tuple(round(0.7 + 0.1 * i, 1) for i in range(4))
"""Convexity axis: 0.7 .. 1.0 step 0.1."""
GRID_A = tuple(round(0.2 + 0.1 * i, 1) for i in range(9))
"""Aspect-ratio axis: 0.2 .. 1.0 step 0.1."""
TRAINING_RANGES = {"R": (0.2, 1.0), "C": (0.7, 1.0), "A": (0.2, 1.0)}
"""Sampling box of the VAE training set: the grid's box."""

_SQLITE_HEADER = b"SQLite format 3\x00"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS grains (
    point INTEGER NOT NULL,
    realisation INTEGER NOT NULL,
    R_target REAL NOT NULL, C_target REAL NOT NULL, A_target REAL NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('converged', 'failed', 'skipped')),
    seed INTEGER, attempts INTEGER NOT NULL,
    R REAL, C REAL, A REAL, cost REAL, generations INTEGER, wall_s REAL,
    control_points BLOB, boundary BLOB,
    PRIMARY KEY (point, realisation)
);
"""


@dataclass(frozen=True)
class LibraryRecord:
    """One row of a library: a task's target and its GA result."""

    point: int
    """Grid-point index (kind "grid") or sample index (kind "training")."""
    realisation: int
    """Realisation number at the grid point (0 for training samples)."""
    target: tuple[float, float, float]
    """Target (R, C, A)."""
    status: str
    """"converged", "failed" or "skipped"."""
    seed: int | None
    """Seed of the stored GA run."""
    attempts: int
    """GA runs made for the task."""
    R: float | None
    """Achieved roundness (``describe()`` of the grain)."""
    C: float | None
    """Achieved convexity."""
    A: float | None
    """Achieved aspect ratio."""
    cost: float | None
    """Eq. 4 cost of the stored grain."""
    generations: int | None
    """Generations of the stored run."""
    wall_s: float | None
    """Seconds spent on the task, all attempts."""
    control_points: np.ndarray | None
    """(K, 2) float64, GA units: Cartesian control points in the GA frame."""
    boundary: np.ndarray | None
    """(n_boundary, 2) float32, m: boundary at area 1 m^2 in the grain's local frame."""
    spline_samples: int = 500
    """Spline samples used to build the grain (the library's ``CloneParams.n_spline``)."""

    @property
    def converged(self) -> bool:
        """True when the GA met the tolerance for this task."""
        return self.status == "converged"


# ============================================================================ tasks and seeds
def grid_points() -> list[tuple[float, float, float]]:
    """The paper's 324 (R, C, A) grid points, in ``point``-index order."""
    return [(r, c, a) for r in GRID_R for c in GRID_C for a in GRID_A]


def nearest_grid_point(target: tuple[float, float, float]) -> int:
    """Index of the grid point nearest to ``target`` (each coordinate rounded to the grid, clipped)."""
    idx = []
    for v, axis in zip(target, (GRID_R, GRID_C, GRID_A), strict=True):
        idx.append(int(np.clip(round((float(v) - axis[0]) / 0.1), 0, len(axis) - 1)))
    return (idx[0] * len(GRID_C) + idx[1]) * len(GRID_A) + idx[2]


def feasible_grid_points(path: str | os.PathLike) -> list[int]:
    """Grid-point indices where a grid library has at least one converged grain."""
    with LibraryStore(path) as store:
        if store.meta.get("kind") != "grid":
            raise UserError(f"{path} is not a grid library (build one with `warpgrain library build`)")
        rows = store.db.execute("SELECT DISTINCT point FROM grains WHERE status = 'converged'")
        return sorted(p for (p,) in rows)


def stored_feasible_points(path: str | os.PathLike) -> list[int] | None:
    """The ``feasible_points`` a training library at ``path`` was started with (None if the file
    does not exist yet or was built without them)."""
    if not Path(path).is_file():
        return None
    with LibraryStore(path) as store:
        value = store.meta.get("feasible_points")
    return None if value is None else [int(p) for p in value]


def task_seed(base_seed: int, point: int, realisation: int, attempt: int) -> int:
    """Seed (63-bit int) of one GA run, independent of scheduling and of other tasks."""
    ss = np.random.SeedSequence([int(base_seed), int(point), int(realisation), int(attempt)])
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def training_target(base_seed: int, index: int) -> tuple[float, float, float]:
    """Target of training sample ``index``: uniform in `TRAINING_RANGES`, from (base seed, index)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(base_seed), 0x7A1, int(index)]))
    return tuple(float(round(rng.uniform(*TRAINING_RANGES[k]), 6)) for k in "RCA")  # type: ignore[return-value]


def run_task(
    point: int, realisation: int, target: tuple[float, float, float], base_seed: int, attempts: int,
    params: CloneParams,
) -> dict[str, Any]:
    """Run up to ``attempts`` GA runs for one task; the row (dict) for table ``grains``.

    Stops at the first converged run; otherwise keeps the lowest-cost run. Runs in a worker process.
    """
    t0 = time.perf_counter()
    best: tuple[Grain, Any] | None = None
    n = 0
    for attempt in range(attempts):
        n += 1
        grain, rep = clone(target, task_seed(base_seed, point, realisation, attempt), params)
        if best is None or rep.cost < best[1].cost:
            best = (grain, rep)
        if rep.converged:
            break
    assert best is not None
    grain, rep = best
    cp = np.asarray(grain.meta["control_points_ga"], dtype="<f8")
    unit = grain.scaled_to_area(1.0)
    boundary, _ = resample_closed(np.asarray(unit.vertices), N_BOUNDARY)
    return {
        "point": point, "realisation": realisation,
        "R_target": target[0], "C_target": target[1], "A_target": target[2],
        "status": "converged" if rep.converged else "failed",
        "seed": rep.seed, "attempts": n, "R": rep.R, "C": rep.C, "A": rep.A, "cost": rep.cost,
        "generations": rep.generations, "wall_s": time.perf_counter() - t0,
        "control_points": cp.tobytes(), "boundary": boundary.astype("<f4").tobytes(),
    }


def _run_task_args(args: tuple) -> dict[str, Any]:
    return run_task(*args)


# ============================================================================ the store
class LibraryStore:
    """An open library file: meta, finished tasks, and atomic one-row-per-task inserts.

    Readers (``create=False``, the default) get a read-only connection: a library is never written
    by looking at it, and a foreign or corrupt file is refused with a `UserError` before anything
    could touch it (no schema, no commit, no -journal/-wal/-shm files). Writers are the builder
    (``create=True``: the file may be absent or empty) and ``verify --fix`` (``readonly=False``);
    an existing non-empty file is validated read-only first, so they refuse foreign files unchanged
    too.
    """

    def __init__(self, path: str | os.PathLike, create: bool = False, readonly: bool | None = None) -> None:
        self.path = Path(path)
        self.readonly = (not create) if readonly is None else bool(readonly)
        if create and self.readonly:
            raise ValueError("a library cannot be created read-only")
        if self.path.is_dir():
            raise UserError(f"{self.path} is a directory, not a library file; pass a file path")
        if not create and not self.path.is_file():
            raise UserError(f"library not found: {self.path} (build one with `warpgrain library build`)")
        if not create or (self.path.is_file() and self.path.stat().st_size > 0):
            # A builder resuming a file killed between its schema and its meta finds an empty meta
            # table: its own file, so only readers insist on the format entry.
            ro = self._open_validated(require_format=self.readonly)
            if self.readonly:
                self.db = ro
                return
            ro.close()
        if create:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(str(self.path), timeout=60.0)
        try:
            self.db.executescript(_SCHEMA)
        except sqlite3.DatabaseError as err:
            self.db.close()
            raise UserError(f"{self.path} is not a warpgrain library ({err})") from None
        self.db.commit()

    def _refuse(self, reason: str) -> UserError:
        return UserError(f"{self.path} is not a warpgrain library ({reason}); it was not modified")

    def _open_validated(self, require_format: bool) -> sqlite3.Connection:
        """A read-only connection to the file after checking it is a library (else `UserError`)."""
        # Plain reads first: SQLite itself is only let near files that look like ours.
        try:
            with open(self.path, "rb") as fh:
                header = fh.read(100)
        except OSError as err:
            raise UserError(f"cannot read library {self.path}: {err.strerror or err}") from None
        if not header:
            raise self._refuse("the file is empty")
        if not header.startswith(_SQLITE_HEADER):
            raise self._refuse("not an SQLite database")
        if len(header) < 100:
            raise self._refuse("truncated SQLite file")
        if header[18] == 2 or header[19] == 2:
            # Opening a WAL-mode database, even read-only, creates -wal and -shm files next to it;
            # libraries are never WAL (the builder keeps SQLite's default rollback journal).
            raise self._refuse("an SQLite database in WAL mode, which libraries never use")
        try:
            conn = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, timeout=60.0)
        except sqlite3.DatabaseError as err:
            raise self._refuse(f"cannot open it: {err}") from None
        try:
            tables = {name for (name,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {"meta", "grains"} <= tables:
                raise self._refuse("no meta and grains tables")
            row = conn.execute("SELECT value FROM meta WHERE key = 'format'").fetchone()
            fmt = None if row is None else json.loads(row[0])
            if fmt is None and require_format:
                raise self._refuse("no format entry in its meta table")
            if fmt is not None and fmt != FORMAT:
                raise self._refuse(f"format {fmt!r}")
        except (sqlite3.DatabaseError, ValueError) as err:
            conn.close()
            if isinstance(err, UserError):
                raise
            journal = self.path.with_name(self.path.name + "-journal")
            if journal.exists():
                # A build killed mid-commit leaves a hot journal that only a writer may roll back.
                raise UserError(
                    f"{self.path} has an unfinished write of a killed build ({journal.name}); rerun that "
                    f"`warpgrain library build` command to complete it, then read the library ({err})"
                ) from None
            raise self._refuse(f"corrupt or foreign SQLite file: {err}") from None
        return conn

    def close(self) -> None:
        """Close the database."""
        self.db.close()

    def __enter__(self) -> LibraryStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def meta(self) -> dict[str, Any]:
        """All ``meta`` entries, JSON-decoded."""
        return {k: json.loads(v) for k, v in self.db.execute("SELECT key, value FROM meta")}

    def init_meta(self, meta: dict[str, Any], extendable: Iterable[str] = ()) -> None:
        """Write ``meta`` into a new file, or check it against an existing one (a resumed build must
        use the same settings; keys in ``extendable`` may change and are updated)."""
        old = self.meta
        if old:
            if old.get("format") != FORMAT:
                raise UserError(f"{self.path} is not a warpgrain library")
            for k, v in meta.items():
                if k in extendable or k not in old:
                    continue
                if json.loads(json.dumps(v)) != old[k]:
                    raise UserError(
                        f"{self.path} was built with {k}={json.dumps(old[k])}, not {json.dumps(v)}; "
                        "rerun with the same settings to resume, or choose a new --out"
                    )
        with self.db:
            for k, v in meta.items():
                if not old or k in extendable or k not in old:
                    self.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (k, json.dumps(v)))

    def done(self) -> set[tuple[int, int]]:
        """(point, realisation) of every task with a row."""
        return set(self.db.execute("SELECT point, realisation FROM grains"))

    def statuses(self) -> dict[tuple[int, int], str]:
        """Status of every finished task."""
        return {(p, r): s for p, r, s in self.db.execute("SELECT point, realisation, status FROM grains")}

    def insert(self, row: dict[str, Any]) -> bool:
        """Commit one task's row atomically; False (and nothing written) if it already exists."""
        cols = list(row)
        with self.db:
            cur = self.db.execute(
                f"INSERT OR IGNORE INTO grains ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                [row[c] for c in cols],
            )
        return cur.rowcount == 1

    def count(self, status: str | None = None) -> int:
        """Number of rows (with ``status`` if given)."""
        if status is None:
            return int(self.db.execute("SELECT COUNT(*) FROM grains").fetchone()[0])
        return int(self.db.execute("SELECT COUNT(*) FROM grains WHERE status = ?", (status,)).fetchone()[0])


# ============================================================================ building
def code_fingerprint() -> str:
    """Short hash of the source that decides a grain and its descriptors (the GA, descriptors and
    their Warp kernels, validity, Grain). A library resumed under a different fingerprint may mix
    results of two codes; `verify_library` brings its rows to the current one."""
    import hashlib
    import importlib

    h = hashlib.sha256()
    for name in ("warpgrain.clone.ga", "warpgrain.shape.descriptors", "warpgrain.shape._kernels",
                 "warpgrain.shape.validity", "warpgrain.shape.grain"):
        mod = importlib.import_module(name)
        with open(mod.__file__, "rb") as f:  # type: ignore[arg-type]
            h.update(f.read())
    return h.hexdigest()[:16]


def _note_code(store: LibraryStore) -> bool:
    """Record the current `code_fingerprint` in meta; True if the file was started under another."""
    old = store.meta.get("code")
    new = code_fingerprint()
    with store.db:
        store.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", ("code", json.dumps(new)))
    return old is not None and old != new


def _params_meta(params: CloneParams) -> dict[str, Any]:
    return params.to_dict()


def _execute(
    store: LibraryStore, tasks: Iterator[tuple], pool: Executor, progress: Callable[[dict], None] | None,
    stop: Callable[[int], bool] | None = None,
) -> int:
    """Run ``tasks`` (args of `run_task`) on ``pool`` (`warpgrain.pool`), committing each row as it
    arrives, so a killed build loses only the tasks in flight. ``stop(n_in_flight)`` is asked before
    each task is taken (lazy task streams); True holds the submissions until what is in flight has
    come back, and ends them if it is still True then. A task that raises (or keeps killing its
    worker) stops the build with its error; the rows already committed stay. Returns the number of
    rows written."""
    written = 0
    in_flight = 0
    exhausted = False

    def feed() -> Iterator[tuple]:
        nonlocal in_flight, exhausted
        while not (stop is not None and stop(in_flight)):
            try:
                args = next(tasks)
            except StopIteration:
                exhausted = True
                return
            in_flight += 1
            yield args

    while True:
        # A pool cannot wait for a task that does not exist yet, so a held stream ends the round;
        # once the round has drained, ``stop`` is asked again with nothing in flight.
        taken = 0
        for _, outcome in pool.map_unordered(_run_task_args, feed()):
            in_flight -= 1
            taken += 1
            if isinstance(outcome, BaseException):
                raise outcome
            written += store.insert(outcome)
            if progress is not None:
                progress(outcome)
        if exhausted or stop is None or taken == 0:
            return written


def _pool(workers: int | None) -> Executor:
    # The project's pool (spawn, never fork: the GA's shape kernels run in Warp, whose runtime does
    # not survive a fork of a process that has started it); each worker starts Warp for the CPU.
    # None: one worker per core; 1 or fewer: in this process.
    return make_pool(None if workers is None else max(1, int(workers)), warp_device="cpu")


def _effective_probe(probe: int, realisations: int) -> int:
    """Realisations that must all fail before a point is a hole (0 = never skip = all of them)."""
    return realisations if probe <= 0 else min(probe, realisations)


def _raise_probe(store: LibraryStore, probe: int, realisations: int) -> None:
    """Let a resumed grid build raise its ``probe``: delete the "skipped" rows (the build then runs
    those realisations) and record the new probe. Lowering it is refused: rows already run would
    not be there in a fresh build with the smaller probe."""
    old = store.meta
    if not old or old.get("kind") != "grid" or "probe" not in old or int(old["probe"]) == int(probe):
        return  # new file, another kind (init_meta refuses it), or the same probe
    realisations = max(int(realisations), int(old.get("realisations", realisations)))
    before = _effective_probe(int(old["probe"]), realisations)
    after = _effective_probe(int(probe), realisations)
    if after < before:
        raise UserError(
            f"{store.path} was built with probe={old['probe']}; --probe {probe} would declare holes "
            "after fewer failed runs than the file already holds: rerun with --probe "
            f"{old['probe']} or larger (0 = never skip)"
        )
    with store.db:
        store.db.execute("DELETE FROM grains WHERE status = 'skipped'")
        store.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", ("probe", json.dumps(int(probe))))


def build_grid_library(
    path: str | os.PathLike,
    realisations: int = 10,
    workers: int | None = None,
    seed: int = 0,
    attempts: int = 1,
    probe: int = 3,
    params: CloneParams | None = None,
    points: Iterable[int] | None = None,
    progress: Callable[[dict], None] | None = None,
    max_tasks: int | None = None,
) -> dict[str, Any]:
    """Build (or resume, or extend to more realisations) the (R, C, A)-grid library at ``path``.

    ``points``: restrict to these grid-point indices (default all 324; tests use a few).
    Realisations ``< probe`` of every point run first; a point whose probes all failed is a hole and
    its remaining realisations are stored as "skipped" without running. A resumed build may raise
    ``probe`` (or set 0, never skip): its "skipped" rows are deleted and those realisations run, so
    the file ends as a fresh build with the larger probe would (each realisation has its own seed);
    lowering it is refused. ``max_tasks`` stops after that many new rows (used to simulate an
    interrupted build). Returns `library_summary`.
    """
    if realisations < 1:
        raise UserError(f"--realisations must be >= 1, got {realisations}")
    if attempts < 1:
        raise UserError(f"--attempts must be >= 1, got {attempts}")
    params = CloneParams() if params is None else params
    grid = grid_points()
    pts = sorted(set(range(len(grid)) if points is None else (int(p) for p in points)))
    if any(p < 0 or p >= len(grid) for p in pts):
        raise UserError(f"grid point indices must be in [0, {len(grid) - 1}]")
    with LibraryStore(path, create=True) as store:
        _raise_probe(store, probe, realisations)
        store.init_meta(
            {"format": FORMAT, "version": VERSION, "kind": "grid", "params": _params_meta(params),
             "seed": int(seed), "attempts": int(attempts), "probe": int(probe), "n_boundary": N_BOUNDARY,
             "grid": {"R": GRID_R, "C": GRID_C, "A": GRID_A}, "realisations": int(realisations)},
            extendable=("realisations",),
        )
        code_changed = _note_code(store)
        budget = [max_tasks]

        def take() -> bool:
            return budget[0] is not None and budget[0] <= 0

        def counted(it: Iterator[tuple]) -> Iterator[tuple]:
            for args in it:
                if take():
                    return
                if budget[0] is not None:
                    budget[0] -= 1
                yield args

        n_probe = min(probe, realisations) if probe > 0 else realisations
        # One pool for both phases: its workers start (spawn, Warp) once.
        with _pool(workers) as pool:
            for phase in (0, 1):
                done = store.statuses()
                if phase == 0:
                    wanted = [(p, r) for r in range(n_probe) for p in pts]
                else:
                    filled = []
                    for p in pts:
                        probes = [done.get((p, r)) for r in range(n_probe)]
                        if None in probes:
                            continue  # interrupted before its probes finished; a rerun completes it
                        if any(s == "converged" for s in probes):
                            filled.append(p)
                            continue
                        for r in range(n_probe, realisations):  # a hole: record, don't run
                            if (p, r) not in done:
                                t = grid[p]
                                store.insert({"point": p, "realisation": r, "R_target": t[0],
                                              "C_target": t[1], "A_target": t[2], "status": "skipped",
                                              "attempts": 0})
                    # Realisation-major, so an interrupted build has even coverage of the grid.
                    wanted = [(p, r) for r in range(n_probe, realisations) for p in filled]
                todo = iter([(p, r, grid[p], int(seed), int(attempts), params)
                             for p, r in wanted if (p, r) not in done])
                _execute(store, counted(todo), pool, progress)
                if take():
                    break
        return {**library_summary(store), "code_changed": code_changed}


def build_training_library(
    path: str | os.PathLike,
    n: int = 10_000,
    workers: int | None = None,
    seed: int = 1,
    attempts: int = 1,
    params: CloneParams | None = None,
    feasible: Iterable[int] | None = None,
    progress: Callable[[dict], None] | None = None,
    max_tasks: int | None = None,
) -> dict[str, Any]:
    """Build (or resume) a VAE training set at ``path``: targets uniform in `TRAINING_RANGES`, one GA
    task per sample index, until ``n`` grains have converged (failed targets are recorded and
    replaced by the next sample, as the paper does). Returns `library_summary`.

    ``feasible``: grid-point indices (e.g. `feasible_grid_points` of a grid library); a target whose
    nearest grid point is not among them is recorded as "skipped" without running the GA, which
    keeps the sample uniform over the region the GA can reach while not spending 500 generations
    on each target in a hole. Stored in the file's meta; a resumed build must pass the same set.
    """
    if n < 1:
        raise UserError(f"--training must be >= 1, got {n}")
    params = CloneParams() if params is None else params
    allowed = None if feasible is None else sorted({int(p) for p in feasible})
    with LibraryStore(path, create=True) as store:
        store.init_meta(
            {"format": FORMAT, "version": VERSION, "kind": "training", "params": _params_meta(params),
             "seed": int(seed), "attempts": int(attempts), "n_boundary": N_BOUNDARY,
             "ranges": TRAINING_RANGES, "n_target": int(n), "feasible_points": allowed},
            extendable=("n_target",),
        )
        allowed_set = None if allowed is None else set(allowed)
        code_changed = _note_code(store)
        done = store.done()
        converged = [store.count("converged")]
        budget = [max_tasks]

        def tasks() -> Iterator[tuple]:
            i = 0
            while True:
                if (i, 0) not in done:
                    target = training_target(seed, i)
                    if allowed_set is not None and nearest_grid_point(target) not in allowed_set:
                        store.insert({"point": i, "realisation": 0, "R_target": target[0],
                                      "C_target": target[1], "A_target": target[2], "status": "skipped",
                                      "attempts": 0})
                        i += 1
                        continue
                    if budget[0] is not None:
                        if budget[0] <= 0:
                            return
                        budget[0] -= 1
                    yield (i, 0, target, int(seed), int(attempts), params)
                i += 1

        def on_row(row: dict) -> None:
            converged[0] += row["status"] == "converged"
            if progress is not None:
                progress(row)

        # Submit only while the converged count plus runs in flight can still fall short of n.
        with _pool(workers) as pool:
            _execute(store, tasks(), pool, on_row, stop=lambda in_flight: converged[0] + in_flight >= n)
        return {**library_summary(store), "code_changed": code_changed}


# ============================================================================ reading
def _decode(row: sqlite3.Row, n_spline: int) -> LibraryRecord:
    cp = bd = None
    if row["control_points"] is not None:
        cp = np.frombuffer(row["control_points"], dtype="<f8").reshape(-1, 2).copy()
    if row["boundary"] is not None:
        bd = np.frombuffer(row["boundary"], dtype="<f4").reshape(-1, 2).copy()
    return LibraryRecord(
        point=int(row["point"]), realisation=int(row["realisation"]),
        target=(float(row["R_target"]), float(row["C_target"]), float(row["A_target"])),
        status=str(row["status"]), seed=row["seed"], attempts=int(row["attempts"]),
        R=row["R"], C=row["C"], A=row["A"], cost=row["cost"], generations=row["generations"],
        wall_s=row["wall_s"], control_points=cp, boundary=bd, spline_samples=n_spline,
    )


def load_library(path: str | os.PathLike, include_failed: bool = False) -> list[LibraryRecord]:
    """Records of a library file, ordered by (point, realisation); only converged grains unless
    ``include_failed`` (then also "failed" and "skipped" rows)."""
    with LibraryStore(path) as store:
        meta = store.meta
        n_spline = int(meta.get("params", {}).get("n_spline", CloneParams().n_spline))
        store.db.row_factory = sqlite3.Row
        where = "" if include_failed else "WHERE status = 'converged'"
        rows = store.db.execute(f"SELECT * FROM grains {where} ORDER BY point, realisation").fetchall()
        return [_decode(r, n_spline) for r in rows]


def record_to_grain(record: LibraryRecord, area: float = 6.0) -> Grain:
    """The grain of a library record, scaled to ``area`` m^2: rebuilt from its control points exactly
    as `clone` built it (so ``describe()`` gives the record's R, C, A)."""
    if record.control_points is None:
        raise UserError(f"record (point {record.point}, realisation {record.realisation}) has no grain "
                        f"(status {record.status})")
    params = CloneParams(n_spline=int(record.spline_samples))
    meta = {"target": list(record.target), "seed": record.seed, "R": record.R, "C": record.C,
            "A": record.A, "cost": record.cost, "converged": record.converged,
            "control_points_ga": record.control_points.tolist(), "source": "warpgrain.clone.library"}
    return grain_from_control_points(record.control_points, params, area=area, meta=meta)


def verify_library(path: str | os.PathLike, fix: bool = False) -> dict[str, Any]:
    """Recompute every stored grain's descriptors and cost with the current shape code.

    A library built while `warpgrain.shape.descriptors` was different stores R, C, A (and
    converged / failed) of that code; this finds the rows whose ``describe()`` has changed. With
    ``fix``: rows are updated to the current values; a row that no longer meets the tolerance is
    deleted so that a resumed build re-runs its task (same seed, current code); a row that now
    meets it becomes "converged"; "skipped" rows of a grid point that is no longer a hole are
    deleted so that they are run. All in one transaction. Stop any running build of the file first.
    Returns counts and the largest changes (JSON-ready).
    """
    from warpgrain.clone.ga import grain_costs

    with LibraryStore(path, readonly=not fix) as store:
        meta = store.meta
        params = CloneParams.from_dict(meta["params"])
        store.db.row_factory = sqlite3.Row
        rows = store.db.execute("SELECT * FROM grains WHERE control_points IS NOT NULL").fetchall()
        changes, deleted, promoted, updates = [], [], [], []
        for row in rows:
            rec = _decode(row, int(params.n_spline))
            grain = record_to_grain(rec, area=params.grain_area)
            desc, terms = grain_costs(grain, rec.target, params)
            cost = float(terms.cost[0])
            ok = cost < params.tolerance
            changes.append(max(abs(desc[k] - getattr(rec, k)) for k in "RCA"))
            key = (rec.point, rec.realisation)
            if rec.converged and not ok:
                deleted.append(key)
            elif not rec.converged and ok:
                promoted.append(key)
            updates.append((desc["R"], desc["C"], desc["A"], cost, "converged" if ok else "failed", *key))
        removed_skips = 0
        if fix:
            with store.db:
                store.db.executemany(
                    "UPDATE grains SET R = ?, C = ?, A = ?, cost = ?, status = ? "
                    "WHERE point = ? AND realisation = ?", updates)
                store.db.executemany("DELETE FROM grains WHERE point = ? AND realisation = ?", deleted)
                if meta.get("kind") == "grid":
                    filled = {p for (p,) in store.db.execute(
                        "SELECT DISTINCT point FROM grains WHERE status = 'converged'")}
                    for p in filled:
                        cur = store.db.execute(
                            "DELETE FROM grains WHERE point = ? AND status = 'skipped'", (p,))
                        removed_skips += cur.rowcount
            _note_code(store)
        ch = np.array(changes) if changes else np.zeros(0)
        return {
            "path": str(path),
            "grains_checked": len(rows),
            "max_descriptor_change": float(ch.max()) if len(ch) else 0.0,
            "rows_changed_over_1e-9": int((ch > 1e-9).sum()),
            "no_longer_converged": len(deleted),
            "now_converged": len(promoted),
            "fixed": bool(fix),
            "skipped_rows_reopened": removed_skips,
        }


def library_summary(store_or_path: LibraryStore | str | os.PathLike) -> dict[str, Any]:
    """Counts, holes, convergence rate and descriptor errors of a library (JSON-ready dict)."""
    if not isinstance(store_or_path, LibraryStore):
        with LibraryStore(store_or_path) as store:
            return library_summary(store)
    store = store_or_path
    meta = store.meta
    rows = store.db.execute(
        "SELECT point, realisation, status, R_target, C_target, A_target, R, C, A, generations, wall_s, "
        "attempts FROM grains"
    ).fetchall()
    statuses = [r[2] for r in rows]
    n_conv = statuses.count("converged")
    n_fail = statuses.count("failed")
    n_skip = statuses.count("skipped")
    ran = n_conv + n_fail
    conv = [r for r in rows if r[2] == "converged"]
    err = np.array([[r[6] - r[3], r[7] - r[4], r[8] - r[5]] for r in conv]) if conv else np.zeros((0, 3))
    wall = float(sum(r[10] or 0.0 for r in rows))
    out: dict[str, Any] = {
        "path": str(store.path),
        "kind": meta.get("kind"),
        "rows": len(rows),
        "converged": n_conv,
        "failed": n_fail,
        "skipped": n_skip,
        "convergence_rate": (n_conv / ran) if ran else None,
        "ga_runs": int(sum(r[11] for r in rows)),
        "task_wall_s": wall,  # summed over tasks: one worker's time (wall clock, not CPU)
        "converged_per_task_s": (n_conv / wall) if wall > 0 else None,
        "mean_generations_converged": float(np.mean([r[9] for r in conv])) if conv else None,
        "descriptor_abs_error": {
            k: {"mean": float(np.mean(np.abs(err[:, i]))), "max": float(np.max(np.abs(err[:, i])))}
            for i, k in enumerate("RCA")
        } if conv else None,
    }
    if meta.get("kind") == "grid":
        grid = grid_points()
        by_point: dict[int, list[str]] = {}
        for r in rows:
            by_point.setdefault(r[0], []).append(r[2])
        holes = sorted(p for p, s in by_point.items() if "converged" not in s)
        out["realisations"] = meta.get("realisations")
        out["grid_points_tried"] = len(by_point)
        out["grid_points_filled"] = len(by_point) - len(holes)
        out["holes"] = [list(grid[p]) for p in holes]
        per_c = {}
        for c in GRID_C:
            pts_c = [p for p in by_point if math.isclose(grid[p][1], c)]
            per_c[str(c)] = {"tried": len(pts_c), "holes": sum(p in holes for p in pts_c)}
        out["holes_by_C"] = per_c
    else:
        out["n_target"] = meta.get("n_target")
    return out
