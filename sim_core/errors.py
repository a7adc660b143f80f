"""Readable validation errors: one sentence per problem, naming the field and the rule.

The one wording of the project: the CLI, the REST 422 bodies, the websocket's ``error``
messages and the dashboard all use :func:`sentence` and :func:`field_path`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError
from pydantic_core import ErrorDetails

from sim_core.scenario import UNION_TAGS

_SHOWN_MAX = 80  # characters of a refused value quoted back, at most


def field_path(loc: Sequence[int | str]) -> list[int | str]:
    """The field path as ``--set`` and overrides spell it: without the tag that pydantic
    inserts after a discriminated union (``reference.paper.speed`` -> ``reference.speed``)
    and without its validator wrappers (``function-after[...]``)."""
    out: list[int | str] = []
    for i, part in enumerate(loc):
        prev = loc[i - 1] if i else None
        if isinstance(prev, str) and prev in UNION_TAGS and part in UNION_TAGS[prev]:
            continue
        if isinstance(part, str) and part.startswith("function-after["):
            continue
        out.append(part)
    return out


def sentence(err: ErrorDetails | dict[str, Any]) -> str:
    """``"must be less than or equal to 3600 (got 5000.0)"``: the rule, then the value."""
    msg = str(err.get("msg", "invalid"))
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    msg = msg.replace("Input should be", "must be")
    detail = (err.get("ctx") or {}).get("error")
    if err.get("type") == "json_invalid" and detail:
        msg = f"{msg}: {detail}"
    got = err.get("input")
    if isinstance(got, str | int | float | bool):
        shown = repr(got)
        if len(shown) > _SHOWN_MAX:
            shown = shown[: _SHOWN_MAX - 3] + "..."
        msg = f"{msg} (got {shown})"
    return msg


def describe(exc: ValidationError) -> list[str]:
    """``["controller.gains.K2: must be greater than 0 (got -1)", ...]``."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in field_path(err["loc"]))
        msg = sentence(err)
        lines.append(f"{loc}: {msg}" if loc else msg)
    return lines
