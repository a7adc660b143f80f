"""The tabs' shared draw budget (web.live.DrawBudget): a few tabs draw at UPDATE_HZ, a full
room less often each, so all their draws together stay within their share of a core."""

from __future__ import annotations

import asyncio
import time

from hypothesis import given
from hypothesis import strategies as st

from web.live import BACK_OFF, LATE_S, MAX_SLOWER, UPDATE_HZ, DrawBudget


def _budget(tabs: int, cost_s: float) -> DrawBudget:
    b = DrawBudget(share=0.5)
    b.cost_s = cost_s
    for k in range(tabs):
        b.spent(k, cost_s, now=100.0)
    b.cost_s = cost_s  # spent() learns; the figure under test is the one set
    return b


def test_a_few_tabs_draw_at_the_full_rate_a_room_of_fifty_about_once_and_a_half_a_second():
    assert _budget(4, 0.007).interval() == 1.0 / UPDATE_HZ
    assert abs(_budget(50, 0.007).interval() - 0.7) < 1e-9  # 50 x 7 ms / 0.5 core


@given(st.integers(1, 300), st.floats(1e-4, 0.05))
def test_all_the_tabs_draws_take_at_most_their_share_of_a_core(tabs, cost_s):
    b = _budget(tabs, cost_s)
    draws_per_second = tabs / b.interval()
    assert draws_per_second * cost_s <= 0.5 + 1e-9
    assert b.interval() >= 1.0 / UPDATE_HZ


def test_a_tab_that_stopped_drawing_no_longer_counts():
    b = _budget(50, 0.007)
    for k in range(10):
        b.spent(k, 0.007, now=110.0)  # ten go on drawing, forty went quiet 10 s ago
    b.cost_s = 0.007
    assert abs(b.interval() - 0.14) < 1e-9  # 10 x 7 ms / 0.5 core: 7 draws a second each
    b.forget(3)
    assert 3 not in b._last


def test_a_loop_that_answers_late_makes_every_tab_draw_less_often_until_it_is_on_time():
    # issue 20: fifty tabs kept their draws within their share of the loop's CPU, and the loop
    # still came a second or more late to a click (the viser thread's sending, the relays
    # and a busy machine are not in a draw's CPU): its lateness now slows the draws too
    b = _budget(50, 0.007)
    base = b.interval()
    b.tick(LATE_S * 4)
    assert abs(b.interval() - base * BACK_OFF) < 1e-9
    for _ in range(100):
        b.tick(1.0)
    assert b.slower == MAX_SLOWER  # bounded: a tab still draws every few seconds
    for _ in range(200):
        b.tick(0.0)
    assert b.slower == 1.0 and b.interval() == base


@given(st.lists(st.floats(0.0, 10.0), max_size=200))
def test_the_slowing_stays_between_none_and_its_bound(lates):
    b = _budget(10, 0.005)
    for late in lates:
        b.tick(late)
        assert 1.0 <= b.slower <= MAX_SLOWER
        assert b.interval() >= 1.0 / UPDATE_HZ


def test_the_watch_hears_a_blocked_loop_and_its_recovery():
    b = DrawBudget()

    async def main() -> None:
        b.watch(asyncio.get_running_loop())
        b.watch(asyncio.get_running_loop())  # once per loop: one tick chain, not two
        await asyncio.sleep(0)
        time.sleep(0.4)  # the loop held: the tick due meanwhile comes >= 0.3 s late
        while b.slower == 1.0:
            await asyncio.sleep(0.01)
        assert b.slower == BACK_OFF  # one late tick, one step
        while b.slower > 1.0:  # on-time ticks give it back
            await asyncio.sleep(0.05)

    asyncio.run(asyncio.wait_for(main(), 60))
