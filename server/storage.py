"""Runs and their recorded series in SQLite (standard library ``sqlite3``, WAL mode).

One file, ``<data_dir>/runs.sqlite3``:

``runs``    id, created, started, finished (unix s), status, reason, scenario (JSON), options
            (JSON: speed, frame_rate), grp (compare group), metrics (JSON), events (JSON
            list: the event log), t_end (s), rows (stored rows)
``series``  the recorded rows of a run in chunks: (run_id, row_start, n_rows, data), where
            data is little-endian float32, column-major, the columns of ``COLUMNS`` without
            ``t`` (t is exact: row / record_rate).

Thread-safe: each thread gets its own connection (WAL lets readers and one writer at a
time work side by side; ``busy_timeout`` makes writers wait instead of failing).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from sim_core.simulate import COLUMNS

SCHEMA_VERSION = 1
SERIES_COLUMNS = COLUMNS[1:]  # t is not stored
LIVE = ("queued", "running", "paused")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id        TEXT PRIMARY KEY,
    created   REAL NOT NULL,
    started   REAL,
    finished  REAL,
    status    TEXT NOT NULL,
    reason    TEXT,
    scenario  TEXT NOT NULL,
    options   TEXT NOT NULL DEFAULT '{}',
    grp       TEXT,
    metrics   TEXT,
    events    TEXT NOT NULL DEFAULT '[]',
    t_end     REAL NOT NULL DEFAULT 0,
    rows      INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS runs_by_created ON runs (created DESC);
CREATE TABLE IF NOT EXISTS series (
    run_id    TEXT NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    row_start INTEGER NOT NULL,
    n_rows    INTEGER NOT NULL,
    data      BLOB NOT NULL,
    PRIMARY KEY (run_id, row_start)
);
"""


def encode_chunk(rows: np.ndarray) -> bytes:
    """(n, len(SERIES_COLUMNS)) -> float32 little-endian, column-major."""
    return np.ascontiguousarray(rows.T, dtype="<f4").tobytes()


def decode_chunk(blob: bytes, n_rows: int) -> np.ndarray:
    return np.frombuffer(blob, dtype="<f4").reshape(len(SERIES_COLUMNS), n_rows).T


class Storage:
    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self._closed = False

    # --- connections ------------------------------------------------------------------

    def open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        con = self._con()
        mode = con.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode.lower() != "wal":  # pragma: no cover - e.g. a file system without mmap
            raise RuntimeError(f"SQLite refused WAL mode for {self.path} (got {mode})")
        with con:
            con.executescript(_SCHEMA)
            con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    def _con(self) -> sqlite3.Connection:
        con = getattr(self._local, "con", None)
        if con is None:
            if self._closed:
                raise RuntimeError("storage is closed")
            con = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False,
                                  isolation_level=None)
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

    def insert_run(self, run_id: str, *, created: float, status: str, scenario_json: str,
                   options: dict, group: str | None) -> None:
        con = self._con()
        with con:
            con.execute("BEGIN IMMEDIATE")
            con.execute(
                "INSERT INTO runs (id, created, status, scenario, options, grp) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (run_id, created, status, scenario_json, json.dumps(options), group))

    def update_run(self, run_id: str, **fields: Any) -> None:
        """Set columns; dict/list values are stored as JSON."""
        if not fields:
            return
        cols, vals = [], []
        for k, v in fields.items():
            if k not in ("started", "finished", "status", "reason", "metrics", "events", "t_end"):
                raise ValueError(f"not an updatable column: {k}")
            cols.append(f"{k} = ?")
            vals.append(json.dumps(v) if isinstance(v, (dict, list)) else v)
        con = self._con()
        with con:
            con.execute("BEGIN IMMEDIATE")
            con.execute(f"UPDATE runs SET {', '.join(cols)} WHERE id = ?", (*vals, run_id))

    def get_run(self, run_id: str) -> dict | None:
        row = self._con().execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return _run_dict(row) if row else None

    def list_runs(self, offset: int, limit: int) -> tuple[list[dict], int]:
        con = self._con()
        rows = con.execute("SELECT * FROM runs ORDER BY created DESC, rowid DESC LIMIT ? OFFSET ?",
                           (limit, offset)).fetchall()
        count = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
        return [_run_dict(r) for r in rows], count

    def delete_run(self, run_id: str) -> bool:
        con = self._con()
        with con:
            con.execute("BEGIN IMMEDIATE")
            cur = con.execute("DELETE FROM runs WHERE id = ?", (run_id,))
        return cur.rowcount > 0

    def mark_interrupted(self, reason: str) -> list[str]:
        """Runs left live by a server that stopped: ``interrupted``, data kept."""
        con = self._con()
        now = time.time()
        with con:
            con.execute("BEGIN IMMEDIATE")
            ids = [r[0] for r in con.execute(
                f"SELECT id FROM runs WHERE status IN ({','.join('?' * len(LIVE))})", LIVE)]
            con.executemany("UPDATE runs SET status = 'interrupted', reason = ?, finished = ? "
                            "WHERE id = ?", [(reason, now, i) for i in ids])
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
                con.execute("INSERT OR REPLACE INTO series (run_id, row_start, n_rows, data) "
                            "VALUES (?, ?, ?, ?)", (run_id, row_start, n, encode_chunk(rows)))
                con.execute("UPDATE runs SET rows = MAX(rows, ?), t_end = MAX(t_end, ?) "
                            "WHERE id = ?", (row_start + n, t_end, run_id))
        except sqlite3.IntegrityError:  # the run was deleted meanwhile
            return False
        return True

    def read_series(self, run_id: str, record_rate: float, rows_hint: int | None = None
                    ) -> np.ndarray:
        """All stored rows as (n, len(COLUMNS)) float64, t exact; gaps (if any) are NaN."""
        chunks = self._con().execute(
            "SELECT row_start, n_rows, data FROM series WHERE run_id = ? ORDER BY row_start",
            (run_id,)).fetchall()
        n = max((c["row_start"] + c["n_rows"] for c in chunks), default=0)
        out = np.full((n, len(COLUMNS)), np.nan)
        out[:, 0] = np.arange(n) / record_rate
        for c in chunks:
            a = c["row_start"]
            out[a:a + c["n_rows"], 1:] = decode_chunk(c["data"], c["n_rows"])
        return out


def _run_dict(row: sqlite3.Row) -> dict:
    d = dict(row)
    d["scenario"] = json.loads(d["scenario"])
    d["options"] = json.loads(d["options"] or "{}")
    d["metrics"] = json.loads(d["metrics"]) if d["metrics"] else None
    d["events"] = json.loads(d["events"] or "[]")
    d["group"] = d.pop("grp")
    return d
