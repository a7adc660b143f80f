"""The dashboard in a real browser: Playwright driving Debian's /usr/bin/chromium (headless).

Against a real server (``python -m server`` on an ephemeral port, its own data directory);
every wait polls towards a deadline. Screenshots go to test-artifacts/.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import pytest

from tests.server.conftest import ROOT, ServerProcess, wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(180)]

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run", "--disable-quic"]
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


@pytest.fixture(scope="module")
def browser_context():
    if os.environ.get("CI"):
        # CI installs both (.ci/run): a missing one is a broken install step, not a skip
        from playwright import sync_api
        assert Path(CHROMIUM).exists(), f"{CHROMIUM} missing: .ci/run should have installed it"
    else:
        sync_api = pytest.importorskip("playwright.sync_api")
        if not Path(CHROMIUM).exists():
            pytest.skip(f"{CHROMIUM} not installed (apt-get install chromium)")
    with sync_api.sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = p.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=ARGS, headless=True,
            viewport={"width": 1400, "height": 1600})
        yield ctx
        ctx.close()


@pytest.fixture
def page(browser_context, server):
    page = browser_context.new_page()
    page.set_default_timeout(30_000)
    page.goto(server.base + "/")
    yield page
    page.close()


def shot(page, name: str) -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / name
    page.screenshot(path=str(path))
    return path


def sim_time(page) -> float:
    return float(page.get_by_label("Sim time (s)").input_value() or 0)


def test_page_loads_with_controls_and_the_scene_draws(page):
    page.get_by_role("button", name="Run").first.wait_for()
    assert page.get_by_text("Pick a scenario and press Run.").is_visible()
    assert page.get_by_label("Scenario").input_value() == "Demo: sinusoid in a cross current"
    for label in ("Pause", "Stop", "Reset"):
        assert page.get_by_role("button", name=label).count() >= 1
    # the 3D canvas has drawn something: its pixels are not one flat colour
    from PIL import Image

    canvas = page.locator("canvas").first

    def drawn():
        img = Image.open(io.BytesIO(canvas.screenshot())).convert("RGB").resize((80, 60))
        return len(img.getcolors(100_000) or []) > 20

    wait_for(drawn, 30, 0.5, "the 3D canvas to draw")
    shot(page, "web-load.png")


def test_demo_run_advances_simulated_time_and_finishes(page):
    page.get_by_role("button", name="Run").first.click()
    wait_for(lambda: sim_time(page) > 5.0, 60, 0.2, "the simulated time to advance")
    assert page.get_by_text("Running Demo: sinusoid").is_visible()
    shot(page, "web-demo-running.png")
    page.get_by_role("button", name="Stop").first.click()
    page.get_by_text("Stopped at t =").wait_for()
    assert page.get_by_role("button", name="Run").first.is_enabled()


def test_paper_case_1_says_in_words_why_the_printed_gains_lose_the_vehicle(page):
    page.get_by_role("button", name="Run").first.wait_for()
    page.get_by_label("Scenario").click()
    page.get_by_role("option", name="Paper, Case 1 (printed gains)").click()
    wait_for(lambda: page.get_by_label("Scenario").input_value().startswith("Paper, Case 1"), 10, 0.1,
             "the preset to be chosen")
    page.get_by_role("button", name="Run").first.click()
    page.get_by_text("The paper's law lost the vehicle").wait_for(timeout=90_000)
    assert sim_time(page) > 1.0
    # the metrics table and the download links of the run
    assert page.get_by_text("paper (32)").first.is_visible()
    link = page.get_by_role("link", name="CSV").first
    assert "/api/runs/" in link.get_attribute("href")
    shot(page, "web-paper-case-1.png")


def test_compare_runs_both_laws_and_a_slider_changes_the_gains_live(page, server):
    page.get_by_role("button", name="Run").first.wait_for()
    page.get_by_label("Compare with (51)").check()
    page.get_by_role("button", name="Run").first.click()
    wait_for(lambda: sim_time(page) > 2.0, 60, 0.2, "the simulated time to advance")
    runs = server.http.get("/api/runs", params={"limit": 2}).json()["data"]
    assert sorted(r["scenario"]["controller"]["law"] for r in runs) == ["com", "ppc"]
    assert all(r["status"] == "running" for r in runs)
    # open the Gains folder and nudge K2 up two steps with the keyboard
    page.get_by_text("Gains", exact=True).click()
    k2 = page.get_by_role("slider").nth(3)
    k2.wait_for()
    before = float(k2.get_attribute("aria-valuenow"))
    k2.focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")

    def applied():
        got = [server.http.get(f"/api/runs/{r['id']}").json() for r in runs]
        k2s = [[e["changes"].get("K2") for e in g["events"] if e["type"] == "set_gains"] for g in got]
        return k2s if all(k and k[-1] == pytest.approx(before + 2) for k in k2s) else None

    wait_for(applied, 30, 0.2, "K2 to reach both runs")
    shot(page, "web-compare-gains.png")
    page.get_by_role("button", name="Stop").first.click()
    wait_for(lambda: page.get_by_role("button", name="Run").first.is_enabled(), 30, 0.2,
             "the runs to stop")


def test_pause_holds_the_simulated_time_and_resume_and_reset_work(page, server):
    page.get_by_role("button", name="Run").first.wait_for()
    page.get_by_role("button", name="Run").first.click()
    wait_for(lambda: sim_time(page) > 2.0, 60, 0.2, "the simulated time to advance")
    run_id = server.http.get("/api/runs", params={"limit": 1}).json()["data"][0]["id"]
    page.get_by_role("button", name="Pause").first.click()
    page.get_by_role("button", name="Resume").first.wait_for()
    wait_for(lambda: server.http.get(f"/api/runs/{run_id}").json()["status"] == "paused", 10, 0.1,
             "the run to pause")
    held = sim_time(page)
    wait_for(lambda: server.http.get(f"/api/runs/{run_id}").json()["progress"]["t"] >= held - 1e-6,
             10, 0.1, "the progress to settle")
    assert sim_time(page) == held  # nothing moves while paused
    page.get_by_role("button", name="Resume").first.click()
    wait_for(lambda: sim_time(page) > held, 30, 0.2, "the simulated time to advance again")
    page.get_by_role("button", name="Reset").first.click()
    wait_for(lambda: sim_time(page) == 0.0, 30, 0.2, "the reset to clear the time")
    wait_for(lambda: server.http.get(f"/api/runs/{run_id}").json()["status"] == "cancelled", 10, 0.1,
             "the run to be cancelled")
