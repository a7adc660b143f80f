"""Bounded disk: incremental auto-vacuum (deleting runs shrinks the file, an older file is
converted when opened), the storage quota and its policy, disk figures in the health."""

from __future__ import annotations

import shutil
import sqlite3

import numpy as np
import pytest

from server.app import create_app
from server.storage import _SCHEMA, SCHEMA_VERSION, SERIES_COLUMNS, Storage, encode_chunk

from .conftest import ADMIN, ADMIN_TOKEN, DEMO, KeepingClient, test_settings, wait_ready

pytestmark = pytest.mark.timeout(240)

ROWS = 5000  # rows per stored run: 5000 x 28 float32 = 560 kB


def _disk(path) -> int:
    wal = path.with_name(path.name + "-wal")
    return path.stat().st_size + (wal.stat().st_size if wal.exists() else 0)


def _fill(s: Storage, n_runs: int, status: str = "finished", t0: float = 1.0) -> list[str]:
    rng = np.random.default_rng(0)
    ids = []
    for i in range(n_runs):
        rid = f"run{i:02d}"
        s.insert_run(rid, created=t0 + i, status=status, scenario_json="{}", options={}, group=None)
        for a in range(0, ROWS, 1000):  # chunks as a worker sends them
            s.append_rows(rid, a, rng.normal(size=(1000, len(SERIES_COLUMNS))), (a + 1000) / 100)
        ids.append(rid)
    return ids


def test_deleting_runs_shrinks_the_file(tmp_path):
    s = Storage(tmp_path / "runs.sqlite3")
    s.open()
    assert s._con().execute("PRAGMA auto_vacuum").fetchone()[0] == 2  # incremental
    ids = _fill(s, 10)
    full, used = _disk(s.path), s.used_bytes
    assert full > 10 * ROWS * 4 * len(SERIES_COLUMNS)
    for rid in ids[:-1]:
        assert s.delete_run(rid)
    after = _disk(s.path)
    # one run of ten is left: the file (and its WAL) hold about a tenth
    assert after < full / 4, (full, after)
    assert s._con().execute("PRAGMA freelist_count").fetchone()[0] == 0
    assert s.used_bytes < used / 4
    assert s.read_series(ids[-1], 100.0).shape == (ROWS, 1 + len(SERIES_COLUMNS))  # the one kept
    s.close()


def test_a_version_2_file_is_converted_to_incremental_auto_vacuum_when_opened(tmp_path):
    path = tmp_path / "runs.sqlite3"
    # a version-2 file as that release wrote it: no auto-vacuum, WAL, runs deleted (their
    # pages kept as free pages)
    con = sqlite3.connect(path, isolation_level=None)
    assert con.execute("PRAGMA auto_vacuum").fetchone()[0] == 0  # SQLite's default
    con.execute("PRAGMA journal_mode=WAL")
    con.executescript(_SCHEMA)  # version 2's tables (3 changed the file's mode; 4 added a column)
    con.execute("PRAGMA user_version = 2")
    rng = np.random.default_rng(0)
    kept = {}
    for i in range(6):
        rid = f"run{i}"
        rows = rng.normal(size=(ROWS, len(SERIES_COLUMNS)))
        con.execute(
            "INSERT INTO runs (id, created, status, scenario) VALUES (?, ?, 'finished', '{}')", (rid, i)
        )
        con.execute(
            "INSERT INTO series (run_id, row_start, n_rows, data) VALUES (?, 0, ?, ?)",
            (rid, ROWS, encode_chunk(rows)),
        )
        kept[rid] = rows.astype(np.float32)
    con.execute("PRAGMA foreign_keys = ON")
    for i in range(3):
        con.execute("DELETE FROM runs WHERE id = ?", (f"run{i}",))
        del kept[f"run{i}"]
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    free = con.execute("PRAGMA freelist_count").fetchone()[0]
    con.close()
    before = _disk(path)
    assert free > 100  # half the file is free pages

    s = Storage(path)
    s.open()
    con = s._con()
    assert con.execute("PRAGMA auto_vacuum").fetchone()[0] == 2
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert con.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal"
    assert con.execute("PRAGMA freelist_count").fetchone()[0] == 0
    assert _disk(path) < before * 0.7, (before, _disk(path))
    for rid, rows in kept.items():  # nothing kept is lost
        np.testing.assert_array_equal(s.read_series(rid, 100.0)[:, 1:], rows)
        assert s.get_run(rid)["status"] == "finished"
    assert s.get_run("run0") is None
    # and from now on a delete frees its pages
    size = _disk(path)
    assert s.delete_run("run3")
    assert _disk(path) < size * 0.8
    s.close()


