"""The dashboard in a real browser: Playwright driving Debian's /usr/bin/chromium (headless).

Against a real server (``python -m auv_ppc serve`` on an ephemeral port, its own data directory);
every wait polls towards a deadline. Screenshots of the main states go to test-artifacts/.
Pages open with ``?demo=0`` (every control shown) unless a test is about demo mode.
"""

from __future__ import annotations

import io
import os
import re
import tempfile
import time
from pathlib import Path

import pytest

from auv_ppc.bench.web import ARGS, CHROMIUM
from tests.server.conftest import ADMIN_TOKEN, ROOT, ServerProcess, wait_for
from tests.web.wire import await_sent, enter, listen, mark, press, tick
from web.controls import fmt_gain

pytestmark = [pytest.mark.browser, pytest.mark.timeout(180)]

ARTIFACTS = ROOT / "test-artifacts"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("web-server")
    s = ServerProcess(tmp / "data", tmp / "server.log", workers=2, log_level="warning")
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


def playwright_api():
    """playwright's sync API, with Debian's chromium there: under CI (which installs both,
    .ci/run) a missing one fails as a broken install step; elsewhere the test is skipped."""
    if os.environ.get("CI"):
        from playwright import sync_api

        assert Path(CHROMIUM).exists(), f"{CHROMIUM} missing: .ci/run should have installed it"
        return sync_api
    sync_api = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} not installed (apt-get install chromium)")
    return sync_api


@pytest.fixture(scope="module")
def browser_context():
    sync_api = playwright_api()
    with sync_api.sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = p.chromium.launch_persistent_context(
            profile,
            executable_path=CHROMIUM,
            args=ARGS,
            headless=True,
            viewport={"width": 1400, "height": 1600},
        )
        yield ctx
        ctx.close()


@pytest.fixture
def page(browser_context, server):
    page = open_page(browser_context, server, "/?demo=0")
    yield page
    page.close()


def open_page(ctx, server, path: str):
    page = ctx.new_page()
    page.set_default_timeout(30_000)
    listen(page)  # entries wait until they have left the browser (tests/web/wire.py)
    page.goto(server.base + path)
    page.get_by_role("button", name="Run").first.wait_for()
    return page


def shot(page, name: str) -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / name
    page.screenshot(path=str(path))
    return path


def sim_time(page) -> float:
    return float(page.get_by_label("Sim time (s)").input_value() or 0)


def choose(page, label: str, option: str) -> None:
    if page.get_by_label(label, exact=True).input_value() == option:
        return  # nothing to send
    since = mark(page)
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()
    await_sent(page, since, option, label)


def text_input(page, label: str | re.Pattern[str]):
    """viser 1.1's text input is not tied to its label (the label's ``for`` names another
    id), so it is found as the input in the label's row."""
    row = page.locator(".mantine-Flex-root", has=page.locator("label", has_text=label)).last
    return row.locator("input").first


def open_folder(page, title: str) -> None:
    page.get_by_text(title, exact=True).click()


def runs(server, n: int) -> list[dict]:
    """The newest ``n`` runs (fewer if the server has fewer)."""
    return server.http.get("/api/runs", params={"limit": n}).json()["data"]


def newest(server) -> dict:
    """The newest run, or {} if there is none yet."""
    got = runs(server, 1)
    return got[0] if got else {}


def scene_pixels(page):
    """The viewport between the control panel (docked left) and the plot panel (docked
    right): the 3D scene only, as an RGB array.

    From a page screenshot, not ``locator("canvas")``: the uPlot panels are canvases too,
    and which canvas comes first is not the scene's to promise."""
    import numpy as np
    from PIL import Image

    controls = page.locator('[data-dock-region="left"]').first.bounding_box()
    plots = page.locator('[data-dock-region="right"]').first.bounding_box()
    x0 = int(controls["x"] + controls["width"]) + 10 if controls else 0
    x1 = int(plots["x"]) - 10 if plots else x0 + 800
    png = page.screenshot(clip={"x": x0, "y": 150, "width": max(200, x1 - x0), "height": 800})
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)


def canvas_colours(page) -> int:
    """Distinct colours of the scene, coarsely sampled (a blank canvas has one or two)."""
    from PIL import Image

    img = Image.fromarray(scene_pixels(page).astype("uint8")).resize((80, 60))
    return len(img.getcolors(100_000) or [])


