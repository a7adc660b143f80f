"""The hostile corpus (``hostile_inputs``) against a real server: ``python -m auv_ppc
serve``, uvicorn on an ephemeral port, real HTTP and websocket clients.

For every input: no 5xx; every 4xx body and every websocket ``error`` names the field or
the thing it refuses; after each bad websocket message the socket is still open and its
reader still serves (a valid control is acknowledged); a refused handshake gets its error
and the documented close code. The server's log has no traceback of ours at the end.
"""

from __future__ import annotations

import asyncio
import io
import json
import stat

import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from sim_core.simulate import COLUMNS

from . import hostile_inputs as corpus
from .conftest import DEMO, ServerProcess, wait_status

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

REST = corpus.rest_corpus()
WS_MESSAGES = corpus.ws_message_corpus()
WS_HANDSHAKES = corpus.ws_handshake_corpus()


def test_the_corpus_is_large_and_its_cases_distinct():
    cases = [c.case for c in REST] + [c.case for c in WS_MESSAGES] + [c.case for c in WS_HANDSHAKES]
    assert len(cases) >= 300 and len(set(cases)) == len(cases)
    assert len(REST) >= 150 and len(WS_MESSAGES) + len(WS_HANDSHAKES) >= 100


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hostile")
    s = ServerProcess(tmp / "data", tmp / "server.log", workers=1, dashboard="false", log_level="warning")
    s.data_dir = tmp / "data"
    s.wait_ready()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def live_run(server):
    """A run that stays live (and running) through the whole corpus."""
    r = server.http.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 3600}, "speed": 1})
    assert r.status_code == 201, r.text
    yield r.json()["id"]
    server.http.delete(f"/api/runs/{r.json()['id']}")


def _send(http: httpx.Client, case: corpus.Rest, run_id: str) -> httpx.Response:
    path = case.path.replace("{run}", run_id)
    kwargs: dict = {"headers": case.headers, "params": case.params}
    if case.json is not corpus._UNSET:
        kwargs["json"] = case.json
    elif case.content is not None:
        body = case.content
        kwargs["content"] = (
            (body[i : i + 65536] for i in range(0, len(body), 65536)) if case.chunked else body
        )
    return http.request(case.method, path, **kwargs)


def _names_one(text: str, names: tuple[str, ...]) -> bool:
    return any(n in text for n in names)


def test_rest_inputs_get_4xx_naming_the_field(server, live_run):
    failures = []
    for case in REST:
        try:
            r = _send(server.http, case, live_run)
        except httpx.HTTPError as exc:  # a reset without an answer is a failure too
            failures.append((case.case, f"no answer: {exc!r}"))
            continue
        text = r.text
        if not 400 <= r.status_code < 500:
            failures.append((case.case, r.status_code, text[:200]))
            continue
        try:
            body = r.json()
        except ValueError:
            failures.append((case.case, r.status_code, "not JSON", text[:200]))
            continue
        detail = body.get("detail") if isinstance(body, dict) else None
        if r.status_code == 422:
            ok = isinstance(detail, list) and detail and all(d.get("loc") and d.get("msg") for d in detail)
        else:
            ok = isinstance(detail, str) and detail
        if not ok or not _names_one(json.dumps(body, ensure_ascii=False), case.names):
            failures.append((case.case, r.status_code, case.names, text[:300]))
    assert not failures, "\n".join(map(repr, failures))
    assert server.http.get(f"/api/runs/{live_run}").json()["status"] == "running"


async def _error_then_ack(ws, probe: int) -> tuple[dict, dict]:
    """The next ``error``, then the ack of a valid control sent after it."""
    while True:
        m = json.loads(await ws.recv())
        if m["type"] == "error":
            break
    await ws.send(json.dumps({"type": "set_gains", "gains": {"K2": 60 + probe % 50}, "id": f"probe-{probe}"}))
    while True:
        a = json.loads(await ws.recv())
        if a["type"] in ("ack", "error"):
            return m, a


