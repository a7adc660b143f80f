"""Shared outputs of a run: ``python -m auv_ppc.bench.share``.

Starts a real server (``python -m auv_ppc serve``, a temporary data directory, no
dashboard), records one ``demo-sinusoid`` run (250 s, at speed max), then prints

1. a 60 s window of it (``--from``, default 60 .. 120 s) at 30 fps, 1280x720, as MP4 and as
   GIF through ``GET /api/runs/{id}/animation.mp4|.gif``: the wall time of the request (the
   render, nothing cached) and the file's size;
2. its ``replay.html`` at the default frame rate: the wall time of the request, the size,
   and, opened from disk in headless chromium with every non-file request refused, the time
   until its player is loaded and until its canvas first shows the scene (software GL).

A figure-printing script, not a timed test: it talks only to 127.0.0.1 and stops by itself.
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from pathlib import Path

import httpx

from auv_ppc.bench.common import JSON, load_average, running_server
from auv_ppc.bench.web import ARGS, CHROMIUM


def wait_run(base: str, run_id: str, timeout: float = 300.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        run = httpx.get(f"{base}/api/runs/{run_id}", timeout=10).json()
        if run["status"] not in ("queued", "running", "paused"):
            return run
        time.sleep(0.2)
    raise RuntimeError(f"run {run_id} did not end in {timeout:g} s")


def timed_get(url: str) -> tuple[float, bytes]:
    t0 = time.perf_counter()
    r = httpx.get(url, timeout=1800)
    r.raise_for_status()
    return time.perf_counter() - t0, r.content


def first_frame(path: Path, timeout_s: float = 180.0) -> tuple[float, float]:
    """(s to the player's controls, s to a canvas showing the scene) of ``path`` opened
    from disk, the network refused."""
    import numpy as np
    from PIL import Image
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.route("**/*", lambda r: r.continue_() if r.request.url.startswith("file://") else r.abort())
            t0 = time.perf_counter()
            page.goto(path.as_uri())
            page.locator("input.mantine-NumberInput-input").wait_for(timeout=timeout_s * 1000)
            loaded = time.perf_counter() - t0
            while time.perf_counter() - t0 < timeout_s:
                box = page.locator("canvas").first.bounding_box()
                if box is not None:
                    png = page.screenshot(clip=box, timeout=timeout_s * 1000)
                    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
                    # the scene's reference path and vehicle: more than a blank grid
                    if (np.abs(pixels - pixels.mean(axis=(0, 1))).max(axis=2) > 60).mean() > 0.002:
                        return loaded, time.perf_counter() - t0
                time.sleep(0.2)
            return loaded, float("nan")
        finally:
            browser.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="t_from", type=float, default=60.0, help="start of the 60 s window, s")
    ap.add_argument("--no-browser", action="store_true", help="leave out the time to the first drawn frame")
    args = ap.parse_args(argv)
    print(f"load average before: {load_average()}")
    with running_server({"AUV_PPC_DASHBOARD": "false"}) as (base, _, ready_s):
        r = httpx.post(
            f"{base}/api/runs", headers=JSON, json={"preset": "demo-sinusoid", "speed": "max"}, timeout=30
        )
        r.raise_for_status()
        run = wait_run(base, r.json()["id"])
        rid = run["id"]
        print(
            f"run {rid}: demo-sinusoid, {run['progress']['t']:g} s, {run['progress']['rows']:,} rows "
            f"({run['status']})"
        )
        window = f"from={args.t_from:g}&to={args.t_from + 60:g}&fps=30&width=1280&height=720"
        for fmt in ("mp4", "gif"):
            wall, body = timed_get(f"{base}/api/runs/{rid}/animation.{fmt}?{window}")
            print(
                f"animation.{fmt}: 60 s window at 30 fps, 1280x720 (1800 frames): {wall:.1f} s, "
                f"{len(body) / 1e6:.2f} MB"
            )
        wall, body = timed_get(f"{base}/api/runs/{rid}/replay.html")
        print(
            f"replay.html of the 250 s run (10 frames per simulated s): {wall:.1f} s, "
            f"{len(body) / 1e6:.2f} MB"
        )
        if not args.no_browser:
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "replay.html"
                path.write_bytes(body)
                loaded, drawn = first_frame(path)
            print(
                f"replay.html from disk in chromium (software GL): player loaded {loaded:.1f} s, "
                f"scene drawn {drawn:.1f} s"
            )
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