def magenta_pixels(page) -> int:
    """Pixels of the reference's colour (200, 30, 160) in the scene."""
    a = scene_pixels(page)
    return int(((a[..., 0] > 150) & (a[..., 1] < 90) & (a[..., 2] > 110)).sum())


def plot_legend(page, index: int = 0) -> dict[str, str]:
    """Hover the middle of a uPlot panel; its legend then shows each series' value there."""
    return legend_of(page.locator(".uplot").nth(index))


def legend_of(plot) -> dict[str, str]:
    """``plot_legend`` of a panel's locator: label to value, {} if it was redrawn meanwhile."""
    from playwright.sync_api import Error

    try:
        plot.scroll_into_view_if_needed(timeout=5_000)
        plot.locator(".u-over").hover(timeout=5_000)
        labels = plot.locator(".u-legend .u-series .u-label").all_inner_texts()
        values = plot.locator(".u-legend .u-series .u-value").all_inner_texts()
    except Error:  # the panel was redrawn under the cursor: the caller polls again
        return {}
    return dict(zip(labels, values))


def e_x_at_cursor(page, min_t: float) -> dict | None:
    """The e_x panel's legend at its middle if it shows a time past ``min_t`` (the empty
    panel's placeholder spans t in (0, 1)) and a value of e_x; else None."""
    legend = plot_legend(page, 0)
    t, e = as_float(legend.get("t (s)", "")), as_float(legend.get("e_x", ""))
    return legend if t is not None and t > min_t and e is not None else None


def as_float(text: str) -> float | None:
    try:
        return float(text.replace(",", ""))
    except ValueError:
        return None


def test_page_loads_with_controls_and_the_scene_draws(page):
    assert page.title() == "auv-ppc: an underwater vehicle held in its funnels"  # was "Viser"
    assert page.get_by_text("Pick a scenario and press Run.").is_visible()
    assert page.get_by_label("Scenario", exact=True).input_value() == "Demo: sinusoid in a cross current"
    for label in ("Pause", "Stop", "Reset"):
        assert page.get_by_role("button", name=label).count() >= 1
    # the 3D canvas has drawn the scene, with the reference (magenta) in the camera's view
    wait_for(lambda: canvas_colours(page) > 20, 30, 0.5, "the 3D canvas to draw")
    try:
        # typically 5-7 s after the page on this machine (software GL); one CI run saw none
        # in 30 s, so this waits 60 s and keeps its screenshot either way
        wait_for(lambda: magenta_pixels(page) > 50, 60, 0.5, "the reference path to be in view")
    finally:
        shot(page, "web-load.png")


def test_first_visit_is_demo_mode_and_a_later_visit_is_not(browser_context, server):
    browser_context.clear_cookies()
    page = open_page(browser_context, server, "/")
    try:
        page.get_by_text("Watch a controller keep its promise").wait_for()
        assert page.get_by_label("Demo mode").is_checked()
        # one big Run button: the demo style applies, Pause and Reset are hidden
        run = page.get_by_role("button", name="Run").first
        assert run.bounding_box()["height"] >= 50
        assert page.get_by_role("button", name="Pause").count() == 0
        assert page.get_by_role("button", name="Reset").count() == 0
        assert page.get_by_label("Scenario", exact=True).input_value() == "Demo: sinusoid in a cross current"
        shot(page, "web-demo-first-visit.png")
        # unticking it shows every control in this tab
        page.get_by_label("Demo mode").uncheck()
        page.get_by_role("button", name="Reset").wait_for()
        assert run.bounding_box()["height"] < 50
    finally:
        page.close()
    page = open_page(browser_context, server, "/")  # the second visit
    try:
        page.get_by_role("button", name="Reset").wait_for()
        assert not page.get_by_label("Demo mode").is_checked()
    finally:
        page.close()


