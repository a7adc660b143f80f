"""Readable validation errors: one line per problem, naming the field and the rule."""

from __future__ import annotations

from pydantic import ValidationError


def describe(exc: ValidationError) -> list[str]:
    """``["controller.gains.K2: must be greater than 0 (got -1)", ...]``."""
    lines = []
    for err in exc.errors():
        # drop the union tag pydantic inserts for discriminated unions
        loc = ".".join(str(x) for x in err["loc"])
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        msg = msg.replace("Input should be", "must be")
        got = err.get("input")
        shown = "" if isinstance(got, (dict, list)) or got is None else f" (got {got!r})"
        lines.append(f"{loc}: {msg}{shown}" if loc else f"{msg}{shown}")
    return lines
