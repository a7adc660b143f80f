"""The faults of issue 12, item 7, and the lower bounds of item 4: each reproduced as it was
found, then checked fixed. The ones that need a real uvicorn (a chunked body, a client that
stops reading) are in ``test_faults_uvicorn.py``."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.app import create_app
from server.protocol import parse_client_message
from server.settings import Settings
from server.storage import SERIES_COLUMNS, DatabaseDamaged, Storage, check_database

from .conftest import DEMO, ROOT, KeepingClient, start, test_settings
from .test_ws import recv, until

pytestmark = pytest.mark.timeout(120)


def _error(ws) -> dict:
    return until(ws, lambda m: m["type"] in ("error", "_closed"))[-1]


def _probe(ws, n: int) -> None:
    """The socket is open and its reader alive: a valid control is acknowledged."""
    ws.send_json({"type": "set_gains", "gains": {"K2": 60 + n}, "id": f"probe-{n}"})
    ack = until(ws, lambda m: m["type"] in ("ack", "_closed"))[-1]
    assert ack["type"] == "ack" and ack["id"] == f"probe-{n}", ack


# --- websocket parse failures -------------------------------------------------------------------

DEEP = [
    ("[" * 1000 + "]" * 1000, "nested too deeply"),
    ('{"a":' * 1000 + "1" + "}" * 1000, "nested too deeply"),
    ('{"type": "set_gains", "gains": {"K1": ' + "[" * 5000 + "]" * 5000 + "}}", "nested too deeply"),
    ('{"type": "pause", "id": ' + "9" * 5000 + "}", "digits"),
    ('{"type": "speed", "speed": NaN}', "NaN is not JSON"),
    ('{"type": "speed", "speed": -Infinity}', "-Infinity is not JSON"),
    ('{"type": "speed", "speed": 1e999}', "speed"),
    ('"pause"', "JSON object"),
    ("{}", '"type"'),
    ('{"type": ["pause"]}', "type"),
    ('{"type": null}', "type"),
    ('{"type": "set_gains", "gains": []}', "gains"),
    ('{"type": "set_gains", "gains": {"K1": "abc"}}', "gains.K1"),
    ('{"type": "pause", "id": {"a": 1}}', "id"),
]


def test_every_websocket_parse_failure_gets_an_error_and_the_socket_stays_open(client):
    """Before: JSON nested 1000 deep raised RecursionError in the reader, which ended the
    connection with 1000 and no error."""
    run = start(client, overrides={"duration": 60}, speed=1)
    with client.websocket_connect(f"/ws/runs/{run['id']}") as ws:
        until(ws, lambda m: m["type"] == "frames")
        for n, (text, words) in enumerate(DEEP):
            ws.send_text(text)
            err = _error(ws)
            assert err["type"] == "error" and err["code"] == "invalid_message", (text[:60], err)
            assert words in json.dumps(err), (text[:60], err)
            _probe(ws, n)
        ws.send_bytes(b'{"type": "pause"}')
        err = _error(ws)
        assert err["code"] == "invalid_message" and "not binary" in err["message"], err
        _probe(ws, 99)


def test_client_errors_name_the_field_as_the_client_spelt_it():
    """Not pydantic's union labels (``speed.speed.constrained-float``): the field."""
    from server.protocol import describe_client_error

    with pytest.raises(Exception) as info:
        parse_client_message('{"type": "speed", "speed": 5e6}')
    lines = describe_client_error(info.value)
    assert lines[0].startswith("speed: must be less than or equal to 1000000"), lines
    with pytest.raises(Exception) as info:
        parse_client_message('{"type": "set_gains", "gains": {"K2": -1}}')
    assert describe_client_error(info.value)[0].startswith("gains.K2: must be greater than 0"), info.value


# --- ?v= and ids on the websocket ----------------------------------------------------------------


@pytest.mark.parametrize("v", ["abc", "", "1.5", "2", "-1", "99999999999999999999999", "１"])
def test_a_bad_protocol_version_gets_the_documented_error_and_4400(client, v):
    """Before: ``?v=abc`` failed FastAPI's int validation and the handshake was refused
    (HTTP 403), with no error message."""
    with client.websocket_connect(f"/ws/runs/nope?v={v}") as ws:
        err = recv(ws)
        assert err["type"] == "error" and err["code"] == "unsupported_protocol", err
        assert err["message"].startswith("v: this server speaks protocol 1"), err
        assert recv(ws)["code"] == 4400


