"""What the listening socket of ``auv-ppc serve`` accepts: connection caps and read timeouts.

uvicorn bounds none of this (its ``limit_concurrency`` answers 503 to a *request* once too
many are open, so a socket that never sends one still holds a file descriptor; its keep-alive
timer stops at the first byte), so the serve command hands uvicorn the protocol classes built
here (``guarded_protocols``):

* **caps**: at most ``max_connections_per_address`` open connections from one peer address
  and ``max_connections`` in all (kept below the file-descriptor limit: ``connection_budget``).
  A connection over a cap is reset as soon as it is accepted, before it is read, so it holds
  its descriptor for no longer than the accept;
* **read timeouts**: a request's line and headers must have arrived ``header_read_timeout_s``
  after the connection opened (on a kept-alive one: after the next request's first byte,
  the idle time before it being uvicorn's ``timeout_keep_alive``): else the connection is
  closed, with a 408 if part of a request had come; its body must have arrived ``body_read_timeout_s`` after
  its headers: else the connection is closed (the app sees the client disconnect).
  A websocket, once upgraded, has no read timeout (its pings are uvicorn's).

Every refusal and timeout is counted and logged by ``RefusalLog``: at most one line a second,
with the counts since the last line, by cause and address, so that an attack is visible
without filling the disk (asyncio's "socket.accept() out of system resource" once wrote
112 MB in 12 s).

**Accepts a turn**: asyncio accepts as many connections in one turn of the event loop as the
listening socket's backlog (it is handed uvicorn's ``backlog`` for both), and runs each
one's protocol set-up before it reads anything else. At uvicorn's 2,048, a flood of 10,000
sockets held the loop for up to 550 ms a turn, and ``/api/health`` on a kept-alive
connection waited behind it. :func:`serving` makes a uvicorn server that accepts
``ACCEPTS_PER_TURN`` a turn, and gives the kernel's queue its ``LISTEN_BACKLOG`` back once
asyncio listens.

Which thread: all of it runs on the event loop (protocol callbacks and timers); no locks.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import resource
import socket
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger("auv_ppc.connections")

#: descriptors kept for the server's own use below the limit: the databases and their
#: journals, the worker processes' pipes, the dashboard's viser server, exports' readers
FD_RESERVE = 256
#: descriptors one connection may hold: its socket, and for a dashboard websocket the
#: relay's connection to the viser server, whose server end is in this process too
FDS_PER_CONNECTION = 3
#: the least time between two lines of the refusal log, s
LOG_INTERVAL_S = 1.0
#: addresses named per cause in one line of the refusal log
LOG_ADDRESSES = 3

#: connections the kernel queues on the listening socket before they are accepted
#: (uvicorn's default backlog)
LISTEN_BACKLOG = 2048
#: connections accepted in one turn of the event loop; each then costs the loop its protocol's
#: set-up (0.1-0.3 ms), so a turn spends at most about 10 ms on a flood of them
ACCEPTS_PER_TURN = 32

#: the causes counted, and how a line of the log says them (the setting that decided)
CAUSES = {
    "per_address": "over max_connections_per_address",
    "total": "over max_connections",
    "header_timeout": "headers not in within header_read_timeout_s",
    "body_timeout": "body not in within body_read_timeout_s",
}

_TIMEOUT_BODY = b"the request's line and headers did not arrive in time (header_read_timeout_s)\n"
#: what a connection whose headers are late gets before it is closed
REQUEST_TIMEOUT_RESPONSE = (
    b"HTTP/1.1 408 Request Timeout\r\n"
    b"content-type: text/plain; charset=utf-8\r\n"
    b"connection: close\r\n"
    b"content-length: " + str(len(_TIMEOUT_BODY)).encode() + b"\r\n\r\n" + _TIMEOUT_BODY
)


def raise_fd_limit() -> int:
    """Raise this process's soft limit of open files (RLIMIT_NOFILE) to its hard limit, and
    return the soft limit now in force (unchanged where raising it is refused)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or hard > soft:
        target = hard if hard != resource.RLIM_INFINITY else max(soft, 1 << 20)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError):
            pass
    return soft


