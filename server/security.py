"""Who may talk to the server, and from which page: the ``Guard`` middleware (Jupyter's model).

Every HTTP request and websocket handshake passes these checks, in this order:

1. **Host** (DNS rebinding): the ``Host`` header must name the bind address, ``localhost``,
   ``127.0.0.1``, ``::1`` or one of ``allowed_hosts``; a server bound to every interface
   (``0.0.0.0``, ``::``) takes any Host unless ``allowed_hosts`` is set. Else 400.
2. **Token**, when the server has one (:attr:`Settings.token_required`: off loopback, or
   ``open_on_loopback`` off, or a token given): ``Authorization: Bearer <token>``, or the
   cookie the start URL ``/?token=...`` sets (that page load answers with the cookie and a
   redirect to the URL without the token), or ``?token=`` on a websocket handshake. Plain
   HTTP never takes ``?token=`` (it would stay in logs and the browser's history) except on
   that start page. ``/api/health`` is open (the container's health check). Else 401 with
   ``WWW-Authenticate: Bearer``.
3. **Origin**: a websocket handshake, or a state-changing request (POST, PUT, PATCH,
   DELETE), that carries an ``Origin`` must come from the server's own origin (the scheme
   and the request's Host) or one of ``allowed_origins``. Else 403. Clients that send no
   Origin (not browsers) pass: off loopback they need the token anyway.
4. **CSRF**: a state-changing request needs ``Content-Type: application/json``, which a
   page of another origin can only send after a CORS preflight that this server never
   grants; a form or text/plain post is refused with 415, bodiless ones (pause, DELETE) too.

A refused websocket handshake is answered with the same HTTP status and JSON body as a
request would be (the ASGI ``websocket.http.response`` extension, which uvicorn and the
test client have), else closed before it is accepted (uvicorn answers that with 403).

Whether a request carried the admin's token is left in its scope (:func:`is_admin`): that
token may control and delete every run. It is ``admin_token`` when that is set (then the
server token only lets a client in: it controls the runs it started, by their control
tokens, like anyone), else the server token itself (one user, Jupyter's model). The admin
token also lets a client in. The run capabilities (``X-Run-Token``) are the service's
(:meth:`server.service.RunService.authorize`). The token is compared in constant time.

A user's token (the users file, :mod:`server.users`) lets its holder in as the server token
does, and names them (:func:`user_name`, :func:`identity`); it is never the admin's. On an
open (loopback) server no token is needed, but a user's still names its holder.
"""

from __future__ import annotations

import hmac
import json
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

from starlette.requests import cookie_parser

from server.settings import ANY_HOSTS, LOOPBACK_HOSTS, Settings
from server.tokens import token_hash
from server.users import read_users

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

log = logging.getLogger("auv_ppc.security")

#: the cookie the start URL sets; its name ends with the server's port, so that two servers
#: on one machine (cookies do not tell ports apart) do not overwrite each other's
COOKIE_PREFIX = "auv_ppc_token"
#: paths open without the token: the health check of the container
OPEN_PATHS = frozenset({"/api/health"})
#: the one HTTP path where ``?token=`` is taken: the start URL, which turns it into the cookie
START_PATH = "/"
UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_IDENTITY_KEY = "auv_ppc.identity"
_USER_KEY = "auv_ppc.user"
_ADMIN_KEY = "auv_ppc.admin"


def cookie_name(scope: Scope) -> str:
    server = scope.get("server")
    port = server[1] if server and len(server) > 1 and server[1] else None
    return f"{COOKIE_PREFIX}_{port}" if port else COOKIE_PREFIX


def _header(scope: Scope, name: bytes) -> str | None:
    for k, v in scope.get("headers") or ():
        if k == name:
            return str(v.decode("latin-1"))
    return None


def _query(scope: Scope) -> list[tuple[str, str]]:
    raw = scope.get("query_string") or b""
    return parse_qsl(raw.decode("latin-1"), keep_blank_values=True)


