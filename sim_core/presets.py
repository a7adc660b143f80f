"""Scenarios that ship with the package (JSON files in ``sim_core/presets/``).

The paper presets hold exactly the values printed in Section 4 plus the defaults of
NOTES.md; the demo presets are design work for live use and say in their description how
they differ from the paper.
"""

from __future__ import annotations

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


def preset_names() -> list[str]:
    return sorted(p.name[:-5] for p in _dir().iterdir() if p.name.endswith(".json"))


def load_preset(name: str) -> Scenario:
    f = _dir() / f"{name}.json"
    if not f.is_file():
        raise UnknownPreset(name)
    return Scenario.model_validate_json(f.read_text())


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


def with_overrides(scenario: Scenario, overrides: dict[str, Any]) -> Scenario:
    """A copy with ``{"controller.gains.K2": 2000, ...}`` applied, validated as a whole.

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
    return Scenario.model_validate(data)
