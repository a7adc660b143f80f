"""Run capabilities: the control token each run (or group) gets when it is created.

The token is handed to its creator once, in the create response (``control_token``); the
service keeps only its SHA-256 (in memory and in the ``runs`` table's ``control_hash``), so
neither a listing nor the database file gives it away, and a restarted server still knows
it. Controls (pause, resume, gains, speed, cancel, delete) need it, or the server's token
(:meth:`server.service.RunService.authorize`).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

#: the REST header and the websocket query parameter that carry a run's control token
RUN_TOKEN_HEADER = "X-Run-Token"
RUN_TOKEN_PARAM = "run_token"


def new_token() -> str:
    """A fresh control token: 32 random bytes, URL-safe (43 characters)."""
    return secrets.token_urlsafe(32)


def token_hash(token: str) -> str:
    """What is stored of a token: its SHA-256, hex."""
    return hashlib.sha256(token.encode()).hexdigest()


def matches(token: str | None, stored_hash: str | None) -> bool:
    """``token`` is the one whose hash was stored (constant time); False without either."""
    if token is None or stored_hash is None:
        return False
    return hmac.compare_digest(token_hash(token), stored_hash)
