"""The app factory: ``create_app(settings, extensions=[...])``.

The service knows nothing of what is mounted on it. An extension (the dashboard, say) adds
its routes when the app is built and is started with the running services (a
:class:`Services`, handed to it: nothing is looked up) and stopped before them; the
composition root (:mod:`auv_ppc.app`) decides which extensions there are.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping, Sequence
from contextlib import asynccontextmanager
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from server import __version__, errors, redact
from server.api import compare, health, presets, runs, ws
from server.api import studies as studies_api
from server.connection import KeepTransport
from server.protocol import PROTOCOL_VERSION
from server.security import Guard, check_token
from server.service import RunService
from server.settings import Settings
from server.studies import StudyService

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


@dataclass(frozen=True)
class Services:
    """The running services of one app, as an extension is given them (``app.state``
    holds the same objects for the routes)."""

    runs: RunService
    #: None where an app runs without studies (an extension must cope with that)
    studies: StudyService | None = None


class Extension(Protocol):
    """Something mounted on the service by the composition root."""

    def install(self, app: FastAPI) -> None:
        """Add routes (called once, when the app is built)."""

    async def start(self, services: Services) -> None:
        """The services are running (called in the lifespan, after they started)."""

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
* `POST /api/studies` with a Study (sweeps, Monte Carlo), `POST /api/tunes` with a TuneSpec
  (gain tuning); their progress streams at `/ws/studies/{{id}}` and `/ws/tunes/{{id}}`.
  See the README section "Studies and tuning over the API".
"""


class BodyLimit:
    """Refuse request bodies over ``limit`` bytes with 413, declared or streamed.

    Any body (``Content-Length`` or ``Transfer-Encoding: chunked``) is read here, up to the
    limit, before the app sees it, so the 413 is this middleware's answer and never the
    app's "cannot parse the body" (a 400) for a body cut short. Before it answers, it reads
    and discards up to ``DRAIN_BYTES`` more (for ``DRAIN_S`` at most): a server that closes a
    connection with unread data resets it, and the client would see the reset instead of
    the 413. A body declared larger than that is refused at once.
    """

    DRAIN_BYTES = 16 * 2**20
    DRAIN_S = 5.0

    def __init__(self, app: ASGIApp, limit: int):
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for k, v in scope.get("headers", []):
            if k == b"content-length" and v.isdigit() and int(v) > self.limit:
                if int(v) > self.limit + self.DRAIN_BYTES:
                    return await self._refuse(scope, send)
                break
        parts: list[bytes] = []
        seen = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            body = message.get("body", b"")
            seen += len(body)
            if seen > self.limit:
                if message.get("more_body", False):
                    await self._drain(receive)
                return await self._refuse(scope, send)
            parts.append(body)
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> MutableMapping[str, Any]:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(parts), "more_body": False}
            return await receive()  # after the body: only http.disconnect

        await self.app(scope, replay, send)

    async def _drain(self, receive: Receive) -> None:
        left = self.DRAIN_BYTES
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(self.DRAIN_S):
                while left > 0:
                    message = await receive()
                    if message["type"] != "http.request" or not message.get("more_body", False):
                        return
                    left -= len(message.get("body", b""))

    async def _refuse(self, scope: Scope, send: Send) -> None:
        await errors.too_large(self.limit)(scope, _nothing, send)


async def _nothing() -> MutableMapping[str, Any]:  # the refused body is not read further
    return {"type": "http.disconnect"}


DOCS_ASSETS = "/docs-assets"


def install_docs(app: FastAPI) -> None:
    """``/docs``, Swagger UI, with its script and style served from the swagger-ui-py
    package's copy of Swagger UI 5 (``/docs-assets/...``) rather than a CDN, so the page
    works offline (Swagger UI 4, as in swagger-ui-bundle 1.1, cannot read OpenAPI 3.1)."""
    # found, not imported: the package's own modules pull in jinja2 and yaml, unused here
    spec = find_spec("swagger_ui")
    assert spec is not None and spec.submodule_search_locations, "swagger-ui-py is not installed"
    static = Path(next(iter(spec.submodule_search_locations))) / "static"
    app.mount(DOCS_ASSETS, StaticFiles(directory=static), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} - API",
            swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{DOCS_ASSETS}/favicon-32x32.png",
        )


def create_app(settings: Settings | None = None, extensions: Sequence[Extension] = ()) -> FastAPI:
    """The service's app; ``extensions`` are mounted on it (their routes, their lifespan)."""
    settings = settings or Settings()
    check_token(settings)  # a server that needs a token and has none would refuse everyone
    logging.getLogger("auv_ppc").setLevel(settings.log_level.upper())
    redact.install()  # no token in any log line (uvicorn's access log prints queries)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        service = RunService(settings)
        app.state.service = service
        await service.start()
        studies = StudyService(settings)
        app.state.studies = studies
        # one storage quota for both stores (max_storage_mb): each side counts the other's pages
        studies.run_bytes = lambda: service.storage.used_bytes
        service.admission.study_bytes = lambda: studies.used_bytes
        await studies.start()
        services = Services(runs=service, studies=studies)
        started: list[Extension] = []
        try:
            for ext in extensions:
                await ext.start(services)
                started.append(ext)
            yield
        finally:
            for ext in reversed(started):
                await ext.stop()
            await studies.stop()  # its engines' processes end before the run service's
            await service.stop()

    app = FastAPI(
        title="auv-ppc run service",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        openapi_tags=studies_api.OPENAPI_TAGS,
        docs_url=None,  # served below, from the package's files
        redoc_url=None,
    )
    app.state.settings = settings
    install_docs(app)
    errors.install(app)
    for module in (health, presets, runs, compare, ws):
        app.include_router(module.router)
    for router in (studies_api.studies_router, studies_api.tunes_router, studies_api.ws_router):
        app.include_router(router)
    for ext in extensions:
        ext.install(app)
    if not any(getattr(r, "path", None) == "/" for r in app.routes):

        @app.get("/", include_in_schema=False)
        async def root() -> RedirectResponse:
            return RedirectResponse("/docs")

    # innermost first: the body limit, then the guard (Host, token, Origin, content type)
    app.add_middleware(BodyLimit, limit=settings.max_request_bytes)
    app.add_middleware(Guard, settings=settings)
    app.add_middleware(KeepTransport)  # outermost: it needs the server's own send
    return app
