"""Benchmark of the dashboard in a real browser: ``python -m auv_ppc.bench.web [--trials N]``.

Starts a real server (``python -m auv_ppc serve`` on a free loopback port, its own temporary data
directory) and Debian's headless chromium (Playwright, ``/usr/bin/chromium``), then prints

1. page load: ``goto`` until the Run button is there (the viser client and its session);
2. run start: Run clicked until the panel's simulated time first moves, for the first run
   of a tab and for later ones (on the first, the server's session had frames and had
   drawn them within 20 ms of the click reaching it: the rest of the wait is in the
   browser, here headless chromium drawing with software GL);
3. gain latency: a K1 psi slider step (keyboard) until the run's event log in the REST API
   records it, and until the panel's event list shows it; N trials on one live run.

The issue's target for 3 is "see the tracking change within a second". Figures, not a
timed test: it talks only to 127.0.0.1 and stops by itself.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

from auv_ppc.bench.common import running_server
from web import plain
from web.wording import event_line

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]


def _poll(pred, timeout: float, what: str, interval: float = 0.005):
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise SystemExit(f"timed out waiting for {what}")
        time.sleep(interval)


def _summary(name: str, ms: list[float]) -> str:
    ms = sorted(ms)
    p90 = ms[min(len(ms) - 1, int(round(0.9 * (len(ms) - 1))))]
    return (
        f"{name:<34} n={len(ms):<3} median {statistics.median(ms):7.1f} ms   p90 {p90:7.1f} ms"
        f"   max {ms[-1]:7.1f} ms"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m auv_ppc.bench.web", description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=10, help="gain changes timed (default 10)")
    ap.add_argument("--loads", type=int, default=3, help="page loads timed (default 3)")
    ap.add_argument("--starts", type=int, default=4, help="runs started in one tab (default 4)")
    args = ap.parse_args(argv)
    if not Path(CHROMIUM).exists():
        print(f"{CHROMIUM} is missing (apt-get install chromium)", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    with (
        running_server({"AUV_PPC_WORKERS": "2"}) as (base, _, _),
        httpx.Client(base_url=base, timeout=10) as http,
        sync_playwright() as p,
        tempfile.TemporaryDirectory() as profile,
    ):
        ctx = p.chromium.launch_persistent_context(
            profile,
            executable_path=CHROMIUM,
            args=ARGS,
            headless=True,
            viewport={"width": 1400, "height": 1000},
        )
        loads = []
        for _ in range(args.loads):
            page = ctx.new_page()
            t0 = time.perf_counter()
            page.goto(base + "/?demo=0")
            page.get_by_role("button", name="Run").first.wait_for(timeout=60_000)
            loads.append(1e3 * (time.perf_counter() - t0))
            page.close()
        page = ctx.new_page()
        page.goto(base + "/?demo=0")
        page.get_by_role("button", name="Run").first.wait_for(timeout=60_000)
        sim = page.get_by_label(plain.TIME_LABEL)  # expert mode (?demo=0)
        start_ms = []  # the first run of a tab, then later ones (each stopped before the next)
        for k in range(args.starts):
            if k:
                page.get_by_role("button", name="Stop").first.click()
                page.get_by_text("Stopped at t =").wait_for()
            t0 = time.perf_counter()
            page.get_by_role("button", name="Run").first.click()
            _poll(lambda: float(sim.input_value() or 0) > 0, 60, "the run to start")
            start_ms.append(1e3 * (time.perf_counter() - t0))
        run_id = http.get("/api/runs", params={"limit": 1}).json()["data"][0]["id"]
        page.get_by_text("Gains", exact=True).click()
        slider = page.get_by_role("slider").nth(2)  # K1 psi
        slider.wait_for()
        api_ms, panel_ms = [], []
        for i in range(args.trials):
            n0 = len(http.get(f"/api/runs/{run_id}").json()["events"])
            slider.focus()
            t0 = time.perf_counter()
            page.keyboard.press("ArrowRight" if i % 2 == 0 else "ArrowLeft")
            _poll(
                lambda n0=n0: len(http.get(f"/api/runs/{run_id}").json()["events"]) > n0,
                10,
                "the event in the API",
            )
            api_ms.append(1e3 * (time.perf_counter() - t0))
            # the panel lists the newest 6 events: once full, wait for the newest line's text
            line = event_line(http.get(f"/api/runs/{run_id}").json()["events"][-1])
            _poll(
                lambda line=line: page.get_by_text(line, exact=True).count() > 0, 10, "the event in the panel"
            )
            panel_ms.append(1e3 * (time.perf_counter() - t0))
            time.sleep(0.3)  # let the coalescing window close before the next step
        ctx.close()  # the tab goes, and its run with it (only the tab holds its control token)
    print(_summary("page load (Run button shown)", loads))
    print(_summary("Run click -> time moves: 1st run", start_ms[:1]))
    if len(start_ms) > 1:
        print(_summary("Run click -> time moves: later", start_ms[1:]))
    print(_summary("slider step -> event in REST API", api_ms))
    print(_summary("slider step -> event in the panel", panel_ms))
    print(
        "(slider changes are coalesced for 0.15 s, then applied at the worker's next step "
        "boundary; the target is under a second)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
