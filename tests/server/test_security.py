"""Access control (README "Security"): the server token, Host, Origin, the JSON-only state
changes, and the control token of each run.

Against real servers (``python -m auv_ppc serve``: uvicorn on an ephemeral port, real HTTP
and websocket clients) where it matters: one with a token (it needs it for everything but
``/api/health``), one open on loopback (where each run's control token is what stops other
local clients), one bound to every interface (a token is generated and printed). The guard's
fine points (names, origins, settings) are checked on the functions themselves.
"""

from __future__ import annotations

import asyncio
import json
import re
import signal
import socket

import httpx
import pytest
import viser
from starlette.datastructures import Headers
from starlette.requests import Request
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from auv_ppc.cli import start_url, with_token
from server.app import create_app
from server.quotas import client_key
from server.security import Guard, host_name, normalize_origin
from server.settings import Settings

from .conftest import ADMIN, ADMIN_TOKEN, DEMO, JSON_HEADERS, ServerProcess, keeping_http, wait_for

pytestmark = pytest.mark.timeout(300)

ALLOWED_ORIGIN = "http://allowed.example:9000"
LONG = {"preset": DEMO, "overrides": {"duration": 3600}, "speed": 1}


def _ws(coro):
    return asyncio.run(asyncio.wait_for(coro, 30))


async def _handshake(url: str, **kwargs) -> int | str:
    """The HTTP status of a refused handshake, or the type of the first message."""
    try:
        async with connect(url, open_timeout=10, compression=None, **kwargs) as ws:
            first = await ws.recv()
            return json.loads(first)["type"] if isinstance(first, str) else "binary"
    except InvalidStatus as exc:
        return exc.response.status_code


# --- a server with a token ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("secured")
    s = ServerProcess(
        tmp / "data",
        tmp / "server.log",
        workers=1,
        token=ADMIN_TOKEN,
        allowed_origins=ALLOWED_ORIGIN,
        log_level="warning",
    )
    s.wait_ready()
    yield s
    s.stop()


def test_without_the_token_everything_but_health_is_401(secured):
    anon = httpx.Client(base_url=secured.base, timeout=10)
    assert anon.get("/api/health").status_code == 200  # the container's health check
    for method, path in [
        ("GET", "/api/runs"),
        ("GET", "/api/presets"),
        ("GET", "/docs"),
        ("GET", "/openapi.json"),
        ("GET", "/"),
        ("POST", "/api/runs"),
        ("DELETE", "/api/runs/abc"),
    ]:
        r = anon.request(method, path, headers=JSON_HEADERS)
        assert r.status_code == 401, (method, path, r.text)
        assert r.headers["www-authenticate"].startswith("Bearer")
        assert r.json()["detail"].startswith("token: this server needs its token"), r.text
    wrong = anon.get("/api/runs", headers={"Authorization": "Bearer not-the-token"})
    assert wrong.status_code == 401 and "not this server's token" in wrong.json()["detail"]
    assert anon.get("/api/runs", headers=ADMIN).status_code == 200
    anon.close()


def test_the_start_url_sets_the_cookie_and_sends_the_browser_on_without_the_token(secured):
    browser = httpx.Client(base_url=secured.base, timeout=10)
    r = browser.get(f"/?token={ADMIN_TOKEN}&demo=1", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/?demo=1"  # the token is gone
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"auv_ppc_token_{secured.port}={ADMIN_TOKEN}")
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Path=/" in cookie
    # from then on the cookie is the token: the page, the API and the websockets
    assert browser.get("/api/runs").status_code == 200
    page = browser.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    cookie_header = {"Cookie": f"auv_ppc_token_{secured.port}={ADMIN_TOKEN}"}
    assert _ws(_handshake(f"{secured.ws_base}/ws/runs/nope", additional_headers=cookie_header)) == "error"
    # a wrong token on the start URL sets nothing
    bad = httpx.Client(base_url=secured.base, timeout=10).get("/?token=guess", follow_redirects=False)
    assert bad.status_code == 401 and "set-cookie" not in bad.headers
    browser.close()


