"""Fixtures of the run-service tests: real apps, real worker processes, real SQLite.

Worker processes spend seconds compiling on start, so one app (and its pool) is shared by
the whole session wherever the tests do not need settings of their own; each test cleans
up the runs it starts. Nothing waits a fixed time: every wait polls towards a deadline.

The test clients behave as a careful client of the service does (README, "Security"): they
send ``Content-Type: application/json`` on every request, and keep the ``control_token`` of
each run they create (:class:`RunTokens`), sending it back as ``X-Run-Token`` on that run's
controls and as ``?run_token=`` on its websocket. A client that did not create a run has no
token for it: ``tests/server/test_security.py`` checks what such a client gets (403, and a
``forbidden`` error on the websocket).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest
from starlette.testclient import TestClient

from server.app import create_app
from server.settings import Settings

#: short demo runs: the demo presets are far faster than real time
DEMO = "demo-sinusoid"
ROOT = Path(__file__).resolve().parents[2]


def wait_for(
    predicate: Callable[[], object], timeout: float = 30.0, interval: float = 0.02, what: str = "condition"
):
    """Poll ``predicate`` until it returns something truthy; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


#: a server token for the tests that need one (the admin: it controls every run)
ADMIN_TOKEN = "test-admin-token-0123456789"
ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
#: what every test client sends: state-changing requests need it (server.security)
JSON_HEADERS = {"content-type": "application/json"}
_RUN_PATH = re.compile(r"^/api/runs/([^/?]+)(?:/(?:pause|resume|gains|speed))?$")
_WS_PATH = re.compile(r"^/ws/runs/([^/?]+)")


class RunTokens:
    """The control tokens of the runs one client created (from the 201 of ``POST
    /api/runs`` or ``/api/compare``), sent back as ``X-Run-Token`` on that run's controls
    and as ``?run_token=`` on its websocket: what a client that keeps its tokens does."""

    def __init__(self) -> None:
        self.by_run: dict[str, str] = {}

    def keep(self, body: Any) -> None:
        if isinstance(body, dict) and isinstance(body.get("control_token"), str):
            if "id" in body:
                self.by_run[body["id"]] = body["control_token"]
            for part in ("ppc", "com"):
                if isinstance(body.get(part), dict):
                    self.keep(body[part])

    def on_request(self, request: httpx.Request) -> None:
        m = _RUN_PATH.match(request.url.path)
        if (
            m is not None
            and request.method in ("POST", "DELETE")
            and m.group(1) in self.by_run
            and "x-run-token" not in request.headers
        ):
            request.headers["X-Run-Token"] = self.by_run[m.group(1)]

    def on_response(self, response: httpx.Response) -> None:
        request = response.request
        if request.method == "POST" and request.url.path in ("/api/runs", "/api/compare"):
            if response.status_code == 201:
                response.read()
                self.keep(response.json())

    def hooks(self) -> dict[str, list]:
        return {"request": [self.on_request], "response": [self.on_response]}

    def ws_url(self, url: str) -> str:
        """``url`` with ``run_token=`` for its run, if this client created it."""
        m = _WS_PATH.match(urlsplit(url).path)
        token = self.by_run.get(m.group(1)) if m else None
        if token is None or "run_token=" in url:
            return url
        return url + ("&" if "?" in url else "?") + f"run_token={token}"


class KeepingClient(TestClient):
    """A TestClient that sends JSON content types and keeps its runs' tokens (RunTokens)."""

    def __init__(self, app: Any, **kwargs: Any):
        self.tokens = RunTokens()
        headers = {**JSON_HEADERS, **(kwargs.pop("headers", None) or {})}
        super().__init__(app, headers=headers, **kwargs)
        self.event_hooks = self.tokens.hooks()

    def websocket_connect(self, url: str, *args: Any, **kwargs: Any) -> Any:
        return super().websocket_connect(self.tokens.ws_url(url), *args, **kwargs)


#: the header :class:`PeerFromHeader` takes a request's peer address from
PEER_HEADER = "x-test-peer"


class PeerFromHeader:
    """An app whose requests come from the address in their ``x-test-peer`` header: every
    TestClient request comes from one address, and an open server tells clients apart by
    address only (a bearer token it did not issue names no one). The wrapped app's
    attributes (``.state``) are its own."""

    def __init__(self, app: Any):
        self.inner = app

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    async def __call__(self, scope, receive, send):
        if scope["type"] in ("http", "websocket"):
            for key, value in scope.get("headers", []):
                if key == PEER_HEADER.encode():
                    scope = {**scope, "client": (value.decode(), 5000)}
        await self.inner(scope, receive, send)


def from_peer(address: str) -> dict[str, str]:
    """Headers that make a request to a :class:`PeerFromHeader` app come from ``address``."""
    return {PEER_HEADER: address}


