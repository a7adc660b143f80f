"""Runs and their recorded series in SQLite (standard library ``sqlite3``, WAL mode).

One file, ``<data_dir>/runs.sqlite3``:

``runs``    id, created, started, finished (unix s), status, end_cause, reason, scenario
            (JSON), options (JSON: speed, frame_rate), grp (compare group), metrics (JSON),
            events (JSON list: the event log), t_end (s), rows (stored rows), control_hash
            (the SHA-256 of the run's control token, :mod:`server.tokens`), owner (the name
            of the user who started it, :mod:`server.users`; none for anyone else), label
            (a person's own name for the run, :meth:`Storage.set_label`; none until then)
``series``  the recorded rows of a run in chunks: (run_id, row_start, n_rows, data), where
            data is little-endian float32, column-major, the columns of ``COLUMNS`` without
            ``t`` (t is exact: row / record_rate). A chunk stored before a column was added
            at the end of ``COLUMNS`` (``sway_mismatch``) is shorter: it reads as NaN there.

Thread-safe: each thread gets its own connection (WAL lets readers and one writer at a
time work side by side; ``busy_timeout`` makes writers wait instead of failing). The run
service writes only through one :class:`Writer` thread, in the order it asked, and reads
from worker threads (``asyncio.to_thread``): nothing touches SQLite on its event loop.

Schema version 2 added ``end_cause``; a version-1 file is migrated when it is opened (its
ended runs get the cause their status implies where it is unambiguous, else none).

A file is checked when it is opened (:func:`check_database`, ``PRAGMA quick_check``): a
damaged one raises :class:`DatabaseDamaged`, whose one sentence names the file and says
what to do; an empty (0-byte) one is opened as a new database, with a warning. Damage found
later, by a read, is told apart from a passing failure by :func:`is_damage`.
Version 3 is a file in incremental auto-vacuum mode: deleting runs frees their pages, and
the writer hands them back to the file system at once (``PRAGMA incremental_vacuum``, then
a checkpoint), so the file shrinks. An older file is converted when it is opened, by one
``VACUUM`` (it rewrites the file: it takes a while for a big one, and as much free disk).

Version 4 added ``control_hash``; the runs of an older file have none, so only the server's
token may control or delete them. Version 5 added ``owner``; an older file's runs have none.
Version 6 added ``label``; an older file's runs have none.

Reads of a run's series go by row ranges (:meth:`Storage.read_rows`,
:meth:`Storage.read_column`), so exports and replays hold one range at a time, never the
whole run. :attr:`Storage.used_bytes` is the size of the pages in use (what the storage
quota counts), kept up to date by the writes that change it.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from server.model import LIVE_STATUSES, EndCause, RunStatus
from sim_core.simulate import COLUMNS
from studies.files import private_database

log = logging.getLogger("auv_ppc.storage")

SCHEMA_VERSION = 6
SERIES_COLUMNS = COLUMNS[1:]  # t is not stored
_LIVE = tuple(str(s) for s in LIVE_STATUSES)
#: version 1 -> 2: the end cause a stored status implies, where only one can be meant
_CAUSE_OF_STATUS = {
    RunStatus.FINISHED: EndCause.COMPLETED,
    RunStatus.CANCELLED: EndCause.CANCELLED,
    RunStatus.INTERRUPTED: EndCause.INTERRUPTED,
}
T = TypeVar("T")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id        TEXT PRIMARY KEY,
    created   REAL NOT NULL,
    started   REAL,
    finished  REAL,
    status    TEXT NOT NULL,
    end_cause TEXT,
    reason    TEXT,
    scenario  TEXT NOT NULL,
    options   TEXT NOT NULL DEFAULT '{}',
    grp       TEXT,
    metrics   TEXT,
    events    TEXT NOT NULL DEFAULT '[]',
    t_end     REAL NOT NULL DEFAULT 0,
    rows      INTEGER NOT NULL DEFAULT 0,
    control_hash TEXT,
    owner     TEXT,
    label     TEXT
);
CREATE INDEX IF NOT EXISTS runs_by_created ON runs (created DESC);
CREATE INDEX IF NOT EXISTS runs_by_group ON runs (grp) WHERE grp IS NOT NULL;
CREATE TABLE IF NOT EXISTS series (
    run_id    TEXT NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    row_start INTEGER NOT NULL,
    n_rows    INTEGER NOT NULL,
    data      BLOB NOT NULL,
    PRIMARY KEY (run_id, row_start)
);
"""


