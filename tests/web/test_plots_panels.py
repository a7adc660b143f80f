"""The plot panels' series and data, without a browser: every panel carries the comparison
law and the overlay when they are on, its data fits its series, and nothing starts or ends
with NaN (viser 1.1's uPlot then draws no y range)."""

from __future__ import annotations

import numpy as np
import pytest

from web import plots, signals
from web.columns import COL

EVENTS = [{"t": 4.0, "type": "set_gains"}, {"t": 6.0, "type": "pause"}, {"t": 7.0, "type": "speed"}]


def rows_until(t_end: float, rate: float = 100.0, offset: float = 0.0) -> np.ndarray:
    t = np.arange(0.0, t_end + 1e-9, 1.0 / rate)
    r = np.zeros((len(t), len(COL)))
    r[:, COL["t"]] = t
    for i, name in enumerate(COL):
        if name != "t":
            r[:, i] = np.sin(t + i) + offset
    return r


PANELS = [
    plots.Panel("e_y", "e_y", "e_y", (plots.Trace("e_y", "e_y", "#000"),), funnel="y", markers=False),
    plots.Panel(
        "tau",
        "tau",
        "N",
        (plots.Trace("tau_u", "tau_u", "#000"), plots.Trace("tau_r", "tau_r", "#111")),
        clip=True,
    ),
    plots.picked_panel("pick1", "u (m/s)"),
]


@pytest.mark.parametrize("comparing", [False, True])
@pytest.mark.parametrize("overlay", [False, True])
@pytest.mark.parametrize("markers", [False, True])
@pytest.mark.parametrize("panel", PANELS, ids=lambda p: p.key)
def test_every_panel_draws_the_layers_that_are_on(panel, comparing, overlay, markers):
    stored = rows_until(5.0, offset=0.5)  # shorter than the live run: held at its end
    layers = plots.Layers(comparing, stored if overlay else None, "stored abc", markers)
    series = plots.series_of(panel, layers)
    live, other = rows_until(10.0), rows_until(8.0, offset=-0.5)
    data, _ = plots.panel_data(panel, layers, live, other, EVENTS, t_now=10.0)
    assert len(data) == len(series)
    assert all(len(d) == len(data[0]) for d in data)
    for s, d in zip(series[1:], data[1:]):
        assert np.isfinite(d[0]) and np.isfinite(d[-1]), s["label"]
    labels = [s["label"] for s in series]
    # the comparison law by its name in expert mode (markers), in plain words in demo mode
    theirs = "comparison (51)" if markers else "the standard controller"
    for tr in panel.traces:
        assert (f"{tr.label}, {theirs}" in labels) == comparing
        assert (f"{tr.label}, stored abc" in labels) == overlay
    has_markers = markers and panel.markers
    assert ("gain change" in labels) == has_markers
    if comparing:
        # the comparison law's trace is its own rows, at the live run's times
        i = labels.index(f"{panel.traces[0].label}, {theirs}")
        x, y = data[0], data[i]
        at = (x > 1.0) & (x < 7.5)
        want = signals.aligned(x[at], other, panel.traces[0].col)
        if not panel.clip:  # (a clipped panel draws it clipped: no spike here, the same)
            assert y[at] == pytest.approx(want)
    if has_markers:
        g = data[labels.index("gain change")]
        assert data[0][g == signals.MARK_HIGH].tolist() == [4.0]
        p = data[labels.index("pause / resume")]
        assert data[0][p == signals.MARK_HIGH].tolist() == [6.0]


def test_the_track_has_a_block_per_path_and_ranges_that_hold_them():
    layers = plots.Layers(True, rows_until(5.0, offset=1.0), "stored abc")
    panel = plots.picked_panel("pick3", signals.TRACK)
    series = plots.series_of(panel, layers)
    data, xs, ys = plots.track_data(layers, rows_until(10.0), rows_until(8.0))
    assert [s["label"] for s in series[1:]] == [
        "vehicle",
        "reference",
        "vehicle, comparison (51)",
        "vehicle, stored abc",
    ]
    assert len(data) == len(series)
    x = data[0]
    assert xs == (x.min(), x.max())
    finite = [np.flatnonzero(np.isfinite(s)) for s in data[1:]]
    # each path one contiguous block, one after the other
    assert all(np.all(np.diff(f) == 1) for f in finite)
    assert [f[0] for f in finite] == sorted(f[0] for f in finite)
    lo, hi = plots._padded(xs)
    assert lo < xs[0] and xs[1] < hi


