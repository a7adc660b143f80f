"""The engineer's plots in a real browser at 1280x800 (expert mode, ``?demo=0``): a gain
change draws a marker, a stored run overlays, Compare reaches every panel, the full-run
view zooms, a window is read at full rate from storage, and the law of the Case 1 pair that
ended while the other runs on is said to have ended.

Screenshots go to test-artifacts/ and, where /work/notes/shots exists (the project's notes),
there too (plots-*.png, ended-*.png).
"""

from __future__ import annotations

import contextlib
import io
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from tests.server.conftest import wait_for
from tests.web import test_browser
from tests.web.test_browser import choose, close_notifications, open_folder, open_page, runs, shot, sim_time
from tests.web.wire import enter, press, tick
from web.panels import COMPARE_LABEL
from web.signals import ENDED, MARKER_STROKES

pytestmark = [pytest.mark.browser, pytest.mark.timeout(240)]

# the real server and the browser of tests/web/test_browser.py (module-scoped fixtures)
server = test_browser.server
browser_context = test_browser.browser_context

SMALL = {"width": 1280, "height": 800}
NOTES_SHOTS = Path("/work/notes/shots")


def rgb(hex_colour: str) -> tuple[int, int, int]:
    r, g, b = (int(hex_colour[i : i + 2], 16) for i in (1, 3, 5))
    return r, g, b


GAIN_RGB = rgb(MARKER_STROKES["gain change"])


def keep_shot(page, name: str, locator=None) -> Path:
    """A screenshot (of the page, or of one element) in test-artifacts/, copied to the notes."""
    path = shot(page, name)
    if locator is not None:
        locator.screenshot(path=str(path))
    if NOTES_SHOTS.is_dir():
        shutil.copy(path, NOTES_SHOTS / name)
    return path


@pytest.fixture
def expert(browser_context, server):
    page = open_page(browser_context, server, "/?demo=0")
    page.set_viewport_size(SMALL)
    yield page
    page.close()


def plot_titled(page, title: str):
    """The uPlot panel whose title is exactly ``title``."""
    return page.locator(".uplot").filter(
        has=page.locator(".u-title", has_text=re.compile(rf"^{re.escape(title)}$"))
    )


def legend_labels(plot) -> list[str]:
    return plot.locator(".u-legend .u-series .u-label").all_inner_texts()


def scroll_to(plot) -> None:
    """Scroll a panel into view (again, if it was rebuilt meanwhile: the x-y track is when
    it outgrows its ranges)."""
    from playwright.sync_api import Error

    def once() -> bool:
        try:
            plot.scroll_into_view_if_needed(timeout=3_000)
        except Error:
            return False
        return True

    wait_for(once, 20, 0.2, "the panel in view")


def wait_drawn(plot) -> None:
    """A panel rebuilt while its tab was hidden (Compare or an overlay rebuilds every
    panel) takes its width only once shown (viser 1.1 sizes the chart from its element):
    wait for its plotting area to be wide."""

    def width() -> float:
        return (plot.locator(".u-over").bounding_box() or {}).get("width", 0)

    wait_for(lambda: width() > 250, 20, 0.2, "a wide plot")


def tab(page, name: str) -> None:
    page.get_by_role("tab", name=name).click()


def panel_image(plot) -> np.ndarray | None:
    """A panel as an RGB array; None when it was redrawn under the screenshot (poll again)."""
    from PIL import Image
    from playwright.sync_api import Error

    try:
        plot.scroll_into_view_if_needed(timeout=5_000)
        box = plot.bounding_box(timeout=5_000)
        # the page's pixels in the panel's box (an element's own screenshot also waits for
        # the panel to hold still, which one redrawn as rows arrive seldom does); a frame of
        # the page with its software-GL scene took over 5 s on a loaded 2-core machine
        png = None if box is None else plot.page.screenshot(clip=box, timeout=60_000)
    except Error:
        return None
    if png is None:
        return None
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)