def test_token_in_the_query_is_taken_on_websocket_handshakes_only(secured):
    anon = httpx.Client(base_url=secured.base, timeout=10)
    r = anon.get(f"/api/runs?token={ADMIN_TOKEN}")
    assert r.status_code == 401 and "?token= only on the start page" in r.json()["detail"], r.text
    assert anon.get(f"/docs?token={ADMIN_TOKEN}").status_code == 401
    anon.close()
    protocol = f"viser-v{viser.__version__}"
    # the run stream: refused without it (401), with it the handshake reaches the route
    assert _ws(_handshake(f"{secured.ws_base}/ws/runs/nope")) == 401
    assert _ws(_handshake(f"{secured.ws_base}/ws/runs/nope?token=guess")) == 401
    assert _ws(_handshake(f"{secured.ws_base}/ws/runs/nope?token={ADMIN_TOKEN}")) == "error"  # not_found
    # the dashboard's relay too
    assert _ws(_handshake(f"{secured.ws_base}/", subprotocols=[protocol])) == 401
    assert _ws(_handshake(f"{secured.ws_base}/?token={ADMIN_TOKEN}", subprotocols=[protocol])) == "binary"


def test_a_host_that_is_not_the_servers_is_refused(secured):
    """DNS rebinding: a page of evil.example whose name now resolves to 127.0.0.1."""
    http = httpx.Client(base_url=secured.base, timeout=10, headers=ADMIN)
    r = http.get("/api/runs", headers={"Host": "evil.example"})
    assert r.status_code == 400 and "'evil.example' is not a name of this server" in r.json()["detail"]
    for host in (f"localhost:{secured.port}", f"127.0.0.1:{secured.port}"):
        assert http.get("/api/runs", headers={"Host": host}).status_code == 200
    # (the health check too: it answers only this server's names)
    assert http.get("/api/health", headers={"Host": "evil.example"}).status_code == 400
    http.close()
    # a websocket: the URL names evil.example (its Host header), the socket is this server's
    sock = socket.create_connection(("127.0.0.1", secured.port))
    url = f"ws://evil.example:{secured.port}/ws/runs/nope?token={ADMIN_TOKEN}"
    assert _ws(_handshake(url, sock=sock)) == 400


def test_websockets_from_another_origin_are_refused_on_both_endpoints(secured):
    protocol = f"viser-v{viser.__version__}"
    own = f"http://127.0.0.1:{secured.port}"
    for path, kwargs, accepted in [
        (f"/ws/runs/nope?token={ADMIN_TOKEN}", {}, "error"),
        (f"/?token={ADMIN_TOKEN}", {"subprotocols": [protocol]}, "binary"),
    ]:
        url = secured.ws_base + path
        for origin, want in [
            ("http://evil.example", 403),
            ("null", 403),
            (f"https://127.0.0.1:{secured.port + 1}", 403),
            (own, accepted),
            (f"http://localhost:{secured.port}", 403),  # another origin, though the same machine
            (ALLOWED_ORIGIN, accepted),  # --allowed-origin
            (None, accepted),  # not a browser: no Origin
        ]:
            got = _ws(_handshake(url, origin=origin, **kwargs))
            assert got == want, (path, origin, got)


