"""The standalone replay file in a real browser: opened from disk with the network off.

A short demo run's replay.html (from the REST endpoint) is saved to a file and opened with
``file://`` in chromium with every request that is not a file refused: the page must draw
its canvas, and moving its time (the player's time field, which drives its slider) must
change what is drawn. The view follows the vehicle (the world moves under the camera), so
the vehicle's move shows as the scene moving around it.
"""

from __future__ import annotations

import io
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from server.app import create_app
from tests.server.conftest import KeepingClient, start, test_settings, wait_ready, wait_status
from tests.web.test_browser import browser_context  # noqa: F401 - the fixture
from web.share.api import Sharing

pytestmark = pytest.mark.browser
SHOTS = Path("/tmp/share-shots")


@pytest.fixture(scope="module")
def replay_file(tmp_path_factory):
    data = tmp_path_factory.mktemp("replay-data")
    with KeepingClient(create_app(test_settings(data), extensions=[Sharing()])) as client:
        wait_ready(client)
        run = start(client, overrides={"duration": 40}, speed="max")
        wait_status(client, run["id"], "finished")
        r = client.get(f"/api/runs/{run['id']}/replay.html?fps=5")
        assert r.status_code == 200, r.text
    path = data / "replay.html"
    path.write_bytes(r.content)
    return path


def canvas_pixels(page) -> np.ndarray:
    box = page.locator("canvas").first.bounding_box()
    assert box is not None
    # the page's own screenshot, cut to the canvas (an element's screenshot waits for it to
    # be still, and a playing canvas never is)
    png = page.screenshot(clip=box, timeout=90_000)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def test_replay_opens_offline_draws_and_its_time_moves_the_scene(browser_context, replay_file):  # noqa: F811
    page = browser_context.new_page()
    page.set_viewport_size({"width": 1280, "height": 800})  # software GL: a smaller canvas draws sooner
    refused: list[str] = []

    def only_files(route):
        if route.request.url.startswith("file://"):
            route.continue_()
        else:
            refused.append(route.request.url)
            route.abort()

    page.route("**/*", only_files)
    try:
        page.goto(replay_file.as_uri())
        page.locator("canvas").first.wait_for(timeout=60_000)
        time_field = page.locator("input.mantine-NumberInput-input")
        time_field.wait_for(timeout=60_000)

        def at(t: float) -> np.ndarray:
            time_field.fill(f"{t:g}")  # the player pauses there (viser's updateCurrentTime)
            time.sleep(2.5)  # software GL draws a few frames a second
            return canvas_pixels(page)

        early = at(5)
        assert early.std() > 5, "the canvas is blank"
        late = at(35)
        changed = np.abs(early - late).max(axis=2) > 30
        assert changed.mean() > 0.01, "moving the time changed nothing on the canvas"
        slider = page.locator("[role=slider]").first  # its thumb is hidden: not by role
        assert float(slider.get_attribute("aria-valuenow") or 0) == pytest.approx(35, abs=0.5)
        SHOTS.mkdir(exist_ok=True)
        page.screenshot(path=str(SHOTS / "replay-html-chromium.png"), timeout=90_000)
        assert refused == [], f"the replay asked the network for {refused[:3]}"
    finally:
        page.close()
    shutil.rmtree(replay_file.parent / "renders", ignore_errors=True)
