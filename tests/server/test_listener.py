"""The listener's parts alone (server.listener): the connection gate, the refusal log's rate
limit on a fake clock, the file-descriptor budget. The attacks themselves, against a real
uvicorn, are in test_slow_clients.py."""

from __future__ import annotations

import logging
import resource

import pytest

from server import listener
from server.listener import ConnectionGate, RefusalLog
from server.settings import Settings


class FakeLoop:
    """A clock that moves only when told, and the timers it fires."""

    def __init__(self) -> None:
        self.t = 100.0
        self.timers: list[tuple[float, object]] = []

    def time(self) -> float:
        return self.t

    def call_later(self, delay: float, fn) -> None:
        self.timers.append((self.t + delay, fn))

    def advance(self, dt: float) -> None:
        self.t += dt
        due = [(at, fn) for at, fn in self.timers if at <= self.t]
        self.timers = [(at, fn) for at, fn in self.timers if at > self.t]
        for _, fn in due:
            fn()  # type: ignore[operator]


def test_the_gate_caps_each_address_and_the_total_and_gives_places_back():
    gate = ConnectionGate(max_total=5, max_per_address=3)
    assert [gate.admit("a") for _ in range(4)] == [None, None, None, "per_address"]
    assert [gate.admit("b") for _ in range(3)] == [None, None, "total"]
    assert gate.total == 5 and gate.by_address == {"a": 3, "b": 2}
    gate.release("a")
    assert gate.admit("c") is None and gate.admit("c") == "total"
    for address in ("a", "a", "b", "b", "c"):
        gate.release(address)
    assert gate.total == 0 and not gate.by_address  # no address is remembered once it has gone


def test_the_refusal_log_writes_a_line_a_second_at_most_and_loses_no_count(caplog):
    loop = FakeLoop()
    log = RefusalLog(now=loop.time, call_later=loop.call_later, logger=logging.getLogger("test.refusals"))
    with caplog.at_level(logging.WARNING, logger="test.refusals"):
        log.note("per_address", "10.0.0.1", 128)  # the first is told at once
        assert len(caplog.records) == 1
        for i in range(2500):  # a flood within the same second: gathered, not written
            log.note("per_address", f"10.0.0.{2 + i % 4}", 128)
            if i % 500 == 0:
                log.note("header_timeout", "10.0.0.9", 10)
                loop.advance(0.1)
        assert len(caplog.records) == 1 and len(loop.timers) == 1
        loop.advance(1.0)
        assert len(caplog.records) == 2
        loop.advance(5.0)
        assert len(caplog.records) == 2  # nothing new, nothing written
    first, second = (r.getMessage() for r in caplog.records)
    assert "1 over max_connections_per_address = 128 (10.0.0.1: 1)" in first
    assert (
        "2500 over max_connections_per_address = 128 (10.0.0.2: 625, 10.0.0.3: 625, 10.0.0.4: 625" in second
    )
    assert "1 more addresses" in second
    assert "5 headers not in within header_read_timeout_s = 10 (10.0.0.9: 5)" in second


def test_the_total_cap_fits_the_descriptor_limit():
    assert listener.connection_budget(2048, 1 << 20) == 2048
    assert (
        listener.connection_budget(2048, 1024) == (1024 - listener.FD_RESERVE) // listener.FDS_PER_CONNECTION
    )
    assert listener.connection_budget(2048, 10) == 1


