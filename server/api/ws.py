"""``/ws/runs/{id}``: the run's stream (protocol in :mod:`server.protocol`, README).

Per connection: one bounded, conflating queue (the Subscription) and one writer task that
drains it; a reader task takes client messages. A slow client is dropped by its
subscription; nothing here ever makes the broker or another client wait.

Anyone who passes the guard (:mod:`server.security`) may watch. Control messages need the
run's control token, given as ``?run_token=`` on the handshake, or the server's token (the
guard's): without it each one gets an ``error`` with code ``forbidden``, and the socket
stays open for watching.

:func:`receive_client_json` is how every websocket of this server reads a client frame
(``/ws/studies`` and ``/ws/tunes`` too), so all of them refuse the same frames in the same
words.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sqlite3

from fastapi import APIRouter, Query, WebSocket
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect, WebSocketState

from server.broker import Subscription
from server.connection import connection_transport, reset_connection
from server.exceptions import InvalidInput, LimitExceeded, NotFound, RunError
from server.model import MAX_ID_LENGTH
from server.protocol import (
    CLOSE_BAD_REQUEST,
    CLOSE_BAD_VERSION,
    CLOSE_INTERNAL,
    CLOSE_NORMAL,
    CLOSE_NOT_FOUND,
    CLOSE_TOO_MANY,
    CLOSE_TRY_AGAIN,
    PROTOCOL_VERSION,
    ClientJSON,
    RefusedFrame,
    ack_message,
    client_message,
    describe_client_error,
    error_message,
    read_client_frame,
)
from server.quotas import client_key
from server.security import is_admin
from server.service import RunService
from server.settings import Settings

router = APIRouter(tags=["websocket"])
log = logging.getLogger("auv_ppc.ws")


#: a dropped client gets this long to take its close frame before its connection is reset
DROP_CLOSE_S = 0.3


async def _close(ws: WebSocket, code: int, reason: str = "", timeout: float = 1.0) -> None:
    if ws.client_state == WebSocketState.CONNECTED:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.close(code, reason[:120]), timeout)


async def _drop(ws: WebSocket, reason: str) -> None:
    """Close a client that fell behind, and free its connection within a second.

    Its send buffer is full (that is why it was dropped), so neither the close frame nor a
    graceful close would get through: the socket would sit in FIN_WAIT1 with megabytes
    queued in the kernel until the client read them or TCP gave up. After a short grace the
    connection is reset instead (SO_LINGER 0, then abort), which frees those buffers at once.
    """
    await _close(ws, CLOSE_TRY_AGAIN, reason, timeout=DROP_CLOSE_S)
    transport = connection_transport(ws.scope)
    if transport is None:
        return
    reset_connection(transport)


async def _refuse(ws: WebSocket, run_id: str, code: str, message: str, close_code: int) -> None:
    """The handshake is accepted, the documented ``error`` sent, then the socket closed."""
    await ws.send_text(error_message(run_id, code, message).encode(0))
    await _close(ws, close_code, message)


@router.websocket("/ws/runs/{run_id}", name="run_ws")
async def run_ws(
    websocket: WebSocket,
    run_id: str,
    v: str | None = Query(None),
    run_token: str | None = Query(None),
) -> None:
    """``v`` is read as text and checked here, not by FastAPI, so a bad one gets the
    documented error and close code 4400 instead of a refused handshake (HTTP 403).
    ``run_token`` lets this socket's control messages through."""
    service: RunService = websocket.app.state.service
    await websocket.accept()
    if len(run_id) > MAX_ID_LENGTH:
        message = f"run_id: at most {MAX_ID_LENGTH} characters (got {len(run_id)}); no run has such an id"
        return await _refuse(websocket, run_id[:MAX_ID_LENGTH], "invalid_message", message, CLOSE_BAD_REQUEST)
    if v is not None and v.strip() != str(PROTOCOL_VERSION):
        shown = v if len(v) <= 20 else v[:17] + "..."
        message = f"v: this server speaks protocol {PROTOCOL_VERSION}, not {shown!r}"
        return await _refuse(websocket, run_id, "unsupported_protocol", message, CLOSE_BAD_VERSION)
    try:
        sub = await service.subscribe(run_id)
    except (NotFound, LimitExceeded) as exc:
        not_found = isinstance(exc, NotFound)
        await websocket.send_text(
            error_message(run_id, "not_found" if not_found else "too_many_clients", exc.detail).encode(0)
        )
        return await _close(websocket, CLOSE_NOT_FOUND if not_found else CLOSE_TOO_MANY, exc.detail)
    except sqlite3.Error as exc:  # an ended run is read back from storage
        log.error("storage error opening the stream of run %s: %s", run_id, exc)
        message, _ = service.storage_failed(exc)
        return await _refuse(websocket, run_id, "storage", message, CLOSE_INTERNAL)
    writer = asyncio.create_task(_write(websocket, sub))
    access = _Access(service, run_id, run_token, is_admin(websocket.scope), client_key(websocket))
    reader = asyncio.create_task(_read(websocket, sub, service, run_id, access))
    dropped = asyncio.create_task(sub.dropped_event.wait())
    try:
        await asyncio.wait({writer, reader, dropped}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (reader, dropped):
            task.cancel()
        if (sub.dropped or sub.failed) and not writer.done():
            writer.cancel()
        sub.close()
        if not writer.done():
            writer.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await writer
    if sub.failed:
        await _refuse(websocket, run_id, "storage", sub.failed, CLOSE_INTERNAL)
    elif sub.dropped:
        log.warning("dropped a websocket client of run %s: %s", run_id, sub.dropped)
        await _drop(websocket, sub.dropped)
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


class _Access:
    """Whether this socket may control its run: asked of the service at its first control
    message, and remembered once granted."""

    def __init__(self, service: RunService, run_id: str, run_token: str | None, admin: bool, client: str):
        self.service = service
        self.run_id = run_id
        self.run_token = run_token or None
        self.client = client  # its quota key: a user controls the runs they started
        self.granted = admin

    async def check(self) -> None:
        """Forbidden (or NotFound) unless the socket may control the run."""
        if not self.granted:
            await self.service.authorize(self.run_id, self.run_token, client=self.client)
            self.granted = True


async def receive_client_json(ws: WebSocket, limit: int) -> ClientJSON | RefusedFrame | None:
    """The next client frame, read as every websocket of this server reads one: ``None``
    when the client has gone, else its JSON value or why it was refused
    (:func:`server.protocol.read_client_frame`: binary, over ``limit`` bytes, not JSON)."""
    try:
        message = await ws.receive()
    except (WebSocketDisconnect, RuntimeError):
        return None
    if message["type"] == "websocket.disconnect":
        return None
    return read_client_frame(message.get("text"), message.get("bytes"), limit)


async def _read(ws: WebSocket, sub: Subscription, service: RunService, run_id: str, access: _Access) -> None:
    settings: Settings = ws.app.state.settings
    limit = settings.max_ws_message_bytes
    while True:
        frame = await receive_client_json(ws, limit)
        if frame is None:
            return
        if isinstance(frame, RefusedFrame):
            sub.put(error_message(run_id, frame.code, frame.message, frame.errors))
            continue
        try:
            cm = client_message(frame.value)
        except (ValueError, ValidationError) as exc:
            sub.put(
                error_message(
                    run_id, "invalid_message", "the message was refused", describe_client_error(exc)
                )
            )
            continue
        kind, payload = cm.control()
        try:
            await access.check()
            result = await service.control(run_id, kind, payload)
        except RunError as exc:
            errors = [m for _, m in exc.errors] if isinstance(exc, InvalidInput) else []
            sub.put(error_message(run_id, exc.code, exc.detail, errors, cm.id))
            continue
        except Exception:  # a bug: say so to the client, keep the socket and this reader
            log.exception("control %s of run %s failed", kind, run_id)
            sub.put(error_message(run_id, "error", f"{kind} failed inside the server", [], cm.id))
            continue
        if cm.id is not None:
            sub.put(ack_message(run_id, cm.id, result.applied, result.event))
