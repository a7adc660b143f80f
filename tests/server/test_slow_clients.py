"""Issue 25, item 1: slow and idle clients against a real server (``python -m auv_ppc serve``,
uvicorn on an ephemeral port, real sockets). Before: 300 sockets each (slow body, slow
headers, bare connect) were all still open after 40 s, and enough of them used up the file
descriptors until ``/api/health`` no longer answered.

The attacker binds its sockets to other loopback addresses (127.0.0.2 ...: all of 127/8 is
this machine on Linux), so the per-address cap is seen apart from the test's own client on
127.0.0.1. Nothing here is timed: every wait is for an event (a socket closed by the server,
a line in the log), with a deadline only so that a failure cannot hang. Health latency under
these attacks is a figure of ``python -m auv_ppc.bench.attacks --slow-clients``.
"""

from __future__ import annotations

import errno
import re
import select
import socket
import time

import httpx
import pytest

from .conftest import ServerProcess, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

REFUSAL_LINE = re.compile(r"connections refused or closed in the last [\d.]+ s: (.*)")
COUNT = re.compile(
    r"(\d+) (over max_connections_per_address|over max_connections|headers not in|body not in)"
)


def _server(tmp_path_factory, name: str, **env) -> ServerProcess:
    tmp = tmp_path_factory.mktemp(name)
    s = ServerProcess(
        tmp / "data",
        tmp / "server.log",
        workers=1,
        warmup="false",
        dashboard="false",
        log_level="warning",
        **env,
    )
    s.wait_ready()
    return s


def _connect(port: int, source: str, first: bytes = b"") -> socket.socket:
    sock = socket.socket()
    sock.bind((source, 0))
    sock.connect(("127.0.0.1", port))
    if first:
        sock.sendall(first)
    sock.setblocking(False)
    return sock


def _outcome(sock: socket.socket) -> str | None:
    """What the server did to this socket so far: None (still open, nothing sent),
    ``"reset"`` (closed without a word: a reset or an end of file) or the first line it
    wrote before closing."""
    readable, _, _ = select.select([sock], [], [], 0)
    if not readable:
        return None
    try:
        data = sock.recv(4096)
    except ConnectionResetError:
        return "reset"
    except BlockingIOError:
        return None
    if not data:
        return "reset"
    return data.split(b"\r\n", 1)[0].decode(errors="replace")


def _refusal_counts(log: str) -> tuple[dict[str, int], list[str]]:
    """The counts of every refusal-log line, summed by cause, and the lines' timestamps."""
    totals: dict[str, int] = {}
    stamps = []
    for line in log.splitlines():
        m = REFUSAL_LINE.search(line)
        if not m:
            continue
        stamps.append(line[:23])  # logging's asctime: "2026-12-23 21:05:16,123"
        for n, cause in COUNT.findall(m.group(1)):
            totals[cause] = totals.get(cause, 0) + int(n)
    return totals, stamps


def _at_most_one_a_second(stamps: list[str]) -> bool:
    times = [time.mktime(time.strptime(s[:19], "%Y-%m-%d %H:%M:%S")) + int(s[20:23]) / 1000 for s in stamps]
    return all(b - a >= 0.99 for a, b in zip(times, times[1:]))  # asctime keeps milliseconds


@pytest.fixture(scope="module")
def capped(tmp_path_factory):
    s = _server(
        tmp_path_factory,
        "capped",
        max_connections_per_address=50,
        max_connections=120,
        header_read_timeout_s=120,
        body_read_timeout_s=120,
    )
    yield s
    s.stop()


@pytest.fixture(scope="module")
def timed(tmp_path_factory):
    s = _server(
        tmp_path_factory,
        "timed",
        max_connections_per_address=1000,
        header_read_timeout_s=1.5,
        body_read_timeout_s=1.5,
    )
    yield s
    s.stop()