def test_state_changes_need_a_json_content_type_and_no_foreign_origin(secured):
    """A page of another origin can send a form or text/plain POST without a preflight;
    neither gets through. A JSON one from a browser needs a preflight this server never
    grants, and carries its Origin: refused too."""
    http = httpx.Client(base_url=secured.base, timeout=10, headers=ADMIN)
    r = http.post("/api/runs", json={**LONG, "paused": True})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    pause = f"/api/runs/{run_id}/pause"
    for headers, body in [
        ({"Content-Type": "text/plain"}, b"x"),
        ({"Content-Type": "application/x-www-form-urlencoded"}, b"a=1"),
        ({"Content-Type": "multipart/form-data; boundary=x"}, b"--x--"),
        ({}, None),
    ]:
        r = http.post(pause, headers=headers, content=body)
        assert r.status_code == 415, (headers, r.text)
        assert r.json()["detail"].startswith(
            "content-type: a POST request needs Content-Type: application/json"
        )
    r = http.delete(f"/api/runs/{run_id}")  # a bodiless DELETE too
    assert r.status_code == 415 and "DELETE" in r.json()["detail"]
    r = http.post(pause, headers={**JSON_HEADERS, "Origin": "http://evil.example"})
    assert r.status_code == 403 and r.json()["detail"].startswith("origin: a POST request"), r.text
    assert http.get(f"/api/runs/{run_id}").json()["status"] in ("queued", "paused")  # untouched
    r = http.delete(f"/api/runs/{run_id}", headers=JSON_HEADERS)  # the admin, without the run's token
    assert r.status_code == 200 and r.json()["status"] == "cancelled", r.text
    http.close()


def test_the_admin_token_controls_any_run(secured):
    creator = keeping_http(secured.base, timeout=10, headers=ADMIN)
    r = creator.post("/api/runs", json=LONG)
    assert r.status_code == 201 and r.json()["control_token"], r.text
    run_id = r.json()["id"]
    wait_for(lambda: creator.get(f"/api/runs/{run_id}").json()["status"] == "running", 60, 0.05)
    admin = httpx.Client(base_url=secured.base, timeout=10, headers={**ADMIN, **JSON_HEADERS})
    assert admin.post(f"/api/runs/{run_id}/pause").status_code in (200, 202)
    assert admin.post(f"/api/runs/{run_id}/gains", json={"K2": 500}).status_code in (200, 202)
    assert admin.delete(f"/api/runs/{run_id}").status_code == 200
    admin.close()
    creator.close()


def test_with_an_admin_token_the_server_token_only_lets_clients_in(tmp_path):
    """Several people share the server token; one admin token controls every run. A holder
    of the server token controls only what it started (by the run's token)."""
    admin_token = "the-admin-token-" + "y" * 16
    s = ServerProcess(
        tmp_path / "data",
        tmp_path / "server.log",
        workers=1,
        token=ADMIN_TOKEN,
        admin_token=admin_token,
        dashboard="false",
        log_level="warning",
    )
    try:
        s.wait_ready()
        alice = keeping_http(s.base, timeout=10, headers=ADMIN)
        run = _running(alice, LONG)
        bob = httpx.Client(base_url=s.base, timeout=10, headers={**ADMIN, **JSON_HEADERS})
        r = bob.post(f"/api/runs/{run['id']}/pause")
        assert r.status_code == 403 and "X-Run-Token" in r.json()["detail"], r.text
        assert bob.delete(f"/api/runs/{run['id']}").status_code == 403
        assert alice.post(f"/api/runs/{run['id']}/pause").status_code in (200, 202)  # her run
        admin = httpx.Client(
            base_url=s.base, timeout=10, headers={"Authorization": f"Bearer {admin_token}", **JSON_HEADERS}
        )
        assert admin.get("/api/runs").status_code == 200  # the admin token lets its holder in
        assert admin.post(f"/api/runs/{run['id']}/resume").status_code in (200, 202)
        assert admin.delete(f"/api/runs/{run['id']}").json()["status"] == "cancelled"
        # the start URL takes either token and keeps the one given as the cookie
        page = httpx.get(f"{s.base}/?token={admin_token}", follow_redirects=False)
        assert page.status_code == 303 and admin_token in page.headers["set-cookie"]
        assert httpx.get(f"{s.base}/?token=not-a-token-at-all").status_code == 401
        for c in (alice, bob, admin):
            c.close()
    finally:
        s.stop()


def test_the_admin_token_must_differ_from_the_server_token():
    with pytest.raises(ValueError, match="admin_token must differ from token"):
        Settings(token=ADMIN_TOKEN, admin_token=ADMIN_TOKEN)


