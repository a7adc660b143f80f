"""Per-client quotas: who a client is, how fast it may start runs, and the export slots.

:func:`client_key` is the one place that decides who a request comes from: a hash of the
token it presents (``Authorization: Bearer``, the start URL's cookie, or ``?token=`` on a
websocket handshake: :func:`server.security.presented_token`) if the server knows that
token, else its peer address. Every quota keys on what it returns.

Everything here is used from the event loop only (no locks) and keeps bounded state: a
client's bucket is forgotten once it has refilled, when there are many.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from starlette.requests import HTTPConnection

from server.exceptions import LimitExceeded
from server.security import identity

#: more remembered buckets than this, and the full ones (which say nothing) are forgotten
MAX_BUCKETS = 10_000


def client_key(conn: HTTPConnection) -> str:
    """Who a request (or a websocket handshake) comes from, as a quota key.

    ``user:NAME`` for a user's token (:mod:`server.users`), ``token:<sha256 prefix>`` of
    the server's or the admin's token (:func:`server.security.identity`; the token itself
    is never kept), else ``addr:<peer address>`` (``addr:unknown`` without one). So each user
    is a client of their own, the holders of the shared tokens are at most two more, and on
    an open (loopback) server a bearer token it never issued names no one: a fresh one per
    request is still its address, and its quotas.
    """
    known = identity(conn.scope)
    if known is not None:
        return known
    peer = conn.client.host if conn.client is not None else "unknown"
    return f"addr:{peer}"


def owner_of(client: str | None) -> str | None:
    """The user a client key names (``user:NAME`` -> NAME), None for any other client: only a
    user owns what they start (the holders of a shared token or an address are not one person)."""
    if client is None or not client.startswith("user:"):
        return None
    return client.partition(":")[2]


def who(client: str) -> str:
    """A client key as a sentence names it (no token hash in messages)."""
    kind, _, rest = client.partition(":")
    if kind == "token":
        return "this token"
    return f"user {rest}" if kind == "user" else f"address {rest}"


class CreationRate:
    """A token bucket per client: ``burst`` runs at once, refilled at ``per_minute``."""

    def __init__(self, per_minute: float, burst: int, clock: Callable[[], float] = time.monotonic):
        self.rate = per_minute / 60.0  # runs per second
        self.burst = float(burst)
        self.clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}  # client -> (tokens, at)

    def _level(self, client: str, now: float) -> float:
        tokens, at = self._buckets.get(client, (self.burst, now))
        return min(self.burst, tokens + (now - at) * self.rate)

    def check(self, client: str, n: int) -> None:
        """LimitExceeded (with the seconds until ``n`` runs fit) if ``client`` may not start
        ``n`` runs now. Takes nothing: :meth:`take` does, once the runs are accepted."""
        now = self.clock()
        level = self._level(client, now)
        if n > self.burst:
            raise LimitExceeded(
                f"{n} runs at once are more than one client may start together "
                f"(creation_burst = {self.burst:g})",
                limit="creation_burst",
                retry_after=None,
            )
        if level + 1e-9 < n:
            wait = (n - level) / self.rate
            raise LimitExceeded(
                f"{who(client)} has started runs faster than {self.rate * 60:g} a minute "
                f"(max_creations_per_minute, bursts of {self.burst:g}); try again in {math.ceil(wait)} s",
                limit="max_creations_per_minute",
                retry_after=wait,
            )

    def take(self, client: str, n: int) -> None:
        now = self.clock()
        self._buckets[client] = (self._level(client, now) - n, now)
        if len(self._buckets) > MAX_BUCKETS:
            self._buckets = {c: b for c, b in self._buckets.items() if self._level(c, now) < self.burst}

    def level(self, client: str) -> float:
        """Runs ``client`` may start at once now."""
        return self._level(client, self.clock())


class Slots:
    """At most ``limit`` holders at once (the concurrent exports); refused beyond."""

    def __init__(self, limit: int, setting: str, what: str, doing: str = "streaming"):
        self.limit = limit
        self.setting = setting
        self.what = what
        self.doing = doing  # what a holder does, for the refusal's sentence
        self.held = 0

    def acquire(self) -> Callable[[], None]:
        """Take a slot (LimitExceeded if none is free); returns its release, safe to call twice."""
        if self.held >= self.limit:
            raise LimitExceeded(
                f"the server is {self.doing} {self.held} {self.what} already, the most it allows at once "
                f"({self.setting} = {self.limit}); try again in a few seconds",
                limit=self.setting,
                retry_after=2.0,
            )
        self.held += 1
        released = False

        def release() -> None:
            nonlocal released
            if not released:
                released = True
                self.held -= 1

        return release
