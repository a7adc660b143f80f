"""The server's tables of the study database (server.studies.store): created once, migrated
from a file of before their versions, and refused when a newer server wrote them."""

from __future__ import annotations

import sqlite3

import pytest

from server.studies import JobStatus, TrialView
from server.studies.store import SCHEMA_VERSION, ServerStore
from studies.tune import TuneSpec

TUNE = TuneSpec.model_validate(
    {"scenarios": [{"preset": "demo-sinusoid"}], "params": {"controller.gains.K2": {"low": 20, "high": 200}}}
)

#: the tables as the server created them on every connection before they had a version
BEFORE_VERSIONS = """
CREATE TABLE server_study (study_id TEXT PRIMARY KEY, control_hash TEXT, client TEXT, status TEXT,
    error TEXT);
CREATE TABLE server_tune (id TEXT PRIMARY KEY, spec TEXT NOT NULL, created TEXT NOT NULL,
    status TEXT NOT NULL, control_hash TEXT, client TEXT, trials TEXT NOT NULL DEFAULT '[]',
    best TEXT, error TEXT);
"""


def _version(path) -> int:
    with sqlite3.connect(path) as db:
        return db.execute("SELECT version FROM server_schema").fetchone()[0]


def test_a_new_file_gets_the_tables_once_and_opening_again_changes_nothing(tmp_path):
    store = ServerStore(tmp_path / "studies.sqlite3")
    store.open()
    assert _version(store.path) == SCHEMA_VERSION
    store.save_control("abc", "hash", "me", JobStatus.RUNNING)
    store.open()  # the next start: the row is kept, the version stays
    assert store.control_hash("study", "abc") == (True, "hash")
    assert _version(store.path) == SCHEMA_VERSION
    with sqlite3.connect(store.path) as db:
        assert db.execute("SELECT COUNT(*) FROM server_schema").fetchone()[0] == 1


def test_a_file_from_before_versions_keeps_its_studies_and_tunes(tmp_path):
    path = tmp_path / "studies.sqlite3"
    with sqlite3.connect(path) as db:
        db.executescript(BEFORE_VERSIONS)
        db.execute("INSERT INTO server_study VALUES ('s1', 'h1', 'me', 'cancelled', NULL)")
        db.execute(
            "INSERT INTO server_tune (id, spec, created, status) VALUES ('t1', ?, '2025-01-01', 'running')",
            (TUNE.model_dump_json(),),
        )
    store = ServerStore(path)
    store.open()
    assert _version(path) == SCHEMA_VERSION
    record = store.study("s1")
    assert record is not None and record.status is JobStatus.CANCELLED
    store.mark_interrupted()
    tune = store.tune("t1")
    assert tune is not None and tune.status is JobStatus.INTERRUPTED and tune.spec == TUNE
    trial = TrialView(trial=0, params={"controller.gains.K2": 50.0}, objective=1.5, feasible=True, best=1.5)
    store.end_tune("t1", JobStatus.FINISHED, [trial], trial, None)
    tune = store.tune("t1")
    assert tune is not None and tune.trials == [trial] and tune.status is JobStatus.FINISHED


def test_tables_of_a_newer_server_are_refused_and_left_as_they_are(tmp_path):
    path = tmp_path / "studies.sqlite3"
    ServerStore(path).open()
    with sqlite3.connect(path) as db:
        db.execute("UPDATE server_schema SET version = ?", (SCHEMA_VERSION + 1,))
    with pytest.raises(RuntimeError, match="newer than this server's"):
        ServerStore(path).open()
    assert _version(path) == SCHEMA_VERSION + 1
