"""The results store: atomic keyed inserts, refusal of foreign or corrupted files, export."""

from __future__ import annotations

import csv
import hashlib
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warpgrain.errors import UserError
from warpgrain.sweep.store import (
    DuplicateResultError,
    ResultKey,
    ResultStore,
    StoreError,
    config_hash,
)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _filled_store(path: Path, n: int = 30) -> list[ResultKey]:
    cfg = {"n": 90, "preset": "fast"}
    h = config_hash(cfg)
    keys = []
    with ResultStore(path, kind="rca") as store:
        for i in range(n):
            key = ResultKey(f"shape{i % 5}", i, h)
            store.put(key, {"phi": 0.5 + i / 100, "Z": 3.0, "note": "x" * 200}, config=cfg)
            keys.append(key)
    return keys


def test_put_get_has_and_duplicates_refused(tmp_path: Path) -> None:
    cfg = {"preset": "fast", "n": 90, "box": [108.0, 402.0]}
    h = config_hash(cfg)
    key = ResultKey("R0.70-C0.90-A0.40", 3, h)
    with ResultStore(tmp_path / "s.sqlite", kind="rca") as store:
        assert not store.has(key) and store.get(key) is None and len(store) == 0
        rec = {"phi": np.float32(0.8125), "Z": 3.5, "steps": np.int64(1200), "hist": np.arange(3)}
        assert store.put(key, rec, config=cfg) is True
        assert store.has(key) and len(store) == 1
        assert store.get(key) == {"phi": 0.8125, "Z": 3.5, "steps": 1200, "hist": [0, 1, 2]}
        # A duplicate never replaces the stored row, with either policy.
        with pytest.raises(DuplicateResultError):
            store.put(key, {"phi": 0.1})
        assert store.put(key, {"phi": 0.1}, if_exists="skip") is False
        assert store.get(key)["phi"] == 0.8125 and len(store) == 1
        assert store.config(h) == cfg
        with pytest.raises(ValueError, match="hashes to"):
            store.put(ResultKey("other", 0, h), {"phi": 0.2}, config={"preset": "paper"})
        assert len(store) == 1  # the refused put left nothing behind
    # Reopening finds the same row (it was committed, not just cached).
    with ResultStore(tmp_path / "s.sqlite", kind="rca", readonly=True) as store:
        assert list(store.rows()) == [(key, {"phi": 0.8125, "Z": 3.5, "steps": 1200, "hist": [0, 1, 2]})]
        with pytest.raises(RuntimeError, match="read-only"):
            store.put(ResultKey("x", 1, h), {})


def test_config_hash_is_canonical_and_pinned() -> None:
    a = {"preset": "fast", "n": 900, "box": [108.0, 402.0], "dtype": "float32"}
    b = {"dtype": "float32", "box": [108.0, 402.0], "n": 900, "preset": "fast"}
    assert config_hash(a) == config_hash(b)
    for change in ({"n": 901}, {"box": [108.0, 401.0]}, {"dtype": "float64"}, {"preset": "paper"}):
        assert config_hash({**a, **change}) != config_hash(a)
    # Pinned: if this changes, every stored sweep silently stops matching its tasks.
    assert config_hash(a) == "ef290c62804c4a33"
    assert len(config_hash({})) == 16


def test_rows_keys_and_failures(tmp_path: Path) -> None:
    keys = _filled_store(tmp_path / "s.sqlite", n=7)
    with ResultStore(tmp_path / "s.sqlite", kind="rca") as store:
        assert [k for k, _ in store.rows()] == keys  # insertion order
        assert store.keys() == set(keys)
        store.log_failure(ResultKey("bad", 1, "h"), "ValueError: boom")
        store.log_failure(ResultKey("bad", 1, "h"), "WorkerDiedError: gone")
        assert [f[1] for f in store.failures()] == ["ValueError: boom", "WorkerDiedError: gone"]
        assert not store.has(ResultKey("bad", 1, "h"))  # a failure is not a result
        store.set_meta("command", "warpgrain sweep rca")
        assert store.meta["command"] == "warpgrain sweep rca" and store.meta["kind"] == "rca"
        with pytest.raises(ValueError, match="reserved"):
            store.set_meta("kind", "optimize")


