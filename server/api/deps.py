"""Dependencies: the settings and the run manager of the app serving the request.

Tests override them with ``app.dependency_overrides`` or simply build the app with
``create_app(settings)``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request, WebSocket

from server.manager import RunManager
from server.settings import Settings


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_manager(request: Request) -> RunManager:
    return request.app.state.manager


SettingsDep = Annotated[Settings, Depends(get_settings)]
ManagerDep = Annotated[RunManager, Depends(get_manager)]


def ws_manager(websocket: WebSocket) -> RunManager:
    return websocket.app.state.manager


def ws_settings(websocket: WebSocket) -> Settings:
    return websocket.app.state.settings