def test_websocket_messages_get_an_error_naming_the_problem_and_the_socket_stays_open(server, live_run):
    async def main() -> list:
        failures = []
        url = server.ws_url(f"/ws/runs/{live_run}")  # with its token: the probes are acknowledged
        async with connect(url, max_size=2**24, compression=None) as ws:
            for n, case in enumerate(WS_MESSAGES):
                await ws.send(case.text if case.text is not None else case.data)
                try:
                    async with asyncio.timeout(15):
                        err, ack = await _error_then_ack(ws, n)
                except (ConnectionClosed, TimeoutError) as exc:
                    failures.append((case.case, f"socket lost: {exc!r}"))
                    return failures
                said = json.dumps(err, ensure_ascii=False)
                if not _names_one(said, case.names):
                    failures.append((case.case, case.names, said[:300]))
                if ack.get("type") != "ack" or ack.get("id") != f"probe-{n}":
                    failures.append((case.case, "no ack after it", ack))
        return failures

    failures = asyncio.run(main())
    assert not failures, "\n".join(map(repr, failures))


def test_refused_handshakes_get_the_documented_error_and_close_code(server, live_run):
    async def one(case: corpus.WsHandshake):
        url = server.ws_base + case.path.replace("{run}", live_run)
        try:
            async with connect(url, compression=None, open_timeout=10) as ws:
                async with asyncio.timeout(10):
                    err = json.loads(await ws.recv())
                    await ws.wait_closed()
                return err, ws.close_code
        except Exception as exc:  # a refused handshake (HTTP 4xx/5xx) or a lost socket
            return {"refused": repr(exc)}, None

    async def main() -> list:
        failures = []
        for case in WS_HANDSHAKES:
            err, code = await one(case)
            said = json.dumps(err, ensure_ascii=False)
            if err.get("type") != "error" or code != case.close_code or not _names_one(said, case.names):
                failures.append((case.case, code, said[:300]))
        return failures

    failures = asyncio.run(main())
    assert not failures, "\n".join(map(repr, failures))


# --- generated on top of the fixed list ----------------------------------------------------------

_json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    body=st.dictionaries(
        st.sampled_from(
            ["preset", "overrides", "speed", "frame_rate", "paused", "scenario", "duration", "x"]
        ),
        _json_values,
        max_size=4,
    )
)
def test_generated_run_bodies_never_get_a_5xx(server, body):
    """Whatever the body, the answer is a 201 or a 4xx that says where the problem is."""
    r = server.http.post("/api/runs", json=body)
    if r.status_code == 201:  # a generated body may be valid: cancel the run it started
        server.http.delete(f"/api/runs/{r.json()['id']}")
        return
    assert 400 <= r.status_code < 500, (r.status_code, r.text)
    detail = r.json()["detail"]
    if r.status_code == 422:
        assert all(d["loc"] and d["msg"] for d in detail), detail
    else:
        assert isinstance(detail, str) and detail


#: bodies that are not JSON a parser can read: a 422 that says where, or why (FastAPI's own
#: answer was a 400 "There was an error parsing the body" for the last three)
UNREADABLE = {
    b'{"preset": "demo-sinusoid",}': "line 1, column 28",
    b'{"preset":\n  "demo-sinusoid"\n  "speed": 2}': "line 3, column 3",
    b"[" * 1000 + b"]" * 1000: "nested too deeply",
    b'{"preset": "demo-sinusoid", "speed": ' + b"9" * 5000 + b"}": "digits",
    b'{"preset": "\xff\xfe"}': "not valid UTF-8 (byte 12",
}


