"""Paper Case 1 lost to the sway mismatch, in a real browser at 1280x800 (Playwright +
/usr/bin/chromium, against a real server): what it is lost to is on screen at the loss, a
plot of X_d2 - v reaching its ±K2 line, above the funnel plots without a click or a scroll
(issue 22 item 7: every error was inside its funnel and
nothing showed the quantity that failed). Screenshots: test-artifacts/sway-loss-demo*.png,
and /tmp/shots/sway-loss.png when /tmp/shots exists."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from tests.server.conftest import wait_for
from tests.web.test_browser import (  # noqa: F401 - fixtures
    SMALL,
    browser_context,
    choose,
    close_notifications,
    scene_pixels,
    server,
    shot,
)
from tests.web.test_browser_layout import inside, open_small
from tests.web.wire import press
from web import wording
from web.plain import PLAIN_FUNNEL_TITLES

pytestmark = [pytest.mark.browser, pytest.mark.timeout(240)]

SHOTS = Path("/tmp/shots")


def plot_titled(page, title: str):
    return page.locator(".uplot").filter(
        has=page.locator(".u-title", has_text=re.compile(rf"^{re.escape(title)}$"))
    )


def legend_at_right_end(plot) -> dict[str, str]:
    """The panel's legend with the cursor at the right end of its plotting area (the newest
    row: the loss); {} if it was redrawn under the cursor."""
    from playwright.sync_api import Error

    try:
        over = plot.locator(".u-over")
        box = over.bounding_box(timeout=5_000)
        if box is None:
            return {}
        over.hover(position={"x": box["width"] - 0.25, "y": box["height"] / 2}, timeout=5_000)
        labels = plot.locator(".u-legend .u-series .u-label").all_inner_texts()
        values = plot.locator(".u-legend .u-series .u-value").all_inner_texts()
    except Error:
        return {}
    return dict(zip(labels, values))


def number(text: str) -> float | None:
    try:
        return float(text.replace(",", "").replace("−", "-"))
    except ValueError:
        return None


@pytest.mark.parametrize("demo", ["0", "1"])
def test_case_1_lost_to_the_sway_mismatch_shows_it_reach_k2_in_a_plot_and_at_the_hull(
    browser_context,  # noqa: F811
    server,  # noqa: F811
    demo,
):
    page = open_small(browser_context, server, f"/?demo={demo}")
    try:
        plain = demo == "1"
        choose(page, "Scenario", "Paper, case 1, as published" if plain else "Paper, Case 1 (printed gains)")
        press(page, page.get_by_role("button", name="Run").first, "Run")
        page.get_by_role("button", name="Try the fix").wait_for(timeout=150_000)  # lost
        close_notifications(page)
        title = wording.SWAY_TITLE_PLAIN if plain else wording.SWAY_TITLE
        sway = plot_titled(page, title)
        sway.wait_for()
        # in view without a click or a scroll, above the funnel plots
        box = sway.bounding_box()
        assert inside(box, {"x": 0, "y": 0, **SMALL}), box
        e_x = plot_titled(page, PLAIN_FUNNEL_TITLES["x"] if plain else "e_x (m) in its funnel").bounding_box()
        assert e_x is not None and box is not None and box["y"] < e_x["y"], (box, e_x)
        # (the sideways gauge's label is drawn in the canvas, not in the page's text: the
        # session test, tests/web/test_session.py, reads what the scene was sent)
        page.mouse.move(5, 5)  # the cursor off the plots: legends as a person sees them
        # the scene as it is left (a browser drawing with software GL can be seconds behind)
        settled = [scene_pixels(page)]

        def still() -> bool:
            settled.append(scene_pixels(page))
            return bool((settled[-1] == settled[-2]).all())

        wait_for(still, 30, 0.5, "the scene to settle")
        path = shot(page, f"sway-loss-demo{demo}.png")
        if SHOTS.is_dir():
            shutil.copy(path, SHOTS / ("sway-loss.png" if demo == "0" else "sway-loss-demo.png"))
        # at its newest row (the loss) the trace is at the -K2 line
        trace, lower = ("sideways mismatch", "lower limit") if plain else ("X_d2 - v", "-K2")

        def at_end() -> tuple[float, float] | None:
            got = legend_at_right_end(sway)
            a, b = number(got.get(trace, "")), number(got.get(lower, ""))
            return (a, b) if a is not None and b is not None else None

        value, bound = wait_for(at_end, 20, 0.3, "the sway panel's legend at its end")
        assert bound == -50.0 and value <= 0.99 * bound, (value, bound)
    finally:
        page.close()
