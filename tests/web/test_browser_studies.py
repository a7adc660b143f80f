"""The Studies tab in a real browser (Playwright + /usr/bin/chromium, 1280x800), against a
real server: a tiny study started from the tab runs to done and says its fraction held, and a
cell of its map picked from the list under it replays its sample as the tab's run."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from tests.server.conftest import wait_for
from tests.web.test_browser import (  # noqa: F401 - fixtures
    browser_context,
    close_notifications,
    newest,
    open_page,
    server,
    shot,
    text_input,
)
from tests.web.wire import await_sent, enter, mark, press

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
        # issue 22 item 13: a cell of the map replays its sample; viser's image takes no
        # clicks, so the cell is picked from the list under it. Sample 1 is the top left cell
        # (speed 0, mass 1.3: the default ranges' ends; the last axis fastest)
        cell_list = page.get_by_label("Cell to replay", exact=True)
        cell_list.scroll_into_view_if_needed()
        since = mark(page)
        cell_list.click()
        options = page.get_by_role("option").all_inner_texts()
        assert len(options) == 5, options  # 4 cells, and none picked
        top_left = options[1]
        assert top_left.startswith("disturbance.speed = 0, vehicle.mass_scale.0 = 1.3: "), options
        assert top_left.endswith("(sample 1)"), top_left
        page.get_by_role("option", name=top_left, exact=True).click()
        await_sent(page, since, top_left, "Cell to replay")
        replay_k = page.get_by_label("Replay sample", exact=True)
        wait_for(lambda: replay_k.input_value() == "1", 10, 0.1, "the cell's sample in Replay sample")
        page.locator("img").last.scroll_into_view_if_needed()
        keep(shot(page, "studies-map-replay.png"), "studies-map-replay.png")
        press(page, page.get_by_role("button", name="Replay in 3D"), "Replay in 3D")
        study_id = done[0]["id"]
        page.get_by_text(re.compile(f"study {study_id} sample 1")).first.wait_for()
        run = wait_for(lambda: newest(server).get("scenario"), 30, 0.2, "the replayed run")
        assert run["disturbance"]["speed"] == 0.0 and run["vehicle"]["mass_scale"][0] == 1.3
        assert run["duration"] == 3.0
    finally:
        page.close()


def test_run_with_these_gains_shows_the_tunes_best_gains_in_the_gains_folder(browser_context, server):  # noqa: F811
    # issue 22 item 2: "Run with these gains" (K2 = 116.9) left the K2 box at 112 (or 50),
    # and its slider would have steered the run from there
    page = open_page(browser_context, server, "/?demo=0")
    try:
        page.set_viewport_size({"width": 1280, "height": 800})
        close_notifications(page)
        page.get_by_role("tab", name="Studies").click()
        page.get_by_role("button", name="Run study").wait_for()
        number(page, "Run length (s)", "3")  # the tune uses the study's preset and duration
        page.get_by_text("Tune gains", exact=True).click()
        number(page, "Trials", "3")
        press(page, page.get_by_role("button", name="Tune", exact=True), "Tune")
        best_btn = page.get_by_role("button", name="Run with these gains")
        wait_for(best_btn.is_enabled, 120, 0.3, "the tune's best trial")
        tune = server.http.get("/api/tunes").json()["data"][0]
        assert tune["trials_done"] == 3 and tune["best"] is not None, tune
        best = tune["best"]["params"]["controller.gains.K2"]
        assert best != pytest.approx(50.0)  # the preset's own K2: the check would prove nothing
        since = newest(server).get("id")
        press(page, best_btn, "Run with these gains")
        run = wait_for(lambda: (r := newest(server)) and r["id"] != since and r, 60, 0.2, "the tuned run")
        assert run["scenario"]["controller"]["gains"]["K2"] == pytest.approx(best)
        # the run panel's Gains folder reads the gains the run has
        page.get_by_text("Gains", exact=True).click()
        k2 = text_input(page, re.compile(r"^K2 =$"))
        wait_for(
            lambda: float(k2.input_value() or "nan") == pytest.approx(best, rel=1e-3),
            30,
            0.2,
            "K2 in its box",
        )
        keep(shot(page, "tune-best-gains.png"), "tune-best-gains.png")
    finally:
        page.close()
