"""``/api/compare``: the paper's law and the comparison law on the same scenario."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Request
from pydantic import ValidationError

from server.api.deps import ServiceDep
from server.api.runs import created, scenario_from
from server.errors import clean_loc
from server.exceptions import InvalidInput
from server.model import ErrorDetail
from server.quotas import client_key
from server.schemas import ComparePublic, RunCreateBody
from sim_core.presets import with_overrides

router = APIRouter(prefix="/api", tags=["runs"])


@router.post(
    "/compare",
    status_code=201,
    response_model=ComparePublic,
    responses={
        422: {"description": "invalid scenario"},
        429: {
            "model": ErrorDetail,
            "description": "no room for two more runs (each counts in the client's quotas)",
        },
        507: {"model": ErrorDetail, "description": "the storage quota is full (max_storage_mb)"},
    },
    summary="Run the paper's law and the comparison law side by side",
)
async def compare(
    request: Request,
    body: Annotated[RunCreateBody, Body(description="as POST /api/runs; the law is set for each run")],
    service: ServiceDep,
) -> ComparePublic:
    """Two runs of the same scenario (same vehicle, reference, disturbance and seed), one
    with law ``ppc`` (32), one with ``com`` (51), as one group; both start or neither does.
    ``control_token`` (also on each run) controls both."""
    client = client_key(request)
    service.check_client(client, 2)
    sc, options = scenario_from(body)
    try:
        pair = [with_overrides(sc, {"controller.law": law}) for law in ("ppc", "com")]
    except ValidationError as exc:
        # a scenario valid for one law only: the comparison law may start outside the funnel,
        # the paper's law may not (Scenario._starts_inside_funnel)
        raise InvalidInput([(("body", *clean_loc(e["loc"])), e["msg"]) for e in exc.errors()]) from None
    views = await service.create_group(pair, options, client=client)
    ppc, com = views
    assert ppc.group is not None
    return ComparePublic(
        group=ppc.group,
        control_token=ppc.control_token,
        ppc=created(ppc, request),
        com=created(com, request),
    )
