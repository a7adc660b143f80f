"""The app factory: ``create_app(settings)``."""

from __future__ import annotations

import asyncio
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.responses import JSONResponse, RedirectResponse

from server import __version__, errors
from server.api import compare, health, presets, runs, ws
from server.manager import RunManager
from server.protocol import PROTOCOL_VERSION
from server.settings import Settings

DESCRIPTION = f"""
Runs simulations of the prescribed-performance AUV controller in worker processes and
streams them live.

* `POST /api/runs` with a Scenario, or `{{"preset": NAME, "overrides": {{...}}}}`, then open
  the returned `ws_url`.
* Websocket `/ws/runs/{{id}}`, protocol version {PROTOCOL_VERSION}: JSON text messages
  `hello`, `frames` (columnar rows), `event`, `status`, `ack`, `error`; send `set_gains`,
  `pause`, `resume`, `speed`. See the README section "Run service".
"""


class BodyLimit:
    """Refuse request bodies over ``limit`` bytes with 413 (declared or streamed)."""

    def __init__(self, app, limit: int):
        self.app = app
        self.limit = limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for k, v in scope.get("headers", []):
            if k == b"content-length" and v.isdigit() and int(v) > self.limit:
                return await self._refuse(scope, receive, send)
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise _TooLarge
            return message

        try:
            await self.app(scope, counted, send)
        except _TooLarge:
            await self._refuse(scope, receive, send)

    async def _refuse(self, scope, receive, send):
        resp = JSONResponse(status_code=413, content={
            "detail": f"request body larger than {self.limit} bytes"})
        await resp(scope, receive, send)


class _TooLarge(Exception):
    pass


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    logging.getLogger("auv_ppc").setLevel(settings.log_level.upper())

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        manager = RunManager(settings)
        app.state.manager = manager
        await manager.start()
        dashboard = None
        if settings.dashboard:
            from web.app import Dashboard

            dashboard = Dashboard(manager, asyncio.get_running_loop(), port=settings.dashboard_port)
            await asyncio.to_thread(dashboard.start)
        app.state.dashboard = dashboard
        try:
            yield
        finally:
            if dashboard is not None:
                app.state.dashboard = None
                await asyncio.to_thread(dashboard.stop)
            await manager.stop()

    app = FastAPI(title="auv-ppc run service", version=__version__, description=DESCRIPTION,
                  lifespan=lifespan)
    app.state.settings = settings
    errors.install(app)
    for module in (health, presets, runs, compare, ws):
        app.include_router(module.router)

    if settings.dashboard:
        from web.app import install_routes

        install_routes(app)  # GET / (viser's page) and websocket / (relayed to viser)
    else:
        @app.get("/", include_in_schema=False)
        async def root():
            return RedirectResponse("/docs")

    app.add_middleware(BodyLimit, limit=settings.max_request_bytes)
    return app
