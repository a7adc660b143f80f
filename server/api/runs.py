"""``/api/runs``: create, list, inspect, control, cancel/delete and export runs."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Header, Path, Query, Request, Response
from fastapi.responses import StreamingResponse
from pydantic import ValidationError

from server.api.deps import ServiceDep
from server.errors import clean_loc
from server.exceptions import InvalidInput
from server.export import Export
from server.model import (
    MAX_ID_LENGTH,
    ControlKind,
    ControlResult,
    CreatedRun,
    ErrorDetail,
    GainsUpdate,
    RunOptions,
    RunView,
)
from server.quotas import client_key
from server.schemas import RunCreate, RunCreateBody, RunCreated, RunPublic, RunsPublic, SpeedUpdate
from server.security import is_admin
from server.service import RunService
from server.tokens import RUN_TOKEN_HEADER
from sim_core.errors import sentence
from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.scenario import Scenario

router = APIRouter(prefix="/api/runs", tags=["runs"])

RunId = Annotated[str, Path(max_length=MAX_ID_LENGTH, description="the run's id")]
_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorDetail, "description": "no such run"},
    409: {"model": ErrorDetail, "description": "the run is not in a state that allows it"},
}
_FORBIDDEN: dict[int | str, dict[str, Any]] = {
    403: {
        "model": ErrorDetail,
        "description": f"neither the run's control token ({RUN_TOKEN_HEADER}) nor the server's token",
    }
}


async def run_control(
    request: Request,
    run_id: RunId,
    service: ServiceDep,
    x_run_token: Annotated[
        str | None,
        Header(
            alias=RUN_TOKEN_HEADER,
            max_length=512,
            description="the run's control_token, from the response that created it",
        ),
    ] = None,
) -> None:
    """A control of a run needs its control token, the admin's token (Bearer, cookie), or the
    token of the user who started it."""
    await service.authorize(run_id, x_run_token, admin=is_admin(request.scope), client=client_key(request))


#: on every endpoint that controls a run: 403 without its token, before anything is done
_CONTROL = [Depends(run_control)]


# --- building a scenario from a request -------------------------------------------------


def scenario_from(body: RunCreate | Scenario) -> tuple[Scenario, RunOptions]:
    """The Scenario and streaming options a request asks for (InvalidInput if it cannot be)."""
    if isinstance(body, Scenario):
        return body, RunOptions()
    options = body.options()
    if body.preset is not None:
        if body.preset not in preset_names():
            raise InvalidInput(
                [
                    (
                        ("body", "preset"),
                        (f"no preset named {body.preset!r}; known: {', '.join(preset_names())}"),
                    )
                ]
            )
        sc = load_preset(body.preset)
    else:
        assert body.scenario is not None  # RunCreate asks for exactly one of the two
        sc = body.scenario
    if body.overrides:
        try:
            sc = with_overrides(sc, body.overrides)
        except ValidationError as exc:
            errors = []
            for e in exc.errors():
                path = ".".join(str(p) for p in clean_loc(e["loc"]))
                errors.append(((("body", "overrides", path) if path else ("body", "overrides")), sentence(e)))
            raise InvalidInput(errors) from None
        except Exception as exc:  # any override that cannot be applied is bad input
            text = str(exc).strip("'\"")
            path = text.split(":", 1)[0] if ":" in text else ""
            loc = ("body", "overrides", path) if path in body.overrides else ("body", "overrides")
            raise InvalidInput([(loc, text)]) from None
    return sc, options


def ws_url(view: RunView, request: Request) -> str:
    """The run's absolute websocket URL for this request."""
    ws = str(request.url_for("run_ws", run_id=view.id))
    return "ws" + ws[4:] if ws.startswith("http") else ws


def public(view: RunView, request: Request) -> RunPublic:
    """The service's view of a run, with its absolute websocket URL for this request."""
    return RunPublic.of(view, ws_url(view, request))


def created(run: CreatedRun, request: Request) -> RunCreated:
    """A new run as its creator gets it: with its control token."""
    return RunCreated.with_token(run.view(), ws_url(run, request), run.control_token)


# --- endpoints --------------------------------------------------------------------------

_BODY_DOC = (
    "A Scenario (as GET /api/presets/{name} returns), or "
    '{"preset": NAME, "overrides": {"dotted.path": value}} or {"scenario": {...}}, '
    "with optional speed, frame_rate and paused."
)


@router.post(
    "",
    status_code=201,
    response_model=RunCreated,
    summary="Start a run",
    responses={
        422: {"description": "invalid scenario: names the field and its bound"},
        429: {
            "model": ErrorDetail,
            "description": (
                "too many runs queued, or this client has its most runs live or starts them too "
                "fast (Retry-After; `limit` names the setting)"
            ),
        },
        507: {"model": ErrorDetail, "description": "the storage quota is full (max_storage_mb)"},
    },
)
async def create_run(
    request: Request,
    response: Response,
    body: Annotated[RunCreateBody, Body(description=_BODY_DOC)],
    service: ServiceDep,
) -> RunCreated:
    """Queue a run; it starts as soon as a worker is free. The response has its websocket
    URL (``ws_url``) to stream it, and its ``control_token`` (only here: keep it)."""
    client = client_key(request)
    service.check_client(client, 1)
    sc, options = scenario_from(body)
    run = await service.create(sc, options, client=client)
    response.headers["Location"] = run.links.self
    return created(run, request)


