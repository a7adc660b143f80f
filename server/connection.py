"""The TCP connection under a websocket, for the one thing ASGI cannot do: abort it.

ASGI lets an app close a websocket only with a close frame, which waits for the client to
read what is queued before it. A client dropped for reading too slowly never will, and its
connection (with its send buffers) would live until the keep-alive ping gives up. The
outermost middleware, :class:`KeepTransport`, puts the server's transport in the scope's
``extensions`` so that the websocket handler can reset it (:func:`connection_transport`,
:func:`reset_connection`).

It finds the transport as the attribute of the object whose bound method ``send`` is, which
holds for each of uvicorn's websocket implementations (websockets, websockets-sansio,
wsproto). Under any other server (the test client, say) there is none, and a dropped
client is only closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

_KEY = "auv_ppc.transport"


class KeepTransport:
    """ASGI middleware: a websocket scope gets its connection's transport, if it has one."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket":
            transport = getattr(getattr(send, "__self__", None), "transport", None)
            if isinstance(transport, asyncio.BaseTransport):
                scope.setdefault("extensions", {})[_KEY] = transport
        await self.app(scope, receive, send)


def connection_transport(scope: Scope) -> asyncio.Transport | None:
    transport = (scope.get("extensions") or {}).get(_KEY)
    return transport if isinstance(transport, asyncio.Transport) else None


def reset_connection(transport: asyncio.Transport) -> None:
    """Drop a connection now, with whatever it still had to send: a TCP reset.

    ``abort`` alone discards only what asyncio buffered; closing a socket whose kernel send
    queue is full still sends that queue first (FIN_WAIT1, for as long as the peer does not
    read). A zero linger time makes the close a reset, which frees the queue at once.
    """
    sock = transport.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    transport.abort()