#: what the messages call the two databases of a data directory
RUN_DATABASE = "run database"
STUDY_DATABASE = "study database"


class DatabaseDamaged(Exception):
    """The database file is damaged: the message is one line for the person running the server."""

    def __init__(self, path: Path, problem: str, what: str = RUN_DATABASE):
        self.path = path
        self.problem = problem
        super().__init__(damage_sentence(path, problem, what))


class DatabaseUnwritable(Exception):
    """The server user may read the database but not write it (or the files SQLite keeps
    beside it): one line for the person running the server."""

    def __init__(self, path: Path, problem: str, what: str = RUN_DATABASE):
        self.path = path
        super().__init__(
            f"the {what} {path} cannot be written by this user (uid {os.getuid()}): {problem}; "
            f"give it write access to the file and to {path.parent} (where SQLite keeps the -wal "
            "and -shm files), e.g. chown or chmod u+w, or choose another --data-dir"
        )


def damage_sentence(path: Path, problem: str, what: str = RUN_DATABASE) -> str:
    return (
        f"the {what} {path} is damaged ({problem}); stop the server, move the file aside "
        f"(mv {path} {path}.damaged, with its -wal and -shm files if any) and start again with a "
        "new, empty database"
    )


#: SQLite's primary result codes for a damaged file (the extended code's low byte)
_SQLITE_CORRUPT = 11
_SQLITE_NOTADB = 26


def is_damage(exc: BaseException) -> bool:
    """The error says the file is damaged (SQLITE_CORRUPT, SQLITE_NOTADB), not that it is
    busy or unreachable for a while."""
    code = getattr(exc, "sqlite_errorcode", None)
    return (
        isinstance(exc, sqlite3.DatabaseError)
        and code is not None
        and code & 0xFF
        in (
            _SQLITE_CORRUPT,
            _SQLITE_NOTADB,
        )
    )


#: files this process has checked, by path, with their identity then: a file checked and not
#: changed since (``auv-ppc serve`` checks it before it starts the service) is not read twice
_checked: dict[Path, tuple[int, int, int]] = {}


def _identity(path: Path) -> tuple[int, int, int]:
    st = path.stat()
    return st.st_ino, st.st_size, st.st_mtime_ns


def check_database(path: Path | str, what: str = RUN_DATABASE) -> str | None:
    """Check an existing database file before it is used: raises :class:`DatabaseDamaged`
    for a damaged one, returns a warning (a sentence) for an empty one, else None.

    ``PRAGMA quick_check`` reads every page (it is the integrity check without the index
    cross-checks, O(N)); a file that does not exist yet is fine, and one this process
    checked and has not changed since is not checked again.
    """
    path = Path(path)
    if not path.exists():
        return None
    ident = _identity(path)
    if _checked.get(path) == ident:
        return None
    if ident[1] == 0:
        _checked[path] = ident
        held = "studies" if what == STUDY_DATABASE else "runs"
        return (
            f"the {what} {path} is an empty file (0 bytes): starting a new database in it "
            f"with no {held} (if it held {held}, restore it from a backup)"
        )
    try:
        con = sqlite3.connect(path, timeout=10.0, isolation_level=None)
        try:
            con.execute("PRAGMA busy_timeout = 10000")
            problems = [r[0] for r in con.execute("PRAGMA quick_check(5)")]
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        if is_damage(exc):
            raise DatabaseDamaged(path, str(exc), what) from None
        raise
    if problems != ["ok"]:
        lines = [
            ln for p in problems for ln in str(p).splitlines() if ln.strip() and not ln.startswith("***")
        ]
        first = lines[0] if lines else "not ok"
        more = f", and {len(lines) - 1} more" if len(lines) > 1 else ""
        raise DatabaseDamaged(path, f"PRAGMA quick_check found: {first}{more}", what)
    _checked[path] = _identity(path)
    return None


def row_bytes() -> int:
    """Bytes one recorded row takes in the series table (float32 columns, without t)."""
    return 4 * len(SERIES_COLUMNS)


def expected_bytes(rows: int) -> int:
    """What a run of ``rows`` recorded rows will store, about: its rows, the b-tree's pages
    around them (a few percent) and its record (scenario, events; a few KiB)."""
    return int(rows * row_bytes() * 1.05) + 16_384


