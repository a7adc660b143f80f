"""Exports and replays stream from storage a range of rows at a time, and give what reading
the whole run at once gave: the same bytes, the same messages, whatever the ranges."""

from __future__ import annotations

import asyncio
import io
import json
import sqlite3
import threading

import numpy as np
import pytest

from server.app import create_app
from server.export import csv_stream, json_stream
from server.replay import read_thinned, replay_indices
from server.storage import SERIES_COLUMNS, Storage, decode_chunk
from sim_core.sampling import strided_indices, thin_rows
from sim_core.simulate import COLUMNS

from .conftest import DEMO, KeepingClient, test_settings, wait_ready, wait_status

pytestmark = pytest.mark.timeout(240)

_FMT = ["%.10g"] + ["%.7g"] * (len(COLUMNS) - 1)


# --- the non-streamed reference: the whole run read at once, as the service did before -----


def whole_series(path, run_id: str, record_rate: float) -> np.ndarray:
    """Every stored row, read straight from SQLite in one go (gaps NaN)."""
    con = sqlite3.connect(path)
    chunks = con.execute(
        "SELECT row_start, n_rows, data FROM series WHERE run_id = ? ORDER BY row_start", (run_id,)
    ).fetchall()
    con.close()
    n = max((a + k for a, k, _ in chunks), default=0)
    out = np.full((n, len(COLUMNS)), np.nan)
    out[:, 0] = np.arange(n) / record_rate
    for a, k, data in chunks:
        out[a : a + k, 1:] = decode_chunk(data, k)
    return out


def reference_csv(rows: np.ndarray) -> str:
    buf = io.StringIO()
    buf.write(",".join(COLUMNS) + "\n")
    np.savetxt(buf, rows, delimiter=",", fmt=_FMT)
    return buf.getvalue()


def reference_json(run_id: str, record_rate, rows: np.ndarray) -> str:
    head = {"run_id": run_id, "columns": list(COLUMNS), "rows": len(rows), "record_rate": record_rate}
    parts = [json.dumps(head)[:-1] + ', "data": {']
    for j, name in enumerate(COLUMNS):
        col = rows[:, j]
        text = ",".join("null" if not np.isfinite(v) else _FMT[j] % v for v in col.tolist())
        parts.append(("" if j == 0 else ", ") + f'"{name}": [{text}]')
    return "".join(parts) + "}}"


# --- storage ranges, against the whole series -------------------------------------------------


@pytest.fixture
def stored(tmp_path):
    """A run stored in chunks of uneven sizes, with a gap (rows 1200..1299 never stored)."""
    s = Storage(tmp_path / "runs.sqlite3")
    s.open()
    s.insert_run("r", created=1.0, status="finished", scenario_json="{}", options={}, group=None)
    rng = np.random.default_rng(1)
    full = rng.normal(size=(2500, len(SERIES_COLUMNS))) * 50
    full[7, 3] = np.nan  # a non-finite value, as a diverging run records
    full[8, 4] = np.inf
    for a, b in ((0, 137), (137, 1000), (1000, 1003), (1003, 1200), (1300, 2500)):
        assert s.append_rows("r", a, full[a:b], b / 100)
    yield s
    s.close()


@pytest.mark.parametrize(("start", "stop"), [(0, 2500), (0, 1), (136, 138), (1190, 1310), (2400, 2600)])
def test_a_range_of_rows_or_of_one_column_is_that_slice_of_the_whole_series(stored, start, stop):
    whole = whole_series(stored.path, "r", 100.0)
    assert stored.series_length("r") == len(whole) == 2500
    want = np.full((stop - start, len(COLUMNS)), np.nan)
    want[:, 0] = np.arange(start, stop) / 100.0
    want[: max(0, min(stop, 2500) - start)] = whole[start:stop]
    got = stored.read_rows("r", 100.0, start, stop)
    np.testing.assert_array_equal(got, want)  # NaN where NaN: gaps and past the end too
    for j in (0, 1, 5, len(COLUMNS) - 1):
        np.testing.assert_array_equal(stored.read_column("r", j, 100.0, start, stop), want[:, j])


@pytest.mark.parametrize("chunk_rows", [1, 7, 700, 2500, 10_000])
def test_streamed_csv_and_json_are_byte_for_byte_the_whole_run_formatted_at_once(stored, chunk_rows):
    whole = whole_series(stored.path, "r", 100.0)

    async def collect(pieces):
        return b"".join([p async for p in pieces]).decode()

    csv_text = asyncio.run(
        collect(csv_stream(lambda a, b: stored.read_rows("r", 100.0, a, b), len(whole), chunk_rows))
    )
    assert csv_text == reference_csv(whole)
    json_text = asyncio.run(
        collect(
            json_stream(
                "r", 100.0, lambda j, a, b: stored.read_column("r", j, 100.0, a, b), len(whole), chunk_rows
            )
        )
    )
    assert json_text == reference_json("r", 100.0, whole)
    doc = json.loads(json_text)
    assert doc["rows"] == 2500 and doc["data"]["u"][1200] is None  # the gap


