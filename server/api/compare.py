"""``/api/compare``: the paper's law and the comparison law on the same scenario."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Body, Request

from server.api.deps import ManagerDep
from server.api.runs import run_public, scenario_from
from server.schemas import ComparePublic, Message, RunCreateBody
from sim_core.presets import with_overrides

router = APIRouter(prefix="/api", tags=["runs"])


@router.post("/compare", status_code=201, response_model=ComparePublic,
             responses={422: {"description": "invalid scenario"},
                        429: {"model": Message, "description": "no room for two more runs"}},
             summary="Run the paper's law and the comparison law side by side")
async def compare(request: Request,
                  body: Annotated[RunCreateBody, Body(description="as POST /api/runs; the law "
                                                                  "is set for each run")],
                  manager: ManagerDep) -> dict:
    """Two runs of the same scenario (same vehicle, reference, disturbance and seed), one
    with law ``ppc`` (32), one with ``com`` (51); both start together or neither does."""
    sc, options = scenario_from(body)
    group = uuid.uuid4().hex[:16]
    pair = [with_overrides(sc, {"controller.law": law}) for law in ("ppc", "com")]
    runs = await manager.create_many(pair, options, group=group)
    views = [await manager.get(r.id) for r in runs]
    return {"group": group, "ppc": run_public(views[0], request),
            "com": run_public(views[1], request)}