@router.get("", response_model=RunsPublic, summary="Run history, newest first")
async def list_runs(
    request: Request,
    service: ServiceDep,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> Response:
    page = await service.list_runs(offset, limit)

    def body() -> bytes:  # hundreds of runs' models and JSON: on a thread, not the loop
        data = [public(v, request) for v in page.data]
        return RunsPublic(data=data, count=page.count, offset=offset, limit=limit).model_dump_json().encode()

    return Response(await asyncio.to_thread(body), media_type="application/json")


@router.get(
    "/{run_id}",
    response_model=RunPublic,
    responses=_ERRORS,
    summary="Status, reason, scenario, metrics, progress, event log",
)
async def get_run(request: Request, run_id: RunId, service: ServiceDep) -> RunPublic:
    return public(await service.get(run_id), request)


@router.delete(
    "/{run_id}",
    response_model=RunPublic,
    responses={
        **_ERRORS,
        **_FORBIDDEN,
        204: {"description": "a run that had ended was deleted with its data"},
    },
    summary="Cancel a live run, or delete one that has ended",
    dependencies=_CONTROL,
)
async def delete_run(request: Request, run_id: RunId, service: ServiceDep) -> Any:
    """A live run (queued, running, paused) is cancelled at once (200, status
    ``cancelled``; what it recorded is kept). A run that has ended is deleted with its
    recorded series (204)."""
    if service.is_live(run_id):
        return public(await service.cancel(run_id), request)
    await service.delete(run_id)
    return Response(status_code=204)


async def _control(
    service: RunService, run_id: str, kind: ControlKind, payload: Any, response: Response
) -> ControlResult:
    result = await service.control(run_id, kind, payload)
    if not result.applied:
        response.status_code = 202
    return result


_CONTROL_RESPONSES: dict[int | str, dict[str, Any]] = {
    **_ERRORS,
    **_FORBIDDEN,
    202: {"model": ControlResult, "description": "sent; the worker applies it at its next step"},
    429: {"model": ErrorDetail, "description": "the run's event log is full"},
}


@router.post(
    "/{run_id}/gains",
    response_model=ControlResult,
    responses=_CONTROL_RESPONSES,
    dependencies=_CONTROL,
    summary="Change gains of a live run",
)
async def set_gains(
    response: Response, body: GainsUpdate, run_id: RunId, service: ServiceDep
) -> ControlResult:
    """Applied at the worker's next step boundary and recorded in the event log with its
    simulation time. The new set is validated as a whole (422 names the field)."""
    return await _control(
        service, run_id, ControlKind.SET_GAINS, body.model_dump(exclude_none=True), response
    )


@router.post(
    "/{run_id}/pause",
    response_model=ControlResult,
    responses=_CONTROL_RESPONSES,
    dependencies=_CONTROL,
    summary="Pause a live run",
)
async def pause(response: Response, run_id: RunId, service: ServiceDep) -> ControlResult:
    return await _control(service, run_id, ControlKind.PAUSE, None, response)


@router.post(
    "/{run_id}/resume",
    response_model=ControlResult,
    responses=_CONTROL_RESPONSES,
    dependencies=_CONTROL,
    summary="Resume a paused run",
)
async def resume(response: Response, run_id: RunId, service: ServiceDep) -> ControlResult:
    return await _control(service, run_id, ControlKind.RESUME, None, response)


@router.post(
    "/{run_id}/speed",
    response_model=ControlResult,
    responses=_CONTROL_RESPONSES,
    dependencies=_CONTROL,
    summary="Change the playback speed of a live run",
)
async def speed(response: Response, body: SpeedUpdate, run_id: RunId, service: ServiceDep) -> ControlResult:
    return await _control(service, run_id, ControlKind.SPEED, body.speed, response)


class ExportResponse(StreamingResponse):
    """A streamed export that gives its slot back however the response ends (done, the
    client gone, an error)."""

    def __init__(self, export: Export, **kwargs: Any):
        super().__init__(export, media_type=export.media_type, **kwargs)
        self.export = export

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            await self.export.close()


_EXPORT_BUSY: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorDetail},
    429: {"model": ErrorDetail, "description": "max_concurrent_exports are streaming (Retry-After)"},
}


@router.get(
    "/{run_id}/data.csv",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {}}, "description": "the recorded series, the CLI's columns"},
        **_EXPORT_BUSY,
    },
    summary="The recorded series as CSV",
)
async def data_csv(run_id: RunId, service: ServiceDep) -> StreamingResponse:
    export = await service.export(run_id, "csv")
    return ExportResponse(
        export, headers={"Content-Disposition": f'attachment; filename="{export.filename}"'}
    )


@router.get(
    "/{run_id}/data.json",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"application/json": {}},
            "description": '{"columns": [...], "rows": n, "record_rate": Hz, "data": {column: [...]}}',
        },
        **_EXPORT_BUSY,
    },
    summary="The recorded series as columnar JSON",
)
async def data_json(run_id: RunId, service: ServiceDep) -> StreamingResponse:
    return ExportResponse(await service.export(run_id, "json"))
