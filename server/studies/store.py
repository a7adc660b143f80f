"""What only the server keeps of its studies and tunes, in the study database.

The file is ``<data_dir>/studies.sqlite3``, the one ``auv-ppc study`` uses: the ``studies``
package's tables (:class:`studies.store.StudyStore`) hold the studies and their samples;
the two tables here hold what only the server needs:

``server_study``  study_id, control_hash (the SHA-256 of its control token), client (who
                  started it, for the quotas), status and error (the server's last word on
                  it: cancelled and failed are the server's, not the store's)
``server_tune``   id, spec (TuneSpec JSON), created (ISO 8601, UTC), status, control_hash,
                  client, trials (JSON list of TrialView), best (JSON: trial, params,
                  objective), error

The schema is created once, when the service starts (:meth:`ServerStore.open`), and
migrated there: :data:`MIGRATIONS` takes the tables from one version to the next, in one
transaction. The version is kept in a one-row table of its own (``server_schema``), not in
``PRAGMA user_version``, which belongs to the file and so to the ``studies`` package as
much as to the server. A file from before versions (the tables, no ``server_schema``) is
version 0; its tables are kept as they are.

Threading: each call opens its own connection (WAL lets readers and a writer work side by
side; ``timeout`` makes a writer wait for another instead of failing), so any thread may
call: the service's reads run in worker threads (``asyncio.to_thread``), a job's final
status is written from the job's own thread.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from server.storage import STUDY_DATABASE, DatabaseDamaged, DatabaseUnwritable, check_database, is_damage
from server.studies.views import JobKind, JobStatus, TrialView
from studies.files import private_database
from studies.store import StudyStore
from studies.tune import TuneSpec

log = logging.getLogger("auv_ppc.studies")

#: MIGRATIONS[v] takes the server's tables from version v to v + 1
MIGRATIONS: tuple[tuple[str, ...], ...] = (
    (
        """CREATE TABLE IF NOT EXISTS server_study (
            study_id TEXT PRIMARY KEY,
            control_hash TEXT,
            client TEXT,
            status TEXT,
            error TEXT
        )""",
        """CREATE TABLE IF NOT EXISTS server_tune (
            id TEXT PRIMARY KEY,
            spec TEXT NOT NULL,
            created TEXT NOT NULL,
            status TEXT NOT NULL,
            control_hash TEXT,
            client TEXT,
            trials TEXT NOT NULL DEFAULT '[]',
            best TEXT,
            error TEXT
        )""",
    ),
)
SCHEMA_VERSION = len(MIGRATIONS)
TIMEOUT_S = 30.0  # a writer waits this long for another before it fails


@dataclass(frozen=True)
class StudyRecord:
    """The server's last word on a study (None in either: not said)."""

    status: JobStatus | None
    error: str | None


@dataclass(frozen=True)
class TuneRecord:
    """A stored tune."""

    spec: TuneSpec
    created: str
    status: JobStatus
    trials: list[TrialView]
    error: str | None