def test_demo_run_advances_time_and_the_e_x_plot_receives_data(browser_context, server):
    page = open_page(browser_context, server, "/?demo=1")
    try:
        press(page, page.get_by_role("button", name="Run").first, "Run")
        wait_for(lambda: sim_time(page) > 5.0, 60, 0.2, "the simulated time to advance")
        assert page.get_by_text("Running Demo: sinusoid").is_visible()
        # Stop at once: the demo runs 25 s at 10x, and on a slow machine (software GL, two
        # cores) reading the legend and a screenshot take seconds each; the stopped run keeps
        # its data in the panel and its last state in the scene
        page.get_by_role("button", name="Stop").first.click()
        # demo mode: the plain sentence ("Stopped after 6 seconds."), the technical one under
        # Details
        page.get_by_text(re.compile(r"^Stopped( after \d+ seconds)?\.$")).first.wait_for()

        # before any run the panel holds its one-segment placeholder on t in (0, 1)
        legend = wait_for(
            lambda: e_x_at_cursor(page, min_t=1.0), 30, 0.3, "the e_x plot to show the run's data"
        )
        ebar, elow = as_float(legend["upper bound"]), as_float(legend["lower bound"])
        assert elow < as_float(legend["e_x"]) < ebar  # inside its funnel, as the run promises
        shot(page, "web-demo-running.png")
        assert page.get_by_role("button", name="Run").first.is_enabled()
    finally:
        page.close()


def test_paper_case_1_says_in_words_why_the_printed_gains_lose_the_vehicle(page, server):
    choose(page, "Scenario", "Paper, Case 1 (printed gains)")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    page.get_by_text("The paper's law lost the vehicle").wait_for(timeout=90_000)
    assert page.get_by_text("outran the additional control").is_visible()
    assert sim_time(page) > 1.0
    # the metrics table, the download links (in the Results tab), and the smallest change
    # that holds
    open_folder(page, "Results")
    assert page.get_by_text("paper (32)").first.is_visible()
    link = page.get_by_role("link", name="CSV").first
    assert "/api/runs/" in link.get_attribute("href")
    assert page.get_by_text("K2 = 1200 with delta = 0.02").is_visible()
    shot(page, "web-paper-case-1.png")
    page.get_by_role("button", name="Try the fix").click()
    page.get_by_text("Gains set: K2 = 1200, delta = 0.02").wait_for()
    open_folder(page, "Gains")
    page.get_by_text("K2 = 1200", exact=True).wait_for()
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(
        lambda: newest(server).get("scenario", {}).get("controller", {}).get("gains", {}).get("K2") == 1200.0,
        30,
        0.2,
        "the fixed run",
    )
    run = newest(server)
    assert run["scenario"]["controller"]["gains"]["K2"] == 1200.0
    assert run["scenario"]["controller"]["gains"]["delta"] == 0.02
    page.get_by_role("button", name="Stop").first.click()
    page.get_by_text("Stopped at t =").wait_for()


def test_compare_runs_both_laws_and_a_slider_changes_the_gains_live(page, server):
    choose(page, "Speed", "5x")  # the runs must outlast the slider steps on a slow machine
    tick(page, "Compare with the standard controller (eq. 51)")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(lambda: sim_time(page) > 2.0, 60, 0.2, "the simulated time to advance")
    pair = runs(server, 2)
    assert sorted(r["scenario"]["controller"]["law"] for r in pair) == ["com", "ppc"]
    assert all(r["status"] == "running" for r in pair)
    assert pair[0]["group"] and pair[0]["group"] == pair[1]["group"]
    # open the Gains folder and nudge K2 (a log slider) up two steps with the keyboard
    open_folder(page, "Gains")
    k2 = page.get_by_role("slider").nth(3)
    k2.wait_for()
    before = float(k2.get_attribute("aria-valuenow"))
    k2.focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    want = float(f"{10 ** (before + 0.002):.4g}")

    def applied():
        got = [server.http.get(f"/api/runs/{r['id']}").json() for r in pair]
        k2s = [[e["changes"].get("K2") for e in g["events"] if e["type"] == "set_gains"] for g in got]
        return k2s if all(k and k[-1] == pytest.approx(want) for k in k2s) else None

    wait_for(applied, 30, 0.2, "K2 to reach both runs")
    page.get_by_text(f"K2 = {fmt_gain(want)}", exact=True).wait_for()  # the label reads the gain
    # and the run's event log in the panel says when it changed
    page.get_by_text(re.compile(rf"t = [0-9.]+ s: K2 = {want:.4g}$")).first.wait_for()
    shot(page, "web-compare-gains.png")
    page.get_by_role("button", name="Stop").first.click()
    wait_for(lambda: page.get_by_role("button", name="Run").first.is_enabled(), 30, 0.2, "the runs to stop")
    # a single run after the pair: the panels (whose comparison series was hidden again)
    # still take new data
    tick(page, "Compare with the standard controller (eq. 51)", on=False)
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(lambda: sim_time(page) > 4.0, 60, 0.2, "the single run to advance")
    wait_for(lambda: e_x_at_cursor(page, min_t=1.0), 30, 0.3, "the e_x plot to show the new run")
    page.get_by_role("button", name="Stop").first.click()
    page.get_by_text("Stopped at t =").wait_for()


