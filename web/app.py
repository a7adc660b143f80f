"""The dashboard: a viser server on loopback, served to the browser through FastAPI.

``Dashboard`` is an extension of the service's app (``create_app(settings,
extensions=[Dashboard()])``, assembled by :mod:`auv_ppc.app`). When the service starts it
starts a ``viser.ViserServer`` bound to 127.0.0.1 on an ephemeral (or configured) port;
its ``install`` adds to the FastAPI app

* ``GET /``: viser's client page (a single self-contained ``index.html`` in the viser
  package), and
* websocket ``/``: the page connects its websocket to the URL it was loaded from, so this
  route relays every message both ways to the loopback viser server (with the viser
  subprotocol the client asked for, and a header saying whether the tab starts in demo
  mode, from the cookies ``GET /`` set: on for a browser's first visit, or as ``?demo=``
  asked; the link the page was opened with, ``/?run=ID&t=12.5`` or ``/?preset=...&set=...``,
  which viser's page does not put on its websocket's URL, so ``GET /`` keeps it in a
  short-lived cookie for the tab's websocket to carry; and the page's Origin, for the tab's
  Share links).

so a user needs one URL. Each browser tab is a ``web.session.Session``, opened (on the
event loop) as viser reports the client connected: its own GUI, scene nodes and runs.

The relay is the way in: the service's guard (:mod:`server.security`: Host, token, Origin)
checks the browser's handshake, and the relay adds a header with a secret of this process
(:data:`RELAY_HEADER`) to its upstream one. The viser server listens on loopback, where any
local user could connect to it directly; a connection without the secret gets no session
and is closed (4403).
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import logging
import secrets
from collections.abc import Callable, Coroutine, Iterator
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any
from urllib.parse import quote, unquote, urlencode

import rich
import viser
import websockets
from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from server.app import Services
from server.quotas import client_key
from server.security import same_secret
from sim_core.presets import load_preset
from web import wording
from web.links import PAGE_KEYS
from web.scene import start_camera
from web.session import Session
from web.visits import DEMO_COOKIE, VISITS_COOKIE, demo_on, visits_after_load

log = logging.getLogger("auv_ppc.web")

COOKIE_AGE_S = 365 * 24 * 3600
#: the relay tells the viser server, per connection, whether the tab starts in demo mode
DEMO_HEADER = "X-Auv-Ppc-Demo"
#: ... and who the browser is for the per-client quotas (server.quotas.client_key of its
#: handshake with the relay: its token, else its address), so a tab's runs count as its own
CLIENT_HEADER = "X-Auv-Ppc-Client"
#: ... the link the page was opened with (its query, percent-encoded; web.links reads it)
OPEN_HEADER = "X-Auv-Ppc-Open"
#: ... and the Origin of the page (scheme://host:port), the base of its Share links
ORIGIN_HEADER = "X-Auv-Ppc-Origin"
#: GET / keeps the page's link here for its websocket (viser's page drops the query)
OPEN_COOKIE = "auv_ppc_open"
OPEN_COOKIE_AGE_S = 120  # the tab's websocket follows the page load within seconds
#: the relay's upstream handshake carries this process's secret: the viser server takes
#: tabs only through the relay, never from a local client that connects to it directly
RELAY_HEADER = "X-Auv-Ppc-Relay"
#: close code for a connection to the viser server that did not come through the relay
CLOSE_NOT_RELAYED = 4403

CLIENT_INDEX = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
#: the dashboard's page title (viser's page is titled "Viser")
PAGE_TITLE = "auv-ppc: an underwater vehicle held in its funnels"


def titled(page: str, title: str) -> str:
    """viser's client page with its ``<title>`` replaced by ``title`` (HTML-escaped)."""
    return page.replace("<title>Viser</title>", f"<title>{html.escape(title)}</title>", 1)


@contextlib.contextmanager
def viser_quiet() -> Iterator[None]:
    """Silence what viser prints itself while this lasts.

    viser 1.1's ``verbose=False`` silences only its connection messages: the constructor
    still prints a box with the loopback URL of its own server, and ``stop`` a "Server
    stopped" line, through rich's global console. The user opens the service's URL (the
    only one ``auv-ppc serve`` prints), so that console is muted around the two calls.
    """
    console = rich.get_console()
    before = console.quiet
    console.quiet = True
    try:
        yield
    finally:
        console.quiet = before


@dataclass(frozen=True)
class ViserTransport:
    """What the dashboard needs of viser's websocket transport, which viser has no public
    API for (see :func:`viser_transport`)."""

    #: register ``async cb(conn)`` (``conn.client_id``), called as a connection opens,
    #: before viser sends it anything
    on_open: Callable[[Callable[[Any], Coroutine[Any, Any, None]]], None]
    #: client id -> its ``websockets`` server connection (``.request.headers``, ``.close``),
    #: or None once it has closed
    connection: Callable[[int], Any]
    #: the client ids of the open connections
    open_ids: Callable[[], list[int]]