def test_connections_beyond_the_caps_are_reset_and_health_still_answers(capped):
    socks = [_connect(capped.port, "127.0.0.2") for _ in range(300)]
    try:
        # the 250 beyond max_connections_per_address are reset as they are accepted
        wait_for(lambda: sum(_outcome(s) == "reset" for s in socks) == 250, 60, 0.05, "250 resets")
        assert sum(_outcome(s) is None for s in socks) == 50  # the 50 within it are held
        # another address is not held up by this one's sockets
        assert capped.http.get("/api/health").status_code == 200
        # the total cap: 50 more from a second address fit, then only 20 from a third
        more = [_connect(capped.port, "127.0.0.3") for _ in range(50)]
        third = [_connect(capped.port, "127.0.0.4") for _ in range(50)]
        socks += more + third
        # (30, or 31 while the test client's kept-alive connection still holds a place)
        wait_for(lambda: sum(_outcome(s) == "reset" for s in third) >= 30, 60, 0.05, "30 resets")
        assert all(_outcome(s) is None for s in more)
        # at the total cap even the health check is refused: the cap is hard, below the
        # descriptors the process has (nothing is accepted that could not be served)
        with httpx.Client(base_url=capped.base, timeout=10) as fresh:
            with pytest.raises(httpx.TransportError):
                fresh.get("/api/health")
    finally:
        for s in socks:
            s.close()
    # the places are given back as the sockets close
    wait_for(lambda: _health_ok(capped), 60, 0.05, "health once the sockets are closed")

    def logged():
        totals, stamps = _refusal_counts(capped.log())
        return (
            totals.get("over max_connections_per_address") == 250
            and totals.get("over max_connections", 0) >= 31
        )

    wait_for(logged, 30, 0.1, "every refusal counted in the log")
    _, stamps = _refusal_counts(capped.log())
    assert len(stamps) < 281 and _at_most_one_a_second(stamps), stamps  # gathered, not one a refusal
    assert "(127.0.0.2: " in capped.log()  # each line names who was refused


def _health_ok(server: ServerProcess) -> bool:
    try:
        with httpx.Client(base_url=server.base, timeout=10) as fresh:
            return fresh.get("/api/health").status_code == 200
    except httpx.TransportError:
        return False


def test_slow_headers_slow_bodies_and_bare_sockets_are_closed_and_health_answers(timed):
    head = b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n"
    body_head = (
        b"POST /api/runs HTTP/1.1\r\nHost: 127.0.0.1\r\ncontent-type: application/json\r\n"
        b"content-length: 1000\r\n\r\n{"
    )
    bare = [_connect(timed.port, "127.0.0.2") for _ in range(100)]
    slow_head = [_connect(timed.port, "127.0.0.2", head) for _ in range(100)]
    slow_body = [_connect(timed.port, "127.0.0.2", body_head) for _ in range(100)]
    trickling = slow_head + slow_body
    outcomes: dict[int, str] = {}
    health = []
    deadline = time.monotonic() + 120
    try:
        while len(outcomes) < 300:
            assert time.monotonic() < deadline, f"{300 - len(outcomes)} of 300 sockets still open"
            for s in bare + trickling:
                if id(s) in outcomes:
                    continue
                seen = _outcome(s)
                if seen is None and s in trickling:  # one byte more: never a whole header or body
                    try:
                        s.send(b"x" if s in slow_head else b" ")
                    except OSError as exc:
                        seen = "reset" if exc.errno in (errno.EPIPE, errno.ECONNRESET) else str(exc)
                if seen is not None:
                    outcomes[id(s)] = seen
            if len(health) < 5:  # the attack is on: health still answers
                health.append(timed.http.get("/api/health").status_code)
            time.sleep(0.2)
    finally:
        for s in bare + trickling:
            s.close()
    assert health == [200] * 5
    timeout = "HTTP/1.1 408 Request Timeout"
    assert [outcomes[id(s)] for s in bare] == ["reset"] * 100  # closed, as nothing was asked
    assert [outcomes[id(s)] for s in slow_head] == [timeout] * 100
    assert [outcomes[id(s)] for s in slow_body] == ["reset"] * 100

    def logged():
        totals, _ = _refusal_counts(timed.log())
        return totals.get("headers not in") == 200 and totals.get("body not in") == 100

    wait_for(logged, 30, 0.1, "the timeouts counted in the log")
    _, stamps = _refusal_counts(timed.log())
    assert _at_most_one_a_second(stamps), stamps
    log = timed.log()
    assert "Traceback" not in log and "Exception in ASGI" not in log, log[-4000:]
    # a client that sends its request in time is served as before, on a kept-alive connection
    with httpx.Client(base_url=timed.base, timeout=10) as fresh:
        assert [fresh.get("/api/health").status_code for _ in range(3)] == [200] * 3
