"""The dashboard's layout at 1280x800 in a real browser (Playwright + /usr/bin/chromium), against
a real server: after Paper Case 1 is lost, Try the fix is in view without scrolling (demo mode's
large type had pushed it to y ~ 790 of 800), and the plot panel's tabs take one row."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.server.conftest import wait_for
from tests.web.test_browser import (  # noqa: F401 - fixtures
    SMALL,
    browser_context,
    choose,
    close_notifications,
    newest,
    server,
    shot,
)
from tests.web.wire import listen, press

pytestmark = [pytest.mark.browser, pytest.mark.timeout(240)]

#: where the screenshots are also copied for the notes (besides test-artifacts/)
NOTES_SHOTS = Path("/work/notes/shots")

#: the plot panel's tabs, in order
PLOT_TABS = ("Funnels", "Signals", "Results", "History", "Studies")

#: the element at a box's centre, and whether it is (inside) the element the box is of: a
#: button scrolled out of its panel, or covered, is not what a person sees there
HIT_JS = """([el, x, y]) => {
  const hit = document.elementFromPoint(x, y); return !!hit && el.contains(hit); }"""


def keep(path: Path, name: str) -> None:
    if NOTES_SHOTS.is_dir():
        shutil.copy(path, NOTES_SHOTS / name)


def open_small(ctx, srv, path: str):
    """A page opened at 1280x800 from the start, as a person's window is."""
    page = ctx.new_page()
    page.set_viewport_size(SMALL)
    page.set_default_timeout(30_000)
    listen(page)  # choose() waits until its entry has left the browser (tests/web/wire.py)
    page.goto(srv.base + path)
    page.get_by_role("button", name="Run").first.wait_for()
    close_notifications(page)
    return page


def inside(box: dict | None, region: dict) -> bool:
    return (
        box is not None
        and box["x"] >= region["x"]
        and box["y"] >= region["y"]
        and box["x"] + box["width"] <= region["x"] + region["width"]
        and box["y"] + box["height"] <= region["y"] + region["height"]
    )


def seen(page, locator) -> bool:
    """Whether ``locator`` is at its own box's centre, in the window, without scrolling."""
    box = locator.bounding_box()
    if not inside(box, {"x": 0, "y": 0, **SMALL}):
        return False
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    return bool(page.evaluate(HIT_JS, [locator.element_handle(), x, y]))


@pytest.mark.parametrize("demo", ["1", "0"])
def test_after_case_1_is_lost_try_the_fix_is_in_view_and_runs_the_modified_gains(
    browser_context,  # noqa: F811
    server,  # noqa: F811
    demo,
):
    page = open_small(browser_context, server, f"/?demo={demo}")
    try:
        choose(page, "Scenario", "Paper, Case 1 (printed gains)")
        press(page, page.get_by_role("button", name="Run").first, "Run")
        fix = page.get_by_role("button", name="Try the fix")
        fix.wait_for(timeout=150_000)  # demo mode plays the first 20 s at 2x: ~15 s here
        # what went wrong, in demo mode's plain words or expert mode's technical ones
        lost = "The new controller lost the vehicle" if demo == "1" else "The paper's law lost the vehicle"
        sentence = page.locator('[data-dock-region="left"]').get_by_text(lost).first
        # what the button does, said under it (set in the same update as the button)
        page.get_by_text("K2 = 1200 with delta = 0.02").first.wait_for()
        left = page.locator('[data-dock-region="left"]').first.bounding_box()
        assert left is not None
        box = fix.bounding_box()
        assert inside(box, {"x": 0, "y": 0, **SMALL}), box  # in the 1280x800 window
        assert inside(box, left), (box, left)  # in the control panel
        # nothing scrolled, nothing covering them: a person sees both where they are
        assert page.evaluate("() => document.scrollingElement.scrollTop") == 0
        assert seen(page, fix), box
        assert seen(page, sentence), sentence.bounding_box()
        assert sentence.bounding_box()["y"] < box["y"]  # the sentence first, then the button
        keep(shot(page, f"layout-case1-lost-demo{demo}.png"), f"layout-case1-lost-demo{demo}.png")

        press(page, fix, "Try the fix")
        # the gains are set on the server before Run is pressed (one throttle for both clicks)
        page.get_by_text("Gains set: K2 = 1200, delta = 0.02").wait_for()
        press(page, page.get_by_role("button", name="Run").first, "Run")
        page.get_by_text("Paper, Case 1, modified: K2 = 1200, delta = 0.02").first.wait_for()
        run = wait_for(
            lambda: (r := newest(server)).get("status") == "running" and r,
            30,
            0.2,
            "the modified run to start",
        )
        assert run["scenario"]["controller"]["gains"]["K2"] == 1200.0
        assert run["scenario"]["controller"]["gains"]["delta"] == 0.02
        keep(shot(page, f"layout-fix-running-demo{demo}.png"), f"layout-fix-running-demo{demo}.png")
        page.get_by_role("button", name="Stop").first.click()
        wait_for(lambda: newest(server).get("status") == "cancelled", 30, 0.2, "the run to stop")
    finally:
        page.close()


@pytest.mark.parametrize("demo", ["0", "1"])
def test_the_plot_tabs_take_one_row_at_1280x800(browser_context, server, demo):  # noqa: F811
    page = open_small(browser_context, server, f"/?demo={demo}")
    try:
        region = page.locator('[data-dock-region="right"]').first
        region.get_by_role("tab", name="Studies").wait_for()
        tabs = region.get_by_role("tab")
        assert tuple(t.strip() for t in tabs.all_inner_texts()) == PLOT_TABS
        boxes = [t.bounding_box() for t in tabs.all()]
        panel = region.bounding_box()
        assert panel is not None and all(inside(b, panel) for b in boxes), (boxes, panel)
        # one row: the same top (to a pixel: subpixel layout), left to right
        ys = [b["y"] for b in boxes]
        assert max(ys) - min(ys) < 1.0, boxes
        xs = [b["x"] for b in boxes]
        assert xs == sorted(xs), boxes
        keep(shot(page, f"layout-tabs-demo{demo}.png"), f"layout-tabs-demo{demo}.png")
    finally:
        page.close()