def test_version_1_is_accepted_spelt_as_a_number(client):
    run = start(client, overrides={"duration": 0.5}, speed="max")
    with client.websocket_connect(f"/ws/runs/{run['id']}?v=1") as ws:
        assert recv(ws)["type"] == "hello"


def test_ids_have_a_length_limit_on_the_websocket_and_on_rest(client):
    """Before: any length was looked up (and echoed back in every message)."""
    long_id = "a" * 65
    with client.websocket_connect(f"/ws/runs/{long_id}") as ws:
        err = recv(ws)
        assert err["type"] == "error" and err["code"] == "invalid_message", err
        assert err["message"].startswith("run_id: at most 64 characters (got 65)"), err
        assert err["run_id"] == long_id[:64]
        assert recv(ws)["code"] == 4400
    with client.websocket_connect(f"/ws/runs/{'b' * 64}") as ws:  # at the limit: looked up
        assert recv(ws)["code"] == "not_found"
    for method, suffix in [("GET", ""), ("DELETE", ""), ("POST", "/pause"), ("GET", "/data.csv")]:
        r = client.request(method, f"/api/runs/{'a' * 5000}{suffix}")
        assert r.status_code == 422, (method, suffix, r.text)
        (item,) = r.json()["detail"]
        assert item["loc"] == ["path", "run_id"] and "at most 64 characters" in item["msg"], item


# --- frame_rate and record_rate -----------------------------------------------------------------


def test_frame_rate_and_record_rate_have_sane_lower_bounds(client):
    """Before: ``frame_rate`` 1e-9 was accepted and made the whole run one chunk (no pause,
    no gain change could land), and ``record_rate`` 1e-9 recorded one row."""
    r = client.post("/api/runs", json={"preset": DEMO, "frame_rate": 1e-9})
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["loc"] == ["body", "frame_rate"] and "greater than or equal to 1" in item["msg"], item
    r = client.post("/api/runs", json={"preset": DEMO, "overrides": {"record_rate": 1e-9}})
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["loc"] == ["body", "overrides", "record_rate"], item
    assert "greater than or equal to 1" in item["msg"], item
    r = client.post("/api/runs", json={"preset": DEMO, "frame_rate": 500})
    assert "1 .. 120 Hz" in r.json()["detail"][0]["msg"], r.text  # the allowed range, both ends
    with pytest.raises(ValueError, match="frame_rate"):
        Settings(frame_rate=0.5)
    run = start(client, overrides={"duration": 0.5, "record_rate": 1}, frame_rate=1, speed="max")
    assert run["progress"]["frame_rate"] == 1


# --- the database at start ----------------------------------------------------------------------


def _filled(path: Path, runs: int = 6, rows: int = 4000) -> None:
    """A database of ended runs whose series span many pages."""
    s = Storage(path)
    s.open()
    rng = np.random.default_rng(0)
    for i in range(runs):
        rid = f"run{i:02d}"
        s.insert_run(
            rid,
            created=1.0 + i,
            status="finished",
            scenario_json=json.dumps({"record_rate": 100.0, "duration": rows / 100, "name": "x"}),
            options={"speed": 1.0, "frame_rate": 30.0},
            group=None,
        )
        s.update_run(rid, end_cause="completed", reason="done", finished=2.0 + i)
        s.append_rows(rid, 0, rng.normal(size=(rows, len(SERIES_COLUMNS))), rows / 100)
    s.close()
    con = sqlite3.connect(path)  # fold the WAL into the file, as a clean stop leaves it
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()