def test_two_tabs_run_independently(browser_context, server):
    a = open_page(browser_context, server, "/?demo=0")
    b = open_page(browser_context, server, "/?demo=0")
    try:
        choose(a, "Scenario", "Demo: circle")
        # 1x, not the default 10x: both runs must outlast two tab start-ups and two software-GL
        # screenshots (seconds each, tens of seconds on a loaded machine: at 5x a CI run beside
        # a benchmark found A's 275 s run already finished), or Stop finds A ended
        choose(a, "Speed", "1x")
        choose(b, "Speed", "1x")
        press(a, a.get_by_role("button", name="Run").first, "Run")
        wait_for(lambda: sim_time(a) > 1.0, 60, 0.2, "tab A's run to advance")
        assert sim_time(b) == 0.0  # B shows nothing of A's run
        press(b, b.get_by_role("button", name="Run").first, "Run")
        wait_for(lambda: sim_time(b) > 1.0, 60, 0.2, "tab B's run to advance")
        live = {r["scenario"]["name"]: r for r in runs(server, 2)}
        assert set(live) == {"demo-circle", "demo-sinusoid"}
        assert all(r["status"] == "running" for r in live.values()), {n: r["status"] for n, r in live.items()}
        shot(a, "web-two-tabs-a.png")
        shot(b, "web-two-tabs-b.png")
        # stopping A leaves B running and advancing
        a.get_by_role("button", name="Stop").first.click()
        a.get_by_text("Stopped at t =").wait_for()
        rid = {n: r["id"] for n, r in live.items()}
        assert server.http.get(f"/api/runs/{rid['demo-circle']}").json()["status"] == "cancelled"
        assert server.http.get(f"/api/runs/{rid['demo-sinusoid']}").json()["status"] == "running"
        held = sim_time(b)
        wait_for(lambda: sim_time(b) > held, 30, 0.2, "tab B to keep advancing")
        b.get_by_role("button", name="Stop").first.click()
        b.get_by_text("Stopped at t =").wait_for()
    finally:
        a.close()
        b.close()


def test_scenario_edits_before_a_run_reach_the_run(page, server):
    open_folder(page, "Scenario details")
    stored = server.http.get("/api/runs").json()["count"]
    # a funnel that widens is refused, in words that name the field
    final_x = text_input(page, "e_x final (m)")
    enter(page, final_x, "5")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    page.get_by_text("Cannot run: funnel.x: ebar_inf (5.0) must be <= ebar0").wait_for()
    assert server.http.get("/api/runs").json()["count"] == stored  # nothing started
    enter(page, final_x, "0.1")
    choose(page, "Disturbance", "none")
    duration = page.get_by_label("Duration (s)")
    enter(page, duration, "12")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(
        lambda: newest(server).get("scenario", {}).get("disturbance", {}).get("kind") == "none",
        30,
        0.2,
        "the run with the edited scenario",
    )
    sc = newest(server)["scenario"]
    assert sc["duration"] == 12.0
    page.get_by_text("held all three errors inside their funnels").wait_for(timeout=60_000)
    open_folder(page, "Results")
    assert page.get_by_text("settling time of e_x (s)").is_visible()


