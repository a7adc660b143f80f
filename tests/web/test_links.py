"""web.links alone: a what-if link reads back as the scenario it was written from, a run
link as its run and time, and a link it cannot open is refused naming the field."""

from __future__ import annotations

from urllib.parse import parse_qsl, urlsplit

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_core.presets import load_preset, with_overrides
from web import links

BASE = "http://127.0.0.1:8000"


@settings(max_examples=30, deadline=None)
@given(
    k2=st.floats(min_value=1e-3, max_value=1e6, allow_nan=False),
    duration=st.floats(min_value=0.5, max_value=3600.0, allow_nan=False),
    compare=st.booleans(),
)
def test_a_what_if_link_reads_back_as_its_scenario_exactly(k2, duration, compare):
    sc = with_overrides(load_preset("paper-case-1"), {"controller.gains.K2": k2, "duration": duration})
    url = links.what_if_link(BASE, sc, compare)
    got = links.parse(urlsplit(url).query)
    assert isinstance(got, links.WhatIf) and got.compare is compare
    assert got.scenario() == sc  # bit for bit: no rounding on the way through the URL


def test_a_what_if_link_is_readable_and_holds_only_the_changed_fields():
    sc = with_overrides(load_preset("paper-case-1"), {"controller.gains.K2": 1200.0, "duration": 15.0})
    url = links.what_if_link(BASE, sc)
    assert url == f"{BASE}/?preset=paper-case-1&set=duration=15&set=controller.gains.K2=1200"
    assert links.what_if_link(BASE, load_preset("paper-case-1")) == f"{BASE}/?preset=paper-case-1"


def test_a_run_link_reads_back_and_never_spells_a_token():
    url = links.run_link(BASE, "abc123", 12.5)
    assert url == f"{BASE}/?run=abc123&t=12.5"
    assert links.parse(urlsplit(url).query) == links.RunLink("abc123", 12.5)
    with pytest.raises(ValueError, match="token"):
        links.link_query([("run", "abc"), ("token", "secret")])
    # the page's own keys are not the link's: ?token= and ?demo= beside a link are ignored
    assert links.parse("run=abc&t=3&demo=0&token=x") == links.RunLink("abc", 3.0)
    assert {k for k, _ in parse_qsl(urlsplit(url).query)} == {"run", "t"}


@pytest.mark.parametrize(
    ("query", "field", "words"),
    [
        ("run=abc&colour=red", "colour", "is not a field a link may hold"),
        ("run=abc&t=soon", "t", "is a time in s"),
        ("run=abc&t=-1", "t", "0 or more"),
        ("run=abc&preset=paper-case-1", "run", "not both"),
        ("t=3", "t", "needs run=ID"),
        ("preset=nope", "preset", "no preset is named 'nope'"),
        ("preset=paper-case-1&set=controller.gains.K9=3", "controller.gains.K9", "K9"),
        ("preset=paper-case-1&set=controller.gains.K2=-5", "controller.gains.K2", "greater than 0"),
        ("preset=paper-case-1&set=duration", "set", "is not PATH=VALUE"),
        ("preset=paper-case-1&compare=2", "compare", "is 1 (both laws) or 0"),
    ],
)
def test_a_link_it_cannot_open_is_refused_naming_the_field(query, field, words):
    with pytest.raises(links.LinkRefused) as refused:
        links.parse(query)
    assert refused.value.field == field
    assert words in refused.value.why


def test_no_link_is_none():
    assert links.parse("") is None
    assert links.parse("demo=0") is None
