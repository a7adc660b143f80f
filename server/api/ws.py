"""``/ws/runs/{id}``: the run's stream (protocol in :mod:`server.protocol`, README).

Per connection: one bounded, conflating queue (the Subscription) and one writer task that
drains it; a reader task takes client messages. A slow client is dropped by its
subscription; nothing here ever makes the broker or another client wait.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

from fastapi import APIRouter, Query, WebSocket
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect, WebSocketState

from server.broker import Subscription
from server.manager import LimitExceeded, NotFound, RunError, RunManager
from server.protocol import (
    CLOSE_BAD_VERSION,
    CLOSE_NORMAL,
    CLOSE_NOT_FOUND,
    CLOSE_TOO_MANY,
    CLOSE_TRY_AGAIN,
    PROTOCOL_VERSION,
    Message,
    PauseMsg,
    ResumeMsg,
    SetGainsMsg,
    SpeedMsg,
    describe_client_error,
    parse_client_message,
)

router = APIRouter(tags=["websocket"])
log = logging.getLogger("auv_ppc.ws")


def _error(run_id: str, code: str, message: str, errors: list[str] | None = None,
           msg_id=None) -> Message:
    return Message("error", run_id, body={"code": code, "message": message,
                                          "errors": errors or [], "id": msg_id})


async def _close(ws: WebSocket, code: int, reason: str = "") -> None:
    if ws.client_state == WebSocketState.CONNECTED:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.close(code, reason[:120]), 1.0)


@router.websocket("/ws/runs/{run_id}", name="run_ws")
async def run_ws(websocket: WebSocket, run_id: str, v: int | None = Query(None)):
    manager: RunManager = websocket.app.state.manager
    await websocket.accept()
    if v is not None and v != PROTOCOL_VERSION:
        await websocket.send_text(_error(run_id, "unsupported_protocol", (
            f"this server speaks protocol {PROTOCOL_VERSION}, not {v}")).encode(0))
        return await _close(websocket, CLOSE_BAD_VERSION, "unsupported protocol version")
    try:
        sub = await manager.subscribe(run_id)
    except (NotFound, LimitExceeded) as exc:
        not_found = isinstance(exc, NotFound)
        await websocket.send_text(_error(run_id, "not_found" if not_found else "too_many_clients",
                                         exc.detail).encode(0))
        return await _close(websocket, CLOSE_NOT_FOUND if not_found else CLOSE_TOO_MANY, exc.detail)
    writer = asyncio.create_task(_write(websocket, sub))
    reader = asyncio.create_task(_read(websocket, sub, manager, run_id))
    dropped = asyncio.create_task(sub.dropped_event.wait())
    try:
        await asyncio.wait({writer, reader, dropped}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (reader, dropped):
            task.cancel()
        if sub.dropped and not writer.done():
            writer.cancel()
        sub.close()
        if not writer.done():
            writer.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await writer
    if sub.dropped:
        log.warning("dropped a websocket client of run %s: %s", run_id, sub.dropped)
        await _close(websocket, CLOSE_TRY_AGAIN, sub.dropped)
    else:
        await _close(websocket, CLOSE_NORMAL)


async def _write(ws: WebSocket, sub: Subscription) -> None:
    seq = 0
    while True:
        msg = await sub.get()
        if msg is None:
            return
        await ws.send_text(msg.encode(seq))
        seq += 1


async def _read(ws: WebSocket, sub: Subscription, manager: RunManager, run_id: str) -> None:
    limit = ws.app.state.settings.max_ws_message_bytes
    while True:
        try:
            message = await ws.receive()
        except (WebSocketDisconnect, RuntimeError):
            return
        if message["type"] == "websocket.disconnect":
            return
        text = message.get("text")
        if text is None:
            sub.put(_error(run_id, "invalid_message", "messages are JSON text, not binary"))
            continue
        if len(text.encode()) > limit:
            sub.put(_error(run_id, "message_too_large",
                           f"a message may have at most {limit} bytes"))
            continue
        try:
            cm = parse_client_message(text)
        except (ValueError, ValidationError) as exc:
            sub.put(_error(run_id, "invalid_message", "the message was refused",
                           describe_client_error(exc)))
            continue
        if isinstance(cm, SetGainsMsg):
            kind, payload = "set_gains", cm.gains.model_dump(exclude_none=True)
        elif isinstance(cm, PauseMsg):
            kind, payload = "pause", None
        elif isinstance(cm, ResumeMsg):
            kind, payload = "resume", None
        else:
            assert isinstance(cm, SpeedMsg)
            kind, payload = "speed", cm.speed
        try:
            applied, event = await manager.control(run_id, kind, payload)
        except RunError as exc:
            code = {404: "not_found", 409: "conflict", 422: "invalid_message",
                    429: "limit"}.get(exc.status_code, "error")
            errors = [m for _, m in exc.errors] if hasattr(exc, "errors") else []
            sub.put(_error(run_id, code, exc.detail, errors, cm.id))
            continue
        if cm.id is not None:
            sub.put(Message("ack", run_id, body={"id": cm.id, "applied": applied, "event": event}))