# --- the full-rate window from storage ------------------------------------------------------


class FakeStorage:
    """Rows 0 .. n of a run at 100 Hz; rows 250 .. 260 never stored (a gap, NaN)."""

    def __init__(self, n: int):
        self.n = n

    def series_length(self, run_id: str) -> int:
        return self.n

    def read_rows(self, run_id: str, rate: float, start: int, stop: int) -> np.ndarray:
        out = np.full((stop - start, len(COL)), np.nan)
        out[:, 0] = np.arange(start, stop) / rate
        i = np.arange(start, stop)
        out[(i < 250) | (i >= 260), 1:] = 1.0
        return out


class FakeService:
    def __init__(self, n: int):
        self.storage = FakeStorage(n)

    async def get(self, run_id: str):
        class Run:
            scenario = {"record_rate": 100.0}

        return Run()


def test_a_window_is_every_stored_row_of_it_and_says_so():
    import asyncio

    from web import fullrun

    w = asyncio.run(fullrun.read_window(FakeService(1000), "r", 2.0, 3.0))  # type: ignore[arg-type]
    assert len(w.rows) == 101 - 10  # rows 200 .. 300, less the 10 never stored
    assert w.rows[0, 0] == 2.0 and w.rows[-1, 0] == 3.0 and not w.cut
    assert "91 rows** at the full 100 Hz, t = 2.00 .. 3.00 s" in w.caption()
    long = asyncio.run(fullrun.read_window(FakeService(100_000), "r", 0.0, 900.0, max_rows=5000))  # type: ignore[arg-type]
    assert long.cut and len(long.rows) == 5000 and long.rows[-1, 0] == 900.0  # its end kept
    assert "last 5,000 rows: at most 5,000" in long.caption()


# --- a law of the pair that ended while the other goes on ------------------------------------


@pytest.mark.parametrize("markers", [False, True])
@pytest.mark.parametrize("panel", PANELS, ids=lambda p: p.key)
def test_a_law_drawn_past_its_end_says_so_in_its_label_and_the_marker_panels_mark_it(panel, markers):
    layers = plots.Layers(comparing=True, markers=markers, ended={"ppc": 6.25})
    series = plots.series_of(panel, layers)
    labels = [s["label"] for s in series]
    for tr in panel.traces:
        if markers:  # expert mode
            assert f"{tr.label}, paper (32), ended at 6.2 s" in labels
        else:  # demo mode: plain words
            assert f"{tr.label}, the new controller, stopped at 6 s" in labels
        theirs = "comparison (51)" if markers else "the standard controller"
        assert f"{tr.label}, {theirs}" in labels  # the law that goes on: as before
        assert tr.label not in labels
    has_markers = markers and panel.markers
    assert (signals.ENDED in labels) == has_markers
    live = signals.carried_on(rows_until(6.25), rows_until(10.0, offset=-0.5))
    data, _ = plots.panel_data(panel, layers, live, rows_until(10.0, offset=-0.5), EVENTS, t_now=10.0)
    assert len(data) == len(series) and all(len(d) == len(data[0]) for d in data)
    assert data[0][-1] == 10.0  # drawn on to the law that goes on
    if has_markers:
        end = data[labels.index(signals.ENDED)]
        assert data[0][end == signals.MARK_HIGH].tolist() == [6.25]  # one line, at its end
        assert series[labels.index(signals.ENDED)]["stroke"] == signals.MARKER_STROKES[signals.ENDED]
    # the comparison law ended instead: its label says so, the paper's law's does not
    other = plots.series_of(panel, plots.Layers(comparing=True, markers=True, ended={"com": 8.0}))
    names = [s["label"] for s in other]
    for tr in panel.traces:
        assert f"{tr.label}, comparison (51), ended at 8.0 s" in names and tr.label in names
    # nothing ended: no marker of it
    assert signals.ENDED not in [s["label"] for s in plots.series_of(panel, plots.Layers(True, markers=True))]


