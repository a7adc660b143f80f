"""Scenarios that ship with the package (JSON files in ``sim_core/presets/``).

The paper presets hold exactly the values printed in Section 4 plus the defaults of
NOTES.md; the demo presets are design work for live use and say in their description how
they differ from the paper.
"""

from __future__ import annotations

import functools
import json
from importlib import resources
from importlib.resources.abc import Traversable
from typing import Any

from sim_core.scenario import Scenario


class UnknownPreset(KeyError):
    def __str__(self) -> str:
        return f"no preset named {self.args[0]!r}; known: {', '.join(preset_names())}"


def _dir() -> Traversable:
    return resources.files("sim_core") / "presets"


@functools.cache
def _names() -> tuple[str, ...]:
    return tuple(sorted(p.name[:-5] for p in _dir().iterdir() if p.name.endswith(".json")))


def preset_names() -> list[str]:
    return list(_names())


@functools.cache
def load_preset(name: str) -> Scenario:
    """The preset's Scenario, read and validated once per process: the files ship with the
    package and a Scenario is frozen, so a server asked for the same preset by a room of
    clients does that work once (a run POST spent about a third of its time here)."""
    if name not in _names():
        raise UnknownPreset(name)
    return Scenario.model_validate_json((_dir() / f"{name}.json").read_text())


def list_presets() -> list[dict[str, str | float]]:
    out: list[dict[str, str | float]] = []
    for name in preset_names():
        sc = load_preset(name)
        out.append(
            {"name": name, "law": sc.controller.law, "duration": sc.duration, "description": sc.description}
        )
    return out


def _parse_value(text: str) -> Any:
    """A CLI value: JSON if it parses (numbers, lists, true/false/null), else a string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def with_overrides(
    scenario: Scenario, overrides: dict[str, Any], context: dict[str, Any] | None = None
) -> Scenario:
    """A copy with ``{"controller.gains.K2": 2000, ...}`` applied, validated as a whole
    (with the validation ``context``, e.g. that of :meth:`Scenario.from_record`).

    An element of a tuple or list is named by its index (``vehicle.mass_scale.0``). A path
    that names no field raises ValueError naming it; bad values raise pydantic's
    ValidationError naming the field and its bounds.
    """
    data = scenario.model_dump(mode="json")
    switched: list[dict[str, Any]] = []  # sections whose kind an earlier override changed
    for path, value in overrides.items():
        keys = path.split(".")
        node: Any = data
        for i, k in enumerate(keys):
            last = i == len(keys) - 1
            if isinstance(node, list) and k.isdigit() and int(k) < len(node):
                if not last:
                    node = node[int(k)]
                continue
            if not isinstance(node, dict) or k not in node:
                # allow switching a discriminated union (reference.kind, disturbance.kind),
                # and then any field of the new kind (its defaults are filled in at the end;
                # a field it lacks is refused there, naming it)
                if isinstance(node, dict) and last and (k == "kind" or any(node is n for n in switched)):
                    break
                raise ValueError(f"{path}: no such field ({'.'.join(keys[: i + 1])})")
            if not last:
                node = node[k]
        if isinstance(value, str):
            value = _parse_value(value)
        if keys[-1] == "kind" and isinstance(node, dict) and node.get("kind") != value:
            node.clear()  # a new kind starts from its own defaults
            switched.append(node)
        node[int(keys[-1]) if isinstance(node, list) else keys[-1]] = value
    return Scenario.model_validate(data, context=context)


def _leaves(value: Any, path: str = "") -> dict[str, Any]:
    """A dumped model as {dotted.path: value}; lists (vectors such as K1) are one value."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, v in value.items():
            out.update(_leaves(v, f"{path}.{key}" if path else str(key)))
        return out
    return {path: value}


#: fields that say what a scenario is, not how it runs: never a change from its preset
DESCRIPTIVE = frozenset({"name", "description"})


def changes(scenario: Scenario, ignore: frozenset[str] = frozenset()) -> list[tuple[str, Any, Any]]:
    """How ``scenario`` differs from the preset it is named after: (dotted path, the preset's
    value, this value) for every field that differs, in the model's field order; empty when
    it is that preset as shipped, or when its name is no preset (nothing to differ from).
    Paths in ``ignore`` (and the name and description) are left out."""
    if scenario.name not in preset_names():
        return []
    base = _leaves(load_preset(scenario.name).model_dump(mode="json"))
    mine = _leaves(scenario.model_dump(mode="json"))
    skip = DESCRIPTIVE | ignore
    return [
        (path, base.get(path), value)
        for path, value in mine.items()
        if path not in skip and base.get(path, object()) != value
    ]


def _short(path: str) -> str:
    for prefix in ("controller.gains.", "controller."):
        if path.startswith(prefix):
            return path[len(prefix) :]
    return path


def _value_text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ", ".join(_value_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def changes_text(found: list[tuple[str, Any, Any]]) -> str:
    """``changes`` as one line, gains by their own name: "K2 = 1200, delta = 0.02"."""
    return ", ".join(f"{_short(path)} = {_value_text(value)}" for path, _, value in found)


#: characters that start a formula in a spreadsheet cell (OWASP, "CSV injection")
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def _escape_controls(text: str) -> str:
    """``text`` on one line: a backslash, and every control or line-separating character
    (C0, DEL, C1, U+2028/2029), as its backslash escape (``\\n``, ``\\x1b``, ``\\u2028``)."""
    out = []
    for ch in text:
        o = ord(ch)
        if ch == "\\":
            out.append("\\\\")
        elif ch in "\n\r\t":
            out.append({"\n": "\\n", "\r": "\\r", "\t": "\\t"}[ch])
        elif o < 0x20 or 0x7F <= o < 0xA0:
            out.append(f"\\x{o:02x}")
        elif o in (0x2028, 0x2029):
            out.append(f"\\u{o:04x}")
        else:
            out.append(ch)
    return "".join(out)


def safe_comment(text: str) -> str:
    """One metadata line of a CSV, safe to open anywhere: on one line (controls escaped), so
    it cannot end the comment and write rows of its own, and with every cell a spreadsheet
    would split it into (at its commas) that starts like a formula prefixed by ``'``."""
    cells = _escape_controls(text).split(",")
    for i in range(1, len(cells)):
        body = cells[i].lstrip(" ")
        if body.startswith(FORMULA_STARTS):
            cells[i] = cells[i][: len(cells[i]) - len(body)] + "'" + body
    return ",".join(cells)


def csv_metadata(scenario: Scenario, events: list[dict[str, Any]] | tuple[()] = ()) -> list[str]:
    """The commented lines a CSV of a run starts with (each "# key: value"): the scenario
    and its law, what differs from its preset (with the preset's value), and the control
    events (``{"t", "type", "changes", "speed"}`` dicts: gain changes, pauses, speed)."""
    lines = [f"# scenario: {scenario.name}", f"# law: {scenario.controller.law}"]
    found = changes(scenario)
    for path, was, value in found:
        lines.append(f"# changed: {_short(path)} = {_value_text(value)} (preset: {_value_text(was)})")
    if not found:
        lines.append("# changed: none" if scenario.name in preset_names() else "# changed: (not a preset)")
    for e in events:
        what = str(e.get("type", "?"))
        if e.get("changes"):
            what += " " + ", ".join(f"{k} = {_value_text(v)}" for k, v in dict(e["changes"]).items())
        elif e.get("speed") is not None:
            what += f" {_value_text(e['speed'])}"
        lines.append(f"# event: t = {float(e.get('t', float('nan'))):.3f} s: {what}")
    return [safe_comment(line) for line in lines]
