"""Per-client quotas (runs live, creation rate), the pause timeout, the export and replay caps.

Each client is told apart by :func:`server.quotas.client_key`: a token the server knows,
else its address. The app tests use their own apps with small limits; they are open
(loopback) servers, where a client is its address, so their requests say where they come
from (:class:`PeerFromHeader`); the real servers' clients leave from other loopback
addresses (:func:`http_from`).
"""

from __future__ import annotations

import asyncio
from datetime import datetime

import httpx
import pytest
from starlette.requests import Request

from server.app import create_app
from server.exceptions import LimitExceeded
from server.quotas import CreationRate, Slots, client_key
from server.security import Guard
from server.settings import Settings

from .conftest import (
    DEMO,
    KeepingClient,
    PeerFromHeader,
    from_peer,
    http_from,
    test_settings,
    wait_for,
    wait_ready,
    wait_status,
)

pytestmark = pytest.mark.timeout(240)


def _conn(headers: dict[str, str], peer: tuple[str, int] | None = ("10.1.2.3", 5555)) -> Request:
    raw = [(k.lower().encode(), v.encode()) for k, v in headers.items()]
    return Request({"type": "http", "method": "GET", "path": "/", "headers": raw, "client": peer})


def _as(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _key(
    settings: Settings, headers: dict[str, str], peer: tuple[str, int] | None = ("10.1.2.3", 5555)
) -> str:
    """The client key of a request that went through the server's Guard (which decides
    which tokens it knows)."""
    seen: list[str] = []

    async def app(scope, receive, send):
        seen.append(client_key(Request(scope)))
        await send({"type": "http.response.start", "status": 204, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    async def receive():
        return {"type": "http.request", "body": b""}

    async def send(message):
        pass

    raw = [(b"host", b"127.0.0.1")] + [(k.lower().encode(), v.encode()) for k, v in headers.items()]
    scope = {
        "type": "http",
        "method": "GET",
        "path": "/api/runs",
        "headers": raw,
        "client": peer,
        "query_string": b"",
        "server": ("127.0.0.1", 8000),
    }
    asyncio.run(Guard(app, settings)(scope, receive, send))
    assert len(seen) == 1, "the Guard refused the request"
    return seen[0]


# --- units ---------------------------------------------------------------------------------


def test_the_client_key_is_a_known_tokens_hash_else_the_peer_address():
    shared = Settings(token="server-secret-a", admin_token="admin-secret-b")
    a, a2, b = (_key(shared, _as(t)) for t in ("server-secret-a", "server-secret-a", "admin-secret-b"))
    assert a == a2 != b
    assert a.startswith("token:") and "secret" not in a  # the token itself is never kept
    # the same token from another address is the same client
    assert _key(shared, _as("server-secret-a"), ("10.9.9.9", 1)) == a
    opened = Settings()  # loopback, open: no token of its own
    assert _key(opened, {}) == "addr:10.1.2.3"
    assert _key(opened, {"Authorization": "Basic eDp5"}) == "addr:10.1.2.3"  # not a bearer
    assert _key(opened, {"Authorization": "Bearer "}) == "addr:10.1.2.3"  # an empty token
    assert _key(opened, {}, peer=None) == "addr:unknown"
    assert client_key(_conn(_as("server-secret-a"))) == "addr:10.1.2.3"  # not through the Guard: no one


def test_on_an_open_server_a_token_it_did_not_issue_names_no_client():
    """Issue 25 item 3: a fresh random bearer on each POST made each one a new client (18
    runs accepted, stopped only by max_queued_runs). Now the address counts."""
    opened = Settings()
    keys = {_key(opened, _as(f"made-up-{i}")) for i in range(18)}
    assert keys == {"addr:10.1.2.3"}
    assert _key(opened, _as("made-up"), ("10.9.9.9", 1)) == "addr:10.9.9.9"


def test_the_creation_rate_is_a_token_bucket_per_client():
    now = [0.0]
    rate = CreationRate(per_minute=6, burst=3, clock=lambda: now[0])  # one every 10 s
    for _ in range(3):
        rate.check("a", 1)
        rate.take("a", 1)
    with pytest.raises(LimitExceeded) as exc:
        rate.check("a", 1)
    assert exc.value.limit == "max_creations_per_minute"
    assert exc.value.retry_after == pytest.approx(10.0)
    rate.check("b", 3)  # another client has its own bucket
    now[0] = 10.0
    rate.check("a", 1)  # refilled by one
    with pytest.raises(LimitExceeded) as exc:
        rate.check("a", 2)  # a group of two needs one more
    assert exc.value.retry_after == pytest.approx(10.0)
    now[0] = 1000.0
    assert rate.level("a") == 3.0  # never more than the burst
    with pytest.raises(LimitExceeded, match="creation_burst"):
        rate.check("a", 4)


def test_slots_refuse_beyond_their_limit_and_release_once():
    slots = Slots(2, "max_concurrent_exports", "exports")
    r1, r2 = slots.acquire(), slots.acquire()
    with pytest.raises(LimitExceeded) as exc:
        slots.acquire()
    assert exc.value.limit == "max_concurrent_exports" and exc.value.retry_after
    r1()
    r1()  # twice: still one slot given back
    assert slots.held == 1
    slots.acquire()
    with pytest.raises(LimitExceeded):
        slots.acquire()
    r2()
    assert slots.held == 1


# --- a real app with small limits ----------------------------------------------------------


@pytest.fixture(scope="module")
def quota_client(tmp_path_factory):
    settings = test_settings(
        tmp_path_factory.mktemp("quota-data"),
        workers=1,
        max_queued_runs=20,
        max_runs_per_client=2,
        creation_burst=3,
        max_creations_per_minute=1,
        max_concurrent_exports=1,
        max_clients_per_run=2,
        ws_queue_messages=2,
        history_message_rows=10,
    )
    with KeepingClient(PeerFromHeader(create_app(settings))) as client:
        wait_ready(client)
        yield client


def _post(client, peer: str | None, path: str = "/api/runs", **body):
    """POST from the address ``peer`` (the TestClient's own without one)."""
    body.setdefault("preset", DEMO)
    return client.post(path, json=body, headers=from_peer(peer) if peer else {})


def _refused(r, limit: str) -> dict:
    assert r.status_code == 429, r.text
    assert int(r.headers["Retry-After"]) >= 1
    body = r.json()
    assert body["limit"] == limit and limit in body["detail"], body
    return body


def test_a_client_may_have_its_most_runs_live_and_others_are_unaffected(quota_client):
    c = quota_client
    first = _post(c, "cap-a", paused=True, overrides={"duration": 200})
    second = _post(c, "cap-a", paused=True, overrides={"duration": 200})
    assert first.status_code == second.status_code == 201
    body = _refused(_post(c, "cap-a", paused=True), "max_runs_per_client")
    assert "2" in body["detail"]
    # another client (another address) is unaffected
    other = _post(c, "cap-b", paused=True, overrides={"duration": 200})
    assert other.status_code == 201, other.text
    # a compare pair counts as its two members: cap-b has room for one more run, not two
    _refused(_post(c, "cap-b", path="/api/compare", paused=True), "max_runs_per_client")
    # a run that ends frees its place
    assert c.delete(f"/api/runs/{first.json()['id']}").status_code == 200
    again = _post(c, "cap-a", paused=True, overrides={"duration": 200})
    assert again.status_code == 201, again.text
    for r in (second, other, again):
        c.delete(f"/api/runs/{r.json()['id']}")


def test_a_client_past_its_limits_is_refused_before_its_scenario_is_built(quota_client, monkeypatch):
    """A burst of creations from one client is mostly 429s: each must cost a lookup, not the
    preset's reading and validation (about a third of a refused POST's server CPU before)."""
    import server.api.runs as runs_api

    c = quota_client
    held = [_post(c, "cap-c", paused=True, overrides={"duration": 200}) for _ in range(2)]
    assert all(r.status_code == 201 for r in held), [r.text for r in held]
    built: list[str] = []
    real = runs_api.load_preset

    def spy(name: str):
        built.append(name)
        return real(name)

    monkeypatch.setattr(runs_api, "load_preset", spy)
    _refused(_post(c, "cap-c", paused=True), "max_runs_per_client")
    _refused(_post(c, "cap-c", path="/api/compare", paused=True), "max_runs_per_client")
    assert built == []
    other = _post(c, "cap-d", paused=True)  # a client within its limits is still served
    assert other.status_code == 201, other.text
    assert built == [DEMO]
    for r in (*held, other):
        c.delete(f"/api/runs/{r.json()['id']}")


def test_a_client_that_starts_runs_too_fast_is_told_when_to_try_again(quota_client):
    c = quota_client
    for _ in range(3):  # the burst
        r = _post(c, "fast", paused=True)
        assert r.status_code == 201, r.text
        c.delete(f"/api/runs/{r.json()['id']}")  # never more than one live: not the run cap
    body = _refused(_post(c, "fast", paused=True), "max_creations_per_minute")
    r = _post(c, "fast", paused=True)
    assert r.status_code == 429
    # at 1 a minute, the next token is about a minute away
    assert 30 <= int(r.headers["Retry-After"]) <= 60, r.headers
    assert body["detail"].startswith("address fast has started runs faster")
    # another client is unaffected
    r = _post(c, "slow", paused=True)
    assert r.status_code == 201, r.text
    c.delete(f"/api/runs/{r.json()['id']}")


def _finished_run(c, token: str, duration: float = 30.0) -> dict:
    r = _post(c, token, overrides={"duration": duration}, speed="max")
    assert r.status_code == 201, r.text
    return wait_status(c, r.json()["id"], "finished", 120)


def test_concurrent_exports_are_capped_and_a_finished_one_gives_its_slot_back(quota_client):
    c = quota_client
    run = _finished_run(c, "export")
    service = c.app.state.service
    held = c.portal.call(service.export, run["id"], "csv")  # one export open, not read
    try:
        for fmt in ("csv", "json"):
            _refused(c.get(f"/api/runs/{run['id']}/data.{fmt}"), "max_concurrent_exports")
    finally:
        c.portal.call(held.close)
    for fmt in ("csv", "json", "csv"):  # each streamed to its end gives the slot back
        r = c.get(f"/api/runs/{run['id']}/data.{fmt}")
        assert r.status_code == 200, r.text
    assert service.export_slots.held == 0
    assert c.get("/api/runs/nope/data.csv").status_code == 404
    assert service.export_slots.held == 0


def test_replays_of_an_ended_run_count_toward_its_client_cap(quota_client):
    c = quota_client
    run = _finished_run(c, "replay")
    service = c.app.state.service

    async def open_replay():
        return await service.subscribe(run["id"])

    # two replays that nobody reads: each waits for its client (a queue of 2 messages, far
    # fewer than the run's history in messages of 10 rows), holding its place
    subs = [c.portal.call(open_replay) for _ in range(2)]
    assert service.broker.clients(run["id"]) == 2
    with pytest.raises(LimitExceeded, match="max_clients_per_run"):
        c.portal.call(open_replay)
    with c.websocket_connect(f"/ws/runs/{run['id']}") as ws:
        msg = ws.receive_json()
        assert msg["type"] == "error" and msg["code"] == "too_many_clients"

    async def close(sub):
        sub.close()

    c.portal.call(close, subs[0])
    assert service.broker.clients(run["id"]) == 1

    # a replay read to its end: hello, the history, the final status, and it no longer counts
    async def read_all(sub):
        return [m async for m in sub]

    msgs = c.portal.call(read_all, subs[1])
    assert msgs[0].type == "hello" and msgs[-1].type == "status" and msgs[-1].payload.final
    assert sum(len(m.frame_rows) for m in msgs if m.type == "frames") > 100
    wait_for(lambda: service.broker.clients(run["id"]) == 0, 10, what="the replays to be let go")


# --- the pause timeout -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def pause_client(tmp_path_factory):
    settings = test_settings(tmp_path_factory.mktemp("pause-data"), workers=1, pause_timeout_s=3.0)
    with KeepingClient(create_app(settings)) as client:
        wait_ready(client)
        yield client


def test_a_run_paused_longer_than_the_pause_timeout_is_cancelled(pause_client):
    c = pause_client
    r = _post(c, None, paused=True, overrides={"duration": 200})
    assert r.status_code == 201
    run = wait_status(c, r.json()["id"], "paused", 60)
    ended = wait_status(c, run["id"], ("cancelled", "finished", "failed"), 60)
    assert ended["status"] == "cancelled" and ended["end_cause"] == "paused_timeout", ended
    assert "pause_timeout_s" in ended["reason"] and "3 s" in ended["reason"]
    # the worker is free again
    wait_for(lambda: c.get("/api/health").json()["workers"]["busy"] == 0, 30, what="a free worker")


def test_a_resumed_run_is_not_cancelled_by_the_pause_timeout(pause_client):
    c = pause_client
    r = _post(c, None, overrides={"duration": 200})
    run_id = r.json()["id"]
    wait_status(c, run_id, "running", 60)
    assert c.post(f"/api/runs/{run_id}/pause").status_code in (200, 202)
    wait_status(c, run_id, "paused", 30)
    assert c.post(f"/api/runs/{run_id}/resume").status_code in (200, 202)
    wait_status(c, run_id, "running", 30)
    # well past the 3 s it would have had paused: still running
    with pytest.raises(AssertionError, match="timed out"):
        wait_status(c, run_id, ("cancelled", "finished", "failed"), 5)
    assert c.get(f"/api/runs/{run_id}").json()["end_cause"] is None
    c.delete(f"/api/runs/{run_id}")


def test_paused_runs_hold_no_capacity_past_the_pause_timeout_on_a_real_server(server_factory, tmp_path):
    """Issue 25 item 4: four paused runs within quota held both workers for twice
    PAUSE_TIMEOUT_S, as the two that waited in the queue started paused, and only then
    began to count. A pause now counts from the pause (a run created paused: from its
    creation, queued or not), so the queued two end, never started, with the first two."""
    s = server_factory(
        tmp_path / "data", workers=1, max_runs_per_worker=2, pause_timeout_s=4, max_runs_per_client=4
    )
    s.wait_ready()
    client_a, client_b = (
        http_from(s.base, "127.0.0.2", timeout=10),
        http_from(s.base, "127.0.0.3", timeout=10),
    )
    a = [
        client_a.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 200}, "paused": True})
        for _ in range(4)
    ]
    assert [r.status_code for r in a] == [201] * 4, [r.text for r in a]
    b = client_b.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 1}, "speed": "max"})
    assert b.status_code == 201 and b.json()["status"] == "queued", b.text  # the worker holds two
    done = wait_status(s.http, b.json()["id"], "finished", 90)
    ended = [wait_status(s.http, r.json()["id"], ("cancelled", "finished", "failed"), 60) for r in a]
    assert all(e["end_cause"] == "paused_timeout" for e in ended), ended
    # by the server's own clock: all four ended one timeout after they were created (the two
    # that queued did not count from their start), and b started then, not a timeout later
    created = min(_when(e["created"]) for e in ended)
    assert max(_when(e["finished"]) for e in ended) - created < 1.5 * 4, ended
    assert _when(done["started"]) - created < 1.5 * 4, (done["started"], ended)
    client_a.close()
    client_b.close()


