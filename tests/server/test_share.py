"""A run's video, replay file and summary over REST (web.share.api), and each refusal.

One app with the sharing extension and real workers; short demo runs (12 s) and a compare
pair of the paper's printed gains cut to 30 s (the paper's law is lost at t = 24.25 s, the
comparison law runs on), so the videos are a few seconds long.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
import threading

import av
import numpy as np
import pytest

from sim_core.simulate import COLUMNS
from tests.server.conftest import ROOT, KeepingClient, start, test_settings, wait_for, wait_ready, wait_status
from web import geometry, sentences, wording
from web.share.api import Sharing
from web.share.frames import FrameDrawer
from web.share.source import RunRecord

COL = {c: i for i, c in enumerate(COLUMNS)}


@pytest.fixture(scope="module")
def app_client(tmp_path_factory):
    from server.app import create_app

    data = tmp_path_factory.mktemp("share-data")
    sharing = Sharing()
    settings = test_settings(data, max_concurrent_renders=1, max_video_frames=2000)
    with KeepingClient(create_app(settings, extensions=[sharing])) as client:
        wait_ready(client)
        client.sharing = sharing  # type: ignore[attr-defined]
        client.data_dir = data  # type: ignore[attr-defined]
        yield client


@pytest.fixture(scope="module")
def demo_run(app_client):
    run = start(app_client, overrides={"duration": 12}, speed="max")
    return wait_status(app_client, run["id"], "finished")


@pytest.fixture(scope="module")
def lost_pair(app_client):
    r = app_client.post(
        "/api/compare", json={"preset": "paper-case-1", "overrides": {"duration": 30}, "speed": "max"}
    )
    assert r.status_code == 201, r.text
    body = r.json()
    ppc = wait_status(app_client, body["ppc"]["id"], "diverged")
    com = wait_status(app_client, body["com"]["id"], "finished")
    return ppc, com


def rendered(client) -> list[str]:
    d = client.data_dir / "renders"
    return sorted(p.name for p in d.iterdir()) if d.exists() else []


def decode(data: bytes) -> tuple[list[np.ndarray], float, float]:
    """The frames (RGB), the duration (s) and the frame rate of an encoded video."""
    with av.open(io.BytesIO(data)) as c:
        stream = c.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(stream)]
        duration = (
            float(stream.duration * stream.time_base) if stream.duration else float(c.duration or 0) / 1e6
        )
        return frames, duration, float(stream.average_rate or 0)


def test_mp4_decodes_with_the_frames_size_and_duration_asked(app_client, demo_run):
    r = app_client.get(f"/api/runs/{demo_run['id']}/animation.mp4?from=2&to=8&fps=10&width=640&height=360")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "video/mp4"
    frames, duration, rate = decode(r.content)
    # 6 simulated s at speed 1: 6 s of video at 10 frames a second
    assert len(frames) == 60
    assert frames[0].shape == (360, 640, 3)
    assert rate == pytest.approx(10.0)
    assert duration == pytest.approx(6.0, abs=0.11)  # to one frame
    assert not np.array_equal(frames[0], frames[-1])  # it moves


def test_a_frame_at_a_known_time_has_the_funnel_drawn_in_its_box(app_client, demo_run):
    """Frame k of a video from t = 2 s at 10 fps is t = 2 + k / 10: the funnel's edges, in
    the colours their margins give them, lie in the funnel's box on the plane."""
    k, width, height = 30, 1280, 720
    r = app_client.get(
        f"/api/runs/{demo_run['id']}/animation.mp4?from=2&to=6&fps=10&width={width}&height={height}"
    )
    assert r.status_code == 200, r.text
    frames, _, _ = decode(r.content)
    frame = frames[k].astype(int)
    # the geometry of that frame: the drawer's transform from the plane's metres to pixels
    data = app_client.get(f"/api/runs/{demo_run['id']}/data.json").json()
    rows = np.column_stack([data["data"][c] for c in COLUMNS]).astype(float)
    run = app_client.get(f"/api/runs/{demo_run['id']}").json()
    from server.model import RunView

    shared = (RunRecord(RunView.model_validate(run), rows),)
    t = 2.0 + k / 10
    drawer = FrameDrawer(shared, width, height, 2.0, 6.0, 1.0)
    drawer.draw(t)
    row = rows[shared[0].index_at(t)]
    cx, cy = drawer.centre_at(t)
    (fx, fy), (sx, sy), _ = geometry.funnel_box(row)
    corners = drawer.plane.transData.transform(
        [(fx - cx - sx / 2, fy - cy - sy / 2), (fx - cx + sx / 2, fy - cy + sy / 2)]
    )
    x0, x1 = sorted(corners[:, 0])
    y0, y1 = sorted(height - corners[:, 1])  # matplotlib's pixels count from the bottom
    pad = 6  # px: the edges' own width, and the encoder's blur
    inside = np.zeros(frame.shape[:2], bool)
    inside[int(y0) - pad : int(y1) + pad, int(x0) - pad : int(x1) + pad] = True
    plane = np.zeros(frame.shape[:2], bool)
    p = drawer.plane.get_window_extent()
    plane[int(height - p.y1) : int(height - p.y0), int(p.x0) : int(p.x1)] = True
    drawer.close()
    found = np.zeros(frame.shape[:2], bool)
    for _, _, c in geometry.funnel_edges(row, 0.12):
        colour = np.array(geometry.closeness_color(c))
        found |= np.abs(frame - colour).max(axis=2) <= 24  # H.264's 4:2:0 colours, near enough
    found &= plane
    assert (found & inside).sum() > 400, "the funnel's edges are not drawn where its box is"
    # the heading rays share the colour; most of it is the edges, in the box
    assert (found & inside).sum() >= 0.6 * found.sum()