def _overwrite_middle(path: Path, pages: int = 4) -> None:
    size = path.stat().st_size
    page = 4096
    with open(path, "r+b") as f:
        f.seek((size // 2) // page * page)
        f.write(b"\xff" * page * pages)


def _truncate(path: Path) -> None:
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 3)


def _garbage(path: Path) -> None:
    path.write_bytes(b"this is not a database\n" * 500)


@pytest.mark.parametrize("damage", [_overwrite_middle, _truncate, _garbage], ids=lambda f: f.__name__[1:])
def test_a_damaged_file_is_refused_at_open_naming_it_and_what_to_do(tmp_path, damage):
    path = tmp_path / "runs.sqlite3"
    _filled(path)
    damage(path)
    with pytest.raises(DatabaseDamaged) as info:
        Storage(path).open()
    text = str(info.value)
    assert "\n" not in text and str(path) in text and "damaged" in text, text
    assert f"mv {path} {path}.damaged" in text and "move the file aside" in text, text


def test_a_sound_file_passes_and_an_empty_one_gets_a_warning(tmp_path, caplog):
    path = tmp_path / "runs.sqlite3"
    _filled(path, runs=2, rows=200)
    assert check_database(path) is None
    empty = tmp_path / "empty" / "runs.sqlite3"
    empty.parent.mkdir()
    empty.write_bytes(b"")
    s = Storage(empty)
    with caplog.at_level("WARNING", logger="auv_ppc.storage"):
        s.open()
    s.close()
    (rec,) = [r for r in caplog.records if r.name == "auv_ppc.storage"]
    assert str(empty) in rec.getMessage() and "empty file (0 bytes)" in rec.getMessage()


def _serve(data_dir: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "auv_ppc", "serve", "--port", "0", "--data-dir", str(data_dir)],
        cwd=ROOT,
        env={**os.environ, "AUV_PPC_WORKERS": "1", "AUV_PPC_DASHBOARD": "false"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


#: ``auv-ppc serve`` in a process where SQLite may only read the run database: what a file
#: owned by another user (mode 644) gives the server user. (As root, which these tests may
#: run as, a file's mode does not stop a write, so SQLite's own read-only mode stands in.)
_READ_ONLY_SERVE = """
import sqlite3, sys
real = sqlite3.connect
def read_only(path, *args, **kwargs):
    if str(path).endswith(sys.argv[2]):
        kwargs.pop("uri", None)
        return real(f"file:{path}?mode=ro", *args, uri=True, **kwargs)
    return real(path, *args, **kwargs)
sqlite3.connect = read_only
from auv_ppc.cli import main
sys.exit(main(["serve", "--port", "0", "--data-dir", sys.argv[1]]))
"""


def _study_database(path: Path, studies: int = 40) -> None:
    """A study database of ``studies`` stored studies, made as the server makes it."""
    from server.studies.store import ServerStore
    from studies.spec import load_study
    from studies.store import StudyStore

    spec = (ROOT / "docs" / "robustness" / "specs" / "demo-circle-current.json").read_text()
    with StudyStore(path) as store:
        for seed in range(studies):  # each seed its own study
            store.create(load_study(spec.replace('"seed": 11', f'"seed": {seed + 100}')))
    ServerStore(path).open()


@pytest.mark.parametrize(
    "name, what, fill",
    [
        # before: a traceback ending in sqlite3.OperationalError from storage._migrate, exit 3
        ("runs.sqlite3", "run database", _filled),
        # before: a traceback ending in sqlite3.OperationalError ("attempt to write a readonly
        # database", as the study service marked its running studies interrupted), then
        # "Application startup failed", exit 3: only the run database was checked first
        ("studies.sqlite3", "study database", _study_database),
    ],
)
def test_serve_on_a_database_it_cannot_write_says_one_line_and_exits_non_zero(tmp_path, name, what, fill):
    data = tmp_path / "data"
    data.mkdir()
    fill(data / name)
    proc = subprocess.run(
        [sys.executable, "-c", _READ_ONLY_SERVE, str(data), name],
        cwd=ROOT,
        env={**os.environ, "AUV_PPC_WORKERS": "1", "AUV_PPC_DASHBOARD": "false"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and proc.stdout == "", proc.stderr[-2000:]
    path = data / name
    assert lines[0].startswith(f"auv-ppc: serve: the {what} {path} cannot be written"), lines
    assert "readonly" in lines[0] and "--data-dir" in lines[0], lines


def test_serve_on_a_damaged_study_database_says_one_line_and_exits_non_zero(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    _study_database(data / "studies.sqlite3")
    _overwrite_middle(data / "studies.sqlite3", pages=2)
    proc = _serve(data)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, (proc.returncode, err[-2000:])
    lines = err.strip().splitlines()
    assert len(lines) == 1 and out == "", err[-2000:]
    path = data / "studies.sqlite3"
    assert lines[0].startswith(f"auv-ppc: serve: the study database {path} is damaged"), lines
    assert "move the file aside" in lines[0] and "Traceback" not in err


def test_serve_on_a_damaged_file_says_one_line_and_exits_non_zero(tmp_path):
    """Before: a 40-line traceback naming no file, after the "open http://..." line."""
    data = tmp_path / "data"
    data.mkdir()
    _filled(data / "runs.sqlite3")
    _overwrite_middle(data / "runs.sqlite3")
    proc = _serve(data)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, (proc.returncode, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and out == "", err
    path = data / "runs.sqlite3"
    assert lines[0].startswith(f"auv-ppc: serve: the run database {path} is damaged"), lines
    assert "move the file aside" in lines[0] and "Traceback" not in err


def test_serve_on_an_empty_file_warns_then_serves(tmp_path):
    """Before: a 0-byte file started silently, with no runs."""
    data = tmp_path / "data"
    data.mkdir()
    (data / "runs.sqlite3").write_bytes(b"")
    proc = _serve(data)
    try:
        first = proc.stderr.readline()
        second = proc.stderr.readline()
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert first.startswith(f"auv-ppc: warning: the run database {data / 'runs.sqlite3'} is an empty"), first
    assert second.startswith("auv-ppc: open http://127.0.0.1:"), second


# --- damage found while serving -----------------------------------------------------------------


def test_damage_found_while_serving_is_reported_as_damage_not_try_again(tmp_path):
    """Before: a read of a page damaged mid-file (after a sound start) answered 503 "try
    again later", which no wait would mend."""
    data = tmp_path / "data"
    data.mkdir()
    path = data / "runs.sqlite3"
    _filled(path)
    settings = test_settings(data, workers=1, warmup=False)
    with KeepingClient(create_app(settings)) as client:
        assert len(client.get("/api/runs").json()["data"]) == 6  # a sound start
        _overwrite_middle(path, pages=64)
        answers = [client.get(f"/api/runs/run{i:02d}/data.csv") for i in range(6)]
        bad = [r for r in answers if r.status_code != 200]
        assert bad, [r.status_code for r in answers]
        for r in bad:
            assert r.status_code == 500 and "Retry-After" not in r.headers, (r.status_code, r.text)
            detail = r.json()["detail"]
            assert f"the run database {path} is damaged" in detail and "move the file aside" in detail
            assert "try again" not in detail
        # the stream of a damaged ended run says the same, then closes (1011); its hello
        # (from the run's record) may come first, as the replay reads the rows as it sends
        bad_ids = [f"run{i:02d}" for i, r in enumerate(answers) if r.status_code != 200]
        with client.websocket_connect(f"/ws/runs/{bad_ids[0]}") as ws:
            err = recv(ws)
            while err["type"] in ("hello", "history"):
                err = recv(ws)
            assert err["type"] == "error" and err["code"] == "storage" and "damaged" in err["message"]
            assert recv(ws)["code"] == 1011
        # and health says so from then on, instead of "ok"
        h = client.get("/api/health").json()
        assert h["status"] == "damaged" and f"the run database {path} is damaged" in h["storage_problem"], h


def test_a_passing_storage_failure_still_says_try_again(tmp_path):
    """A locked file is not a damaged one: 503 with Retry-After, as before."""
    data = tmp_path / "data"
    data.mkdir()
    _filled(data / "runs.sqlite3", runs=1, rows=100)
    settings = test_settings(data, workers=1, warmup=False)
    with KeepingClient(create_app(settings)) as client:
        service = client.app.state.service

        def locked(*a, **k):
            raise sqlite3.OperationalError("database is locked")

        service.storage.list_runs = locked
        r = client.get("/api/runs")
        assert r.status_code == 503 and r.headers["Retry-After"] == "5", r.text
        assert "try again" in r.json()["detail"]


def test_a_new_database_is_not_warned_of_as_an_empty_file(tmp_path, caplog):
    """The data directory made private created the file before its check, which then
    warned of "an empty file (0 bytes)" on every first start."""
    s = Storage(tmp_path / "new" / "runs.sqlite3")
    with caplog.at_level("WARNING", logger="auv_ppc.storage"):
        s.open()
    s.close()
    assert [r.getMessage() for r in caplog.records if r.name == "auv_ppc.storage"] == []
