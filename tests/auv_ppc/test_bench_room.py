"""The room bench's protocol tabs (auv_ppc/bench/room.py) against a real server: two tabs,
each pressing Run on its own demo run as a browser does, measured for two seconds."""

from __future__ import annotations

import asyncio

import pytest

from auv_ppc.bench.room import Tab, array_bytes, measure, room_env
from auv_ppc.bench.service import running_server

pytestmark = pytest.mark.timeout(300)  # a cold numba cache makes the workers compile first


def test_two_protocol_tabs_run_their_demos_and_the_bench_reports_what_they_cost():
    with running_server(room_env(2, None)) as (base, proc, _):
        figures = asyncio.run(measure(base, proc.pid, tabs=2, browsers=0, seconds=2.0, start_timeout=90))
    assert len(figures.tabs) == 2
    for tab in figures.tabs:
        assert tab.error is None
        assert tab.runs >= 1 and tab.first_move_s is not None  # its own run, started by its click
        received, moves, _, _ = tab.in_window()
        assert received > 10_000 and moves >= 1  # frames drawn for it while measured
    assert figures.cpu_server_s > 0 and figures.rss_after > 0
    by_type = figures.tabs[0].by_type or {}
    assert "GuiUpdateMessage" in by_type  # the breakdown of what one tab received
    text = "\n".join(figures.lines())
    assert "ms per tab per second" in text and "KiB/s each" in text and "click to first movement" in text


def test_array_bytes_follow_the_placeholders_viser_puts_in_a_message():
    message = {
        "uuid": "u",
        "updates": {"data": [{"__binary_index": 1, "dtype": "<f8"}, {"__binary_index": 0}]},
    }
    assert array_bytes(message, [16, 800]) == 816
    assert array_bytes({"type": "SetPositionMessage", "position": [1.0, 2.0, 0.0]}, [16]) == 0


def test_a_tab_counts_only_what_came_between_the_marks():
    tab = Tab("t")
    tab.received, tab.moves = 100, 2
    tab.mark("start")
    tab.received, tab.moves, tab.sent = 1100, 12, 3
    tab.mark("end")
    assert tab.in_window() == (1000, 10, 0, 3)