def encode_chunk(rows: np.ndarray) -> bytes:
    """(n, len(SERIES_COLUMNS)) -> float32 little-endian, column-major."""
    return np.ascontiguousarray(rows.T, dtype="<f4").tobytes()


def decode_chunk(blob: bytes, n_rows: int) -> np.ndarray:
    """A chunk's rows (n_rows, len(SERIES_COLUMNS)); the columns an older chunk lacks (it
    was stored before they were added at the end) are NaN."""
    stored = np.frombuffer(blob, dtype="<f4").reshape(-1, max(n_rows, 1)).T[:n_rows]
    if stored.shape[1] == len(SERIES_COLUMNS):
        return stored
    out = np.full((n_rows, len(SERIES_COLUMNS)), np.nan, dtype="<f4")
    out[:, : stored.shape[1]] = stored[:, : len(SERIES_COLUMNS)]
    return out


class Storage:
    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self._closed = False
        self.used_bytes = 0  # pages in use, bytes: refreshed by the writes that change it

    # --- connections ------------------------------------------------------------------

    def open(self) -> None:
        """Check the file (DatabaseDamaged if it is damaged), then migrate it if need be."""
        warning = check_database(self.path)  # before the file is made: a new one is not "empty"
        if warning:
            log.warning("%s", warning)
        private_database(self.path)
        try:
            self._migrate()
        except sqlite3.DatabaseError as exc:
            if is_damage(exc):
                raise DatabaseDamaged(self.path, str(exc)) from None
            if "readonly" in str(exc) or "read-only" in str(exc):
                raise DatabaseUnwritable(self.path, str(exc)) from None
            raise

    def _migrate(self) -> None:
        con = self._con()
        self._incremental_vacuum_mode(con)
        mode = con.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode.lower() != "wal":  # pragma: no cover - e.g. a file system without mmap
            raise RuntimeError(f"SQLite refused WAL mode for {self.path} (got {mode})")
        with con:
            version = con.execute("PRAGMA user_version").fetchone()[0]
            cols = {r[1] for r in con.execute("PRAGMA table_info(runs)")}
            if cols and "end_cause" not in cols:  # a version-1 file
                con.execute("ALTER TABLE runs ADD COLUMN end_cause TEXT")
                con.executemany(
                    "UPDATE runs SET end_cause = ? WHERE status = ?",
                    [(str(c), str(s)) for s, c in _CAUSE_OF_STATUS.items()],
                )
                log.info("migrated %s from schema version %d to %d", self.path, version, SCHEMA_VERSION)
            if cols and "control_hash" not in cols:  # before version 4: no run has a token
                con.execute("ALTER TABLE runs ADD COLUMN control_hash TEXT")
            if cols and "owner" not in cols:  # before version 5: no run has an owner
                con.execute("ALTER TABLE runs ADD COLUMN owner TEXT")
            if cols and "label" not in cols:  # before version 6: no run has a label
                con.execute("ALTER TABLE runs ADD COLUMN label TEXT")
            con.executescript(_SCHEMA)
            con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        self._note_usage(con)

    def _incremental_vacuum_mode(self, con: sqlite3.Connection) -> None:
        """Version 3: incremental auto-vacuum. A new file is created so; an older one is
        rewritten once (outside WAL mode, so the copy does not pass through the WAL)."""
        if con.execute("PRAGMA auto_vacuum").fetchone()[0] == 2:
            return
        con.execute("PRAGMA auto_vacuum = INCREMENTAL")
        if con.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0] == 0:
            return  # an empty file: the mode applies as its first table is created
        size = self.path.stat().st_size
        log.warning(
            "converting %s (%.0f MiB) to incremental auto-vacuum, once: a VACUUM rewrites it",
            self.path,
            size / 2**20,
        )
        con.execute("PRAGMA journal_mode=DELETE")
        con.execute("VACUUM")
        log.info(
            "converted %s: %.0f MiB -> %.0f MiB", self.path, size / 2**20, self.path.stat().st_size / 2**20
        )

    def _note_usage(self, con: sqlite3.Connection) -> None:
        pages = con.execute("PRAGMA page_count").fetchone()[0]
        free = con.execute("PRAGMA freelist_count").fetchone()[0]
        size = con.execute("PRAGMA page_size").fetchone()[0]
        self.used_bytes = (pages - free) * size

    def disk_bytes(self) -> tuple[int, int]:
        """The database file's size and its WAL's, bytes (0 for a file that is not there)."""
        sizes = []
        for p in (self.path, self.path.with_name(self.path.name + "-wal")):
            try:
                sizes.append(p.stat().st_size)
            except OSError:
                sizes.append(0)
        return sizes[0], sizes[1]

    def reclaim(self) -> None:
        """Give the free pages back to the file system (on the writer thread, after deletes):
        the file shrinks at the checkpoint, which also empties the WAL. The checkpoint waits
        for readers to leave older snapshots (reads here are short), up to busy_timeout."""
        con = self._con()
        # executescript steps the pragma to its end (execute would free one page: the
        # pragma frees a page per step and returns no rows)
        con.executescript("PRAGMA incremental_vacuum;")
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()
        self._note_usage(con)

    def _con(self) -> sqlite3.Connection:
        con = getattr(self._local, "con", None)
        if con is None:
            if self._closed:
                raise RuntimeError("storage is closed")
            con = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False, isolation_level=None)
            con.execute("PRAGMA foreign_keys = ON")
            con.execute("PRAGMA synchronous = NORMAL")
            con.execute("PRAGMA busy_timeout = 10000")
            con.row_factory = sqlite3.Row
            self._local.con = con
            with self._lock:
                self._all.append(con)
        return con

    def close(self) -> None:
        self._closed = True
        with self._lock:
            cons, self._all = self._all, []
        for con in cons:
            try:
                con.close()
            except sqlite3.Error:  # pragma: no cover
                pass

    def journal_mode(self) -> str:
        return self._con().execute("PRAGMA journal_mode").fetchone()[0]

    # --- runs -------------------------------------------------------------------------

    def insert_run(
        self,
        run_id: str,
        *,
        created: float,
        status: str,
        scenario_json: str,
        options: dict,
        group: str | None,
        control_hash: str | None = None,
        owner: str | None = None,
    ) -> None:
        con = self._con()
        with con:
            con.execute("BEGIN IMMEDIATE")
            con.execute(
                "INSERT INTO runs (id, created, status, scenario, options, grp, control_hash, owner) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (run_id, created, status, scenario_json, json.dumps(options), group, control_hash, owner),
            )

    def update_run(self, run_id: str, **fields: Any) -> None:
        """Set columns; dict/list values are stored as JSON."""
        if not fields:
            return
        cols, vals = [], []
        for k, v in fields.items():
            if k not in (
                "started",
                "finished",
                "status",
                "end_cause",
                "reason",
                "metrics",
                "events",
                "t_end",
            ):
                raise ValueError(f"not an updatable column: {k}")
            cols.append(f"{k} = ?")
            vals.append(json.dumps(v) if isinstance(v, (dict, list)) else v)
        con = self._con()
        with con:
            con.execute("BEGIN IMMEDIATE")
            con.execute(f"UPDATE runs SET {', '.join(cols)} WHERE id = ?", (*vals, run_id))

    def set_label(self, run_id: str, label: str | None) -> bool:
        """A run's label (None clears it), whatever its status; False if it is not stored."""
        con = self._con()
        with con:
            con.execute("BEGIN IMMEDIATE")
            cur = con.execute("UPDATE runs SET label = ? WHERE id = ?", (label, run_id))
        return cur.rowcount > 0

    def get_run(self, run_id: str) -> dict[str, Any] | None:
        row = self._con().execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return _run_dict(row) if row else None

    def control_hash(self, run_id: str) -> tuple[bool, str | None]:
        """Whether the run is stored, and the hash of its control token (None: it has none)."""
        stored, digest, _ = self.control(run_id)
        return stored, digest

    def control(self, run_id: str) -> tuple[bool, str | None, str | None]:
        """Whether the run is stored, the hash of its control token and the user who owns it
        (each None where it has none)."""
        row = self._con().execute("SELECT control_hash, owner FROM runs WHERE id = ?", (run_id,)).fetchone()
        return (False, None, None) if row is None else (True, row[0], row[1])

    def group_members(self, group: str) -> list[str]:
        """The ids of a group's runs, in the order they were created."""
        return [
            r[0]
            for r in self._con().execute(
                "SELECT id FROM runs WHERE grp = ? ORDER BY created, rowid", (group,)
            )
        ]

    def groups_members(self, groups: list[str]) -> dict[str, list[str]]:
        """The ids of each group's runs, in the order they were created: one query for many
        groups (a page of the history)."""
        out: dict[str, list[str]] = {g: [] for g in groups}
        if not groups:
            return out
        rows = self._con().execute(
            f"SELECT grp, id FROM runs WHERE grp IN ({','.join('?' * len(out))}) ORDER BY created, rowid",
            tuple(out),
        )
        for grp, rid in rows:
            out[grp].append(rid)
        return out

    def list_runs(self, offset: int, limit: int) -> tuple[list[dict], int]:
        con = self._con()
        rows = con.execute(
            "SELECT * FROM runs ORDER BY created DESC, rowid DESC LIMIT ? OFFSET ?", (limit, offset)
        ).fetchall()
        count = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
        return [_run_dict(r) for r in rows], count

    def delete_run(self, run_id: str) -> bool:
        con = self._con()
        with con:
            con.execute("BEGIN IMMEDIATE")
            cur = con.execute("DELETE FROM runs WHERE id = ?", (run_id,))
        if cur.rowcount > 0:
            self.reclaim()
        return cur.rowcount > 0

    def retire_oldest(self, used_at_most: int, keep: set[str]) -> list[str]:
        """Delete the oldest ended runs (never those in ``keep``) until the pages in use are
        at most ``used_at_most`` bytes, or none is left; the ids deleted, oldest first."""
        con = self._con()
        self._note_usage(con)
        gone: list[str] = []
        while self.used_bytes > used_at_most:
            row = con.execute(
                f"SELECT id FROM runs WHERE status NOT IN ({','.join('?' * len(_LIVE))}) "
                f"{'AND id NOT IN (' + ','.join('?' * len(keep)) + ')' if keep else ''} "
                "ORDER BY created, rowid LIMIT 1",
                (*_LIVE, *keep),
            ).fetchone()
            if row is None:
                break
            with con:
                con.execute("BEGIN IMMEDIATE")
                con.execute("DELETE FROM runs WHERE id = ?", (row[0],))
            gone.append(row[0])
            self._note_usage(con)
        if gone:
            log.warning("storage quota: retired %d oldest ended run(s): %s", len(gone), ", ".join(gone))
            self.reclaim()
        return gone

    def mark_interrupted(self, reason: str) -> list[str]:
        """Runs left live by a server that stopped: ``interrupted``, data kept."""
        con = self._con()
        now = time.time()
        with con:
            con.execute("BEGIN IMMEDIATE")
            ids = [
                r[0]
                for r in con.execute(
                    f"SELECT id FROM runs WHERE status IN ({','.join('?' * len(_LIVE))})", _LIVE
                )
            ]
            con.executemany(
                "UPDATE runs SET status = ?, end_cause = ?, reason = ?, finished = ? WHERE id = ?",
                [(str(RunStatus.INTERRUPTED), str(EndCause.INTERRUPTED), reason, now, i) for i in ids],
            )
        return ids

    # --- series -----------------------------------------------------------------------

    def append_rows(self, run_id: str, row_start: int, rows: np.ndarray, t_end: float) -> bool:
        """Store recorded rows (n, len(SERIES_COLUMNS)); False if the run no longer exists."""
        n = len(rows)
        if n == 0:
            return True
        con = self._con()
        try:
            with con:
                con.execute("BEGIN IMMEDIATE")
                con.execute(
                    "INSERT OR REPLACE INTO series (run_id, row_start, n_rows, data) VALUES (?, ?, ?, ?)",
                    (run_id, row_start, n, encode_chunk(rows)),
                )
                con.execute(
                    "UPDATE runs SET rows = MAX(rows, ?), t_end = MAX(t_end, ?) WHERE id = ?",
                    (row_start + n, t_end, run_id),
                )
        except sqlite3.IntegrityError:  # the run was deleted meanwhile
            return False
        self._note_usage(con)
        return True

    def series_length(self, run_id: str) -> int:
        """Rows of a run's series: one past its last stored row (0 if none)."""
        row = (
            self._con()
            .execute("SELECT MAX(row_start + n_rows) FROM series WHERE run_id = ?", (run_id,))
            .fetchone()
        )
        return int(row[0] or 0)

    def _chunks(self, run_id: str, start: int, stop: int, data: str = "data") -> list[sqlite3.Row]:
        """The stored chunks that overlap rows [start, stop), in order."""
        con = self._con()
        first = con.execute(
            "SELECT MAX(row_start) FROM series WHERE run_id = ? AND row_start <= ?", (run_id, start)
        ).fetchone()[0]
        return con.execute(
            f"SELECT row_start, n_rows, {data} AS data FROM series "
            "WHERE run_id = ? AND row_start >= ? AND row_start < ? ORDER BY row_start",
            (run_id, start if first is None else first, stop),
        ).fetchall()

    def read_rows(self, run_id: str, record_rate: float, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) as (stop - start, len(COLUMNS)) float64, t exact (row /
        record_rate); rows not stored (a gap, or past the end) are NaN."""
        out = np.full((max(0, stop - start), len(COLUMNS)), np.nan)
        out[:, 0] = np.arange(start, max(start, stop)) / record_rate
        for c in self._chunks(run_id, start, stop):
            a, n = c["row_start"], c["n_rows"]
            lo, hi = max(a, start), min(a + n, stop)
            if hi > lo:
                out[lo - start : hi - start, 1:] = decode_chunk(c["data"], n)[lo - a : hi - a]
        return out

    def read_column(self, run_id: str, column: int, record_rate: float, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) of one column of ``COLUMNS`` (0 is t) as float64; SQLite cuts
        the column out of each chunk (chunks are column-major), so only it is handed over."""
        out = np.full(max(0, stop - start), np.nan)
        if column == 0:
            out[:] = np.arange(start, max(start, stop)) / record_rate
            return out
        k = column - 1
        part = f"substr(data, {int(k)} * n_rows * 4 + 1, n_rows * 4)"
        for c in self._chunks(run_id, start, stop, data=part):
            a, n = c["row_start"], c["n_rows"]
            lo, hi = max(a, start), min(a + n, stop)
            # a chunk stored before the column was added has none of it (NaN)
            if hi > lo and len(c["data"]) == 4 * n:
                out[lo - start : hi - start] = np.frombuffer(c["data"], dtype="<f4")[lo - a : hi - a]
        return out

    def read_series(self, run_id: str, record_rate: float) -> np.ndarray:
        """All stored rows as (n, len(COLUMNS)) float64, t exact; gaps (if any) are NaN.
        Memory grows with the run (~160 B a row): the service's exports and replays read
        row ranges instead."""
        return self.read_rows(run_id, record_rate, 0, self.series_length(run_id))