def test_a_thinned_read_is_the_whole_series_thinned(stored):
    whole = whole_series(stored.path, "r", 100.0)
    for keep, chunk in ((50, 64), (999, 1000), (5000, 300)):
        np.testing.assert_array_equal(read_thinned(stored, "r", 100.0, keep, chunk), thin_rows(whole, keep))


def test_replay_rows_are_the_decimated_then_thinned_rows():
    # the rows the whole-run replay sent: rows[strided], then thin_rows of those
    for n, stride, keep in ((10, 1.0, 3000), (3001, 100 / 30, 500), (360_001, 100 / 30, 3000)):
        want = thin_rows(strided_indices(n, stride), keep)
        np.testing.assert_array_equal(replay_indices(n, 100.0, 100.0 / stride, keep), want)


# --- through the service: REST exports and a websocket replay -------------------------------


@pytest.fixture(scope="module")
def stream_client(tmp_path_factory):
    # ranges of 700 rows: never the worker's chunk boundaries (0.5 s of wall time, <= 8192 rows)
    settings = test_settings(
        tmp_path_factory.mktemp("stream-data"), workers=1, read_chunk_rows=700, history_message_rows=64
    )
    with KeepingClient(create_app(settings)) as client:
        wait_ready(client)
        yield client


def test_the_rest_exports_of_a_run_are_the_whole_run_formatted_at_once(stream_client):
    c = stream_client
    r = c.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 40}, "speed": "max"})
    run = wait_status(c, r.json()["id"], "finished", 120)
    assert run["progress"]["rows"] == 4001
    path = c.app.state.service.storage.path
    whole = whole_series(path, run["id"], 100.0)
    got = c.get(f"/api/runs/{run['id']}/data.csv")
    assert got.status_code == 200 and got.headers["content-type"].startswith("text/csv")
    meta = b"".join(line for line in got.content.splitlines(keepends=True) if line.startswith(b"#"))
    assert meta.startswith(b"# scenario: ")  # the commented metadata, then the table
    assert got.content == meta + reference_csv(whole).encode()
    got = c.get(f"/api/runs/{run['id']}/data.json")
    assert got.content == reference_json(run["id"], run["scenario"]["record_rate"], whole).encode()


def test_an_ended_run_is_told_only_once_its_rows_are_stored(stream_client, monkeypatch):
    # CI saw "finished" with 0 rows: the worker's end reached the loop before the writer had
    # stored its one chunk. Here the writer is held until the end has been handled.
    c = stream_client
    lifecycle = c.app.state.service.lifecycle
    storage = c.app.state.service.storage
    gate, end_seen = threading.Event(), threading.Event()
    append, on_end = storage.append_rows, lifecycle._on_end

    def held_append(*args, **kwargs):
        assert gate.wait(60), "the test never opened the writer"
        return append(*args, **kwargs)

    def seen_end(slot, msg):
        on_end(slot, msg)
        end_seen.set()

    monkeypatch.setattr(storage, "append_rows", held_append)
    monkeypatch.setattr(lifecycle, "_on_end", seen_end)
    r = c.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 2}, "speed": "max"})
    try:
        assert end_seen.wait(120), "the worker never ended the run"
        held = c.get(f"/api/runs/{r.json()['id']}").json()
        assert held["status"] == "running" and held["progress"]["rows"] == 0
    finally:
        gate.set()
    run = wait_status(c, r.json()["id"], "finished", 60)
    assert run["progress"]["rows"] == 201


def test_a_replay_sends_the_rows_and_messages_the_whole_run_would_have_given(stream_client):
    c = stream_client
    r = c.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 40}, "speed": "max"})
    run = wait_status(c, r.json()["id"], "finished", 120)
    whole = whole_series(c.app.state.service.storage.path, run["id"], 100.0)
    want = thin_rows(whole[strided_indices(len(whole), 100.0 / 30.0)], 3000)
    with c.websocket_connect(f"/ws/runs/{run['id']}") as ws:
        msgs = []
        while True:
            m = ws.receive_json()
            msgs.append(m)
            if m["type"] == "status" and m["final"]:
                break
    assert msgs[0]["type"] == "hello"
    frames = [m for m in msgs if m["type"] == "frames"]
    # messages of history_message_rows (64) rows, the last one shorter
    assert [m["rows"] for m in frames] == [64] * (len(want) // 64) + (
        [len(want) % 64] if len(want) % 64 else []
    )
    assert all(m["history"] for m in frames)
    for j, name in enumerate(COLUMNS):
        got = np.array([v for m in frames for v in m["data"][name]], dtype=float)
        np.testing.assert_array_equal(got, want[:, j].astype(np.float64), err_msg=name)
    assert msgs[-1]["status"] == "finished" and msgs[-1]["end_cause"] == "completed"