def test_webm_decodes_with_the_frames_asked(app_client, demo_run):
    r = app_client.get(f"/api/runs/{demo_run['id']}/animation.webm?from=1&to=4&fps=8&width=480&height=270")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "video/webm"
    frames, _, rate = decode(r.content)
    assert len(frames) == 24 and frames[0].shape == (270, 480, 3)
    assert rate == pytest.approx(8.0)


def test_the_first_name_of_the_video_endpoint_still_answers(app_client, demo_run):
    new = app_client.get(f"/api/runs/{demo_run['id']}/animation.gif?from=0&to=3&fps=5&width=320&height=240")
    old = app_client.get(f"/api/runs/{demo_run['id']}/video.gif?from=0&to=3&fps=5&width=320&height=240")
    assert old.status_code == 200 and old.content == new.content  # the same file, from the cache
    paths = app_client.get("/openapi.json").json()["paths"]
    assert "/api/runs/{run_id}/animation.webm" in paths and "/api/runs/{run_id}/video.mp4" not in paths


@pytest.mark.parametrize(
    ("what", "query", "field"),
    [
        ("animation.mp4", "fsp=10", "fsp"),
        ("replay.html", "fps=5&speed=2", "speed"),
        ("report.html", "t=3", "t"),
    ],
)
def test_a_query_parameter_an_endpoint_does_not_take_is_named(app_client, demo_run, what, query, field):
    before = rendered(app_client)
    r = app_client.get(f"/api/runs/{demo_run['id']}/{what}?{query}")
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["loc"] == ["query", field] and "not a parameter" in item["msg"]
    assert rendered(app_client) == before


def test_gif_and_the_cache(app_client, demo_run):
    url = f"/api/runs/{demo_run['id']}/animation.gif?from=0&to=3&fps=5&width=320&height=240"
    first = app_client.get(url)
    assert first.status_code == 200, first.text
    assert first.headers["content-type"] == "image/gif"
    frames, _, _ = decode(first.content)
    assert len(frames) == 15 and frames[0].shape == (240, 320, 3)
    files = rendered(app_client)
    again = app_client.get(url)
    assert again.content == first.content
    assert rendered(app_client) == files  # served from the file, not drawn again


def test_report_holds_the_plots_and_the_metrics(app_client, lost_pair):
    ppc, com = lost_pair
    r = app_client.get(f"/api/runs/{ppc['id']}/report.html")
    assert r.status_code == 200, r.text
    page = r.text
    assert page.count('src="data:image/png;base64,') == 2
    for run in (ppc, com):
        assert run["id"] in page
        assert wording.fmt_number(run["metrics"]["iae_norm"]) in page
    assert "sway_mismatch" in page and "@media print" in page
    assert sentences.plain_end("sway_mismatch", ppc["progress"]["t"], "ppc") in page


def test_replay_html_holds_viser_and_the_recording(app_client, demo_run):
    r = app_client.get(f"/api/runs/{demo_run['id']}/replay.html?fps=5")
    assert r.status_code == 200, r.text
    assert "window.__VISER_EMBED_DATA__=" in r.text
    assert demo_run["id"] in r.text  # in its title


@pytest.mark.parametrize(
    ("query", "field", "words"),
    [
        ("fps=0", "fps", "1 .. 60"),
        ("fps=1000", "fps", "1 .. 60"),
        ("from=8&to=4", "from", "before to = 4"),
        ("from=100", "from", "0 .. 12.00 s"),
        ("to=100", "to", "0 .. 12.00 s"),
        ("speed=0", "speed", "0.1 .. 100"),
        ("width=100", "width", "320 .. 1,920"),
    ],
)
def test_bad_options_are_refused_naming_the_field_and_nothing_is_written(
    app_client, demo_run, query, field, words
):
    before = rendered(app_client)
    r = app_client.get(f"/api/runs/{demo_run['id']}/animation.mp4?{query}")
    assert r.status_code == 422, r.text
    (item,) = [d for d in r.json()["detail"] if d["loc"] == ["query", field]]
    assert words in item["msg"]
    assert rendered(app_client) == before


