"""The app factory: ``create_app(settings, extensions=[...])``.

The service knows nothing of what is mounted on it. An extension (the dashboard, say) adds
its routes when the app is built and is started with the running service and stopped
before it; the composition root (:mod:`auv_ppc.app`) decides which extensions there are.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping, Sequence
from contextlib import asynccontextmanager
from typing import Any, Protocol

from fastapi import FastAPI
from fastapi.responses import JSONResponse, RedirectResponse

from server import __version__, errors
from server.api import compare, health, presets, runs, ws
from server.protocol import PROTOCOL_VERSION
from server.service import RunService
from server.settings import Settings

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


class Extension(Protocol):
    """Something mounted on the service by the composition root."""

    def install(self, app: FastAPI) -> None:
        """Add routes (called once, when the app is built)."""

    async def start(self, service: RunService) -> None:
        """The service is running (called in the lifespan, after the service started)."""

    async def stop(self) -> None:
        """Stop (called before the service stops)."""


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

    def __init__(self, app: ASGIApp, limit: int):
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for k, v in scope.get("headers", []):
            if k == b"content-length" and v.isdigit() and int(v) > self.limit:
                return await self._refuse(scope, receive, send)
        seen = 0

        async def counted() -> MutableMapping[str, Any]:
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

    async def _refuse(self, scope: Scope, receive: Receive, send: Send) -> None:
        resp = JSONResponse(
            status_code=413, content={"detail": f"request body larger than {self.limit} bytes"}
        )
        await resp(scope, receive, send)


class _TooLarge(Exception):
    pass


def create_app(settings: Settings | None = None, extensions: Sequence[Extension] = ()) -> FastAPI:
    """The service's app; ``extensions`` are mounted on it (their routes, their lifespan)."""
    settings = settings or Settings()
    logging.getLogger("auv_ppc").setLevel(settings.log_level.upper())

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        service = RunService(settings)
        app.state.service = service
        await service.start()
        started: list[Extension] = []
        try:
            for ext in extensions:
                await ext.start(service)
                started.append(ext)
            yield
        finally:
            for ext in reversed(started):
                await ext.stop()
            await service.stop()

    app = FastAPI(
        title="auv-ppc run service", version=__version__, description=DESCRIPTION, lifespan=lifespan
    )
    app.state.settings = settings
    errors.install(app)
    for module in (health, presets, runs, compare, ws):
        app.include_router(module.router)
    for ext in extensions:
        ext.install(app)
    if not any(getattr(r, "path", None) == "/" for r in app.routes):

        @app.get("/", include_in_schema=False)
        async def root() -> RedirectResponse:
            return RedirectResponse("/docs")

    app.add_middleware(BodyLimit, limit=settings.max_request_bytes)
    return app