def _when(stamp: str) -> float:
    return datetime.fromisoformat(stamp.replace("Z", "+00:00")).timestamp()


# --- a real server: peer addresses, and a download the client abandons ----------------------


def test_on_a_real_server_a_client_is_its_address_and_an_abandoned_export_frees_its_slot(
    server_factory, tmp_path
):
    server = server_factory(
        tmp_path / "data", workers=1, max_runs_per_client=1, max_concurrent_exports=1, log_level="warning"
    )
    server.wait_ready()
    http = server.http
    body = {"preset": "demo-circle", "overrides": {"duration": 60, "record_rate": 1000}, "speed": "max"}
    first = http.post("/api/runs", json=body)
    assert first.status_code == 201, first.text
    # the same address is the same client, with a bearer token the server never issued too
    # (issue 25 item 3: a fresh one per POST was a new client each); another address is another
    r = http.post("/api/runs", json={**body, "paused": True})
    assert r.status_code == 429 and r.json()["limit"] == "max_runs_per_client", r.text
    assert int(r.headers["Retry-After"]) >= 1
    for i in range(3):
        made_up = http.post("/api/runs", json={**body, "paused": True}, headers=_as(f"made-up-{i}"))
        assert made_up.status_code == 429 and made_up.json()["limit"] == "max_runs_per_client", made_up.text
    with http_from(server.base, "127.0.0.2", timeout=10) as elsewhere:
        other = elsewhere.post("/api/runs", json={**body, "paused": True})
        assert other.status_code == 201, other.text
        elsewhere.delete(f"/api/runs/{other.json()['id']}")

    run_id = first.json()["id"]
    wait_for(lambda: http.get(f"/api/runs/{run_id}").json()["status"] == "finished", 120, 0.2)
    # a CSV of 60 001 rows (~20 MB): start it, take one piece, then walk away
    abandoned = httpx.Client(base_url=server.base, timeout=30)
    with abandoned.stream("GET", f"/api/runs/{run_id}/data.csv") as stream:
        assert stream.status_code == 200
        pieces = stream.iter_bytes()  # kept: a dropped iterator closes the response
        next(pieces)
        busy = http.get(f"/api/runs/{run_id}/data.json")
        assert busy.status_code == 429 and busy.json()["limit"] == "max_concurrent_exports"
        assert int(busy.headers["Retry-After"]) >= 1
    abandoned.close()  # the connection closes mid-download
    done = wait_for(
        lambda: (r := http.get(f"/api/runs/{run_id}/data.csv")).status_code == 200 and r,
        30,
        0.2,
        "the abandoned export's slot to be given back",
    )
    table = [line for line in done.content.splitlines() if not line.startswith(b"#")]  # after the metadata
    assert len(table) == 60_002  # header + every row
