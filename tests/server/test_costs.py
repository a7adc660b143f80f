"""The admission policy (server.costs): a run's need, where it goes, when a queued run starts."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from server.costs import (
    DEFAULT_COST_S,
    LOOP_COST_S,
    CostBook,
    Ending,
    SlotLoad,
    choose,
    held_speed,
    need,
    queue_waits,
)
from sim_core.presets import load_preset


def test_a_paced_run_needs_speed_times_cost_a_max_or_paused_one_nothing():
    assert need(2.0, 0.001) == 2.0 * (0.001 + LOOP_COST_S)
    assert need("max", 0.5) == 0.0 and need(2.0, 0.5, paused=True) == 0.0
    assert need(100.0, 0.1) == 1.0  # one run is computed on one core


def test_a_run_keeps_the_commit_it_was_admitted_with_when_it_speeds_up():
    assert held_speed(10.0, 2.0) == 2.0  # sped up: the rest plays on what is left
    assert held_speed(1.0, 2.0) == 1.0  # slowed down: it commits less
    assert held_speed("max", 2.0) == "max" and held_speed(10.0, "max") == "max"


@given(st.one_of(st.just("max"), st.floats(0.1, 1000)), st.one_of(st.just("max"), st.floats(0.1, 1000)))
def test_a_held_speed_commits_no_more_than_the_run_asks_or_was_admitted_with(speed, admitted):
    held = need(held_speed(speed, admitted), 0.003)
    assert held <= need(speed, 0.003) and held <= need(admitted, 0.003)


def test_the_book_starts_from_the_default_and_learns_each_scenario_apart():
    book = CostBook()
    demo, paper = load_preset("demo-sinusoid"), load_preset("paper-case-1-k2000")
    assert book.estimate(demo) == DEFAULT_COST_S
    book.learn(demo, 0.0014)
    assert book.estimate(demo) == 0.0014 and book.estimate(paper) == DEFAULT_COST_S
    book.learn(demo, 0.0024)
    assert 0.0014 < book.estimate(demo) < 0.0024
    book.learn(demo, float("nan"))  # a measurement that is no cost is not learnt
    assert 0.0014 < book.estimate(demo) < 0.0024


def test_a_run_goes_to_the_least_committed_worker_with_room():
    slots = [SlotLoad(0, 0.5, 3), SlotLoad(1, 0.2, 9), SlotLoad(2, 0.2, 4)]
    assert choose(slots, 0.1, 0.8, 64) == 2  # 1 and 2 tie on load: fewer runs
    assert choose(slots, 0.7, 0.8, 64) is None  # nobody has 0.7 left
    assert choose(slots, 0.1, 0.8, 4) == 0  # 2 and 1 are full by count
    # alone it needs more than a worker may commit: it goes on an empty one, slower
    assert choose([SlotLoad(0, 0.1, 1), SlotLoad(1, 0.0, 0)], 1.0, 0.8, 64) == 1


@given(
    st.lists(st.tuples(st.floats(0, 0.8), st.integers(0, 5)), min_size=1, max_size=4),
    st.floats(0.0, 0.9),
)
def test_a_chosen_worker_keeps_within_its_limits(loads, wanted):
    slots = [SlotLoad(i, c, h) for i, (c, h) in enumerate(loads)]
    i = choose(slots, wanted, 0.8, 5)
    if i is not None:
        s = slots[i]
        assert s.hosted < 5
        assert s.committed + wanted <= 0.8 + 1e-9 or s.committed == 0
        # and no other worker with room was less committed
        assert all(o.committed >= s.committed for o in slots if o.hosted < 5 and o.committed + wanted <= 0.8)
    else:
        assert all(o.hosted >= 5 or (o.committed + wanted > 0.8 and o.committed > 0) for o in slots)


def test_queued_runs_start_as_the_live_runs_end_in_order():
    slots = [SlotLoad(0, 0.8, 2)]
    endings = [Ending(0, 0.4, 10.0), Ending(0, 0.4, 30.0)]
    # 0.3 fits once the first ends (0.4 + 0.3), the next 0.3 once the second ends too; the
    # 0.5 after them waits for one of those, whose ends the estimate does not model
    assert queue_waits(slots, endings, [0.3, 0.3, 0.5], 0.8, 64) == [10.0, 30.0, None]
    assert queue_waits(slots, endings, [0.3, 0.1, 0.4], 0.8, 64) == [10.0, 10.0, 30.0]
    # behind a run whose end is not known (paused): no estimate from there on
    assert queue_waits(slots, [Ending(0, 0.8, None)], [0.3, 0.1], 0.8, 64) == [None, None]
    assert queue_waits([SlotLoad(0, 0.0, 0)], [], [0.3, 0.3], 0.8, 64) == [0.0, 0.0]


@given(st.lists(st.floats(0.01, 0.8), min_size=1, max_size=6), st.lists(st.floats(0, 100), max_size=6))
def test_queue_waits_never_decrease_along_the_queue(wanted, ends):
    slots = [SlotLoad(0, min(0.8, 0.15 * len(ends)), len(ends))]
    endings = [Ending(0, 0.15, e) for e in ends]
    waits = queue_waits(slots, endings, wanted, 0.8, 64)
    assert len(waits) == len(wanted)
    known = [w for w in waits if w is not None]
    assert known == sorted(known) and waits[: len(known)] == known