def _prefilled(data_dir, n_runs: int) -> list[str]:
    s = Storage(data_dir / "runs.sqlite3")
    s.open()
    ids = _fill(s, n_runs)
    s.close()
    return ids


def test_at_the_quota_new_runs_are_refused_with_507_and_health_shows_the_disk(tmp_path):
    data = tmp_path / "data"
    ids = _prefilled(data, 4)  # about 2.2 MB
    # the prefilled runs were stored without control tokens: the server's token deletes them
    settings = test_settings(data, workers=1, max_storage_mb=1.0, token=ADMIN_TOKEN)
    with KeepingClient(create_app(settings), headers=ADMIN) as c:
        wait_ready(c)
        h = c.get("/api/health").json()["storage"]
        db = data / "runs.sqlite3"
        assert h["database_bytes"] == db.stat().st_size > 0
        assert h["wal_bytes"] >= 0
        assert h["used_bytes"] > h["quota_bytes"] == 2**20
        assert h["used_bytes"] <= h["database_bytes"] + h["wal_bytes"]
        assert h["policy"] == "refuse"
        assert abs(h["free_bytes"] - shutil.disk_usage(data).free) < 2**30  # the same disk
        for path in ("/api/runs", "/api/compare"):
            r = c.post(path, json={"preset": DEMO, "overrides": {"duration": 2}})
            assert r.status_code == 507, r.text
            assert r.json()["limit"] == "max_storage_mb" and "max_storage_mb" in r.json()["detail"]
        assert c.get("/api/runs").json()["count"] == len(ids)  # nothing was retired
        # deleting runs makes room, and health sees the file shrink
        for rid in ids:
            assert c.delete(f"/api/runs/{rid}").status_code == 204
        after = c.get("/api/health").json()["storage"]
        assert after["used_bytes"] < after["quota_bytes"]
        assert after["database_bytes"] < h["database_bytes"] / 4
        r = c.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 2}, "speed": "max"})
        assert r.status_code == 201, r.text


def test_with_the_retire_policy_the_oldest_ended_runs_make_room(tmp_path):
    data = tmp_path / "data"
    ids = _prefilled(data, 8)  # about 4.5 MB, oldest first
    settings = test_settings(data, workers=1, max_storage_mb=2.0, storage_policy="retire")
    with KeepingClient(create_app(settings)) as c:
        wait_ready(c)
        before = c.get("/api/health").json()["storage"]
        assert before["used_bytes"] > before["quota_bytes"] and before["policy"] == "retire"
        r = c.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 20}, "speed": "max"})
        assert r.status_code == 201, r.text
        left = {x["id"] for x in c.get("/api/runs", params={"limit": 100}).json()["data"]}
        gone = [rid for rid in ids if rid not in left]
        # the oldest went first, and no more than needed: 2 MB keep 3 of the 560 kB runs
        # beside the new one's 250 kB
        assert gone == ids[: len(gone)] and len(gone) == 5, gone
        assert c.get(f"/api/runs/{r.json()['id']}").status_code == 200
        after = c.get("/api/health").json()["storage"]
        assert after["used_bytes"] <= after["quota_bytes"]
        assert after["database_bytes"] < before["database_bytes"]
        # a run that could not fit even with every ended run retired is refused
        count = c.get("/api/runs").json()["count"]
        r = c.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 3600}})
        assert r.status_code == 507, r.text
        assert c.get("/api/runs").json()["count"] == count  # and nothing is retired for it
