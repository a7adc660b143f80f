"""SQLite storage: WAL, compact series that round-trip, history order, the restart sweep."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from server.storage import (
    _SCHEMA,
    SCHEMA_VERSION,
    SERIES_COLUMNS,
    Storage,
    Writer,
    decode_chunk,
    encode_chunk,
)
from server.tokens import token_hash
from sim_core.simulate import COLUMNS


@pytest.fixture
def storage(tmp_path):
    s = Storage(tmp_path / "runs.sqlite3")
    s.open()
    yield s
    s.close()


def _insert(s: Storage, run_id: str, created: float, status: str = "queued"):
    s.insert_run(
        run_id,
        created=created,
        status=status,
        scenario_json='{"record_rate": 100}',
        options={"speed": 1.0, "frame_rate": 30.0},
        group=None,
    )


def test_database_is_in_wal_mode_in_the_data_dir(storage, tmp_path):
    assert storage.journal_mode().lower() == "wal"
    assert (tmp_path / "runs.sqlite3").is_file()
    con = sqlite3.connect(tmp_path / "runs.sqlite3")
    assert con.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal"
    con.close()


def test_series_round_trip_as_float32_with_exact_time(storage):
    _insert(storage, "a", 1.0, "running")
    rng = np.random.default_rng(0)
    full = rng.normal(size=(250, len(SERIES_COLUMNS))) * 100
    # stored in two chunks, as a worker sends them
    assert storage.append_rows("a", 0, full[:100], 0.99)
    assert storage.append_rows("a", 100, full[100:], 2.49)
    got = storage.read_series("a", record_rate=100.0)
    assert got.shape == (250, len(COLUMNS))
    # t is not stored: it is row / record_rate, exactly what the simulation's grid is
    np.testing.assert_array_equal(got[:, 0], np.arange(250) / 100.0)
    # the rest is float32: relative error of float32 rounding
    np.testing.assert_array_equal(got[:, 1:], full.astype(np.float32).astype(np.float64))
    run = storage.get_run("a")
    assert run["rows"] == 250 and run["t_end"] == pytest.approx(2.49)


def test_chunk_encoding_is_column_major_float32():
    rows = np.arange(2 * len(SERIES_COLUMNS), dtype=float).reshape(2, -1)
    blob = encode_chunk(rows)
    assert len(blob) == rows.size * 4
    first_column = np.frombuffer(blob[:8], dtype="<f4")
    np.testing.assert_array_equal(first_column, rows[:, 0])
    np.testing.assert_array_equal(decode_chunk(blob, 2), rows)


def test_history_is_newest_first_and_paginated(storage):
    for i in range(5):
        _insert(storage, f"r{i}", created=100.0 + i)
    page, count = storage.list_runs(offset=0, limit=2)
    assert count == 5
    assert [r["id"] for r in page] == ["r4", "r3"]
    page, _ = storage.list_runs(offset=4, limit=2)
    assert [r["id"] for r in page] == ["r0"]


def test_live_runs_are_marked_interrupted_at_the_next_start(tmp_path):
    s = Storage(tmp_path / "runs.sqlite3")
    s.open()
    _insert(s, "live", 1.0, "running")
    _insert(s, "waiting", 2.0, "queued")
    _insert(s, "done", 3.0, "queued")
    s.update_run("done", status="finished", finished=4.0, metrics={"iae_norm": 1.5})
    s.append_rows("live", 0, np.ones((10, len(SERIES_COLUMNS))), 0.09)
    s.close()

    s2 = Storage(tmp_path / "runs.sqlite3")
    s2.open()
    swept = s2.mark_interrupted("the server stopped")
    assert sorted(swept) == ["live", "waiting"]
    live = s2.get_run("live")
    assert live["status"] == "interrupted" and live["reason"] == "the server stopped"
    assert live["end_cause"] == "interrupted"
    assert s2.read_series("live", 100.0).shape == (10, len(COLUMNS))  # what it had is kept
    done = s2.get_run("done")
    assert done["status"] == "finished" and done["metrics"] == {"iae_norm": 1.5}
    s2.close()


def test_deleting_a_run_deletes_its_series_and_late_rows_are_refused(storage):
    _insert(storage, "gone", 1.0, "finished")
    storage.append_rows("gone", 0, np.zeros((5, len(SERIES_COLUMNS))), 0.04)
    assert storage.delete_run("gone")
    assert storage.get_run("gone") is None
    assert storage.read_series("gone", 100.0).shape == (0, len(COLUMNS))
    # a worker that still flushes rows of a deleted run: refused, no orphans, no exception
    assert storage.append_rows("gone", 5, np.zeros((5, len(SERIES_COLUMNS))), 0.09) is False
    assert not storage.delete_run("gone")


def test_a_version_1_file_is_migrated_with_the_causes_its_statuses_imply(tmp_path):
    path = tmp_path / "runs.sqlite3"
    con = sqlite3.connect(path)
    # the version-1 table, as the first release of the service wrote it (no end_cause)
    con.executescript("""
        CREATE TABLE runs (id TEXT PRIMARY KEY, created REAL NOT NULL, started REAL,
            finished REAL, status TEXT NOT NULL, reason TEXT, scenario TEXT NOT NULL,
            options TEXT NOT NULL DEFAULT '{}', grp TEXT, metrics TEXT,
            events TEXT NOT NULL DEFAULT '[]', t_end REAL NOT NULL DEFAULT 0,
            rows INTEGER NOT NULL DEFAULT 0);
        PRAGMA user_version = 1;""")
    for i, status in enumerate(("finished", "diverged", "cancelled", "interrupted", "failed")):
        con.execute(
            "INSERT INTO runs (id, created, status, scenario) VALUES (?, ?, ?, '{}')",
            (status, float(i), status),
        )
    con.commit()
    con.close()
    s = Storage(path)
    s.open()
    causes = {r["id"]: r["end_cause"] for r in s.list_runs(0, 10)[0]}
    # a diverged or failed run could have ended in several ways: no cause is invented
    assert causes == {
        "finished": "completed",
        "diverged": None,
        "cancelled": "cancelled",
        "interrupted": "interrupted",
        "failed": None,
    }
    assert s._con().execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 5  # runs.owner (users)
    assert s.control_hash("finished") == (True, None)  # no token: only the server's token controls it
    s.close()


def test_a_version_3_file_gets_the_control_hash_column_and_its_runs_have_none(tmp_path):
    path = tmp_path / "runs.sqlite3"
    con = sqlite3.connect(path)
    con.executescript(_SCHEMA.replace(",\n    control_hash TEXT", "") + "PRAGMA user_version = 3;")
    assert "control_hash" not in {r[1] for r in con.execute("PRAGMA table_info(runs)")}
    con.execute("INSERT INTO runs (id, created, status, scenario) VALUES ('old', 1.0, 'finished', '{}')")
    con.commit()
    con.close()
    s = Storage(path)
    s.open()
    assert s._con().execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert s.control_hash("old") == (True, None)
    assert s.control_hash("nope") == (False, None)
    s.insert_run(
        "new",
        created=2.0,
        status="queued",
        scenario_json="{}",
        options={},
        group=None,
        control_hash=token_hash("a control token"),
    )
    assert s.control_hash("new") == (True, token_hash("a control token"))
    assert "control_hash" not in s.get_run("new")  # a record never shows it
    s.close()


def test_group_members_come_in_the_order_the_runs_were_created(storage):
    for i, rid in enumerate(("b", "a", "c")):
        storage.insert_run(
            rid,
            created=10.0 + i,
            status="queued",
            scenario_json="{}",
            options={},
            group="g" if rid != "c" else None,
        )
    assert storage.group_members("g") == ["b", "a"]
    assert storage.group_members("none") == []
    # a page's groups in one query, the same order
    assert storage.groups_members(["g", "none"]) == {"g": ["b", "a"], "none": []}
    assert storage.groups_members([]) == {}


def test_the_writer_applies_writes_in_order_and_hands_failures_back(storage):
    w = Writer(storage)
    w.start()
    futs = [
        w.submit(
            storage.insert_run,
            f"r{i}",
            created=float(i),
            status="queued",
            scenario_json="{}",
            options={},
            group=None,
        )
        for i in range(20)
    ]
    futs.append(w.submit(storage.update_run, "r3", status="finished"))
    bad = w.submit(storage.update_run, "r4", no_such_column=1)
    for f in futs:
        f.result(timeout=10)
    with pytest.raises(ValueError, match="not an updatable column"):
        bad.result(timeout=10)
    # the thread survives a failed write and keeps its order
    w.submit(storage.update_run, "r4", status="cancelled").result(timeout=10)
    w.close()
    runs, count = storage.list_runs(0, 50)
    assert count == 20 and [r["id"] for r in runs] == [f"r{i}" for i in reversed(range(20))]
    assert storage.get_run("r3")["status"] == "finished"
    assert storage.get_run("r4")["status"] == "cancelled"