def test_the_funnel_panels_keep_their_legend_short_of_markers_when_a_law_ended():
    funnel = PANELS[0]
    layers = plots.Layers(True, markers=True, ended={"ppc": 24.26})
    labels = [s["label"] for s in plots.series_of(funnel, layers)]
    ended, compared = "e_y, paper (32), ended at 24.3 s", "e_y, comparison (51)"
    assert labels[1:] == [ended, "upper bound", "lower bound", compared]  # no marker series


def test_the_ended_state_goes_with_a_new_run(tmp_path):
    """PlotPanel on a real viser server's GUI: the labels change when a law ends (the panels
    are rebuilt) and are plain again once the tab clears for a new run."""
    import viser

    from web import panels
    from web.app import viser_quiet

    with viser_quiet():
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        p = panels.build_plot_tabs(server.gui, demo=False).plots
        p.set_expert(True)
        p.compare(True)
        first, other = rows_until(6.25), rows_until(10.0, offset=-0.5)

        def labels(key: str) -> list[str]:
            return [s["label"] for s in p.panels[key].handle.series]

        p.update(first, other, ended={})
        assert "e_x" in labels("e_x") and signals.ENDED not in labels("tau")
        p.update(first, other, ended={"ppc": 6.25})
        assert "e_x, paper (32), ended at 6.2 s" in labels("e_x")
        assert "tau_u, paper (32), ended at 6.2 s" in labels("tau") and signals.ENDED in labels("tau")
        assert p.panels["e_x"].handle.data[0][-1] == 10.0  # drawn on with the comparison law
        # once the end has left the 60 s window, the ended law is not drawn (listed, dimmed)
        p.update(first, rows_until(70.0, offset=-0.5), ended={"ppc": 6.25})
        assert p.layers.gone == {"ppc"}
        e_x = p.panels["e_x"].handle.series
        assert e_x[1]["label"] == "e_x, paper (32), ended at 6.2 s" and e_x[1]["show"] is False
        assert p.panels["full"].handle.series[1].get("show", True)  # the whole run holds it
        p.clear()  # a new run
        assert p.layers.ended == {} and "e_x" in labels("e_x") and signals.ENDED not in labels("tau")
        # a new pair is compared again, nothing of the old end left
        p.compare(True)
        assert "e_x" in labels("e_x") and "e_x, comparison (51)" in labels("e_x")
    finally:
        with viser_quiet():
            server.stop()


@pytest.mark.parametrize("panel", PANELS, ids=lambda p: p.key)
def test_a_law_whose_end_has_left_the_window_is_not_drawn_there_but_listed(panel):
    layers = plots.Layers(comparing=True, markers=True, ended={"ppc": 6.25}, gone=frozenset({"ppc"}))
    series = plots.series_of(panel, layers)
    for tr in panel.traces:
        mine = next(s for s in series if s["label"] == f"{tr.label}, paper (32), ended at 6.2 s")
        theirs = next(s for s in series if s["label"] == f"{tr.label}, comparison (51)")
        assert mine["show"] is False and theirs.get("show", True)
    # the whole-run view holds its end: drawn there
    whole = plots.Panel(panel.key, "", "", panel.traces, windowed=False)
    assert all(s.get("show", True) for s in plots.series_of(whole, layers))


def test_a_clipped_panel_past_the_paper_laws_end_is_ranged_by_the_comparison_law():
    tau = PANELS[1]
    layers = plots.Layers(comparing=True, ended={"ppc": 6.25})
    other = rows_until(70.0)
    other[:, COL["tau_u"]] *= 100.0  # the comparison law's inputs, 100 times the paper's
    base = signals.carried_on(rows_until(6.25), other)
    window = base[base[:, COL["t"]] >= 10.0]  # the window holds held values only
    data, note = plots.panel_data(tau, layers, window, other)
    labels = [s["label"] for s in plots.series_of(tau, layers)]
    theirs = data[labels.index("tau_u, the standard controller")]  # (demo mode: no markers)
    want = signals.aligned(data[0], other, "tau_u")
    assert theirs == pytest.approx(want) and note == ""  # not clipped to the held value