def http_from(base_url: str, address: str, **kwargs: Any) -> httpx.Client:
    """:func:`keeping_http` whose connections leave from ``address`` (another loopback
    address, 127.0.0.2 ...: on Linux all of 127/8 is this machine), so a real server sees
    another client."""
    transport = httpx.HTTPTransport(local_address=address)
    return keeping_http(base_url, transport=transport, **kwargs)


def keeping_http(base_url: str, **kwargs: Any) -> httpx.Client:
    """An httpx client of a real server that sends JSON content types and keeps its runs'
    tokens (``client.tokens``)."""
    tokens = RunTokens()
    headers = {**JSON_HEADERS, **(kwargs.pop("headers", None) or {})}
    client = httpx.Client(base_url=base_url, headers=headers, event_hooks=tokens.hooks(), **kwargs)
    client.tokens = tokens  # type: ignore[attr-defined]
    return client


def test_settings(data_dir: Path, **overrides) -> Settings:
    base = dict(
        data_dir=data_dir,
        workers=2,
        max_queued_runs=2,
        max_clients_per_run=3,
        cancel_grace_s=1.0,
        log_level="warning",
        dashboard=False,
        # every TestClient request comes from one address: the per-client quotas would
        # couple the tests; tests/server/test_quotas.py sets them where it tests them
        max_runs_per_client=10_000,
        creation_burst=10_000,
        max_creations_per_minute=1e6,
        # the test client's requests name the host "testserver"
        allowed_hosts=["testserver"],
    )
    base.update(overrides)
    return Settings(**base)


test_settings.__test__ = False  # a helper, not a test


def wait_ready(client, n: int | None = None, timeout: float = 120.0) -> dict:
    def ready():
        h = client.get("/api/health").json()
        want = h["workers"]["size"] if n is None else n
        return h if h["workers"]["ready"] >= want and h["workers"]["busy"] == 0 else None

    return wait_for(ready, timeout, 0.05, "the workers to be ready")


def wait_status(client, run_id: str, statuses, timeout: float = 60.0) -> dict:
    statuses = (statuses,) if isinstance(statuses, str) else tuple(statuses)

    def done():
        r = client.get(f"/api/runs/{run_id}").json()
        return r if r["status"] in statuses else None

    return wait_for(done, timeout, 0.02, f"run {run_id} to be {'/'.join(statuses)}")


def cancel_live(client) -> None:
    """Cancel every live run (tests leave the shared pool idle)."""
    runs = client.get("/api/runs", params={"limit": 500}).json()["data"]
    for r in runs:
        if r["status"] in ("queued", "running", "paused"):
            client.delete(f"/api/runs/{r['id']}")
    wait_for(
        lambda: client.get("/api/health").json()["workers"]["busy"] == 0, 30, 0.02, "the workers to be free"
    )


def start(client, **body) -> dict:
    body.setdefault("preset", DEMO)
    r = client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    return r.json()


@pytest.fixture(scope="session")
def shared_client(tmp_path_factory):
    """One app with two warm workers for the REST, websocket and worker tests."""
    settings = test_settings(tmp_path_factory.mktemp("shared-data"))
    with KeepingClient(create_app(settings)) as client:
        wait_ready(client)
        yield client


@pytest.fixture
def client(shared_client):
    yield shared_client
    cancel_live(shared_client)


# --- a real server (uvicorn) in its own process -------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """``python -m auv_ppc serve`` on an ephemeral port, environment AUV_PPC_*."""

    def __init__(self, data_dir: Path, log_path: Path, **env):
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.ws_base = f"ws://127.0.0.1:{self.port}"
        full_env = dict(os.environ)
        full_env.update({f"AUV_PPC_{k.upper()}": str(v) for k, v in env.items()})
        self.log_path = log_path
        self._log = open(log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "auv_ppc", "serve", "--port", str(self.port), "--data-dir", str(data_dir)],
            cwd=ROOT,
            env=full_env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        self.http = keeping_http(self.base, timeout=10.0)

    def ws_url(self, path: str) -> str:
        """The websocket URL of ``path`` (``/ws/runs/ID...``), with ``run_token=`` if
        ``self.http`` created that run."""
        return self.http.tokens.ws_url(self.ws_base + path)  # type: ignore[attr-defined]

    def wait_ready(self, timeout: float = 120.0) -> dict:
        def ready():
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited ({self.proc.returncode}): {self.log()[-4000:]}")
            try:
                h = self.http.get("/api/health").json()
            except httpx.TransportError:
                return None
            return h if h["workers"]["ready"] == h["workers"]["size"] else None

        return wait_for(ready, timeout, 0.1, "the server to be ready")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, sig=signal.SIGTERM, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.http.close()
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def server_factory(tmp_path):
    servers: list[ServerProcess] = []

    def make(data_dir: Path, **env) -> ServerProcess:
        s = ServerProcess(data_dir, tmp_path / f"server-{len(servers)}.log", **env)
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.stop(signal.SIGKILL)
