"""``changes``: how a scenario differs from the preset it is named after."""

from __future__ import annotations

import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_core.presets import changes, changes_text, load_preset, preset_names, with_overrides


@pytest.mark.parametrize("name", preset_names())
def test_every_preset_as_shipped_has_no_changes(name):
    assert changes(load_preset(name)) == []


def test_a_changed_gain_and_delta_are_named_with_both_values():
    sc = with_overrides(
        load_preset("paper-case-1"), {"controller.gains.K2": 1200, "controller.gains.delta": 0.02}
    )
    found = changes(sc)
    paper = load_preset("paper-case-1").controller.gains
    assert found == [("controller.gains.K2", paper.K2, 1200.0), ("controller.gains.delta", paper.delta, 0.02)]
    assert changes_text(found) == "K2 = 1200, delta = 0.02"


def test_vectors_nested_fields_and_ignored_paths():
    sc = with_overrides(
        load_preset("demo-circle"),
        {
            "controller.gains.K1": [0.2, 0.2, 3.0],
            "funnel.x.mu": 0.3,
            "controller.law": "com",
            "description": "x",
        },
    )
    found = changes(sc, ignore=frozenset({"controller.law"}))
    assert [p for p, _, _ in found] == ["funnel.x.mu", "controller.gains.K1"]  # the model's order
    assert changes_text(found) == "funnel.x.mu = 0.3, K1 = [0.2, 0.2, 3]"
    assert ("controller.law", "ppc", "com") in changes(sc)


def test_a_scenario_named_after_no_preset_has_nothing_to_differ_from():
    sc = load_preset("demo-circle").model_copy(update={"name": "my-own"})
    assert changes(sc) == []


def test_csv_metadata_names_the_scenario_the_changes_and_the_events():
    from sim_core.presets import csv_metadata

    sc = with_overrides(load_preset("paper-case-1"), {"controller.gains.K2": 1200})
    events = [
        {"t": 12.5, "type": "set_gains", "changes": {"K2": 500.0}},
        {"t": 20.0, "type": "speed", "speed": "max"},
        {"t": 21.0, "type": "pause"},
    ]
    lines = csv_metadata(sc, events)
    assert lines == [
        "# scenario: paper-case-1",
        "# law: ppc",
        f"# changed: K2 = 1200 (preset: {load_preset('paper-case-1').controller.gains.K2:g})",
        "# event: t = 12.500 s: set_gains K2 = 500",
        "# event: t = 20.000 s: speed max",
        "# event: t = 21.000 s: pause",
    ]
    assert csv_metadata(load_preset("demo-circle"))[2] == "# changed: none"
    assert all(line.startswith("# ") for line in lines)


_ESCAPE = re.compile(r"\\(\\|n|r|t|x[0-9a-f]{2}|u[0-9a-f]{4})")


def _read_back(text: str) -> str:
    """A metadata value as written, read back: escapes decoded, neutralising quotes dropped."""
    from sim_core.presets import FORMULA_STARTS

    cells = text.split(",")
    for i in range(1, len(cells)):
        body = cells[i].lstrip(" ")
        if body.startswith("'") and body[1:].startswith(tuple(_escaped(c) for c in FORMULA_STARTS)):
            cells[i] = cells[i][: len(cells[i]) - len(body)] + body[1:]
    simple = {"\\": "\\", "n": "\n", "r": "\r", "t": "\t"}
    return _ESCAPE.sub(lambda m: simple.get(m[1]) or chr(int(m[1][1:], 16)), ",".join(cells))


def _escaped(c: str) -> str:
    return {"\t": "\\t", "\r": "\\r"}.get(c, c)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.characters(blacklist_characters="'"), max_size=60))
def test_a_metadata_line_stays_one_comment_with_no_cell_a_formula_and_loses_nothing(name):
    """Issue 25 item 10: a run named "evil\\nt,x,y\\n0,=HYPERLINK(...),1" wrote fake rows and
    a formula into every export of it."""
    from sim_core.presets import FORMULA_STARTS, csv_metadata

    sc = load_preset("demo-sinusoid").model_copy(update={"name": name})
    for line in csv_metadata(sc):
        assert line.startswith("# ")
        assert all(ord(c) >= 0x20 and not 0x7F <= ord(c) < 0xA0 and c not in "\u2028\u2029" for c in line)
        for cell in line.split(",")[1:]:
            assert not cell.lstrip(" ").startswith(FORMULA_STARTS), (line, cell)
    first = csv_metadata(sc)[0]
    assert _read_back(first.removeprefix("# scenario: ")) == name
