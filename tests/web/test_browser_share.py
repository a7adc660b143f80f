"""Sharing in a real browser (issue 24): the standalone replay file opened from disk with the
network off, and the links that open the dashboard on a run or a what-if.

The replay: a short demo run's replay.html (from the REST endpoint) is saved to a file and
opened with ``file://`` in chromium with every request that is not a file refused: the page
must draw its canvas, and moving its time (the player's time field, which drives its slider)
must change what is drawn. The view follows the vehicle (the world moves under the camera),
so the vehicle's move shows as the scene moving around it.

The links: each is opened in a new browser context (no cookies: a first visit, so demo mode,
as for whoever the link was sent to), against a real server. Every wait is for something the
page shows or the server stores, never for a duration.
"""

from __future__ import annotations

import io
import re
import shutil
from pathlib import Path
from urllib.parse import parse_qsl, urlsplit

import numpy as np
import pytest
from PIL import Image

from auv_ppc.bench.web import ARGS, CHROMIUM
from server.app import create_app
from tests.server.conftest import (
    ADMIN,
    ADMIN_TOKEN,
    KeepingClient,
    ServerProcess,
    start,
    test_settings,
    wait_for,
    wait_ready,
    wait_status,
)
from tests.web.test_browser import (  # noqa: F401 - server: the dashboard's server fixture
    close_notifications,
    open_folder,
    playwright_api,
    server,
    sim_time,
    text_input,
)
from tests.web.wire import enter, listen, press
from web.share.api import Sharing

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]
SHOTS = Path("/tmp/share-shots")


@pytest.fixture(scope="module")
def chromium():
    """One headless chromium for the module; each test takes new contexts of it."""
    sync_api = playwright_api()
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield browser
        browser.close()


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


def settled_canvas(page, what: str) -> np.ndarray:
    """The canvas once two captures in a row are the same (software GL draws a paused
    scene over a few frames)."""
    last: list[np.ndarray] = []

    def still() -> list[np.ndarray] | None:
        now = canvas_pixels(page)
        same = bool(last) and last[-1].shape == now.shape and np.abs(last[-1] - now).max() <= 2
        last[:] = [now]
        return [now] if same else None

    return wait_for(still, 90, 0.1, what)[0]


def test_replay_opens_offline_draws_and_its_time_moves_the_scene(chromium, replay_file):
    ctx = chromium.new_context(
        viewport={"width": 1280, "height": 800}
    )  # software GL: a smaller canvas draws sooner
    page = ctx.new_page()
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
        slider = page.locator("[role=slider]").first  # its thumb is hidden: not by role

        def at(t: float) -> np.ndarray:
            def there() -> bool:
                if abs(float(slider.get_attribute("aria-valuenow") or -1) - t) < 0.5:
                    return True
                # the player pauses there (viser's updateCurrentTime); typed again while it
                # is elsewhere: a recording still loading starts its player over
                time_field.fill(f"{t:g}")
                return False

            wait_for(there, 60, 0.1, f"the replay's slider at t = {t:g} s")
            return settled_canvas(page, f"the scene drawn at t = {t:g} s")

        early = at(5)
        assert early.std() > 5, "the canvas is blank"
        late = at(35)
        changed = np.abs(early - late).max(axis=2) > 30
        assert changed.mean() > 0.01, "moving the time changed nothing on the canvas"
        close_notifications(page)  # software GL's toast, which a browser with a GPU does not show
        SHOTS.mkdir(exist_ok=True)
        page.screenshot(path=str(SHOTS / "replay-html-chromium.png"), timeout=90_000)
        assert refused == [], f"the replay asked the network for {refused[:3]}"
    finally:
        ctx.close()
    shutil.rmtree(replay_file.parent / "renders", ignore_errors=True)


# --- links that open a run or a what-if, the Share button, the summary ----------------------

PAPER_1 = "Paper, Case 1 (printed gains)"
DEMO_LABEL = "Demo: sinusoid in a cross current"
#: the keys a link may hold (web.links.LINK_KEYS, spelt out here so that a key added there
#: must be added here on purpose)
LINK_KEYS = {"run", "t", "preset", "set", "compare"}


def fresh_page(chromium, url: str):
    """``url`` in a new browser context: no cookies (a first visit), nothing of another page."""
    ctx = chromium.new_context(viewport={"width": 1280, "height": 800})
    page = ctx.new_page()
    page.set_default_timeout(60_000)
    listen(page)  # entries wait until they have left the browser (tests/web/wire.py)
    page.goto(url)
    page.get_by_role("button", name="Run").first.wait_for()
    return page