def viser_transport(server: viser.ViserServer) -> ViserTransport:
    """The one place the dashboard reaches into viser's private attributes.

    Written against viser 1.1.1 (``importlib.metadata.version("viser")``). Its public API
    has ``ViserServer.on_client_connect``, ``get_clients`` and ``ClientHandle``, but (a) the
    public connect callback runs only once the browser has sent its first camera message,
    after viser has started sending it the scene, too late for the relay's gate, and (b) no public
    object carries the websocket handshake, whose headers say whether the connection came
    through the relay, whether the tab starts in demo mode and who the browser is. Both are
    on viser's transport, ``server._websock_server``: its ``on_client_connect`` (called with
    the connection as it opens) and its ``_live_connections`` map. A viser without them
    fails here, loudly, as the dashboard starts (tests/web/test_app.py checks both work
    with the viser we install), rather than leaving every tab without a session.
    """
    try:
        ws = server._websock_server
        on_open = ws.on_client_connect
        live = ws._live_connections
    except AttributeError as exc:
        raise RuntimeError(
            f"viser {version('viser')} no longer has the transport attributes the dashboard's "
            "relay gate reads (written against viser 1.1.1; see web.app.viser_transport)"
        ) from exc
    if not isinstance(live, dict) or not callable(on_open):
        raise RuntimeError(f"viser {version('viser')} changed its transport (see web.app.viser_transport)")
    return ViserTransport(on_open=on_open, connection=live.get, open_ids=lambda: list(live))


class Dashboard:
    """The viser app of one server process: an extension of the service's app."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.host = host
        self.requested_port = port
        self.services: Services | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.server: viser.ViserServer | None = None
        self.sessions: dict[int, Session] = {}  # changed on the event loop only
        self.transport: ViserTransport | None = None
        self.relay_secret = secrets.token_urlsafe(32)

    @property
    def port(self) -> int:
        assert self.server is not None
        return self.server.get_port()

    @property
    def running(self) -> bool:
        return self.server is not None

    # --- the extension's lifespan -------------------------------------------------------------

    async def start(self, services: Services) -> None:
        self.services = services
        self.loop = asyncio.get_running_loop()
        await asyncio.to_thread(self._start_viser)

    async def stop(self) -> None:
        for session in list(self.sessions.values()):  # on the loop, as their state is
            session.close()
        self.sessions.clear()
        await asyncio.to_thread(self._stop_viser)

    def _start_viser(self) -> None:
        with viser_quiet():
            server = viser.ViserServer(
                host=self.host, port=self.requested_port, label="auv-ppc", verbose=False
            )
        self.server = server
        self.transport = viser_transport(server)
        # the gate sees every connection as it opens, before viser sends it anything
        self.transport.on_open(self._gate)
        # a new tab's camera: on the start of the scenario it opens with (a camera set from
        # the session as the tab connects is overridden by the client's own default)
        position, look_at = start_camera(load_preset(wording.DEFAULT_PRESET))
        server.initial_camera.position = position
        server.initial_camera.look_at = look_at

        # viser awaits these on its own loop, in the order of the events: they read the
        # handshake there and hand the session's life, in that order, to the service's loop
        # (web.bridge: a tab's state lives on that loop)
        @server.on_client_connect
        async def _connect(client: viser.ClientHandle) -> None:
            assert self.loop is not None
            if not self.relayed(client.client_id):  # closed by the gate: no session
                return
            demo = self.demo_of(client)
            key = self._header(client.client_id, CLIENT_HEADER)
            opening = self._header(client.client_id, OPEN_HEADER)
            origin = self._header(client.client_id, ORIGIN_HEADER) or ""
            self.loop.call_soon_threadsafe(self._open_session, client, demo, key, opening, origin)

        @server.on_client_disconnect
        async def _disconnect(client: viser.ClientHandle) -> None:
            assert self.loop is not None
            self.loop.call_soon_threadsafe(self._close_session, client.client_id)

    def _open_session(
        self, client: viser.ClientHandle, demo: bool, key: str | None, opening: str | None, origin: str
    ) -> None:
        assert self.services is not None and self.loop is not None
        if self.server is None or client.client_id not in self.server.get_clients():
            return  # stopping, or the tab has gone already
        try:
            self.sessions[client.client_id] = Session(
                self.services.runs,
                self.loop,
                client,
                demo=demo,
                client_key=key,
                studies=self.services.studies,
                opening=unquote(opening) if opening else None,
                origin=origin,
                token_required=self.services.runs.settings.token_required,
            )
        except Exception:
            log.exception("dashboard: could not open the tab of client %s", client.client_id)

    def _close_session(self, client_id: int) -> None:
        session = self.sessions.pop(client_id, None)
        if session is not None:
            session.close()

    def _connection(self, client_id: int) -> Any:
        """The viser server's websocket connection of a client, or None."""
        return None if self.transport is None else self.transport.connection(client_id)

    def _header(self, client_id: int, name: str) -> str | None:
        try:
            value = self._connection(client_id).request.headers.get(name)
        except AttributeError:
            return None
        return value if isinstance(value, str) else None

    def relayed(self, client_id: int) -> bool:
        """The connection came through the relay (its handshake has this process's secret).
        Without the lookup, no: refused rather than open to anyone local."""
        return same_secret(self._header(client_id, RELAY_HEADER), self.relay_secret)

    async def _gate(self, conn: Any) -> None:
        """As a connection to the viser server opens (on viser's loop, before it is sent
        anything): one that did not come through the relay is closed."""
        if self.relayed(conn.client_id):
            return
        log.warning("dashboard: closed a viser connection that did not come through the relay")
        connection = self._connection(conn.client_id)
        if connection is not None:
            await connection.close(CLOSE_NOT_RELAYED, "connect through the service's URL")

    def demo_of(self, client: viser.ClientHandle) -> bool:
        """Whether the relay said this tab starts in demo mode (the header of its upstream
        handshake); without it, demo on."""
        return self._header(client.client_id, DEMO_HEADER) != "0"

    def _stop_viser(self) -> None:
        if self.server is not None:
            with viser_quiet():
                self.server.stop()
            self.server = None

    # --- routes -------------------------------------------------------------------------------

    def install(self, app: FastAPI) -> None:
        """``GET /`` (viser's client page) and websocket ``/`` (relayed to the viser server)."""
        app.state.dashboard = self
        install_routes(app, self)


