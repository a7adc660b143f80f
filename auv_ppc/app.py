"""The app assembly: the run service with the dashboard and the shared outputs mounted on it."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable

from fastapi import FastAPI

from server.app import Extension, Services, create_app
from server.model import HealthView
from server.service import RunService
from server.settings import Settings
from web.app import Dashboard
from web.share.api import Sharing


class ReadyNotice:
    """An extension that calls ``on_ready(health)`` once, when every worker is first ready
    (at once if they already are); ``auv-ppc serve`` says so on the console."""

    def __init__(self, on_ready: Callable[[HealthView], None]):
        self.on_ready = on_ready
        self._task: asyncio.Task[None] | None = None

    def install(self, app: FastAPI) -> None:
        pass  # no routes

    async def start(self, services: Services) -> None:
        self._task = asyncio.create_task(self._wait(services.runs))

    async def _wait(self, service: RunService) -> None:
        self.on_ready(await service.wait_ready())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task


def build_app(
    settings: Settings | None = None, on_ready: Callable[[HealthView], None] | None = None
) -> FastAPI:
    """The service, the shared outputs of its runs (videos, replay files, summaries:
    :mod:`web.share`), and the dashboard at ``/`` unless ``settings.dashboard`` is off;
    ``on_ready(health)`` is called once every worker is first ready (after the dashboard
    has started, so the page works by then)."""
    settings = settings or Settings()
    extensions: list[Extension] = [Sharing()]
    if settings.dashboard:
        extensions.append(Dashboard(port=settings.dashboard_port))
    if on_ready is not None:
        extensions.append(ReadyNotice(on_ready))
    return create_app(settings, extensions=extensions)