def connection_budget(max_connections: int, fd_limit: int) -> int:
    """The total cap in force: ``max_connections``, lowered so that every connection at its
    most (``FDS_PER_CONNECTION``) and the server's own ``FD_RESERVE`` fit in ``fd_limit``;
    at least 1."""
    return max(1, min(max_connections, (fd_limit - FD_RESERVE) // FDS_PER_CONNECTION))


@dataclass
class RefusalLog:
    """Counts refused and timed-out connections and logs them at most once per
    ``interval_s``: the first at once, later ones gathered into the next line.

    ``now`` and ``call_later`` are the event loop's (a fake clock in tests)."""

    now: Callable[[], float]
    call_later: Callable[[float, Callable[[], None]], Any]
    interval_s: float = LOG_INTERVAL_S
    logger: logging.Logger = log
    counts: Counter[str] = field(default_factory=Counter)
    addresses: dict[str, Counter[str]] = field(default_factory=dict)
    limits: dict[str, float] = field(default_factory=dict)
    _last: float | None = None
    _scheduled: bool = False
    _since: float | None = None

    def note(self, cause: str, address: str, limit: float) -> None:
        """One connection refused or closed for ``cause`` (a key of ``CAUSES``), whose
        setting is ``limit``."""
        if self._since is None:
            self._since = self.now()
        self.counts[cause] += 1
        self.addresses.setdefault(cause, Counter())[address] += 1
        self.limits[cause] = limit
        if self._scheduled:
            return
        now = self.now()
        if self._last is None or now - self._last >= self.interval_s:
            self.flush()
        else:
            self._scheduled = True
            self.call_later(self._last + self.interval_s - now, self._scheduled_flush)

    def _scheduled_flush(self) -> None:
        self._scheduled = False
        self.flush()

    def flush(self) -> None:
        """Log what was counted since the last line (nothing if nothing was)."""
        if not self.counts:
            return
        now = self.now()
        since = self._since if self._since is not None else now
        parts = []
        for cause, n in self.counts.most_common():
            top = ", ".join(f"{a}: {k}" for a, k in self.addresses[cause].most_common(LOG_ADDRESSES))
            more = len(self.addresses[cause]) - LOG_ADDRESSES
            top += f", {more} more addresses" if more > 0 else ""
            parts.append(f"{n} {CAUSES[cause]} = {self.limits[cause]:g} ({top})")
        self.logger.warning(
            "connections refused or closed in the last %.1f s: %s", max(now - since, 0.0), "; ".join(parts)
        )
        self.counts.clear()
        self.addresses.clear()
        self._last = now
        self._since = None


@dataclass
class ConnectionGate:
    """Open connections by peer address, against the two caps."""

    max_total: int
    max_per_address: int
    by_address: Counter[str] = field(default_factory=Counter)
    total: int = 0

    def admit(self, address: str) -> str | None:
        """Take a place for a new connection from ``address``; None if taken, else the cause
        of the refusal (``"per_address"``, ``"total"``)."""
        if self.by_address[address] >= self.max_per_address:
            return "per_address"
        if self.total >= self.max_total:
            return "total"
        self.by_address[address] += 1
        self.total += 1
        return None

    def release(self, address: str) -> None:
        """Give back the place of a connection from ``address`` that has closed."""
        self.by_address[address] -= 1
        if self.by_address[address] <= 0:
            del self.by_address[address]
        self.total -= 1


@dataclass(frozen=True)
class Limits:
    """The settings the listener enforces (from ``server.settings.Settings``)."""

    max_connections: int
    max_connections_per_address: int
    header_read_timeout_s: float
    body_read_timeout_s: float


def peer_address(transport: asyncio.BaseTransport) -> str:
    """The peer's host (an IP address; ``"unix"`` for a socket without one)."""
    peer = transport.get_extra_info("peername")
    if isinstance(peer, tuple) and peer:
        return str(peer[0])
    return "unix"


def no_delay(transport: asyncio.BaseTransport) -> None:
    """Send each write at once (TCP_NODELAY). asyncio sets it only on sockets whose protocol
    number is IPPROTO_TCP, and uvicorn's listening socket says 0, so its connections kept
    Nagle's algorithm: h11 writes a response's head and body apart, the body waited for the
    client to acknowledge the head, and a client on a kept-alive connection delays that
    acknowledgement up to 40 ms. Every request after a connection's first took 40 ms more."""
    sock = transport.get_extra_info("socket")
    if sock is not None and sock.family in (socket.AF_INET, socket.AF_INET6):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class _Slot:
    """A connection's place in the gate, given back once (by whichever protocol, HTTP or the
    websocket it was upgraded to, sees the connection lost)."""

    __slots__ = ("_gate", "address", "_held")

    def __init__(self, gate: ConnectionGate, address: str):
        self._gate, self.address, self._held = gate, address, True

    def release(self) -> None:
        if self._held:
            self._held = False
            self._gate.release(self.address)


def guarded_protocols(
    limits: Limits, ws_base: type[asyncio.Protocol] | None
) -> tuple[type[Any], type[Any] | None]:
    """uvicorn's h11 HTTP protocol and ``ws_base`` (its websocket protocol), subclassed to
    enforce ``limits`` over one shared gate: pass them as ``uvicorn.Config(http=..., ws=...)``.
    Built per server (each has its own gate and log); the first call's loop is the one used."""
    import h11
    from uvicorn.protocols.http.h11_impl import H11Protocol

    gate = ConnectionGate(limits.max_connections, limits.max_connections_per_address)
    refusals: list[RefusalLog] = []  # made on the loop, at the first connection

    def refusal_log(loop: asyncio.AbstractEventLoop) -> RefusalLog:
        if not refusals:
            refusals.append(RefusalLog(now=loop.time, call_later=loop.call_later))
        return refusals[0]

    ws_parent: type[asyncio.Protocol] = ws_base or asyncio.Protocol

    class GuardedWebSocket(ws_parent):  # type: ignore[valid-type,misc]
        """The websocket protocol, giving back its connection's place when it is lost."""

        guard_slot: _Slot | None = None

        def connection_lost(self, exc: Exception | None) -> None:
            try:
                super().connection_lost(exc)
            finally:
                if self.guard_slot is not None:
                    self.guard_slot.release()

    class GuardedH11(H11Protocol):
        """h11 with the caps at connection_made and a read clock per request."""

        guard_slot: _Slot | None = None
        guard_refused = False
        guard_clock: asyncio.TimerHandle | None = None
        guard_clock_kind: str | None = None
        #: after a response, until the next request's first byte: uvicorn's keep-alive
        #: timer bounds that idle time, and no read clock runs
        guard_idle = False
        #: a byte of the request awaited has arrived (a late one then gets a 408)
        guard_partial = False
        #: the connection is a websocket's now: no read clock (one armed here, after the
        #: upgrade, closed the shared transport under the dashboard's websocket after
        #: header_read_timeout_s, and its tab reconnected as a new session)
        guard_upgraded = False

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            address = peer_address(transport)
            cause = gate.admit(address)
            if cause is not None:
                self.guard_refused = True
                limit = limits.max_connections_per_address if cause == "per_address" else gate.max_total
                refusal_log(self.loop).note(cause, address, limit)
                transport.abort()  # a reset: the descriptor is freed now, nothing is read
                return
            self.guard_slot = _Slot(gate, address)
            no_delay(transport)
            super().connection_made(transport)
            self._guard_rearm()

        def connection_lost(self, exc: Exception | None) -> None:
            if self.guard_refused:
                return  # uvicorn never saw this connection
            self._guard_stop()
            try:
                super().connection_lost(exc)
            finally:
                if self.guard_slot is not None:
                    self.guard_slot.release()

        def data_received(self, data: bytes) -> None:
            self.guard_idle, self.guard_partial = False, True
            super().data_received(data)
            self._guard_rearm()

        def on_response_complete(self) -> None:
            self.guard_idle, self.guard_partial = True, False
            super().on_response_complete()
            self._guard_rearm()

        def handle_websocket_upgrade(self, event: Any) -> None:
            self.guard_upgraded = True
            self._guard_stop()
            super().handle_websocket_upgrade(event)
            upgraded = self.transport.get_protocol()
            if isinstance(upgraded, GuardedWebSocket) and self.guard_slot is not None:
                upgraded.guard_slot, self.guard_slot = self.guard_slot, None  # its place now
            elif self.guard_slot is not None:  # a protocol that cannot give it back: free it now
                self.guard_slot.release()
                self.guard_slot = None

        # --- the read clock ---------------------------------------------------------------

        def _guard_rearm(self) -> None:
            """The clock that fits the request's state: headers awaited, body awaited, none
            (the app has the request, or the connection closes)."""
            if self.guard_upgraded or self.transport is None or self.transport.is_closing():
                self._guard_stop()
                return
            state = self.conn.their_state
            kind: str | None = None
            if (
                state is h11.IDLE
                and not self.guard_idle
                and (self.cycle is None or self.cycle.response_complete)
            ):
                kind = "header_timeout"
            elif state is h11.SEND_BODY:
                kind = "body_timeout"
            if kind == self.guard_clock_kind:
                return
            self._guard_stop()
            if kind is not None:
                delay = (
                    limits.header_read_timeout_s if kind == "header_timeout" else limits.body_read_timeout_s
                )
                self.guard_clock_kind = kind
                self.guard_clock = self.loop.call_later(delay, self._guard_timed_out, kind, delay)

        def _guard_stop(self) -> None:
            if self.guard_clock is not None:
                self.guard_clock.cancel()
            self.guard_clock, self.guard_clock_kind = None, None

        def _guard_timed_out(self, kind: str, delay: float) -> None:
            self.guard_clock, self.guard_clock_kind = None, None
            if self.transport is None or self.transport.is_closing():
                return
            address = self.guard_slot.address if self.guard_slot is not None else "?"
            refusal_log(self.loop).note(kind, address, delay)
            if kind == "header_timeout":
                if self.guard_partial:  # part of a request: say why it is not answered
                    self.transport.write(REQUEST_TIMEOUT_RESPONSE)
                self.transport.close()
            else:  # the app is reading the body: it sees the client go
                self.transport.abort()

    return GuardedH11, (GuardedWebSocket if ws_base is not None else None)


def uvicorn_protocols(limits: Limits) -> dict[str, Any]:
    """``uvicorn.Config``'s ``http`` and ``ws`` arguments that enforce ``limits``: h11 (what
    uvicorn's ``auto`` picks without httptools) and the websocket protocol ``auto`` picks."""
    from uvicorn.protocols.websockets.auto import AutoWebSocketsProtocol

    ws_base = AutoWebSocketsProtocol if isinstance(AutoWebSocketsProtocol, type) else None
    http, ws = guarded_protocols(limits, ws_base)
    return {"http": http, "ws": ws if ws is not None else "none"}


def serving(config: Any) -> Any:
    """A ``uvicorn.Server`` for ``config`` that accepts at most ``ACCEPTS_PER_TURN``
    connections a turn of the loop, with the kernel's queue of the sockets it is run on
    (``run(sockets=...)``, as serve does) still ``LISTEN_BACKLOG`` long (module docstring,
    "Accepts a turn"). ``config`` is a ``uvicorn.Config``; its ``backlog`` is set here."""
    import uvicorn

    class Server(uvicorn.Server):
        async def startup(self, sockets: list[socket.socket] | None = None) -> None:
            await super().startup(sockets)
            for sock in sockets or []:  # asyncio listened with the accepts a turn
                sock.listen(LISTEN_BACKLOG)

    config.backlog = ACCEPTS_PER_TURN
    return Server(config)