@pytest.mark.parametrize("body", list(UNREADABLE), ids=lambda b: repr(b[:24]))
def test_a_body_that_cannot_be_read_gets_a_422_with_where_or_why(server, body):
    r = server.http.post("/api/runs", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["loc"][0] == "body" and UNREADABLE[body] in item["msg"], item


def test_a_key_that_cannot_be_encoded_gets_a_422_naming_it(server):
    """A lone surrogate is valid JSON text but not UTF-8: the 422 naming it was a 500."""
    body = b'{"preset": "demo-sinusoid", "overrides": {"\\ud800": 1}}'
    r = server.http.post("/api/runs", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["loc"] == ["body", "overrides", "\\ud800"], item


#: values a lax parser would coerce: a request's booleans and numbers are JSON's own
COERCED = [
    ("/api/runs", {"preset": DEMO, "paused": "yes"}, "paused"),
    ("/api/runs", {"preset": DEMO, "paused": 1}, "paused"),
    ("/api/runs", {"preset": DEMO, "speed": True}, "speed"),
    ("/api/runs", {"preset": DEMO, "speed": "2"}, "speed"),
    ("/api/runs", {"preset": DEMO, "frame_rate": "30"}, "frame_rate"),
    ("/api/studies", {"base": {"preset": DEMO}, "samples": "10"}, "samples"),
    ("/api/studies", {"base": {"preset": DEMO}, "seed": "3"}, "seed"),
    (
        "/api/tunes",
        {
            "scenarios": [{"preset": DEMO}],
            "params": {"controller.gains.K2": {"low": 1, "high": 2}},
            "trials": "5",
        },
        "trials",
    ),
]


@pytest.mark.parametrize(("path", "body", "field"), COERCED, ids=[f"{c[0]}:{c[2]}" for c in COERCED])
def test_strings_and_booleans_are_not_taken_for_numbers(server, path, body, field):
    r = server.http.post(path, json=body)
    assert r.status_code == 422, r.text
    assert any(field in d["loc"] for d in r.json()["detail"]), r.text


def test_a_control_body_is_strict_too(server, live_run):
    r = server.http.post(f"/api/runs/{live_run}/speed", json={"speed": True})
    assert r.status_code == 422 and "speed" in r.text, r.text
    r = server.http.post(f"/api/runs/{live_run}/gains", json={"K2": "500"})
    assert r.status_code == 422 and "K2" in r.text, r.text


def test_a_run_name_cannot_write_rows_or_formulas_into_its_csv(server):
    """Issue 25 item 10: the name was written raw after ``# scenario:``, so every export of
    the run carried the fake rows and the formula."""
    name = 'evil\nt,x,y\n0,=HYPERLINK("http://attacker.invalid"),1'
    body = {"preset": DEMO, "overrides": {"name": name, "duration": 0.2}, "speed": "max"}
    r = server.http.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    wait_status(server.http, run_id, "finished")
    text = server.http.get(f"/api/runs/{run_id}/data.csv").text
    lines = text.splitlines()
    header = lines.index(",".join(COLUMNS))
    assert all(line.startswith("# ") for line in lines[:header]), lines[:header]
    assert lines[0] == '# scenario: evil\\nt,x,y\\n0,\'=HYPERLINK("http://attacker.invalid"),1', lines[0]
    rows = np.loadtxt(io.StringIO(text), delimiter=",", comments="#", skiprows=header + 1)
    assert rows.shape == (21, len(COLUMNS))  # 0.2 s at 100 Hz, both ends: only the run's rows
    server.http.delete(f"/api/runs/{run_id}")


def test_the_data_directory_and_its_databases_are_the_server_users_alone(server, live_run):
    """Issue 25 item 13: the data directory was created 755 and the databases 644, readable
    by every local user (runs, studies and the hashes of control tokens)."""
    r = server.http.post(
        "/api/studies", json={"base": {"preset": DEMO, "set": {"duration": 0.2}}, "samples": 1}
    )
    assert r.status_code in (201, 202), r.text
    data = server.data_dir
    assert stat.S_IMODE(data.stat().st_mode) == 0o700
    files = sorted(p for p in data.iterdir() if p.is_file())
    names = {p.name for p in files}
    assert {"runs.sqlite3", "runs.sqlite3-wal", "studies.sqlite3"} <= names, names
    modes = {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in files}
    assert all(m == "0o600" for m in modes.values()), modes


def test_the_server_logged_no_traceback_of_its_own(server, live_run):
    """Run last in this module: nothing above made the app raise."""
    log = server.log()
    assert "Exception in ASGI application" not in log and "unhandled error" not in log, log[-4000:]
