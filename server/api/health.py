from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import ServiceDep
from server.model import HealthView

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=HealthView, summary="Version, workers alive, runs active")
async def health(service: ServiceDep) -> HealthView:
    return service.health()