def test_the_soft_descriptor_limit_is_raised_to_the_hard_one():
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == soft:
        lower = max(hard // 2, 64)
        resource.setrlimit(resource.RLIMIT_NOFILE, (lower, hard))
    try:
        assert listener.raise_fd_limit() == hard == resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


@pytest.mark.parametrize(
    "name, value, words",
    [
        ("max_connections", 0, "greater than or equal to 1"),
        ("max_connections_per_address", 0, "greater than or equal to 1"),
        ("header_read_timeout_s", 0, "greater than 0"),
        ("body_read_timeout_s", 4000, "less than or equal to 3600"),
    ],
)
def test_connection_settings_refuse_values_out_of_range(name, value, words):
    from pydantic import ValidationError

    with pytest.raises(ValidationError) as info:
        Settings(**{name: value})
    assert name in str(info.value) and words in str(info.value)


def test_a_connection_sends_each_write_at_once():
    """uvicorn's listening socket gives its connections protocol number 0, on which asyncio
    does not set TCP_NODELAY: Nagle's algorithm held each response's body until the client
    acknowledged its head, which a client on a kept-alive connection delays up to 40 ms,
    so every request after a connection's first took 40 ms more (httpx: 43 ms a health
    check, curl on fresh connections 2-3 ms). The guarded protocol turns Nagle off."""
    import asyncio
    import socket

    import uvicorn
    from uvicorn.server import ServerState

    async def app(scope, receive, send) -> None:  # never called: no request is sent
        raise AssertionError("no request was sent")

    limits = listener.Limits(
        max_connections=10, max_connections_per_address=10, header_read_timeout_s=5, body_read_timeout_s=5
    )
    http, _ = listener.guarded_protocols(limits, None)
    config = uvicorn.Config(app, http=http, ws="none", lifespan="off", log_level="warning")
    config.load()
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)  # as uvicorn binds: proto 0
    server.bind(("127.0.0.1", 0))
    server.listen()
    client = socket.create_connection(server.getsockname())
    conn, _ = server.accept()

    async def made() -> int:
        loop = asyncio.get_running_loop()
        protocol = http(config=config, server_state=ServerState(), app_state={}, _loop=loop)
        transport, _ = await loop.connect_accepted_socket(lambda: protocol, conn)
        try:
            return conn.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        finally:
            transport.close()

    try:
        assert asyncio.run(made()) != 0
    finally:
        client.close()
        server.close()


def test_serve_accepts_a_few_connections_a_turn_and_keeps_the_kernel_queue_long():
    """asyncio accepts as many connections in one turn of the loop as the backlog it is
    given, and uvicorn gives it 2,048: a flood of 10,000 sockets held the loop for up to
    550 ms a turn, and a kept-alive health check waited behind it. serve's server accepts
    ACCEPTS_PER_TURN a turn, and the kernel still queues LISTEN_BACKLOG: here 150 connections
    wait before the server starts and 350 more complete while it has not run a turn, then
    every turn of the loop sets up no more than ACCEPTS_PER_TURN of them."""
    import asyncio
    import socket

    import uvicorn

    from auv_ppc.cli import _listen

    async def app(scope, receive, send) -> None:  # never called: no request is sent
        raise AssertionError("no request was sent")

    sock = _listen("127.0.0.1", 0)
    address = sock.getsockname()
    clients = [socket.create_connection(address, timeout=5) for _ in range(150)]
    config = uvicorn.Config(app, lifespan="off", log_level="warning", ws="none")
    config.load()
    made: list[int] = []

    class Counted(config.http_protocol_class):  # type: ignore[misc,name-defined]
        def __init__(self, *args, **kwargs) -> None:
            made.append(1)
            super().__init__(*args, **kwargs)

    config.http_protocol_class = Counted
    server = listener.serving(config)

    async def turns() -> list[int]:
        server.lifespan = config.lifespan_class(config)  # as uvicorn's serve() sets it up
        await server.startup(sockets=[sock])
        for _ in range(350):  # the loop runs no turn meanwhile: these wait in the kernel's queue
            clients.append(socket.create_connection(address, timeout=5))
        seen = [len(made)]
        while len(made) < len(clients) and len(seen) < 10_000:
            await asyncio.sleep(0)  # one turn of the loop
            seen.append(len(made))
        for s in server.servers:
            s.close()
        for connection in list(server.server_state.connections):
            connection.shutdown()
        return seen

    try:
        seen = asyncio.run(turns())
    finally:
        for c in clients:
            c.close()
        sock.close()
    assert seen[-1] == 500, "not every waiting connection was accepted"
    per_turn = [b - a for a, b in zip(seen, seen[1:], strict=False)]
    assert max(per_turn) <= listener.ACCEPTS_PER_TURN, max(per_turn)
