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
from server.exceptions import InvalidInput, LimitExceeded, NotFound, RunError
from server.protocol import (
    CLOSE_BAD_VERSION,
    CLOSE_NORMAL,
    CLOSE_NOT_FOUND,
    CLOSE_TOO_MANY,
    CLOSE_TRY_AGAIN,
    PROTOCOL_VERSION,
    ack_message,
    describe_client_error,
    error_message,
    parse_client_message,
)
from server.service import RunService
from server.settings import Settings

router = APIRouter(tags=["websocket"])
log = logging.getLogger("auv_ppc.ws")


async def _close(ws: WebSocket, code: int, reason: str = "") -> None:
    if ws.client_state == WebSocketState.CONNECTED:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.close(code, reason[:120]), 1.0)


@router.websocket("/ws/runs/{run_id}", name="run_ws")
async def run_ws(websocket: WebSocket, run_id: str, v: int | None = Query(None)) -> None:
    service: RunService = websocket.app.state.service
    await websocket.accept()
    if v is not None and v != PROTOCOL_VERSION:
        await websocket.send_text(
            error_message(
                run_id, "unsupported_protocol", (f"this server speaks protocol {PROTOCOL_VERSION}, not {v}")
            ).encode(0)
        )
        return await _close(websocket, CLOSE_BAD_VERSION, "unsupported protocol version")
    try:
        sub = await service.subscribe(run_id)
    except (NotFound, LimitExceeded) as exc:
        not_found = isinstance(exc, NotFound)
        await websocket.send_text(
            error_message(run_id, "not_found" if not_found else "too_many_clients", exc.detail).encode(0)
        )
        return await _close(websocket, CLOSE_NOT_FOUND if not_found else CLOSE_TOO_MANY, exc.detail)
    writer = asyncio.create_task(_write(websocket, sub))
    reader = asyncio.create_task(_read(websocket, sub, service, run_id))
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


async def _read(ws: WebSocket, sub: Subscription, service: RunService, run_id: str) -> None:
    settings: Settings = ws.app.state.settings
    limit = settings.max_ws_message_bytes
    while True:
        try:
            message = await ws.receive()
        except (WebSocketDisconnect, RuntimeError):
            return
        if message["type"] == "websocket.disconnect":
            return
        text = message.get("text")
        if text is None:
            sub.put(error_message(run_id, "invalid_message", "messages are JSON text, not binary"))
            continue
        if len(text.encode()) > limit:
            sub.put(error_message(run_id, "message_too_large", f"a message may have at most {limit} bytes"))
            continue
        try:
            cm = parse_client_message(text)
        except (ValueError, ValidationError) as exc:
            sub.put(
                error_message(
                    run_id, "invalid_message", "the message was refused", describe_client_error(exc)
                )
            )
            continue
        kind, payload = cm.control()
        try:
            result = await service.control(run_id, kind, payload)
        except RunError as exc:
            errors = [m for _, m in exc.errors] if isinstance(exc, InvalidInput) else []
            sub.put(error_message(run_id, exc.code, exc.detail, errors, cm.id))
            continue
        if cm.id is not None:
            sub.put(ack_message(run_id, cm.id, result.applied, result.event))