# --- a server open on loopback: the run's own token ------------------------------------------------


@pytest.fixture(scope="module")
def open_server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("open")
    s = ServerProcess(tmp / "data", tmp / "server.log", workers=1, dashboard="false", log_level="warning")
    s.wait_ready()
    yield s
    s.stop()


def _running(http: httpx.Client, body: dict) -> dict:
    r = http.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    run = r.json()
    wait_for(lambda: http.get(f"/api/runs/{run['id']}").json()["status"] == "running", 60, 0.05)
    return run


def test_controls_need_the_runs_token_and_watching_does_not(open_server):
    http = httpx.Client(base_url=open_server.base, timeout=10, headers=JSON_HEADERS)
    run = _running(http, LONG)
    token, run_id = run["control_token"], run["id"]
    assert len(token) >= 40
    base = f"/api/runs/{run_id}"
    controls = [
        ("POST", f"{base}/pause", None),
        ("POST", f"{base}/resume", None),
        ("POST", f"{base}/gains", {"K2": 500}),
        ("POST", f"{base}/speed", {"speed": 2}),
        ("DELETE", base, None),
    ]
    for method, path, body in controls:  # another local client: no token, or a wrong one
        for headers in ({}, {"X-Run-Token": "guess"}, {"X-Run-Token": token[:-1]}):
            r = http.request(method, path, json=body, headers=headers)
            assert r.status_code == 403, (method, path, headers, r.text)
            assert "X-Run-Token" in r.json()["detail"] or "not this run's" in r.json()["detail"]
    assert http.get(base).json()["events"] == []  # nothing was applied
    # it may watch and export
    assert http.get(base).status_code == 200
    assert http.get(f"{base}/data.csv").status_code == 200
    # the creator, with the token: every control
    mine = {"X-Run-Token": token}
    for method, path, body in controls:
        r = http.request(method, path, json=body, headers=mine)
        assert r.status_code in (200, 202), (method, path, r.text)
    assert http.get(base).json()["status"] == "cancelled"
    # and the token is in no listing or read
    for text in (http.get("/api/runs").text, http.get(base).text):
        assert token not in text and "control_token" not in text
    assert http.delete(base, headers=mine).status_code == 204  # ended: deleted
    http.close()


def test_a_compare_pair_shares_one_token(open_server):
    http = httpx.Client(base_url=open_server.base, timeout=10, headers=JSON_HEADERS)
    r = http.post("/api/compare", json=LONG)
    assert r.status_code == 201, r.text
    pair = r.json()
    token = pair["control_token"]
    assert pair["ppc"]["control_token"] == pair["com"]["control_token"] == token
    for part in ("ppc", "com"):
        rid = pair[part]["id"]
        assert http.delete(f"/api/runs/{rid}").status_code == 403
        assert http.delete(f"/api/runs/{rid}", headers={"X-Run-Token": token}).status_code == 200
    http.close()


def test_on_the_websocket_controls_need_run_token_and_a_watcher_stays_open(open_server):
    http = httpx.Client(base_url=open_server.base, timeout=10, headers=JSON_HEADERS)
    run = _running(http, LONG)
    url = f"{open_server.ws_base}/ws/runs/{run['id']}"

    async def reply(ws, want_id: str) -> dict:
        while True:
            m = json.loads(await ws.recv())
            if m["type"] in ("ack", "error") and m.get("id") == want_id:
                return m

    async def main():
        async with (
            connect(url, compression=None) as watcher,
            connect(f"{url}?run_token={run['control_token']}", compression=None) as owner,
        ):
            out = []
            for n, msg in enumerate([{"type": "pause"}, {"type": "set_gains", "gains": {"K2": 400}}]):
                await watcher.send(json.dumps({**msg, "id": f"w{n}"}))
                out.append(await reply(watcher, f"w{n}"))
            # still open, still streaming
            assert json.loads(await watcher.recv())["type"] in ("frames", "event", "status")
            await owner.send(json.dumps({"type": "set_gains", "gains": {"K2": 400}, "id": "o"}))
            out.append(await reply(owner, "o"))
            wrong = await connect(f"{url}?run_token=guess", compression=None)
            await wrong.send(json.dumps({"type": "pause", "id": "x"}))
            out.append(await reply(wrong, "x"))
            await wrong.close()
            return out

    w0, w1, ack, wrong = _ws(main())
    for err in (w0, w1):
        assert err["type"] == "error" and err["code"] == "forbidden", err
        assert "control_token" in err["message"] and "run_token" in err["message"], err
    assert ack["type"] == "ack" and ack["event"]["type"] == "set_gains", ack
    assert wrong["type"] == "error" and wrong["code"] == "forbidden" and "not this run's" in wrong["message"]
    events = http.get(f"/api/runs/{run['id']}").json()["events"]
    assert [e["type"] for e in events] == ["set_gains"]  # only the owner's
    http.delete(f"/api/runs/{run['id']}", headers={"X-Run-Token": run["control_token"]})
    http.close()


