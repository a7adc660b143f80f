"""Readable validation errors: one line per problem, naming the field and the rule."""

from __future__ import annotations

from pydantic import ValidationError

from sim_core.scenario import UNION_TAGS


def describe(exc: ValidationError) -> list[str]:
    """``["controller.gains.K2: must be greater than 0 (got -1)", ...]``."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in _path(err["loc"]))
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        msg = msg.replace("Input should be", "must be")
        got = err.get("input")
        shown = "" if isinstance(got, (dict, list)) or got is None else f" (got {got!r})"
        lines.append(f"{loc}: {msg}{shown}" if loc else f"{msg}{shown}")
    return lines


def _path(loc: tuple) -> list:
    """The field path as ``--set`` and overrides spell it: without the tag that pydantic
    inserts after a discriminated union (``reference.paper.speed`` -> ``reference.speed``)."""
    out = []
    for i, part in enumerate(loc):
        if i > 0 and loc[i - 1] in UNION_TAGS and part in UNION_TAGS[loc[i - 1]]:
            continue
        out.append(part)
    return out
