"""``/api/runs``: create, list, inspect, control, cancel/delete and export runs."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Query, Request, Response
from fastapi.responses import StreamingResponse
from pydantic import ValidationError

from server.api.deps import ManagerDep
from server.errors import clean_loc, sentence
from server.export import csv_pieces, json_pieces
from server.manager import InvalidInput, RunManager
from server.schemas import (
    ControlPublic,
    GainsUpdate,
    Message,
    RunCreate,
    RunCreateBody,
    RunOptions,
    RunPublic,
    RunsPublic,
    SpeedUpdate,
)
from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.scenario import Scenario

router = APIRouter(prefix="/api/runs", tags=["runs"])

RunId = Annotated[str, Path(max_length=64, description="the run's id")]
_ERRORS = {404: {"model": Message, "description": "no such run"},
           409: {"model": Message, "description": "the run is not in a state that allows it"}}


# --- building a scenario from a request -------------------------------------------------


def _ts(x: float | None) -> datetime | None:
    return None if x is None else datetime.fromtimestamp(x, UTC)


def scenario_from(body: RunCreate | Scenario) -> tuple[Scenario, RunOptions]:
    """The Scenario and streaming options a request asks for (InvalidInput if it cannot be)."""
    if isinstance(body, Scenario):
        return body, RunOptions()
    options = RunOptions(speed=body.speed, frame_rate=body.frame_rate, paused=body.paused)
    if body.preset is not None:
        if body.preset not in preset_names():
            raise InvalidInput([(("body", "preset"), (
                f"no preset named {body.preset!r}; known: {', '.join(preset_names())}"))])
        sc = load_preset(body.preset)
    else:
        sc = body.scenario
    if body.overrides:
        try:
            sc = with_overrides(sc, body.overrides)
        except ValidationError as exc:
            errors = []
            for e in exc.errors():
                path = ".".join(str(p) for p in clean_loc(e["loc"]))
                errors.append(((("body", "overrides", path) if path else ("body", "overrides")),
                               sentence(e)))
            raise InvalidInput(errors) from None
        except Exception as exc:  # any override that cannot be applied is bad input
            text = str(exc).strip("'\"")
            path = text.split(":", 1)[0] if ":" in text else ""
            loc = ("body", "overrides", path) if path in body.overrides else ("body", "overrides")
            raise InvalidInput([(loc, text)]) from None
    return sc, options


def run_public(view: dict, request: Request) -> dict:
    rid = view["id"]
    sc = view["scenario"]
    ws = str(request.url_for("run_ws", run_id=rid))
    ws = "ws" + ws[4:] if ws.startswith("http") else ws
    duration = float(sc.get("duration") or 0.0)
    t = float(view.get("t_end") or 0.0)
    opts = view.get("options") or {}
    base = f"/api/runs/{rid}"
    return {
        "id": rid, "status": view["status"], "reason": view.get("reason"),
        "created": _ts(view["created"]), "started": _ts(view.get("started")),
        "finished": _ts(view.get("finished")), "name": sc.get("name", ""),
        "law": sc.get("controller", {}).get("law", "ppc"), "group": view.get("group"),
        "scenario": sc, "metrics": view.get("metrics"),
        "progress": {"t": t, "duration": duration,
                     "fraction": min(1.0, max(0.0, t / duration)) if duration else 0.0,
                     "rows": int(view.get("rows") or 0), "speed": opts.get("speed", 1.0),
                     "frame_rate": opts.get("frame_rate", 30.0), "paused": view.get("paused", False),
                     "clients": view.get("clients", 0)},
        "events": view.get("events") or [],
        "ws_url": ws,
        "links": {"self": base, "ws": f"/ws/runs/{rid}", "data_csv": f"{base}/data.csv",
                  "data_json": f"{base}/data.json"},
    }


# --- endpoints --------------------------------------------------------------------------

_BODY_DOC = ("A Scenario (as GET /api/presets/{name} returns), or "
             '{"preset": NAME, "overrides": {"dotted.path": value}} or {"scenario": {...}}, '
             "with optional speed, frame_rate and paused.")


@router.post("", status_code=201, response_model=RunPublic, summary="Start a run",
             responses={422: {"description": "invalid scenario: names the field and its bound"},
                        429: {"model": Message, "description": "too many runs queued"}})
async def create_run(request: Request, response: Response,
                     body: Annotated[RunCreateBody, Body(description=_BODY_DOC)],
                     manager: ManagerDep) -> dict:
    """Queue a run; it starts as soon as a worker is free. The response has its websocket
    URL (``ws_url``) to stream it."""
    sc, options = scenario_from(body)
    view = await manager.create(sc, options)
    response.headers["Location"] = f"/api/runs/{view['id']}"
    return run_public(view, request)


@router.get("", response_model=RunsPublic, summary="Run history, newest first")
async def list_runs(request: Request, manager: ManagerDep,
                    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
                    limit: Annotated[int, Query(ge=1, le=500)] = 50) -> dict:
    views, count = await manager.list(offset, limit)
    return {"data": [run_public(v, request) for v in views], "count": count, "offset": offset,
            "limit": limit}


@router.get("/{run_id}", response_model=RunPublic, responses=_ERRORS,
            summary="Status, reason, scenario, metrics, progress, event log")
async def get_run(request: Request, run_id: RunId,
                  manager: ManagerDep) -> dict:
    return run_public(await manager.get(run_id), request)


@router.delete("/{run_id}", response_model=RunPublic, responses={
    **_ERRORS, 204: {"description": "a run that had ended was deleted with its data"}},
    summary="Cancel a live run, or delete one that has ended")
async def delete_run(request: Request, run_id: RunId,
                     manager: ManagerDep) -> Any:
    """A live run (queued, running, paused) is cancelled at once (200, status
    ``cancelled``; what it recorded is kept). A run that has ended is deleted with its
    recorded series (204)."""
    if run_id in manager.live_ids():
        return run_public(await manager.cancel(run_id), request)
    await manager.delete(run_id)
    return Response(status_code=204)


async def _control(manager: RunManager, run_id: str, kind: str, payload: Any,
                   response: Response) -> dict:
    applied, event = await manager.control(run_id, kind, payload)
    view = await manager.get(run_id)
    if not applied:
        response.status_code = 202
    return {"run_id": run_id, "status": view["status"], "applied": applied, "event": event}


_CONTROL_RESPONSES = {**_ERRORS, 202: {"model": ControlPublic,
                                       "description": "sent; the worker applies it at its next step"},
                      429: {"model": Message, "description": "the run's event log is full"}}


@router.post("/{run_id}/gains", response_model=ControlPublic, responses=_CONTROL_RESPONSES,
             summary="Change gains of a live run")
async def set_gains(response: Response, body: GainsUpdate, run_id: RunId,  # type: ignore[valid-type]
                    manager: ManagerDep) -> dict:
    """Applied at the worker's next step boundary and recorded in the event log with its
    simulation time. The new set is validated as a whole (422 names the field)."""
    return await _control(manager, run_id, "set_gains", body.model_dump(exclude_none=True), response)


@router.post("/{run_id}/pause", response_model=ControlPublic, responses=_CONTROL_RESPONSES,
             summary="Pause a live run")
async def pause(response: Response, run_id: RunId,
                manager: ManagerDep) -> dict:
    return await _control(manager, run_id, "pause", None, response)


@router.post("/{run_id}/resume", response_model=ControlPublic, responses=_CONTROL_RESPONSES,
             summary="Resume a paused run")
async def resume(response: Response, run_id: RunId,
                 manager: ManagerDep) -> dict:
    return await _control(manager, run_id, "resume", None, response)


@router.post("/{run_id}/speed", response_model=ControlPublic, responses=_CONTROL_RESPONSES,
             summary="Change the playback speed of a live run")
async def speed(response: Response, body: SpeedUpdate, run_id: RunId,
                manager: ManagerDep) -> dict:
    return await _control(manager, run_id, "speed", body.speed, response)


@router.get("/{run_id}/data.csv", response_class=StreamingResponse, responses={
    200: {"content": {"text/csv": {}}, "description": "the recorded series, the CLI's columns"},
    404: {"model": Message}}, summary="The recorded series as CSV")
async def data_csv(run_id: RunId, manager: ManagerDep):
    view, rows = await manager.series(run_id)
    return StreamingResponse(csv_pieces(rows), media_type="text/csv", headers={
        "Content-Disposition": f'attachment; filename="{run_id}.csv"'})


@router.get("/{run_id}/data.json", response_class=StreamingResponse, responses={
    200: {"content": {"application/json": {}},
          "description": '{"columns": [...], "rows": n, "record_rate": Hz, "data": {column: [...]}}'},
    404: {"model": Message}}, summary="The recorded series as columnar JSON")
async def data_json(run_id: RunId, manager: ManagerDep):
    view, rows = await manager.series(run_id)
    return StreamingResponse(json_pieces(run_id, view["scenario"]["record_rate"], rows),
                             media_type="application/json")
