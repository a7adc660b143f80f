"""Where a study's results go as they arrive: one SQLite file (WAL), two tables.

    study(id TEXT PRIMARY KEY, spec TEXT (the Study's JSON), created TEXT (ISO 8601, UTC),
          status TEXT, n_samples INTEGER, code TEXT)
    sample(study_id TEXT, "index" INTEGER, "values" TEXT (JSON), kpis TEXT (JSON),
           PRIMARY KEY (study_id, "index"))

Each sample is committed on arrival, so a study stopped at any point (Ctrl-C, a crash, a
restart) keeps every sample it finished, and running it again computes only the others.
A sample is stored once: a second copy of one (a retried task that had in fact finished) is
ignored. ``code`` is the digest of sim_core's sources the samples were computed with.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from studies.files import private_database
from studies.points import PointSet
from studies.spec import Study

STATUSES = ("running", "finished", "interrupted", "failed")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS study (
    id TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    created TEXT NOT NULL,
    status TEXT NOT NULL,
    n_samples INTEGER NOT NULL,
    code TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS sample (
    study_id TEXT NOT NULL REFERENCES study(id),
    "index" INTEGER NOT NULL,
    "values" TEXT NOT NULL,
    kpis TEXT NOT NULL,
    PRIMARY KEY (study_id, "index")
);
"""


class UnknownStudy(KeyError):
    def __str__(self) -> str:
        return f"no study with id {self.args[0]!r}"


class StudyStore:
    """The study database at ``path`` (created with its directory if missing)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        private_database(self.path)
        self._db = sqlite3.connect(self.path, timeout=30.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> StudyStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- studies ----------------------------------------------------------------------

    def create(self, study: Study | PointSet, code: str = "") -> bool:
        """Record ``study`` (status running); False if it was there already (then its status
        becomes running again). A PointSet goes to a store of its own (:mod:`studies.points`)."""
        with self._db:
            cur = self._db.execute(
                "INSERT OR IGNORE INTO study (id, spec, created, status, n_samples, code) "
                "VALUES (?, ?, ?, 'running', ?, ?)",
                (study.id, study.model_dump_json(), datetime.now(UTC).isoformat(), study.n_samples, code),
            )
            if cur.rowcount == 0:
                self._db.execute("UPDATE study SET status = 'running' WHERE id = ?", (study.id,))
                return False
        return True

    def set_status(self, study_id: str, status: str) -> None:
        if status not in STATUSES:
            raise ValueError(f"status {status!r}: one of {', '.join(STATUSES)}")
        with self._db:
            self._db.execute("UPDATE study SET status = ? WHERE id = ?", (status, study_id))

    def info(self, study_id: str) -> dict[str, Any]:
        """id, spec (JSON text), created, status, n_samples, code, done (samples stored)."""
        row = self._db.execute(
            "SELECT id, spec, created, status, n_samples, code FROM study WHERE id = ?", (study_id,)
        ).fetchone()
        if row is None:
            raise UnknownStudy(study_id)
        keys = ("id", "spec", "created", "status", "n_samples", "code")
        out = dict(zip(keys, row))
        out["done"] = self.count(study_id)
        return out

    def study(self, study_id: str) -> Study:
        return Study.model_validate_json(self.info(study_id)["spec"])

    def delete(self, study_id: str) -> bool:
        """Remove a study and its samples; False if there was none."""
        with self._db:
            self._db.execute("DELETE FROM sample WHERE study_id = ?", (study_id,))
            cur = self._db.execute("DELETE FROM study WHERE id = ?", (study_id,))
        return cur.rowcount > 0

    def ids(self) -> list[str]:
        return [r[0] for r in self._db.execute("SELECT id FROM study ORDER BY created")]

    # --- samples ----------------------------------------------------------------------

    def add(self, study_id: str, index: int, values: dict[str, Any], kpis: dict[str, Any]) -> bool:
        """Store one sample (committed at once); False if it was stored already."""
        with self._db:
            cur = self._db.execute(
                'INSERT OR IGNORE INTO sample (study_id, "index", "values", kpis) VALUES (?, ?, ?, ?)',
                (study_id, index, json.dumps(values), json.dumps(kpis)),
            )
        return cur.rowcount == 1

    def done(self, study_id: str) -> set[int]:
        """The indices of the samples stored."""
        return {r[0] for r in self._db.execute('SELECT "index" FROM sample WHERE study_id = ?', (study_id,))}

    def count(self, study_id: str) -> int:
        row = self._db.execute("SELECT COUNT(*) FROM sample WHERE study_id = ?", (study_id,)).fetchone()
        return int(row[0])

    def samples(self, study_id: str) -> Iterator[tuple[int, dict[str, Any], dict[str, Any]]]:
        """(index, values, kpis) of every stored sample, by index, read as they are iterated."""
        cur = self._db.execute(
            'SELECT "index", "values", kpis FROM sample WHERE study_id = ? ORDER BY "index"', (study_id,)
        )
        for index, values, kpis in cur:
            yield int(index), json.loads(values), json.loads(kpis)

    def sample(self, study_id: str, index: int) -> tuple[dict[str, Any], dict[str, Any]] | None:
        row = self._db.execute(
            'SELECT "values", kpis FROM sample WHERE study_id = ? AND "index" = ?', (study_id, index)
        ).fetchone()
        return None if row is None else (json.loads(row[0]), json.loads(row[1]))
