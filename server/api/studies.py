"""``/api/studies``, ``/api/tunes`` and their streams ``/ws/studies/{id}``, ``/ws/tunes/{id}``.

Everything goes through :class:`server.studies.StudyService` (``app.state.studies``). The
guard (:mod:`server.security`) already checks Host, the server token, Origin and the JSON
content type of every route here; cancel and resume also need the study's (or tune's)
control token, as ``X-Run-Token`` (REST) or ``?run_token=`` (websocket), or the admin's.

Stream messages (JSON text): ``hello`` (the status view now), then one ``sample`` per
stored sample (``index``, ``values``, key ``kpis``, ``stored``, ``total``) or one ``trial``
per finished trial (``trial``, ``params``, ``objective``, ``feasible``, ``best``: the best so
far), then a final ``status`` (``final: true``, the view), then the server closes (1000). A
client may send ``{"type": "cancel"}`` (with the control token); it gets an ``error``
(code ``forbidden``) without. Client frames are read as on ``/ws/runs`` (binary, over
``max_ws_message_bytes``, not JSON: an ``error`` with the same code and sentence there), and
anything but a cancel is an ``invalid_message``; each ``error`` has ``id`` (the study's or
tune's), ``code``, ``message`` and ``errors`` (details, maybe empty), and the socket stays open.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import AsyncIterator
from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, Header, Path, Query, Request, Response, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask
from starlette.websockets import WebSocketState

from server.api.ws import receive_client_json
from server.exceptions import InvalidInput, RunError
from server.model import ErrorDetail
from server.protocol import CLOSE_NORMAL, CLOSE_NOT_FOUND, CLOSE_TRY_AGAIN, RefusedFrame
from server.quotas import client_key
from server.security import is_admin
from server.settings import Settings
from server.studies import (
    StreamError,
    StudiesPage,
    StudyCreated,
    StudyResults,
    StudyService,
    StudyView,
    TuneCreated,
    TunesPage,
    TuneView,
    ValuesRefused,
)
from server.tokens import RUN_TOKEN_HEADER
from sim_core.scenario import Scenario
from studies.spec import DEFER_VALUE_CHECKS, SAMPLE_LIMIT, Study
from studies.tune import TuneSpec

log = logging.getLogger("auv_ppc.studies")

#: the OpenAPI descriptions of this module's tags
OPENAPI_TAGS: list[dict[str, Any]] = [
    {
        "name": "studies",
        "description": (
            "Sweeps and Monte Carlo studies over Scenario fields (a Study, as `auv-ppc study run` "
            "reads it): each sample's KPIs are stored as it arrives, the summary gives the fraction "
            "held with its Wilson interval, the results are the CLI's results.csv. The same spec "
            "again resumes it. Progress streams at `/ws/studies/{id}`."
        ),
    },
    {
        "name": "tunes",
        "description": (
            "Gain tuning (a TuneSpec, as `auv-ppc tune` reads it): TPE trials under the funnel and "
            "input constraints; the best so far as a Scenario for POST /api/runs. Trials stream at "
            "`/ws/tunes/{id}`."
        ),
    },
]

studies_router = APIRouter(prefix="/api/studies", tags=["studies"])
tunes_router = APIRouter(prefix="/api/tunes", tags=["tunes"])
ws_router = APIRouter(tags=["websocket"])

JobId = Annotated[str, Path(max_length=64, pattern=r"^[0-9a-f]{1,64}$", description="the id")]
TokenHeader = Annotated[
    str | None,
    Header(alias=RUN_TOKEN_HEADER, max_length=512, description="the control_token from the create response"),
]


def get_studies(request: Request) -> StudyService:
    service: StudyService = request.app.state.studies
    return service


StudiesDep = Annotated[StudyService, Depends(get_studies)]


async def spec_scope(request: Request) -> AsyncIterator[None]:
    """While a Study body is validated (FastAPI solves dependencies first, in the same
    task): the server's sample limit, checked before any value, and no per-value checks on
    the event loop (``create_study`` has a checker process run them, :func:`checked_values`)."""
    settings: Settings = request.app.state.settings
    limit = SAMPLE_LIMIT.set((settings.max_study_samples, "max_study_samples"))
    defer = DEFER_VALUE_CHECKS.set(True)
    try:
        yield
    finally:
        DEFER_VALUE_CHECKS.reset(defer)
        SAMPLE_LIMIT.reset(limit)


async def checked_values(study: Study, service: StudyService, budget_s: float) -> Study:
    """The Study's per-value checks (a Scenario validation per axis value), in a checker
    process within ``budget_s`` (:mod:`server.studies.checks`): a 422 naming each refused
    value, or the budget."""
    try:
        return await service.check_values(study)
    except ValuesRefused as exc:
        raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in exc.errors]) from None
    except TimeoutError:
        raise InvalidInput(
            [
                (
                    ("body", "axes"),
                    f"checking every axis value took longer than {budget_s:g} s (the server's "
                    "spec_check_budget_s); give fewer grid values, or smaller ones",
                )
            ]
        ) from None


_NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"model": ErrorDetail, "description": "no such id"}}
_CONTROL: dict[int | str, dict[str, Any]] = {
    **_NOT_FOUND,
    403: {
        "model": ErrorDetail,
        "description": f"neither the control token ({RUN_TOKEN_HEADER}) nor the admin's",
    },
    409: {"model": ErrorDetail, "description": "not running (cancel), or running or complete (resume)"},
}
_LIMITS: dict[int | str, dict[str, Any]] = {
    422: {"description": "a bad spec, or over a limit (max_study_samples, max_tune_trials): names the field"},
    429: {
        "model": ErrorDetail,
        "description": (
            "max_concurrent_studies or max_studies_per_client are running (Retry-After; `limit` names "
            "the setting); studies are not queued"
        ),
    },
}


async def study_control(
    request: Request, study_id: JobId, service: StudiesDep, x_run_token: TokenHeader = None
) -> None:
    await service.authorize(
        "study", study_id, x_run_token, admin=is_admin(request.scope), client=client_key(request)
    )


async def tune_control(
    request: Request, tune_id: JobId, service: StudiesDep, x_run_token: TokenHeader = None
) -> None:
    await service.authorize(
        "tune", tune_id, x_run_token, admin=is_admin(request.scope), client=client_key(request)
    )


# --- studies ------------------------------------------------------------------------------


@studies_router.post(
    "",
    status_code=201,
    response_model=StudyCreated,
    summary="Start (or resume) a study",
    responses={
        **_LIMITS,
        200: {"model": StudyCreated, "description": "the same spec, complete already"},
        409: {"model": ErrorDetail, "description": "the same spec is running"},
    },
)
async def create_study(
    request: Request,
    response: Response,
    _scope: Annotated[None, Depends(spec_scope)],
    study: Annotated[Study, Body(description="a Study, as `auv-ppc study run SPEC.json` reads it")],
    service: StudiesDep,
) -> StudyCreated:
    """Checked like a Scenario before anything runs (422 naming the field). The id is the
    spec's digest: the same spec again resumes the stored study (``resumed``), computing
    only the missing samples; one complete already is returned as it is (200). The
    ``control_token`` is shown only here."""
    study = await checked_values(study, service, request.app.state.settings.spec_check_budget_s)
    created = await service.create_study(study, client=client_key(request))
    if created.stored >= created.total and created.status != "running":
        response.status_code = 200
    response.headers["Location"] = created.links.self
    return created


@studies_router.get("", response_model=StudiesPage, summary="Every stored study, newest first")
async def list_studies(service: StudiesDep) -> StudiesPage:
    return await service.list_studies()


@studies_router.get(
    "/{study_id}",
    response_model=StudyView,
    responses=_NOT_FOUND,
    summary="Status, progress (stored/total), fraction held (Wilson interval), KPI quantiles",
)
async def get_study(study_id: JobId, service: StudiesDep) -> StudyView:
    return await service.get_study(study_id)


@studies_router.get(
    "/{study_id}/spec", response_model=Study, responses=_NOT_FOUND, summary="The study's spec"
)
async def get_spec(study_id: JobId, service: StudiesDep) -> Study:
    return await service.study_spec(study_id)


@studies_router.get(
    "/{study_id}/results",
    response_model=StudyResults,
    responses={
        **_NOT_FOUND,
        200: {
            "content": {"application/json": {}, "text/csv": {}},
            "description": "the stored samples, one row each: results.csv's columns (JSON: rows of values)",
        },
    },
    summary="The results table (JSON, or CSV with Accept: text/csv or ?format=csv)",
)
async def get_results(
    request: Request,
    study_id: JobId,
    service: StudiesDep,
    format: Annotated[Literal["json", "csv"] | None, Query(description="csv: the CLI's results.csv")] = None,
    offset: Annotated[int, Query(ge=0, le=10**9, description="JSON only: rows to skip")] = 0,
    limit: Annotated[int | None, Query(ge=1, le=100_000, description="JSON only: rows at most")] = None,
) -> Any:
    """CSV is ``auv-ppc study run --out``'s file: ``sample``, one column per axis (and drawn
    seed), ``status``, ``end_cause``, ``held`` and the KPIs."""
    wants_csv = format == "csv" or (format is None and "text/csv" in request.headers.get("accept", ""))
    if not wants_csv:
        return await service.results(study_id, offset, limit)
    path = await service.results_csv(study_id)
    return FileResponse(
        path,
        media_type="text/csv",
        filename=f"study-{study_id}.csv",
        background=BackgroundTask(FilePath(path).unlink, missing_ok=True),
    )


@studies_router.get(
    "/{study_id}/samples/{index}/scenario",
    response_model=Scenario,
    responses=_NOT_FOUND,
    summary="The Scenario of one sample (POST it to /api/runs to replay the sample)",
)
async def sample_scenario(
    study_id: JobId, index: Annotated[int, Path(ge=0, le=10**9)], service: StudiesDep
) -> Scenario:
    return await service.sample_scenario(study_id, index)


@studies_router.post(
    "/{study_id}/cancel",
    response_model=StudyView,
    responses=_CONTROL,
    dependencies=[Depends(study_control)],
    summary="Cancel a running study (its stored samples are kept; resumable)",
)
async def cancel_study(study_id: JobId, service: StudiesDep) -> Any:
    return await service.cancel("study", study_id)


@studies_router.delete(
    "/{study_id}",
    response_model=StudyView,
    responses={**_CONTROL, 204: {"description": "a study that had ended was deleted with its samples"}},
    dependencies=[Depends(study_control)],
    summary="Cancel a running study, or delete one that has ended",
)
async def delete_study(study_id: JobId, service: StudiesDep) -> Any:
    """As a run's DELETE: a running study is cancelled (200, its view; what it stored is
    kept), one that has ended is deleted with its samples and results (204)."""
    view = await service.delete_study(study_id)
    return Response(status_code=204) if view is None else view


@studies_router.post(
    "/{study_id}/resume",
    response_model=StudyView,
    responses={**_CONTROL, 429: _LIMITS[429]},
    dependencies=[Depends(study_control)],
    summary="Resume an interrupted or cancelled study (only the missing samples run)",
)
async def resume_study(request: Request, study_id: JobId, service: StudiesDep) -> StudyView:
    return await service.resume_study(study_id, client=client_key(request))


# --- tunes --------------------------------------------------------------------------------


@tunes_router.post(
    "", status_code=201, response_model=TuneCreated, responses=_LIMITS, summary="Start a gain tune"
)
async def create_tune(
    request: Request,
    response: Response,
    spec: Annotated[TuneSpec, Body(description="a TuneSpec, as `auv-ppc tune SPEC.json` reads it")],
    service: StudiesDep,
) -> TuneCreated:
    """TPE (optuna) with the spec's seed, trials one after another on a local pool; stream
    its trials at ``/ws/tunes/{id}``. The ``control_token`` is shown only here."""
    created = await service.create_tune(spec, client=client_key(request))
    response.headers["Location"] = created.links.self
    return created


@tunes_router.get("", response_model=TunesPage, summary="Every tune, newest first")
async def list_tunes(service: StudiesDep) -> TunesPage:
    return await service.list_tunes()


@tunes_router.get(
    "/{tune_id}",
    response_model=TuneView,
    responses=_NOT_FOUND,
    summary="Status, trials done, best so far and every trial (the best-so-far curve)",
)
async def get_tune(tune_id: JobId, service: StudiesDep) -> TuneView:
    return await service.get_tune(tune_id)


@tunes_router.get(
    "/{tune_id}/best",
    response_model=Scenario,
    responses={404: {"model": ErrorDetail, "description": "no such tune, or no feasible trial yet"}},
    summary="The best gains so far as a Scenario (POST it to /api/runs to run it)",
)
async def best(tune_id: JobId, service: StudiesDep) -> Scenario:
    return await service.best_scenario(tune_id)


@tunes_router.post(
    "/{tune_id}/cancel",
    response_model=TuneView,
    responses=_CONTROL,
    dependencies=[Depends(tune_control)],
    summary="Cancel a running tune (after the trial it is in)",
)
async def cancel_tune(tune_id: JobId, service: StudiesDep) -> Any:
    return await service.cancel("tune", tune_id)


@tunes_router.delete(
    "/{tune_id}",
    response_model=TuneView,
    responses=_CONTROL,
    dependencies=[Depends(tune_control)],
    summary="Cancel a running tune (as POST .../cancel)",
)
async def delete_tune(tune_id: JobId, service: StudiesDep) -> Any:
    return await service.cancel("tune", tune_id)


# --- streams ------------------------------------------------------------------------------


def _wants_cancel(value: Any) -> bool:
    return isinstance(value, dict) and value.get("type") == "cancel"


async def _stream(ws: WebSocket, kind: Literal["study", "tune"], job_id: str, run_token: str | None) -> None:
    service: StudyService = ws.app.state.studies
    settings: Settings = ws.app.state.settings
    await ws.accept()
    try:
        hello, sub = await service.subscribe(kind, job_id)
    except RunError as exc:
        await ws.send_text(json.dumps(StreamError(job_id, exc.code, exc.detail).wire()))
        await ws.close(CLOSE_NOT_FOUND, exc.detail[:120])
        return
    admin, client = is_admin(ws.scope), client_key(ws)

    async def write() -> None:
        await ws.send_text(json.dumps(hello.wire()))
        while True:
            msg = await sub.get()
            if msg is None:
                return
            await ws.send_text(json.dumps(msg.wire()))

    async def read() -> None:
        """Frames are read and refused as on ``/ws/runs`` (:func:`receive_client_json`);
        what is left to this stream is that the one message is a cancel."""
        while True:
            frame = await receive_client_json(ws, settings.max_ws_message_bytes)
            if frame is None:
                return
            if isinstance(frame, RefusedFrame):
                sub.put(StreamError(job_id, frame.code, frame.message, tuple(frame.errors)))
                continue
            if not _wants_cancel(frame.value):
                sub.put(StreamError(job_id, "invalid_message", 'send {"type": "cancel"}'))
                continue
            try:
                await service.authorize(kind, job_id, run_token, admin=admin, client=client)
                await service.cancel(kind, job_id)
            except RunError as exc:
                sub.put(StreamError(job_id, exc.code, exc.detail))

    writer = asyncio.create_task(write())
    reader = asyncio.create_task(read())
    try:
        await asyncio.wait({writer, reader}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        reader.cancel()
        service.unsubscribe(job_id, sub)
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await asyncio.wait_for(writer, 2.0)
    if ws.client_state == WebSocketState.CONNECTED:
        code, reason = (CLOSE_TRY_AGAIN, sub.dropped) if sub.dropped else (CLOSE_NORMAL, "")
        with contextlib.suppress(Exception):
            await ws.close(code, (reason or "")[:120])


@ws_router.websocket("/ws/studies/{study_id}", name="study_ws")
async def study_ws(websocket: WebSocket, study_id: str, run_token: str | None = None) -> None:
    """A study's progress: ``hello``, a ``sample`` per stored sample, a final ``status``."""
    await _stream(websocket, "study", study_id[:64], run_token)


@ws_router.websocket("/ws/tunes/{tune_id}", name="tune_ws")
async def tune_ws(websocket: WebSocket, tune_id: str, run_token: str | None = None) -> None:
    """A tune's progress: ``hello``, a ``trial`` per finished trial, a final ``status``."""
    await _stream(websocket, "tune", tune_id[:64], run_token)
