"""The run service's errors: each carries the HTTP status the REST layer answers with.

Framework-free on purpose: the service raises them, :mod:`server.errors` maps them to
responses, the websocket to ``error`` messages, the dashboard to a sentence.
"""

from __future__ import annotations

from collections.abc import Sequence

#: a field's location (e.g. ``("body", "controller", "gains", "K2")``) and a sentence
FieldError = tuple[tuple[int | str, ...], str]


class RunError(Exception):
    status_code = 400
    code = "error"  # the websocket error code

    def __init__(self, detail: str):
        super().__init__(detail)
        self.detail = detail


class NotFound(RunError):
    status_code = 404
    code = "not_found"


class Forbidden(RunError):
    """403: the caller may watch this run, not control it (no control token, a wrong one)."""

    status_code = 403
    code = "forbidden"


class Conflict(RunError):
    status_code = 409
    code = "conflict"


class LimitExceeded(RunError):
    """429: a limit is reached. ``limit`` names the setting, ``retry_after`` (s) says when
    trying again can succeed (None: no telling; the REST layer then says 5 s)."""

    status_code = 429
    code = "limit"

    def __init__(self, detail: str, *, limit: str | None = None, retry_after: float | None = None):
        super().__init__(detail)
        self.limit = limit
        self.retry_after = retry_after


class StorageFull(RunError):
    """507: the storage quota (``max_storage_mb``) has no room for what was asked."""

    status_code = 507
    code = "storage_full"
    limit = "max_storage_mb"


class InvalidInput(RunError):
    """422: ``errors`` is a list of (loc, sentence) naming the field and its bound."""

    status_code = 422
    code = "invalid_message"

    def __init__(self, errors: Sequence[FieldError]):
        super().__init__("; ".join(f"{'.'.join(map(str, loc))}: {m}" if loc else m for loc, m in errors))
        self.errors = list(errors)