def vertical_line_columns(img: np.ndarray, rgb: tuple[int, int, int], min_height: int = 30) -> list[int]:
    """Pixel columns of a panel with at least ``min_height`` pixels of colour ``rgb``: a
    vertical line (the legend's swatch of that colour is about 10 px high)."""
    near = (np.abs(img - np.array(rgb)).sum(axis=2) < 60).sum(axis=0)
    return np.flatnonzero(near >= min_height).tolist()


def picture(plot) -> np.ndarray:
    """A panel as an RGB array, polled until a screenshot of it succeeds."""
    return wait_for(lambda: [im] if (im := panel_image(plot)) is not None else None, 120, 0.3, "a picture")[0]


def marker_columns(plot) -> list[int] | None:
    img = panel_image(plot)
    return None if img is None else vertical_line_columns(img, GAIN_RGB)


def nudge_k2(page) -> None:
    """Open the Gains folder and move K2 (a log slider) two steps up with the keyboard."""
    open_folder(page, "Gains")
    k2 = page.get_by_role("slider").nth(3)
    k2.wait_for()
    k2.focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")


def gain_events(server, run_id: str) -> list[float]:
    run = server.http.get(f"/api/runs/{run_id}").json()
    return [e["t"] for e in run["events"] if e["type"] == "set_gains"]


def test_a_gain_change_draws_a_marker(expert, server):
    page = expert
    choose(page, "Speed", "2x")  # the run must outlast the slider steps on a slow machine
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(lambda: sim_time(page) > 2.0, 60, 0.2, "the run to move")
    run_id = runs(server, 1)[0]["id"]
    close_notifications(page)
    tab(page, "Signals")
    u_plot = plot_titled(page, "u (m/s)")
    u_plot.wait_for()
    assert "gain change" in legend_labels(u_plot)  # the marker series, with its name
    wait_for(lambda: len(legend_labels(u_plot)) > 2, 20, 0.2, "the u panel drawn")
    assert vertical_line_columns(picture(u_plot), GAIN_RGB) == []  # no gain change yet: no line
    nudge_k2(page)
    times = wait_for(lambda: gain_events(server, run_id), 30, 0.2, "the gain change to reach the run")
    # the line appears (the panel is redrawn at the session's rate)
    cols = wait_for(lambda: marker_columns(u_plot), 120, 0.3, "a marker line in the u panel")
    # pause: the panel holds still to be read
    page.get_by_role("button", name="Pause").first.click()
    page.get_by_role("button", name="Resume").first.wait_for()
    wait_for(lambda: "pause" in str(runs(server, 1)[0]["events"]), 20, 0.2, "the pause to reach the run")
    cols = vertical_line_columns(picture(u_plot), GAIN_RGB)
    keep_shot(page, "plots-markers.png")
    # a line per gain change (two key presses may reach the run as one change or two):
    # columns within 2 px of each other are one line (2 px wide, antialiased), and two
    # changes under about 3 px (0.6 s) apart draw as one (54.23 and 54.77 s read as 4 px)
    lines = np.split(np.asarray(cols), np.flatnonzero(np.diff(cols) > 2) + 1)
    times = gain_events(server, run_id)
    close = int(np.sum(np.diff(times) < 0.6))
    assert len(times) - close <= len(lines) <= len(times), (cols, times)
    # the line stands at the event's time: hovering there, the legend's time reads it
    box = u_plot.locator(".u-over").bounding_box()
    plot_box = u_plot.bounding_box()
    x = plot_box["x"] + float(np.mean(lines[0]))
    page.mouse.move(x, box["y"] + box["height"] / 2)
    t_text = u_plot.locator(".u-legend .u-series").first.locator(".u-value").inner_text()
    t_cursor = float(t_text.replace(",", ""))
    # uPlot's cursor snaps to the nearest row: the panel's rows are <= 600 over 60 s (0.1 s
    # apart); a pixel is about 0.2 s of a 60 s window 300 px wide
    assert t_cursor == pytest.approx(times[0], abs=0.6), (t_cursor, times)
    # issue 22 item 11: a marker series' legend under the cursor shows no number, on its
    # line (it showed 1, the line's top) and away from it (-1, its resting level below the
    # plot): neither is a value of the run
    labels = u_plot.locator(".u-legend .u-series .u-label").all_inner_texts()
    on_line = dict(zip(labels, u_plot.locator(".u-legend .u-series .u-value").all_inner_texts()))
    away = wait_for(lambda: test_browser.legend_of(u_plot), 10, 0.2, "the legend at the panel's middle")
    for legend in (on_line, away):
        markers = {k: v for k, v in legend.items() if k in MARKER_STROKES}
        assert "gain change" in markers and set(markers.values()) == {""}, legend
        # the run's own series keep their numbers
        assert any(test_browser.as_float(v) is not None for k, v in legend.items() if k not in markers), (
            legend
        )
    # the lines are drawn still (the time scale the formatter needs draws them as before)
    after = vertical_line_columns(picture(u_plot), GAIN_RGB)
    assert after and abs(np.mean(after) - np.mean(cols)) < 3, (cols, after)
    page.get_by_role("button", name="Stop").first.click()