def test_one_writer_at_a_time_but_readers_welcome(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    _filled_store(path, n=2)
    with ResultStore(path, kind="rca") as writer:
        with pytest.raises(StoreError, match="another process"):
            ResultStore(path, kind="rca")
        with ResultStore(path, kind="rca", readonly=True) as reader:
            writer.put(ResultKey("new", 0, "h"), {"phi": 1.0})
            assert reader.has(ResultKey("new", 0, "h"))  # sees committed rows while the writer works
    # The lock goes with the writer: a second writer may open now, and a clean close leaves no
    # lock file behind (issue 18: `store.sqlite.lock` was left after every run).
    assert not path.with_name(path.name + ".lock").exists()
    second = ResultStore(path, kind="rca")
    assert path.with_name(path.name + ".lock").exists()
    with pytest.raises(StoreError, match="another process"):
        ResultStore(path, kind="rca")
    second.close()
    assert not path.with_name(path.name + ".lock").exists()


def test_a_stale_lock_file_is_taken_over_and_removed(tmp_path: Path) -> None:
    # A lock file no process holds (left by an older version, or by a killed writer) does not
    # block the next writer, which removes it when it closes.
    path = tmp_path / "s.sqlite"
    keys = _filled_store(path, n=1)
    lock = path.with_name(path.name + ".lock")
    lock.write_text("")
    with ResultStore(path, kind="rca") as writer:
        assert writer.has(keys[0])
        with pytest.raises(StoreError, match="another process"):
            ResultStore(path, kind="rca")
    assert not lock.exists()


def test_text_file_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "notes.sqlite"
    path.write_text("these are my notes, not a database\n" * 50)
    before = _digest(path)
    with pytest.raises(StoreError, match="not an SQLite database") as info:
        ResultStore(path, kind="rca")
    assert isinstance(info.value, UserError) and str(path) in str(info.value)
    assert _digest(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.sqlite"]  # no lock/journal files


def test_foreign_sqlite_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "other.db"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE results (shape_id TEXT, seed INTEGER, config_hash TEXT, record TEXT)")
    conn.execute("INSERT INTO results VALUES ('a', 1, 'h', '{}')")
    conn.commit()
    conn.close()
    before = _digest(path)
    with pytest.raises(StoreError, match="another application"):
        ResultStore(path, kind="rca")
    with pytest.raises(StoreError, match="another application"):
        ResultStore(path, kind="rca", readonly=True)
    assert _digest(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.db"]


def test_our_application_id_without_our_magic_refused(tmp_path: Path) -> None:
    # Same application id by coincidence, but not our tables: still refused, still untouched.
    from warpgrain.sweep.store import APPLICATION_ID

    path = tmp_path / "lookalike.db"
    conn = sqlite3.connect(path)
    conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    conn.execute("CREATE TABLE meta (key TEXT, value TEXT)")
    conn.execute("INSERT INTO meta VALUES ('magic', 'something-else')")
    conn.commit()
    conn.close()
    before = _digest(path)
    with pytest.raises(StoreError, match="magic"):
        ResultStore(path, kind="rca")
    assert _digest(path) == before


def test_corrupted_store_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    _filled_store(path, n=40)
    data = bytearray(path.read_bytes())
    page = int.from_bytes(data[16:18], "big")
    assert len(data) >= 4 * page
    data[page + 8 : 3 * page] = b"\xa5" * (2 * page - 8)  # scribble over b-tree pages, keep header
    path.write_bytes(bytes(data))
    before = _digest(path)
    with pytest.raises(StoreError, match="corrupted"):
        ResultStore(path, kind="rca")
    assert _digest(path) == before


def test_truncated_store_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    _filled_store(path, n=40)
    data = path.read_bytes()
    path.write_bytes(data[:200])
    with pytest.raises(StoreError, match="truncated"):
        ResultStore(path, kind="rca")
    assert path.read_bytes() == data[:200]


def test_wrong_kind_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    _filled_store(path, n=1)
    before = _digest(path)
    with pytest.raises(StoreError, match="holds 'rca' results, not 'optimize'"):
        ResultStore(path, kind="optimize")
    assert _digest(path) == before
    with pytest.raises(UserError, match="unknown store kind"):
        ResultStore(tmp_path / "x.sqlite", kind="nope")


def test_empty_file_becomes_a_store_and_missing_folder_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "empty.sqlite"
    path.touch()
    with ResultStore(path, kind="optimize") as store:
        store.put(ResultKey("z0", 0, "h"), {"value": 1.5})
    with ResultStore(path, kind="optimize", readonly=True) as store:
        assert store.get(ResultKey("z0", 0, "h")) == {"value": 1.5}
    with pytest.raises(StoreError, match="does not exist"):
        ResultStore(tmp_path / "no" / "such" / "s.sqlite", kind="rca")
    with pytest.raises(StoreError, match="not found"):
        ResultStore(tmp_path / "absent.sqlite", kind="rca", readonly=True)


def test_export_csv_and_parquet(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    path = tmp_path / "s.sqlite"
    with ResultStore(path, kind="rca") as store:
        store.put(ResultKey("a", 1, "h"), {"phi": 0.8, "Z": 3.25, "seed": 1, "grid": [0.7, 0.9, 0.4]})
        store.put(ResultKey("b", 2, "h"), {"phi": float("nan"), "Z": 4.0, "seed": 2, "extra": "only b"})
        csv_path = store.to_csv(tmp_path / "out.csv")
        pq_path = store.to_parquet(tmp_path / "out.parquet")
    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["shape_id", "seed", "config_hash", "Z", "grid", "phi", "record_seed", "extra"]
    assert rows[0]["grid"] == "[0.7,0.9,0.4]" and rows[0]["extra"] == "" and rows[1]["extra"] == "only b"
    assert float(rows[0]["Z"]) == 3.25 and rows[1]["phi"] == "nan"
    table = pq.read_table(pq_path).to_pydict()
    assert table["shape_id"] == ["a", "b"] and table["seed"] == [1, 2] and table["Z"] == [3.25, 4.0]
    assert table["phi"][0] == 0.8 and np.isnan(table["phi"][1]) and table["extra"] == [None, "only b"]


def test_killed_writer_leaves_only_whole_rows(tmp_path: Path) -> None:
    # A writer SIGKILLed in the middle of a stream of inserts: every row there is whole,
    # the store opens cleanly, and the lock is gone with the process.
    path = tmp_path / "s.sqlite"
    code = f"""
import sys
from warpgrain.sweep.store import ResultStore, ResultKey
s = ResultStore({str(path)!r}, kind="test")
i = 0
while True:
    s.put(ResultKey("k", i, "h"), {{"i": i, "payload": "y" * 5000}})
    if i == 50:
        print("ready", flush=True)
    i += 1
"""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.kill()
        proc.wait(timeout=30)
    with ResultStore(path, kind="test") as store:
        seeds = [k.seed for k, rec in store.rows() if rec["payload"] == "y" * 5000 and rec["i"] == k.seed]
        assert len(seeds) == len(store) > 50
        assert seeds == list(range(len(seeds)))  # a prefix of the stream: nothing lost in between