_Job = tuple[Callable[..., Any], tuple[Any, ...], dict[str, Any], "Future[Any]"]


class Writer:
    """The one thread that writes to SQLite, in the order the writes were submitted.

    ``submit`` returns at once with a Future (await it with ``asyncio.wrap_future`` when the
    caller must know the write landed); a failed write is logged and its Future holds the
    exception. ``close`` writes what is queued, then stops the thread.
    """

    def __init__(self, storage: Storage):
        self.storage = storage
        self._q: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._loop, name="auv-ppc-sqlite-writer", daemon=True)
        self._started = False

    def start(self) -> None:
        if not self._started:
            self._started = True
            self._thread.start()

    def submit(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> Future[T]:
        fut: Future[T] = Future()
        self._q.put((fn, args, kwargs, fut))
        return fut

    def _loop(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            fn, args, kwargs, fut = job
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn(*args, **kwargs))
            except BaseException as exc:  # noqa: BLE001 - handed to whoever waits
                log.error("storage write %s failed: %s", getattr(fn, "__name__", fn), exc)
                fut.set_exception(exc)

    def close(self, timeout: float = 30.0) -> None:
        if self._started:
            self._q.put(None)
            self._thread.join(timeout)


def _run_dict(row: sqlite3.Row) -> dict[str, Any]:
    d = dict(row)
    d["scenario"] = json.loads(d["scenario"])
    d["options"] = json.loads(d["options"] or "{}")
    d["metrics"] = json.loads(d["metrics"]) if d["metrics"] else None
    d["events"] = json.loads(d["events"] or "[]")
    d["group"] = d.pop("grp")
    d.pop("control_hash", None)  # a record is what a run shows: never its token's hash
    d.pop("owner", None)
    return d