def test_a_stored_run_overlays(expert, server):
    page = expert
    choose(page, "Speed", "20x")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(lambda: sim_time(page) > 15.0, 60, 0.2, "the first run to move")
    first = runs(server, 1)[0]["id"]
    page.get_by_role("button", name="Stop").first.click()
    wait_for(lambda: page.get_by_role("button", name="Run").first.is_enabled(), 30, 0.2, "the run to stop")
    # a second run with another K2, and the first drawn over it
    nudge_k2(page)
    choose(page, "Speed", "5x")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(lambda: sim_time(page) > 2.0, 60, 0.2, "the second run to move")
    close_notifications(page)
    tab(page, "History")
    page.get_by_role("button", name="List runs").click()
    page.get_by_text(re.compile(r"\d+ ended run\(s\) to choose from")).wait_for()
    page.get_by_label("Run to overlay").click()
    page.get_by_role("option", name=re.compile(first)).click()
    page.get_by_role("button", name="Overlay", exact=True).click()
    page.get_by_text(re.compile(rf"Overlaid, dashed: run {first}")).wait_for()
    tab(page, "Funnels")
    e_y = plot_titled(page, "e_y (m) in its funnel")
    label = f"e_y, stored {first[:8]}"
    wait_for(lambda: label in legend_labels(e_y), 20, 0.2, "the overlay's series in the e_y legend")
    wait_for(lambda: sim_time(page) > 12.0, 60, 0.2, "the second run to pass its transient")
    keep_shot(page, "plots-overlay.png")
    tab(page, "Signals")
    u_plot = plot_titled(page, "u (m/s)")
    assert f"u, stored {first[:8]}" in legend_labels(u_plot)  # on every panel
    wait_drawn(u_plot)
    track = plot_titled(page, "y against x: vehicle and reference")
    assert f"vehicle, stored {first[:8]}" in legend_labels(track)
    keep_shot(page, "plots-overlay-signals.png")
    # cleared: the series go
    tab(page, "History")
    page.get_by_role("button", name="Clear overlay").click()
    tab(page, "Funnels")
    wait_for(lambda: label not in legend_labels(e_y), 20, 0.2, "the overlay to go")
    page.get_by_role("button", name="Stop").first.click()