def test_history_replays_a_stored_run_with_a_timeline(page, server):
    r = server.http.post(
        "/api/runs", json={"preset": "demo-sinusoid", "speed": "max", "overrides": {"duration": 20}}
    ).json()
    wait_for(
        lambda: server.http.get(f"/api/runs/{r['id']}").json()["status"] == "finished",
        60,
        0.2,
        "the stored run to finish",
    )
    open_folder(page, "History")
    page.get_by_role("button", name="Refresh").click()
    option = next(
        o
        for o in wait_for(lambda: _history_options(page, r["id"]), 20, 0.3, "the run in the history")
        if r["id"] in o
    )
    choose(page, "Past run", option)
    wait_for(lambda: text_input(page, "Run id").input_value() == r["id"], 10, 0.1, "the run id")
    page.get_by_role("button", name="Open").click()
    page.get_by_text("Replay of run").wait_for()
    wait_for(lambda: sim_time(page) == pytest.approx(20.0, abs=0.02), 20, 0.2, "the replay's end")
    timeline = page.get_by_role("slider").last
    assert float(timeline.get_attribute("aria-valuemax")) == pytest.approx(20.0, abs=0.02)
    shot(page, "web-replay-end.png")
    # scrub back to the start: the scene and the time follow the timeline
    timeline.focus()
    page.keyboard.press("Home")
    wait_for(lambda: sim_time(page) < 0.05, 20, 0.2, "the replay to go to t = 0")
    # a click half way along the track (about 170 px for 20 s: 0.12 s a pixel)
    track = timeline.locator("xpath=ancestor::div[contains(@class, 'mantine-Slider-root')][1]")
    box = track.bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    wait_for(lambda: 9.0 < sim_time(page) < 11.0, 20, 0.2, "the replay at about t = 10 s")
    shot(page, "web-replay-middle.png")
    open_folder(page, "Results")
    assert page.get_by_text("settling time of e_x (s)").is_visible()
    open_folder(page, "History")
    # Play runs the replay on from there (at the Speed, 10x) to its end
    page.get_by_role("button", name="Play replay").click()
    wait_for(lambda: sim_time(page) == pytest.approx(20.0, abs=0.02), 20, 0.1, "the replay to play out")
    page.get_by_role("button", name="Play replay").wait_for()


def _history_options(page, run_id: str) -> list[str] | None:
    page.get_by_role("button", name="Refresh").click()
    page.get_by_label("Past run", exact=True).click()
    options = page.get_by_role("option").all_inner_texts()
    page.keyboard.press("Escape")
    return options if any(run_id in o for o in options) else None


def test_watching_a_live_run_by_id(page, server):
    r = server.http.post("/api/runs", json={"preset": "demo-circle", "speed": 5}).json()
    open_folder(page, "History")
    box = text_input(page, "Run id")
    enter(page, box, r["id"])

    def watching():
        page.get_by_role("button", name="Open").click()
        return page.get_by_text(f"Watching run {r['id']}").is_visible()

    wait_for(watching, 30, 0.5, "the tab to watch the run")
    wait_for(lambda: sim_time(page) > 1.0, 60, 0.2, "the watched run to advance")
    server.http.delete(f"/api/runs/{r['id']}")
    page.get_by_text("Stopped at t =").wait_for()


def test_pause_holds_the_simulated_time_and_resume_and_reset_work(page, server):
    # 5x: the run must still be live when Reset is pressed (at 10x it ends after 25 s);
    # modified, so that the status line's name of the run can be checked after Resume
    open_folder(page, "Scenario details")
    enter(page, page.get_by_label("Duration (s)"), "200")
    choose(page, "Speed", "5x")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(lambda: sim_time(page) > 2.0, 60, 0.2, "the simulated time to advance")
    run_id = newest(server)["id"]
    page.get_by_role("button", name="Pause").first.click()
    page.get_by_role("button", name="Resume").first.wait_for()
    wait_for(
        lambda: server.http.get(f"/api/runs/{run_id}").json()["status"] == "paused",
        10,
        0.1,
        "the run to pause",
    )
    held = sim_time(page)
    # the panel shows the time rounded to 0.01 s: the run's own time may be 0.005 s below it
    wait_for(
        lambda: server.http.get(f"/api/runs/{run_id}").json()["progress"]["t"] >= held - 0.005001,
        10,
        0.1,
        "the progress to settle",
    )
    assert sim_time(page) == held  # nothing moves while paused
    page.get_by_text("Paused Demo: sinusoid in a cross current, modified: duration = 200.").wait_for()
    page.get_by_role("button", name="Resume").first.click()
    wait_for(lambda: sim_time(page) > held, 30, 0.2, "the simulated time to advance again")
    # the status line names the run again, and holds no time that would stand still in it
    # (it said "running at t = 4.40 s" while the time went on, issue 22 item 3)
    page.get_by_text("Running Demo: sinusoid in a cross current, modified: duration = 200.").wait_for()
    assert page.get_by_text("is running at t =").count() == 0
    page.get_by_role("button", name="Reset").first.click()
    wait_for(lambda: sim_time(page) == 0.0, 30, 0.2, "the reset to clear the time")
    wait_for(
        lambda: server.http.get(f"/api/runs/{run_id}").json()["status"] == "cancelled",
        10,
        0.1,
        "the run to be cancelled",
    )


