"""web.recording: when a run is too slow for its speed, and which stored run records it."""

from __future__ import annotations

from sim_core.presets import load_preset, with_overrides
from web import recording


def test_a_run_is_slow_only_when_busy_for_seconds_in_a_row_not_for_a_blip():
    watch = recording.SlowWatch(after_s=3.0)
    assert not watch.frame(True, 100.0)
    assert not watch.frame(True, 102.9)
    assert not watch.frame(False, 103.0)  # on time again: the stretch starts over
    assert not watch.frame(True, 103.5)
    assert not watch.frame(True, 106.4)
    assert watch.frame(True, 106.5)


def test_the_same_scenario_reads_the_same_however_its_record_was_written():
    sc = with_overrides(load_preset("paper-case-1-k2000"), {"duration": 500.0})
    record = sc.model_dump(mode="json")
    shuffled = dict(reversed(list(record.items())))
    assert recording.canonical(shuffled) == recording.canonical(sc)
    assert recording.canonical(with_overrides(sc, {"duration": 499.0})) != recording.canonical(sc)