def shared_links(page, shot: str | None = None) -> dict[str, str]:
    """Press Share; the links its window shows, by kind ("run", "what-if"), read before it
    is closed (with a screenshot to ``shot`` first, if given)."""
    press(page, page.get_by_role("button", name="Share"), "Share")
    window = page.get_by_role("dialog")
    window.get_by_text("Share: links that open this dashboard").wait_for()
    link = re.compile(r"^https?://\S+/\?(run|preset)=\S*$")
    window.get_by_text(link).first.wait_for()
    if shot is not None:
        close_notifications(page)
        SHOTS.mkdir(exist_ok=True)
        page.screenshot(path=str(SHOTS / shot))
    found = {}
    for text in window.get_by_text(link).all_inner_texts():
        found["run" if "/?run=" in text else "what-if"] = text.strip()
    press(page, window.get_by_role("button", name="Close"), "Close")
    window.wait_for(state="detached")
    return found


def query(url: str) -> list[tuple[str, str]]:
    return parse_qsl(urlsplit(url).query, keep_blank_values=True)


def run_count(server, headers=None) -> int:  # noqa: F811 - a server, not the fixture
    return server.http.get("/api/runs", params={"limit": 1}, headers=headers).json()["count"]


def run_after(server, before: int) -> dict:  # noqa: F811 - a server, not the fixture
    """The newest run, once there are more than ``before``."""
    return wait_for(
        lambda: (
            run_count(server) > before and server.http.get("/api/runs", params={"limit": 1}).json()["data"][0]
        ),
        60,
        0.2,
        "a run started by the link's tab",
    )


def test_a_what_if_link_opens_filled_in_and_its_run_records_those_fields(chromium, server):  # noqa: F811
    """A link with a changed gain opens in a fresh browser with it in the Gains folder; a
    duration typed there and Share give a link with both (and no token); that link in another
    fresh browser fills both in and starts nothing; its Run starts a run whose stored scenario
    is the preset with exactly those two fields changed."""
    from sim_core.presets import load_preset, with_overrides
    from sim_core.scenario import Scenario

    first = fresh_page(chromium, server.base + "/?preset=paper-case-1&set=controller.gains.K2=1200")
    try:
        first.get_by_text("Opened from a link").wait_for()
        assert first.get_by_label("Scenario", exact=True).input_value() == PAPER_1
        open_folder(first, "Gains")
        first.get_by_text("K2 = 1200", exact=True).wait_for()  # the slider's label
        assert text_input(first, re.compile(r"^K2 =$")).input_value() == "1200"
        open_folder(first, "Scenario details")
        enter(first, first.get_by_label("Duration (s)"), "15")
        links = shared_links(first)
    finally:
        first.context.close()
    assert set(links) == {"what-if"}, "nothing ran in this tab: it has no run to link to"
    url = links["what-if"]
    assert url.startswith(server.base + "/?preset=paper-case-1&")
    assert sorted(query(url)) == [
        ("preset", "paper-case-1"),
        ("set", "controller.gains.K2=1200"),
        ("set", "duration=15"),
    ]

    before = run_count(server)
    second = fresh_page(chromium, url)
    try:
        second.get_by_text(re.compile(r"Opened from a link.*changed: .*duration = 15")).first.wait_for()
        assert second.get_by_label("Scenario", exact=True).input_value() == PAPER_1
        open_folder(second, "Scenario details")
        assert float(second.get_by_label("Duration (s)").input_value()) == 15
        open_folder(second, "Gains")
        second.get_by_text("K2 = 1200", exact=True).wait_for()
        assert text_input(second, re.compile(r"^K2 =$")).input_value() == "1200"
        close_notifications(second)
        SHOTS.mkdir(exist_ok=True)
        second.screenshot(path=str(SHOTS / "dashboard-what-if-opened.png"))
        assert run_count(server) == before, "opening a link started a run"
        press(second, second.get_by_role("button", name="Run").first, "Run")
        run = run_after(server, before)
    finally:
        second.context.close()
    want = with_overrides(load_preset("paper-case-1"), {"controller.gains.K2": 1200, "duration": 15})
    assert Scenario.model_validate(run["scenario"]) == want


