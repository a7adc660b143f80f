"""``changes``: how a scenario differs from the preset it is named after."""

from __future__ import annotations

import pytest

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