def test_with_a_token_the_start_url_opens_the_dashboard_and_leaves_no_token_in_the_address_bar(
    browser_context, tmp_path
):
    """A server with a token (as off loopback): the page is refused without it; the start URL
    sets the cookie and redirects to the URL without the token; the page, its websocket
    (through the relay, with the cookie and the page's own Origin) and a run all work."""
    s = ServerProcess(
        tmp_path / "data", tmp_path / "server.log", workers=1, token=ADMIN_TOKEN, log_level="warning"
    )
    try:
        s.wait_ready()
        page = browser_context.new_page()
        page.set_default_timeout(30_000)
        assert page.goto(s.base + "/?demo=0").status == 401
        page.goto(f"{s.base}/?token={ADMIN_TOKEN}&demo=0")
        assert page.url == f"{s.base}/?demo=0"  # the token went with the redirect
        page.get_by_role("button", name="Run").first.wait_for()  # the GUI came through the relay
        page.get_by_role("button", name="Run").first.click()
        wait_for(lambda: sim_time(page) > 1.0, 60, 0.2, "the simulated time to advance")
        shot(page, "dashboard-with-token.png")
        cookies = {c["name"]: c for c in browser_context.cookies(s.base)}
        cookie = cookies[f"auv_ppc_token_{s.port}"]
        assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
        page.close()
    finally:
        s.stop()


# --- the layout at 1280x800 (issue 9) -------------------------------------------------------

SMALL = {"width": 1280, "height": 800}

# the fraction of the window where the topmost element is the 3D scene's canvas (the canvas
# not inside a uPlot panel), on a grid of points over the whole window
SCENE_SHARE_JS = """() => {
  const scene = [...document.querySelectorAll('canvas')].filter(c => !c.closest('.uplot'))
    .sort((a, b) => b.width * b.height - a.width * a.height)[0];
  let hits = 0, n = 0;
  for (let i = 0; i < 40; i++) for (let j = 0; j < 25; j++) {
    const x = (i + 0.5) * innerWidth / 40, y = (j + 0.5) * innerHeight / 25;
    n++; if (document.elementFromPoint(x, y) === scene) hits++;
  }
  return hits / n;
}"""


def close_notifications(page) -> None:
    """Close viser's toasts (here: "Software WebGL rendering detected", which a browser with
    a GPU does not show), so they do not count against the scene's share of the window."""
    for button in page.locator(".mantine-Notification-root button").all():
        button.click()
    wait_for(lambda: page.locator(".mantine-Notification-root").count() == 0, 10, 0.1, "no toast")


def funnel_plot_boxes(page) -> list[dict]:
    return [page.locator(".uplot").nth(i).bounding_box() for i in range(3)]


@pytest.mark.parametrize("demo", ["0", "1"])
def test_scene_and_the_three_funnel_plots_are_in_view_at_1280x800_during_a_run(browser_context, server, demo):
    page = browser_context.new_page()
    page.set_viewport_size(SMALL)
    page.set_default_timeout(30_000)
    try:
        page.goto(server.base + f"/?demo={demo}")
        page.get_by_role("button", name="Run").first.click()
        wait_for(lambda: sim_time(page) > 0.5, 60, 0.2, "the run to move")
        close_notifications(page)
        titles = ("e_x (m) in its funnel", "e_y (m) in its funnel", "e_psi (rad) in its funnel")
        for title, box in zip(titles, funnel_plot_boxes(page)):
            assert page.get_by_text(title).is_visible()
            assert box is not None, title
            assert box["width"] >= 280 and box["height"] >= 120, (title, box)
            assert box["x"] >= 0 and box["y"] >= 0, (title, box)
            assert box["x"] + box["width"] <= SMALL["width"], (title, box)
            assert box["y"] + box["height"] <= SMALL["height"], (title, box)
        assert page.evaluate("() => document.scrollingElement.scrollHeight") <= SMALL["height"]
        # the status line is in view without scrolling the control panel (it was cut off at
        # its bottom in demo mode)
        status = page.get_by_text("Running Demo: sinusoid in a cross current").first.bounding_box()
        panel = page.locator('[data-dock-region="left"]').first.bounding_box()
        assert status is not None and panel is not None
        assert status["y"] >= panel["y"] and status["y"] + status["height"] <= min(
            SMALL["height"], panel["y"] + panel["height"]
        ), (status, panel)
        share = wait_for(lambda: page.evaluate(SCENE_SHARE_JS), 10, 0.2, "the scene canvas")
        assert share >= 0.40, share
        shot(page, f"web-layout-1280x800-demo{demo}.png")
    finally:
        page.close()