def test_a_restarted_server_still_knows_the_tokens_of_its_runs(server_factory, tmp_path):
    data = tmp_path / "data"
    first = server_factory(data, workers=1, dashboard="false", log_level="warning")
    first.wait_ready()
    r = first.http.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 1}, "speed": "max"})
    run = r.json()
    wait_for(lambda: first.http.get(f"/api/runs/{run['id']}").json()["status"] == "finished", 60, 0.05)
    first.stop(signal.SIGTERM)  # a clean stop: the run is stored
    second = server_factory(data, workers=1, dashboard="false", log_level="warning")
    second.wait_ready()
    http = httpx.Client(base_url=second.base, timeout=10, headers=JSON_HEADERS)
    assert http.delete(f"/api/runs/{run['id']}").status_code == 403
    assert http.delete(f"/api/runs/{run['id']}", headers={"X-Run-Token": "guess"}).status_code == 403
    assert (
        http.delete(f"/api/runs/{run['id']}", headers={"X-Run-Token": run["control_token"]}).status_code
        == 204
    )
    http.close()


# --- bound to every interface: a token is required, and generated ----------------------------------


def test_on_every_interface_a_token_is_generated_printed_and_required(server_factory, tmp_path):
    server = server_factory(
        tmp_path / "data", host="0.0.0.0", workers=1, dashboard="false", log_level="warning"
    )
    server.wait_ready()
    m = re.search(
        rf"open http://127\.0\.0\.1:{server.port}/\?token=([A-Za-z0-9_\-]+) on every interface", server.log()
    )
    assert m, server.log()
    token = m.group(1)
    assert len(token) >= 40
    anon = httpx.Client(base_url=server.base, timeout=10)
    assert anon.get("/api/runs").status_code == 401
    assert anon.get("/api/health").status_code == 200
    ok = anon.get("/api/runs", headers={"Authorization": f"Bearer {token}"})
    assert ok.status_code == 200
    # bound to every interface, without allowed_hosts: any Host name (as Jupyter)
    other = anon.get("/api/runs", headers={"Authorization": f"Bearer {token}", "Host": "auv.example.org"})
    assert other.status_code == 200
    anon.close()


# --- the rules themselves ------------------------------------------------------------------------


def test_when_a_token_is_required():
    assert not Settings(host="127.0.0.1").token_required
    assert not Settings(host="localhost").token_required
    assert not Settings(host="::1").token_required
    assert Settings(host="0.0.0.0").token_required
    assert Settings(host="192.168.1.20").token_required
    assert Settings(host="127.0.0.1", open_on_loopback=False).token_required
    assert Settings(host="127.0.0.1", token="given-on-loopback").token_required
    assert Settings(token="").token is None  # an empty AUV_PPC_TOKEN is none


