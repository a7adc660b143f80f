"""Dependencies: the settings and the run service of the app serving the request.

Tests override them with ``app.dependency_overrides`` or simply build the app with
``create_app(settings)``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from server.service import RunService
from server.settings import Settings


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_service(request: Request) -> RunService:
    service: RunService = request.app.state.service
    return service


SettingsDep = Annotated[Settings, Depends(get_settings)]
ServiceDep = Annotated[RunService, Depends(get_service)]