def test_a_demo_run_moves_at_once_and_plays_its_transient_slowly(browser_context, server):
    page = browser_context.new_page()
    page.set_viewport_size(SMALL)
    page.set_default_timeout(30_000)
    try:
        page.goto(server.base + "/?demo=1")
        run = page.get_by_role("button", name="Run").first
        run.wait_for()
        # a person clicks Run on a page that has loaded: its scene and its plots drawn
        page.wait_for_load_state("networkidle")
        page.get_by_text("e_psi (rad) in its funnel").wait_for()
        wait_for(lambda: canvas_colours(page) > 2, 30, 0.2, "the scene to draw")
        t0 = time.monotonic()
        run.click()
        # how soon it moves is a figure of python -m auv_ppc.bench.web (0.4-0.7 s on a quiet
        # machine), not a timed assertion: under CI's load the same click took 2.5-3 s
        wait_for(lambda: sim_time(page) > 0.0, 30, 0.02, "the demo run to move")
        assert page.get_by_label("Speed").input_value() == "2x"
        # the first 20 simulated seconds take at least 10 s: 5 s after the click, <= 12 s
        time.sleep(max(0.0, 5.0 - (time.monotonic() - t0)))
        at_5s = sim_time(page)
        assert 0.0 < at_5s <= 12.0, at_5s
        shot(page, "web-demo-5s.png")
        # then it speeds up, and says so
        page.get_by_text("now at 10x").wait_for(timeout=30_000)
        assert page.get_by_label("Speed").input_value() == "10x"
        assert page.get_by_label("Compare with the standard controller").count() == 1
        page.get_by_role("button", name="Stop").first.click()
        # the box goes back to the demo's slow start for the next run: the line under it
        # says so, in the past tense for the run that played (issue 22 item 4)
        page.get_by_text("the next run starts at 2x").wait_for()
        assert page.get_by_label("Speed").input_value() == "2x"
        assert page.get_by_text("Speed: playing at").count() == 0
    finally:
        page.close()


def test_a_modified_run_is_labelled_modified_in_the_status_and_the_history(page, server):
    open_folder(page, "Scenario details")
    duration = page.get_by_label("Duration (s)")
    enter(page, duration, "12")
    press(page, page.get_by_role("button", name="Run").first, "Run")
    page.get_by_text("Demo: sinusoid in a cross current, modified: duration = 12").first.wait_for()
    page.get_by_text("held all three errors inside their funnels").wait_for(timeout=60_000)
    open_folder(page, "History")
    rid = newest(server)["id"]
    options = wait_for(lambda: _history_options(page, rid), 20, 0.3, "the run in the history")
    mine = next(o for o in options if rid in o)
    assert "Demo: sinusoid in a cross current, modified: duration = 12" in mine
    open_folder(page, "Results")
    assert page.get_by_text("modified: duration = 12").count() >= 1


def test_docs_render_their_operations_offline(browser_context, server):
    page = browser_context.new_page()
    try:
        # only the server itself is reachable: any request elsewhere (a CDN) is refused
        def only_local(route):
            if route.request.url.startswith(server.base):
                route.continue_()
            else:
                route.abort()

        page.route("**/*", only_local)
        page.goto(server.base + "/docs")
        try:
            page.locator(".opblock").first.wait_for(timeout=30_000)
        finally:
            shot(page, "web-docs-offline.png")
        assert page.locator(".opblock").count() >= 5
        assert page.locator(".opblock-summary-path").filter(has_text="runs").count() >= 3
    finally:
        page.close()