def bearer(scope: Scope) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header, if any."""
    scheme, _, token = (_header(scope, b"authorization") or "").partition(" ")
    return token.strip() or None if scheme.lower() == "bearer" else None


def presented_token(scope: Scope) -> str | None:
    """The server token a request presents: its bearer token, else the start URL's cookie,
    else (a websocket handshake only) ``?token=``. Not checked here."""
    token = bearer(scope)
    if token is not None:
        return token
    cookies = cookie_parser(_header(scope, b"cookie") or "")
    token = cookies.get(cookie_name(scope)) or None
    if token is not None:
        return token
    if scope["type"] == "websocket":
        return next((v for k, v in _query(scope) if k == "token" and v), None)
    return None


def identity(scope: Scope) -> str | None:
    """Who the known token a request carried names (set by :class:`Guard`): ``user:NAME``
    for a user's token (:mod:`server.users`), ``token:<hash prefix>`` for the server's or
    the admin's; None if it carried none this server knows."""
    value = scope.get(_IDENTITY_KEY)
    return value if isinstance(value, str) else None


def user_name(scope: Scope) -> str | None:
    """The name of the user whose token a request carried (set by :class:`Guard`), or None."""
    value = scope.get(_USER_KEY)
    return value if isinstance(value, str) else None


def is_admin(scope: Scope) -> bool:
    """The request carried the admin's token (set by :class:`Guard`; False without one)."""
    return bool(scope.get(_ADMIN_KEY, False))


def same_secret(given: str | None, expected: str) -> bool:
    """``given == expected``, in time that does not depend on where they differ."""
    return given is not None and hmac.compare_digest(given.encode(), expected.encode())


def host_name(host: str) -> str:
    """The name of a Host header (``[::1]:8000`` -> ``::1``, ``Example.org:80`` -> ``example.org``)."""
    h = host.strip().lower()
    if h.startswith("["):
        return h[1 : h.index("]")] if "]" in h else h[1:]
    if h.count(":") == 1:
        return h.partition(":")[0]
    return h


_DEFAULT_PORTS = {"http": "80", "https": "443"}


def _netloc(netloc: str, scheme: str) -> str:
    """A host[:port] as an origin compares it: lower case, without the scheme's default port."""
    n = netloc.strip().lower()
    port = _DEFAULT_PORTS.get(scheme)
    return n[: -len(port) - 1] if port and n.endswith(":" + port) else n


def normalize_origin(origin: str) -> str:
    """``scheme://host[:port]`` in lower case, without a default port or a trailing slash."""
    parts = urlsplit(origin.strip())
    if not parts.scheme or not parts.netloc:
        return origin.strip().lower().rstrip("/")
    scheme = parts.scheme.lower()
    return f"{scheme}://{_netloc(parts.netloc, scheme)}"


def check_token(settings: Settings) -> None:
    """ValueError if the settings need a token and have none."""
    if settings.token_required and settings.token is None:
        raise ValueError(
            f"a server bound to {settings.host!r} (open_on_loopback={settings.open_on_loopback}) "
            "needs a token: set token (AUV_PPC_TOKEN, --token); auv-ppc serve generates one"
        )


class BadTokens:
    """Wrong tokens per address over the last minute: past ``limit``, that address is held
    off (every token check of it refused, the right token too, so a guess cannot be told
    right) until its oldest wrong try is a minute old."""

    WINDOW_S = 60.0

    def __init__(self, limit: int, clock: Callable[[], float] = time.monotonic):
        self.limit = limit
        self.clock = clock
        self._tries: dict[str, deque[float]] = {}

    def _recent(self, address: str, now: float) -> deque[float]:
        tries = self._tries.get(address)
        if tries is None:
            return deque()
        while tries and tries[0] <= now - self.WINDOW_S:
            tries.popleft()
        if not tries:
            del self._tries[address]
        return tries

    def held_off(self, address: str) -> float | None:
        """Seconds until ``address`` may try again, or None if it may now."""
        now = self.clock()
        tries = self._recent(address, now)
        if len(tries) < self.limit:
            return None
        return tries[-self.limit] + self.WINDOW_S - now

    def wrong(self, address: str) -> None:
        now = self.clock()
        self._recent(address, now)
        tries = self._tries.setdefault(address, deque())
        tries.append(now)
        while len(tries) > self.limit:  # what decides the wait is the last ``limit`` tries
            tries.popleft()
        if len(self._tries) > 100_000:  # a flood of addresses: forget the oldest
            self._tries.pop(next(iter(self._tries)))


