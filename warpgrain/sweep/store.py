"""Simulation results in an embedded SQLite database: one row per finished simulation.

A row is keyed by ``ResultKey(shape_id, seed, config_hash)``: which grains, which random seed,
and a hash of the full configuration (preset parameters, grain count, box, dtype, the grains'
geometry, the record schema version: see `config_hash`). The value is a JSON record (a dict of
what the simulation measured: phi, Z, steps, ...).

Safety, in the order it matters:

- Only the driver writes (workers return results), one transaction per row, in WAL mode with
  ``synchronous=FULL``: a row is either entirely there or absent, whatever gets killed when.
- ``put`` refuses a key that is already stored (a PRIMARY KEY insert, never an update), so a
  restarted sweep can skip what is done and nothing is ever stored twice or overwritten.
- A new store is built in a temporary file and linked into place, so a half-created store never
  exists; an existing file is checked (SQLite header, ``PRAGMA application_id``, a magic value
  and the store kind in the ``meta`` table, ``PRAGMA quick_check``) before anything writes to it,
  and a foreign or corrupted file is refused with a `StoreError`, never modified.
- One writer at a time: a writable store holds an exclusive ``flock`` on ``PATH.lock`` (released
  by the OS when the process dies, so a killed driver never blocks the resume; a clean close
  removes the file, and a writer only trusts a lock on the file that is still at that path).

Usage::

    with ResultStore("sweep.sqlite", kind="rca") as store:
        key = ResultKey("R0.7-C0.9-A0.4", seed=3, config_hash=config_hash(cfg))
        if not store.has(key):
            store.put(key, {"phi": 0.81, "Z": 3.9}, config=cfg)
        store.to_parquet("sweep.parquet")
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import os
import sqlite3
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

from warpgrain import __version__
from warpgrain.errors import UserError
from warpgrain.paths import atomic_path

__all__ = [
    "APPLICATION_ID",
    "KINDS",
    "SCHEMA_VERSION",
    "DuplicateResultError",
    "ResultKey",
    "ResultStore",
    "StoreError",
    "canonical_json",
    "config_hash",
]

#: ``PRAGMA application_id`` of every warpgrain store: the bytes "WGRS" (warpgrain results store).
APPLICATION_ID = int.from_bytes(b"WGRS", "big")
#: Value of ``meta.magic``.
MAGIC = "warpgrain-results"
#: Layout of the tables (``PRAGMA user_version``); bump on an incompatible change.
SCHEMA_VERSION = 1
#: Store kinds: one per producer, so an optimiser run is never mixed into a sweep's store.
KINDS = ("rca", "optimize", "test")

_SQLITE_HEADER = b"SQLite format 3\x00"
_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE configs (config_hash TEXT PRIMARY KEY, config TEXT NOT NULL);
CREATE TABLE results (
    shape_id TEXT NOT NULL,
    seed INTEGER NOT NULL,
    config_hash TEXT NOT NULL,
    record TEXT NOT NULL,
    created_at REAL NOT NULL,
    PRIMARY KEY (shape_id, seed, config_hash)
);
CREATE TABLE failures (
    shape_id TEXT NOT NULL,
    seed INTEGER NOT NULL,
    config_hash TEXT NOT NULL,
    error TEXT NOT NULL,
    at REAL NOT NULL
);
"""


class StoreError(UserError):
    """The file is not a usable warpgrain results store (foreign, corrupted, wrong kind, in use)."""


class DuplicateResultError(KeyError):
    """`ResultStore.put` of a key that is already stored (the stored row is left unchanged)."""


class ResultKey(NamedTuple):
    """Identity of one simulation result.

    Attributes:
        shape_id: which grains, e.g. "R0.70-C0.90-A0.40" (a grid point's realisations) or an
            optimiser's evaluation id.
        seed: the simulation's random seed (initial positions, velocities, orientations).
        config_hash: `config_hash` of everything else that determines the result.
    """

    shape_id: str
    seed: int
    config_hash: str