# --- honest inputs (issue 9 item 5) ---------------------------------------------------------


def test_an_out_of_range_entry_shows_its_error_and_changes_nothing(page, server):
    """viser's own min/max would clamp silently (-3 became 0, 99999 became 3600): the Scenario
    model's sentence, with the range it allows, is shown beside the inputs, the input keeps
    its value, and the next run is the preset's as it was."""
    open_folder(page, "Scenario details")
    duration = page.get_by_label("Duration (s)")
    for typed in ("-3", "99999"):
        enter(page, duration, typed)
        page.get_by_text(
            f"Duration (s): {typed} not accepted: duration: must be more than 0 and at most 3,600"
        ).first.wait_for()
        wait_for(lambda: float(duration.input_value()) == 250.0, 10, 0.1, "the duration to stay 250")
    decay = page.get_by_label("e_y decay (1/s)")
    enter(page, decay, "500")
    page.get_by_text("funnel.y.mu: must be at least 0 and at most 100 (got 500.0)").first.wait_for()
    wait_for(lambda: float(decay.input_value()) == 0.1, 10, 0.1, "the decay rate to stay 0.1")
    # a gain's own box holds the gain (not its log10); a negative gain is refused there too
    open_folder(page, "Gains")
    k2 = text_input(page, re.compile(r"^K2 =$"))
    assert float(k2.input_value()) == 50.0
    enter(page, k2, "-5")
    page.get_by_text("K2 = -5 not accepted: controller.gains.K2: must be more than 0").first.wait_for()
    wait_for(lambda: float(k2.input_value() or 0) == 50.0, 10, 0.1, "K2 to stay 50")
    shot(page, "web-refused-entry.png")
    # nothing changed: the run is the preset's, not labelled modified
    stored = server.http.get("/api/runs").json()["count"]
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(lambda: server.http.get("/api/runs").json()["count"] == stored + 1, 30, 0.2, "the run")
    run = newest(server)
    assert run["scenario"]["duration"] == 250.0  # the preset's
    assert run["scenario"]["controller"]["gains"]["K2"] == 50.0
    assert run["scenario"]["funnel"]["y"]["mu"] == 0.1
    page.get_by_text("Running Demo: sinusoid in a cross current.").first.wait_for()
    page.get_by_role("button", name="Stop").first.click()
    page.get_by_text("Stopped at t =").wait_for()


def test_a_gain_typed_in_scientific_notation_is_read_as_written(page, server):
    # issue 22 item 1: "1e12" became 112 without a word, and the next run used K2 = 112;
    # a gain typed reaches the slider's label and the run
    open_folder(page, "Gains")
    k2 = text_input(page, re.compile(r"^K2 =$"))
    enter(page, k2, "1e12")
    page.get_by_text("K2 = 1e12 not accepted").first.wait_for()  # K2 is at most 1e6
    assert k2.input_value() == "50"
    enter(page, k2, "1.2e3")
    page.get_by_text("K2 = 1200", exact=True).wait_for()  # the slider's label follows
    press(page, page.get_by_role("button", name="Run").first, "Run")
    wait_for(
        lambda: newest(server).get("scenario", {}).get("controller", {}).get("gains", {}).get("K2") == 1200.0,
        30,
        0.2,
        "the run with K2 = 1200",
    )
    page.get_by_role("button", name="Stop").first.click()
    page.get_by_text("Stopped at t =").wait_for()


def test_a_refused_initial_state_starts_no_run(page, server):
    """A start 50 m from the reference is outside its funnel: the Scenario model refuses it
    (naming the axis and both numbers), the dashboard says so and starts nothing."""
    open_folder(page, "Scenario details")
    start_x = text_input(page, "Start x, y (m), psi (rad)")
    enter(page, start_x, "50")
    stored = server.http.get("/api/runs").json()["count"]
    press(page, page.get_by_role("button", name="Run").first, "Run")
    page.get_by_text(
        re.compile(r"Cannot run: initial\.eta: the initial error e_x = .* is outside its funnel")
    ).first.wait_for()
    shot(page, "web-refused-start.png")
    assert server.http.get("/api/runs").json()["count"] == stored  # nothing started
    assert page.get_by_role("button", name="Run").first.is_enabled()
