"""The one-URL plumbing: FastAPI serves viser's page at / and relays its websocket."""

from __future__ import annotations

import asyncio
import hashlib

import pytest
import viser
import websockets
from starlette.testclient import TestClient
from websockets.exceptions import ConnectionClosed

from auv_ppc.app import build_app
from tests.server.conftest import test_settings, wait_for
from web.app import (
    CLIENT_HEADER,
    CLIENT_INDEX,
    CLOSE_NOT_RELAYED,
    PAGE_TITLE,
    RELAY_HEADER,
    titled,
    viser_transport,
)

pytestmark = pytest.mark.timeout(120)


def test_root_serves_the_viser_client_and_relays_its_websocket(tmp_path):
    app = build_app(test_settings(tmp_path, workers=1, warmup=False, dashboard=True))
    with TestClient(app) as client:
        r = client.get("/")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        # viser's page, titled for the dashboard (compared by length and digest: a failed
        # comparison of 0.8 MB would be printed whole)
        expected = titled(CLIENT_INDEX.read_text(), PAGE_TITLE).encode()
        assert "<title>auv-ppc: an underwater vehicle held in its funnels</title>" in r.text
        assert (len(r.content), hashlib.sha256(r.content).hexdigest()) == (
            len(expected),
            hashlib.sha256(expected).hexdigest(),
        )
        dashboard = app.state.dashboard
        assert dashboard.running and dashboard.port > 0
        protocol = f"viser-v{viser.__version__}"
        with client.websocket_connect("/", subprotocols=[protocol]) as ws:
            assert ws.accepted_subprotocol == protocol
            first = ws.receive_bytes()  # viser's msgpack messages: the session's GUI and scene
            assert len(first) > 0
        # (viser opens a session only after the browser's first camera message: the browser
        # tests cover sessions)
    assert not app.state.dashboard.running  # stopped with the lifespan


def test_without_the_dashboard_root_points_at_the_api_docs(tmp_path):
    app = build_app(test_settings(tmp_path, workers=1, warmup=False, dashboard=False))
    with TestClient(app) as client:
        r = client.get("/", follow_redirects=False)
        assert r.status_code in (302, 307) and r.headers["location"] == "/docs"
        assert client.get("/api/health").status_code == 200


def test_first_visit_cookie_and_the_demo_header_reach_the_viser_connection(tmp_path):
    app = build_app(test_settings(tmp_path, workers=1, warmup=False, dashboard=True))
    with TestClient(app) as client:
        first = client.get("/")
        assert first.cookies.get("auv_ppc_visits") == "1"
        assert client.get("/").cookies.get("auv_ppc_visits") == "2"  # the client sent 1 back
        assert client.get("/?demo=1").cookies.get("auv_ppc_demo") == "1"
        dashboard = app.state.dashboard
        open_ids = viser_transport(dashboard.server).open_ids
        protocol = f"viser-v{viser.__version__}"
        for cookies, want in (
            ({"auv_ppc_visits": "1", "auv_ppc_demo": ""}, True),
            ({"auv_ppc_visits": "3", "auv_ppc_demo": ""}, False),
            ({"auv_ppc_visits": "3", "auv_ppc_demo": "1"}, True),
        ):
            client.cookies.clear()
            for k, v in cookies.items():
                client.cookies.set(k, v)
            with client.websocket_connect("/", subprotocols=[protocol]) as ws:
                ws.receive_bytes()
                (cid,) = open_ids()  # the relay's upstream connection, as viser holds it
                client_handle = type("C", (), {"client_id": cid})()
                assert dashboard.demo_of(client_handle) is want
                # and who the browser is, for its tab's quotas: the relay's own client key of it
                assert dashboard._header(cid, CLIENT_HEADER) == "addr:testclient"
            wait_for(lambda: not open_ids(), 10, 0.05, "the upstream connection to close")


def test_the_viser_server_closes_a_connection_that_bypasses_the_relay(tmp_path):
    """Its loopback port is open to every local user: without the relay's per-process
    secret (none, or a guess) a connection is closed (4403) before it is sent anything;
    through the relay the page works."""
    app = build_app(test_settings(tmp_path, workers=1, warmup=False, dashboard=True))
    protocol = f"viser-v{viser.__version__}"
    with TestClient(app) as client:
        port = app.state.dashboard.port

        async def direct(headers: dict[str, str]) -> tuple[int | None, int]:
            received = 0
            async with websockets.connect(
                f"ws://127.0.0.1:{port}/", subprotocols=[protocol], additional_headers=headers
            ) as ws:
                with pytest.raises(ConnectionClosed):
                    async with asyncio.timeout(10):
                        while True:
                            await ws.recv()
                            received += 1
            return ws.close_code, received

        for headers in ({}, {RELAY_HEADER: "a-guess"}):
            assert asyncio.run(direct(headers)) == (CLOSE_NOT_RELAYED, 0), headers
        with client.websocket_connect("/", subprotocols=[protocol]) as ws:
            assert len(ws.receive_bytes()) > 0


def test_the_viser_transport_the_relay_gate_reads_is_there_and_fails_loudly_without_it(tmp_path):
    """web.app.viser_transport is the one reach into viser's private attributes (viser has no
    public API for a connection's handshake or its opening): with the viser we install it
    finds both, and gives each live connection's handshake headers; with a viser that moved
    them it refuses to start, naming the version, instead of serving tabs without sessions."""
    app = build_app(test_settings(tmp_path, workers=1, warmup=False, dashboard=True))
    protocol = f"viser-v{viser.__version__}"
    with TestClient(app) as client:
        transport = viser_transport(app.state.dashboard.server)
        assert transport.connection(12345) is None  # no such client
        with client.websocket_connect("/", subprotocols=[protocol]) as ws:
            ws.receive_bytes()
            (cid,) = transport.open_ids()
            headers = transport.connection(cid).request.headers
            assert headers.get(RELAY_HEADER) == app.state.dashboard.relay_secret
            assert headers.get(CLIENT_HEADER) == "addr:testclient"

    class MovedViser:  # a viser whose transport lost its connection map
        class _websock_server:
            @staticmethod
            def on_client_connect(cb):
                return None

    with pytest.raises(RuntimeError, match=r"viser \S+ no longer has the transport attributes"):
        viser_transport(MovedViser())  # type: ignore[arg-type]