def _json_default(obj: Any) -> Any:
    # numpy scalars and arrays show up in records; store them as plain JSON numbers and lists.
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal data gives equal text (and equal hashes).

    numpy scalars/arrays become numbers/lists; tuples become lists; NaN and inf are written as
    ``NaN`` / ``Infinity`` (Python's json reads them back).
    """
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default, allow_nan=True)


def config_hash(config: dict) -> str:
    """Hash of a configuration: 16 hex digits of SHA-256 over its `canonical_json`.

    The store's `SCHEMA_VERSION` is mixed in, so a layout change never matches old rows.
    Key order does not matter; 1 and 1.0 hash differently (JSON writes them differently), so
    build configs from typed values, not from parsed user strings.
    """
    text = canonical_json({"config": config, "store_schema": SCHEMA_VERSION})
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _check_key(key: ResultKey) -> ResultKey:
    if not isinstance(key, tuple) or len(key) != 3:
        raise TypeError(f"key must be a ResultKey(shape_id, seed, config_hash), got {key!r}")
    shape_id, seed, chash = key
    if not isinstance(shape_id, str) or not isinstance(chash, str):
        raise TypeError(f"shape_id and config_hash must be str, got {key!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) and not hasattr(seed, "__index__"):
        raise TypeError(f"seed must be an int, got {seed!r}")
    return ResultKey(shape_id, int(seed), chash)


class ResultStore:
    """A results database file (see the module docstring for the guarantees).

    Args:
        path: the database file; created if absent (or empty).
        kind: what the store holds ("rca", "optimize", "test"); opening a store of another kind
            is refused, so results of different producers never mix.
        readonly: open for reading only (no lock, no writes; the file must exist). Readers may
            run while a driver writes.

    Raises:
        StoreError: the file exists but is not a warpgrain store of this kind (foreign file,
            corrupted database, newer schema), or another process is writing to it.
    """

    def __init__(self, path: str | os.PathLike, kind: str, readonly: bool = False):
        if kind not in KINDS:
            raise UserError(f"unknown store kind {kind!r}; choose one of {', '.join(KINDS)}")
        self.path = Path(path)
        self.kind = kind
        self.readonly = readonly
        self._lock_fd: int | None = None
        self._conn: sqlite3.Connection | None = None
        exists = self.path.exists()
        if exists and self.path.is_dir():
            raise StoreError(f"{self.path} is a directory, not a results store; pass a file path")
        if readonly:
            if not exists:
                raise StoreError(f"results store not found: {self.path}")
            self._validate()
            self._conn = self._connect(readonly=True)
            return
        if exists and self.path.stat().st_size > 0:
            # Refuse foreign files before creating anything (not even a lock file) next to them.
            self._check_header()
        self._acquire_lock()
        try:
            if not self.path.exists() or self.path.stat().st_size == 0:
                self._create()
            else:
                self._validate()
            self._conn = self._connect(readonly=False)
        except BaseException:
            self._release_lock()
            raise

    # ------------------------------------------------------------------------------ open / create
    def _acquire_lock(self) -> None:
        try:
            import fcntl
        except ImportError:  # Windows: no advisory lock; a second writer still cannot duplicate rows
            return
        lock_path = self._lock_path
        if not self.path.parent.exists():
            raise StoreError(f"folder of the results store does not exist: {self.path.parent}")
        while True:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                raise StoreError(
                    f"{self.path} is being written by another process (lock {lock_path} is held); "
                    f"wait for it to finish or stop it, then rerun"
                ) from err
            # The last writer removes the lock file when it closes (no leftover after a clean run):
            # a file locked after its holder removed it is no lock; open the path again.
            try:
                same = os.stat(lock_path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self._lock_fd = fd

    @property
    def _lock_path(self) -> Path:
        return self.path.with_name(self.path.name + ".lock")

    def _release_lock(self) -> None:
        if self._lock_fd is not None:
            try:  # remove the file while holding the lock (see _acquire_lock), then release it
                if os.stat(self._lock_path).st_ino == os.fstat(self._lock_fd).st_ino:
                    os.unlink(self._lock_path)
            except OSError:
                pass  # already gone, or not ours to remove: the flock is what matters
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    def _create(self) -> None:
        # Build the whole schema in a temporary file next to the target, then link it into place:
        # the store is either absent or complete, never half-initialised (which would then be
        # refused as foreign on the next run).
        fd, tmp = tempfile.mkstemp(prefix=self.path.name + ".", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        try:
            _chmod_default(tmp)
            conn = sqlite3.connect(tmp, isolation_level=None)
            try:
                conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                conn.execute("PRAGMA journal_mode = WAL")  # persistent: recorded in the file header
                conn.execute("BEGIN")
                for statement in _split_sql(_SCHEMA):
                    conn.execute(statement)
                meta = {
                    "magic": MAGIC,
                    "kind": self.kind,
                    "schema_version": str(SCHEMA_VERSION),
                    "created_by": f"warpgrain {__version__}",
                    "created_at": str(time.time()),
                }
                conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", meta.items())
                conn.execute("COMMIT")
            finally:
                conn.close()
            if self.path.exists() and self.path.stat().st_size == 0:
                os.replace(tmp, self.path)  # an empty file holds nothing to lose
            else:
                try:
                    os.link(tmp, self.path)  # fails if someone created the file meanwhile
                except FileExistsError as err:
                    raise StoreError(f"{self.path} appeared while creating it; rerun") from err
                except OSError:
                    # File systems without hard links: exclusive create, then replace.
                    os.close(os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL))
                    os.replace(tmp, self.path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)

    def _check_header(self) -> None:
        # Plain file reads only: a refused file must come out byte-for-byte unchanged.
        what, fix = self._refusal()
        try:
            with open(self.path, "rb") as fh:
                header = fh.read(100)
        except OSError as err:
            raise StoreError(f"cannot read {self.path}: {err}") from err
        if not header.startswith(_SQLITE_HEADER):
            raise StoreError(f"{what} (not an SQLite database); {fix}")
        if len(header) < 100 or self.path.stat().st_size < 512:
            raise StoreError(f"{what} (truncated SQLite file); {fix}")
        if int.from_bytes(header[68:72], "big") != APPLICATION_ID:
            raise StoreError(f"{what} (an SQLite database of another application); {fix}")

    def _refusal(self) -> tuple[str, str]:
        return (
            f"{self.path} is not a warpgrain results store",
            "pass a new path (or move the file away); it was not modified",
        )

    def _validate(self) -> None:
        # Reads only (a read-only connection), after the header check.
        self._check_header()
        what, fix = self._refusal()
        try:
            conn = self._connect(readonly=True)
        except sqlite3.DatabaseError as err:
            raise StoreError(f"{what} (cannot open it: {err}); {fix}") from err
        try:
            check = [r[0] for r in conn.execute("PRAGMA quick_check")]
            if check != ["ok"]:
                raise StoreError(f"{self.path}: corrupted results store ({'; '.join(check[:3])}); {fix}")
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            meta = dict(conn.execute("SELECT key, value FROM meta"))
        except sqlite3.DatabaseError as err:
            raise StoreError(f"{self.path}: corrupted or foreign results store ({err}); {fix}") from err
        finally:
            conn.close()
        if meta.get("magic") != MAGIC:
            raise StoreError(f"{what} (no warpgrain magic in its meta table); {fix}")
        if version > SCHEMA_VERSION:
            raise StoreError(
                f"{self.path} was written by a newer warpgrain (store schema {version} > "
                f"{SCHEMA_VERSION}); upgrade warpgrain to read it"
            )
        if meta.get("kind") != self.kind:
            raise StoreError(
                f"{self.path} holds {meta.get('kind')!r} results, not {self.kind!r}; pass another path"
            )

    def _connect(self, readonly: bool) -> sqlite3.Connection:
        mode = "ro" if readonly else "rw"  # never "rwc": an existing file is never (re)created
        conn = sqlite3.connect(
            f"{self.path.resolve().as_uri()}?mode={mode}", uri=True, isolation_level=None, timeout=30.0
        )
        conn.execute("PRAGMA busy_timeout = 30000")
        if not readonly:
            conn.execute("PRAGMA journal_mode = WAL")  # readers never block the writer
            conn.execute("PRAGMA synchronous = FULL")  # a committed row survives a power cut too
        return conn

    # ------------------------------------------------------------------------------ reading
    @property
    def conn(self) -> sqlite3.Connection:
        """The open `sqlite3.Connection` (autocommit mode)."""
        if self._conn is None:
            raise RuntimeError(f"results store {self.path} is closed")
        return self._conn

    @property
    def meta(self) -> dict[str, str]:
        """The ``meta`` table: magic, kind, schema_version, created_by, created_at, user entries."""
        return dict(self.conn.execute("SELECT key, value FROM meta"))

    def has(self, key: ResultKey) -> bool:
        """Whether a result for ``key`` is stored."""
        k = _check_key(key)
        return (
            self.conn.execute(
                "SELECT 1 FROM results WHERE shape_id=? AND seed=? AND config_hash=?", k
            ).fetchone()
            is not None
        )

    def get(self, key: ResultKey) -> dict | None:
        """The stored record of ``key``, or None."""
        row = self.conn.execute(
            "SELECT record FROM results WHERE shape_id=? AND seed=? AND config_hash=?", _check_key(key)
        ).fetchone()
        return None if row is None else json.loads(row[0])

    def keys(self) -> set[ResultKey]:
        """All stored keys."""
        return {ResultKey(*r) for r in self.conn.execute("SELECT shape_id, seed, config_hash FROM results")}

    def rows(self) -> Iterator[tuple[ResultKey, dict]]:
        """``(key, record)`` of every stored result, in insertion order."""
        cur = self.conn.execute("SELECT shape_id, seed, config_hash, record FROM results ORDER BY rowid")
        for shape_id, seed, chash, record in cur:
            yield ResultKey(shape_id, seed, chash), json.loads(record)

    def __len__(self) -> int:
        return self.conn.execute("SELECT COUNT(*) FROM results").fetchone()[0]

    def config(self, chash: str) -> dict | None:
        """The configuration recorded for a config hash (see `put`'s ``config``), or None."""
        row = self.conn.execute("SELECT config FROM configs WHERE config_hash=?", (chash,)).fetchone()
        return None if row is None else json.loads(row[0])

    def failures(self) -> list[tuple[ResultKey, str, float]]:
        """Logged task failures: ``(key, "ErrorType: message", unix time)``, oldest first."""
        cur = self.conn.execute("SELECT shape_id, seed, config_hash, error, at FROM failures ORDER BY rowid")
        return [(ResultKey(s, d, h), e, t) for s, d, h, e, t in cur]

    # ------------------------------------------------------------------------------ writing
    def _writable(self) -> sqlite3.Connection:
        if self.readonly:
            raise RuntimeError(f"results store {self.path} is open read-only")
        return self.conn

    def put(
        self, key: ResultKey, record: dict, *, config: dict | None = None, if_exists: str = "error"
    ) -> bool:
        """Store one result, atomically (one transaction).

        Args:
            key: the result's key.
            record: JSON-serialisable dict (numpy scalars/arrays are converted).
            config: the configuration ``key.config_hash`` stands for; recorded once per hash.
                Its hash must equal ``key.config_hash``.
            if_exists: "error" raises `DuplicateResultError` when the key is stored already,
                "skip" returns False; the stored row is never changed either way.

        Returns:
            True if the row was inserted.
        """
        conn = self._writable()
        k = _check_key(key)
        if if_exists not in ("error", "skip"):
            raise ValueError(f"if_exists must be 'error' or 'skip', got {if_exists!r}")
        if not isinstance(record, dict):
            raise TypeError(f"record must be a dict, got {type(record).__name__}")
        text = canonical_json(record)
        cfg_text = None
        if config is not None:
            if config_hash(config) != k.config_hash:
                raise ValueError(f"config hashes to {config_hash(config)}, not the key's {k.config_hash}")
            cfg_text = canonical_json(config)
        conn.execute("BEGIN IMMEDIATE")
        try:
            if cfg_text is not None:
                conn.execute(
                    "INSERT OR IGNORE INTO configs (config_hash, config) VALUES (?, ?)",
                    (k.config_hash, cfg_text),
                )
            conn.execute(
                "INSERT INTO results (shape_id, seed, config_hash, record, created_at) "
                "VALUES (?, ?, ?, ?, ?)",
                (*k, text, time.time()),
            )
        except sqlite3.IntegrityError as err:
            conn.execute("ROLLBACK")
            if if_exists == "skip":
                return False
            raise DuplicateResultError(f"result {k} is already stored") from err
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")
        return True

    def log_failure(self, key: ResultKey, error: str) -> None:
        """Append a failed attempt of ``key`` to the failure log (results are not touched)."""
        conn = self._writable()
        conn.execute(
            "INSERT INTO failures (shape_id, seed, config_hash, error, at) VALUES (?, ?, ?, ?, ?)",
            (*_check_key(key), str(error), time.time()),
        )

    def set_meta(self, key: str, value: str) -> None:
        """Record a user metadata entry (e.g. the sweep's command line). Built-in keys are fixed."""
        if key in ("magic", "kind", "schema_version", "created_by", "created_at"):
            raise ValueError(f"meta key {key!r} is reserved")
        self._writable().execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, str(value)))

    # ------------------------------------------------------------------------------ export
    def table(self) -> list[dict[str, Any]]:
        """Every row flattened to one dict: shape_id, seed, config_hash, then the record's fields.

        Nested values (lists, dicts) become JSON text; a record field that shares a key column's
        name is renamed ``record_<name>``.
        """
        out = []
        for key, record in self.rows():
            flat: dict[str, Any] = key._asdict()
            for name, value in record.items():
                col = f"record_{name}" if name in flat else name
                flat[col] = canonical_json(value) if isinstance(value, (list, dict)) else value
            out.append(flat)
        return out

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write `table` as CSV (atomically: temporary file, then rename). Returns the path."""
        rows = self.table()
        columns = _columns(rows)
        target = Path(path)
        with _atomic(target, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=columns, restval="")
            writer.writeheader()
            for row in rows:
                writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
        return target

    def to_parquet(self, path: str | os.PathLike) -> Path:
        """Write `table` as a Parquet file (needs pyarrow; atomic). Returns the path."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError as err:
            raise UserError("Parquet export needs pyarrow: pip install pyarrow") from err
        rows = self.table()
        columns = _columns(rows)
        data = {}
        for c in columns:
            values = [r.get(c) for r in rows]
            try:
                data[c] = pa.array(values)
            except (pa.ArrowInvalid, pa.ArrowTypeError):
                # Mixed types in one field (e.g. a number in some records, text in others).
                data[c] = pa.array([None if v is None else str(v) for v in values], pa.string())
        tbl = pa.table(data)
        target = Path(path)
        with atomic_path(target) as tmp:
            pq.write_table(tbl, tmp)
        return target

    # ------------------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Close the database and release the writer lock (idempotent)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._release_lock()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._conn is None else f"{len(self)} rows"
        return f"ResultStore({str(self.path)!r}, kind={self.kind!r}, {state})"


def _split_sql(script: str) -> list[str]:
    # executescript() would COMMIT our open transaction; run the statements one by one instead.
    return [s.strip() for s in script.split(";") if s.strip()]


def _columns(rows: list[dict]) -> list[str]:
    columns = ["shape_id", "seed", "config_hash"]
    for row in rows:
        for name in row:
            if name not in columns:
                columns.append(name)
    return columns


@contextlib.contextmanager
def _atomic(target: Path, mode: str, **kw: Any) -> Iterator[Any]:
    """An open file (``open(.., mode, **kw)``) that becomes ``target`` when the block ends without
    an error (`warpgrain.paths.atomic_path`)."""
    with atomic_path(target) as tmp, open(tmp, mode, **kw) as fh:
        yield fh


def _chmod_default(path: str) -> None:
    # mkstemp makes 0600 files; give ours the permissions an ordinary open() would (0666 - umask).
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)