def test_the_sway_panel_draws_x_d2_minus_v_within_the_k2_in_force_and_not_the_comparison_law():
    """Issue 22 item 7: the quantity Paper Case 1 is lost to, X_d2 - v, with its limit ±K2
    (K2 as the run started, then as its gain changes set it)."""
    panel = plots.Panel(
        "sway",
        "sway",
        "m/s",
        (plots.Trace("sway_mismatch", "X_d2 - v", "#000", "sideways mismatch"),),
        gain_bound="K2",
        compare=False,
        markers=False,
    )
    live, other = rows_until(10.0), rows_until(10.0, offset=-0.5)
    events = [{"t": 4.0, "type": "set_gains", "changes": {"K2": 80.0}}, {"t": 6.0, "type": "pause"}]
    for plain in (False, True):
        layers = plots.Layers(comparing=True, markers=not plain)
        labels = [s["label"] for s in plots.series_of(panel, layers)]
        want = ["sideways mismatch", "upper limit", "lower limit"] if plain else ["X_d2 - v", "+K2", "-K2"]
        assert labels == ["t (s)", *want]  # no comparison law's trace: it has no such limit
        data, _ = plots.panel_data(panel, layers, live, other, events, gain_start=50.0)
        t, mine, hi, lo = data
        np.testing.assert_array_equal(mine, live[:, COL["sway_mismatch"]])
        np.testing.assert_array_equal(hi, np.where(t > 4.0, 80.0, 50.0))
        np.testing.assert_array_equal(lo, -hi)


def test_the_sway_panel_shows_above_e_x_once_half_of_k2_is_used_and_goes_with_a_new_run():
    import viser

    from web import panels, wording
    from web.app import viser_quiet

    with viser_quiet():
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        p = panels.build_plot_tabs(server.gui, demo=False).plots
        p.set_expert(True)
        sway = p.panels["sway"]
        assert sway.order is not None and p.panels["e_x"].order is not None
        assert sway.order < p.panels["e_x"].order  # above the funnels
        assert sway.handle.title == wording.SWAY_TITLE and not sway.handle.visible
        p.set_gain_start(50.0)
        rows = rows_until(3.0)
        rows[:, COL["sway_mismatch"]] = np.linspace(0.0, -24.0, len(rows))
        p.update(rows)
        assert not p.sway_shown
        rows[-1, COL["sway_mismatch"]] = -25.0  # half of K2
        p.update(rows)
        assert p.sway_shown and p.panels["sway"].handle.visible
        # the four flatter, to stay in an 800 px window with their legends
        assert {p.panels[k].aspect for k in plots.FUNNEL_KEYS} == {plots.FUNNEL_ASPECT_SWAY}
        # their vertical axis labels fit a plot area about 60 px high: units, at most 3
        # letters (the titles say what of; "e_psi (rad)" read "e_psi (r")
        assert {p.panels[k].y_label for k in plots.FUNNEL_KEYS} == {"m", "rad", "m/s"}
        sway = p.panels["sway"]
        assert sway.handle.data[1][-1] == -25.0 and sway.handle.data[2][-1] == 50.0
        p.update(rows[:10])  # it stays while the run goes on
        assert p.sway_shown
        p.set_expert(False)  # demo mode's words
        assert p.panels["sway"].handle.title == wording.SWAY_TITLE_PLAIN
        p.clear()
        assert not p.sway_shown and not p.panels["sway"].handle.visible
        assert {p.panels[k].aspect for k in plots.FUNNEL_KEYS} == {plots.FUNNEL_ASPECT}
        p.set_gain_start(None)  # the comparison law alone: no limit, never shown
        p.update(rows)
        assert not p.sway_shown
    finally:
        with viser_quiet():
            server.stop()
