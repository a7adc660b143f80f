"""The engineer's plots, data side: signal lists, min/max thinning, markers, alignment, speed."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sim_core.simulate import COLUMNS
from web import signals
from web.columns import COL

# --- signal picker -------------------------------------------------------------------------


def test_the_picker_offers_every_recorded_column_but_time_and_the_track():
    opts = signals.signal_options()
    names = [signals.signal_from_label(o) for o in opts]
    assert set(names) == (set(COLUMNS) - {"t"}) | {signals.TRACK}
    for must in ("u", "v", "r", "tau_u", "m33_hat", "e_psi"):
        assert must in names
    assert "u (m/s)" in opts and "r (rad/s)" in opts
    assert len(opts) == len(set(opts))  # every entry tells one signal


def test_every_column_has_a_unit_entry_and_unknown_labels_are_refused():
    assert set(signals.UNITS) == set(COLUMNS)
    with pytest.raises(KeyError):
        signals.signal_from_label("speed (knots)")


# --- min/max thinning ------------------------------------------------------------------------

columns = hnp.arrays(
    np.float64,
    st.tuples(st.integers(0, 400), st.integers(1, 3)),
    elements=st.floats(-1e6, 1e6, allow_nan=False),
)


@settings(max_examples=150, deadline=None)
@given(y=columns, buckets=st.integers(1, 40))
def test_thinning_keeps_the_min_and_max_of_every_bucket(y, buckets):
    idx = signals.minmax_indices(y, buckets)
    n, k = y.shape
    assert np.all(np.diff(idx) > 0) and (len(idx) == 0 or (idx[0] >= 0 and idx[-1] < n))
    assert len(idx) <= max(n, 0) and len(idx) <= 2 * k * buckets + 2 or len(idx) == n
    if n == 0:
        return
    assert idx[0] == 0 and idx[-1] == n - 1  # starts at the start, ends at "now"
    kept = set(idx.tolist())
    if len(idx) == n:
        return  # short enough: every row
    edges = signals.bucket_edges(n, buckets)
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        inside = np.array(sorted(i for i in kept if a <= i < b))
        for j in range(k):
            # the bucket's extreme values are among the rows kept in that bucket
            assert y[inside, j].max() == y[a:b, j].max()
            assert y[inside, j].min() == y[a:b, j].min()


def test_thinning_keeps_a_one_sample_spike_that_even_thinning_drops():
    y = np.zeros(100_000)
    y[54_321] = 7.0  # one row of chatter
    idx = signals.minmax_indices(y, 300)
    assert len(idx) <= 602
    assert y[idx].max() == 7.0
    even = np.linspace(0, len(y) - 1, 600).round().astype(int)
    assert y[even].max() == 0.0  # what the plain thinning would have shown


def test_thinning_ignores_nan_and_keeps_short_series_whole():
    y = np.array([np.nan, 1.0, np.nan, -2.0] * 50)
    idx = signals.minmax_indices(y, 5)
    assert np.nanmax(y[idx]) == 1.0 and np.nanmin(y[idx]) == -2.0
    assert list(signals.minmax_indices(np.arange(5.0), 10)) == [0, 1, 2, 3, 4]


# --- markers ---------------------------------------------------------------------------------

EVENTS = [
    {"t": 3.25, "type": "set_gains", "changes": {"K2": 1200}},
    {"t": 7.5, "type": "pause"},
    {"t": 9.0, "type": "resume"},
    {"t": 12.0, "type": "speed", "speed": 2},
    {"t": float("nan"), "type": "set_gains"},
]


def test_event_times_by_kind():
    assert signals.event_times(EVENTS, "gain change") == [3.25]
    assert signals.event_times(EVENTS, "pause / resume") == [7.5, 9.0]
    assert signals.event_times(EVENTS, "speed change") == [12.0]


@settings(max_examples=100, deadline=None)
@given(
    marks=st.lists(st.lists(st.floats(0.0, 20.0), max_size=4), min_size=1, max_size=3),
    n=st.integers(2, 60),
)
def test_a_marker_is_a_vertical_segment_at_exactly_its_time(marks, n):
    t = np.linspace(0.0, 20.0, n)
    y = np.sin(t)
    x, (y2,), series = signals.with_markers(t, [y], marks)
    assert np.all(np.diff(x) >= 0)  # uPlot's x stays sorted
    assert len(y2) == len(x) and all(len(s) == len(x) for s in series)
    # the data line is unchanged: its value at every x is the interpolation of the original
    assert np.allclose(y2, np.interp(x, t, y))
    for times, s in zip(marks, series):
        assert np.isfinite(s).all()  # no NaN: uPlot would step over it
        assert set(np.unique(s).tolist()) <= {signals.MARK_LOW, signals.MARK_HIGH}
        # the top, once per marker, at exactly its time; the rest rests below the plot
        assert sorted(x[s == signals.MARK_HIGH].tolist()) == sorted(times)
        # each top is reached from the bottom and left to it at the same time: vertical
        for i in np.flatnonzero(s == signals.MARK_HIGH):
            assert s[i - 1] == s[i + 1] == signals.MARK_LOW
            assert x[i - 1] == x[i] == x[i + 1]


def test_markers_outside_the_window_are_left_out():
    t = np.array([10.0, 11.0, 12.0])
    x, _, (s,) = signals.with_markers(t, [t], [[1.0, 11.5, 30.0]])
    assert x[s == signals.MARK_HIGH].tolist() == [11.5]
    # a pause at "now", past the last row received, is drawn (the lines held flat to it)
    x, (y,), (s,) = signals.with_markers(t, [t], [[12.5, 14.0]], t_end=13.0)
    assert x[s == signals.MARK_HIGH].tolist() == [12.5] and x[-1] == 12.5 and y[-1] == 12.0
    _, _, (none,) = signals.with_markers(t, [t], [[]])
    assert (none == signals.MARK_LOW).all()


def test_span_of_series_and_of_nothing():
    assert signals.span([np.array([1.0, np.nan, -3.0])]) == (-3.0, 1.0)
    assert signals.span([np.array([np.nan])]) == (0.0, 1.0)
    lo, hi = signals.span([np.array([2.0, 2.0])])
    assert lo < 2.0 < hi


# --- alignment of another run ---------------------------------------------------------------


def rows_of(t: np.ndarray, **cols) -> np.ndarray:
    r = np.zeros((len(t), len(COL)))
    r[:, COL["t"]] = t
    for k, v in cols.items():
        r[:, COL[k]] = v
    return r


def test_a_stored_run_is_aligned_on_the_live_times_and_absent_beyond_its_end():
    stored = rows_of(np.arange(0.0, 10.01, 0.01), e_y=np.arange(0.0, 10.01, 0.01) * 2)
    t = np.array([0.005, 5.0, 9.99, 12.0])
    got = signals.aligned(t, stored, "e_y")
    assert got[:3] == pytest.approx([0.01, 10.0, 19.98], abs=1e-9)  # linear in t: exact
    assert got[3] == 20.0  # past the stored run's end: its last value held (see aligned)
    assert np.isnan(signals.aligned(t, None, "e_y")).all()
    # an overlay takes the live values where the stored run has none
    mine = np.array([-1.0, -2.0, -3.0, -4.0])
    assert signals.aligned(t, stored, "e_y", mine)[3] == -4.0
    assert signals.aligned(t, stored, "e_y", mine)[1] == pytest.approx(10.0)


# --- measured speed ------------------------------------------------------------------------


def test_the_speed_is_the_slope_of_simulated_over_wall_time():
    m = signals.SpeedMeter(span_s=3.0, min_wall_s=0.5)
    assert m.speed() is None
    for i in range(50):  # 10 frames a second at 10x, then at 2x
        m.frame(i * 0.1, i * 1.0)
    assert m.speed() == pytest.approx(10.0)
    base_w, base_t = 4.9, 49.0
    for i in range(1, 41):
        m.frame(base_w + i * 0.1, base_t + i * 0.2)
    # the last 3 s of wall time are all at 2x
    assert m.speed() == pytest.approx(2.0)


def test_a_new_run_restarts_the_measurement():
    m = signals.SpeedMeter(min_wall_s=0.5)
    m.frame(0.0, 50.0)
    m.frame(1.0, 60.0)
    m.frame(1.1, 0.1)  # time went back: the next run
    assert m.speed() is None


def test_speed_text():
    assert signals.speed_text(9.71, 10.0) == "Speed: playing at 9.71x (asked 10x)"
    assert "as fast as possible" in signals.speed_text(None, "max")


def test_xy_paths_put_each_path_in_its_own_block():
    x, (a, b) = signals.xy_paths([(np.array([0.0, 1.0, np.nan]), np.array([5.0, 6.0, 7.0])), ([3.0], [9.0])])
    assert x.tolist() == [0.0, 1.0, 3.0]  # the non-finite row left out
    assert a[:2].tolist() == [5.0, 6.0] and np.isnan(a[2])
    assert np.isnan(b[:2]).all() and b[2] == 9.0


def test_window_rows_cover_the_window_and_stay_in_the_stored_range():
    assert signals.window_rows(2.0, 3.0, 100.0, 10_000) == (200, 301)
    assert signals.window_rows(3.0, 2.0, 100.0, 10_000) == (200, 301)
    assert signals.window_rows(-5.0, 1e9, 100.0, 250) == (0, 250)
    assert signals.window_rows(50.0, 60.0, 100.0, 250) == (250, 250)


# --- a law of the pair that ended while the other goes on ------------------------------------


@settings(max_examples=100, deadline=None)
@given(n_first=st.integers(1, 60), n_other=st.integers(1, 120), nan_tail=st.integers(0, 5))
def test_the_pair_is_drawn_on_past_the_first_laws_end_with_it_held_at_its_last_value(
    n_first, n_other, nan_tail
):
    rate = 10.0
    t1, t2 = np.arange(n_first) / rate, np.arange(n_other) / rate
    first = rows_of(t1, e_y=np.cos(t1) + 2.0, ebar_y=1.0 + t1, x_d=t1)
    first[max(0, n_first - nan_tail) :, COL["u"]] = np.nan  # its last rows of u lost
    other = rows_of(t2, e_y=-np.cos(t2), ebar_y=1.0 + t2, x_d=t2, u=5.0)
    got = signals.carried_on(first, other)
    later = other[t2 > t1[-1]]
    assert len(got) == n_first + len(later)
    assert np.array_equal(got[:n_first], first, equal_nan=True)  # its own rows untouched
    assert np.all(np.diff(got[:, COL["t"]]) > 0)  # uPlot's x stays sorted
    tail = got[n_first:]
    for c in signals.SCENARIO_COLUMNS:  # time, reference and funnel: the law that goes on
        assert np.array_equal(tail[:, COL[c]], later[:, COL[c]])
    # the ended law's own values: the last it had, throughout (none ever: NaN)
    assert (tail[:, COL["e_y"]] == first[-1, COL["e_y"]]).all()
    u = first[:, COL["u"]]
    if np.isfinite(u).any():
        assert (tail[:, COL["u"]] == u[np.isfinite(u)][-1]).all()
    else:
        assert np.isnan(tail[:, COL["u"]]).all()
    # the other law reaching no further: the first law's rows as they are
    assert signals.carried_on(first, other[t2 <= t1[-1]]) is first
    assert signals.carried_on(first, None) is first


def test_a_law_is_ended_once_the_time_shown_is_past_its_end():
    ends = [("ppc", 24.26), ("com", 500.0)]
    assert signals.ended_laws(ends, 30.0) == {"ppc": 24.26}
    assert signals.ended_laws(ends, 500.0) == {"ppc": 24.26}  # com ended at the time shown
    # a pair stopped together (a few rows apart) is not "one went on"
    assert signals.ended_laws(ends, 24.26 + signals.ENDED_PAST_S / 2) == {}
    assert signals.ended_laws([("ppc", float("nan"))], 30.0) == {}


def test_speed_text_says_when_the_server_is_too_busy_to_keep_the_speed():
    assert signals.speed_text(0.8, 2.0, busy=True) == "Speed: playing at 0.8x of 2x: the server is busy"
    assert signals.speed_text(1.99, 2.0, busy=False) == "Speed: playing at 1.99x (asked 2x)"
    # "as fast as possible" is as fast as the server can: never "busy"
    assert "busy" not in signals.speed_text(300.0, "max", busy=True)
    # nor a run that keeps its speed though the server is loaded (seen: "playing at 10.4x
    # of 10x: the server is busy"); below 95 % of it, it is slowed
    assert signals.speed_text(10.4, 10.0, busy=True) == "Speed: playing at 10.4x (asked 10x)"
    assert signals.speed_text(9.6, 10.0, busy=True) == "Speed: playing at 9.6x (asked 10x)"
    assert signals.speed_text(9.4, 10.0, busy=True) == "Speed: playing at 9.4x of 10x: the server is busy"


def test_the_speed_line_after_a_run_says_what_it_played_at_and_what_the_next_starts_at():
    assert (
        signals.played_text(9.99, 10.0, "2x")
        == "Speed: the run played at 9.99x (asked 10x); the next run starts at 2x"
    )
    assert signals.played_text(None, 2.0, "2x") == "Speed: the next run starts at 2x"