def test_compare_reaches_every_panel_and_the_full_run_zooms_and_reads_at_full_rate(expert, server):
    page = expert
    tick(page, COMPARE_LABEL)
    choose(page, "Speed", "10x")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(lambda: sim_time(page) > 30.0, 90, 0.2, "the pair to run 30 s")
    close_notifications(page)
    tab(page, "Signals")
    u_plot = plot_titled(page, "u (m/s)")
    wait_for(lambda: "u, comparison (51)" in legend_labels(u_plot), 20, 0.2, "the comparison law's u")
    track = plot_titled(page, "y against x: vehicle and reference")
    assert {"vehicle", "reference", "vehicle, comparison (51)"} <= set(legend_labels(track))
    tau = plot_titled(page, "tau_u (N), tau_r (N m)")
    assert {"tau_u, comparison (51)", "tau_r, comparison (51)"} <= set(legend_labels(tau))
    wait_drawn(u_plot)
    keep_shot(page, "plots-compare.png")
    scroll_to(track)
    keep_shot(page, "plots-picker-track.png")

    # the full-run view: hold it, then drag across its left part to zoom in. The pair ends
    # first (250 s at 10x): its end redraws the view with the whole run, which, between the
    # reading before the drag and the drag, zoomed into 0 .. 250 s where 0 .. 157 s was read
    # (49.37 s against 78.77 s, twice in full runs)
    wait_for(lambda: page.get_by_role("button", name="Run").first.is_enabled(), 90, 0.3, "the pair to end")
    tick(page, "Hold")
    full = plot_titled(page, "whole run: e_y (m)")
    page.get_by_role("button", name="Redraw full run").click()
    scroll_to(full)
    over = full.locator(".u-over")

    def legend_t() -> float | None:
        text = full.locator(".u-legend .u-series").first.locator(".u-value").inner_text()
        try:
            return float(text.replace(",", ""))
        except ValueError:
            return None

    def t_at(frac: float) -> float | None:
        """The time under the cursor at ``frac`` of the plot's width, once the legend has
        settled: uPlot redraws its cursor and legend on an animation frame, which a loaded
        machine delays, so a value read at once can be the previous position's (the same
        value twice, 0.3 s apart)."""
        b = over.bounding_box()
        page.mouse.move(b["x"] + frac * b["width"], b["y"] + b["height"] / 2)
        first = legend_t()
        page.wait_for_timeout(300)
        second = legend_t()
        return second if first is not None and first == second else None

    before = wait_for(lambda: t_at(0.5), 20, 0.3, "the full-run view drawn")
    b = over.bounding_box()
    y = b["y"] + b["height"] / 2
    page.mouse.move(b["x"] + 0.1 * b["width"], y)
    page.mouse.down()
    page.mouse.move(b["x"] + 0.3 * b["width"], y, steps=8)
    page.mouse.up()
    after = wait_for(lambda: t_at(0.5), 20, 0.3, "the zoomed view's time")
    # the middle of the zoomed view is about 20 % of the way along the old one, not 50 %
    assert after < 0.6 * before, (before, after)
    keep_shot(page, "plots-fullrun-zoom.png")

    # a 2 s window of e_y at the full rate, from storage
    for label, v in (("From t (s)", "20"), ("To t (s)", "22")):
        enter(page, page.get_by_label(label), v, label)
    press(page, page.get_by_role("button", name="Read at full rate"), "Read at full rate")
    caption = page.get_by_text(re.compile(r"rows at the full [\d.]+ Hz"))
    caption.wait_for()
    m = re.search(
        r"([\d,]+) rows at the full ([\d.]+) Hz, t = ([\d.]+) \.\. ([\d.]+) s", caption.inner_text()
    )
    assert m, caption.inner_text()
    n, rate, t0, t1 = int(m[1].replace(",", "")), float(m[2]), float(m[3]), float(m[4])
    assert (t0, t1) == (20.0, 22.0)
    assert n == round(2.0 * rate) + 1  # every stored row of the window, none thinned
    rate_plot = plot_titled(page, "full rate: e_y (m)")
    scroll_to(rate_plot)
    wait_for(lambda: "e_y, comparison (51)" in legend_labels(rate_plot), 10, 0.2, "both laws at full rate")
    keep_shot(page, "plots-fullrate.png")
    stop = page.get_by_role("button", name="Stop").first
    if stop.is_enabled():  # the pair may have ended (its 300 s) on a fast machine,
        with contextlib.suppress(PlaywrightTimeout):  # also between the check and the click
            stop.click(timeout=5_000)


ENDED_RGB = rgb(MARKER_STROKES[ENDED])