class Guard:
    """ASGI middleware: Host, token, Origin and content-type checks (module docstring).

    ``settings.token`` must be set when :attr:`Settings.token_required` (``auv-ppc serve``
    generates one): a server that needs a token and has none would refuse everyone, so that
    is refused here, when the app is built.
    """

    def __init__(self, app: ASGIApp, settings: Settings):
        self.app = app
        check_token(settings)
        self.token = settings.token if settings.token_required else None
        self.admin_token = settings.admin_token
        self.users = read_users(settings.users_file)
        self.bad_tokens = BadTokens(settings.max_bad_tokens_per_minute)
        bind = settings.host.strip().strip("[]").lower()
        extra = [h.strip().lower() for h in settings.allowed_hosts if h.strip()]
        self.any_host = "*" in extra or (bind in ANY_HOSTS and not extra)
        self.hosts = frozenset([*LOOPBACK_HOSTS, *([bind] if bind not in ANY_HOSTS else []), *extra])
        self.domains = tuple(h for h in extra if h.startswith("."))
        origins = [normalize_origin(o) for o in settings.allowed_origins if o.strip()]
        self.any_origin = "*" in origins
        self.origins = frozenset(origins)

    # --- the checks ---------------------------------------------------------------------------

    def host_allowed(self, host: str) -> bool:
        if self.any_host:
            return True
        name = host_name(host)
        return name in self.hosts or any(name.endswith(d) or name == d[1:] for d in self.domains)

    def origin_allowed(self, origin: str, host: str) -> bool:
        if self.any_origin:
            return True
        o = normalize_origin(origin)
        if o in self.origins:
            return True
        parts = urlsplit(o)
        return parts.scheme in _DEFAULT_PORTS and parts.netloc == _netloc(host, parts.scheme)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        host = _header(scope, b"host")
        if host is None:
            return await deny(scope, receive, send, 400, "host: the request has no Host header")
        if not self.host_allowed(host):
            shown = host if len(host) <= 100 else host[:97] + "..."
            return await deny(
                scope,
                receive,
                send,
                400,
                f"host: {shown!r} is not a name of this server (allowed_hosts, --allowed-host, "
                "adds names besides the bind address and localhost)",
            )
        method = scope.get("method", "GET") if kind == "http" else "GET"
        path = scope.get("path", "")
        token = presented_token(scope)
        admin = self.admin_token is not None and same_secret(token, self.admin_token)
        user = None if admin else self.users.who(token)
        if self.token is not None and path not in OPEN_PATHS:
            address = scope["client"][0] if scope.get("client") else "unknown"
            wait = self.bad_tokens.held_off(address)
            if wait is not None:
                return await self._held_off(scope, receive, send, address, wait)
        # the start URL: a server with a token, or with users (whose page shows who they are,
        # from the cookie: an open server takes a user's start URL too)
        if (self.token is not None or self.users.by_hash) and kind == "http" and path == START_PATH:
            if method in ("GET", "HEAD"):
                query = _query(scope)
                given = next((v for k, v in query if k == "token"), None)
                if given is not None:
                    return await self._start(scope, receive, send, given, query)
        if self.token is not None:
            if not admin and user is None:
                entered = same_secret(token, self.token)
                if not entered and path not in OPEN_PATHS:
                    if token is not None:
                        self.bad_tokens.wrong(scope["client"][0] if scope.get("client") else "unknown")
                    return await deny(
                        scope, receive, send, 401, self._unauthorized(scope, token), bearer=True
                    )
                # one token for everyone (no admin_token): it is the admin's, as in Jupyter
                admin = entered and self.admin_token is None
        origin = _header(scope, b"origin")
        if (
            origin is not None
            and (kind == "websocket" or method in UNSAFE_METHODS)
            and not self.origin_allowed(origin, host)
        ):
            shown = origin if len(origin) <= 100 else origin[:97] + "..."
            what = "a websocket" if kind == "websocket" else f"a {method} request"
            return await deny(
                scope,
                receive,
                send,
                403,
                f"origin: {what} from a page of {shown!r} is refused; this server takes them from "
                "its own origin and allowed_origins (--allowed-origin)",
            )
        if kind == "http" and method in UNSAFE_METHODS:
            ctype = _header(scope, b"content-type")
            if ctype is None or ctype.partition(";")[0].strip().lower() != "application/json":
                got = "none" if ctype is None else repr(ctype[:100])
                return await deny(
                    scope,
                    receive,
                    send,
                    415,
                    f"content-type: a {method} request needs Content-Type: application/json, even "
                    f"without a body (got {got})",
                )
        scope[_ADMIN_KEY] = admin
        # a token names a client only if this server knows it (a user's, its token or the
        # admin's): on an open server, a bearer it never issued is no identity, and the
        # address counts
        scope[_USER_KEY] = user
        if user is not None:
            scope[_IDENTITY_KEY] = f"user:{user}"
        elif token is not None and (admin or (self.token is not None and same_secret(token, self.token))):
            scope[_IDENTITY_KEY] = "token:" + token_hash(token)[:32]
        else:
            scope[_IDENTITY_KEY] = None
        await self.app(scope, receive, send)

    async def _held_off(self, scope: Scope, receive: Receive, send: Send, address: str, wait: float) -> None:
        limit = self.bad_tokens.limit
        await deny(
            scope,
            receive,
            send,
            429,
            f"token: {limit} wrong tokens came from address {address} within a minute (the server's "
            f"max_bad_tokens_per_minute); it is held off for {math.ceil(wait)} s",
            retry_after=wait,
        )

    def _unauthorized(self, scope: Scope, token: str | None) -> str:
        if token is not None:
            return "token: the token sent is not this server's token"
        if scope["type"] == "http" and any(k == "token" for k, _ in _query(scope)):
            return (
                "token: this server needs its token, and takes ?token= only on the start page / "
                "and on websocket handshakes: send Authorization: Bearer <token>"
            )
        return (
            "token: this server needs its token: send Authorization: Bearer <token>, or open the "
            "start URL that auv-ppc serve printed (http://HOST:PORT/?token=...) in this browser once"
        )

    async def _start(
        self, scope: Scope, receive: Receive, send: Send, given: str, query: list[tuple[str, str]]
    ) -> None:
        """The start URL: the right token becomes the cookie, and the browser is sent on to
        the same URL without it (so it stays neither in the address bar nor the history)."""
        known = [t for t in (self.token, self.admin_token) if t is not None]
        if not any(same_secret(given, t) for t in known) and self.users.who(given) is None:
            self.bad_tokens.wrong(scope["client"][0] if scope.get("client") else "unknown")
            return await deny(
                scope,
                receive,
                send,
                401,
                "token: the start URL's token is not this server's token",
                bearer=True,
            )
        rest = urlencode([(k, v) for k, v in query if k != "token"])
        location = START_PATH + (f"?{rest}" if rest else "")
        cookie = f"{cookie_name(scope)}={given}; Path=/; HttpOnly; SameSite=Strict"
        if scope.get("scheme") == "https":
            cookie += "; Secure"
        await send(
            {
                "type": "http.response.start",
                "status": 303,
                "headers": [
                    (b"location", location.encode("latin-1")),
                    (b"set-cookie", cookie.encode("latin-1")),
                    (b"cache-control", b"no-store"),
                    (b"content-length", b"0"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": b""})


async def deny(
    scope: Scope,
    receive: Receive,
    send: Send,
    status: int,
    detail: str,
    *,
    bearer: bool = False,
    retry_after: float | None = None,
) -> None:
    """Answer ``status`` with ``{"detail": detail}``: a response, or for a websocket a refused
    handshake (with that response where the server can send one, else a close: HTTP 403)."""
    body = json.dumps({"detail": detail}).encode()
    headers: list[tuple[bytes, bytes]] = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
    ]
    if bearer:
        headers.append((b"www-authenticate", b'Bearer realm="auv-ppc"'))
    if retry_after is not None:
        headers.append((b"retry-after", str(max(1, math.ceil(retry_after))).encode()))
    if scope["type"] == "http":
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})
        return
    log.info("refused a websocket handshake to %s: %s", scope.get("path"), detail)
    if "websocket.http.response" in (scope.get("extensions") or {}):
        await send({"type": "websocket.http.response.start", "status": status, "headers": headers})
        await send({"type": "websocket.http.response.body", "body": body})
    else:
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
