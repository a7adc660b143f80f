"""SQLite storage: WAL, compact series that round-trip, history order, the restart sweep."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from server.storage import SERIES_COLUMNS, Storage, decode_chunk, encode_chunk
from sim_core.simulate import COLUMNS


@pytest.fixture
def storage(tmp_path):
    s = Storage(tmp_path / "runs.sqlite3")
    s.open()
    yield s
    s.close()


def _insert(s: Storage, run_id: str, created: float, status: str = "queued"):
    s.insert_run(run_id, created=created, status=status, scenario_json='{"record_rate": 100}',
                 options={"speed": 1.0, "frame_rate": 30.0}, group=None)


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