def test_too_many_frames_names_the_limit(app_client, demo_run):
    r = app_client.get(f"/api/runs/{demo_run['id']}/animation.mp4?fps=60&speed=0.1")
    assert r.status_code == 422
    assert "max_video_frames = 2,000" in r.json()["detail"][0]["msg"]


def test_replay_fps_out_of_range(app_client, demo_run):
    r = app_client.get(f"/api/runs/{demo_run['id']}/replay.html?fps=0")
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["query", "fps"]


@pytest.mark.parametrize(
    "what", ["animation.mp4", "animation.webm", "animation.gif", "replay.html", "report.html"]
)
def test_an_unknown_run_is_a_404(app_client, what):
    r = app_client.get(f"/api/runs/no-such-run/{what}")
    assert r.status_code == 404
    assert "no-such-run" in r.json()["detail"]


def test_a_live_run_is_a_409_and_nothing_is_written(app_client):
    run = start(app_client, paused=True)
    try:
        before = rendered(app_client)
        for what in ("animation.mp4", "replay.html", "report.html"):
            r = app_client.get(f"/api/runs/{run['id']}/{what}")
            assert r.status_code == 409, r.text
            assert "is paused" in r.json()["detail"] or "is queued" in r.json()["detail"]
            assert "ended" in r.json()["detail"]
        assert rendered(app_client) == before
    finally:
        app_client.delete(f"/api/runs/{run['id']}")


def test_one_render_more_than_the_limit_is_a_429_naming_it(app_client, demo_run):
    slow = f"/api/runs/{demo_run['id']}/animation.mp4?fps=30&width=640&height=360&from=0&to=12"
    results = {}
    worker = threading.Thread(target=lambda: results.update(slow=app_client.get(slow)))
    worker.start()
    try:
        sharing = app_client.sharing
        wait_for(lambda: sharing.service.processes.children, 30, 0.01, "the first render to start")
        # it draws in a process of its own, not on a thread of the server
        (child,) = sharing.service.processes.children
        assert child.pid is not None and child.pid != os.getpid() and child.is_alive()
        assert sharing.service.slots.held == 1
        r = app_client.get(f"/api/runs/{demo_run['id']}/report.html")
        assert r.status_code == 429, r.text
        assert r.json()["limit"] == "max_concurrent_renders"
        assert "max_concurrent_renders = 1" in r.json()["detail"]
        assert "Retry-After" in r.headers
    finally:
        worker.join(120)
    assert results["slow"].status_code == 200


def test_cli_animate_reads_the_data_dir_and_refuses_bad_options(app_client, demo_run, tmp_path):
    out = tmp_path / "run.gif"
    base = [
        sys.executable,
        "-m",
        "auv_ppc",
        "animate",
        "--run",
        demo_run["id"],
        "--data-dir",
        str(app_client.data_dir),
    ]
    bad = subprocess.run(
        [*base, "--fps", "0", "-o", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert bad.returncode == 2
    assert "--fps: must be within 1 .. 60" in bad.stderr
    assert not out.exists()
    ok = subprocess.run(
        [*base, "--from", "1", "--to", "2", "--fps", "5", "--size", "320x240", "--progress", "-o", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert ok.returncode == 0, ok.stderr
    assert "5 / 5 frames" in ok.stderr
    frames, _, _ = decode(out.read_bytes())
    assert len(frames) == 5


def test_cli_animate_simulates_a_preset_with_its_changes_under_both_laws(tmp_path):
    """``--preset NAME --set ... --compare``: simulated here, both laws in one video, whose
    caption says what differs from the preset (its pixels are not read: that the frames are
    the drawer's of a pair is what the frame count and the stderr say)."""
    out = tmp_path / "pair.webm"
    cmd = [sys.executable, "-m", "auv_ppc", "animate", "--preset", "demo-sinusoid", "--compare"]
    cmd += ["--set", "controller.gains.K2=1500", "--duration", "6", "--fps", "5", "--size", "320x240"]
    ok = subprocess.run([*cmd, "-o", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert "simulated: finished, finished" in ok.stderr  # both laws ran
    assert "30 / 30 frames" in ok.stderr
    frames, _, _ = decode(out.read_bytes())
    assert len(frames) == 30 and frames[0].shape == (240, 320, 3)


def test_cli_animate_refuses_two_sources_and_a_bad_field(tmp_path):
    out = tmp_path / "x.mp4"
    base = [sys.executable, "-m", "auv_ppc", "animate", "-o", str(out)]
    two = subprocess.run(
        [*base, "--run", "abc", "--preset", "demo-circle"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert two.returncode == 2 and "--run and --preset" in two.stderr
    bad = subprocess.run(
        [*base, "--preset", "demo-circle", "--set", "controller.gains.K9=3"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "K9" in bad.stderr
    assert not out.exists()