def test_case_1_compared_says_the_paper_law_ended_once_the_comparison_law_runs_on(expert, server):
    """Case 1 beside the comparison law: the paper's law is lost at ~24 s and the comparison
    law runs on. The funnel panels' legends name the paper's law as ended (its line is held
    at its last value) and not the comparison law; the third funnel plot stays in the 800 px
    window; the Signals panels draw a "run ended" line; once the end has left the window, the
    paper's law is no longer drawn (its legend entry stays, dimmed)."""
    page = expert
    choose(page, "Scenario", "Paper, Case 1 (printed gains)")
    tick(page, COMPARE_LABEL)
    choose(page, "Speed", "10x")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    close_notifications(page)
    e_x = plot_titled(page, "e_x (m) in its funnel")
    ended = re.compile(r"^e_x, paper \(32\), ended at (\d+\.\d) s$")

    def ended_label() -> str | None:
        return next((lb for lb in legend_labels(e_x) if ended.match(lb)), None)

    label = wait_for(ended_label, 90, 0.2, "the e_x legend to say the paper's law ended")
    t_end = float(ended.match(label)[1])
    assert 20.0 < t_end < 30.0, label
    labels = legend_labels(e_x)
    assert "e_x, comparison (51)" in labels, labels  # the law that goes on: not ended
    assert not any("comparison" in lb and "ended" in lb for lb in labels), labels
    # the time goes on with the comparison law, and the panels with it; then it pauses,
    # the end still in the 60 s window, to be read
    wait_for(lambda: sim_time(page) > t_end + 10.0, 60, 0.2, "the comparison law to run on")
    page.get_by_role("button", name="Pause").first.click()
    page.get_by_role("button", name="Resume").first.wait_for()
    e_psi = plot_titled(page, "e_psi (rad) in its funnel")
    wait_drawn(e_psi)
    box = e_psi.bounding_box()
    assert box is not None and box["y"] + box["height"] <= SMALL["height"], box  # legend room kept
    keep_shot(page, "ended-funnels.png")
    tab(page, "Signals")
    u_plot = plot_titled(page, "u (m/s)")
    wait_for(lambda: ENDED in legend_labels(u_plot), 20, 0.2, "the run-ended marker in the u legend")
    assert any(lb.startswith("u, paper (32), ended at") for lb in legend_labels(u_plot))
    wait_drawn(u_plot)
    assert sim_time(page) < t_end + 55.0  # paused: the end is in the window
    cols = wait_for(
        lambda: (im := panel_image(u_plot)) is not None and vertical_line_columns(im, ENDED_RGB),
        120,
        0.3,
        "the run-ended line in the u panel",
    )
    assert np.ptp(cols) <= 4, cols  # one line (2 px wide, antialiased)
    keep_shot(page, "ended-signals.png")
    # once its end has left the 60 s window, the ended law is not drawn (listed, dimmed)
    page.get_by_role("button", name="Resume").first.click()
    wait_for(lambda: sim_time(page) > t_end + 62.0, 60, 0.2, "the end to leave the window")
    tab(page, "Funnels")
    wait_drawn(e_x)
    mine = e_x.locator(".u-legend .u-series").filter(has_text=label)
    wait_for(lambda: "u-off" in (mine.get_attribute("class") or ""), 20, 0.2, "the ended law hidden")
    theirs = e_x.locator(".u-legend .u-series").filter(has_text="e_x, comparison (51)")
    assert "u-off" not in (theirs.get_attribute("class") or "")
    keep_shot(page, "ended-gone.png")
    stop = page.get_by_role("button", name="Stop").first
    if stop.is_enabled():
        with contextlib.suppress(PlaywrightTimeout):
            stop.click(timeout=5_000)


def test_the_signals_tab_before_any_run_is_as_wide_as_its_panel(expert):
    # issue 22 item 11: before any run the empty Signals tab collapsed to zero width, its
    # titles wrapped one word per line
    page = expert
    close_notifications(page)
    tab(page, "Signals")
    u_plot = plot_titled(page, "u (m/s)")
    u_plot.wait_for()
    wait_drawn(u_plot)  # its plotting area over 250 px wide (of the panel's ~400)
    title = u_plot.locator(".u-title")
    box = title.bounding_box()
    line = float(title.evaluate("e => parseFloat(getComputedStyle(e).lineHeight) || 20"))
    assert box is not None and box["height"] < 1.5 * line, box  # one line, not a word a line
