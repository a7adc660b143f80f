"""The Studies tab in a real browser (Playwright + /usr/bin/chromium, 1280x800), against a
real server: a tiny study started from the tab runs to done and says its fraction held."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.web.test_browser import (  # noqa: F401 - fixtures
    browser_context,
    close_notifications,
    open_page,
    server,
    shot,
)
from tests.web.wire import enter, press

pytestmark = [pytest.mark.browser, pytest.mark.timeout(240)]

#: where the screenshots are also copied for the notes (besides test-artifacts/)
NOTES_SHOTS = Path("/work/notes/shots")


def number(page, label: str, value: str) -> None:
    enter(page, page.get_by_label(label, exact=True), value, label)


def keep(path: Path, name: str) -> None:
    if NOTES_SHOTS.is_dir():
        shutil.copy(path, NOTES_SHOTS / name)


def test_a_tiny_study_from_the_tab_runs_to_done_and_says_its_fraction_held(browser_context, server):  # noqa: F811
    page = open_page(browser_context, server, "/?demo=0")
    try:
        page.set_viewport_size({"width": 1280, "height": 800})
        close_notifications(page)
        page.get_by_role("tab", name="Studies").click()
        page.get_by_role("button", name="Run study").wait_for()
        # a 2 x 2 grid of 3 s runs: disturbance.speed x vehicle.mass_scale.0
        number(page, "Run length (s)", "3")
        number(page, "Axis 1 points", "2")
        number(page, "Axis 2 points", "2")
        # the server has read the inputs before Run: the tab's preview says so
        page.get_by_text("Run starts 2 x 2 = 4 samples.").wait_for()
        press(page, page.get_by_role("button", name="Run study"), "Run study")
        page.get_by_text("Done").wait_for(timeout=120_000)
        text = page.get_by_text("of 4 samples").first.inner_text()
        assert "held in" in text and "95 % interval" in text
        # the study is the server's: the API has it, finished, with 4 samples
        data = server.http.get("/api/studies").json()["data"]
        done = [s for s in data if s["status"] == "finished" and s["total"] == 4]
        assert done, data
        assert done[0]["summary"]["text"] in text
        # the heat map is drawn (an image), with its caption naming both axes
        page.get_by_text("bottom to top").wait_for()
        keep(shot(page, "studies-done.png"), "studies-done.png")
        heat = page.locator("img").last
        heat.scroll_into_view_if_needed()
        box = heat.bounding_box()
        assert box is not None and box["width"] > 100 and box["height"] > 100
        keep(shot(page, "studies-map.png"), "studies-map.png")
        # issue 22 item 13: the map names its KPI (its label said "Outcome"), and it is drawn
        # with axes and a colour bar: wider than the cells alone (a square of them)
        assert page.get_by_text("Heat map of fraction of samples held").count() >= 1
        assert page.get_by_text("Outcome", exact=True).count() == 0
        assert box["width"] > 1.1 * box["height"]
    finally:
        page.close()
