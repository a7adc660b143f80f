"""Links that open the dashboard on a run at a moment, or on a what-if (issue 24, item 3).

Two kinds, both a query on the dashboard's page ``/``:

* a run at a moment, to replay on from there: ``/?run=ID&t=12.5``;
* a what-if, a preset and the fields changed from it, one ``set=`` each, in the dotted paths
  and units ``auv-ppc run --set`` takes: ``/?preset=paper-case-1&set=controller.gains.K2=1200``
  (and ``&compare=1`` for both laws side by side).

A link never carries a token: neither a run's control token (the dashboard never has one to
give: the service keeps only their hashes) nor the server's (:func:`link_query` refuses to
spell a ``token``). :func:`parse` reads a link back, refusing (:class:`LinkRefused`) what it
cannot open with a sentence naming the field: an unknown key, a time that is no number, an
unknown preset, a ``set=`` of no Scenario field or out of its bounds. Nothing is started
or written by reading a link; the tab fills in its form and waits for Run.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qsl, quote

from pydantic import ValidationError

from sim_core.errors import describe
from sim_core.presets import UnknownPreset, changes, load_preset, preset_names, with_overrides
from sim_core.scenario import Scenario

#: the keys a link may hold; ``demo`` (demo mode) and ``token`` (the start URL's, taken by
#: the server's guard before the page loads) belong to the page and are not the link's
LINK_KEYS = ("run", "t", "preset", "set", "compare")
PAGE_KEYS = ("demo", "token")
#: characters left as they are in a link's values, so that it reads as written
READABLE = "=.,[]-_:/"


class LinkRefused(ValueError):
    """A link the tab cannot open: ``field`` (a key, or a Scenario path) and why."""

    def __init__(self, field: str, why: str):
        super().__init__(f"{field}: {why}")
        self.field, self.why = field, why


@dataclass(frozen=True)
class RunLink:
    """Open a stored run at ``t`` s, to replay on from there (None: at its end, as History opens it)."""

    run_id: str
    t: float | None = None


@dataclass(frozen=True)
class WhatIf:
    """Open a preset with ``fields`` changed (dotted path -> value), ready to Run."""

    preset: str
    fields: dict[str, Any] = field(default_factory=dict)
    compare: bool = False

    def scenario(self) -> Scenario:
        """The preset with the fields (checked when the link was read)."""
        return with_overrides(load_preset(self.preset), self.fields)


Link = RunLink | WhatIf


def _value(text: str) -> Any:
    """A ``set=`` value: JSON where it is (``1200``, ``[1,2]``, ``true``), else the text."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def value_text(v: Any) -> str:
    """A value as a link spells it: a float as the shortest text that reads back as the same
    float (a tuned K2 = 116.92345678 opens as tuned, not rounded), a whole one without its
    ".0"; lists without spaces."""
    if isinstance(v, float):
        return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)
    if isinstance(v, list | tuple):
        return "[" + ",".join(value_text(x) for x in v) + "]"
    if isinstance(v, str):
        return v
    return json.dumps(v)


def parse(query: str) -> Link | None:
    """The link in a page's query string (None: it holds none); LinkRefused naming the
    first field it cannot open."""
    pairs = [(k, v) for k, v in parse_qsl(query, keep_blank_values=True) if k not in PAGE_KEYS]
    if not pairs:
        return None
    unknown = sorted({k for k, _ in pairs if k not in LINK_KEYS})
    if unknown:
        allowed = ", ".join(LINK_KEYS)
        raise LinkRefused(unknown[0], f"is not a field a link may hold (it may hold: {allowed})")
    keys = {k for k, _ in pairs}
    for k in keys - {"set"}:
        if sum(1 for key, _ in pairs if key == k) > 1:
            raise LinkRefused(k, "is given twice")
    one = {k: v for k, v in pairs if k != "set"}
    if "run" in keys:
        if keys & {"preset", "set", "compare"}:
            raise LinkRefused("run", "a link opens a run or a what-if (preset, set), not both")
        run_id = one["run"].strip()
        if not run_id:
            raise LinkRefused("run", "is empty: it names the run to open")
        return RunLink(run_id, _time(one["t"]) if "t" in one else None)
    if "t" in keys:
        raise LinkRefused("t", "is a time in a run: it needs run=ID")
    if "preset" not in keys:
        raise LinkRefused("set", "changes a preset: it needs preset=NAME")
    preset = one["preset"]
    if preset not in preset_names():
        names = ", ".join(preset_names())
        raise LinkRefused("preset", f"no preset is named {preset!r} (the presets: {names})")
    fields: dict[str, Any] = {}
    for k, item in pairs:
        if k != "set":
            continue
        path, eq, raw = item.partition("=")
        if not eq or not path.strip():
            raise LinkRefused("set", f"{item!r} is not PATH=VALUE (e.g. controller.gains.K2=1200)")
        fields[path.strip()] = _value(raw.strip())
    compare = one.get("compare", "0")
    if compare not in ("0", "1"):
        raise LinkRefused("compare", f"is 1 (both laws) or 0 (got {compare!r})")
    what = WhatIf(preset, fields, compare == "1")
    try:
        what.scenario()
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "set"
        raise LinkRefused(where, "; ".join(describe(exc))) from None
    except (ValueError, UnknownPreset) as exc:  # a path that names no field
        name = next((p for p in fields if p in str(exc)), "set")
        raise LinkRefused(name, str(exc)) from None
    return what


def _time(text: str) -> float:
    try:
        t = float(text)
    except ValueError:
        raise LinkRefused("t", f"is a time in s (got {text!r})") from None
    if not math.isfinite(t) or t < 0:
        raise LinkRefused("t", f"is a time in s, 0 or more (got {text!r})")
    return t


def link_query(pairs: list[tuple[str, str]]) -> str:
    """``pairs`` as a readable query (``=``, ``.``, ``,`` and brackets left as written)."""
    if any(k in PAGE_KEYS for k, _ in pairs):
        raise ValueError("a link never carries a token or the page's own settings")
    return "&".join(f"{quote(k, safe='')}={quote(v, safe=READABLE)}" for k, v in pairs)


def run_link(base: str, run_id: str, t: float | None) -> str:
    """``BASE/?run=ID&t=12.5``: the run at ``t`` s, to replay on from there."""
    pairs = [("run", run_id)] + ([("t", f"{t:.2f}".rstrip("0").rstrip("."))] if t is not None else [])
    return f"{base}/?{link_query(pairs)}"


def what_if_link(base: str, sc: Scenario, compare: bool = False) -> str:
    """``BASE/?preset=NAME&set=PATH=VALUE...``: the scenario as its preset and the fields
    that differ from it (ValueError if it is named after no preset)."""
    if sc.name not in preset_names():
        raise ValueError(f"the scenario {sc.name!r} is no preset: a link names a preset and its changes")
    pairs = [("preset", sc.name)]
    pairs += [("set", f"{path}={value_text(now)}") for path, _, now in changes(sc)]
    if compare:
        pairs.append(("compare", "1"))
    return f"{base}/?{link_query(pairs)}"