def test_a_server_that_needs_a_token_and_has_none_is_not_built(tmp_path):
    with pytest.raises(ValueError, match="needs a token"):
        create_app(Settings(host="0.0.0.0", data_dir=tmp_path, workers=1))
    generated, made = with_token(Settings(host="0.0.0.0", data_dir=tmp_path, workers=1))
    assert made and generated.token and len(generated.token) >= 40
    assert start_url(generated, 8000) == f"http://127.0.0.1:8000/?token={generated.token}"
    same, made = with_token(Settings(host="127.0.0.1", data_dir=tmp_path, workers=1))
    assert not made and same.token is None and start_url(same, 8000) == "http://127.0.0.1:8000/"


def test_settings_read_lists_comma_separated_or_json(monkeypatch):
    monkeypatch.setenv("AUV_PPC_ALLOWED_HOSTS", "auv.example.org, .lab.example")
    monkeypatch.setenv("AUV_PPC_ALLOWED_ORIGINS", '["https://a.example", "http://b.example:8080"]')
    s = Settings()
    assert s.allowed_hosts == ["auv.example.org", ".lab.example"]
    assert s.allowed_origins == ["https://a.example", "http://b.example:8080"]


def test_host_names_and_origins_are_compared_as_browsers_send_them():
    assert host_name("[::1]:8000") == "::1" and host_name("Example.ORG:80") == "example.org"
    assert host_name("localhost") == "localhost"
    assert normalize_origin("HTTP://Example.org:80/") == "http://example.org"
    assert normalize_origin("https://example.org:443") == "https://example.org"
    assert normalize_origin("https://example.org:8443") == "https://example.org:8443"

    async def app(scope, receive, send):  # pragma: no cover - never called here
        pass

    guard = Guard(app, Settings(host="127.0.0.1", allowed_hosts=["auv.example.org", ".lab.example"]))
    for host, ok in [
        ("127.0.0.1:8000", True),
        ("localhost", True),
        ("[::1]:8000", True),
        ("auv.example.org", True),
        ("x.lab.example:8000", True),
        ("lab.example", True),
        ("evillab.example", False),
        ("evil.example", False),
        ("127.0.0.2", False),
    ]:
        assert guard.host_allowed(host) is ok, host
    assert guard.origin_allowed("http://127.0.0.1:8000", "127.0.0.1:8000")
    assert guard.origin_allowed("http://auv.example.org", "auv.example.org:80")
    assert not guard.origin_allowed("http://127.0.0.1:8001", "127.0.0.1:8000")
    assert not guard.origin_allowed("ftp://127.0.0.1:8000", "127.0.0.1:8000")
    anywhere = Guard(app, Settings(host="0.0.0.0", token="t" * 10))
    assert anywhere.host_allowed("whatever.example")
    limited = Guard(app, Settings(host="0.0.0.0", token="t" * 10, allowed_hosts=["auv.example.org"]))
    assert limited.host_allowed("auv.example.org") and not limited.host_allowed("whatever.example")
    star = Guard(app, Settings(host="127.0.0.1", allowed_origins=["*"]))
    assert star.origin_allowed("http://evil.example", "127.0.0.1:8000")


def test_a_client_is_the_known_token_it_presents_bearer_or_cookie():
    def conn(headers: dict[str, str], query: bytes = b"") -> Request:
        scope = {
            "type": "http",
            "headers": Headers(headers).raw,
            "client": ("10.0.0.7", 5000),
            "server": ("127.0.0.1", 8000),
            "query_string": query,
            "path": "/",
        }
        return Request(scope)

    def key(headers: dict[str, str], query: bytes = b"") -> str:
        """The key as the app sees it, after the Guard of an open server given the admin
        token ``abcdefgh`` (a token the server knows: the only kind that names a client)."""
        seen: list[str] = []

        async def app(scope, receive, send):
            seen.append(client_key(Request(scope)))
            await send({"type": "http.response.start", "status": 204, "headers": []})
            await send({"type": "http.response.body", "body": b""})

        async def receive():
            return {"type": "http.request", "body": b""}

        async def send(message):
            pass

        scope = dict(conn({**headers, "Host": "127.0.0.1"}, query).scope, method="GET")
        asyncio.run(Guard(app, Settings(admin_token="abcdefgh"))(scope, receive, send))
        return seen[0]

    bearer = key({"Authorization": "Bearer abcdefgh"})
    cookie = key({"Cookie": "auv_ppc_token_8000=abcdefgh"})
    assert bearer == cookie and bearer.startswith("token:") and "abcdefgh" not in bearer
    assert key({"Cookie": "auv_ppc_token_9999=abcdefgh"}) == "addr:10.0.0.7"  # another server's
    assert key({}) == "addr:10.0.0.7"
    assert key({}, query=b"token=abcdefgh") == "addr:10.0.0.7"  # plain HTTP: not a token
    assert key({"Authorization": "Bearer made-up-token"}) == "addr:10.0.0.7"  # not one it knows


