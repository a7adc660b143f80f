"""The faults of issue 12 that only a real server shows: a chunked body over the limit, and
the TCP connection of a client dropped for reading too slowly (``python -m auv_ppc serve``,
uvicorn on an ephemeral port, real sockets)."""

from __future__ import annotations

import asyncio
import json
import socket
import time

import pytest
from websockets.asyncio.client import connect

from .conftest import DEMO, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def _tcp_states(local_port: int, remote_port: int) -> list[tuple[str, int]]:
    """(state, bytes queued to send) of each IPv4 socket from local_port to remote_port, as
    the kernel lists them (/proc/net/tcp; state 01 is ESTABLISHED, 04 FIN_WAIT1, 06 TIME_WAIT)."""
    out = []
    with open("/proc/net/tcp") as f:
        next(f)
        for line in f:
            fields = line.split()
            local, remote, state, queues = fields[1], fields[2], fields[3], fields[4]
            if int(local.split(":")[1], 16) == local_port and int(remote.split(":")[1], 16) == remote_port:
                out.append((state, int(queues.split(":")[0], 16)))
    return out


def _held(states: list[tuple[str, int]]) -> bool:
    """The server still holds the connection (anything but TIME_WAIT, which holds no buffer)."""
    return any(state != "06" for state, _ in states)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from .conftest import ServerProcess

    tmp = tmp_path_factory.mktemp("faults-uvicorn")
    s = ServerProcess(
        tmp / "data",
        tmp / "server.log",
        workers=1,
        ws_drop_after_s=1.0,
        ws_queue_messages=16,
        max_request_bytes=65536,
        dashboard="false",
        log_level="warning",
    )
    s.wait_ready()
    yield s
    s.stop()


def test_an_oversized_chunked_body_gets_413_naming_the_limit(server):
    """Before: 400 "There was an error parsing the body" (the app saw a body cut short)."""

    def chunks():
        yield b'{"preset": "' + b"x" * 40_000
        yield b"y" * 40_000 + b'"}'

    r = server.http.post("/api/runs", content=chunks(), headers={"content-type": "application/json"})
    assert (
        r.request.headers.get("transfer-encoding") == "chunked" and "content-length" not in r.request.headers
    )
    assert r.status_code == 413, r.text
    assert r.json() == {
        "detail": "body: the request body is larger than 65536 bytes (the server's max_request_bytes)"
    }
    # a declared length over the limit, and a chunked body under it, as before
    r = server.http.post(
        "/api/runs", content=b"{" + b" " * 70_000 + b"}", headers={"content-type": "application/json"}
    )
    assert r.status_code == 413, r.text

    def small():
        yield b'{"preset": "nope"}'

    r = server.http.post("/api/runs", content=small(), headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "preset"], r.text


def test_a_bad_protocol_version_is_an_error_and_4400_not_http_403(server):
    """Before: the handshake was refused with HTTP 403."""

    async def main():
        async with connect(f"{server.ws_base}/ws/runs/nope?v=abc") as ws:
            err = json.loads(await ws.recv())
            await ws.wait_closed()
            return err, ws.close_code

    err, code = asyncio.run(main())
    assert err["type"] == "error" and err["code"] == "unsupported_protocol" and code == 4400, (err, code)


def test_a_dropped_slow_client_has_its_connection_closed_within_a_second(server):
    """Before: the server closed a dropped client with a close frame that could never get
    through its full send buffer, and held the connection (and ~2 MB of buffers) until the
    keep-alive gave up, up to 55 s later."""
    r = server.http.post(
        "/api/runs", json={"preset": DEMO, "overrides": {"duration": 600}, "speed": 20, "frame_rate": 120}
    )
    assert r.status_code == 201, r.text
    run = r.json()

    async def main() -> tuple[float, list[tuple[str, int]]]:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", server.port))
        client_port = sock.getsockname()[1]
        slow = await connect(
            f"{server.ws_base}/ws/runs/{run['id']}", sock=sock, max_queue=1, compression=None
        )
        assert json.loads(await slow.recv())["type"] == "hello"
        # ... and never reads again: wait until the server has given up on it
        wait_for(lambda: server.http.get(f"/api/runs/{run['id']}").json()["progress"]["clients"] == 0, 60)
        dropped = time.monotonic()
        while _held(states := _tcp_states(server.port, client_port)) and time.monotonic() - dropped < 5:
            await asyncio.sleep(0.02)
        held_s = time.monotonic() - dropped
        slow.transport.abort()
        return held_s, states

    held_s, states = asyncio.run(main())
    assert not _held(states) and held_s < 1.0, (held_s, states)
    assert "dropped a websocket client" in server.log()
    server.http.delete(f"/api/runs/{run['id']}")


def test_a_text_frame_that_is_not_utf8_is_closed_with_1007_as_rfc_6455_requires(server):
    """The one bad input after which the socket may not stay open: the websocket protocol
    itself says to fail the connection (1007), before any of the app's code sees it. Other
    connections are not affected."""

    async def main():
        r = server.http.post(
            "/api/runs", json={"preset": DEMO, "overrides": {"duration": 60}, "paused": True}
        )
        run_id = r.json()["id"]
        url = server.ws_url(f"/ws/runs/{run_id}")  # with the run's token: both may control it
        async with connect(url) as bad, connect(url) as good:
            assert json.loads(await bad.recv())["type"] == "hello"
            assert json.loads(await good.recv())["type"] == "hello"
            await bad.send(b'{"type": "pause", "id": "\xff"}', text=True)
            await bad.wait_closed()
            await good.send(json.dumps({"type": "resume", "id": "after"}))
            while (m := json.loads(await good.recv()))["type"] != "ack":
                pass
        server.http.delete(f"/api/runs/{run_id}")
        return bad.close_code, m

    code, ack = asyncio.run(main())
    assert code == 1007 and ack["id"] == "after", (code, ack)