def test_a_run_link_replays_from_its_time_and_the_history_opens_the_summary(chromium, server):  # noqa: F811
    r = server.http.post(
        "/api/runs", json={"preset": "demo-sinusoid", "overrides": {"duration": 20}, "speed": "max"}
    )
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    wait_for(lambda: server.http.get(f"/api/runs/{rid}").json()["status"] == "finished", 60, 0.2, "the run")
    page = fresh_page(chromium, f"{server.base}/?run={rid}&t=12.5")
    try:
        page.get_by_text("at t = 12.50 s of 20.00 s").wait_for()
        # the moment the link names, held on screen: the time shown and the timeline
        assert sim_time(page) == pytest.approx(12.5, abs=0.06)
        open_folder(page, "History")
        timeline = page.get_by_role("slider").last
        assert float(timeline.get_attribute("aria-valuenow") or -1) == pytest.approx(12.5, abs=0.005)
        # Play replay plays on from there to the run's end, never from before t (a sample
        # the browser shows late can only miss a fault, not invent one)
        press(page, page.get_by_role("button", name="Play replay"), "Play replay")
        seen: list[float] = []

        def at_end() -> bool:
            seen.append(sim_time(page))
            return seen[-1] >= 20.0 - 0.02

        wait_for(at_end, 60, 0.05, "the replay to play on from t to the run's end")
        assert min(seen) >= 12.5 - 0.06, seen
        links = shared_links(page, "dashboard-share.png")
        assert [k for k, _ in query(links["run"])] == ["run", "t"]
        assert dict(query(links["run"]))["run"] == rid
        assert float(dict(query(links["run"]))["t"]) == pytest.approx(20.0, abs=0.02)
        assert {k for k, _ in query(links["what-if"])} <= LINK_KEYS
        open_folder(page, "History")
        button = page.get_by_role("link", name=f"Open the one-page summary of run {rid}")
        with page.context.expect_page() as opened:
            button.click()
        report = opened.value
        report.get_by_role("heading", name="How it ended").wait_for()
        assert report.locator("img[src^='data:image/png;base64,']").count() == 2
        report.set_viewport_size({"width": 1280, "height": 800})
        report.screenshot(path=str(SHOTS / "report-html.png"))
        report.screenshot(path=str(SHOTS / "report-html-full-page.png"), full_page=True)
    finally:
        page.context.close()


@pytest.mark.parametrize(
    ("link", "words"),
    [
        ("preset=paper-case-1&set=controller.gains.K9=3", "controller.gains.K9"),
        ("preset=paper-case-1&set=controller.gains.K2=-5", "controller.gains.K2: must be greater than 0"),
        ("run=abc&colour=red", "colour: is not a field a link may hold"),
        ("run=no-such-run&t=3", "run: no run with id 'no-such-run'"),
        ("preset=no-such-preset", "preset: no preset is named 'no-such-preset'"),
    ],
)
def test_a_link_it_cannot_open_is_refused_naming_the_field_and_nothing_runs(chromium, server, link, words):  # noqa: F811
    before = run_count(server)
    page = fresh_page(chromium, f"{server.base}/?{link}")
    try:
        said = page.locator("p", has_text="This link cannot be opened").first
        said.wait_for()
        assert words in said.inner_text()
        if "K9" in link:
            close_notifications(page)
            SHOTS.mkdir(exist_ok=True)
            page.screenshot(path=str(SHOTS / "dashboard-link-refused.png"))
        # the form is the first visit's, untouched
        assert page.get_by_label("Scenario", exact=True).input_value() == DEMO_LABEL
    finally:
        page.context.close()
    assert run_count(server) == before


def test_on_a_server_with_a_token_a_link_carries_none_and_opens_only_for_its_holders(chromium, tmp_path):
    s = ServerProcess(
        tmp_path / "data", tmp_path / "server.log", workers=1, token=ADMIN_TOKEN, log_level="warning"
    )
    try:
        s.wait_ready()
        holder = fresh_page(chromium, f"{s.base}/?token={ADMIN_TOKEN}")  # the start URL, once
        try:
            before = run_count(s, ADMIN)
            press(holder, holder.get_by_role("button", name="Run").first, "Run")
            wait_for(lambda: sim_time(holder) > 1.0, 60, 0.2, "the tab's run to move")
            links = shared_links(holder)  # the tab holds the run's control token
            holder.get_by_text("This server needs its token").wait_for()
            shared = holder.locator("body").inner_text()
            assert ADMIN_TOKEN not in shared
            for url in links.values():
                assert {k for k, _ in query(url)} <= LINK_KEYS, url
            assert [k for k, _ in query(links["run"])] == ["run", "t"]
            assert run_count(s, ADMIN) == before + 1
            # whoever holds the token (here: its cookie) opens the link
            holder.goto(links["what-if"])
            holder.get_by_text("Opened from a link").wait_for()
        finally:
            holder.context.close()
        # anyone else is told the server needs its token
        ctx = chromium.new_context()
        try:
            stranger = ctx.new_page()
            answer = stranger.goto(links["run"])
            assert answer is not None and answer.status == 401
            assert "this server needs its token" in stranger.locator("body").inner_text()
        finally:
            ctx.close()
    finally:
        s.stop()
