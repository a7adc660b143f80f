"""Honest inputs (issue 9 item 5): what the Scenario model refuses of an entry, in words.

An entry out of its field's range is told apart from every other refusal (a start outside
its funnel), with the range the model allows read from the model itself, so the words never
drift from the bounds. Pure (no viser imports), tested alone (tests/web/test_view.py);
``web.session`` says them beside the inputs.
"""

from __future__ import annotations

import typing
from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError
from pydantic.fields import FieldInfo

from sim_core.errors import field_path, sentence
from sim_core.scenario import Scenario

#: pydantic's error types for a number outside its field's range (or not a number): such an
#: entry is refused where it is typed, and the input keeps its previous value
RANGE_ERRORS = frozenset(
    {"greater_than", "greater_than_equal", "less_than", "less_than_equal", "finite_number", "float_parsing"}
)


def _field_info(path: Sequence[int | str]) -> Any:
    """The pydantic FieldInfo of a dotted Scenario path (tuple elements by index), or None."""
    model: Any = Scenario
    info: Any = None
    for part in path:
        if isinstance(part, int) or (isinstance(part, str) and part.isdigit()):
            args = typing.get_args(info.annotation if info is not None else None)
            if not args:
                return None
            element = args[min(int(part), len(args) - 1)]
            infos = [m for m in typing.get_args(element)[1:] if isinstance(m, FieldInfo)]
            info = infos[0] if infos else None
            model = None
            continue
        fields = getattr(model, "model_fields", None)
        if not fields or part not in fields:
            return None
        info = fields[part]
        model = info.annotation
    return info


def fmt_bound(v: float) -> str:
    """A bound for a sentence: 3600, 1,000,000, 0.001, 1e-12."""
    v = float(v)
    return f"{v:,.0f}" if v.is_integer() and abs(v) < 1e9 else f"{v:g}"


def allowed_range(path: Sequence[int | str]) -> str | None:
    """The range the Scenario model allows a number field, in words ("more than 0 and at
    most 3600"), or None if it has no bounds (or is no field)."""
    info = _field_info(path)
    if info is None:
        return None
    words = []
    for m in info.metadata:
        for attr, word in (("gt", "more than"), ("ge", "at least"), ("lt", "less than"), ("le", "at most")):
            bound = getattr(m, attr, None)
            if bound is not None:
                words.append(f"{word} {fmt_bound(bound)}")
    return " and ".join(words) or None


def refusal(exc: ValidationError) -> tuple[list[str], list[str]]:
    """The Scenario model's errors, in words: (entries out of their field's range, with the
    range allowed; every other refusal, such as a start outside its funnel)."""
    out_of_range, other = [], []
    for err in exc.errors():
        path = field_path(err["loc"])
        where = ".".join(str(x) for x in path)
        rule = sentence(err)
        if err["type"] in RANGE_ERRORS:
            allowed = allowed_range(path)
            rule = f"must be {allowed} (got {err['input']!r})" if allowed else rule
            out_of_range.append(f"{where}: {rule}" if where else rule)
        else:
            other.append(f"{where}: {rule}" if where else rule)
    return out_of_range, other
