"""A standalone 3D replay of a run: one HTML file that plays the dashboard's scene offline.

viser 1.1 records a scene for playback without a server: ``ViserServer.get_scene_serializer()``
snapshots the scene and then records every scene message sent after it, ``insert_sleep(dt)``
advances the recording's clock, and ``StateSerializer.as_html()`` writes viser's client page
(one file, in the viser wheel) with the recording inlined (zstd-compressed msgpack, base64).
The page's player has play and pause, a time slider, the time and a speed choice.

The scene is drawn by the dashboard's own :class:`web.scene.SceneView` on a viser server
started for the recording (loopback, an ephemeral port, stopped at once), its messages
broadcast (and so recorded) rather than sent to one tab. A recording second is a simulated
second, so the player's clock reads simulated time. The recording holds, at ``fps`` frames
per simulated second: the vehicles' poses, the reference point and its path ahead, the
funnel region (fill, edges coloured by margin, half-widths), the heading range, and the
trails (a chunk every ``TRAIL_EVERY_S``); at a divergence, the red ring and the sentence.
The player's camera is the user's to turn and zoom; to follow the vehicle, the whole world
(``/world``) is moved under it instead, so the vehicle stays where the camera looks.

Offline: the client page inlines its scripts, styles and fonts; it loads nothing from
the network (tests/web/test_browser_share.py opens it with every request but ``file://``
refused).
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
import viser

from sim_core.scenario import Scenario
from web import wording
from web.app import titled, viser_quiet
from web.columns import COL
from web.scene import FOLLOW_OFFSET, SceneView, wrap_label
from web.share.source import RunRecord, Shared, t_end

#: frames per simulated second a replay holds by default (a 250 s demo run: 2,500 frames)
DEFAULT_FPS = 10.0
FPS_RANGE = (1.0, 30.0)
TRAIL_EVERY_S = 0.5  # s: a trail grows by a chunk this often


class _Broadcast:
    """What :class:`SceneView` uses of a tab (``scene``; the camera only when it follows,
    which it does not here), over the server's scene: its nodes go to every client and to
    the recording."""

    def __init__(self, server: viser.ViserServer):
        self.scene = server.scene
        self.camera = None


def _lead(shared: Shared, t: float) -> RunRecord:
    return next((r for r in shared if r.t_end >= t), max(shared, key=lambda r: r.t_end))


def _finite_xy(row: np.ndarray) -> tuple[float, float] | None:
    x, y = float(row[COL["x"]]), float(row[COL["y"]])
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


def replay_html(shared: Shared, fps: float = DEFAULT_FPS) -> str:
    """The replay file of ``shared`` (a run, or a compare pair), ``fps`` frames per
    simulated second."""
    first = shared[0]
    sc = Scenario.from_record(first.view.scenario)
    end = t_end(shared)
    with viser_quiet():
        server = viser.ViserServer(host="127.0.0.1", port=0, label="auv-ppc replay", verbose=False)
    try:
        world = server.scene.add_frame("/world", show_axes=False)
        scene = SceneView(cast(viser.ClientHandle, _Broadcast(server)))
        scene.follow = False
        scene.draw_reference(sc)
        scene.show_laws([r.law for r in shared])
        runs = ", ".join(f"{wording.LAW_NAMES.get(r.law, r.law)}: run {r.view.id}" for r in shared)
        # what is replayed, written above the moving reference point (the page has no caption)
        server.scene.add_label(
            "/world/reference/now/caption",
            wrap_label(f"{wording.scenario_label(sc)} ({runs})", 60),
            position=(0.0, 0.0, 2.5),
            anchor="bottom-center",
        )
        start = _finite_xy(first.rows[0]) or (0.0, 0.0)
        server.initial_camera.position = tuple(float(v) for v in FOLLOW_OFFSET)  # type: ignore[assignment]
        server.initial_camera.look_at = (0.0, 0.0, 0.0)
        world.position = (-start[0], -start[1], 0.0)
        recording = server.get_scene_serializer()
        times = np.arange(0.0, end + 1e-9, 1.0 / fps)
        trail_due = 0.0
        for k, t in enumerate(times):
            t = float(t)
            grow = t >= trail_due or k == len(times) - 1
            if grow:
                trail_due = t + TRAIL_EVERY_S
            for run in shared:
                i = run.index_at(t)
                scene.pose(run.law, run.rows[i])
                if grow:
                    scene.append_trail(run.law, run.rows[: i + 1])
            lead = _lead(shared, t)
            row = lead.rows[lead.index_at(t)]
            scene.reference_at(row)
            here = _finite_xy(row)
            if here is not None:
                world.position = (-here[0], -here[1], 0.0)
            if k < len(times) - 1:
                recording.insert_sleep(float(times[k + 1] - t))
        lost = next((r for r in shared if r.lost and len(r.rows)), None)
        if lost is not None:
            scene.mark_divergence(lost.rows[-1], lost.plain_end())
        page = recording.as_html()
    finally:
        with viser_quiet():
            server.stop()
    title = f"{wording.scenario_label(sc)}: run {first.view.id}, a 3D replay"
    return titled(page, title)