def test_the_websocket_refusal_without_the_extension_is_a_close(tmp_path):
    """Where the server cannot send a response on a refused handshake, it closes (1008):
    uvicorn answers that with 403."""
    sent = []

    async def app(scope, receive, send):  # pragma: no cover - refused before it
        raise AssertionError("the app was called")

    async def send(message):
        sent.append(message)

    async def receive():
        return {"type": "websocket.connect"}

    guard = Guard(app, Settings(host="127.0.0.1", token="t" * 10, data_dir=tmp_path))
    scope = {
        "type": "websocket",
        "path": "/ws/runs/x",
        "headers": [(b"host", b"127.0.0.1")],
        "query_string": b"",
    }
    asyncio.run(guard(scope, receive, send))
    assert sent == [{"type": "websocket.close", "code": 1008, "reason": sent[0]["reason"]}]
    assert sent[0]["reason"].startswith("token:")


# --- token guessing -----------------------------------------------------------------------------


def test_bad_tokens_hold_an_address_off_for_the_rest_of_its_minute():
    from server.security import BadTokens

    now = [0.0]
    bad = BadTokens(3, clock=lambda: now[0])
    for t in (0.0, 10.0, 20.0):
        assert bad.held_off("10.0.0.1") is None
        now[0] = t
        bad.wrong("10.0.0.1")
    assert bad.held_off("10.0.0.1") == pytest.approx(60.0 - 20.0 + 0.0)  # until t=60
    assert bad.held_off("10.0.0.2") is None  # another address is not held off
    now[0] = 60.5  # the first try has left the window: two in the last minute
    assert bad.held_off("10.0.0.1") is None
    bad.wrong("10.0.0.1")
    assert bad.held_off("10.0.0.1") == pytest.approx(10.0 + 60.0 - 60.5)


def test_a_guessing_address_gets_429_with_retry_after_even_for_the_right_token(tmp_path):
    """Issue 25 item 14: 165 bad-token requests were all answered 401, none throttled."""
    s = ServerProcess(
        tmp_path / "data", tmp_path / "server.log", workers=1, token=ADMIN_TOKEN, max_bad_tokens_per_minute=5
    )
    try:
        s.wait_ready()
        anon = httpx.Client(base_url=s.base, timeout=10)
        codes = [
            anon.get("/api/runs", headers={"Authorization": f"Bearer guess-{k}"}).status_code
            for k in range(5)
        ]
        assert codes == [401] * 5
        r = anon.get("/api/runs", headers={"Authorization": "Bearer guess-5"})
        assert r.status_code == 429 and 1 <= int(r.headers["Retry-After"]) <= 60, r.text
        assert "max_bad_tokens_per_minute" in r.json()["detail"], r.text
        # held off: the right token too (else a guess could be told right), by URL and bearer
        assert anon.get("/api/runs", headers=ADMIN).status_code == 429
        assert anon.get(f"/?token={ADMIN_TOKEN}", follow_redirects=False).status_code == 429
        assert _ws(_handshake(f"{s.ws_base}/ws/runs/nope?token={ADMIN_TOKEN}")) == 429
        assert anon.get("/api/health").status_code == 200  # the container's health check stays
        anon.close()
    finally:
        s.stop()