def install_routes(app: FastAPI, dashboard: Dashboard) -> None:
    client_page = titled(CLIENT_INDEX.read_text(), PAGE_TITLE).encode()  # 0.8 MB, the same for every request

    @app.get("/", include_in_schema=False)
    async def index(request: Request, demo: str | None = None) -> Response:
        if not dashboard.running:
            return RedirectResponse("/docs")
        page = HTMLResponse(client_page)
        # the page's websocket carries these back: demo mode on the first visit (or as asked)
        visits = visits_after_load(request.cookies.get(VISITS_COOKIE))
        page.set_cookie(VISITS_COOKIE, str(visits), max_age=COOKIE_AGE_S, samesite="strict")
        if demo in ("0", "1"):
            page.set_cookie(DEMO_COOKIE, demo, max_age=COOKIE_AGE_S, samesite="strict")
        # the link this page was opened with, for its tab (web.links); none: a plain visit,
        # whose tab must not open the last link
        link = [(k, v) for k, v in request.query_params.multi_items() if k not in PAGE_KEYS]
        if link:
            page.set_cookie(
                OPEN_COOKIE,
                quote(urlencode(link), safe=""),
                max_age=OPEN_COOKIE_AGE_S,
                samesite="strict",
                httponly=True,
            )
        elif OPEN_COOKIE in request.cookies:
            page.delete_cookie(OPEN_COOKIE, samesite="strict", httponly=True)
        return page

    @app.websocket("/")
    async def relay(ws: WebSocket) -> None:
        if not dashboard.running:
            await ws.close(code=4404)
            return
        protocols = list(ws.scope.get("subprotocols") or [])
        assert dashboard.services is not None
        default = dashboard.services.runs.settings.demo_mode
        demo = demo_on(ws.cookies.get(VISITS_COOKIE), ws.cookies.get(DEMO_COOKIE), default)
        # the page's link (still percent-encoded: a header is latin-1) and its origin
        passed = {OPEN_HEADER: ws.cookies.get(OPEN_COOKIE), ORIGIN_HEADER: ws.headers.get("origin")}
        extra = {k: v for k, v in passed.items() if v and v.isascii() and v.isprintable()}
        try:
            upstream = await websockets.connect(
                f"ws://127.0.0.1:{dashboard.port}/",
                subprotocols=protocols or None,
                additional_headers={
                    DEMO_HEADER: "1" if demo else "0",
                    RELAY_HEADER: dashboard.relay_secret,
                    CLIENT_HEADER: client_key(ws),
                    **extra,
                },
                max_size=50 * 2**20,
                compression=None,
                open_timeout=10,
            )
        except (OSError, websockets.WebSocketException) as exc:
            log.warning("dashboard: cannot reach the viser server: %s", exc)
            await ws.close(code=1011)
            return
        await ws.accept(subprotocol=upstream.subprotocol)

        async def down() -> None:  # viser -> browser
            async for msg in upstream:
                if isinstance(msg, bytes):
                    await ws.send_bytes(msg)
                else:
                    await ws.send_text(msg)

        async def up() -> None:  # browser -> viser
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                if msg.get("bytes") is not None:
                    await upstream.send(msg["bytes"])
                elif msg.get("text") is not None:
                    await upstream.send(msg["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            await upstream.close()
            with contextlib.suppress(Exception, WebSocketDisconnect):
                await ws.close()
