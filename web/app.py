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
  asked).

so a user needs one URL. Each browser tab is a ``web.session.Session`` built in
``@server.on_client_connect``: its own GUI, scene nodes and runs.

The relay is the way in: the service's guard (:mod:`server.security`: Host, token, Origin)
checks the browser's handshake, and the relay adds a header with a secret of this process
(:data:`RELAY_HEADER`) to its upstream one. The viser server listens on loopback, where any
local user could connect to it directly; a connection without the secret gets no session
and is closed (4403).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import rich
import viser
import websockets
from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from server.quotas import client_key
from server.security import same_secret
from server.service import RunService
from sim_core.presets import load_preset
from web import view
from web.scene import start_camera
from web.session import Session

log = logging.getLogger("auv_ppc.web")

COOKIE_AGE_S = 365 * 24 * 3600
#: the relay tells the viser server, per connection, whether the tab starts in demo mode
DEMO_HEADER = "X-Auv-Ppc-Demo"
#: ... and who the browser is for the per-client quotas (server.quotas.client_key of its
#: handshake with the relay: its token, else its address), so a tab's runs count as its own
CLIENT_HEADER = "X-Auv-Ppc-Client"
#: the relay's upstream handshake carries this process's secret: the viser server takes
#: tabs only through the relay, never from a local client that connects to it directly
RELAY_HEADER = "X-Auv-Ppc-Relay"
#: close code for a connection to the viser server that did not come through the relay
CLOSE_NOT_RELAYED = 4403

CLIENT_INDEX = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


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


class Dashboard:
    """The viser app of one server process: an extension of the service's app."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.host = host
        self.requested_port = port
        self.service: RunService | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.server: viser.ViserServer | None = None
        self.sessions: dict[int, Session] = {}
        self.relay_secret = secrets.token_urlsafe(32)

    @property
    def port(self) -> int:
        assert self.server is not None
        return self.server.get_port()

    @property
    def running(self) -> bool:
        return self.server is not None

    # --- the extension's lifespan -------------------------------------------------------------

    async def start(self, service: RunService) -> None:
        self.service = service
        self.loop = asyncio.get_running_loop()
        await asyncio.to_thread(self._start_viser)

    async def stop(self) -> None:
        await asyncio.to_thread(self._stop_viser)

    def _start_viser(self) -> None:
        with viser_quiet():
            server = viser.ViserServer(
                host=self.host, port=self.requested_port, label="auv-ppc", verbose=False
            )
        self.server = server
        # the gate sees every connection as it opens (viser's transport, a private attribute
        # in viser 1.1; tests/web/test_app.py checks a direct connection is closed)
        server._websock_server.on_client_connect(self._gate)
        # a new tab's camera: on the start of the scenario it opens with (a camera set from
        # the session as the tab connects is overridden by the client's own default)
        position, look_at = start_camera(load_preset(view.DEFAULT_PRESET))
        server.initial_camera.position = position
        server.initial_camera.look_at = look_at

        @server.on_client_connect
        def _connect(client: viser.ClientHandle) -> None:
            assert self.service is not None and self.loop is not None
            if not self.relayed(client.client_id):  # closed by the gate: no session
                return
            self.sessions[client.client_id] = Session(
                self.service,
                self.loop,
                client,
                demo=self.demo_of(client),
                client_key=self._header(client.client_id, CLIENT_HEADER),
            )

        @server.on_client_disconnect
        def _disconnect(client: viser.ClientHandle) -> None:
            session = self.sessions.pop(client.client_id, None)
            if session is not None:
                session.close()

    def _connection(self, client_id: int) -> Any:
        """The viser server's websocket connection of a client (a ``websockets`` server
        connection), or None. viser 1.1 keeps it in a private map (tests/web/test_app.py
        checks the lookup works with the viser we install)."""
        try:
            return self.server._websock_server._live_connections[client_id]  # type: ignore[union-attr]
        except (AttributeError, KeyError, TypeError):
            return None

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
        for session in list(self.sessions.values()):
            session.close()
        self.sessions.clear()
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
    client_page = CLIENT_INDEX.read_bytes()  # 0.8 MB, the same for every request

    @app.get("/", include_in_schema=False)
    async def index(request: Request, demo: str | None = None) -> Response:
        if not dashboard.running:
            return RedirectResponse("/docs")
        page = HTMLResponse(client_page)
        # the page's websocket carries these back: demo mode on the first visit (or as asked)
        visits = view.visits_after_load(request.cookies.get(view.VISITS_COOKIE))
        page.set_cookie(view.VISITS_COOKIE, str(visits), max_age=COOKIE_AGE_S, samesite="strict")
        if demo in ("0", "1"):
            page.set_cookie(view.DEMO_COOKIE, demo, max_age=COOKIE_AGE_S, samesite="strict")
        return page

    @app.websocket("/")
    async def relay(ws: WebSocket) -> None:
        if not dashboard.running:
            await ws.close(code=4404)
            return
        protocols = list(ws.scope.get("subprotocols") or [])
        demo = view.demo_on(ws.cookies.get(view.VISITS_COOKIE), ws.cookies.get(view.DEMO_COOKIE))
        try:
            upstream = await websockets.connect(
                f"ws://127.0.0.1:{dashboard.port}/",
                subprotocols=protocols or None,
                additional_headers={
                    DEMO_HEADER: "1" if demo else "0",
                    RELAY_HEADER: dashboard.relay_secret,
                    CLIENT_HEADER: client_key(ws),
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
