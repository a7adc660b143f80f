"""The app assembly: the run service with the dashboard mounted on it."""

from __future__ import annotations

from fastapi import FastAPI

from server.app import Extension, create_app
from server.settings import Settings
from web.app import Dashboard


def build_app(settings: Settings | None = None) -> FastAPI:
    """The service, and the dashboard at ``/`` unless ``settings.dashboard`` is off."""
    settings = settings or Settings()
    extensions: list[Extension] = []
    if settings.dashboard:
        extensions.append(Dashboard(port=settings.dashboard_port))
    return create_app(settings, extensions=extensions)
