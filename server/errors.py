"""Errors as part of the API: every 422 names the field and its bound, nothing leaks a traceback.

422 bodies keep FastAPI's documented shape, ``{"detail": [{"loc", "msg", "type"}]}``, with
``loc`` the field's path as overrides spell it (``["body", "controller", "gains", "K2"]``,
without the tags pydantic inserts for unions) and ``msg`` a sentence with the bound and the
value given ("must be less than or equal to 3600 (got 5000.0)"). Other errors are
``{"detail": "a sentence"}``. A storage error is a 503 "try again later" when it may pass
(the file is busy or locked), and a 500 saying the file is damaged, and what to do, when
SQLite says it is: waiting would not mend it.
"""

from __future__ import annotations

import logging
import math
import sqlite3
import sys
from collections.abc import Sequence

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.exceptions import InvalidInput, LimitExceeded, RunError, StorageFull
from server.schemas import BODY_TAGS
from sim_core.errors import field_path, sentence

log = logging.getLogger("auv_ppc.api")


def clean_loc(loc: Sequence[int | str]) -> list[int | str]:
    """A request error's location as overrides spell it: without the body's own union tag
    (``run`` or ``scenario``) and the Scenario's union tags."""
    parts = list(loc)
    if len(parts) > 1 and parts[0] == "body" and parts[1] in BODY_TAGS:
        del parts[1]
    return field_path(parts)


def encodable(value: object) -> object:
    """``value`` with every string made encodable as UTF-8: a lone surrogate (which JSON text
    can carry, as ``"\\ud800"``) is written as its escape, so the error naming it can be sent."""
    if isinstance(value, str):
        return value.encode("utf-8", "backslashreplace").decode("utf-8")
    if isinstance(value, list | tuple):
        return [encodable(v) for v in value]
    if isinstance(value, dict):
        return {encodable(k): encodable(v) for k, v in value.items()}
    return value


def json_position(doc: object, pos: int) -> str:
    """Where character ``pos`` of a request body is, as a person finds it in an editor."""
    if not isinstance(doc, str):
        return f"character {pos}"
    line = doc.count("\n", 0, pos) + 1
    column = pos - (doc.rfind("\n", 0, pos) + 1) + 1
    return f"line {line}, column {column} (character {pos})"


#: why a body that is not JSON could not be read, by what the parser raised (FastAPI says
#: only "There was an error parsing the body", a 400 that names nothing)
def unreadable_body(cause: BaseException | None) -> str:
    if isinstance(cause, UnicodeDecodeError):
        bad = cause.object[cause.start : cause.start + 1]
        return f"the body is not valid UTF-8 (byte {cause.start} is {bad!r})"
    if isinstance(cause, RecursionError):
        return (
            "the body is nested too deeply to read (arrays or objects inside each other, about 1,000 levels)"
        )
    if isinstance(cause, ValueError) and "digits" in str(cause):
        return (
            f"the body holds a number with more than {sys.get_int_max_str_digits()} digits (the most "
            "an integer may have here)"
        )
    return f"the body could not be read as JSON ({type(cause).__name__ if cause else 'unknown error'})"


def validation_items(
    exc: ValidationError | RequestValidationError, prefix: tuple[int | str, ...] = ()
) -> list[dict[str, object]]:
    items: list[dict[str, object]] = []
    body = getattr(exc, "body", None)
    for e in exc.errors():
        msg = sentence(e)
        if e["type"] == "json_invalid" and len(e["loc"]) == 2 and isinstance(e["loc"][1], int):
            reason = (e.get("ctx") or {}).get("error", "not valid JSON")
            msg = f"the body is not valid JSON at {json_position(body, e['loc'][1])}: {reason}"
        item = {"loc": clean_loc(prefix + tuple(e["loc"])), "msg": msg, "type": e["type"]}
        if item not in items:  # a path parameter a dependency shares is checked twice
            items.append(item)
    return items


def invalid_response(items: list[dict[str, object]]) -> JSONResponse:
    return JSONResponse(status_code=422, content={"detail": encodable(items)})


def too_large(limit: int) -> JSONResponse:
    """413 for a request body over the server's ``max_request_bytes``."""
    return JSONResponse(
        status_code=413,
        content={
            "detail": f"body: the request body is larger than {limit} bytes (the server's max_request_bytes)"
        },
        headers={"Connection": "close"},
    )


def run_error_response(exc: RunError) -> JSONResponse:
    """``{"detail": sentence}``; a limit also names its setting (``"limit"``), and a 429
    says when to try again (``Retry-After``, whole seconds, at least 1)."""
    content: dict[str, object] = {"detail": exc.detail}
    headers = None
    if isinstance(exc, LimitExceeded | StorageFull) and exc.limit:
        content["limit"] = exc.limit
    if isinstance(exc, LimitExceeded):
        wait = 5.0 if exc.retry_after is None else exc.retry_after
        headers = {"Retry-After": str(max(1, math.ceil(wait)))}
    return JSONResponse(status_code=exc.status_code, content=content, headers=headers)


def install(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _request_invalid(request: Request, exc: RequestValidationError):
        return invalid_response(validation_items(exc))

    @app.exception_handler(InvalidInput)
    async def _invalid(request: Request, exc: InvalidInput):
        # the service's empty location is the request as a whole: for REST, its body
        return invalid_response(
            [{"loc": list(loc) or ["body"], "msg": msg, "type": "value_error"} for loc, msg in exc.errors]
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        """The framework's own errors, in the house shape, naming what was asked."""
        detail = exc.detail
        asked = f"{request.method} {request.url.path[:200]}"
        if exc.status_code == 400 and detail == "There was an error parsing the body":
            item: dict[str, object] = {
                "loc": ["body"],
                "msg": unreadable_body(exc.__cause__),
                "type": "json_invalid",
            }
            return invalid_response([item])
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"not found: {asked} (no such endpoint)"
        elif exc.status_code == 405 and detail == "Method Not Allowed":
            detail = f"method not allowed: {asked}"
        return JSONResponse(
            status_code=exc.status_code, content={"detail": encodable(detail)}, headers=exc.headers
        )

    @app.exception_handler(RunError)
    async def _run_error(request: Request, exc: RunError):
        return run_error_response(exc)

    @app.exception_handler(sqlite3.Error)
    async def _storage(request: Request, exc: sqlite3.Error):
        log.error("storage error in %s %s: %s", request.method, request.url.path, exc)
        detail, passing = request.app.state.service.storage_failed(exc)
        if not passing:  # damaged: waiting will not mend it, so no Retry-After
            return JSONResponse(status_code=500, content={"detail": detail})
        return JSONResponse(status_code=503, content={"detail": detail}, headers={"Retry-After": "5"})

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):  # pragma: no cover - a bug
        log.exception("unhandled error in %s %s", request.method, request.url.path)
        return JSONResponse(status_code=500, content={"detail": "internal error; see the server log"})