class ServerStore:
    """The server's tables of the study database at ``path``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    # --- schema -------------------------------------------------------------------------

    def open(self) -> None:
        """Create or migrate the tables (once, as the service starts)."""
        private_database(self.path)
        db = sqlite3.connect(self.path, timeout=TIMEOUT_S, isolation_level=None)
        try:
            db.execute("BEGIN IMMEDIATE")  # one migrating process at a time
            try:
                db.execute("CREATE TABLE IF NOT EXISTS server_schema (version INTEGER NOT NULL)")
                row = db.execute("SELECT version FROM server_schema").fetchone()
                version = 0 if row is None else int(row[0])
                if version > SCHEMA_VERSION:
                    raise RuntimeError(
                        f"{self.path}: the server's tables are at version {version}, newer than this "
                        f"server's {SCHEMA_VERSION}; run the newer server, or another data directory"
                    )
                for step in MIGRATIONS[version:]:
                    for statement in step:
                        db.execute(statement)
                if version != SCHEMA_VERSION:
                    db.execute("DELETE FROM server_schema")
                    db.execute("INSERT INTO server_schema (version) VALUES (?)", (SCHEMA_VERSION,))
                    log.info(
                        "%s: the server's tables went from version %d to %d",
                        self.path,
                        version,
                        SCHEMA_VERSION,
                    )
                db.execute("COMMIT")
            except BaseException:
                db.execute("ROLLBACK")
                raise
        finally:
            db.close()

    @contextlib.contextmanager
    def _db(self) -> Iterator[sqlite3.Connection]:
        """A connection in a transaction (committed as the block ends, rolled back on error)."""
        db = sqlite3.connect(self.path, timeout=TIMEOUT_S)
        try:
            with db:
                yield db
        finally:
            db.close()

    # --- both ---------------------------------------------------------------------------

    def mark_interrupted(self) -> None:
        """Every study and tune said to be running is interrupted: the server stopped under it."""
        with self._db() as db:
            db.execute("UPDATE server_study SET status = 'interrupted' WHERE status = 'running'")
            db.execute("UPDATE server_tune SET status = 'interrupted' WHERE status = 'running'")

    def control_hash(self, kind: JobKind, job_id: str) -> tuple[bool, str | None]:
        """(a row is here, the hash of its control token or None)."""
        here, digest, _ = self.control(kind, job_id)
        return here, digest

    def control(self, kind: JobKind, job_id: str) -> tuple[bool, str | None, str | None]:
        """(a row is here, the hash of its control token or None, the client that started
        it or None)."""
        sql = (
            "SELECT control_hash, client FROM server_study WHERE study_id = ?"
            if kind == "study"
            else "SELECT control_hash, client FROM server_tune WHERE id = ?"
        )
        with self._db() as db:
            row = db.execute(sql, (job_id,)).fetchone()
        return (False, None, None) if row is None else (True, row[0], row[1])

    # --- studies ------------------------------------------------------------------------

    def forget_study(self, study_id: str) -> None:
        """The server's row of a study (its control token's hash, its client, its status)."""
        with self._db() as db:
            db.execute("DELETE FROM server_study WHERE study_id = ?", (study_id,))

    def save_control(self, study_id: str, digest: str, client: str | None, status: JobStatus | None) -> None:
        """A study's (new) control token and client; ``status`` None keeps its status and error."""
        with self._db() as db:
            db.execute(
                "INSERT INTO server_study (study_id, control_hash, client, status, error) "
                "VALUES (?, ?, ?, ?, NULL) ON CONFLICT(study_id) DO UPDATE SET "
                "control_hash = excluded.control_hash, client = excluded.client, "
                "status = COALESCE(excluded.status, server_study.status), "
                "error = CASE WHEN excluded.status IS NULL THEN server_study.error ELSE NULL END",
                (study_id, digest, client, None if status is None else str(status)),
            )

    def save_status(self, study_id: str, status: JobStatus, error: str | None) -> None:
        with self._db() as db:
            db.execute(
                "INSERT INTO server_study (study_id, status, error) VALUES (?, ?, ?) "
                "ON CONFLICT(study_id) DO UPDATE SET status = excluded.status, error = excluded.error",
                (study_id, str(status), error),
            )

    def study(self, study_id: str) -> StudyRecord | None:
        with self._db() as db:
            row = db.execute(
                "SELECT status, error FROM server_study WHERE study_id = ?", (study_id,)
            ).fetchone()
        if row is None:
            return None
        return StudyRecord(None if row[0] is None else JobStatus(row[0]), row[1])

    # --- tunes --------------------------------------------------------------------------

    def insert_tune(
        self, tune_id: str, spec: TuneSpec, created: str, digest: str, client: str | None
    ) -> None:
        """A new tune, running."""
        with self._db() as db:
            db.execute(
                "INSERT INTO server_tune (id, spec, created, status, control_hash, client) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (tune_id, spec.model_dump_json(), created, str(JobStatus.RUNNING), digest, client),
            )

    def end_tune(
        self,
        tune_id: str,
        status: JobStatus,
        trials: list[TrialView],
        best: TrialView | None,
        error: str | None,
    ) -> None:
        """A tune's end: its status, every trial, the best feasible one, the error if any."""
        best_row = (
            None
            if best is None
            else {"trial": best.trial, "params": best.params, "objective": best.objective}
        )
        with self._db() as db:
            db.execute(
                "UPDATE server_tune SET status = ?, trials = ?, best = ?, error = ? WHERE id = ?",
                (
                    str(status),
                    json.dumps([t.model_dump(mode="json") for t in trials]),
                    None if best_row is None else json.dumps(best_row),
                    error,
                    tune_id,
                ),
            )

    def tune(self, tune_id: str) -> TuneRecord | None:
        with self._db() as db:
            row = db.execute(
                "SELECT spec, created, status, trials, error FROM server_tune WHERE id = ?", (tune_id,)
            ).fetchone()
        if row is None:
            return None
        spec, created, status, trials, error = row
        return TuneRecord(
            spec=TuneSpec.model_validate_json(spec),
            created=created,
            status=JobStatus(status),
            trials=[TrialView.model_validate(t) for t in json.loads(trials)],
            error=error,
        )

    def tune_ids(self) -> list[str]:
        """Every tune, newest first."""
        with self._db() as db:
            return [r[0] for r in db.execute("SELECT id FROM server_tune ORDER BY created DESC")]


def check_study_database(path: str | Path) -> str | None:
    """Check the study database at ``path`` as ``serve`` starts, and create or migrate it
    once: :class:`~server.storage.DatabaseDamaged` or
    :class:`~server.storage.DatabaseUnwritable` (one line each) for a file it cannot use,
    else a warning for an empty file (or None). Before, a study database the server user
    could only read ended the start-up in a 76-line traceback (exit 3)."""
    path = Path(path)
    warning = check_database(path, STUDY_DATABASE)
    try:
        StudyStore(path).close()
        ServerStore(path).open()  # on a migrated file it writes nothing: so write, and take it back
        db = sqlite3.connect(path, timeout=TIMEOUT_S, isolation_level=None)
        try:
            db.execute("BEGIN IMMEDIATE")
            db.execute("UPDATE server_schema SET version = version")
            db.execute("ROLLBACK")
        finally:
            db.close()
    except sqlite3.DatabaseError as exc:
        if is_damage(exc):
            raise DatabaseDamaged(path, str(exc), STUDY_DATABASE) from None
        if "readonly" in str(exc) or "read-only" in str(exc):
            raise DatabaseUnwritable(path, str(exc), STUDY_DATABASE) from None
        raise
    return warning
