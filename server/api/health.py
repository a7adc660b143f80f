from __future__ import annotations

from fastapi import APIRouter

from server import __version__
from server.api.deps import ManagerDep
from server.schemas import HealthPublic

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=HealthPublic, summary="Version, workers alive, runs active")
async def health(manager: ManagerDep) -> dict:
    return {"version": __version__, **manager.health()}
